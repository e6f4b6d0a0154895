//! `rig-simplant`: the simulated rig — plant physics, sensor and motor models, and an
//! emulation of the board (`docs/PROTOCOL.md`) over a pseudo-terminal, so that `rig-io`
//! cannot tell it from the real board.
//!
//! * [`board`] — the board firmware as a pure state machine (commands, echoes, stream lines).
//! * [`pty`] — the pseudo-terminal, the stable symlink, and the wire's clock ([`pty::Pacer`]).
//! * [`board_loop`] — the real-time loop: board + pty + pacing on CLOCK_MONOTONIC.
//! * [`lockstep`] — the lock-step loop: simulated time advances only with the PC's answers,
//!   so runs repeat bit for bit.
//! * [`physics`], [`sensors`] — the plant (RK4, held duty, backlash, pushes, stops) and the
//!   raw counts (`rig-sim`'s sensor model, the one the in-process closed loop uses,
//!   re-exported here); [`hook`] joins them into the loops' [`board_loop::PlantHook`] and
//!   produces the truth ([`rig_bus::msg::Truth`]).
//! * [`process`], [`cli`] — the `rig-simplant` process; [`check`] the in-process sanity check
//!   against an LQR; [`bench`] the lock-step benchmark; [`client`] a minimal PC side;
//!   [`control`] asks a running simulator to act out a board fault (power cycle, unplug).

pub mod bench;
pub mod board;
pub mod board_loop;
pub mod check;
pub mod cli;
pub mod client;
pub mod control;
pub mod hook;
pub mod lockstep;
pub mod physics;
pub mod process;
pub mod pty;
pub use rig_sim::sensors;
