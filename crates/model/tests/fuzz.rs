//! Fuzzing of the rig file parser: the shipped gymnast and IWIP files, mutated (characters,
//! numbers, keys, section headers cut or doubled), through `RigFile::from_str`. Nothing may
//! panic: every input is a rig or an error. `fuzz_quick` runs in every test run; the long run
//! (`cargo test --release -p rig-model --test fuzz -- --ignored`, `RIG_FUZZ_INPUTS`, 10 million
//! by default) is for the record.

use rig_model::config::{GYMNAST_TOML, IWIP_TOML};
use rig_model::RigFile;
use rig_testkit::fuzz::Mutator;

const INTERESTING: &[u8] = b"[]=.,\"'#\n -+0123456789eEnaifINFtruefalse";

fn run(n: u64, seed: u64) {
    // Whole files and single sections (shorter inputs reach more of the checks per second).
    let mut samples: Vec<&[u8]> = vec![GYMNAST_TOML.as_bytes(), IWIP_TOML.as_bytes()];
    for text in [GYMNAST_TOML, IWIP_TOML] {
        for (i, _) in text.match_indices("\n[") {
            samples.push(&text.as_bytes()[..i + 1]);
        }
    }
    let mut m = Mutator::new(seed);
    let mut ok = 0u64;
    for _ in 0..n {
        let input = m.mutate(&samples, INTERESTING);
        let text = String::from_utf8_lossy(input);
        ok += u64::from(RigFile::from_str(&text).is_ok());
    }
    println!("{n} inputs: {ok} valid rig files");
}

rig_testkit::fuzz_tests!(run, 2_000);
