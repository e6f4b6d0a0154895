//! `rig-logger`: every topic of a rig stack into MCAP files that Foxglove reads, safe against
//! crashes, plus the tools that read them back (`rig log info|recover|csv`, `rig plot`).
//!
//! - [`logger`]: the process — a wake-up thread draining shared memory into a bounded queue,
//!   and a writer thread doing serialisation, compression and file I/O;
//! - [`queue`]: the fixed-capacity hand-over between the two;
//! - [`schema`]: JSON encoding and JSON Schema of each message (and why JSON);
//! - [`sink`]: MCAP files, channels, metadata, flushing, rotation, file names;
//! - [`read`]: lenient reading of complete or crash-truncated files;
//! - [`decode`]: the messages back from their JSON (`rig replay`);
//! - [`tools`], [`plot`]: `info`, `recover`, `csv`, `plot`.

pub mod decode;
pub mod logger;
pub mod plot;
pub mod queue;
pub mod read;
pub mod schema;
pub mod sink;
pub mod tools;

pub use logger::{run, LoggerOptions};
