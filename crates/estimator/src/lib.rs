//! `rig-estimator`: joint angles, rates (and accelerations where estimated) from the measured
//! positions, one [`Estimator::step`] per board frame.
//!
//! Per joint, the rig file's `[estimator]` section selects one of
//!
//! * [`Backward3`] — the 3-point backward difference of the gymnast report, eq. 5.1, with the
//!   sign corrected: `(3 f_k − 4 f_{k−1} + f_{k−2}) / 2Δt` (the report prints the negative). It is
//!   implemented as the derivative at `t_k` of the parabola through the last three samples, which
//!   is the same formula for equal spacing and stays exact on quadratics when a frame is missing.
//!   An optional first-order low-pass (`estimator.backward3.cutoff_hz`) follows it.
//! * [`Levant`] — the second-order robust exact differentiator (IWIP paper eq. 28–32, as written
//!   in docs/CONTROL.md "Estimators"), integrated with `estimator.levant.substeps`
//!   explicit-Euler sub-steps between samples, the input interpolated linearly between the two
//!   samples.
//! * [`KinematicKalman`] — a per-joint constant-acceleration (or constant-velocity) Kalman filter
//!   with time-varying covariance. The measurement noise is the sensor quantisation
//!   (step²/12: 1.53 mrad pot steps on θ, 7.0 mrad encoder steps on φ) plus ADC noise. We chose a
//!   kinematic filter over a filter on the linearised plant because the linearisation is valid only
//!   near the handstand (useless during the swing-up) and the applied torque is not known well
//!   enough to use as an input: the current sense saturates at ≈ 2.2 N·m, below the 3.823 N·m limit.
//!   See the closed-loop measurements in `crates/sim/tests/scenarios.rs` for the choice.
//!
//! Time steps come from the board's time stamps (`Measurement::t_board_s`), so missed frames
//! are integrated across (not mistaken for one period). A frame flagged `FIRST`, a gap longer
//! than [`MAX_GAP_S`], or time going backwards restarts the estimate from that frame. The
//! passive angle from the potentiometer wraps modulo 2π; it is unwrapped here, so the published
//! θ is continuous (multi-turn) from the first frame on. Nothing here allocates after
//! [`Estimator::from_rig`].
//!
//! Units: angles rad, rates rad/s, accelerations rad/s², times s.

/// The process loop around [`Estimator`] (written by the lead).
pub mod process;

use rig_bus::msg::{measurement_flags, EstimatorKind as BusKind, Measurement, State};
use rig_model::calibration::AngleUnwrapper;
use rig_model::config::{
    Backward3Config, EstimatorKind, KalmanConfig, KalmanModel, LevantConfig, RigFile,
};
use rig_model::plant::sgn0;

use nalgebra::{Matrix3, Vector3};

/// A gap between frames longer than this restarts the estimate, s.
pub const MAX_GAP_S: f64 = 0.25;

/// Samples a joint estimator needs before its rate is published as valid.
pub const VALID_AFTER_SAMPLES: u32 = 3;

/// Signed power `|x|^p sgn(x)`.
#[inline]
fn spow(x: f64, p: f64) -> f64 {
    if x > 0.0 {
        x.powf(p)
    } else if x < 0.0 {
        -(-x).powf(p)
    } else {
        0.0
    }
}

/// The 3-point backward difference (report eq. 5.1, sign corrected) with an optional
/// first-order low-pass on the rate.
#[derive(Debug, Clone, Copy)]
pub struct Backward3 {
    /// Low-pass cutoff, Hz (0 = none).
    cutoff_hz: f64,
    /// Last three samples (t in s, f in rad), oldest first; `n` of them are filled.
    t: [f64; 3],
    f: [f64; 3],
    n: usize,
    rate: f64,
    accel: f64,
}

impl Backward3 {
    /// A differentiator with a low-pass at `cutoff_hz` (Hz, 0 = unfiltered).
    pub fn new(cutoff_hz: f64) -> Self {
        Backward3 {
            cutoff_hz: if cutoff_hz.is_finite() && cutoff_hz > 0.0 {
                cutoff_hz
            } else {
                0.0
            },
            t: [0.0; 3],
            f: [0.0; 3],
            n: 0,
            rate: 0.0,
            accel: 0.0,
        }
    }

    /// Forget the history.
    pub fn reset(&mut self) {
        *self = Backward3::new(self.cutoff_hz);
    }

    /// A new low-pass cutoff (Hz, 0 = none) from the next sample on; the history and the
    /// filtered rate are kept (a run-time parameter: no restart transient).
    pub fn set_cutoff_hz(&mut self, cutoff_hz: f64) {
        self.cutoff_hz = Backward3::new(cutoff_hz).cutoff_hz;
    }

    /// Add the sample `f` (rad) at time `t` (s, strictly increasing); returns (rate rad/s,
    /// acceleration rad/s²). With fewer than three samples the rate is the two-point difference
    /// (or 0) and the acceleration 0.
    pub fn update(&mut self, t: f64, f: f64) -> (f64, f64) {
        let dt = if self.n > 0 { t - self.t[2] } else { 0.0 };
        self.t = [self.t[1], self.t[2], t];
        self.f = [self.f[1], self.f[2], f];
        self.n = (self.n + 1).min(3);
        let (raw_rate, raw_accel) = match self.n {
            3 => {
                let [t0, t1, t2] = self.t;
                let [f0, f1, f2] = self.f;
                let (h1, h2) = (t1 - t0, t2 - t1);
                let h = t2 - t0;
                // Derivative at t2 of the parabola through the three points; for h1 = h2 = Δt it
                // is (3 f2 − 4 f1 + f0) / 2Δt.
                let d = f2 * (2.0 * h2 + h1) / (h * h2) - f1 * h / (h1 * h2) + f0 * h2 / (h1 * h);
                let a = 2.0 * ((f2 - f1) / h2 - (f1 - f0) / h1) / h;
                (d, a)
            }
            2 => ((self.f[2] - self.f[1]) / (self.t[2] - self.t[1]), 0.0),
            _ => (0.0, 0.0),
        };
        if self.cutoff_hz > 0.0 && self.n >= 3 {
            // Exact discretisation of τ ẏ = x − y over the actual interval.
            let k = 1.0 - (-std::f64::consts::TAU * self.cutoff_hz * dt).exp();
            self.rate += k * (raw_rate - self.rate);
            self.accel += k * (raw_accel - self.accel);
        } else {
            self.rate = raw_rate;
            self.accel = raw_accel;
        }
        (self.rate, self.accel)
    }
}

/// Levant's second-order robust exact differentiator (IWIP eq. 28–32):
///
/// * v0 = −λ0 L^{1/3} |z0 − f|^{2/3} sgn(z0 − f) + z1, ż0 = v0
/// * v1 = −λ1 L^{1/2} |z1 − v0|^{1/2} sgn(z1 − v0) + z2, ż1 = v1
/// * ż2 = −λ2 L sgn(z2 − v1)
///
/// z1 estimates ḟ (rad/s), z2 estimates f̈ (rad/s²); L bounds |f⃛| (rad/s³). Integrated with
/// explicit Euler in `substeps` equal sub-steps per sample interval, the input interpolated
/// linearly from the previous sample to the new one across them.
#[derive(Debug, Clone, Copy)]
pub struct Levant {
    /// λ0, λ1, λ2 (the gains are λ_i L^{…}).
    lambda: [f64; 3],
    k0: f64,
    k1: f64,
    k2: f64,
    substeps: u32,
    z: [f64; 3],
    f_prev: f64,
    started: bool,
}

impl Levant {
    /// A differentiator with the given gains (see [`LevantConfig`]).
    pub fn new(c: &LevantConfig) -> Self {
        let mut lv = Levant {
            lambda: [c.lambda0, c.lambda1, c.lambda2],
            k0: 0.0,
            k1: 0.0,
            k2: 0.0,
            substeps: c.substeps.clamp(1, 1000),
            z: [0.0; 3],
            f_prev: 0.0,
            started: false,
        };
        lv.set_lipschitz(c.lipschitz);
        lv
    }

    /// A new bound L on |f⃛| (rad/s³) from the next sample on; the state is kept (a run-time
    /// parameter: no restart transient).
    pub fn set_lipschitz(&mut self, lipschitz: f64) {
        let l = lipschitz.max(0.0);
        self.k0 = self.lambda[0] * l.cbrt();
        self.k1 = self.lambda[1] * l.sqrt();
        self.k2 = self.lambda[2] * l;
    }

    /// Forget the state; the next sample initialises z0 (z1 = z2 = 0).
    pub fn reset(&mut self) {
        self.started = false;
        self.z = [0.0; 3];
    }

    /// Advance by `dt` (s) towards sample `f` (rad); returns (rate rad/s, acceleration rad/s²).
    pub fn update(&mut self, dt: f64, f: f64) -> (f64, f64) {
        if !self.started {
            self.z = [f, 0.0, 0.0];
            self.f_prev = f;
            self.started = true;
            return (0.0, 0.0);
        }
        let h = dt / self.substeps as f64;
        let n = self.substeps as f64;
        for j in 0..self.substeps {
            // Linear interpolation between the previous sample and this one: the differentiator
            // sees a continuous signal one interval late instead of a staircase, whose steps act
            // as noise of size ḟ·Δt (measured: 10× smaller rate error on sin 2t at 1 kHz).
            let fj = self.f_prev + (f - self.f_prev) * ((j + 1) as f64 / n);
            let [z0, z1, z2] = self.z;
            let v0 = -self.k0 * spow(z0 - fj, 2.0 / 3.0) + z1;
            let v1 = -self.k1 * spow(z1 - v0, 0.5) + z2;
            let v2 = -self.k2 * sgn0(z2 - v1);
            self.z = [z0 + h * v0, z1 + h * v1, z2 + h * v2];
        }
        self.f_prev = f;
        (self.z[1], self.z[2])
    }

    /// Current (z0, z1, z2): filtered angle rad, rate rad/s, acceleration rad/s².
    pub fn z(&self) -> [f64; 3] {
        self.z
    }
}

/// A per-joint kinematic Kalman filter: constant acceleration (state angle, rate, acceleration;
/// white jerk) or constant velocity (angle, rate; white acceleration). Covariances are
/// propagated over the actual interval of each frame, so missed frames are handled exactly.
#[derive(Debug, Clone, Copy)]
pub struct KinematicKalman {
    ca: bool,
    /// Spectral density of the driving white noise (rad²/s⁵ for jerk, rad²/s³ for accel).
    q: f64,
    /// Measurement variance, rad².
    r: f64,
    x: Vector3<f64>,
    p: Matrix3<f64>,
    started: bool,
}

impl KinematicKalman {
    /// A filter from `[estimator.kalman]` with measurement standard deviation `meas_std` (rad).
    pub fn new(c: &KalmanConfig, meas_std: f64) -> Self {
        let ca = c.model == KalmanModel::ConstantAcceleration;
        let s = if ca {
            c.process_jerk_std_rad_s3
        } else {
            c.process_accel_std_rad_s2
        };
        KinematicKalman {
            ca,
            q: s * s,
            r: (meas_std * meas_std).max(1e-12),
            x: Vector3::zeros(),
            p: Matrix3::zeros(),
            started: false,
        }
    }

    /// Forget the state.
    pub fn reset(&mut self) {
        self.started = false;
    }

    /// True for the constant-acceleration model (acceleration is estimated).
    pub fn estimates_acceleration(&self) -> bool {
        self.ca
    }

    /// Predict over `dt` (s) and correct with the angle `f` (rad); returns (rate rad/s,
    /// acceleration rad/s², 0 for the constant-velocity model).
    pub fn update(&mut self, dt: f64, f: f64) -> (f64, f64) {
        if !self.started {
            self.x = Vector3::new(f, 0.0, 0.0);
            // Rate and acceleration unknown at start: a wide prior.
            let (vr, va) = (4.0, if self.ca { 400.0 } else { 0.0 });
            self.p = Matrix3::from_diagonal(&Vector3::new(self.r, vr, va));
            self.started = true;
            return (0.0, 0.0);
        }
        let (fm, qm) = if self.ca {
            let (d2, d3, d4, d5) = (dt * dt, dt.powi(3), dt.powi(4), dt.powi(5));
            (
                Matrix3::new(1.0, dt, 0.5 * d2, 0.0, 1.0, dt, 0.0, 0.0, 1.0),
                Matrix3::new(
                    d5 / 20.0,
                    d4 / 8.0,
                    d3 / 6.0,
                    d4 / 8.0,
                    d3 / 3.0,
                    d2 / 2.0,
                    d3 / 6.0,
                    d2 / 2.0,
                    dt,
                ) * self.q,
            )
        } else {
            let (d2, d3) = (dt * dt, dt.powi(3));
            (
                Matrix3::new(1.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0),
                Matrix3::new(d3 / 3.0, d2 / 2.0, 0.0, d2 / 2.0, dt, 0.0, 0.0, 0.0, 0.0) * self.q,
            )
        };
        self.x = fm * self.x;
        self.p = fm * self.p * fm.transpose() + qm;
        // Scalar measurement of the angle: H = [1 0 0].
        let s = self.p[(0, 0)] + self.r;
        let k = self.p.column(0) / s;
        let innov = f - self.x[0];
        self.x += k * innov;
        let kh = Matrix3::from_columns(&[k, Vector3::zeros(), Vector3::zeros()]);
        let i_kh = Matrix3::identity() - kh;
        // Joseph form keeps P symmetric positive semidefinite.
        self.p = i_kh * self.p * i_kh.transpose() + k * k.transpose() * self.r;
        (self.x[1], self.x[2])
    }

    /// Current state estimate [angle rad, rate rad/s, acceleration rad/s²].
    pub fn state(&self) -> [f64; 3] {
        [self.x[0], self.x[1], self.x[2]]
    }
}

/// One joint's estimator, as selected in the rig file.
#[derive(Debug, Clone, Copy)]
pub enum JointEstimator {
    /// 3-point backward difference (+ optional low-pass).
    Backward3(Backward3),
    /// Levant differentiator.
    Levant(Levant),
    /// Kinematic Kalman filter.
    Kalman(KinematicKalman),
}

impl JointEstimator {
    /// The estimator of `kind` with the rig file's gains; `meas_std` is this joint's
    /// measurement standard deviation for the Kalman filter, rad.
    pub fn new(
        kind: EstimatorKind,
        b3: &Backward3Config,
        lv: &LevantConfig,
        kf: &KalmanConfig,
        meas_std: f64,
    ) -> Self {
        match kind {
            EstimatorKind::Backward3 => JointEstimator::Backward3(Backward3::new(b3.cutoff_hz)),
            EstimatorKind::Levant => JointEstimator::Levant(Levant::new(lv)),
            EstimatorKind::Kalman => JointEstimator::Kalman(KinematicKalman::new(kf, meas_std)),
        }
    }

    /// Forget the state.
    pub fn reset(&mut self) {
        match self {
            JointEstimator::Backward3(e) => e.reset(),
            JointEstimator::Levant(e) => e.reset(),
            JointEstimator::Kalman(e) => e.reset(),
        }
    }

    /// Feed the sample `f` (rad) at time `t` (s), `dt` (s) after the previous one (ignored for
    /// the first); returns (rate rad/s, acceleration rad/s² or NaN where not estimated).
    pub fn update(&mut self, t: f64, dt: f64, f: f64) -> (f64, f64) {
        match self {
            JointEstimator::Backward3(e) => e.update(t, f),
            JointEstimator::Levant(e) => e.update(dt, f),
            JointEstimator::Kalman(e) => {
                let (v, a) = e.update(dt, f);
                (
                    v,
                    if e.estimates_acceleration() {
                        a
                    } else {
                        f64::NAN
                    },
                )
            }
        }
    }
}

/// The state estimator of one rig: both joints, angle unwrapping, time-stamp handling.
#[derive(Debug, Clone)]
pub struct Estimator {
    passive: JointEstimator,
    active: JointEstimator,
    kind_code: u8,
    unwrap: AngleUnwrapper,
    last_t: f64,
    samples: u32,
    last: State,
}

fn bus_kind(k: EstimatorKind) -> BusKind {
    match k {
        EstimatorKind::Backward3 => BusKind::Backward3,
        EstimatorKind::Levant => BusKind::Levant,
        EstimatorKind::Kalman => BusKind::Kalman,
    }
}

impl Estimator {
    /// The estimator the rig file's `[estimator]` section describes. The published
    /// `estimator` code is the passive joint's kind.
    pub fn from_rig(rig: &RigFile) -> Result<Estimator, String> {
        let e = &rig.estimator;
        for (key, v) in [
            (
                "estimator.kalman.passive_meas_std_rad",
                e.kalman.passive_meas_std_rad,
            ),
            (
                "estimator.kalman.active_meas_std_rad",
                e.kalman.active_meas_std_rad,
            ),
            ("estimator.levant.lipschitz", e.levant.lipschitz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{key}: must be > 0, got {v}"));
            }
        }
        Ok(Estimator::new(
            JointEstimator::new(
                e.passive(),
                &e.backward3,
                &e.levant,
                &e.kalman,
                e.kalman.passive_meas_std_rad,
            ),
            JointEstimator::new(
                e.active(),
                &e.backward3,
                &e.levant,
                &e.kalman,
                e.kalman.active_meas_std_rad,
            ),
            bus_kind(e.passive()) as u8,
        ))
    }

    /// An estimator from two joint estimators; `kind_code` is published in `State::estimator`.
    pub fn new(passive: JointEstimator, active: JointEstimator, kind_code: u8) -> Self {
        Estimator {
            passive,
            active,
            kind_code,
            unwrap: AngleUnwrapper::new(),
            last_t: f64::NAN,
            samples: 0,
            last: State::default(),
        }
    }

    /// A run-time parameter (`estimator.backward3.cutoff_hz`, `estimator.levant.lipschitz`),
    /// in force from the next measurement for every joint that uses that estimator; false
    /// for a key no joint's estimator takes. Does not allocate.
    pub fn set_param(&mut self, key: &str, value: f64) -> bool {
        let mut used = false;
        for joint in [&mut self.passive, &mut self.active] {
            match (key, joint) {
                ("estimator.backward3.cutoff_hz", JointEstimator::Backward3(b)) => {
                    b.set_cutoff_hz(value);
                    used = true;
                }
                ("estimator.levant.lipschitz", JointEstimator::Levant(l)) => {
                    l.set_lipschitz(value);
                    used = true;
                }
                _ => {}
            }
        }
        used
    }

    /// The newest state estimate (all zero before the first measurement).
    pub fn last(&self) -> &State {
        &self.last
    }

    /// Starts afresh counting the passive angle `turns` revolutions further: a standby
    /// estimator that started on another revolution than its running peer (the pot wraps;
    /// the unwrapped count depends on where each began).
    pub fn align_turns(&mut self, turns: i64) {
        self.reset();
        self.unwrap.shift_turns(turns);
    }

    /// Forget everything; the next measurement starts the estimate afresh.
    pub fn reset(&mut self) {
        self.passive.reset();
        self.active.reset();
        self.unwrap.reset();
        self.last_t = f64::NAN;
        self.samples = 0;
    }

    /// Process one measurement and return the state estimate (same stamp and board time).
    ///
    /// Δt is the board-time difference to the previous accepted measurement. Measurements with
    /// non-finite angles or a time stamp not after the previous one are not used: the previous
    /// estimate is returned with the new stamp and `valid = 0`.
    pub fn step(&mut self, m: &Measurement) -> State {
        let finite = m.theta.is_finite() && m.phi.is_finite() && m.t_board_s.is_finite();
        if !finite {
            return self.stale(m);
        }
        let dt = m.t_board_s - self.last_t;
        let restart = self.samples == 0
            || (m.flags & measurement_flags::FIRST) != 0
            || dt.is_nan() // no previous time
            || dt <= -1e-9 // time went backwards
            || dt > MAX_GAP_S;
        if restart {
            self.reset();
        } else if dt <= 1e-9 {
            // Same board time twice: nothing new to integrate.
            return self.stale(m);
        }
        let dt = if restart { 0.0 } else { dt };
        let theta = self.unwrap.unwrap(m.theta);
        let t = m.t_board_s;
        let (theta_dot, theta_ddot) = self.passive.update(t, dt, theta);
        let (phi_dot, phi_ddot) = self.active.update(t, dt, m.phi);
        self.last_t = t;
        self.samples = self.samples.saturating_add(1);
        self.last = State {
            stamp: m.stamp,
            t_board_s: m.t_board_s,
            theta,
            phi: m.phi,
            theta_dot,
            phi_dot,
            theta_ddot,
            phi_ddot,
            estimator: self.kind_code,
            valid: u8::from(self.samples >= VALID_AFTER_SAMPLES),
            flags: 0,
            replica: 0,
            _pad: [0; 4],
        };
        self.last
    }

    fn stale(&mut self, m: &Measurement) -> State {
        State {
            stamp: m.stamp,
            t_board_s: m.t_board_s,
            valid: 0,
            estimator: self.kind_code,
            ..self.last
        }
    }
}

#[cfg(test)]
mod tests;
