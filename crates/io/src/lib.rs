//! `rig-io`: the only process that touches the board's serial port, and the motor's last line
//! of defence (`shared/PROTOCOL.md`, DESIGN.md "Timing" and "Safety").
//!
//! - [`protocol`]: the board protocol as pure byte-level code (framer, parsers, encoders,
//!   board-time bookkeeping), shared with the simulated board in `rig-simplant`;
//! - [`link`]: the per-frame logic — frames to SI measurements, actuations to `$I`/`$F`, the
//!   deadline and silent-board watchdogs, e-stop — as a state machine tests drive directly;
//! - [`port`]: the serial port (`serialport`, 8N1, non-blocking raw descriptor);
//! - [`process`]: the `rig-io` process joining them to the bus, with port-loss recovery.

pub mod link;
pub mod port;
pub mod process;
pub mod protocol;
