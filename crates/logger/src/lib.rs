//! `rig-logger`: every topic of a rig stack into MCAP files that Foxglove reads, safe against
//! crashes. [`logger`] is the process: a wake-up thread draining shared memory into a bounded
//! queue, and a writer thread doing serialisation, compression and file I/O. The log format
//! itself (encoding, files, reading back, the log tools) is `rig-record`'s.

pub mod logger;

pub use logger::{run, LoggerOptions};
