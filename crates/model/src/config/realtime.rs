//! `[realtime]`: scheduling requests.

use serde::{Deserialize, Serialize};

use super::{Checker, ProcessName};

/// `[realtime.priority]`: SCHED_FIFO priority per process (1–99; 0 = normal scheduling;
/// absent = `base_priority`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessPriorities {
    /// `rig-io`.
    pub io: Option<u8>,
    /// `rig-estimator`.
    pub estimator: Option<u8>,
    /// `rig-controller`.
    pub controller: Option<u8>,
    /// `rig-supervisor`.
    pub supervisor: Option<u8>,
    /// `rig-logger`.
    pub logger: Option<u8>,
    /// `rig-simplant`.
    pub simplant: Option<u8>,
}

/// `[realtime]`: scheduling requests (refused requests are reported once and ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// Request real-time scheduling at all.
    pub enabled: bool,
    /// SCHED_FIFO priority for processes not listed in `[realtime.priority]`, 1–99.
    pub base_priority: u8,
    /// Per-process overrides.
    #[serde(default)]
    pub priority: ProcessPriorities,
    /// CPUs to pin every process to (empty = no pinning).
    #[serde(default)]
    pub cpu_affinity: Vec<usize>,
    /// Lock all memory (mlockall) to avoid page faults.
    pub mlockall: bool,
    /// Hold `/dev/cpu_dma_latency` (PM QoS) at `cpu_dma_latency_us` while the stack runs, as
    /// cyclictest does: idle-state exits otherwise cost every wake-up of the chain.
    #[serde(default = "yes")]
    pub pm_qos: bool,
    /// The CPU wake-up latency bound `rig up` holds, µs (0: no idle state deeper than polling).
    #[serde(default)]
    pub cpu_dma_latency_us: u32,
}

fn yes() -> bool {
    true
}

impl RealtimeConfig {
    /// The PM QoS bound `rig up` should hold, µs, or None for none.
    pub fn pm_qos_bound_us(&self) -> Option<u32> {
        (self.enabled && self.pm_qos).then_some(self.cpu_dma_latency_us)
    }

    /// The SCHED_FIFO priority a process should request, or None for normal scheduling.
    pub fn priority_for(&self, p: ProcessName) -> Option<u8> {
        if !self.enabled {
            return None;
        }
        let pr = &self.priority;
        let v = match p {
            ProcessName::Io => pr.io,
            ProcessName::Estimator => pr.estimator,
            ProcessName::Controller => pr.controller,
            ProcessName::Supervisor => pr.supervisor,
            ProcessName::Logger => pr.logger,
            ProcessName::Simplant => pr.simplant,
        }
        .unwrap_or(self.base_priority);
        (v > 0).then_some(v)
    }
}

impl RealtimeConfig {
    pub(super) fn check(&self, v: &mut Checker) {
        let rt = self;
        v.urange("realtime.base_priority", rt.base_priority as u64, 1, 99);
        let pr = &rt.priority;
        for (name, val) in [
            ("io", pr.io),
            ("estimator", pr.estimator),
            ("controller", pr.controller),
            ("supervisor", pr.supervisor),
            ("logger", pr.logger),
            ("simplant", pr.simplant),
        ] {
            if let Some(x) = val {
                v.urange(&format!("realtime.priority.{name}"), x as u64, 0, 99);
            }
        }
        // Above 2e9 the kernel's s32 means "no bound".
        v.urange(
            "realtime.cpu_dma_latency_us",
            u64::from(rt.cpu_dma_latency_us),
            0,
            2_000_000_000,
        );
        for (i, c) in rt.cpu_affinity.iter().enumerate() {
            v.urange(&format!("realtime.cpu_affinity[{i}]"), *c as u64, 0, 1023);
        }
    }
}
