//! IWIP control: RISE on the strict-feedback form (IWIP paper eq. 37–50, as reconstructed in
//! docs/CONTROL.md "IWIP control"), torque through collocated partial feedback linearisation.
//!
//! * Coordinates (eq. 37–42): x1 = d11 q̇1 + I2 q̇2 (angular momentum about the pivot, kg·m²/s),
//!   x2 = q1 (rad), x3 = q̇2 (rad/s); ẋ1 = m̄ g sin x2, ẋ2 = x1/d11 − (I2/d11) x3, ẋ3 = u.
//! * Virtual control (eq. 43–44): x2d = −atan(x1), ẋ2d = −m̄ g sin(x2) / (1 + x1²).
//! * Errors (eq. 45–47): e1 = x2 − x2d, e2 = ė1 + α1 e1 with ė1 = q̇1 − ẋ2d.
//! * RISE (eq. 48–50): μ = (ks + 1)(e2 − e2(0)) + ν, ν̇ = (ks + 1) α2 e2 + β sgn(e2); ν is
//!   integrated with explicit Euler over the board-time step. Departure: e2(0) is taken as 0,
//!   not as the error at the first step. The paper's choice only makes μ(0) = 0; here the law
//!   is (re)started mid-motion — after a controller restart or a re-arm, with the pendulum
//!   already falling — and with e2(0) = e2 it would ignore that error until ν had wound up,
//!   long enough for the pendulum to reach its stops.
//! * Output: u = (d11/I2) μ (`output_scale = "d11_over_i2"`) or u = μ (`"literal"`). Departure
//!   from the paper: used literally the Table 2 gains do not stabilise this plant; ë1 contains
//!   −(I2/d11) u, so scaling by d11/I2 makes ė2 = N − μ, the form RISE is designed for.
//! * u is the wheel acceleration q̈2; τ comes from collocated PFL on the model
//!   ([`crate::gymnast::pfl_torque`]), clamped to the torque limit.
//!
//! `signals`: `[e1 (rad), e2 (rad/s), ν, μ, x1 (kg·m²/s), x2d (rad)]`.

use nalgebra::Vector2;
use rig_model::config::{RiseConfig, RiseOutputScale};
use rig_model::Iwip;

use crate::gymnast::pfl_torque;

/// The IWIP RISE controller.
#[derive(Debug, Clone)]
pub struct RiseController {
    plant: Iwip,
    cfg: RiseConfig,
    tau_max: f64,
    scale: f64,
    e2_0: f64,
    nu: f64,
    last_t: f64,
    started: bool,
}

impl RiseController {
    /// The controller for `plant` with `[controller.rise]` and torque limit `tau_max` (N·m).
    pub fn new(plant: Iwip, cfg: RiseConfig, tau_max: f64) -> Self {
        let scale = match cfg.output_scale {
            RiseOutputScale::Literal => 1.0,
            RiseOutputScale::D11OverI2 => plant.d11() / plant.i2(),
        };
        RiseController {
            plant,
            cfg,
            tau_max,
            scale,
            e2_0: 0.0,
            nu: 0.0,
            last_t: 0.0,
            started: false,
        }
    }

    /// The gains, for run-time parameters (`rig param`): changed between two steps, the
    /// integral ν kept. The output scale is fixed at construction.
    pub fn config_mut(&mut self) -> &mut RiseConfig {
        &mut self.cfg
    }

    /// Forget e2(0) and the integral ν.
    pub fn reset(&mut self) {
        self.started = false;
        self.nu = 0.0;
        self.e2_0 = 0.0;
    }

    /// One step at board time `t` (s) on the state (q rad, qd rad/s): (τ N·m, signals).
    pub fn step(&mut self, t: f64, q: &Vector2<f64>, qd: &Vector2<f64>) -> (f64, [f64; 6]) {
        let c = &self.cfg;
        let (d11, i2) = (self.plant.d11(), self.plant.i2());
        let mg = self.plant.m_bar() * self.plant.p.g_m_s2;
        let x1 = d11 * qd[0] + i2 * qd[1];
        let x2 = q[0];
        let x2d = -x1.atan();
        let x2d_dot = -mg * x2.sin() / (1.0 + x1 * x1);
        let e1 = x2 - x2d;
        let e1_dot = qd[0] - x2d_dot;
        let e2 = e1_dot + c.alpha1 * e1;
        let k = c.ks + 1.0;
        if !self.started {
            self.started = true;
            self.e2_0 = 0.0;
            self.nu = 0.0;
        } else {
            // Board-time step, bounded so a long gap cannot wind ν up.
            let dt = (t - self.last_t).clamp(0.0, 0.05);
            let sg = if e2 > 0.0 {
                1.0
            } else if e2 < 0.0 {
                -1.0
            } else {
                0.0
            };
            self.nu += dt * (k * c.alpha2 * e2 + c.beta * sg);
        }
        self.last_t = t;
        let mu = k * (e2 - self.e2_0) + self.nu;
        let u = self.scale * mu;
        let tau = pfl_torque(&self.plant, q, qd, u).clamp(-self.tau_max, self.tau_max);
        (tau, [e1, e2, self.nu, mu, x1, x2d])
    }
}
