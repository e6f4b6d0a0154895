//! A stack from the outside: start and supervise its processes ([`up::Launcher`], `rig up`),
//! run one from inside another program ([`stack::StackRun`], for the harness and the tests),
//! send it operator requests ([`operator`], `rig arm` / `disarm` / `estop`) and remove what
//! killed processes left behind ([`clean`], `rig clean`, private instances).
//!
//! The `rig` command (root package) and the evaluation harness (`rig-harness`) both build on
//! it; neither depends on the other through it.

pub mod clean;
pub mod operator;
pub mod stack;
pub mod up;
