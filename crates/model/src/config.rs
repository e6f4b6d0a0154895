//! The rig file: one TOML document describing a rig (plant, motor, sensors, link, timing,
//! estimator, controller, safety, logging, real-time settings, simulation).
//!
//! Parsing is strict — every struct has `deny_unknown_fields` — and never panics. After
//! parsing, [`RigFile::validate`] range-checks every number; each problem is reported with its
//! full dotted key (`plant.link1_mass_kg: must be > 0, got -1`). Parse errors from `toml` name
//! the key and line; errors from [`RigFile::from_path`] are prefixed with the file path.
//!
//! `[plant]` and `[controller]` depend on `rig.kind`: the kind is read first, then the whole
//! document is deserialised against that kind's schema, so a gymnast key in an IWIP file is an
//! unknown-key error. `rigs/gymnast.toml` is compiled in as [`RigFile::default_gymnast`].

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::calibration::{
    wrap_pi, CurrentSenseCalibration, EncoderCalibration, MotorConfig, PotCalibration,
};
use crate::gymnast::GymnastParams;
use crate::iwip::IwipParams;
use crate::plant::{AnyPlant, JointFriction};

/// The gymnast rig file shipped in `rigs/gymnast.toml`, compiled in.
pub const GYMNAST_TOML: &str = include_str!("../../../rigs/gymnast.toml");
/// The IWIP rig file shipped in `rigs/iwip.toml`, compiled in.
pub const IWIP_TOML: &str = include_str!("../../../rigs/iwip.toml");

/// Longest stream line budgeted per cycle, bytes: `$` + t (10 digits, u32) + `,` + theta (4) +
/// `,` + phi (7 chars, ±9 999 999 edges) + `,` + tau (4) + `\r\n`.
pub const STREAM_LINE_MAX_BYTES: u32 = 31;
/// Longest PC answer per cycle, bytes: `$I,1\r\n` (direction change) + `$F,100\r\n`.
pub const ANSWER_MAX_BYTES: u32 = 14;
/// Bits on the wire per byte (8N1: start + 8 data + stop).
pub const BITS_PER_BYTE: u32 = 10;

// ---------------------------------------------------------------------------------------------
// Errors

/// One invalid value: the full dotted key and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// Full dotted key, e.g. `plant.link1_mass_kg` or `simulation.pushes[1].t_s`.
    pub key: String,
    /// What is wrong, e.g. `must be > 0, got -1`.
    pub message: String,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

/// Why a rig file could not be used.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error text.
        message: String,
    },
    /// TOML syntax error, unknown key, wrong type or missing key.
    Parse {
        /// The file, when read from one.
        path: Option<PathBuf>,
        /// Dotted key the error is at, when it could be located.
        key: Option<String>,
        /// The parser's message (with line and column).
        message: String,
    },
    /// Parsed, but values out of range.
    Invalid {
        /// The file, when read from one.
        path: Option<PathBuf>,
        /// Every problem found.
        errors: Vec<FieldError>,
    },
}

impl ConfigError {
    fn with_path(self, p: &Path) -> Self {
        match self {
            ConfigError::Parse { key, message, .. } => ConfigError::Parse {
                path: Some(p.to_path_buf()),
                key,
                message,
            },
            ConfigError::Invalid { errors, .. } => ConfigError::Invalid {
                path: Some(p.to_path_buf()),
                errors,
            },
            e => e,
        }
    }

    /// The invalid fields (empty for I/O and parse errors).
    pub fn field_errors(&self) -> &[FieldError] {
        match self {
            ConfigError::Invalid { errors, .. } => errors,
            _ => &[],
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Io { path, message } => write!(f, "{}: {}", path.display(), message),
            ConfigError::Parse { path, key, message } => {
                if let Some(p) = path {
                    write!(f, "{}: ", p.display())?;
                }
                if let Some(k) = key {
                    write!(f, "{k}: ")?;
                }
                write!(f, "{}", message.trim_end())
            }
            ConfigError::Invalid { path, errors } => {
                if let Some(p) = path {
                    write!(f, "{}: ", p.display())?;
                }
                let parts: Vec<String> = errors.iter().map(|e| e.to_string()).collect();
                write!(f, "{}", parts.join("; "))
            }
        }
    }
}

impl std::error::Error for ConfigError {}

// ---------------------------------------------------------------------------------------------
// Sections

/// Which rig a file describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RigKind {
    /// Two-link robotic gymnast (acrobot).
    Gymnast,
    /// Inertia-wheel inverted pendulum.
    Iwip,
}

/// `[rig]`: identity of the rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigSection {
    /// Human-readable name, shown by `rig status` and written into logs.
    pub name: String,
    /// `"gymnast"` or `"iwip"`; selects the `[plant]` and `[controller]` schemas.
    pub kind: RigKind,
    /// Free text.
    #[serde(default)]
    pub description: Option<String>,
}

/// `[plant]`: body parameters of the rig's kind (see [`GymnastParams`], [`IwipParams`]),
/// including `[plant.friction]` ([`JointFriction`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum PlantConfig {
    /// Gymnast body parameters.
    Gymnast(GymnastParams),
    /// IWIP body parameters.
    Iwip(IwipParams),
}

/// `[sensors]`: calibration of the board's three channels, plus simulation noise seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorsConfig {
    /// `[sensors.passive_pot]`: potentiometer on θ (gymnast) / q1 (IWIP), `theta_raw`.
    pub passive_pot: PotCalibration,
    /// `[sensors.active_encoder]`: encoder on φ (gymnast) / q2 (IWIP), `phi_raw`.
    pub active_encoder: EncoderCalibration,
    /// `[sensors.current]`: motor current sense, `tau_raw`.
    pub current: CurrentSenseCalibration,
    /// Simulation only: seed of the sensor-noise generator.
    #[serde(default)]
    pub noise_seed: u64,
}

/// `[link]`: the serial link to the board.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// Baud rate, bit/s (8N1: 10 bits per byte).
    pub baud: u32,
    /// Board stream period (one measurement frame per period), µs.
    pub stream_period_us: u32,
    /// Default serial device (the command line's `--port` wins), e.g. `/dev/ttyUSB0`.
    #[serde(default)]
    pub port: Option<String>,
    /// How long `rig-io` waits for a command echo before giving up on it, ms.
    pub echo_timeout_ms: u32,
}

impl LinkConfig {
    /// Wire time of one byte, µs.
    pub fn byte_time_us(&self) -> f64 {
        BITS_PER_BYTE as f64 * 1e6 / self.baud as f64
    }
    /// Wire time of the longest stream line, µs.
    pub fn stream_line_time_us(&self) -> f64 {
        STREAM_LINE_MAX_BYTES as f64 * self.byte_time_us()
    }
    /// Wire time of the longest per-cycle answer, µs.
    pub fn answer_time_us(&self) -> f64 {
        ANSWER_MAX_BYTES as f64 * self.byte_time_us()
    }
    /// Stream period, s.
    pub fn period_s(&self) -> f64 {
        self.stream_period_us as f64 * 1e-6
    }
}

/// `[timing]`: per-cycle deadlines and liveness timing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    /// The actuation must reach `rig-io` this long after the frame's receive time, µs
    /// (< period, leaving room for the answer's bytes on the wire).
    pub actuation_deadline_us: u32,
    /// `rig-io`'s last-line watchdog: zero duty when no fresh actuation for this long, ms.
    pub io_watchdog_ms: u32,
    /// Every process publishes a heartbeat at this period, ms.
    pub heartbeat_period_ms: u32,
    /// A process whose heartbeat is older than this is considered dead, ms.
    pub heartbeat_timeout_ms: u32,
}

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

/// `[controller.swing_up]` (gymnast): collocated partial feedback linearisation (Spong) with
/// φ_d = α arctan(θ̇) (report eq. 3.8) and the report's α schedule by θ (wrapped to [−π, π)):
/// `alpha_bottom_rad` for |θ| < `bottom_below_rad`, `alpha_top_negative_rad` for
/// θ < −`top_above_rad`, `alpha_top_positive_rad` for θ > `top_above_rad`, and
/// `alpha_mid_rad` in between (the report leaves that band undefined).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwingUpConfig {
    /// Proportional gain on φ_d − φ, 1/s².
    pub kp: f64,
    /// Derivative gain on φ̇_d − φ̇, 1/s.
    pub kd: f64,
    /// α near the bottom, rad (report: π/2).
    pub alpha_bottom_rad: f64,
    /// |θ| below which `alpha_bottom_rad` applies, rad (report: π/2).
    pub bottom_below_rad: f64,
    /// α between the bottom and top bands, rad (report: undefined; π/12 here).
    pub alpha_mid_rad: f64,
    /// |θ| above which a top value applies, rad (report: π/1.1).
    pub top_above_rad: f64,
    /// α for θ < −`top_above_rad`, rad (report: π/12).
    pub alpha_top_negative_rad: f64,
    /// α for θ > `top_above_rad`, rad (report: π/24).
    pub alpha_top_positive_rad: f64,
    /// Energy-aware shaping (not in the report): α is multiplied by
    /// clamp((E_top − E) / `energy_band_j`, −1, 1), so pumping stops, and reverses, as the total
    /// energy E reaches that of the handstand E_top, and link 2 straightens for the coast to the
    /// top. 0 disables the shaping (the report's literal law), J.
    #[serde(default = "default_energy_band")]
    pub energy_band_j: f64,
    /// The shaping aims at E_top + this, so the straightened pendulum crosses the handstand
    /// slowly instead of creeping towards it forever, J.
    #[serde(default)]
    pub energy_offset_j: f64,
    /// Rate gain k in φ_d = α atan(k θ̇), s (report: 1). Larger values pump at full amplitude
    /// from small swings on, so small initial pushes swing up sooner.
    #[serde(default = "default_atan_gain")]
    pub atan_gain_s: f64,
    /// What shapes the reference (not in the report's default): `"theta_dot"` (θ̇, the
    /// report) or `"momentum"` — (d11 θ̇ + d12 φ̇)/d11, the angular momentum of both links about
    /// the bar divided by d11. It equals θ̇ while link 2 is still, but the motor cannot change it
    /// (only gravity does), so link 2's own swing does not feed back into its reference.
    #[serde(default)]
    pub reference_rate: ReferenceRate,
    /// Experimental, off by default: adapt the energy aim at each turning point near the top
    /// (up when a swing turns back within 1 rad of the handstand, down when it passes over), to
    /// make up for unmodelled friction; 0 disables, J per turning point.
    #[serde(default)]
    pub energy_offset_step_j: f64,
}

/// The rate in the swing-up reference φ_d = α atan(k w).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceRate {
    /// w = θ̇ (report eq. 3.8).
    #[default]
    ThetaDot,
    /// w = (d11 θ̇ + d12 φ̇)/d11.
    Momentum,
}

fn default_atan_gain() -> f64 {
    1.0
}

fn default_energy_band() -> f64 {
    0.0
}

/// Balance design methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BalanceMethod {
    /// Linear-quadratic regulator on the linearisation at the top.
    Lqr,
    /// Pole placement at `poles`.
    Poles,
}

/// `[controller.balance]` (gymnast): full-state feedback about θ = π, φ = 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BalanceConfig {
    /// `"lqr"` or `"poles"`.
    pub method: BalanceMethod,
    /// Closed-loop poles as `[re, im]` pairs, 1/s (complex ones in conjugate pairs).
    pub poles: Vec<[f64; 2]>,
    /// LQR state weights for `[θ−π, φ, θ̇, φ̇]` (rad⁻², rad⁻², s²/rad², s²/rad²).
    pub lqr_q_diag: [f64; 4],
    /// LQR input weight, 1/(N·m)².
    pub lqr_r: f64,
    /// Integral action on φ while balancing: the time constant with which it takes a constant
    /// φ offset out, s (0: none). The balance is soft along its equilibrium manifold, so a
    /// constant bias of the measured φ (the encoder's half edge, the power-up zero) moves the
    /// equilibrium by about 12 times the bias; the integral drives the measured φ to zero
    /// instead. Its gain follows from the design's static φ response to torque. Reset at
    /// capture; runs only near the handstand.
    #[serde(default)]
    pub phi_integral_time_s: f64,
    /// Largest torque the integral may contribute, N·m.
    #[serde(default)]
    pub phi_integral_limit_nm: f64,
}

/// Which state the gymnast laws run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObserverKind {
    /// The estimator's state as published.
    None,
    /// Balance only: a steady-state Kalman observer of the linearisation at the handstand; the
    /// swing-up runs on the estimator's state.
    Linear,
    /// Both laws: an extended Kalman filter on the full nonlinear model.
    Ekf,
}

/// `[controller.observer]` (gymnast, not in the report): a model-based observer inside the
/// controller, driven by the torque actually applied (duty-quantised, zero when disarmed) and
/// corrected with the measured angles only; its rates replace the estimator's. Needed with the
/// board's quantised sensors (docs/CONTROL.md "State observer"). The measurement noise is
/// `[estimator.kalman]`'s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// `"none"`, `"linear"` or `"ekf"`.
    pub kind: ObserverKind,
    /// Unmodelled torque on the passive joint (bar bearing), standard deviation per stream
    /// period, N·m.
    pub passive_torque_std_nm: f64,
    /// Unmodelled torque on the actuated joint (gearbox friction, duty-to-torque error),
    /// standard deviation per stream period, N·m.
    pub active_torque_std_nm: f64,
    /// From a frame to its torque taking effect at the motor (the answer's wire time), s.
    pub actuation_delay_s: f64,
    /// `"ekf"`: RK4 steps per stream period of the prediction, 1…100.
    pub substeps: u32,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        ObserverConfig {
            kind: ObserverKind::None,
            passive_torque_std_nm: 0.05,
            active_torque_std_nm: 0.05,
            actuation_delay_s: 0.0,
            substeps: 4,
        }
    }
}

/// `[controller.switching]` (gymnast): swing-up → balance capture and release.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwitchConfig {
    /// Capture when |wrap(θ − π)| < this, rad.
    pub capture_theta_rad: f64,
    /// … and |φ| < this, rad.
    pub capture_phi_rad: f64,
    /// … and |θ̇|, |φ̇| < this, rad/s.
    pub capture_rate_rad_s: f64,
    /// Back to swing-up when |wrap(θ − π)| > this, rad (> capture_theta_rad).
    pub release_theta_rad: f64,
    /// Capture also needs the torque the linearised balance loop will request from this state
    /// on, max_t |K e^{(A−BK)t} x|, to stay below this × the torque limit (so the balance law is
    /// never handed a state on which it saturates); 0 disables, dimensionless.
    #[serde(default = "default_capture_level")]
    pub capture_level: f64,
}

fn default_capture_level() -> f64 {
    0.0
}

/// `[controller]` for the gymnast.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GymnastControllerConfig {
    /// `[controller.swing_up]`.
    pub swing_up: SwingUpConfig,
    /// `[controller.balance]`.
    pub balance: BalanceConfig,
    /// `[controller.switching]`.
    pub switching: SwitchConfig,
    /// `[controller.observer]` (optional; default: none).
    #[serde(default)]
    pub observer: ObserverConfig,
}

/// How the RISE output μ becomes the wheel acceleration command u.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RiseOutputScale {
    /// u = μ (the paper, literally; does not stabilise the assumed plant).
    Literal,
    /// u = (d11 / I2) μ (scaled to the pendulum's acceleration).
    D11OverI2,
}

/// `[controller.rise]` (IWIP): RISE on the strict-feedback form (IWIP eq. 45–50, Table 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RiseConfig {
    /// α1 in e2 = ė1 + α1 e1, 1/s.
    pub alpha1: f64,
    /// α2 in ν̇ = (ks + 1) α2 e2 + β sgn(e2), 1/s.
    pub alpha2: f64,
    /// ks, feedback gain (dimensionless in the paper's scaling).
    pub ks: f64,
    /// β, sign-term gain.
    pub beta: f64,
    /// `"literal"` or `"d11_over_i2"`.
    pub output_scale: RiseOutputScale,
}

/// `[controller]` for the IWIP.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IwipControllerConfig {
    /// `[controller.rise]`.
    pub rise: RiseConfig,
}

/// `[controller]`: control-law gains of the rig's kind.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
// Built once at start; boxing the gymnast's variant would only complicate every match.
#[allow(clippy::large_enum_variant)]
pub enum ControllerConfig {
    /// Gymnast swing-up + balance.
    Gymnast(GymnastControllerConfig),
    /// IWIP RISE.
    Iwip(IwipControllerConfig),
}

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
    /// Output torque limit, N·m (≤ motor stall torque; gymnast 0.5 × 7.646 = 3.823).
    pub torque_limit_nm: f64,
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

/// `[logging]`: MCAP output of `rig-logger`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoggingConfig {
    /// Output directory (relative to the working directory).
    pub directory: PathBuf,
    /// Start a new file after this many MiB.
    pub rotate_mb: u32,
    /// … or after this many seconds.
    pub rotate_s: u32,
    /// Flush to disk at least this often, ms (≤ 1000).
    pub flush_ms: u32,
}

/// `[realtime.priority]`: SCHED_FIFO priority per process (1–99; 0 = normal scheduling;
/// absent = `base_priority`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessPriorities {
    /// `rig-io`.
    pub io: Option<u8>,
    /// `rig-estimator`.
    pub estimator: Option<u8>,
    /// `rig-controller`.
    pub controller: Option<u8>,
    /// `rig-supervisor`.
    pub supervisor: Option<u8>,
    /// `rig-logger`.
    pub logger: Option<u8>,
    /// `rig-simplant`.
    pub simplant: Option<u8>,
}

/// `[realtime]`: scheduling requests (refused requests are reported once and ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// Request real-time scheduling at all.
    pub enabled: bool,
    /// SCHED_FIFO priority for processes not listed in `[realtime.priority]`, 1–99.
    pub base_priority: u8,
    /// Per-process overrides.
    #[serde(default)]
    pub priority: ProcessPriorities,
    /// CPUs to pin every process to (empty = no pinning).
    #[serde(default)]
    pub cpu_affinity: Vec<usize>,
    /// Lock all memory (mlockall) to avoid page faults.
    pub mlockall: bool,
}

impl RealtimeConfig {
    /// The SCHED_FIFO priority a process should request, or None for normal scheduling.
    pub fn priority_for(&self, p: ProcessName) -> Option<u8> {
        if !self.enabled {
            return None;
        }
        let pr = &self.priority;
        let v = match p {
            ProcessName::Io => pr.io,
            ProcessName::Estimator => pr.estimator,
            ProcessName::Controller => pr.controller,
            ProcessName::Supervisor => pr.supervisor,
            ProcessName::Logger => pr.logger,
            ProcessName::Simplant => pr.simplant,
        }
        .unwrap_or(self.base_priority);
        (v > 0).then_some(v)
    }
}

/// One push: an external torque pulse on the passive joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Push {
    /// Start time, s of simulated time since the plant was released (see
    /// `simulation.hold_until_command`; otherwise since start).
    pub t_s: f64,
    /// Torque on the passive joint, N·m.
    pub torque_nm: f64,
    /// Duration, s.
    pub duration_s: f64,
}

/// `[simulation]`: `rig-simplant` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    /// Internal RK4 step, s (default 1e-4).
    #[serde(default = "default_step")]
    pub step_s: f64,
    /// Initial angles `[passive, active]`, rad.
    pub initial_q_rad: [f64; 2],
    /// Initial rates `[passive, active]`, rad/s.
    #[serde(default)]
    pub initial_qd_rad_s: [f64; 2],
    /// `[[simulation.pushes]]`: torque pulses on the passive joint.
    #[serde(default)]
    pub pushes: Vec<Push>,
    /// Lock-step: simulated time advances one stream period per answered frame instead of with
    /// the wall clock.
    #[serde(default)]
    pub lock_step: bool,
    /// In lock-step, advance anyway after waiting this long (wall clock) for an answer, ms.
    pub lock_step_timeout_ms: u32,
    /// Hold the plant at its initial state (as by hand) until the first non-zero duty command;
    /// push times then count from that release.
    #[serde(default)]
    pub hold_until_command: bool,
}

fn default_step() -> f64 {
    1e-4
}

// ---------------------------------------------------------------------------------------------
// The file

/// A parsed and validated rig file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RigFile {
    /// `[rig]`.
    pub rig: RigSection,
    /// `[plant]`.
    pub plant: PlantConfig,
    /// `[motor]`.
    pub motor: MotorConfig,
    /// `[sensors]`.
    pub sensors: SensorsConfig,
    /// `[link]`.
    pub link: LinkConfig,
    /// `[timing]`.
    pub timing: TimingConfig,
    /// `[estimator]`.
    pub estimator: EstimatorConfig,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[safety]`.
    pub safety: SafetyConfig,
    /// `[logging]`.
    pub logging: LoggingConfig,
    /// `[realtime]`.
    pub realtime: RealtimeConfig,
    /// `[simulation]`.
    pub simulation: SimulationConfig,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Repr<P, C> {
    rig: RigSection,
    plant: P,
    motor: MotorConfig,
    sensors: SensorsConfig,
    link: LinkConfig,
    timing: TimingConfig,
    estimator: EstimatorConfig,
    controller: C,
    safety: SafetyConfig,
    logging: LoggingConfig,
    realtime: RealtimeConfig,
    simulation: SimulationConfig,
}

impl<P, C> Repr<P, C> {
    fn into_rig(self, plant: fn(P) -> PlantConfig, ctl: fn(C) -> ControllerConfig) -> RigFile {
        RigFile {
            rig: self.rig,
            plant: plant(self.plant),
            motor: self.motor,
            sensors: self.sensors,
            link: self.link,
            timing: self.timing,
            estimator: self.estimator,
            controller: ctl(self.controller),
            safety: self.safety,
            logging: self.logging,
            realtime: self.realtime,
            simulation: self.simulation,
        }
    }
}

/// Best-effort dotted key at a byte offset of the TOML text: the nearest `[table]` header above
/// and the key at the start of the line.
fn key_at(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let before = text.get(..offset)?;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = text.get(line_start..)?.lines().next().unwrap_or("");
    let trimmed = line.trim();
    let key = if trimmed.starts_with('[') {
        None
    } else {
        trimmed
            .split('=')
            .next()
            .map(|k| k.trim().to_string())
            .filter(|k| !k.is_empty() && !k.starts_with('#'))
    };
    let header = before.get(..line_start)?.lines().rev().find_map(|l| {
        let l = l.trim();
        if l.starts_with('[') {
            Some(
                l.trim_start_matches('[')
                    .split(']')
                    .next()
                    .unwrap_or("")
                    .trim()
                    .to_string(),
            )
        } else {
            None
        }
    });
    let header = if trimmed.starts_with('[') {
        Some(
            trimmed
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string(),
        )
    } else {
        header
    };
    match (header, key) {
        (Some(h), Some(k)) if !h.is_empty() => Some(format!("{h}.{k}")),
        (_, Some(k)) => Some(k),
        (Some(h), None) if !h.is_empty() => Some(h),
        _ => None,
    }
}

fn parse_error(text: &str, e: toml::de::Error) -> ConfigError {
    let key = e.span().and_then(|s| key_at(text, s.start));
    ConfigError::Parse {
        path: None,
        key,
        message: e.to_string(),
    }
}

impl RigFile {
    /// Read, parse and validate a rig file; errors are prefixed with the path.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_str(&text).map_err(|e| e.with_path(path))
    }

    /// Parse and validate rig-file text.
    #[allow(clippy::should_implement_trait)]
    pub fn from_str(text: &str) -> Result<Self, ConfigError> {
        let rig = Self::parse_unvalidated(text)?;
        rig.validate()?;
        Ok(rig)
    }

    /// Parse without range checks (for tools that want to show every problem themselves).
    pub fn parse_unvalidated(text: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| parse_error(text, e))?;
        let kind = table
            .get("rig")
            .and_then(|r| r.as_table())
            .and_then(|r| r.get("kind"));
        let kind = match kind.and_then(|k| k.as_str()) {
            Some("gymnast") => RigKind::Gymnast,
            Some("iwip") => RigKind::Iwip,
            _ => {
                let got = kind.map_or("nothing".to_string(), |k| k.to_string());
                return Err(ConfigError::Parse {
                    path: None,
                    key: Some("rig.kind".into()),
                    message: format!("must be \"gymnast\" or \"iwip\", got {got}"),
                });
            }
        };
        match kind {
            RigKind::Gymnast => {
                toml::from_str::<Repr<GymnastParams, GymnastControllerConfig>>(text)
                    .map(|r| r.into_rig(PlantConfig::Gymnast, ControllerConfig::Gymnast))
            }
            RigKind::Iwip => toml::from_str::<Repr<IwipParams, IwipControllerConfig>>(text)
                .map(|r| r.into_rig(PlantConfig::Iwip, ControllerConfig::Iwip)),
        }
        .map_err(|e| parse_error(text, e))
    }

    /// The rig file at `path`, or the compiled-in gymnast when none is given — what every
    /// process does with its `--rig` flag. The error names the file and the key.
    pub fn load(path: Option<&Path>) -> Result<Self, String> {
        match path {
            Some(p) => Self::from_path(p).map_err(|e| e.to_string()),
            None => Ok(Self::default_gymnast()),
        }
    }

    /// The compiled-in `rigs/gymnast.toml`.
    pub fn default_gymnast() -> Self {
        // The shipped file is fixed at compile time and checked by the unit tests, so this
        // cannot fail at run time on any input.
        match Self::from_str(GYMNAST_TOML) {
            Ok(r) => r,
            Err(e) => unreachable!("compiled-in rigs/gymnast.toml is invalid: {e}"),
        }
    }

    /// The compiled-in `rigs/iwip.toml`.
    pub fn default_iwip() -> Self {
        match Self::from_str(IWIP_TOML) {
            Ok(r) => r,
            Err(e) => unreachable!("compiled-in rigs/iwip.toml is invalid: {e}"),
        }
    }

    /// The rig's kind.
    pub fn kind(&self) -> RigKind {
        self.rig.kind
    }

    /// The plant model built from `[plant]`.
    pub fn plant_model(&self) -> AnyPlant {
        AnyPlant::from_rig(self)
    }

    /// Gymnast controller gains, if this is a gymnast rig.
    pub fn gymnast_controller(&self) -> Option<&GymnastControllerConfig> {
        match &self.controller {
            ControllerConfig::Gymnast(c) => Some(c),
            ControllerConfig::Iwip(_) => None,
        }
    }

    /// IWIP controller gains, if this is an IWIP rig.
    pub fn iwip_controller(&self) -> Option<&IwipControllerConfig> {
        match &self.controller {
            ControllerConfig::Iwip(c) => Some(c),
            ControllerConfig::Gymnast(_) => None,
        }
    }

    /// Range-check every value; all problems are returned at once.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut v = Checker::default();
        self.check(&mut v);
        if v.errors.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                path: None,
                errors: v.errors,
            })
        }
    }

    fn check(&self, v: &mut Checker) {
        if self.rig.name.trim().is_empty() {
            v.err("rig.name", "must not be empty".into());
        }

        // plant
        match &self.plant {
            PlantConfig::Gymnast(p) => {
                v.range("plant.g_m_s2", p.g_m_s2, 0.0, 100.0);
                v.pos_max("plant.link1_length_m", p.link1_length_m, 10.0);
                v.pos_max("plant.link1_com_m", p.link1_com_m, 10.0);
                v.pos_max("plant.link1_mass_kg", p.link1_mass_kg, 1000.0);
                v.pos_max("plant.link1_inertia_kg_m2", p.link1_inertia_kg_m2, 100.0);
                v.pos_max("plant.link2_length_m", p.link2_length_m, 10.0);
                v.pos_max("plant.link2_com_m", p.link2_com_m, 10.0);
                v.pos_max("plant.link2_mass_kg", p.link2_mass_kg, 1000.0);
                v.pos_max("plant.link2_inertia_kg_m2", p.link2_inertia_kg_m2, 100.0);
                if p.link2_com_m > p.link2_length_m {
                    v.err(
                        "plant.link2_com_m",
                        format!(
                            "must be <= plant.link2_length_m ({}), got {}",
                            p.link2_length_m, p.link2_com_m
                        ),
                    );
                }
                check_friction(v, &p.friction);
            }
            PlantConfig::Iwip(p) => {
                v.range("plant.g_m_s2", p.g_m_s2, 0.0, 100.0);
                v.pos_max("plant.pendulum_mass_kg", p.pendulum_mass_kg, 1000.0);
                v.range("plant.pendulum_com_m", p.pendulum_com_m, 0.0, 10.0);
                v.pos_max(
                    "plant.pendulum_inertia_kg_m2",
                    p.pendulum_inertia_kg_m2,
                    100.0,
                );
                v.pos_max("plant.wheel_mass_kg", p.wheel_mass_kg, 1000.0);
                v.pos_max("plant.wheel_distance_m", p.wheel_distance_m, 10.0);
                v.pos_max("plant.wheel_inertia_kg_m2", p.wheel_inertia_kg_m2, 100.0);
                check_friction(v, &p.friction);
            }
        }

        // motor
        let m = &self.motor;
        v.pos_max("motor.stall_torque_nm", m.stall_torque_nm, 1000.0);
        v.range("motor.gear_ratio", m.gear_ratio, 1.0, 10000.0);
        v.pos_max(
            "motor.torque_constant_nm_per_a",
            m.torque_constant_nm_per_a,
            100.0,
        );
        v.range("motor.backlash_rad", m.backlash_rad, 0.0, 0.5);
        v.pos_max("motor.no_load_speed_rad_s", m.no_load_speed_rad_s, 10000.0);

        // sensors
        let s = &self.sensors;
        let pc = s.passive_pot.counts_per_rev;
        v.urange("sensors.passive_pot.counts_per_rev", pc as u64, 16, 4096);
        let z = s.passive_pot.zero_offset_counts;
        if !(z.is_finite() && z >= 0.0 && z < pc as f64) {
            v.err(
                "sensors.passive_pot.zero_offset_counts",
                format!("must be >= 0 and < sensors.passive_pot.counts_per_rev ({pc}), got {z}"),
            );
        }
        v.sign("sensors.passive_pot.sign", s.passive_pot.sign);
        v.range(
            "sensors.passive_pot.noise_std_counts",
            s.passive_pot.noise_std_counts,
            0.0,
            100.0,
        );
        v.urange(
            "sensors.active_encoder.edges_per_rev",
            s.active_encoder.edges_per_rev as u64,
            4,
            1 << 24,
        );
        v.sign("sensors.active_encoder.sign", s.active_encoder.sign);
        v.range(
            "sensors.current.offset_counts",
            s.current.offset_counts,
            0.0,
            4095.0,
        );
        v.pos_max("sensors.current.nm_per_count", s.current.nm_per_count, 1.0);
        v.range(
            "sensors.current.noise_std_counts",
            s.current.noise_std_counts,
            0.0,
            100.0,
        );

        // link
        let l = &self.link;
        v.urange("link.baud", l.baud as u64, 1200, 4_000_000);
        v.urange(
            "link.stream_period_us",
            l.stream_period_us as u64,
            250,
            1_000_000,
        );
        v.urange("link.echo_timeout_ms", l.echo_timeout_ms as u64, 1, 10_000);
        let period_us = l.stream_period_us as f64;
        if l.baud > 0 {
            let need = l.stream_line_time_us() + l.answer_time_us();
            if need > period_us {
                v.err(
                    "link.stream_period_us",
                    format!(
                        "a {STREAM_LINE_MAX_BYTES}-byte stream line plus a {ANSWER_MAX_BYTES}-byte \
                         answer need {need:.0} us at {} baud, more than the period, got {}",
                        l.baud, l.stream_period_us
                    ),
                );
            }
        }

        // timing
        let t = &self.timing;
        let dl = t.actuation_deadline_us as f64;
        if !(dl > 0.0 && dl < period_us) {
            v.err(
                "timing.actuation_deadline_us",
                format!(
                    "must be > 0 and < link.stream_period_us ({}), got {}",
                    l.stream_period_us, t.actuation_deadline_us
                ),
            );
        } else if l.baud > 0 && dl + l.answer_time_us() > period_us {
            v.err(
                "timing.actuation_deadline_us",
                format!(
                    "must leave {:.0} us for the answer bytes before the next frame \
                     (<= {:.0}), got {}",
                    l.answer_time_us(),
                    period_us - l.answer_time_us(),
                    t.actuation_deadline_us
                ),
            );
        }
        let period_ms = period_us / 1000.0;
        if (t.io_watchdog_ms as f64) < period_ms || t.io_watchdog_ms > 1000 {
            v.err(
                "timing.io_watchdog_ms",
                format!(
                    "must be >= one stream period ({period_ms} ms) and <= 1000, got {}",
                    t.io_watchdog_ms
                ),
            );
        }
        v.urange(
            "timing.heartbeat_period_ms",
            t.heartbeat_period_ms as u64,
            1,
            10_000,
        );
        if t.heartbeat_timeout_ms <= t.heartbeat_period_ms || t.heartbeat_timeout_ms > 60_000 {
            v.err(
                "timing.heartbeat_timeout_ms",
                format!(
                    "must be > timing.heartbeat_period_ms ({}) and <= 60000, got {}",
                    t.heartbeat_period_ms, t.heartbeat_timeout_ms
                ),
            );
        }

        // estimator
        let e = &self.estimator;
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

        // controller
        match &self.controller {
            ControllerConfig::Gymnast(c) => {
                let s = &c.swing_up;
                v.range("controller.swing_up.kp", s.kp, 0.0, 1e4);
                v.range("controller.swing_up.kd", s.kd, 0.0, 1e4);
                let half = std::f64::consts::FRAC_PI_2;
                let pi = std::f64::consts::PI;
                v.range(
                    "controller.swing_up.alpha_bottom_rad",
                    s.alpha_bottom_rad,
                    0.0,
                    half,
                );
                v.range(
                    "controller.swing_up.alpha_mid_rad",
                    s.alpha_mid_rad,
                    0.0,
                    half,
                );
                v.range(
                    "controller.swing_up.alpha_top_negative_rad",
                    s.alpha_top_negative_rad,
                    0.0,
                    half,
                );
                v.range(
                    "controller.swing_up.alpha_top_positive_rad",
                    s.alpha_top_positive_rad,
                    0.0,
                    half,
                );
                v.range(
                    "controller.swing_up.bottom_below_rad",
                    s.bottom_below_rad,
                    0.0,
                    pi,
                );
                v.range(
                    "controller.swing_up.top_above_rad",
                    s.top_above_rad,
                    0.0,
                    pi,
                );
                if s.top_above_rad < s.bottom_below_rad {
                    v.err(
                        "controller.swing_up.top_above_rad",
                        format!(
                            "must be >= controller.swing_up.bottom_below_rad ({}), got {}",
                            s.bottom_below_rad, s.top_above_rad
                        ),
                    );
                }
                let b = &c.balance;
                if b.poles.len() != 4 {
                    v.err(
                        "controller.balance.poles",
                        format!("must list 4 poles as [re, im] pairs, got {}", b.poles.len()),
                    );
                }
                for (i, [re, im]) in b.poles.iter().enumerate() {
                    v.range(
                        &format!("controller.balance.poles[{i}][0]"),
                        *re,
                        -1e4,
                        -1e-9,
                    );
                    v.range(&format!("controller.balance.poles[{i}][1]"), *im, -1e4, 1e4);
                    if *im != 0.0 && !b.poles.iter().any(|[r2, i2]| r2 == re && *i2 == -*im) {
                        v.err(
                            &format!("controller.balance.poles[{i}]"),
                            format!(
                                "complex pole [{re}, {im}] needs its conjugate [{re}, {}]",
                                -im
                            ),
                        );
                    }
                }
                for (i, q) in b.lqr_q_diag.iter().enumerate() {
                    v.range(&format!("controller.balance.lqr_q_diag[{i}]"), *q, 0.0, 1e9);
                }
                v.pos_max("controller.balance.lqr_r", b.lqr_r, 1e9);
                if b.phi_integral_time_s != 0.0 {
                    v.range(
                        "controller.balance.phi_integral_time_s",
                        b.phi_integral_time_s,
                        0.05,
                        1e3,
                    );
                }
                v.range(
                    "controller.balance.phi_integral_limit_nm",
                    b.phi_integral_limit_nm,
                    0.0,
                    self.safety.torque_limit_nm.max(0.0),
                );
                let o = &c.observer;
                v.pos_max(
                    "controller.observer.passive_torque_std_nm",
                    o.passive_torque_std_nm,
                    1e3,
                );
                v.pos_max(
                    "controller.observer.active_torque_std_nm",
                    o.active_torque_std_nm,
                    1e3,
                );
                v.range(
                    "controller.observer.actuation_delay_s",
                    o.actuation_delay_s,
                    0.0,
                    self.link.period_s(),
                );
                v.urange("controller.observer.substeps", o.substeps as u64, 1, 100);
                let w = &c.switching;
                v.range(
                    "controller.switching.capture_level",
                    w.capture_level,
                    0.0,
                    1.0,
                );
                v.range(
                    "controller.swing_up.energy_band_j",
                    s.energy_band_j,
                    0.0,
                    1e3,
                );
                v.range(
                    "controller.swing_up.energy_offset_j",
                    s.energy_offset_j,
                    -1e3,
                    1e3,
                );
                v.pos_max("controller.swing_up.atan_gain_s", s.atan_gain_s, 1e3);
                v.range(
                    "controller.swing_up.energy_offset_step_j",
                    s.energy_offset_step_j,
                    0.0,
                    0.5,
                );
                v.pos_max(
                    "controller.switching.capture_theta_rad",
                    w.capture_theta_rad,
                    pi,
                );
                v.pos_max(
                    "controller.switching.capture_phi_rad",
                    w.capture_phi_rad,
                    pi,
                );
                v.pos_max(
                    "controller.switching.capture_rate_rad_s",
                    w.capture_rate_rad_s,
                    1e3,
                );
                if !(w.release_theta_rad > w.capture_theta_rad && w.release_theta_rad <= pi) {
                    v.err(
                        "controller.switching.release_theta_rad",
                        format!(
                            "must be > controller.switching.capture_theta_rad ({}) and <= pi, got {}",
                            w.capture_theta_rad, w.release_theta_rad
                        ),
                    );
                }
            }
            ControllerConfig::Iwip(c) => {
                let r = &c.rise;
                v.pos_max("controller.rise.alpha1", r.alpha1, 1e4);
                v.pos_max("controller.rise.alpha2", r.alpha2, 1e4);
                v.range("controller.rise.ks", r.ks, 0.0, 1e4);
                v.range("controller.rise.beta", r.beta, 0.0, 1e4);
            }
        }

        // safety
        let sf = &self.safety;
        if !(sf.torque_limit_nm > 0.0 && sf.torque_limit_nm <= m.stall_torque_nm) {
            v.err(
                "safety.torque_limit_nm",
                format!(
                    "must be > 0 and <= motor.stall_torque_nm ({}), got {}",
                    m.stall_torque_nm, sf.torque_limit_nm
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

        // logging
        let lg = &self.logging;
        if lg.directory.as_os_str().is_empty() {
            v.err("logging.directory", "must not be empty".into());
        }
        v.urange("logging.rotate_mb", lg.rotate_mb as u64, 1, 1 << 20);
        v.urange("logging.rotate_s", lg.rotate_s as u64, 1, 7 * 86_400);
        v.urange("logging.flush_ms", lg.flush_ms as u64, 1, 1000);

        // realtime
        let rt = &self.realtime;
        v.urange("realtime.base_priority", rt.base_priority as u64, 1, 99);
        let pr = &rt.priority;
        for (name, val) in [
            ("io", pr.io),
            ("estimator", pr.estimator),
            ("controller", pr.controller),
            ("supervisor", pr.supervisor),
            ("logger", pr.logger),
            ("simplant", pr.simplant),
        ] {
            if let Some(x) = val {
                v.urange(&format!("realtime.priority.{name}"), x as u64, 0, 99);
            }
        }
        for (i, c) in rt.cpu_affinity.iter().enumerate() {
            v.urange(&format!("realtime.cpu_affinity[{i}]"), *c as u64, 0, 1023);
        }

        // simulation
        let sim = &self.simulation;
        v.range("simulation.step_s", sim.step_s, 1e-6, 1e-3);
        if sim.step_s > l.period_s() {
            v.err(
                "simulation.step_s",
                format!(
                    "must be <= the stream period ({} s), got {}",
                    l.period_s(),
                    sim.step_s
                ),
            );
        }
        for i in 0..2 {
            v.range(
                &format!("simulation.initial_q_rad[{i}]"),
                sim.initial_q_rad[i],
                -100.0,
                100.0,
            );
            v.range(
                &format!("simulation.initial_qd_rad_s[{i}]"),
                sim.initial_qd_rad_s[i],
                -1000.0,
                1000.0,
            );
        }
        if let Some(stop) = sf.mechanical_stop_rad {
            if sim.initial_q_rad[0].abs() > stop {
                v.err(
                    "simulation.initial_q_rad[0]",
                    format!(
                        "must lie inside the mechanical stops ±{stop}, got {}",
                        sim.initial_q_rad[0]
                    ),
                );
            }
        }
        for (i, p) in sim.pushes.iter().enumerate() {
            v.range(&format!("simulation.pushes[{i}].t_s"), p.t_s, 0.0, 1e6);
            v.range(
                &format!("simulation.pushes[{i}].torque_nm"),
                p.torque_nm,
                -100.0,
                100.0,
            );
            v.pos_max(
                &format!("simulation.pushes[{i}].duration_s"),
                p.duration_s,
                100.0,
            );
        }
        v.urange(
            "simulation.lock_step_timeout_ms",
            sim.lock_step_timeout_ms as u64,
            1,
            60_000,
        );
    }
}

impl std::str::FromStr for RigFile {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RigFile::from_str(s)
    }
}

fn check_friction(v: &mut Checker, f: &JointFriction) {
    v.range(
        "plant.friction.passive_coulomb_nm",
        f.passive_coulomb_nm,
        0.0,
        100.0,
    );
    v.range(
        "plant.friction.passive_viscous_nm_s",
        f.passive_viscous_nm_s,
        0.0,
        100.0,
    );
    v.range(
        "plant.friction.active_coulomb_nm",
        f.active_coulomb_nm,
        0.0,
        100.0,
    );
    v.range(
        "plant.friction.active_viscous_nm_s",
        f.active_viscous_nm_s,
        0.0,
        100.0,
    );
}

/// Collects range-check failures.
#[derive(Default)]
struct Checker {
    errors: Vec<FieldError>,
}

impl Checker {
    fn err(&mut self, key: &str, message: String) {
        self.errors.push(FieldError {
            key: key.to_string(),
            message,
        });
    }

    /// lo <= x <= hi, finite.
    fn range(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.err(key, format!("must be in [{lo}, {hi}], got {x}"));
        }
    }

    /// 0 < x <= hi, finite.
    fn pos_max(&mut self, key: &str, x: f64, hi: f64) {
        if !(x.is_finite() && x > 0.0) {
            self.err(key, format!("must be > 0, got {x}"));
        } else if x > hi {
            self.err(key, format!("must be <= {hi}, got {x}"));
        }
    }

    fn urange(&mut self, key: &str, x: u64, lo: u64, hi: u64) {
        if x < lo || x > hi {
            self.err(key, format!("must be in [{lo}, {hi}], got {x}"));
        }
    }

    fn sign(&mut self, key: &str, s: i8) {
        if s != 1 && s != -1 {
            self.err(key, format!("must be 1 or -1, got {s}"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err_of(text: &str) -> String {
        match RigFile::from_str(text) {
            Ok(_) => panic!("expected an error"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn shipped_files_parse_and_validate() {
        let g = RigFile::from_str(GYMNAST_TOML).unwrap();
        assert_eq!(g.kind(), RigKind::Gymnast);
        assert_eq!(g.safety.torque_limit_nm, 3.823);
        assert!(g.gymnast_controller().is_some());
        let i = RigFile::from_str(IWIP_TOML).unwrap();
        assert_eq!(i.kind(), RigKind::Iwip);
        assert_eq!(i.simulation.pushes.len(), 3);
        assert_eq!(i.safety.stop_trip_rad(), Some(0.2 - 0.02));
        assert_eq!(RigFile::default_gymnast(), g);
        assert_eq!(RigFile::default_iwip(), i);
        let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rigs");
        assert_eq!(RigFile::from_path(here.join("gymnast.toml")).unwrap(), g);
        assert_eq!(RigFile::from_path(here.join("iwip.toml")).unwrap(), i);
        // The models built from the files are the documented defaults.
        match (g.plant, i.plant) {
            (PlantConfig::Gymnast(gp), PlantConfig::Iwip(ip)) => {
                assert_eq!(gp, GymnastParams::default());
                assert_eq!(ip, IwipParams::default());
            }
            _ => panic!("wrong plant kinds"),
        }
    }

    #[test]
    fn unknown_key_is_named() {
        let t = GYMNAST_TOML.replace(
            "link1_mass_kg = 0.576",
            "link1_mass_kg = 0.576\nlink1_mas = 1.0",
        );
        let e = err_of(&t);
        assert!(e.contains("plant.link1_mas"), "{e}");
        assert!(e.contains("unknown field"), "{e}");
        // Nested table.
        let t = GYMNAST_TOML.replace("cutoff_hz = 20.0", "cutoff_hz = 20.0\ncutof = 3");
        let e = err_of(&t);
        assert!(e.contains("estimator.backward3.cutof"), "{e}");
        // Unknown section.
        let e = err_of(&format!("{GYMNAST_TOML}\n[extra]\nx = 1\n"));
        assert!(e.contains("extra"), "{e}");
        // A gymnast key in an IWIP file.
        let t = IWIP_TOML.replace(
            "wheel_mass_kg = 1.0",
            "wheel_mass_kg = 1.0\nlink1_mass_kg = 1.0",
        );
        let e = err_of(&t);
        assert!(e.contains("plant.link1_mass_kg"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let t = GYMNAST_TOML.replace("baud = 115200", "baud = \"fast\"");
        let e = err_of(&t);
        assert!(e.contains("link.baud"), "{e}");
        let t = GYMNAST_TOML.replace("auto_rearm = false", "auto_rearm = 1");
        let e = err_of(&t);
        assert!(e.contains("safety.auto_rearm"), "{e}");
        let t = GYMNAST_TOML.replace("kind = \"gymnast\"", "kind = \"cartpole\"");
        let e = err_of(&t);
        assert!(e.contains("rig.kind"), "{e}");
        let t = GYMNAST_TOML.replace("io = 90", "io = 300");
        let e = err_of(&t);
        assert!(e.contains("realtime.priority.io"), "{e}");
        let t = GYMNAST_TOML.replace("[\"io\", \"estimator\"", "[\"io\", \"estimatr\"");
        let e = err_of(&t);
        assert!(e.contains("safety.required_processes"), "{e}");
    }

    #[test]
    fn out_of_range_is_named() {
        let t = GYMNAST_TOML.replace("link1_mass_kg = 0.576", "link1_mass_kg = -1");
        assert_eq!(err_of(&t), "plant.link1_mass_kg: must be > 0, got -1");
        let t = GYMNAST_TOML.replace("torque_limit_nm = 3.823", "torque_limit_nm = 8.0");
        let e = err_of(&t);
        assert!(
            e.starts_with("safety.torque_limit_nm: must be > 0 and <= motor.stall_torque_nm"),
            "{e}"
        );
        let t = GYMNAST_TOML.replace("phi_integral_time_s = 3.0", "phi_integral_time_s = 0.01");
        assert_eq!(
            err_of(&t),
            "controller.balance.phi_integral_time_s: must be in [0.05, 1000], got 0.01"
        );
        let t = GYMNAST_TOML.replace("phi_integral_limit_nm = 0.3", "phi_integral_limit_nm = 5");
        assert!(
            err_of(&t)
                .starts_with("controller.balance.phi_integral_limit_nm: must be in [0, 3.823]"),
            "{}",
            err_of(&t)
        );
        let t = GYMNAST_TOML.replace("flush_ms = 500", "flush_ms = 5000");
        assert_eq!(
            err_of(&t),
            "logging.flush_ms: must be in [1, 1000], got 5000"
        );
        let t = GYMNAST_TOML.replace("g_m_s2 = 9.81", "g_m_s2 = nan");
        assert!(err_of(&t).starts_with("plant.g_m_s2:"));
        let t = IWIP_TOML.replace("t_s = 14.0", "t_s = -14.0");
        assert!(
            err_of(&t).starts_with("simulation.pushes[1].t_s:"),
            "{}",
            err_of(&t)
        );
        let t = GYMNAST_TOML.replace("[-23.0, 0.0], [-23.0, 0.0]", "[-23.0, 1.0], [23.0, 0.0]");
        let e = err_of(&t);
        assert!(
            e.contains("controller.balance.poles[2]")
                && e.contains("controller.balance.poles[3][0]"),
            "{e}"
        );
        // Link budget: 4 ms is too short at 57600 baud.
        let t = GYMNAST_TOML.replace("baud = 115200", "baud = 57600");
        assert!(err_of(&t).contains("link.stream_period_us"));
        // Several problems at once are all reported.
        let t = GYMNAST_TOML
            .replace("link2_mass_kg = 0.492", "link2_mass_kg = 0")
            .replace("sign = 1\nnoise", "sign = 2\nnoise");
        let e = RigFile::from_str(&t).unwrap_err();
        let keys: Vec<&str> = e.field_errors().iter().map(|f| f.key.as_str()).collect();
        assert_eq!(keys, ["plant.link2_mass_kg", "sensors.passive_pot.sign"]);
    }

    #[test]
    fn errors_from_files_name_the_path_and_never_panic() {
        let dir = std::env::temp_dir().join(format!("rig-model-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("bad.toml");
        std::fs::write(
            &f,
            GYMNAST_TOML.replace("rotate_mb = 256", "rotate_mbb = 256"),
        )
        .unwrap();
        let e = RigFile::from_path(&f).unwrap_err().to_string();
        assert!(e.starts_with(&f.display().to_string()), "{e}");
        assert!(e.contains("logging.rotate_mbb"), "{e}");
        std::fs::write(&f, GYMNAST_TOML.replace("rotate_s = 600", "rotate_s = 0")).unwrap();
        let e = RigFile::from_path(&f).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "{}: logging.rotate_s: must be in [1, 86400 * 7], got 0",
                f.display()
            )
            .replace("86400 * 7", "604800")
        );
        let e = RigFile::from_path(dir.join("missing.toml")).unwrap_err();
        assert!(matches!(e, ConfigError::Io { .. }));
        std::fs::remove_dir_all(&dir).ok();
        // Garbage, truncations and empty input give errors, not panics.
        for t in ["", "[[[", "rig = 3", "[rig]\nkind = 5", "\u{0}\u{1}"] {
            assert!(RigFile::from_str(t).is_err());
        }
        for n in (0..GYMNAST_TOML.len()).step_by(97) {
            if let Some(t) = GYMNAST_TOML.get(..n) {
                let _ = RigFile::from_str(t);
            }
        }
    }

    #[test]
    fn serialises_back_to_an_equal_rig() {
        for r in [RigFile::default_gymnast(), RigFile::default_iwip()] {
            let text = toml::to_string(&r).unwrap();
            assert_eq!(RigFile::from_str(&text).unwrap(), r, "{text}");
        }
    }

    #[test]
    fn arm_envelope_wraps() {
        let g = RigFile::default_gymnast();
        assert!(g.safety.in_arm_envelope(0.1, [0.0, 0.0]));
        assert!(g.safety.in_arm_envelope(3.1, [0.0, 0.0]));
        assert!(g.safety.in_arm_envelope(-3.1, [0.0, 0.0]));
        assert!(g
            .safety
            .in_arm_envelope(0.1 + 4.0 * std::f64::consts::PI, [0.0, 0.0]));
        assert!(!g.safety.in_arm_envelope(1.5, [0.0, 0.0]));
        assert!(!g.safety.in_arm_envelope(0.1, [5.0, 0.0]));
        assert!(!g.safety.in_arm_envelope(f64::NAN, [0.0, 0.0]));
        let i = RigFile::default_iwip();
        assert!(i.safety.in_arm_envelope(0.16, [0.0, 0.0]));
        assert!(!i.safety.in_arm_envelope(0.19, [0.0, 0.0]));
        assert_eq!(i.realtime.priority_for(ProcessName::Logger), None);
        assert_eq!(i.realtime.priority_for(ProcessName::Io), Some(90));
    }
}
