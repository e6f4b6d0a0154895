//! `[timing]`: per-cycle deadlines and liveness timing.

use serde::{Deserialize, Serialize};

use super::{Checker, LinkConfig};

/// `[timing]`: per-cycle deadlines and liveness timing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    /// The actuation must reach `rig-io` this long after the frame's receive time, µs
    /// (< period, leaving room for the answer's bytes on the wire).
    pub actuation_deadline_us: u32,
    /// `rig-io`'s last-line watchdog: zero duty when no fresh actuation for this long, ms.
    pub io_watchdog_ms: u32,
    /// Every process publishes a heartbeat at this period, ms.
    pub heartbeat_period_ms: u32,
    /// A process whose heartbeat is older than this is considered dead, ms.
    pub heartbeat_timeout_ms: u32,
}

impl TimingConfig {
    /// The deadline and the watchdog are checked against `[link]`'s period and answer time.
    pub(super) fn check(&self, v: &mut Checker, link: &LinkConfig) {
        let t = self;
        let l = link;
        let period_us = l.stream_period_us as f64;
        let dl = t.actuation_deadline_us as f64;
        if !(dl > 0.0 && dl < period_us) {
            v.err(
                "timing.actuation_deadline_us",
                format!(
                    "must be > 0 and < link.stream_period_us ({}), got {}",
                    l.stream_period_us, t.actuation_deadline_us
                ),
            );
        } else if l.baud > 0 && dl + l.answer_time_us() > period_us {
            v.err(
                "timing.actuation_deadline_us",
                format!(
                    "must leave {:.0} us for the answer bytes before the next frame \
                     (<= {:.0}), got {}",
                    l.answer_time_us(),
                    period_us - l.answer_time_us(),
                    t.actuation_deadline_us
                ),
            );
        }
        let period_ms = period_us / 1000.0;
        if (t.io_watchdog_ms as f64) < period_ms || t.io_watchdog_ms > 1000 {
            v.err(
                "timing.io_watchdog_ms",
                format!(
                    "must be >= one stream period ({period_ms} ms) and <= 1000, got {}",
                    t.io_watchdog_ms
                ),
            );
        }
        v.urange(
            "timing.heartbeat_period_ms",
            t.heartbeat_period_ms as u64,
            1,
            10_000,
        );
        if t.heartbeat_timeout_ms <= t.heartbeat_period_ms || t.heartbeat_timeout_ms > 60_000 {
            v.err(
                "timing.heartbeat_timeout_ms",
                format!(
                    "must be > timing.heartbeat_period_ms ({}) and <= 60000, got {}",
                    t.heartbeat_period_ms, t.heartbeat_timeout_ms
                ),
            );
        }
    }
}
