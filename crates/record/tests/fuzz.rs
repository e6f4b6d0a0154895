//! Fuzzing of the MCAP reader behind `rig log info` (and `csv`, `recover`, `plot`, which read
//! through the same scan): a small valid log written by the sink, mutated (bytes flipped,
//! records cut, lengths changed, chunks spliced), through `tools::info_of`. Nothing may panic:
//! every input is read or refused with an error. `fuzz_quick` runs in every test run; the long
//! run (`cargo test --release -p rig-record --test fuzz -- --ignored`, `RIG_FUZZ_INPUTS`, 10
//! million by default) is for the record.

use rig_testkit::fuzz::Mutator;
use rig_testkit::logs::write_sample_log;

fn sample_log() -> Vec<u8> {
    let dir = rig_testkit::fresh_dir("rig-logger-fuzz");
    let path = write_sample_log(&dir, "fuzz", "[rig]\nkind = \"gymnast\"\n", "fuzz", 20);
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    bytes
}

fn run(n: u64, seed: u64) {
    let log = sample_log();
    // The whole file, and the file cut at many points (a crash mid-write).
    let mut samples: Vec<&[u8]> = vec![&log];
    for k in 1..16 {
        samples.push(&log[..log.len() * k / 16]);
    }
    let mut m = Mutator::new(seed);
    let path = std::path::Path::new("fuzz.mcap");
    let mut ok = 0u64;
    for _ in 0..n {
        let input = m.mutate(&samples, b"\x00\x01\x02\x05\x06\x08\xff");
        ok += u64::from(rig_record::tools::info_of(path, input).is_ok());
    }
    println!("{n} inputs ({} bytes of log): {ok} read", log.len());
}

rig_testkit::fuzz_tests!(run, 5_000);
