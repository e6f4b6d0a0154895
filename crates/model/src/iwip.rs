//! The inertia-wheel inverted pendulum (IWIP) of the IWIP paper (eq. 33–36; `docs/CONTROL.md`).
//!
//! q1 = `q[0]` is the pendulum angle from upright (passive), q2 = `q[1]` the wheel angle relative
//! to the pendulum, driven by the motor torque τ:
//!
//! * d11 q̈1 + d12 q̈2 − m̄ g sin q1 = τ_ext
//! * d21 q̈1 + d22 q̈2 = τ
//!
//! with d11 = m1 l1² + m2 l2² + I1 + I2, d12 = d21 = d22 = I2, m̄ = m1 l1 + m2 l2 (I1 about the
//! pendulum's centre of mass, I2 the wheel's own inertia). `D` is constant and there are no
//! Coriolis terms. The paper's equations were damaged in text extraction; these were re-derived
//! from the Lagrangian `T = ½(m1 l1² + m2 l2² + I1) q̇1² + ½ I2 (q̇1 + q̇2)²`,
//! `V = m̄ g cos q1`. Table 1 gives no body parameters: the defaults are the assumed set of
//! docs/CONTROL.md "IWIP model" (d11 = 0.0468 kg·m², m̄ = 0.213 kg·m, I2 = 0.013 kg·m²).
//! Friction is optional and zero by default (the paper has none).

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::plant::{JointFriction, Plant};

/// Body parameters of the IWIP. Lengths in m, masses in kg, inertias in kg·m².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IwipParams {
    /// Gravitational acceleration g, m/s².
    pub g_m_s2: f64,
    /// m1: pendulum mass (without the wheel), kg.
    pub pendulum_mass_kg: f64,
    /// l1: pivot to the pendulum's centre of mass, m.
    pub pendulum_com_m: f64,
    /// I1: pendulum inertia about its own centre of mass, kg·m².
    pub pendulum_inertia_kg_m2: f64,
    /// m2: wheel (plus rotor) mass, kg.
    pub wheel_mass_kg: f64,
    /// l2: pivot to the wheel axis, m.
    pub wheel_distance_m: f64,
    /// I2: wheel inertia about its own axis, kg·m².
    pub wheel_inertia_kg_m2: f64,
    /// Joint friction (q1 = passive pivot, q2 = wheel bearing); zero when omitted.
    #[serde(default)]
    pub friction: JointFriction,
}

impl Default for IwipParams {
    /// The assumed set of docs/CONTROL.md "IWIP model", g = 9.8 m/s², no friction.
    fn default() -> Self {
        IwipParams {
            g_m_s2: 9.8,
            pendulum_mass_kg: 0.63,
            pendulum_com_m: 0.10,
            pendulum_inertia_kg_m2: 0.005,
            wheel_mass_kg: 1.0,
            wheel_distance_m: 0.15,
            wheel_inertia_kg_m2: 0.013,
            friction: JointFriction::default(),
        }
    }
}

/// The IWIP plant model (see the module doc for the equations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Iwip {
    /// Body parameters.
    pub p: IwipParams,
}

impl Iwip {
    /// A model with the given parameters.
    pub fn new(p: IwipParams) -> Self {
        Iwip { p }
    }

    /// d11 = m1 l1² + m2 l2² + I1 + I2, kg·m².
    pub fn d11(&self) -> f64 {
        let p = &self.p;
        p.pendulum_mass_kg * p.pendulum_com_m.powi(2)
            + p.wheel_mass_kg * p.wheel_distance_m.powi(2)
            + p.pendulum_inertia_kg_m2
            + p.wheel_inertia_kg_m2
    }

    /// I2 = d12 = d21 = d22, kg·m².
    pub fn i2(&self) -> f64 {
        self.p.wheel_inertia_kg_m2
    }

    /// m̄ = m1 l1 + m2 l2, kg·m.
    pub fn m_bar(&self) -> f64 {
        self.p.pendulum_mass_kg * self.p.pendulum_com_m
            + self.p.wheel_mass_kg * self.p.wheel_distance_m
    }
}

impl Plant for Iwip {
    fn mass_matrix(&self, _q: &Vector2<f64>) -> Matrix2<f64> {
        let i2 = self.i2();
        Matrix2::new(self.d11(), i2, i2, i2)
    }

    fn bias(&self, _q: &Vector2<f64>, _qd: &Vector2<f64>) -> Vector2<f64> {
        Vector2::zeros()
    }

    /// ψ1 = −m̄ g sin q1 (gravity pulls away from upright), ψ2 = 0.
    fn gravity(&self, q: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(-self.m_bar() * self.p.g_m_s2 * q[0].sin(), 0.0)
    }

    fn gravity_jacobian(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        Matrix2::new(-self.m_bar() * self.p.g_m_s2 * q[0].cos(), 0.0, 0.0, 0.0)
    }

    fn friction(&self) -> &JointFriction {
        &self.p.friction
    }

    /// V = m̄ g cos q1 (zero reference at pivot height, maximum upright).
    fn potential_energy(&self, q: &Vector2<f64>) -> f64 {
        self.m_bar() * self.p.g_m_s2 * q[0].cos()
    }

    /// q1 = 0, q2 = 0.
    fn upright(&self) -> Vector2<f64> {
        Vector2::zeros()
    }
}
