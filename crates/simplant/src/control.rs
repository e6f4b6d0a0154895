//! Faults the simulated board acts out on request: `rig/sim/control` ([`SimControl`]).
//!
//! A tool (a test, `rig chaos`, an operator's command) calls [`request`]; `rig-simplant` in real
//! time acts on each request id once, within a few ms ([`crate::process`] says how):
//!
//! * [`sim_action::POWER_CYCLE`]: the board browns out and restarts while its USB adapter stays
//!   up: duty 0, streaming off, `X` released, its queues lost, its millisecond clock and its
//!   encoder count back to 0. The pty stays; the plant keeps moving.
//! * [`sim_action::UNPLUG`] for `duration_ms` (clamped to [`UNPLUG_MIN_MS`]..=[`UNPLUG_MAX_MS`]):
//!   the port disappears (pty closed, the link removed) and comes back at the same link
//!   afterwards. The board keeps running with its duty; what it sends meanwhile is lost;
//!   `rig/truth` says `linked = 0`.
//!
//! Lock-step mode does not act them out (a line on stderr says so): a fault at a wall-clock
//! moment would break the run's repeatability.

use rig_bus::msg::sim_action;

pub use rig_bus::sim_control::{request, REQUEST_LINGER_MS, REQUEST_RESEND_MS};

/// Shortest unplug, ms.
pub const UNPLUG_MIN_MS: u32 = 10;
/// Longest unplug, ms.
pub const UNPLUG_MAX_MS: u32 = 10_000;

/// An unplug duration as the simulator applies it.
pub fn clamp_unplug_ms(duration_ms: u32) -> u32 {
    duration_ms.clamp(UNPLUG_MIN_MS, UNPLUG_MAX_MS)
}

/// Name of a [`sim_action`] code, for messages.
pub fn action_name(action: u8) -> &'static str {
    match action {
        sim_action::POWER_CYCLE => "power cycle",
        sim_action::UNPLUG => "unplug",
        sim_action::RESET => "reset",
        _ => "unknown action",
    }
}

/// How many request ids [`RecentIds`] remembers.
pub const RECENT_IDS: usize = 32;

/// The last [`RECENT_IDS`] request ids acted on, so each is acted on once. Fixed size, no
/// allocation.
#[derive(Debug, Clone)]
pub struct RecentIds {
    ids: [u64; RECENT_IDS],
    next: usize,
    len: usize,
}

impl Default for RecentIds {
    fn default() -> Self {
        Self::new()
    }
}

impl RecentIds {
    /// Nothing seen yet.
    pub fn new() -> Self {
        Self {
            ids: [0; RECENT_IDS],
            next: 0,
            len: 0,
        }
    }

    /// Whether `id` is new (and remembers it); `false` for a repeat.
    pub fn first_time(&mut self, id: u64) -> bool {
        if self.ids[..self.len].contains(&id) {
            return false;
        }
        self.ids[self.next] = id;
        self.next = (self.next + 1) % RECENT_IDS;
        self.len = (self.len + 1).min(RECENT_IDS);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeats_are_recognised() {
        let (a, b) = (17, 23);
        let mut seen = RecentIds::new();
        assert!(seen.first_time(a));
        assert!(!seen.first_time(a));
        assert!(seen.first_time(b));
        for i in 0..RECENT_IDS as u64 {
            assert!(seen.first_time(1000 + i));
        }
        // `a` has been forgotten after RECENT_IDS newer ones.
        assert!(seen.first_time(a));
        assert!(!seen.first_time(1000 + RECENT_IDS as u64 - 1));
    }

    #[test]
    fn unplug_is_clamped() {
        assert_eq!(clamp_unplug_ms(0), UNPLUG_MIN_MS);
        assert_eq!(clamp_unplug_ms(300), 300);
        assert_eq!(clamp_unplug_ms(u32::MAX), UNPLUG_MAX_MS);
        assert_eq!(action_name(sim_action::UNPLUG), "unplug");
    }
}
