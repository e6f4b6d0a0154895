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

/// `impl Topic` for each message type of a fixed service: its name, and the settings that
/// differ from the trait's defaults; and [`FIXED_SERVICES`], the list of them all.
macro_rules! fixed_topics {
    ($($ty:ident: $name:literal $(, $setting:ident = $value:expr)*;)*) => {
        $(impl Topic for $ty {
            const NAME: &'static str = $name;
            $(const $setting: usize = $value;)*
        })*

        /// Every fixed service, for `rig up` (which creates and holds them) and `rig clean`.
        pub const FIXED_SERVICES: [&str; [$($name),*].len()] = [$($name),*];
    };
}

/// Buffer of the per-frame topics' slowest reader, the logger (it drains every 20 ms, faster
/// while a buffer fills): 1024
/// frames are 4 s at 250 Hz and 128 ms of a lock-step run at 8000 frames/s on a busy machine,
/// where 256 lost frames and left logs that `rig replay` could not reproduce.
const FRAME_BUFFER: usize = 1024;

fixed_topics! {
    Measurement: "rig/measurement", MAX_BUFFER = FRAME_BUFFER;
    State: "rig/state", MAX_BUFFER = FRAME_BUFFER;
    Command: "rig/command", MAX_BUFFER = FRAME_BUFFER;
    Actuation: "rig/actuation", MAX_BUFFER = FRAME_BUFFER;
    SafetyEvent: "rig/safety", HISTORY = 4, MAX_BUFFER = 64;
    OperatorRequest: "rig/operator", MAX_BUFFER = 16, MAX_PUBLISHERS = 8;
    Truth: "rig/truth", MAX_BUFFER = FRAME_BUFFER;
    Heartbeat: "rig/heartbeat", MAX_BUFFER = 128, MAX_PUBLISHERS = 24;
    IoStatus: "rig/io/status", HISTORY = 1, MAX_BUFFER = 16;
    Lifecycle: "rig/lifecycle", HISTORY = 8, MAX_BUFFER = 64;
    SimControl: "rig/sim/control", MAX_BUFFER = 16, MAX_PUBLISHERS = 8;
    ParamRequest: "rig/param/request", MAX_BUFFER = 16, MAX_PUBLISHERS = 8;
    // Late subscribers (the logger, the bridge, `rig top`) get the recent changes.
    ParamEvent: "rig/params", HISTORY = 16, MAX_BUFFER = 64, MAX_PUBLISHERS = 8;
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
