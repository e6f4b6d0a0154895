//! `rig-simplant`: the simulated rig — plant physics, sensor and motor models, and an
//! emulation of the board (`docs/PROTOCOL.md`) over a pseudo-terminal, so that `rig-io`
//! cannot tell it from the real board.
//!
//! * [`board`], [`pty`], [`board_loop`], [`client`] — the board's state machine, the
//!   pseudo-terminal and the wire's clock, the real-time loop, a minimal PC side: from the
//!   `rig-board` crate, which `rig-io`'s tests use too.
//! * [`lockstep`] — the lock-step loop: simulated time advances only with the PC's answers,
//!   so runs repeat bit for bit.
//! * [`physics`], [`sensors`] — the plant (RK4, held duty, backlash, pushes, stops) and the
//!   raw counts (`rig-sim`'s sensor model, the one the in-process closed loop uses,
//!   re-exported here); [`hook`] joins them into the loops' [`board_loop::PlantHook`] and
//!   produces the truth ([`rig_bus::msg::Truth`]).
//! * [`process`], [`cli`] — the `rig-simplant` process; [`check`] the in-process sanity check
//!   against an LQR; [`bench`] the lock-step benchmark;
//!   [`control`] asks a running simulator to act out a board fault (power cycle, unplug).

pub mod bench;
pub mod check;
pub mod cli;
pub mod control;
pub mod hook;
pub mod lockstep;
pub mod physics;
pub mod process;
/// The board, its loop, the pty and the PC-side client live in the `rig-board` leaf (shared
/// with `rig-io`'s tests); re-exported under their old paths.
pub use rig_board::{board, board_loop, client, pty};
pub use rig_sim::sensors;
