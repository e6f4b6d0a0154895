//! `rig-supervisor`: the safety state machine between the controller and `rig-io`.
//!
//! [`machine::Supervisor`] is a plain struct driven by message callbacks and a clock, so every
//! transition can be unit-tested without shared memory; [`process`] wraps it in the event loop.

pub mod machine;
pub mod process;
