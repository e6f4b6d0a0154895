//! The [`Plant`] trait: a two-degree-of-freedom, one-input underactuated mechanism
//!
//! `D(q) q̈ + h(q, q̇) + ψ(q) + f(q̇) = [τ_ext, τ]ᵀ`
//!
//! where joint 1 (`q[0]`) is the passive joint (gymnast θ, IWIP q1), joint 2 (`q[1]`) the
//! actuated one (gymnast φ, IWIP q2), `τ` the motor torque at the output shaft and `τ_ext` an
//! external torque on the passive joint (a push). Simulator, estimators and controllers are
//! generic over this trait so the same code runs for both rigs; [`AnyPlant`] is the enum that a
//! rig file builds.
//!
//! State vectors for linearisation are ordered `[q1, q2, q̇1, q̇2]` (gymnast `[θ, φ, θ̇, φ̇]`).

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};

use crate::{Gymnast, Iwip};

/// Coulomb + viscous friction of both joints, as generalised forces opposing each joint's own
/// (relative) velocity. All zero by default (the gymnast report leaves the values blank).
///
/// Friction torque on joint i: `coulomb_i · sgn(q̇_i) + viscous_i · q̇_i`, with `sgn(0) = 0`
/// (report §2.4). Joint 2 uses the relative velocity φ̇ directly — the report's `φ̇ − θ̇` is a
/// typo since φ is already relative.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointFriction {
    /// Coulomb friction torque magnitude on the passive joint (gymnast θ / IWIP q1), N·m.
    pub passive_coulomb_nm: f64,
    /// Viscous friction coefficient on the passive joint, N·m·s/rad.
    pub passive_viscous_nm_s: f64,
    /// Coulomb friction torque magnitude on the actuated joint (gymnast φ / IWIP q2), N·m.
    pub active_coulomb_nm: f64,
    /// Viscous friction coefficient on the actuated joint, N·m·s/rad.
    pub active_viscous_nm_s: f64,
}

/// Sign function with `sgn(0) = 0` (a Coulomb term at rest contributes nothing).
#[inline]
pub fn sgn0(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl JointFriction {
    /// Friction generalised force `f(q̇)` (N·m), on the left-hand side of the equation of motion.
    pub fn torque(&self, qd: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            self.passive_coulomb_nm * sgn0(qd[0]) + self.passive_viscous_nm_s * qd[0],
            self.active_coulomb_nm * sgn0(qd[1]) + self.active_viscous_nm_s * qd[1],
        )
    }

    /// `∂f/∂q̇` ignoring the (non-differentiable) Coulomb part, N·m·s/rad.
    pub fn viscous_matrix(&self) -> Matrix2<f64> {
        Matrix2::new(
            self.passive_viscous_nm_s,
            0.0,
            0.0,
            self.active_viscous_nm_s,
        )
    }
}

/// A 2-DoF underactuated plant. Index 0 is the passive joint, index 1 the actuated one.
/// Angles in rad, rates in rad/s, torques in N·m, energies in J.
pub trait Plant {
    /// Mass (inertia) matrix `D(q)`, kg·m². Symmetric positive definite.
    fn mass_matrix(&self, q: &Vector2<f64>) -> Matrix2<f64>;
    /// Coriolis and centrifugal terms `h(q, q̇)`, N·m.
    fn bias(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> Vector2<f64>;
    /// Gravity terms `ψ(q) = ∂V/∂q`, N·m.
    fn gravity(&self, q: &Vector2<f64>) -> Vector2<f64>;
    /// Jacobian `∂ψ/∂q`, N·m/rad.
    fn gravity_jacobian(&self, q: &Vector2<f64>) -> Matrix2<f64>;
    /// Friction model of both joints.
    fn friction(&self) -> &JointFriction;
    /// Potential energy `V(q)`, J (zero reference: the pivot height).
    fn potential_energy(&self, q: &Vector2<f64>) -> f64;
    /// The upright (unstable) equilibrium configuration the balance controllers work about.
    fn upright(&self) -> Vector2<f64>;

    /// Kinetic energy `½ q̇ᵀ D(q) q̇`, J.
    fn kinetic_energy(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> f64 {
        0.5 * qd.dot(&(self.mass_matrix(q) * qd))
    }

    /// Total mechanical energy (kinetic + potential), J.
    fn energy(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> f64 {
        self.kinetic_energy(q, qd) + self.potential_energy(q)
    }

    /// Forward dynamics `q̈ = D⁻¹([τ_ext, τ] − h − ψ − f)`, rad/s².
    ///
    /// `tau` is the motor torque on the actuated joint, `external_passive` an external torque on
    /// the passive joint (e.g. a push), both N·m. Uses the closed-form 2×2 inverse; with valid
    /// (validated) parameters `D` is positive definite so the determinant is > 0.
    fn dynamics(
        &self,
        q: &Vector2<f64>,
        qd: &Vector2<f64>,
        tau: f64,
        external_passive: f64,
    ) -> Vector2<f64> {
        let rhs = Vector2::new(external_passive, tau)
            - self.bias(q, qd)
            - self.gravity(q)
            - self.friction().torque(qd);
        solve2(&self.mass_matrix(q), &rhs)
    }

    /// Linearisation `ẋ = A x + B u` about a rest configuration `q0` (q̇ = 0) that is an
    /// equilibrium under the holding torque `u0 = ψ2(q0)` with `ψ1(q0) = 0`; state
    /// `x = [q − q0, q̇]`, input `u = τ − u0`.
    ///
    /// At rest `h` and its derivatives vanish (quadratic in q̇) and the `∂D⁻¹/∂q` term multiplies
    /// the zero net force, so `A = [[0, I], [−D⁻¹ ∂ψ/∂q, −D⁻¹ F_v]]`, `B = [0; D⁻¹ e2]`.
    /// Coulomb friction is not differentiable at rest and is left out.
    fn linearize_about(&self, q0: &Vector2<f64>) -> (Matrix4<f64>, Vector4<f64>) {
        let d = self.mass_matrix(q0);
        let dinv = inverse2(&d);
        let k = -dinv * self.gravity_jacobian(q0);
        let c = -dinv * self.friction().viscous_matrix();
        let b = dinv * Vector2::new(0.0, 1.0);
        let mut a = Matrix4::zeros();
        a[(0, 2)] = 1.0;
        a[(1, 3)] = 1.0;
        for i in 0..2 {
            for j in 0..2 {
                a[(2 + i, j)] = k[(i, j)];
                a[(2 + i, 2 + j)] = c[(i, j)];
            }
        }
        (a, Vector4::new(0.0, 0.0, b[0], b[1]))
    }

    /// Linearisation about the upright equilibrium [`Plant::upright`] (gymnast θ = π, φ = 0;
    /// IWIP q1 = 0), state `[q1 − q1*, q2, q̇1, q̇2]`.
    fn linearize(&self) -> (Matrix4<f64>, Vector4<f64>) {
        self.linearize_about(&self.upright())
    }
}

/// Closed-form inverse of a 2×2 matrix (non-finite entries if singular).
#[inline]
pub fn inverse2(m: &Matrix2<f64>) -> Matrix2<f64> {
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    Matrix2::new(m[(1, 1)], -m[(0, 1)], -m[(1, 0)], m[(0, 0)]) / det
}

/// Solve `m x = b` for a 2×2 `m` by Cramer's rule.
#[inline]
pub fn solve2(m: &Matrix2<f64>, b: &Vector2<f64>) -> Vector2<f64> {
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    Vector2::new(
        (m[(1, 1)] * b[0] - m[(0, 1)] * b[1]) / det,
        (m[(0, 0)] * b[1] - m[(1, 0)] * b[0]) / det,
    )
}

/// Either rig's plant, built from a rig file by [`AnyPlant::from_rig`]; implements [`Plant`] by
/// dispatch so processes need not be generic.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyPlant {
    /// The robotic gymnast (acrobot).
    Gymnast(Gymnast),
    /// The inertia-wheel inverted pendulum.
    Iwip(Iwip),
}

impl AnyPlant {
    /// The plant described by the `[plant]` section of a rig file.
    pub fn from_rig(rig: &crate::RigFile) -> Self {
        Self::from_config(&rig.plant)
    }

    /// The plant of a `[plant]`-shaped configuration.
    pub fn from_config(c: &crate::config::PlantConfig) -> Self {
        match c {
            crate::config::PlantConfig::Gymnast(p) => AnyPlant::Gymnast(Gymnast::new(*p)),
            crate::config::PlantConfig::Iwip(p) => AnyPlant::Iwip(Iwip::new(*p)),
        }
    }

    /// The same plant without friction (e.g. to check the integrator by energy conservation).
    pub fn without_friction(&self) -> Self {
        match self {
            AnyPlant::Gymnast(g) => AnyPlant::Gymnast(Gymnast::new(crate::GymnastParams {
                friction: JointFriction::default(),
                ..g.p
            })),
            AnyPlant::Iwip(w) => AnyPlant::Iwip(Iwip::new(crate::IwipParams {
                friction: JointFriction::default(),
                ..w.p
            })),
        }
    }

    fn inner(&self) -> &dyn Plant {
        match self {
            AnyPlant::Gymnast(p) => p,
            AnyPlant::Iwip(p) => p,
        }
    }
}

impl Plant for AnyPlant {
    fn mass_matrix(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        self.inner().mass_matrix(q)
    }
    fn bias(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> Vector2<f64> {
        self.inner().bias(q, qd)
    }
    fn gravity(&self, q: &Vector2<f64>) -> Vector2<f64> {
        self.inner().gravity(q)
    }
    fn gravity_jacobian(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        self.inner().gravity_jacobian(q)
    }
    fn friction(&self) -> &JointFriction {
        self.inner().friction()
    }
    fn potential_energy(&self, q: &Vector2<f64>) -> f64 {
        self.inner().potential_energy(q)
    }
    fn upright(&self) -> Vector2<f64> {
        self.inner().upright()
    }
}
