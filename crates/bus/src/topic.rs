//! Service names and per-topic settings, in one place so that every process opens each service
//! with identical parameters (iceoryx2 refuses to open a service whose settings differ).

use crate::msg::*;
use iceoryx2::prelude::ZeroCopySend;

/// A message type bound to its service.
pub trait Topic: ZeroCopySend + Copy + core::fmt::Debug + 'static {
    /// Service name, e.g. `rig/measurement`.
    const NAME: &'static str;
    /// Samples a late subscriber receives on connecting.
    const HISTORY: usize = 0;
    /// Largest per-subscriber buffer anyone may ask for (the logger asks for the most).
    const MAX_BUFFER: usize = 256;
    /// Publishers allowed at once. Slack above 1 absorbs ports of killed processes until their
    /// node is cleaned up.
    const MAX_PUBLISHERS: usize = 4;
}

impl Topic for Measurement {
    const NAME: &'static str = "rig/measurement";
}
impl Topic for State {
    const NAME: &'static str = "rig/state";
}
impl Topic for Command {
    const NAME: &'static str = "rig/command";
}
impl Topic for Actuation {
    const NAME: &'static str = "rig/actuation";
}
impl Topic for SafetyEvent {
    const NAME: &'static str = "rig/safety";
    const HISTORY: usize = 4;
    const MAX_BUFFER: usize = 64;
}
impl Topic for OperatorRequest {
    const NAME: &'static str = "rig/operator";
    const MAX_BUFFER: usize = 16;
    const MAX_PUBLISHERS: usize = 8;
}
impl Topic for Truth {
    const NAME: &'static str = "rig/truth";
}
impl Topic for Heartbeat {
    const NAME: &'static str = "rig/heartbeat";
    const MAX_BUFFER: usize = 128;
    const MAX_PUBLISHERS: usize = 24;
}
impl Topic for IoStatus {
    const NAME: &'static str = "rig/io/status";
    const HISTORY: usize = 1;
    const MAX_BUFFER: usize = 16;
}
impl Topic for Lifecycle {
    const NAME: &'static str = "rig/lifecycle";
    const HISTORY: usize = 8;
    const MAX_BUFFER: usize = 64;
}
impl Topic for SimControl {
    const NAME: &'static str = "rig/sim/control";
    const MAX_BUFFER: usize = 16;
    const MAX_PUBLISHERS: usize = 8;
}
impl Topic for LatencySnapshot {
    /// Placeholder: latency services are per process, see [`latency_service`].
    const NAME: &'static str = "rig/latency";
    const HISTORY: usize = 4;
    const MAX_BUFFER: usize = 16;
    const MAX_PUBLISHERS: usize = 2;
}

/// Service name of a process's latency snapshots: `rig/latency/<process>`.
pub fn latency_service(process: ProcessKind) -> String {
    format!("rig/latency/{}", process.name())
}

/// Every fixed service, for `rig up` (which creates and holds them) and `rig clean`.
pub const FIXED_SERVICES: [&str; 11] = [
    Measurement::NAME,
    State::NAME,
    Command::NAME,
    Actuation::NAME,
    SafetyEvent::NAME,
    OperatorRequest::NAME,
    Truth::NAME,
    Heartbeat::NAME,
    IoStatus::NAME,
    Lifecycle::NAME,
    SimControl::NAME,
];
