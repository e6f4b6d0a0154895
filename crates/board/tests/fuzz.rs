//! Fuzzing of the board emulator's command handling: mutated lines of the serial protocol
//! ([`SERIAL_LINES`]: the PC's commands, and the board's own lines as noise) byte by byte into
//! one board (its state carries over, as on a real line), with stream periods and power cycles
//! (every 997 inputs: `X` latches the board) in between and its output drained. Nothing may
//! panic, and the board never holds a duty above 100 %. `fuzz_quick` runs in every test run;
//! the long run (`cargo test --release -p rig-board --test fuzz -- --ignored`,
//! `RIG_FUZZ_INPUTS`, 10 million by default) is for the record.

use rig_board::board::{Board, StreamSample};
use rig_testkit::fuzz::{Mutator, SERIAL_LINES};

const INTERESTING: &[u8] = b"$,\r\n-0159FIABX\x00\xff";

fn run(n: u64, seed: u64) {
    let mut m = Mutator::new(seed);
    let mut board = Board::new();
    let mut t_ms = 0u32;
    for i in 0..n {
        let input = m.mutate(SERIAL_LINES, INTERESTING);
        board.on_rx_bytes(input, u64::from(t_ms) * 1_000_000);
        assert!(board.duty() <= 100, "duty {} after {input:?}", board.duty());
        if i % 4 == 0 {
            t_ms = t_ms.wrapping_add(4);
            board.on_stream_period(&StreamSample {
                t_ms,
                theta_raw: (i % 4096) as u16,
                phi_raw: i as i32,
                tau_raw: 2048,
            });
        }
        let n = board.tx_len();
        board.tx_consume(n);
        if i % 997 == 0 {
            board.power_cycle();
        }
    }
    println!(
        "{n} inputs: {} executed, {} changes of duty or direction",
        board.counters().executed,
        board.change_count()
    );
}

rig_testkit::fuzz_tests!(run, 20_000);
