//! `rig-io`: the only process that touches the board's serial port, and the motor's last line
//! of defence (`docs/PROTOCOL.md`, `docs/DESIGN.md` "Timing" and "Safety").
//!
//! - [`protocol`]: the board protocol as pure byte-level code (framer, parsers, encoders,
//!   board-time bookkeeping), shared with the simulated board in `rig-simplant`;
//! - [`link`]: the per-frame logic — frames to SI measurements, actuations to `$I`/`$F`, the
//!   deadline and silent-board watchdogs, e-stop — as a state machine tests drive directly;
//! - the serial port itself is `rig_port` (shared with `rig up`, which may hand it over);
//! - [`standby`]: when the standby `rig-io` of `rig up --standby` takes the port over;
//! - [`process`]: the `rig-io` process joining them to the bus, with port-loss recovery.

pub mod link;
pub mod process;
pub mod standby;
/// The board protocol, shared with the simulated board (crate `rig-protocol`).
pub use rig_protocol as protocol;
