//! The record of a closed-loop run, one [`Sample`] per stream frame, and the scores the tests
//! and `rig scenario` take of it (time to balance, overshoot, settling, torque total
//! variation). The in-process loop ([`crate::closed_loop::run`]) and the whole stack (`rig
//! scenario`, from `rig/truth`) fill the same record. Units: s, rad, rad/s, N·m.

use rig_bus::msg::{ControllerMode, State as BusState};
use rig_model::calibration::wrap_pi;
use rig_model::sim::State;

/// One frame of a run.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Frame time, s.
    pub t: f64,
    /// True state at the frame.
    pub truth: State,
    /// What the controller was given.
    pub est: BusState,
    /// Torque applied over the following period, N·m.
    pub tau: f64,
    /// Torque requested by the controller (before clamping and quantisation), N·m.
    pub tau_request: f64,
    /// [`ControllerMode`] code.
    pub mode: u8,
    /// The controller's signals.
    pub signals: [f64; 6],
}

/// The recorded run.
#[derive(Debug, Clone)]
pub struct Trace {
    /// Stream period, s.
    pub period_s: f64,
    /// One sample per frame.
    pub samples: Vec<Sample>,
}

impl Trace {
    /// Largest |applied τ|, N·m.
    pub fn max_abs_tau(&self) -> f64 {
        self.samples.iter().map(|s| s.tau.abs()).fold(0.0, f64::max)
    }

    /// Largest |true passive angle| (θ or q1), rad.
    pub fn max_abs_passive(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| s.truth.q[0].abs())
            .fold(0.0, f64::max)
    }

    /// Largest |applied τ| from time `t0` on, N·m.
    pub fn max_abs_tau_after(&self, t0: f64) -> f64 {
        self.samples
            .iter()
            .filter(|s| s.t >= t0)
            .map(|s| s.tau.abs())
            .fold(0.0, f64::max)
    }

    /// Total variation of the applied torque per second over [t0, end), N·m/s.
    pub fn torque_tv_per_s(&self, t0: f64) -> f64 {
        let s: Vec<&Sample> = self.samples.iter().filter(|s| s.t >= t0).collect();
        if s.len() < 2 {
            return 0.0;
        }
        let tv: f64 = s.windows(2).map(|w| (w[1].tau - w[0].tau).abs()).sum();
        tv / (s[s.len() - 1].t - s[0].t)
    }

    /// Gymnast: the first time from which the true state stays within `tol_theta` (rad) of
    /// the handstand with |φ| < `tol_phi` (rad), in balance mode, for `hold_s` (s) — and to the
    /// end of the run. None if never.
    pub fn gymnast_time_to_balance(
        &self,
        tol_theta: f64,
        tol_phi: f64,
        hold_s: f64,
    ) -> Option<f64> {
        let ok = |s: &Sample| {
            wrap_pi(s.truth.q[0] - std::f64::consts::PI).abs() < tol_theta
                && s.truth.q[1].abs() < tol_phi
                && s.mode == ControllerMode::Balance as u8
        };
        // Last failing sample; balanced from the one after it to the end.
        let last_bad = self.samples.iter().rposition(|s| !ok(s));
        let start = match last_bad {
            None => 0,
            Some(i) => i + 1,
        };
        let first = self.samples.get(start)?;
        let end = self.samples.last()?.t;
        (end - first.t >= hold_s).then_some(first.t)
    }

    /// Step-response figures of the error signal `err(sample)` relative to its initial value e0:
    /// (overshoot as a fraction of |e0| — the largest excursion past zero, settling time to the
    /// ±`band`·|e0| band, s).
    pub fn step_figures(&self, err: impl Fn(&Sample) -> f64, band: f64) -> (f64, f64) {
        let e0 = self.samples.first().map_or(0.0, &err);
        if e0 == 0.0 {
            return (0.0, 0.0);
        }
        let mut overshoot: f64 = 0.0;
        let mut settle = 0.0;
        for s in &self.samples {
            let e = err(s) / e0;
            overshoot = overshoot.max(-e);
            if e.abs() > band {
                settle = s.t + self.period_s;
            }
        }
        (overshoot, settle)
    }
}
