//! `[controller]`: control-law gains — gymnast swing-up, balance, switching and observer; IWIP
//! RISE.

use serde::{Deserialize, Serialize};

use super::{Checker, LinkConfig, SafetyConfig};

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
    /// Friction-tolerant aim (not in the report): the swing-up estimates the power that the bar
    /// joint loses to friction the model does not know about, from the passive row of the
    /// model (ṗ1 = −ψ1 − f1, p1 = d11 θ̇ + d12 φ̇, which the motor cannot change), low-passed
    /// over a second, and aims that power × this horizon higher. 0 disables, s.
    #[serde(default)]
    pub energy_loss_horizon_s: f64,
    /// Outcome-based aim (not in the report): a swing that stalls short of the top (a turning
    /// point within 1 rad of it with no more energy than the previous one) raises the aim by
    /// this × its potential-energy shortfall (model); a pass over the top lowers it by this ×
    /// the kinetic energy left (not while braking). The learnt part stays within −1.5 … +0.5 J
    /// (down to −1.5 so that it can cancel the loss term, which reads a model error as a loss).
    /// 0 disables, dimensionless.
    #[serde(default)]
    pub energy_aim_gain: f64,
    /// Braking (not in the report): while the model's energy exceeds E_top +
    /// `energy_offset_j` by more than this, the swing-up folds link 2 by `brake_phi_rad`
    /// (trailing the bar) while the bar descends and straightens it while it climbs. Letting
    /// link 2 out at the bottom, where the links pull hardest, and in near the top, where they
    /// pull least, takes energy out whatever the body's parameters are; the energy law's
    /// reversed reference, whose α follows the bar's angle, pumps a spin over the top instead.
    /// Back to the energy law below a third of this excess. 0 disables, J.
    #[serde(default)]
    pub brake_energy_j: f64,
    /// How far link 2 folds while braking, rad.
    #[serde(default = "default_brake_phi")]
    pub brake_phi_rad: f64,
    /// `"energy"` (the law above, the default) or `"trajectory"`: an optimised trajectory
    /// tracked by time-varying LQR (`[controller.swing_up.trajectory]`), with the energy law
    /// running until the plan is ready and again if tracking fails.
    #[serde(default)]
    pub method: SwingUpMethod,
    /// `[controller.swing_up.trajectory]` (used with `method = "trajectory"`).
    #[serde(default)]
    pub trajectory: TrajectoryConfig,
}

/// How the gymnast swings up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwingUpMethod {
    /// Energy shaping on collocated PFL (the report's law with the departures above).
    #[default]
    Energy,
    /// iLQR trajectory and time-varying LQR tracking.
    Trajectory,
}

/// `[controller.swing_up.trajectory]` (not in the report): the trajectory swing-up's planner
/// and tracker (docs/CONTROL.md "Trajectory swing-up").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectoryConfig {
    /// The plan keeps |φ| within this (a penalty outside), rad.
    pub phi_limit_rad: f64,
    /// The plan's torque bound as a fraction of `safety.torque_limit_nm` (also on the motor's
    /// speed–torque line); the rest is the tracker's headroom.
    pub torque_fraction: f64,
    /// Torque weight r of the plan's cost, 1/(N·m)²/s (small: near minimum time).
    pub torque_weight: f64,
    /// The plan must end within these of the handstand: |θ − π|, |φ|, rad.
    pub target_angle_rad: f64,
    /// … and |θ̇|, |φ̇|, rad/s.
    pub target_rate_rad_s: f64,
    /// Horizon search: from the seed's horizon (at most this), s.
    pub horizon_max_s: f64,
    /// … down to at most this, s.
    pub horizon_min_s: f64,
    /// … in steps of this, s.
    pub horizon_step_s: f64,
    /// iLQR iterations per horizon and continuation stage.
    pub max_iterations: u32,
    /// The plan starts this long (board time) after the state it is asked for; the planner
    /// predicts the energy law's path over it. Doubled (up to 8 s) each time a plan comes too
    /// late for its start, s.
    pub lead_s: f64,
    /// Tracking: fall back to the energy law when |θ − θ_plan| or |φ − φ_plan| exceeds this,
    /// rad (also the bound for starting to track a plan).
    pub track_error_rad: f64,
    /// … or |θ̇ − θ̇_plan| or |φ̇ − φ̇_plan| exceeds this, rad/s.
    pub track_rate_error_rad_s: f64,
    /// The balance LQR's torque weight r while this method runs (its capture test, the
    /// balance after it and the tracking gains), in place of `controller.balance.lqr_r`;
    /// 0 = that one. A plan arrives at speed, and the shipped r = 1 design's capture test
    /// refused plan ends as close as 0.015 rad, 0.06 rad, 0.1 rad/s and 0.24 rad/s to the
    /// handstand (predicted peak 1.5 τ_max); r = 16 takes them and balances as well
    /// (docs/CONTROL.md "Trajectory swing-up").
    pub balance_lqr_r: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        TrajectoryConfig {
            phi_limit_rad: 2.5,
            torque_fraction: 0.9,
            torque_weight: 1e-3,
            target_angle_rad: 0.05,
            target_rate_rad_s: 0.5,
            horizon_max_s: 3.0,
            horizon_min_s: 0.8,
            horizon_step_s: 0.2,
            max_iterations: 30,
            lead_s: 0.5,
            track_error_rad: 0.3,
            track_rate_error_rad_s: 3.0,
            balance_lqr_r: 16.0,
        }
    }
}

impl TrajectoryConfig {
    fn check(&self, v: &mut Checker) {
        let t = self;
        let k = |n: &str| format!("controller.swing_up.trajectory.{n}");
        v.pos_max(&k("phi_limit_rad"), t.phi_limit_rad, std::f64::consts::PI);
        v.pos_max(&k("torque_fraction"), t.torque_fraction, 1.0);
        v.pos_max(&k("torque_weight"), t.torque_weight, 1e3);
        v.pos_max(&k("target_angle_rad"), t.target_angle_rad, 1.0);
        v.pos_max(&k("target_rate_rad_s"), t.target_rate_rad_s, 10.0);
        // 4 s at 4 ms is the tracker's pre-allocated plan.
        v.pos_max(&k("horizon_max_s"), t.horizon_max_s, 4.0);
        v.pos_max(&k("horizon_min_s"), t.horizon_min_s, 4.0);
        if t.horizon_min_s > t.horizon_max_s {
            v.err(
                &k("horizon_min_s"),
                format!(
                    "must be <= {} ({}), got {}",
                    k("horizon_max_s"),
                    t.horizon_max_s,
                    t.horizon_min_s
                ),
            );
        }
        v.pos_max(&k("horizon_step_s"), t.horizon_step_s, 4.0);
        v.urange(&k("max_iterations"), t.max_iterations as u64, 1, 10_000);
        v.pos_max(&k("lead_s"), t.lead_s, 8.0);
        v.pos_max(
            &k("track_error_rad"),
            t.track_error_rad,
            std::f64::consts::PI,
        );
        v.pos_max(
            &k("track_rate_error_rad_s"),
            t.track_rate_error_rad_s,
            100.0,
        );
        if t.balance_lqr_r != 0.0 {
            v.pos_max(&k("balance_lqr_r"), t.balance_lqr_r, 1e6);
        }
    }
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

fn default_brake_phi() -> f64 {
    1.2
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
    /// Amplitude of a square-wave torque dither added while balancing, N·m (0: none). Coulomb
    /// friction at the bar turns the balance into a limit cycle (the loop goes unstable with a
    /// few hundredths of N·m·s/rad of bar damping, and Coulomb friction is that much damping at
    /// small amplitude); a dither that keeps both joints moving makes it a small viscous term.
    #[serde(default)]
    pub dither_nm: f64,
    /// Period of the dither in stream frames (even, 2…1000).
    #[serde(default = "default_dither_period_frames")]
    pub dither_period_frames: u32,
    /// A second, quieter LQR design (`lqr_q_diag` for it, same `lqr_r`) blended in after
    /// capture: K goes from the capture design's (`lqr_q_diag`, which the capture test, the
    /// swing-up hand-over and the trajectory tracker keep using) to this one's over
    /// `quiet_ramp_s`. None: the one design throughout. Measured on the sensors' noise
    /// (docs/CONTROL.md "Balance"): stiffer hip-rate weights halve the wander along the
    /// equilibrium manifold, but a capture test on their larger gains hands over later.
    #[serde(default)]
    pub quiet_lqr_q_diag: Option<[f64; 4]>,
    /// Time from capture over which K is blended into the quiet design, s (0: at once).
    #[serde(default = "default_quiet_ramp_s")]
    pub quiet_ramp_s: f64,
}

fn default_quiet_ramp_s() -> f64 {
    0.1
}

fn default_dither_period_frames() -> u32 {
    8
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
    /// `"ekf"`, while balancing: read φ as the encoder's edge interval (one edge wide, from
    /// `[sensors.active_encoder]`) and correct with the prior truncated to it, instead of a
    /// point with variance `active_meas_std_rad`². A slow φ reads the same edge for many frames;
    /// a point update takes those readings as independent and locks onto the edge.
    pub balance_phi_interval: bool,
    /// `"ekf"`, while balancing: the unmodelled torque on the passive joint, N·m per stream
    /// period (default: `passive_torque_std_nm`). Larger trusts the measured angles more and
    /// the model less: on a plant whose body is not the model's, the balance loop through an
    /// observer that trusts the nominal model went unstable (docs/CONTROL.md "Robustness").
    pub balance_passive_torque_std_nm: Option<f64>,
    /// … and on the actuated joint (default: `active_torque_std_nm`).
    pub balance_active_torque_std_nm: Option<f64>,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        ObserverConfig {
            kind: ObserverKind::None,
            passive_torque_std_nm: 0.05,
            active_torque_std_nm: 0.05,
            actuation_delay_s: 0.0,
            substeps: 4,
            balance_phi_interval: false,
            balance_passive_torque_std_nm: None,
            balance_active_torque_std_nm: None,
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

impl GymnastControllerConfig {
    /// `[controller.balance]` as the balance law uses it: with the trajectory swing-up's
    /// `balance_lqr_r` in place of `lqr_r` when that method is chosen and the key is set.
    pub fn balance_in_use(&self) -> BalanceConfig {
        let mut b = self.balance.clone();
        let t = &self.swing_up.trajectory;
        if self.swing_up.method == SwingUpMethod::Trajectory && t.balance_lqr_r > 0.0 {
            b.lqr_r = t.balance_lqr_r;
        }
        b
    }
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

impl ControllerConfig {
    /// The balance integral is checked against `[safety]`'s torque limit, the observer's delay
    /// against `[link]`'s period.
    pub(super) fn check(&self, v: &mut Checker, link: &LinkConfig, safety: &SafetyConfig) {
        match self {
            ControllerConfig::Gymnast(c) => c.check(v, link, safety),
            ControllerConfig::Iwip(c) => c.rise.check(v),
        }
    }
}

impl GymnastControllerConfig {
    fn check(&self, v: &mut Checker, link: &LinkConfig, safety: &SafetyConfig) {
        // The order is the order the errors are reported in, so the swing-up and switching
        // checks come in two parts each.
        self.swing_up.check_reference(v);
        self.balance.check(v, safety);
        self.observer.check(v, link);
        self.switching.check_capture_level(v);
        self.swing_up.check_energy(v);
        self.switching.check_capture(v);
    }
}

impl SwingUpConfig {
    /// Gains and the α schedule.
    fn check_reference(&self, v: &mut Checker) {
        let s = self;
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
    }

    /// Energy shaping and the rate gain.
    fn check_energy(&self, v: &mut Checker) {
        let s = self;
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
            "controller.swing_up.energy_aim_gain",
            s.energy_aim_gain,
            0.0,
            2.0,
        );
        v.range(
            "controller.swing_up.energy_loss_horizon_s",
            s.energy_loss_horizon_s,
            0.0,
            30.0,
        );
        v.range(
            "controller.swing_up.brake_energy_j",
            s.brake_energy_j,
            0.0,
            100.0,
        );
        v.range(
            "controller.swing_up.brake_phi_rad",
            s.brake_phi_rad,
            0.0,
            std::f64::consts::PI,
        );
        v.range(
            "controller.swing_up.energy_offset_step_j",
            s.energy_offset_step_j,
            0.0,
            0.5,
        );
        s.trajectory.check(v);
    }
}

impl BalanceConfig {
    fn check(&self, v: &mut Checker, safety: &SafetyConfig) {
        let b = self;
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
        for (i, q) in b.quiet_lqr_q_diag.iter().flatten().enumerate() {
            v.range(
                &format!("controller.balance.quiet_lqr_q_diag[{i}]"),
                *q,
                0.0,
                1e9,
            );
        }
        v.range(
            "controller.balance.quiet_ramp_s",
            b.quiet_ramp_s,
            0.0,
            100.0,
        );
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
            safety.torque_limit_nm.max(0.0),
        );
        // A dither is a small fraction of what the balance may use.
        v.range(
            "controller.balance.dither_nm",
            b.dither_nm,
            0.0,
            0.25 * safety.torque_limit_nm.max(0.0),
        );
        let n = b.dither_period_frames;
        v.urange("controller.balance.dither_period_frames", n as u64, 2, 1000);
        if !n.is_multiple_of(2) {
            v.err(
                "controller.balance.dither_period_frames",
                format!("must be even (half the period at each sign), got {n}"),
            );
        }
    }
}

impl ObserverConfig {
    fn check(&self, v: &mut Checker, link: &LinkConfig) {
        let o = self;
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
        if let Some(x) = o.balance_passive_torque_std_nm {
            v.pos_max("controller.observer.balance_passive_torque_std_nm", x, 1e3);
        }
        if let Some(x) = o.balance_active_torque_std_nm {
            v.pos_max("controller.observer.balance_active_torque_std_nm", x, 1e3);
        }
        v.range(
            "controller.observer.actuation_delay_s",
            o.actuation_delay_s,
            0.0,
            link.period_s(),
        );
        v.urange("controller.observer.substeps", o.substeps as u64, 1, 100);
    }
}

impl SwitchConfig {
    fn check_capture_level(&self, v: &mut Checker) {
        let w = self;
        v.range(
            "controller.switching.capture_level",
            w.capture_level,
            0.0,
            1.0,
        );
    }

    /// Capture and release thresholds.
    fn check_capture(&self, v: &mut Checker) {
        let w = self;
        let pi = std::f64::consts::PI;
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
}

impl RiseConfig {
    fn check(&self, v: &mut Checker) {
        let r = self;
        v.pos_max("controller.rise.alpha1", r.alpha1, 1e4);
        v.pos_max("controller.rise.alpha2", r.alpha2, 1e4);
        v.range("controller.rise.ks", r.ks, 0.0, 1e4);
        v.range("controller.rise.beta", r.beta, 0.0, 1e4);
    }
}
