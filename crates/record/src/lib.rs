//! `rig-record`: the MCAP log of a rig stack, which Foxglove reads: how each bus message is
//! encoded and written, and how a log (complete or cut off by a crash) is read back. The
//! logger process (`rig-logger`) writes with it; `rig log`, `rig plot`, `rig replay`,
//! `rig identify`, the Foxglove bridge and the tests read with it.
//!
//! - [`queue`]: the fixed-capacity hand-over between a wake-up thread and a writer thread;
//! - [`schema`]: JSON encoding and JSON Schema of each message (and why JSON);
//! - [`sink`]: MCAP files, channels, metadata, flushing, rotation, file names;
//! - [`read`]: lenient reading of complete or crash-truncated files;
//! - [`decode`]: the messages back from their JSON;
//! - [`recording`]: a run's messages back as typed vectors (`rig replay`, scoring);
//! - [`tools`], [`plot`]: `info`, `recover`, `csv`, `plot`.

pub mod decode;
pub mod plot;
pub mod queue;
pub mod read;
pub mod recording;
pub mod schema;
pub mod sink;
pub mod tools;

pub use recording::Recording;
