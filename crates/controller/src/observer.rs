//! A model-based state observer for the whole motion (swing-up and balance): an extended Kalman
//! filter on the full nonlinear plant, driven by the torque actually applied and corrected with
//! the measured angles only.
//!
//! * State x = [θ, φ, θ̇, φ̇] (rad, rad/s); measurement y = [θ, φ] as the estimator publishes
//!   them (θ unwrapped; the innovation is wrapped to [−π, π) anyway).
//! * Prediction over the board-time step Δt: RK4 on the plant model in `substeps` equal steps,
//!   with the torque held as the motor applies it — the previous frame's torque for the first
//!   `actuation_delay_s` of the interval, then the latest one (the answer's wire time delays each
//!   duty change). Covariance: P ← F P Fᵀ + Q with F = I + AΔt + (AΔt)²/2, A = ∂f/∂x by central
//!   differences at the start of the interval, and Q from white torque disturbances on each
//!   joint (`passive_torque_std_nm`, `active_torque_std_nm` per stream period) mapped through
//!   D(q)⁻¹ as in [`crate::gymnast::BalanceObserver`].
//! * Correction: the standard EKF update with R = diag(σθ², σφ²) from `[estimator.kalman]`
//!   (quantisation step²/12 plus ADC noise), Joseph form, as two scalar updates (R is
//!   diagonal). Optionally ([`ModelObserver::with_phi_interval`], used while balancing) φ is
//!   read as the encoder's edge interval: the prior truncated to it ([`truncated_normal`]).
//! * Start and gaps: the first update after [`ModelObserver::reset`], or a step outside
//!   (0, `MAX_STEP_S`], seeds the state from the estimator's angles and rates with a wide prior.
//!
//! Why this over the estimator's kinematic rates (measured in `crates/sim/tests/scenarios.rs`,
//! `observer_rate_errors_during_swing_up`): during the swing-up the accelerations reach
//! 50–100 rad/s² and change within tens of ms, so any kinematic filter either lags or passes
//! the 7 mrad encoder steps as rate noise; the model knows the accelerations from the applied
//! torque and needs the angles only to correct slow drift.
//!
//! Nothing here allocates; one update costs ~30 plant evaluations.

use nalgebra::{Matrix2, Matrix4, Matrix4x2, Vector2, Vector4};
use rig_model::calibration::wrap_pi;
use rig_model::sim::{rk4_step, State};
use rig_model::Plant;

/// Steps longer than this (s) restart the observer from the measurement.
pub const MAX_STEP_S: f64 = 0.05;

/// The EKF of the module doc.
#[derive(Debug, Clone)]
pub struct ModelObserver<P: Plant> {
    plant: P,
    /// Torque disturbance variance per joint, per step, (N·m)².
    torque_var: [f64; 2],
    /// Longest RK4 step, s.
    h_max: f64,
    r: Matrix2<f64>,
    delay_s: f64,
    x: Vector4<f64>,
    p: Matrix4<f64>,
    last_t: f64,
    active: bool,
    /// Torque applied before the latest one (acts for the first `delay_s` of an interval).
    u_older: f64,
    /// φ read as an edge interval (see [`ModelObserver::with_phi_interval`]): the edge
    /// spacing (rad) and the interval's centre relative to the reading (rad); None: a point.
    phi_interval: Option<(f64, f64)>,
    /// Whether the interval update is in use ([`ModelObserver::use_phi_interval`]).
    phi_interval_on: bool,
}

impl<P: Plant> ModelObserver<P> {
    /// An observer of `plant`. `period_s` is the nominal stream period (RK4 takes `substeps`
    /// steps per period), `torque_std_nm` the unmodelled torque on [passive, active]
    /// (N·m), `meas_std_rad` the angle noise [θ, φ] (rad), `delay_s` the actuation delay (s),
    /// `substeps` the RK4 steps per interval.
    pub fn new(
        plant: P,
        period_s: f64,
        torque_std_nm: [f64; 2],
        meas_std_rad: [f64; 2],
        delay_s: f64,
        substeps: u32,
    ) -> Self {
        ModelObserver {
            plant,
            torque_var: [torque_std_nm[0].powi(2), torque_std_nm[1].powi(2)],
            h_max: period_s.max(1e-6) / substeps.clamp(1, 100) as f64,
            r: Matrix2::new(
                meas_std_rad[0].powi(2).max(1e-14),
                0.0,
                0.0,
                meas_std_rad[1].powi(2).max(1e-14),
            ),
            delay_s: delay_s.max(0.0),
            x: Vector4::zeros(),
            p: Matrix4::identity(),
            last_t: f64::NAN,
            active: false,
            u_older: 0.0,
            phi_interval: None,
            phi_interval_on: false,
        }
    }

    /// Let φ be read as what an edge counter gives: the angle lies in an interval one edge
    /// (`step_rad`, rad) wide, centred `centre_offset_rad` (rad) from the reading, with nothing
    /// known inside it. When in use ([`ModelObserver::use_phi_interval`]) the φ correction
    /// takes the moments of the prior truncated to that interval ([`truncated_normal`])
    /// instead of a point measurement with variance step²/12: a slow φ reads the same edge for
    /// many frames, one error repeated rather than independent noise, and a point update locks
    /// onto the edge with ever more confidence (at the handstand the balance then settles
    /// wherever that edge's error puts it).
    pub fn with_phi_interval(mut self, step_rad: f64, centre_offset_rad: f64) -> Self {
        if step_rad.is_finite() && step_rad > 0.0 && centre_offset_rad.is_finite() {
            self.phi_interval = Some((step_rad, centre_offset_rad));
        }
        self
    }

    /// Use the interval update for φ from the next update on (if configured), or the point
    /// update. Switching keeps the state and covariance.
    pub fn use_phi_interval(&mut self, on: bool) {
        self.phi_interval_on = on && self.phi_interval.is_some();
    }

    /// The unmodelled torque on [passive, active] (N·m per stream period) from the next
    /// prediction on; the state and covariance are kept. Non-finite or non-positive values are
    /// ignored.
    pub fn set_torque_std(&mut self, torque_std_nm: [f64; 2]) {
        if torque_std_nm.iter().all(|s| s.is_finite() && *s > 0.0) {
            self.torque_var = [torque_std_nm[0].powi(2), torque_std_nm[1].powi(2)];
        }
    }

    /// Forget the state; the next update starts from the measurement.
    pub fn reset(&mut self) {
        self.active = false;
        self.u_older = 0.0;
    }

    /// True once started.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Current estimate [θ, φ, θ̇, φ̇].
    pub fn state(&self) -> Vector4<f64> {
        self.x
    }

    fn f(&self, x: &Vector4<f64>, u: f64) -> Vector4<f64> {
        let q = Vector2::new(x[0], x[1]);
        let qd = Vector2::new(x[2], x[3]);
        let a = self.plant.dynamics(&q, &qd, u, 0.0);
        Vector4::new(x[2], x[3], a[0], a[1])
    }

    fn integrate(&self, x: &Vector4<f64>, u: f64, dt: f64) -> Vector4<f64> {
        if dt <= 0.0 {
            return *x;
        }
        let n = (dt / self.h_max).ceil().max(1.0) as u32;
        let h = dt / n as f64;
        let mut s = State::new(Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]));
        for _ in 0..n {
            s = rk4_step(&self.plant, &s, u, 0.0, h);
        }
        s.to_vector()
    }

    /// One step at board time `t` (s): `y` = measured [θ, φ] (rad), `seed_rates` the
    /// estimator's rates (used only to start), `u_last` the torque applied since the previous
    /// frame's command (N·m; it takes effect `actuation_delay_s` after that frame). Returns the
    /// estimate [θ, φ, θ̇, φ̇] at `t`.
    pub fn update(
        &mut self,
        t: f64,
        y: &Vector2<f64>,
        seed_rates: &Vector2<f64>,
        u_last: f64,
    ) -> Vector4<f64> {
        let dt = t - self.last_t;
        let usable = dt > 0.0 && dt <= MAX_STEP_S && self.x.iter().all(|v| v.is_finite());
        if !(self.active && usable) {
            self.x = Vector4::new(y[0], y[1], seed_rates[0], seed_rates[1]);
            // Rates from the estimator are rough: a wide prior on them.
            self.p =
                Matrix4::from_diagonal(&Vector4::new(self.r[(0, 0)], self.r[(1, 1)], 1.0, 1.0));
            self.active = true;
            self.last_t = t;
            self.u_older = u_last;
            return self.x;
        }
        // Jacobian of the continuous dynamics at the start of the interval.
        let mut a = Matrix4::zeros();
        for j in 0..4 {
            let e = 1e-6 * (1.0 + self.x[j].abs());
            let mut xp = self.x;
            let mut xm = self.x;
            xp[j] += e;
            xm[j] -= e;
            let col = (self.f(&xp, u_last) - self.f(&xm, u_last)) / (2.0 * e);
            a.set_column(j, &col);
        }
        let ad = a * dt;
        let fm = Matrix4::identity() + ad + ad * ad * 0.5;
        // Prediction with the torque as applied: the older one until the delay has passed.
        let d = self.delay_s.min(dt);
        let xm = self.integrate(&self.x, self.u_older, d);
        let xm = self.integrate(&xm, u_last, dt - d);
        // Process noise: a torque disturbance on each joint held over the interval, through D⁻¹.
        let q2 = Vector2::new(self.x[0], self.x[1]);
        let dinv = rig_model::plant::inverse2(&self.plant.mass_matrix(&q2));
        let mut g = Matrix4x2::<f64>::zeros();
        g.fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&(dinv * (0.5 * dt * dt)));
        g.fixed_view_mut::<2, 2>(2, 0).copy_from(&(dinv * dt));
        let w = Matrix2::new(self.torque_var[0], 0.0, 0.0, self.torque_var[1]);
        let qm = g * w * g.transpose();
        let pm = fm * self.p * fm.transpose() + qm + Matrix4::identity() * 1e-14;
        // Sequential scalar updates (R is diagonal, so this is the joint update): θ as a point
        // measurement, then φ as a point or as an interval.
        let mut x = xm;
        let mut p = pm;
        scalar_update(&mut x, &mut p, 0, wrap_pi(y[0] - xm[0]), self.r[(0, 0)]);
        match self.phi_interval.filter(|_| self.phi_interval_on) {
            None => {
                let innov = y[1] - x[1];
                scalar_update(&mut x, &mut p, 1, innov, self.r[(1, 1)]);
            }
            Some((step, offset)) => {
                let centre = y[1] + offset;
                let s2 = p[(1, 1)];
                match truncated_normal(x[1], s2, centre - 0.5 * step, centre + 0.5 * step) {
                    Some((mean, var)) => {
                        // The Gaussian with this φ marginal and the prior's regression of the
                        // other states on φ (exact for a likelihood that depends on φ alone).
                        let g: Vector4<f64> = p.column(1) / s2;
                        x += g * (mean - x[1]);
                        p -= g * g.transpose() * (s2 - var);
                    }
                    // Far outside the interval (a start, a knock): an ordinary update on its
                    // centre with the uniform variance.
                    None => {
                        let innov = centre - x[1];
                        scalar_update(&mut x, &mut p, 1, innov, step * step / 12.0);
                    }
                }
            }
        }
        if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
            self.reset();
            return self.x;
        }
        self.x = x;
        self.p = (p + p.transpose()) * 0.5;
        self.last_t = t;
        self.u_older = u_last;
        self.x
    }
}

/// Kalman update of state `i` alone with innovation `innov` and measurement variance `r`,
/// Joseph form.
fn scalar_update(x: &mut Vector4<f64>, p: &mut Matrix4<f64>, i: usize, innov: f64, r: f64) {
    let s = p[(i, i)] + r;
    if s.is_nan() || s <= 0.0 {
        return;
    }
    let k: Vector4<f64> = p.column(i) / s;
    *x += k * innov;
    let mut ikc = Matrix4::<f64>::identity();
    for row in 0..4 {
        ikc[(row, i)] -= k[row];
    }
    *p = ikc * *p * ikc.transpose() + k * k.transpose() * r;
}

/// Standard normal density.
fn normal_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// Standard normal upper tail Q(z) = P(Z > z), from erfc (Numerical Recipes' Chebyshev
/// fit, relative error < 1.2e-7 everywhere).
fn normal_tail(z: f64) -> f64 {
    let x = z / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * x.abs());
    let y = t
        * (-x * x - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    let erfc = if x >= 0.0 { y } else { 2.0 - y };
    0.5 * erfc
}

/// Mean and variance of N(`mean`, `var`) truncated to [`lo`, `hi`]; None when the interval
/// is so far in a tail (more than 6 standard deviations) that the moments are not accurate.
pub fn truncated_normal(mean: f64, var: f64, lo: f64, hi: f64) -> Option<(f64, f64)> {
    if !(var > 0.0 && hi > lo) {
        return None;
    }
    let s = var.sqrt();
    let (mut a, mut b) = ((lo - mean) / s, (hi - mean) / s);
    // Work in the lower tail for accuracy: mirror an interval above the mean.
    let mirror = a > 0.0;
    if mirror {
        (a, b) = (-b, -a);
    }
    if b < -6.0 {
        return None;
    }
    let z = normal_tail(-b) - normal_tail(-a);
    if z.is_nan() || z <= 1e-300 {
        return None;
    }
    let (pa, pb) = (normal_pdf(a), normal_pdf(b));
    let m = (pa - pb) / z;
    let v = 1.0 + (a * pa - b * pb) / z - m * m;
    let m = if mirror { -m } else { m };
    Some((mean + s * m, var * v.clamp(0.0, 1.0)))
}
