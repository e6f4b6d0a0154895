//! The robotic gymnast (acrobot) of the gymnast report (chapter 2, Table 2.1; `docs/CONTROL.md`).
//!
//! Conventions (docs/CONTROL.md): θ = `q[0]` is link 1 (passive bar joint) from hanging straight
//! down, counter-clockwise positive, so the handstand is θ = π (the report writes 2π in places);
//! φ = `q[1]` is link 2 relative to link 1, driven by the motor torque τ. `I_A`, `I_B` are about
//! each link's own centre of mass.
//!
//! `D(φ) q̈ + h(q, q̇) + ψ(q) + f(q̇) = [τ_ext, τ]ᵀ` with
//!
//! * d11 = I_A + I_B + m1 l1² + m2 (L1² + l2² + 2 L1 l2 cos φ)
//! * d12 = d21 = I_B + m2 (l2² + L1 l2 cos φ), d22 = I_B + m2 l2²
//! * h1 = −m2 L1 l2 sin φ (2 θ̇ φ̇ + φ̇²), h2 = m2 L1 l2 sin φ θ̇²
//! * ψ1 = (m1 l1 + m2 L1) g sin θ + m2 l2 g sin(θ + φ), ψ2 = m2 l2 g sin(θ + φ)
//!
//! Departures from the report (docs/CONTROL.md "Corrections"): d11 and the kinetic energy include
//! m1 l1² (missing in the report); d12 (2.6) is written with its missing `+` and equals d21
//! (2.9); ψ1 uses m1 l1 where the report has m2 l1; the gravity terms are sines because θ is
//! measured from hanging down (the report has cosines); the hinge friction acts on φ̇ itself,
//! not φ̇ − θ̇ (φ is already relative).

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::plant::{JointFriction, Plant};

/// Body parameters of the gymnast (report Table 2.1). Lengths in m, masses in kg, inertias in
/// kg·m² about each link's own centre of mass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GymnastParams {
    /// Gravitational acceleration g, m/s².
    pub g_m_s2: f64,
    /// L1: length of link 1 (bar pivot to hip motor axis), m.
    pub link1_length_m: f64,
    /// l1: distance from the bar pivot to link 1's centre of mass, m.
    pub link1_com_m: f64,
    /// m1: mass of link 1, kg.
    pub link1_mass_kg: f64,
    /// I_A: moment of inertia of link 1 about its own centre of mass, kg·m².
    pub link1_inertia_kg_m2: f64,
    /// L2: length of link 2 (hip axis to tip); not in the dynamics, used for drawing, m.
    pub link2_length_m: f64,
    /// l2: distance from the hip axis to link 2's centre of mass, m.
    pub link2_com_m: f64,
    /// m2: mass of link 2, kg.
    pub link2_mass_kg: f64,
    /// I_B: moment of inertia of link 2 about its own centre of mass, kg·m².
    pub link2_inertia_kg_m2: f64,
    /// Joint friction (θ = passive, φ = active); zero when omitted.
    #[serde(default)]
    pub friction: JointFriction,
}

impl Default for GymnastParams {
    /// Report Table 2.1, g = 9.81 m/s², no friction.
    fn default() -> Self {
        GymnastParams {
            g_m_s2: 9.81,
            link1_length_m: 0.235,
            link1_com_m: 0.205,
            link1_mass_kg: 0.576,
            link1_inertia_kg_m2: 0.0022,
            link2_length_m: 0.314,
            link2_com_m: 0.238,
            link2_mass_kg: 0.492,
            link2_inertia_kg_m2: 0.0054,
            friction: JointFriction::default(),
        }
    }
}

/// The gymnast plant model (see the module doc for the equations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gymnast {
    /// Body parameters.
    pub p: GymnastParams,
}

impl Gymnast {
    /// A model with the given parameters.
    pub fn new(p: GymnastParams) -> Self {
        Gymnast { p }
    }

    /// m2 L1 l2, the coupling coefficient, kg·m².
    fn coupling(&self) -> f64 {
        self.p.link2_mass_kg * self.p.link1_length_m * self.p.link2_com_m
    }

    /// (m1 l1 + m2 L1) g, N·m.
    fn g1(&self) -> f64 {
        (self.p.link1_mass_kg * self.p.link1_com_m + self.p.link2_mass_kg * self.p.link1_length_m)
            * self.p.g_m_s2
    }

    /// m2 l2 g, N·m.
    fn g2(&self) -> f64 {
        self.p.link2_mass_kg * self.p.link2_com_m * self.p.g_m_s2
    }
}

impl Plant for Gymnast {
    fn mass_matrix(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        let p = &self.p;
        let c2 = q[1].cos();
        let (l1, ll1, l2) = (p.link1_com_m, p.link1_length_m, p.link2_com_m);
        let d11 = p.link1_inertia_kg_m2
            + p.link2_inertia_kg_m2
            + p.link1_mass_kg * l1 * l1
            + p.link2_mass_kg * (ll1 * ll1 + l2 * l2 + 2.0 * ll1 * l2 * c2);
        let d12 = p.link2_inertia_kg_m2 + p.link2_mass_kg * (l2 * l2 + ll1 * l2 * c2);
        let d22 = p.link2_inertia_kg_m2 + p.link2_mass_kg * l2 * l2;
        Matrix2::new(d11, d12, d12, d22)
    }

    fn bias(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> Vector2<f64> {
        let k = self.coupling() * q[1].sin();
        Vector2::new(
            -k * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]),
            k * qd[0] * qd[0],
        )
    }

    fn gravity(&self, q: &Vector2<f64>) -> Vector2<f64> {
        let s12 = (q[0] + q[1]).sin();
        Vector2::new(self.g1() * q[0].sin() + self.g2() * s12, self.g2() * s12)
    }

    fn gravity_jacobian(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        let c12 = (q[0] + q[1]).cos();
        let g2 = self.g2() * c12;
        Matrix2::new(self.g1() * q[0].cos() + g2, g2, g2, g2)
    }

    fn friction(&self) -> &JointFriction {
        &self.p.friction
    }

    /// V = −(m1 l1 + m2 L1) g cos θ − m2 l2 g cos(θ + φ): zero with both centres of mass at
    /// pivot height, minimum hanging down.
    fn potential_energy(&self, q: &Vector2<f64>) -> f64 {
        -self.g1() * q[0].cos() - self.g2() * (q[0] + q[1]).cos()
    }

    /// θ = π, φ = 0 (the handstand).
    fn upright(&self) -> Vector2<f64> {
        Vector2::new(std::f64::consts::PI, 0.0)
    }
}
