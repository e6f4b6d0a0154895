//! The `rig` command: the operator's subcommands ([`command`], one module each, dispatched by
//! `main.rs`), the views they print ([`status`], [`top`]) and the log tools' wording
//! ([`logtools`]). Starting and operating a stack is `rig-launch` (`crates/launch`); the
//! evaluation harness (bench, chaos, scenario) is `rig-harness` (`crates/harness`).

pub mod command;
pub mod logtools;
pub mod status;
pub mod top;
