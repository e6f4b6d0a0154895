//! The real `rig-simplant` binary against golden byte transcripts of the board's protocol
//! (`tests/golden/board_*.txt`, written by hand from `docs/PROTOCOL.md`): the test plays the
//! PC on the board's pseudo-terminal, writes the transcript's PC → board bytes and compares
//! what the board answers with the transcript's board → PC bytes, byte for byte.
//!
//! Nothing here frames or parses with `rig-protocol` (the code under test shares it with
//! `rig-io`): the expected bytes are the transcript's, read by `tests/golden/transcript.rs`.

use std::os::fd::{AsRawFd, OwnedFd};
use std::time::Duration;

use rig_bus::msg::{sim_action, Truth};
use rig_bus::{Bus, Instance};
use rig_simplant::client::open_raw;
use rig_simplant::control::request;

mod common;
use common::Simplant;

#[path = "../../../tests/golden/transcript.rs"]
mod transcript;

use transcript::{play, read_fd, write_fd, Under, Wire};

const BAUD: u32 = 115_200;

/// A running `rig-simplant` and the PC's end of its port.
struct Board {
    sim: Simplant,
    port: OwnedFd,
}

impl Board {
    fn start(tag: &str, args: &[&str]) -> Board {
        let sim = Simplant::spawn(&format!("gold{tag}"), args, false);
        let port = open_raw(&sim.link, BAUD, true).expect("open the board's port");
        Board { sim, port }
    }
}

impl Wire for Board {
    fn send(&mut self, bytes: &[u8]) {
        write_fd(self.port.as_raw_fd(), bytes);
    }

    fn receive(&mut self, timeout_ms: u64) -> Vec<u8> {
        read_fd(self.port.as_raw_fd(), timeout_ms)
    }

    fn act(&mut self, word: &str, arg: &str, line: usize) {
        match word {
            "power-cycle" => power_cycle(&self.sim.instance),
            _ => panic!("transcript line {line}: unknown step `! {word} {arg}`"),
        }
    }
}

/// Power-cycles the simulated board (`rig/sim/control`), and waits until its truth says the
/// `X` latch is released (the request is acted on asynchronously).
fn power_cycle(instance: &str) {
    let inst = Instance::new(instance).expect("instance");
    let bus = Bus::open(&inst, "rig-golden-test").expect("bus");
    let truth = bus.subscriber::<Truth>(64).expect("truth subscriber");
    request(&bus, sim_action::POWER_CYCLE, 0).expect("power-cycle request");
    let released = rig_testkit::wait_for(Duration::from_secs(5), || {
        let mut released = false;
        truth.drain(|t| released |= t.stopped == 0);
        released.then_some(())
    });
    assert!(
        released.is_some(),
        "the board did not power-cycle within 5 s"
    );
}

/// Commands, echoes, the link test, bad input, the stream line and the `X` latch
/// (`tests/golden/board_lockstep.txt`), lock-step so that every stream line is fixed, with a
/// long lock-step time-out so that a test slowed down by the host never lets time move on.
#[test]
fn the_board_answers_as_the_transcript_says() {
    let steps = transcript::load("board_lockstep.txt");
    let mut board = Board::start(
        "lockstep",
        &[
            "--lockstep",
            "--lock-step-timeout-ms",
            "60000",
            "--initial",
            "0,0",
            "--no-noise",
        ],
    );
    play(&steps, Under::Board, &mut board);
}

/// `X` holds until the board is power-cycled, then commands are obeyed again
/// (`tests/golden/board_power_cycle.txt`); real time, as lock-step refuses board faults.
#[test]
fn x_holds_until_the_board_is_power_cycled() {
    let steps = transcript::load("board_power_cycle.txt");
    let mut board = Board::start("power", &["--realtime", "--initial", "0,0", "--no-noise"]);
    play(&steps, Under::Board, &mut board);
}
