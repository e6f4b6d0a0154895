//! Gymnast (acrobot) control: swing-up by collocated partial feedback linearisation with
//! Spong's arctan reference, balance by full-state feedback about the handstand, and the switch
//! between them.
//!
//! * Collocated PFL (report eq. 3.5–3.7, with (3.5)'s `v2 d22 φ̈` read as `d22 v2`): from the
//!   passive row, θ̈ = −(d12 v2 + h1 + ψ1 + f1)/d11, and τ = d21 θ̈ + d22 v2 + h2 + ψ2 + f2 gives
//!   φ̈ = v2 exactly on the model ([`pfl_torque`], shared with the IWIP law).
//! * Reference (eq. 3.8–3.9): φ_d = α(θ) atan(k w) (report: w = θ̇, k = 1; `atan_gain_s`),
//!   v2 = Kp(φ_d − φ) − Kd φ̇ with the report's α schedule. Departures (measured with
//!   `tests/scenarios.rs`, board sensors, 12 starts):
//!   - Energy shaping: the report's literal law pumps energy without bound and the passive link
//!     spins over the top with link 2 folded (docs/CONTROL.md "Swing-up"). Here α is multiplied by
//!     clamp((E_top + `energy_offset_j` − E)/`energy_band_j`, −1, 1): pumping fades as the total
//!     energy E approaches that of the handstand E_top (and reverses above it), link 2
//!     straightens, and the nearly rigid pendulum coasts up into the capture region.
//!   - `reference_rate = "momentum"` (the shipped default): w = (d11 θ̇ + d12 φ̇)/d11, the
//!     angular momentum of both links about the bar over d11. With w = θ̇ the reaction of
//!     link 1 to link 2's own swing (θ̈ ∝ −d12 φ̈) feeds back into the reference, and from small
//!     swings the loop settles into a mode where link 2 wags and the bar hardly moves: pumping
//!     from ±0.3 rad/s took > 30 s (k = 1) or never happened (k ≥ 3, the colleague's "larger
//!     atan gain stops pumping"). The momentum is changed by gravity only, never by the motor, so
//!     the reference follows the real swing: E reaches E_top within ~3–5 s from any start we
//!     tried, and with k = 3, band 2.5 J, offset 0.08 J every start balances in 6–11 s. Bands
//!     ≤ 2 J overshoot (spin over the top) and ≥ 3 J take longer; offsets > 0.1 J at band 2 J
//!     spin over. The report's law stays available with `reference_rate = "theta_dot"`.
//!   - Optional (`energy_offset_step_j`, off by default): the aim adapts at turning points near
//!     the top. Unmodelled friction (0.0025 N·m Coulomb + 0.0005 N·m·s viscous on the bar,
//!     0.015 + 0.005 on the hip) leaves the fixed aim short of the capture box (no start
//!     balances); a 0.02 J step recovers all 16 starts we swept in ≤ 16 s at that friction, but
//!     costs 4 of 16 without friction, so it is not the default.
//!   - Friction-tolerant aim (shipped): the simulated plant has friction the model does not
//!     (rigs/gymnast.toml), and with it no start balanced: the pumping fades in proportion to
//!     the energy still missing, so friction holds the energy short of the aim, and a model
//!     error moves the top the model's energy aims at. Two corrections: (a) the aim is raised
//!     by the bar's friction loss, estimated from the passive row (`energy_loss_horizon_s` ×
//!     the low-passed loss power); (b) a swing that stalls short of the top (a turning point
//!     within 1 rad of it with no more energy than the last) raises the aim by
//!     `energy_aim_gain` × its potential-energy shortfall, and a pass over the top lowers it by
//!     the gain × the kinetic energy left. In the in-process harness (12 starts, board sensors),
//!     friction 0, 1 and 2 × the simulator's and m2 and I_A × 0.95, 1, 1.05: 106 of 108
//!     balanced with (a) 2 s and (b) 0.8; with neither, none balanced with friction.
//!   - Braking (`brake_energy_j`, [`GymnastController::brake`]): on plants whose body is not the
//!     model's (`rig scenario gymnast-robust`) the swing-up went over the top and spun, and the
//!     reversed energy law pumps a spin (its α follows θ: link 2 folded at the bottom, straight
//!     at the top). Well above the aim, link 2 folds while the bar descends and straightens
//!     while it climbs instead, which takes energy out whatever the parameters.
//! * Balance: τ = −K x, x = [wrap(θ − π), φ, θ̇, φ̇], with K from LQR (Riccati solved by the
//!   Hamiltonian sign method, checked against Newton–Kleinman in the tests) or from Ackermann's
//!   formula at the report's poles; plus the φ integral and a square-wave dither (`dither_nm`):
//!   the loop goes unstable with a few hundredths of N·m·s/rad of bar damping, Coulomb friction
//!   is unbounded damping at small amplitude, so bar friction held a limit cycle; keeping the
//!   bar moving makes it a small viscous term. While balancing the observer may read φ as its
//!   encoder edge interval (`balance_phi_interval`; docs/CONTROL.md "Balance").
//! * Capture: the report's box (|θ − π|, |φ|, rates) and, not in the report, a saturation
//!   check: the torque the linearised closed loop will request along its whole way from x to the
//!   handstand, max_t |K e^{(A−BK)t} x| (precomputed rows, 3 s), must stay below
//!   `capture_level` · τ_max. A state handed over is then one the balance law holds without ever
//!   saturating (up to the linearisation error, which the margin covers). We first used the
//!   Lyapunov ellipsoid xᵀPx ≤ c_sat (c_sat = τ_max²/(K P⁻¹ Kᵀ)), also provided as
//!   [`GymnastController::capture_metric`], but it is far too conservative: the swing-up
//!   approaches the top along directions where Kx nearly cancels, and the inscribed ellipsoid
//!   never contained them. Release back to swing-up when |θ − π| > `release_theta_rad`.
//!   The shipped box is |θ − π| < 0.4 rad, wider than the report's 0.3: the swing-up arrives
//!   along a path whose predicted peak falls as it climbs, and at 0.3 rad the box edge cut off
//!   approaches whose peak was 0.79–0.85 τ_max there (and lower just outside); the pendulum then
//!   circled over the top for ever. Through the whole stack (`rig scenario gymnast-swingup`, 20
//!   starts × 6 noise seeds) 0.3 rad balanced 107 of 120, 0.4 rad all 120 (mean 8.4 s, worst
//!   11.1 s). The in-process harness missed this (0 of 256 failed at 0.3): it does not model
//!   the board taking `$I` before `$F`, nor the answer's length in the actuation delay.
//! * State (`[controller.observer]`, not in the report): `"ekf"` (shipped) runs both laws and the
//!   capture test on [`ModelObserver`], the full nonlinear model driven by the applied torque
//!   (RMS rate errors during the swing-up with the board's sensors: 0.014 rad/s on θ̇ and
//!   0.03 rad/s on φ̇, against ≥ 0.14 / 0.23 for the best kinematic estimator — see the
//!   `observer_rate_errors_during_swing_up` test; with the kinematic rates most swing-ups
//!   failed). The handover needs no care: balance continues on the same observer state.
//!   `"linear"` is the colleague's [`BalanceObserver`] (balance only, restarted at each capture).
//!   The torque the observer integrates is the controller's own duty-quantised request unless
//!   [`GymnastController::set_applied`] reports what the supervisor really let through.
//!
//! Units: rad, rad/s, rad/s², N·m, J.

use nalgebra::{Matrix2, Matrix4, RowVector4, Vector2, Vector4};
use rig_bus::msg::ControllerMode;
use rig_model::calibration::wrap_pi;
use rig_model::config::{
    BalanceMethod, GymnastControllerConfig, ObserverKind, ReferenceRate, SwingUpConfig,
    SwingUpMethod, SwitchConfig,
};
use rig_model::linalg;
use rig_model::{Gymnast, Plant};

use crate::observer::ModelObserver;

/// Torque τ (N·m) on the actuated joint that makes its acceleration exactly `v2` (rad/s²) on
/// the model: collocated partial feedback linearisation, friction included.
pub fn pfl_torque<P: Plant + ?Sized>(
    plant: &P,
    q: &Vector2<f64>,
    qd: &Vector2<f64>,
    v2: f64,
) -> f64 {
    let d: Matrix2<f64> = plant.mass_matrix(q);
    let n = plant.bias(q, qd) + plant.gravity(q) + plant.friction().torque(qd);
    let qdd1 = -(d[(0, 1)] * v2 + n[0]) / d[(0, 0)];
    d[(1, 0)] * qdd1 + d[(1, 1)] * v2 + n[1]
}

/// The balance design: gain, closed-loop Lyapunov matrix and the saturation-free level.
#[derive(Debug, Clone, Copy)]
pub struct BalanceDesign {
    /// τ = −K x, N·m per state unit.
    pub k: RowVector4<f64>,
    /// Closed-loop Lyapunov matrix (for LQR the Riccati solution).
    pub p: Matrix4<f64>,
    /// Largest c with |Kx| ≤ τ_max on {xᵀPx ≤ c}.
    pub c_sat: f64,
    /// K e^{(A−BK) t_i} for t_i = i · [`PEAK_DT_S`], i < [`PEAK_STEPS`]: the torque the linear
    /// closed loop will ask for at t_i from a state x is `peak_rows[i] · x`.
    pub peak_rows: [RowVector4<f64>; PEAK_STEPS],
    /// Static closed-loop response of φ to a constant torque added to −Kx, rad per N·m.
    pub phi_per_nm: f64,
}

/// Samples of the predicted closed-loop torque used by the capture test.
pub const PEAK_STEPS: usize = 150;
/// Spacing of those samples, s (150 × 20 ms = 3 s).
pub const PEAK_DT_S: f64 = 0.02;

impl BalanceDesign {
    /// Design from the linearisation at the handstand and `[controller.balance]`.
    pub fn new(
        plant: &Gymnast,
        cfg: &rig_model::config::BalanceConfig,
        tau_max: f64,
    ) -> Result<Self, String> {
        let (a, b) = plant.linearize();
        let q = Matrix4::from_diagonal(&Vector4::from(cfg.lqr_q_diag));
        let r = cfg.lqr_r;
        let (k, p) = match cfg.method {
            BalanceMethod::Lqr => {
                let p = linalg::care_hamiltonian(&a, &b, &q, r)?;
                (b.transpose() * p / r, p)
            }
            BalanceMethod::Poles => {
                let k = linalg::ackermann(&a, &b, &cfg.poles)?;
                let acl = a - b * k;
                let p = linalg::lyapunov(&acl, &(q + k.transpose() * k * r))?;
                (k, p)
            }
        };
        let pinv = p.try_inverse().ok_or_else(|| {
            "controller.balance: closed-loop Lyapunov matrix is singular".to_string()
        })?;
        let kpk = (k * pinv * k.transpose())[(0, 0)];
        if kpk.is_nan() || kpk <= 0.0 || k.iter().any(|x| !x.is_finite()) {
            return Err("controller.balance: the design did not give a finite gain".into());
        }
        // Check the closed loop really is stable.
        let acl = a - b * k;
        if linalg::eigenvalues(&acl).iter().any(|e| e.0 >= 0.0) {
            return Err("controller.balance: the closed loop is not stable".into());
        }
        let step = (acl * PEAK_DT_S).exp();
        let mut peak_rows = [RowVector4::zeros(); PEAK_STEPS];
        let mut m = Matrix4::identity();
        for row in peak_rows.iter_mut() {
            *row = k * m;
            m = step * m;
        }
        // (A − BK) x + B u = 0 at rest: x = −(A − BK)⁻¹ B u.
        let acl_inv = acl
            .try_inverse()
            .ok_or_else(|| "controller.balance: closed loop is singular".to_string())?;
        let phi_per_nm = -(acl_inv * b)[1];
        Ok(BalanceDesign {
            k,
            p,
            c_sat: tau_max * tau_max / kpk,
            peak_rows,
            phi_per_nm,
        })
    }
}

/// Steady-state Kalman observer of the linearised model at the handstand, driven by the torque
/// the controller itself applied (duty-quantised as `rig-io` sends it) and corrected with the
/// measured angles only: x̂⁻ = A_d x̂ + B_d u_{k−1}, x̂ = x̂⁻ + L (y − C x̂⁻), y = [θ − π, φ].
///
/// Departure from the report (which differentiates the angles numerically): with the board's
/// 1.53 mrad / 7 mrad quantisation at 250 Hz, every kinematic rate estimate we measured (3-point
/// difference with low-pass, Levant, kinematic Kalman) either chatters the balance torque into
/// saturation or lags enough to destabilise it; the model carries the rates between samples.
#[derive(Debug, Clone, Copy)]
pub struct BalanceObserver {
    ad: Matrix4<f64>,
    bd: Vector4<f64>,
    l: nalgebra::Matrix4x2<f64>,
    period_s: f64,
    x: Vector4<f64>,
    last_t: f64,
    active: bool,
}

impl BalanceObserver {
    /// Discretise at `period_s` (s) and iterate the discrete Riccati equation to the steady
    /// gain; `torque_std` (N·m) is the unmodelled torque on [passive, active], `meas_std` the angle noise
    /// [θ, φ] (rad).
    pub fn new(
        plant: &Gymnast,
        period_s: f64,
        torque_std: [f64; 2],
        meas_std: [f64; 2],
    ) -> Result<Self, String> {
        let (a, b) = plant.linearize();
        let (ad, bd) = linalg::discretise(&a, &b, period_s);
        let dinv = rig_model::plant::inverse2(&plant.mass_matrix(&plant.upright()));
        let mut g = nalgebra::Matrix4x2::<f64>::zeros();
        g.fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&(dinv * (0.5 * period_s * period_s)));
        g.fixed_view_mut::<2, 2>(2, 0).copy_from(&(dinv * period_s));
        let w = Matrix2::new(torque_std[0].powi(2), 0.0, 0.0, torque_std[1].powi(2));
        let qd = g * w * g.transpose() + Matrix4::identity() * 1e-14;
        let r = Matrix2::new(meas_std[0].powi(2), 0.0, 0.0, meas_std[1].powi(2));
        let c = nalgebra::Matrix2x4::<f64>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let l = linalg::kalman_gain(&ad, &c, &qd, &r).ok_or_else(|| {
            "controller.balance: the observer's Riccati iteration did not converge".to_string()
        })?;
        if l.iter().any(|x| !x.is_finite()) {
            return Err("controller.balance: observer gain is not finite".into());
        }
        Ok(BalanceObserver {
            ad,
            bd,
            l,
            period_s,
            x: Vector4::zeros(),
            last_t: f64::NAN,
            active: false,
        })
    }

    /// Stop; the next update starts from the given state.
    pub fn reset(&mut self) {
        self.active = false;
    }

    /// One observer step at time `t` (s): `x_meas` is the estimator's state (its angles are the
    /// measurement; its rates only seed the observer when it starts or after a gap), `u_prev` the
    /// torque applied since the previous step (N·m). Returns the observed state.
    pub fn update(&mut self, t: f64, x_meas: &Vector4<f64>, u_prev: f64) -> Vector4<f64> {
        let dt = t - self.last_t;
        let gap = !(dt > 0.5 * self.period_s && dt < 1.5 * self.period_s);
        if !self.active || gap {
            self.x = *x_meas;
            self.active = true;
        } else {
            let xm = self.ad * self.x + self.bd * u_prev;
            let innov = nalgebra::Vector2::new(wrap_pi(x_meas[0] - xm[0]), x_meas[1] - xm[1]);
            self.x = xm + self.l * innov;
        }
        self.last_t = t;
        self.x
    }
}

/// Which law the gymnast controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GymnastMode {
    /// Energy pumping / coasting.
    SwingUp,
    /// Full-state feedback at the handstand.
    Balance,
}

/// The balance integral on φ runs only while |θ − π| and |φ| are below these, rad: out of the
/// capture transient, but wide enough for the offsets it exists to take out. A pot zero 2–3
/// counts off (3–5 mrad) held the balance 4–5° off upright along the soft manifold, outside the
/// earlier 0.035/0.12 rad gate, so the integral never ran (`rig scenario gymnast-robust`).
const INTEGRAL_THETA_RAD: f64 = 0.1;
const INTEGRAL_PHI_RAD: f64 = 0.4;

/// The gymnast controller (swing-up + balance + switch).
///
/// `signals` per mode: swing-up `[E − E_top (J), φ_d (rad), v2 (rad/s²), effective α (rad),
/// predicted peak balance torque / τ_max, unsaturated τ (N·m)]`; balance `[E − E_top (J),
/// predicted peak balance torque / τ_max, then the four
/// terms −K_i x_i of τ (N·m) for θ − π, φ, θ̇, φ̇]`.
/// Time constant of the friction loss estimate's low-pass, s (about two swings).
const LOSS_FILTER_S: f64 = 2.0;
/// A turning point near the top with less than this more energy than the last one has
/// stalled, J.
const STALL_J: f64 = 0.02;
/// The most the loss estimate may raise the energy aim, J.
const LOSS_AIM_MAX_J: f64 = 1.0;

#[derive(Debug, Clone)]
pub struct GymnastController {
    plant: Gymnast,
    swing: SwingUpConfig,
    switch: SwitchConfig,
    /// Balance design (the capture test's, and the balance law's at capture).
    pub design: BalanceDesign,
    /// `quiet_lqr_q_diag`: the design blended in after capture over `quiet_ramp_s`.
    quiet: Option<BalanceDesign>,
    quiet_ramp_s: f64,
    /// Board time of the last capture, s.
    capture_t: Option<f64>,
    tau_max: f64,
    e_top: f64,
    mode: GymnastMode,
    observer: Observer,
    motor: rig_model::calibration::MotorConfig,
    /// Torque applied since the last step (as `rig-io` quantises it), N·m.
    u_prev: f64,
    /// Learnt addition to `energy_offset_j`, J.
    offset_adapt: f64,
    /// Previous swing-up sample's θ̇ (for turning points) and wrap(θ − π).
    last_swing: Option<(f64, f64)>,
    /// Previous step's time (s), passive momentum p1 (kg·m²/s), ψ1 (N·m) and θ̇ (rad/s), for
    /// the friction loss estimate.
    loss_prev: Option<[f64; 4]>,
    /// Power lost at the bar joint to unmodelled friction, low-passed, W.
    loss_power_w: f64,
    /// Total energy at the last turning point near the top (model), J.
    last_turn_e: Option<f64>,
    /// Braking (`brake_energy_j`) is on.
    braking: bool,
    /// Balance: ∫φ dt since capture (rad·s) and the time of the last balance step (s).
    phi_integral: f64,
    last_balance_t: Option<f64>,
    /// Balance integral gain (N·m per rad·s, from `phi_integral_time_s`) and its limit (N·m).
    phi_ki: f64,
    phi_i_limit_nm: f64,
    /// Balance dither: amplitude (N·m), period (frames) and the frame within it.
    dither_nm: f64,
    dither_period_frames: u32,
    dither_frame: u32,
    /// `balance_phi_interval`: the EKF reads φ as an edge interval while balancing.
    balance_phi_interval: bool,
    /// The EKF's unmodelled torque [passive, active] (N·m) in swing-up and while balancing.
    swing_torque_std: [f64; 2],
    balance_torque_std: [f64; 2],
    /// `method = "trajectory"`: the planner's hand-over and the TVLQR tracker.
    tracker: Option<Box<crate::trajectory::Tracker>>,
}

/// The observer the laws run on (`[controller.observer]`).
#[derive(Debug, Clone)]
pub enum Observer {
    /// The estimator's state.
    None,
    /// Linearised, balance only.
    Linear(BalanceObserver),
    /// Full nonlinear model, both laws.
    Ekf(ModelObserver<Gymnast>),
}

/// Output of one step: torque (N·m), mode and plotting signals.
pub struct Output {
    /// Requested torque, N·m (within ±τ_max).
    pub tau: f64,
    /// Mode code.
    pub mode: ControllerMode,
    /// Plotting signals.
    pub signals: [f64; 6],
}

impl GymnastController {
    /// Gains from the model and `[controller]`; `tau_max` is the torque limit (N·m).
    pub fn new(
        plant: Gymnast,
        rig: &rig_model::RigFile,
        cfg: &GymnastControllerConfig,
        tau_max: f64,
    ) -> Result<Self, String> {
        let balance = cfg.balance_in_use();
        let design = BalanceDesign::new(&plant, &balance, tau_max)?;
        let quiet = match balance.quiet_lqr_q_diag {
            Some(q) => {
                let mut qc = balance.clone();
                qc.method = BalanceMethod::Lqr;
                qc.lqr_q_diag = q;
                let quiet = BalanceDesign::new(&plant, &qc, tau_max)?;
                // Every gain on the way from one design to the other must hold the handstand.
                let (a, b) = plant.linearize();
                for i in 0..=20 {
                    let s = i as f64 / 20.0;
                    let k = design.k * (1.0 - s) + quiet.k * s;
                    if linalg::eigenvalues(&(a - b * k)).iter().any(|e| e.0 >= 0.0) {
                        return Err(format!(
                            "controller.balance.quiet_lqr_q_diag: the blend at {s:.2} from \
                             lqr_q_diag's design is not stable"
                        ));
                    }
                }
                Some(quiet)
            }
            None => None,
        };
        let e_top = plant.potential_energy(&plant.upright());
        let o = &cfg.observer;
        let k = &rig.estimator.kalman;
        let meas = [k.passive_meas_std_rad, k.active_meas_std_rad];
        let torque_std = [o.passive_torque_std_nm, o.active_torque_std_nm];
        let observer = match o.kind {
            ObserverKind::None => Observer::None,
            ObserverKind::Linear => Observer::Linear(BalanceObserver::new(
                &plant,
                rig.link.period_s(),
                torque_std,
                meas,
            )?),
            ObserverKind::Ekf => Observer::Ekf(
                ModelObserver::new(
                    plant,
                    rig.link.period_s(),
                    torque_std,
                    meas,
                    o.actuation_delay_s,
                    o.substeps,
                )
                .with_phi_interval(
                    rig.sensors.active_encoder.rad_per_edge(),
                    // An edge counter counts an edge once the shaft has passed it, so a reading
                    // is the interval's lower end in the counting direction. On a real encoder
                    // the zero at power-up sits anywhere in an edge, a constant offset the
                    // balance integral takes out.
                    0.5 * rig.sensors.active_encoder.sign as f64
                        * rig.sensors.active_encoder.rad_per_edge(),
                ),
            ),
        };
        let tracker = match cfg.swing_up.method {
            SwingUpMethod::Energy => None,
            SwingUpMethod::Trajectory => Some(Box::new(Self::start_tracker(
                plant, rig, cfg, &design, tau_max,
            )?)),
        };
        Ok(GymnastController {
            tracker,
            quiet,
            quiet_ramp_s: cfg.balance.quiet_ramp_s,
            capture_t: None,
            plant,
            swing: cfg.swing_up,
            switch: cfg.switching,
            design,
            tau_max,
            e_top,
            mode: GymnastMode::SwingUp,
            observer,
            motor: rig.motor,
            u_prev: 0.0,
            offset_adapt: 0.0,
            last_swing: None,
            loss_prev: None,
            loss_power_w: 0.0,
            last_turn_e: None,
            braking: false,
            phi_integral: 0.0,
            last_balance_t: None,
            // u_i = −∫φ dt / (φ_per_nm · T): quasi-statically φ̇ = −φ / T.
            phi_ki: if cfg.balance.phi_integral_time_s > 0.0 && design.phi_per_nm != 0.0 {
                -1.0 / (design.phi_per_nm * cfg.balance.phi_integral_time_s)
            } else {
                0.0
            },
            phi_i_limit_nm: cfg.balance.phi_integral_limit_nm,
            dither_nm: cfg.balance.dither_nm,
            dither_period_frames: cfg.balance.dither_period_frames,
            dither_frame: 0,
            balance_phi_interval: o.balance_phi_interval,
            swing_torque_std: torque_std,
            balance_torque_std: [
                o.balance_passive_torque_std_nm.unwrap_or(torque_std[0]),
                o.balance_active_torque_std_nm.unwrap_or(torque_std[1]),
            ],
        })
    }

    /// The trajectory swing-up's planner thread (started here, at process start) and tracker.
    /// The planner predicts the energy law's path with an energy-method copy of this
    /// controller (no observer, no tracker).
    fn start_tracker(
        plant: Gymnast,
        rig: &rig_model::RigFile,
        cfg: &GymnastControllerConfig,
        design: &BalanceDesign,
        tau_max: f64,
    ) -> Result<crate::trajectory::Tracker, String> {
        use crate::trajectory::{PlanConfig, Planner, TrackWeights, Tracker, TrackerConfig};
        let tc = &cfg.swing_up.trajectory;
        let plan = PlanConfig {
            dt_s: rig.link.period_s(),
            substeps: 1,
            tau_max_nm: tc.torque_fraction * tau_max,
            back_emf_nm_s: if rig.motor.no_load_speed_rad_s > 0.0 {
                rig.motor.stall_torque_nm / rig.motor.no_load_speed_rad_s
            } else {
                0.0
            },
            phi_limit_rad: tc.phi_limit_rad,
            phi_weight: 2000.0,
            r: tc.torque_weight,
            target_box: [
                tc.target_angle_rad,
                tc.target_angle_rad,
                tc.target_rate_rad_s,
            ],
            horizon_max_s: tc.horizon_max_s,
            horizon_min_s: tc.horizon_min_s,
            horizon_step_s: tc.horizon_step_s,
            max_iterations: tc.max_iterations,
            box_scale: 1.0,
            energy_weight: 0.0,
            // Within 2 × the target box (0.1 rad, 1 rad/s): plans ending within 4 × (2 rad/s)
            // were refused by the capture test on the whole stack and fell back.
            accept_scale: 2.0,
        };
        let weights = TrackWeights {
            q: Matrix4::from_diagonal(&Vector4::from(cfg.balance.lqr_q_diag)),
            r: cfg.balance_in_use().lqr_r,
            s_final: design.p,
        };
        let mut ecfg = cfg.clone();
        ecfg.swing_up.method = SwingUpMethod::Energy;
        ecfg.observer.kind = ObserverKind::None;
        let energy = GymnastController::new(plant, rig, &ecfg, tau_max)?;
        let law = move |x: &Vector4<f64>| {
            let (q, qd) = (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]));
            energy.swing_up(&q, &qd).0.clamp(-tau_max, tau_max)
        };
        let planner = Planner::start(plant, plan, weights, law)?;
        Ok(Tracker::new(
            planner,
            TrackerConfig {
                error_rad: tc.track_error_rad,
                rate_error_rad_s: tc.track_rate_error_rad_s,
                lead_s: tc.lead_s,
                lock_step: rig.simulation.lock_step,
            },
        ))
    }

    /// The trajectory tracker (`method = "trajectory"`).
    pub fn tracker(&self) -> Option<&crate::trajectory::Tracker> {
        self.tracker.as_deref()
    }

    /// Whether the motor follows the commands (the trajectory tracker starts only then).
    pub fn set_armed(&mut self, armed: bool) {
        if let Some(t) = self.tracker.as_deref_mut() {
            t.set_armed(armed);
        }
    }

    /// Enter `mode`, with what each law needs of the observer: the swing-up runs on the point
    /// update of φ exactly as before, the balance on the edge interval if configured.
    fn set_mode(&mut self, mode: GymnastMode) {
        self.mode = mode;
        if let Some(t) = self.tracker.as_deref_mut() {
            t.stop();
        }
        if let Observer::Ekf(o) = &mut self.observer {
            let balance = mode == GymnastMode::Balance;
            o.use_phi_interval(self.balance_phi_interval && balance);
            o.set_torque_std(if balance {
                self.balance_torque_std
            } else {
                self.swing_torque_std
            });
        }
    }

    /// Back to swing-up.
    pub fn reset(&mut self) {
        self.set_mode(GymnastMode::SwingUp);
        self.u_prev = 0.0;
        self.offset_adapt = 0.0;
        self.last_swing = None;
        self.loss_prev = None;
        self.loss_power_w = 0.0;
        self.last_turn_e = None;
        self.braking = false;
        match &mut self.observer {
            Observer::None => {}
            Observer::Linear(o) => o.reset(),
            Observer::Ekf(o) => o.reset(),
        }
    }

    /// Back to (or stay in) swing-up without touching the observer.
    pub fn hold_swing_up(&mut self) {
        self.set_mode(GymnastMode::SwingUp);
        if let Observer::Linear(o) = &mut self.observer {
            o.reset();
        }
    }

    /// The torque actually applied since the last step (N·m, as the supervisor limited it and
    /// `rig-io` quantised it; 0 when disarmed). Replaces the controller's own request as the
    /// observer's input for the next step.
    pub fn set_applied(&mut self, tau_applied: f64) {
        self.u_prev = if tau_applied.is_finite() {
            tau_applied
        } else {
            0.0
        };
    }

    /// The torque the observer takes as applied since the last step, N·m.
    pub fn applied_torque(&self) -> f64 {
        self.u_prev
    }

    /// The observer in use.
    pub fn observer(&self) -> &Observer {
        &self.observer
    }

    /// Current mode.
    pub fn mode(&self) -> GymnastMode {
        self.mode
    }

    /// Energy of the handstand, J.
    pub fn e_top(&self) -> f64 {
        self.e_top
    }

    /// α of the report's schedule at θ (rad, any branch).
    pub fn alpha(&self, theta: f64) -> f64 {
        let s = &self.swing;
        let th = wrap_pi(theta);
        if th.abs() < s.bottom_below_rad {
            s.alpha_bottom_rad
        } else if th < -s.top_above_rad {
            s.alpha_top_negative_rad
        } else if th > s.top_above_rad {
            s.alpha_top_positive_rad
        } else {
            s.alpha_mid_rad
        }
    }

    /// Balance state x = [wrap(θ − π), φ, θ̇, φ̇].
    pub fn balance_state(q: &Vector2<f64>, qd: &Vector2<f64>) -> Vector4<f64> {
        Vector4::new(wrap_pi(q[0] - std::f64::consts::PI), q[1], qd[0], qd[1])
    }

    /// xᵀPx / c_sat: below 1 the balance law is unsaturated on the whole level set.
    pub fn capture_metric(&self, x: &Vector4<f64>) -> f64 {
        (x.transpose() * self.design.p * x)[(0, 0)] / self.design.c_sat
    }

    /// Largest |τ| (N·m) the linearised closed loop will request on its way to the handstand
    /// from x (sampled every [`PEAK_DT_S`] over 3 s).
    pub fn predicted_peak_torque(&self, x: &Vector4<f64>) -> f64 {
        self.design
            .peak_rows
            .iter()
            .map(|r| (r * x)[(0, 0)].abs())
            .fold(0.0, f64::max)
    }

    /// True if the state may be handed to the balance law: inside the capture box, and the
    /// linearised closed loop from x never asks for more than `capture_level` · τ_max.
    pub fn can_capture(&self, x: &Vector4<f64>) -> bool {
        let level = self.switch.capture_level;
        self.in_capture_box(x)
            && (level <= 0.0 || self.predicted_peak_torque(x) <= level * self.tau_max)
    }

    /// The capture box: |θ − π|, |φ| and both rates within `[controller.switching]`'s.
    fn in_capture_box(&self, x: &Vector4<f64>) -> bool {
        let w = &self.switch;
        x[0].abs() < w.capture_theta_rad
            && x[1].abs() < w.capture_phi_rad
            && x[2].abs() < w.capture_rate_rad_s
            && x[3].abs() < w.capture_rate_rad_s
    }

    /// The capture test at the end of a tracked plan (`method = "trajectory"`): the box,
    /// and the linearised loop's predicted torque within τ_max rather than `capture_level` ·
    /// τ_max (the margin for the linearisation's error). The plan ends where its tracking
    /// gains meet the balance LQR's; refusing a state there handed it back to the energy
    /// law, which then took 5-15 s more. Taking the plan's end box without the torque test
    /// (predicted peaks up to 1.5 τ_max) was tried: the balance then lost most of them.
    fn can_capture_from_plan(&self, t: f64, x: &Vector4<f64>) -> bool {
        let Some(tr) = self.tracker.as_deref() else {
            return false;
        };
        tr.near_end(t) && self.in_capture_box(x) && self.predicted_peak_torque(x) <= self.tau_max
    }

    /// The swing-up law: (unsaturated τ, φ_d, v2, effective α).
    pub fn swing_up(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> (f64, f64, f64, f64) {
        let s = &self.swing;
        let mut alpha = self.alpha(q[0]);
        if s.energy_band_j > 0.0 {
            let e = self.plant.energy(q, qd);
            let loss = (self.loss_power_w.max(0.0) * s.energy_loss_horizon_s).min(LOSS_AIM_MAX_J);
            let off = s.energy_offset_j + self.offset_adapt + loss;
            alpha *= ((self.e_top + off - e) / s.energy_band_j).clamp(-1.0, 1.0);
        }
        let w = self.reference_rate(q, qd);
        let phi_d = alpha * (s.atan_gain_s * w).atan();
        let v2 = s.kp * (phi_d - q[1]) - s.kd * qd[1];
        (pfl_torque(&self.plant, q, qd, v2), phi_d, v2, alpha)
    }

    /// The braking law (`brake_energy_j`): link 2 folded by `brake_phi_rad`, trailing the bar,
    /// while the bar descends (sin θ · θ̇ < 0), straight while it climbs; (unsaturated τ, φ_d,
    /// v2, 0). The motor's work over a swing or a turn is negative because of where link 2
    /// moves (out at the bottom against the largest pull, in near the top against the least),
    /// not because of the model, which only makes φ track φ_d.
    pub fn brake(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> (f64, f64, f64, f64) {
        let s = &self.swing;
        let phi_d = if q[0].sin() * qd[0] < 0.0 {
            -s.brake_phi_rad * qd[0].signum()
        } else {
            0.0
        };
        let v2 = s.kp * (phi_d - q[1]) - s.kd * qd[1];
        (pfl_torque(&self.plant, q, qd, v2), phi_d, v2, 0.0)
    }

    /// The bar joint's friction loss, from the model's passive row: the motor cannot change
    /// p1 = d11 θ̇ + d12 φ̇, so ṗ1 = −ψ1 − f1 and the friction torque is f1 = −ψ1 − ṗ1 (trapezoid
    /// over one step); its power f1 θ̇ is low-passed over [`LOSS_FILTER_S`]. Model errors show up
    /// here too, as the loss (or gain) the aim must make up for.
    fn estimate_loss(&mut self, t: f64, q: &Vector2<f64>, qd: &Vector2<f64>) {
        let d = self.plant.mass_matrix(q);
        let p1 = d[(0, 0)] * qd[0] + d[(0, 1)] * qd[1];
        let psi1 = self.plant.gravity(q)[0];
        if let Some([t0, p0, psi0, w0]) = self.loss_prev {
            let dt = t - t0;
            if dt > 0.0 && dt <= 0.05 {
                let f1 = -0.5 * (psi1 + psi0) - (p1 - p0) / dt;
                let power = f1 * 0.5 * (qd[0] + w0);
                if power.is_finite() {
                    let a = (dt / LOSS_FILTER_S).min(1.0);
                    self.loss_power_w += a * (power - self.loss_power_w);
                }
            }
        }
        self.loss_prev = Some([t, p1, psi1, qd[0]]);
    }

    /// The bar joint's estimated friction loss, W (see `energy_loss_horizon_s`).
    pub fn friction_loss_w(&self) -> f64 {
        self.loss_power_w
    }

    /// Turning-point adaptation of the energy aim (`energy_offset_step_j` > 0): a swing that
    /// turns back within 1 rad of the top raises the aim by one step, a pass over the top
    /// lowers it; the learnt part stays within ±0.5 J (the outcome-based aim below: −1.5 … +0.5 J)
    /// and is forgotten on reset.
    fn adapt_offset(&mut self, q: &Vector2<f64>, qd: &Vector2<f64>) {
        let step = self.swing.energy_offset_step_j;
        let xt = wrap_pi(q[0] - std::f64::consts::PI);
        if let Some((td, xt_prev)) = self.last_swing {
            if step > 0.0 {
                let near = xt.abs() < 1.0;
                if near && td * qd[0] < 0.0 {
                    self.offset_adapt = (self.offset_adapt + step).min(0.5);
                }
                if xt.abs() < 0.5 && xt_prev.abs() < 0.5 && xt * xt_prev < 0.0 {
                    self.offset_adapt = (self.offset_adapt - step).max(-0.5);
                }
            }
        }
        // Outcome-based aim (`energy_aim_gain`): a swing that stalls short of the top (a turning
        // point within 1 rad of it with no more energy than the last one) raises the aim by the
        // gain × its potential-energy shortfall; a pass over the top lowers it by the gain × the
        // kinetic energy it still had. Friction and model errors both show up as a shortfall
        // that the model's energy cannot see.
        let gain = self.swing.energy_aim_gain;
        if let (Some((td, xt_prev)), true) = (self.last_swing, gain > 0.0) {
            if xt.abs() < 1.0 && td * qd[0] < 0.0 {
                let e = self.plant.energy(q, qd);
                let stalled = self.last_turn_e.is_some_and(|e0| e - e0 < STALL_J);
                if stalled {
                    let deficit = (self.e_top - self.plant.potential_energy(q)).max(0.0);
                    self.offset_adapt = (self.offset_adapt + gain * deficit).min(0.5);
                }
                self.last_turn_e = Some(e);
            }
            // Not while braking: the passes of a spin say nothing about the aim, and lowering
            // it for each left the swing-up far short of the top once the spin was braked.
            if xt.abs() < 0.5 && xt_prev.abs() < 0.5 && xt * xt_prev < 0.0 && !self.braking {
                // Down to −(0.5 J + the most the loss term may add): on a plant whose body is
                // not the model's, the passive-row loss estimate reads the model error as a
                // loss and raises the aim (up to LOSS_AIM_MAX_J); with the learnt part held at
                // −0.5 J the swing then circled over the top for ever, too fast to capture
                // (gymnast-robust at ±15 %).
                let excess = self.plant.kinetic_energy(q, qd);
                self.offset_adapt =
                    (self.offset_adapt - gain * excess).max(-(0.5 + LOSS_AIM_MAX_J));
            }
        }
        self.last_swing = Some((qd[0], xt));
    }

    /// The rate the arctan reference is shaped by, rad/s: θ̇ (the report) or the angular
    /// momentum of both links about the bar per unit d11, (d11 θ̇ + d12 φ̇)/d11 (`"momentum"`).
    pub fn reference_rate(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> f64 {
        match self.swing.reference_rate {
            ReferenceRate::ThetaDot => qd[0],
            ReferenceRate::Momentum => {
                let d = self.plant.mass_matrix(q);
                (d[(0, 0)] * qd[0] + d[(0, 1)] * qd[1]) / d[(0, 0)]
            }
        }
    }

    /// One control step on the state (q rad, qd rad/s).
    pub fn step(&mut self, t: f64, q: &Vector2<f64>, qd: &Vector2<f64>) -> Output {
        let o = self.step_inner(t, q, qd);
        self.u_prev = self
            .motor
            .command_to_torque(self.motor.torque_to_command(o.tau));
        o
    }

    fn step_inner(&mut self, t: f64, q: &Vector2<f64>, qd: &Vector2<f64>) -> Output {
        // The full-model observer replaces the estimator's state for both laws.
        let (q, qd) = match &mut self.observer {
            Observer::Ekf(o) => {
                let x = o.update(t, q, qd, self.u_prev);
                (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]))
            }
            _ => (*q, *qd),
        };
        let (q, qd) = (&q, &qd);
        let x = Self::balance_state(q, qd);
        let metric = self.predicted_peak_torque(&x) / self.tau_max;
        match self.mode {
            GymnastMode::SwingUp if self.can_capture(&x) || self.can_capture_from_plan(t, &x) => {
                self.set_mode(GymnastMode::Balance);
                self.braking = false;
                self.capture_t = Some(t);
                self.phi_integral = 0.0;
                self.last_balance_t = None;
                self.dither_frame = 0;
            }
            GymnastMode::Balance if x[0].abs() > self.switch.release_theta_rad => {
                self.set_mode(GymnastMode::SwingUp)
            }
            _ => {}
        }
        let x = match (&mut self.observer, self.mode) {
            (Observer::Linear(o), GymnastMode::Balance) => o.update(t, &x, self.u_prev),
            (Observer::Linear(o), GymnastMode::SwingUp) => {
                o.reset();
                x
            }
            _ => x,
        };
        let de = self.plant.energy(q, qd) - self.e_top;
        match self.mode {
            GymnastMode::Balance => {
                // The capture design's gain, blended into the quiet design's after capture
                // (`quiet_lqr_q_diag`); the integral's gain follows each design's static φ
                // response.
                let (k, ki) = match &self.quiet {
                    Some(qd) => {
                        let since = t - self.capture_t.unwrap_or(t);
                        let s = if self.quiet_ramp_s > 0.0 {
                            (since / self.quiet_ramp_s).clamp(0.0, 1.0)
                        } else {
                            1.0
                        };
                        let ki_q = if qd.phi_per_nm != 0.0 {
                            self.phi_ki * self.design.phi_per_nm / qd.phi_per_nm
                        } else {
                            self.phi_ki
                        };
                        (
                            self.design.k * (1.0 - s) + qd.k * s,
                            self.phi_ki * (1.0 - s) + ki_q * s,
                        )
                    }
                    None => (self.design.k, self.phi_ki),
                };
                let terms = [-k[0] * x[0], -k[1] * x[1], -k[2] * x[2], -k[3] * x[3]];
                // Integral action on φ (see BalanceConfig): clamped so that it never adds more
                // than its limit (anti-windup); a long gap between frames adds at most 50 ms.
                // Only near the handstand: the capture transient would wind it up and leave a
                // slow tail; a bias-held equilibrium (≈ 1.2°, 0.06 rad) is well inside.
                let near = x[0].abs() < INTEGRAL_THETA_RAD && x[1].abs() < INTEGRAL_PHI_RAD;
                if let (Some(t0), true) = (self.last_balance_t, near) {
                    self.phi_integral += x[1] * (t - t0).clamp(0.0, 0.05);
                }
                self.last_balance_t = Some(t);
                let tau_i = if ki != 0.0 {
                    let lim = self.phi_i_limit_nm / ki.abs();
                    self.phi_integral = self.phi_integral.clamp(-lim, lim);
                    ki * self.phi_integral
                } else {
                    0.0
                };
                // Square-wave dither (see BalanceConfig::dither_nm), counted in balance frames
                // so that it is independent of board time and restarts at each capture.
                let half = (self.dither_period_frames / 2).max(1);
                let dither = if (self.dither_frame / half).is_multiple_of(2) {
                    self.dither_nm
                } else {
                    -self.dither_nm
                };
                self.dither_frame = (self.dither_frame + 1) % (2 * half);
                let tau: f64 = terms.iter().sum::<f64>() + tau_i + dither;
                Output {
                    tau: tau.clamp(-self.tau_max, self.tau_max),
                    mode: ControllerMode::Balance,
                    signals: [de, metric, terms[0], terms[1], terms[2], terms[3]],
                }
            }
            GymnastMode::SwingUp => {
                self.adapt_offset(q, qd);
                self.estimate_loss(t, q, qd);
                // `method = "trajectory"`: the plan's TVLQR while it tracks, else the energy
                // law (signals[5] then says why: 0 waiting for a plan, −1 fell back).
                let mut status = None;
                if let Some(tr) = self.tracker.as_deref_mut() {
                    let xs = Vector4::new(q[0], q[1], qd[0], qd[1]);
                    if let Some(o) = tr.step(t, &xs) {
                        return Output {
                            tau: o.tau.clamp(-self.tau_max, self.tau_max),
                            mode: ControllerMode::SwingUp,
                            signals: [de, o.x_plan[0], o.x_plan[1], o.u_plan, metric, 1.0],
                        };
                    }
                    status = Some(match tr.status() {
                        crate::trajectory::TrackStatus::FellBack => -1.0,
                        _ => 0.0,
                    });
                }
                let sw = &self.swing;
                if sw.brake_energy_j > 0.0 {
                    let excess = de - sw.energy_offset_j;
                    if excess > sw.brake_energy_j {
                        self.braking = true;
                    } else if excess < sw.brake_energy_j / 3.0 {
                        self.braking = false;
                    }
                }
                let (tau, phi_d, v2, alpha) = if self.braking {
                    self.brake(q, qd)
                } else {
                    self.swing_up(q, qd)
                };
                Output {
                    tau: tau.clamp(-self.tau_max, self.tau_max),
                    mode: ControllerMode::SwingUp,
                    signals: [de, phi_d, v2, alpha, metric, status.unwrap_or(tau)],
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Run-time parameters (`rig param`, issue 21): the entry points `crate::params` uses between
// two steps. None allocates.

impl GymnastController {
    /// The model the balance is designed on (for a redesign off the control path).
    pub fn plant(&self) -> &Gymnast {
        &self.plant
    }

    /// Swaps in a balance design whole (computed off the control path). The φ integral's gain
    /// follows the design's static φ response, with the same time constant.
    pub fn set_design(&mut self, design: BalanceDesign) {
        if design.phi_per_nm != 0.0 {
            self.phi_ki *= self.design.phi_per_nm / design.phi_per_nm;
        }
        self.design = design;
    }

    /// The swing-up's gains and energy aim, changed in place.
    pub fn swing_up_mut(&mut self) -> &mut SwingUpConfig {
        &mut self.swing
    }

    /// The balance dither's amplitude, N·m.
    pub fn set_dither_nm(&mut self, nm: f64) {
        self.dither_nm = nm;
    }
}
