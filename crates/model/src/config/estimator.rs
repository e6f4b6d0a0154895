//! `[estimator]`: velocity estimators and their gains.

use serde::{Deserialize, Serialize};

use super::{Checker, LinkConfig};

/// Velocity estimator algorithms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// 3-point backward difference (3f_k − 4f_{k−1} + f_{k−2}) / 2Δt (report eq. 5.1, sign
    /// corrected), optionally low-pass filtered.
    Backward3,
    /// Levant second-order robust exact differentiator (IWIP eq. 28–32).
    Levant,
    /// Model-based Kalman filter.
    Kalman,
}

/// `[estimator.backward3]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Backward3Config {
    /// First-order low-pass cutoff on the difference output, Hz (0 = unfiltered).
    pub cutoff_hz: f64,
}

impl Default for Backward3Config {
    fn default() -> Self {
        Backward3Config { cutoff_hz: 0.0 }
    }
}

/// `[estimator.levant]`: z0' = −λ0 L^{1/3}|z0 − f|^{2/3} sgn(z0 − f) + z1,
/// z1' = −λ1 L^{1/2}|z1 − z0'|^{1/2} sgn(z1 − z0') + z2, z2' = −λ2 L sgn(z2 − z1').
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LevantConfig {
    /// λ0 (dimensionless).
    pub lambda0: f64,
    /// λ1 (dimensionless).
    pub lambda1: f64,
    /// λ2 (dimensionless).
    pub lambda2: f64,
    /// L: bound on the third derivative of the signal, rad/s³.
    pub lipschitz: f64,
    /// Explicit-Euler sub-steps per measurement interval (the sample is held across them), 1…1000.
    pub substeps: u32,
}

impl Default for LevantConfig {
    /// Levant's usual gains λ = 3, 1.5, 1.1 with L = 10.
    fn default() -> Self {
        LevantConfig {
            lambda0: 3.0,
            lambda1: 1.5,
            lambda2: 1.1,
            lipschitz: 10.0,
            substeps: 10,
        }
    }
}

/// Kinematic model of the per-joint Kalman filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KalmanModel {
    /// State [angle, rate], white acceleration noise (`process_accel_std_rad_s2`).
    ConstantVelocity,
    /// State [angle, rate, acceleration], white jerk noise (`process_jerk_std_rad_s3`).
    ConstantAcceleration,
}

/// `[estimator.kalman]`: a per-joint kinematic Kalman filter (time-varying covariance, so gaps
/// between frames are predicted across exactly).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KalmanConfig {
    /// `"constant_velocity"` or `"constant_acceleration"`.
    pub model: KalmanModel,
    /// Constant-acceleration model: white-jerk noise intensity, as the jerk standard deviation
    /// over one second (spectral density = this²), rad/s³.
    pub process_jerk_std_rad_s3: f64,
    /// Constant-velocity model: white-acceleration noise intensity (spectral density = this² · 1 s), rad/s².
    pub process_accel_std_rad_s2: f64,
    /// Measurement noise of the passive-joint angle, rad.
    pub passive_meas_std_rad: f64,
    /// Measurement noise of the actuated-joint angle, rad.
    pub active_meas_std_rad: f64,
}

impl Default for KalmanConfig {
    fn default() -> Self {
        KalmanConfig {
            model: KalmanModel::ConstantAcceleration,
            process_jerk_std_rad_s3: 300.0,
            process_accel_std_rad_s2: 20.0,
            passive_meas_std_rad: 0.0009,
            active_meas_std_rad: 0.002,
        }
    }
}

/// `[estimator]`: which estimator, and its gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Estimator for both joints unless overridden below.
    pub kind: EstimatorKind,
    /// Override for the passive joint.
    #[serde(default)]
    pub passive_kind: Option<EstimatorKind>,
    /// Override for the actuated joint.
    #[serde(default)]
    pub active_kind: Option<EstimatorKind>,
    /// `[estimator.backward3]`.
    #[serde(default)]
    pub backward3: Backward3Config,
    /// `[estimator.levant]`.
    #[serde(default)]
    pub levant: LevantConfig,
    /// `[estimator.kalman]`.
    #[serde(default)]
    pub kalman: KalmanConfig,
}

impl EstimatorConfig {
    /// Estimator of the passive joint.
    pub fn passive(&self) -> EstimatorKind {
        self.passive_kind.unwrap_or(self.kind)
    }
    /// Estimator of the actuated joint.
    pub fn active(&self) -> EstimatorKind {
        self.active_kind.unwrap_or(self.kind)
    }
}

impl EstimatorConfig {
    /// The low-pass cutoff is checked against `[link]`'s Nyquist rate.
    pub(super) fn check(&self, v: &mut Checker, link: &LinkConfig) {
        let e = self;
        let period_us = link.stream_period_us as f64;
        let nyquist = if period_us > 0.0 {
            0.5e6 / period_us
        } else {
            0.0
        };
        let c = e.backward3.cutoff_hz;
        if !(c.is_finite() && c >= 0.0 && c < nyquist) {
            v.err(
                "estimator.backward3.cutoff_hz",
                format!("must be >= 0 and < the Nyquist rate ({nyquist} Hz), got {c}"),
            );
        }
        v.pos_max("estimator.levant.lambda0", e.levant.lambda0, 1e4);
        v.pos_max("estimator.levant.lambda1", e.levant.lambda1, 1e4);
        v.pos_max("estimator.levant.lambda2", e.levant.lambda2, 1e4);
        v.pos_max("estimator.levant.lipschitz", e.levant.lipschitz, 1e9);
        v.urange(
            "estimator.levant.substeps",
            e.levant.substeps as u64,
            1,
            1000,
        );
        v.pos_max(
            "estimator.kalman.process_jerk_std_rad_s3",
            e.kalman.process_jerk_std_rad_s3,
            1e9,
        );
        v.pos_max(
            "estimator.kalman.process_accel_std_rad_s2",
            e.kalman.process_accel_std_rad_s2,
            1e6,
        );
        v.pos_max(
            "estimator.kalman.passive_meas_std_rad",
            e.kalman.passive_meas_std_rad,
            1.0,
        );
        v.pos_max(
            "estimator.kalman.active_meas_std_rad",
            e.kalman.active_meas_std_rad,
            1.0,
        );
    }
}
