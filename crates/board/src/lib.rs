//! `rig-board`: the board as the PC sees it (docs/PROTOCOL.md), a leaf shared by the
//! simulator process and the tests of `rig-io`, so that neither process crate depends on the
//! other.
//!
//! * [`board`] — the board firmware as a pure state machine (commands, echoes, stream lines).
//! * [`pty`] — the pseudo-terminal, the stable symlink, and the wire's clock ([`pty::Pacer`]).
//! * [`board_loop`] — the real-time loop: board + pty + pacing on CLOCK_MONOTONIC, with a
//!   [`board_loop::PlantHook`] for whatever stands behind the board (the simulator's plant,
//!   or a test's fixed readings).
//! * [`client`] — a minimal PC side (raw pty, line reader) for tests and tools.

pub mod board;
pub mod board_loop;
pub mod client;
pub mod pty;
