//! `[safety]`: limits enforced by the supervisor, and the stack's process names.

use serde::{Deserialize, Serialize};

use super::Checker;
use crate::calibration::{wrap_pi, MotorConfig};

/// The stack's processes, as named in `safety.required_processes` and `[realtime.priority]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProcessName {
    /// `rig-io`.
    Io,
    /// `rig-estimator`.
    Estimator,
    /// `rig-controller`.
    Controller,
    /// `rig-supervisor`.
    Supervisor,
    /// `rig-logger`.
    Logger,
    /// `rig-simplant`.
    Simplant,
}

/// `[safety]`: limits enforced by the supervisor (and torque again by `rig-io`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Output torque limit, N·m (gymnast 0.5 × 7.646 = 3.823). At most half the motor's stall
    /// torque, the rigs' rule, unless `torque_limit_above_half_stall` says otherwise.
    pub torque_limit_nm: f64,
    /// Allow a `torque_limit_nm` above half the stall torque (up to all of it): a deliberate
    /// choice, named, and said by `rig up` when the stack starts. Default false.
    #[serde(default)]
    pub torque_limit_above_half_stall: bool,
    /// Passive-joint mechanical stops at ±this, rad (IWIP 0.2); absent = none.
    #[serde(default)]
    pub mechanical_stop_rad: Option<f64>,
    /// Disarm when |passive angle| ≥ stop − margin, rad.
    #[serde(default)]
    pub stop_margin_rad: f64,
    /// Arming is allowed only with the passive angle in one of these `[min, max]` ranges, rad
    /// (an angle matches if it does modulo 2π).
    pub arm_passive_ranges_rad: Vec<[f64; 2]>,
    /// … and the passive joint's rate below this, rad/s.
    pub arm_max_rate_rad_s: f64,
    /// … and the actuated joint's rate below this, rad/s (default: `arm_max_rate_rad_s`).
    /// The IWIP's wheel spins fast while balancing, so its limit must be far wider.
    #[serde(default)]
    pub arm_max_active_rate_rad_s: Option<f64>,
    /// Disarm when the newest measurement is older than this, ms.
    pub stale_measurement_ms: u32,
    /// Disarm when the newest state estimate is older than this, ms.
    pub stale_state_ms: u32,
    /// Disarm after this many consecutive deadline misses. Also the stall limit: a process
    /// that wakes to a jump of more frames than this (or whose own loop stood still for
    /// longer) says it stalled, and the supervisor disarms.
    pub max_consecutive_deadline_misses: u32,
    /// Disarm when more than `max_misses_in_window` of the last `miss_window_frames` frames
    /// had no fresh command (a controller that answers only some frames), frames (≤ 1024).
    #[serde(default = "default_miss_window_frames")]
    pub miss_window_frames: u32,
    /// See `miss_window_frames`.
    #[serde(default = "default_max_misses_in_window")]
    pub max_misses_in_window: u32,
    /// Re-arm by itself after a process restart (simulator hot-restart tests only).
    #[serde(default)]
    pub auto_rearm: bool,
    /// Processes that must be alive to arm and stay armed.
    pub required_processes: Vec<ProcessName>,
}

fn default_miss_window_frames() -> u32 {
    50
}

fn default_max_misses_in_window() -> u32 {
    // 40 %: a controller that answers every other frame trips it; the sporadic misses of a
    // loaded machine (a frame superseded now and then) do not.
    20
}

/// Largest `safety.miss_window_frames` (the supervisor keeps the window in a fixed bit set).
pub const MAX_MISS_WINDOW_FRAMES: u32 = 1024;

impl SafetyConfig {
    /// The angle (rad) beyond which the supervisor disarms for the mechanical stops.
    pub fn stop_trip_rad(&self) -> Option<f64> {
        self.mechanical_stop_rad.map(|s| s - self.stop_margin_rad)
    }

    /// True if the passive angle (rad, any branch) and both rates (rad/s) allow arming.
    pub fn in_arm_envelope(&self, passive_rad: f64, rates_rad_s: [f64; 2]) -> bool {
        if !passive_rad.is_finite() || rates_rad_s.iter().any(|r| !r.is_finite()) {
            return false;
        }
        let active_max = self
            .arm_max_active_rate_rad_s
            .unwrap_or(self.arm_max_rate_rad_s);
        if rates_rad_s[0].abs() > self.arm_max_rate_rad_s || rates_rad_s[1].abs() > active_max {
            return false;
        }
        if let Some(trip) = self.stop_trip_rad() {
            if passive_rad.abs() >= trip {
                return false;
            }
        }
        self.arm_passive_ranges_rad.iter().any(|[lo, hi]| {
            let mid = 0.5 * (lo + hi);
            let a = mid + wrap_pi(passive_rad - mid);
            a >= *lo && a <= *hi
        })
    }
}

impl SafetyConfig {
    /// The torque limit is checked against `[motor]`'s stall torque.
    pub(super) fn check(&self, v: &mut Checker, motor: &MotorConfig) {
        let sf = self;
        let m = motor;
        if !(sf.torque_limit_nm > 0.0 && sf.torque_limit_nm <= m.stall_torque_nm) {
            v.err(
                "safety.torque_limit_nm",
                format!(
                    "must be > 0 and <= motor.stall_torque_nm ({}), got {}",
                    m.stall_torque_nm, sf.torque_limit_nm
                ),
            );
        } else if sf.torque_limit_nm > 0.5 * m.stall_torque_nm + 1e-9
            && !sf.torque_limit_above_half_stall
        {
            v.err(
                "safety.torque_limit_nm",
                format!(
                    "{} N·m is more than half of motor.stall_torque_nm ({} N·m), the rigs' rule; \
                     set safety.torque_limit_above_half_stall = true to allow it",
                    sf.torque_limit_nm,
                    0.5 * m.stall_torque_nm
                ),
            );
        }
        if let Some(stop) = sf.mechanical_stop_rad {
            v.pos_max("safety.mechanical_stop_rad", stop, std::f64::consts::PI);
            if !(sf.stop_margin_rad >= 0.0 && sf.stop_margin_rad < stop) {
                v.err(
                    "safety.stop_margin_rad",
                    format!(
                        "must be >= 0 and < safety.mechanical_stop_rad ({stop}), got {}",
                        sf.stop_margin_rad
                    ),
                );
            }
        } else {
            v.range("safety.stop_margin_rad", sf.stop_margin_rad, 0.0, 1.0);
        }
        if sf.arm_passive_ranges_rad.is_empty() {
            v.err(
                "safety.arm_passive_ranges_rad",
                "must list at least one [min, max]".into(),
            );
        }
        for (i, [lo, hi]) in sf.arm_passive_ranges_rad.iter().enumerate() {
            let k = format!("safety.arm_passive_ranges_rad[{i}]");
            if !(lo.is_finite() && hi.is_finite() && lo < hi && hi - lo <= std::f64::consts::TAU) {
                v.err(
                    &k,
                    format!("must be [min, max] with min < max, got [{lo}, {hi}]"),
                );
            } else if let Some(trip) = sf.stop_trip_rad() {
                if lo.abs() > trip || hi.abs() > trip {
                    v.err(
                        &k,
                        format!("must lie inside the stop trip angle ±{trip}, got [{lo}, {hi}]"),
                    );
                }
            }
        }
        v.pos_max("safety.arm_max_rate_rad_s", sf.arm_max_rate_rad_s, 1e3);
        if let Some(r) = sf.arm_max_active_rate_rad_s {
            v.pos_max("safety.arm_max_active_rate_rad_s", r, 1e4);
        }
        v.urange(
            "safety.stale_measurement_ms",
            sf.stale_measurement_ms as u64,
            1,
            10_000,
        );
        v.urange("safety.stale_state_ms", sf.stale_state_ms as u64, 1, 10_000);
        v.urange(
            "safety.max_consecutive_deadline_misses",
            sf.max_consecutive_deadline_misses as u64,
            1,
            100_000,
        );
        v.urange(
            "safety.miss_window_frames",
            sf.miss_window_frames as u64,
            1,
            MAX_MISS_WINDOW_FRAMES as u64,
        );
        if sf.max_misses_in_window >= sf.miss_window_frames {
            v.err(
                "safety.max_misses_in_window",
                format!(
                    "must be below safety.miss_window_frames ({}), got {}",
                    sf.miss_window_frames, sf.max_misses_in_window
                ),
            );
        }
        for (i, p) in sf.required_processes.iter().enumerate() {
            if sf.required_processes[..i].contains(p) {
                v.err(
                    &format!("safety.required_processes[{i}]"),
                    format!("{p:?} listed twice"),
                );
            }
        }
    }
}
