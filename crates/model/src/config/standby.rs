//! `[standby]` (optional): hot standby, a second instance of the estimator, the controller and
//! the supervisor that takes over without a lost frame (docs/STANDBY.md).

use serde::{Deserialize, Serialize};

use super::Checker;

/// `[standby]`: hot standby instances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StandbyConfig {
    /// Run two instances of the estimator, the controller and the supervisor (`rig up
    /// --standby` turns it on for one run).
    pub enabled: bool,
    /// Frames in a row a (re)started instance must agree with its running peer before its
    /// outputs are used (its filters and modes are then the peer's).
    pub join_frames: u32,
    /// How long rig-io waits, after the first supervisor's answer for a frame, for the
    /// other's, µs: the safer of the two is applied. A supervisor that does not answer in time
    /// is left out until it answers again.
    pub vote_wait_us: u32,
    /// Also a standby `rig-io`, which takes the port over when the active one stops reading
    /// it. Off by default: on a 2-core machine its needless takeovers (a host stall of the
    /// active one's CPU past 2.5 stream periods) each restart a process, which costs the
    /// chain frames (docs/STANDBY.md "rig-io").
    pub io: bool,
}

impl Default for StandbyConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            join_frames: 50,
            vote_wait_us: 300,
            io: false,
        }
    }
}

impl StandbyConfig {
    pub(super) fn check(&self, v: &mut Checker, actuation_deadline_us: u32) {
        v.urange("standby.join_frames", self.join_frames as u64, 1, 100_000);
        v.urange(
            "standby.vote_wait_us",
            self.vote_wait_us as u64,
            1,
            (actuation_deadline_us / 2).max(1) as u64,
        );
    }
}
