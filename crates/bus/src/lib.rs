//! `rig-bus`: the contract between the processes of a `rig` stack.
//!
//! - [`msg`]: every message type, fixed-size `#[repr(C)]`, defined once;
//! - [`topic`]: service names and the settings each service is opened with;
//! - [`bus`]: node setup with dead-node cleanup, typed publish/subscribe with event wake-up;
//! - [`instance`]: isolation of stacks that share a machine;
//! - [`latency`], [`heartbeat`], [`stall`]: per-cycle latency histograms, liveness, stalls;
//! - [`params`]: run-time parameters (`rig param`, Foxglove's Parameters panel);
//! - [`estop`]: the durable e-stop record of an instance;
//! - [`rt`], [`shutdown`], [`poll`], [`clock`]: real-time setup, signals, waiting, time;
//! - [`pm_qos`]: holding the CPUs out of slow idle states while the stack runs;
//! - [`args`]: command-line value parsers shared by every process and the launcher;
//! - [`error`]: the one error type of the processes ([`Error`], [`Result`]).

pub mod alloc;
pub mod args;
pub mod bus;
pub mod clock;
pub mod error;
pub mod estop;
pub mod heartbeat;
pub mod instance;
pub mod latency;
pub mod msg;
pub mod params;
pub mod pm_qos;
pub mod poll;
pub mod process;
pub mod rt;
pub mod shutdown;
pub mod sim_control;
pub mod stall;
pub mod standby;
pub mod topic;

pub use bus::{Bus, BusError, Pub, Sub};
pub use clock::now_ns;
pub use error::{Context, Error, Result};
pub use instance::Instance;
pub use msg::*;
pub use shutdown::Shutdown;
pub use topic::Topic;
