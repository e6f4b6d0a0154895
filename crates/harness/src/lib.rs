//! The evaluation harness: whole stacks (every process, the simulated board) started in
//! private instances and measured, faulted or scored. The `rig` command dispatches to it:
//! `rig bench` ([`bench`], with the host [`probe`], the kernel trace [`ktrace`] and a
//! [`foxglove_client`] for its live-view A/B),
//! `rig chaos` ([`chaos`]) and `rig scenario` ([`scenario`]); each module owns its command-line
//! arguments and a `run` that prints the report and returns the exit code.

pub mod bench;
pub mod chaos;
pub mod foxglove_client;
pub mod keep_balance;
pub mod ktrace;
pub mod probe;
pub mod scenario;
