//! Heartbeats: every process says it is alive on `rig/heartbeat`, every 20 ms by default
//! (the rig file's `timing.heartbeat_period_ms` through [`HeartbeatSender::set_period_ms`]).

use crate::bus::{Bus, BusError, Pub};
use crate::clock::now_ns;
use crate::msg::{Heartbeat, ProcessKind};

/// Default heartbeat period, ns. The supervisor's liveness time-out must be several of these.
pub const HEARTBEAT_PERIOD_NS: u64 = 20_000_000;

/// Environment variable through which `rig up` tells a process how often it was restarted.
pub const RESTART_COUNT_ENV: &str = "RIG_RESTART_COUNT";

/// Sends this process's heartbeat when due.
pub struct HeartbeatSender {
    publisher: Pub<Heartbeat>,
    beat: Heartbeat,
    next_ns: u64,
    period_ns: u64,
}

impl HeartbeatSender {
    pub fn new(bus: &Bus, process: ProcessKind) -> Result<Self, BusError> {
        let restarts = std::env::var(RESTART_COUNT_ENV)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        let now = now_ns();
        Ok(Self {
            publisher: bus.publisher::<Heartbeat>()?,
            beat: Heartbeat {
                t_start_ns: now,
                pid: std::process::id(),
                restarts,
                process: process as u8,
                ..Default::default()
            },
            next_ns: now,
            period_ns: HEARTBEAT_PERIOD_NS,
        })
    }

    /// Sets the period (from the rig file), at least 1 ms.
    pub fn set_period_ms(&mut self, ms: u32) {
        self.period_ns = ms.max(1) as u64 * 1_000_000;
    }

    /// Nanoseconds until the next beat is due.
    pub fn due_in_ns(&self, now: u64) -> u64 {
        self.next_ns.saturating_sub(now)
    }

    /// Sends a beat if one is due. `state` is process-specific (see [`Heartbeat::state`]).
    pub fn tick(&mut self, now: u64, cycles: u64, last_seq: u64, state: u8) {
        if now < self.next_ns {
            return;
        }
        self.next_ns = now + self.period_ns;
        self.beat.t_ns = now_ns();
        self.beat.cycles = cycles;
        self.beat.last_seq = last_seq;
        self.beat.state = state;
        let _ = self.publisher.send(&self.beat);
    }
}
