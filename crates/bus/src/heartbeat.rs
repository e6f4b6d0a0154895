//! Heartbeats: every process says it is alive on `rig/heartbeat` at the rig file's
//! `timing.heartbeat_period_ms` (the supervisor's liveness time-out is several of these).

use crate::bus::{Bus, BusError, Pub};
use crate::clock::now_ns;
use crate::msg::{Heartbeat, ProcessKind};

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
    /// `period_ms`: the rig file's `timing.heartbeat_period_ms` (at least 1 ms); `replica`:
    /// which instance of a standby pair (0 without standby).
    pub fn new(
        bus: &Bus,
        process: ProcessKind,
        replica: u8,
        period_ms: u32,
    ) -> Result<Self, BusError> {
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
                replica,
                ..Default::default()
            },
            next_ns: now,
            period_ns: period_ms.max(1) as u64 * 1_000_000,
        })
    }

    /// Stamps the start time (`Heartbeat::t_start_ns`) now: a process calls it once its inputs
    /// are open, so that `rig replay` feeds it what it could have seen (a reader sees nothing
    /// published before it was made).
    pub fn mark_start(&mut self) {
        self.beat.t_start_ns = now_ns();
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
        self.beat.allocations = crate::alloc::allocations().unwrap_or(crate::msg::NOT_COUNTED);
        let _ = self.publisher.send(&self.beat);
    }
}
