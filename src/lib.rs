//! The `rig` command: launcher with respawn, operator commands, status and latency reports.
//! `main.rs` only parses the command line; everything is here so tests can drive it.

pub mod bench;
pub mod chaos;
pub mod clean;
pub mod ktrace;
pub mod logtools;
pub mod operator;
pub mod probe;
pub mod scenario;
pub mod sim;
pub mod stack;
pub mod status;
pub mod top;
pub mod up;
