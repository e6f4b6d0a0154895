//! Fuzzing of the serial line format, both sides: mutated stream lines, echoes and commands
//! into `parse_line`, `parse_command` and the `LineFramer`. Nothing may panic; every input is
//! either parsed or rejected with an error. `fuzz_quick` runs in every test run; the long run
//! (`cargo test --release -p rig-protocol --test fuzz -- --ignored`, `RIG_FUZZ_INPUTS` inputs,
//! 10 million by default) is for the record.

use rig_protocol::{parse_command, parse_line, LineFramer};
use rig_testkit::fuzz::{Mutator, SERIAL_LINES};

const INTERESTING: &[u8] = b"$,\r\n-+0123456789FIABX \x00\xff";

fn run(n: u64, seed: u64) {
    let mut m = Mutator::new(seed);
    let mut framer = LineFramer::new();
    let (mut parsed, mut lines) = (0u64, 0u64);
    for _ in 0..n {
        let input = m.mutate(SERIAL_LINES, INTERESTING);
        parsed += u64::from(parse_line(input).is_ok()) + u64::from(parse_command(input).is_ok());
        // The framer sees the inputs as one byte stream, as from the port.
        framer.push(input, |line| {
            lines += 1;
            let _ = parse_line(line);
            let _ = parse_command(line);
        });
    }
    println!("{n} inputs: {parsed} parsed as a line or a command, {lines} framed lines");
}

rig_testkit::fuzz_tests!(run, 20_000);
