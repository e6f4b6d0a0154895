//! Deterministic in-process closed-loop simulation: plant (RK4) + the board's sensors +
//! estimator + control law, without processes or shared memory.
//!
//! Per stream frame k (period T from `[link]`): the true state at t_k = kT is turned into a
//! [`Measurement`] — ideal (the true angles and rates are handed to the law directly, no
//! estimator) or as the board produces it: the raw counts of [`crate::sensors::Sensors`] (the
//! model `rig-simplant` uses, so the counts are the simulated board's for the same state and
//! seed), turned into SI through the `[sensors]` calibration as `rig-io` does — then
//! [`StateEstimator::step`] and [`ControlLaw::step`]. The torque is clamped to
//! `safety.torque_limit_nm`, optionally quantised to integer PWM duty (stall torque / 100 per
//! step, as `rig-io` sends it), and held (zero-order hold) from t_k + `actuation_delay_s` for one
//! period while the plant is integrated with RK4 at `[simulation].step_s`. Pushes are external
//! torque pulses on the passive joint. A run is a pure function of its inputs.
//!
//! The loop is generic over [`StateEstimator`] and [`ControlLaw`], so this crate does not
//! depend on the estimator or controller crates; their users provide the adapters (see
//! `crates/sim/tests/scenarios.rs`). Units: s, rad, rad/s, N·m.

use rig_bus::msg::{measurement_flags, Command, Measurement, Stamp, State as BusState};
use rig_model::config::{Push, RigFile};
use rig_model::sim::{rk4_step, State};
use rig_model::AnyPlant;

use crate::sensors::Sensors;
use crate::trace::{Sample, Trace};

/// The estimator's part of the loop: one state estimate per board frame.
pub trait StateEstimator {
    /// Forget all history (the loop calls it once before the first frame).
    fn reset(&mut self);
    /// The estimate for one measurement (same stamp).
    fn step(&mut self, m: &Measurement) -> BusState;
}

/// The controller's part of the loop: one command per state estimate.
pub trait ControlLaw {
    /// Forget all internal state (the loop calls it once before the first frame).
    fn reset(&mut self);
    /// The command for one state estimate (same stamp); `tau_request` in N·m.
    fn step(&mut self, s: &BusState) -> Command;
}

/// How the law sees the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedback {
    /// The true state, rates included (no estimator).
    Ideal,
    /// The board's quantised sensors through the estimator.
    Board,
}

/// One closed-loop run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Initial true state (angles rad, rates rad/s).
    pub initial: State,
    /// Simulated time, s.
    pub duration_s: f64,
    /// What the law is given.
    pub feedback: Feedback,
    /// Quantise the applied torque to integer percent duty.
    pub quantise_duty: bool,
    /// Additional white noise on the passive angle, rad (standard deviation): added to the
    /// potentiometer's ADC noise (in quadrature, as counts) before quantisation.
    pub extra_passive_noise_rad: f64,
    /// External torque pulses on the passive joint.
    pub pushes: Vec<Push>,
    /// Sensor noise seed (takes the place of `sensors.noise_seed`).
    pub seed: u64,
    /// Time from the frame to the torque taking effect, s (0 ≤ delay < period).
    pub actuation_delay_s: f64,
    /// The simulated plant, if not the rig file's simulated one ([`RigFile::simulated_plant`]).
    pub plant: Option<AnyPlant>,
}

/// The actuation delay of [`Options::board`], s: from the board sampling a frame to the new
/// duty at the motor — the stream line on the wire (1.8 ms at 115200 baud), the PC's answer
/// (≈ 0.5 ms) and the `$F` line on the wire (0.6 ms); what `rig-simplant` models in lock-step.
pub const BOARD_ACTUATION_DELAY_S: f64 = 0.0029;

impl Options {
    /// Board sensors, integer duty, [`BOARD_ACTUATION_DELAY_S`], no extra noise or pushes, the
    /// rig file's noise seed.
    pub fn board(rig: &RigFile, initial: State, duration_s: f64) -> Self {
        Options {
            initial,
            duration_s,
            feedback: Feedback::Board,
            quantise_duty: true,
            extra_passive_noise_rad: 0.0,
            pushes: Vec::new(),
            seed: rig.sensors.noise_seed,
            actuation_delay_s: BOARD_ACTUATION_DELAY_S,
            plant: None,
        }
    }

    /// Ideal sensors and continuous torque.
    pub fn ideal(initial: State, duration_s: f64) -> Self {
        Options {
            initial,
            duration_s,
            feedback: Feedback::Ideal,
            quantise_duty: false,
            extra_passive_noise_rad: 0.0,
            pushes: Vec::new(),
            seed: 0,
            actuation_delay_s: 0.0,
            plant: None,
        }
    }
}

fn push_torque(pushes: &[Push], t: f64) -> f64 {
    pushes
        .iter()
        .filter(|p| t >= p.t_s && t < p.t_s + p.duration_s)
        .map(|p| p.torque_nm)
        .sum()
}

/// The board's sensors of `rig` seeded by `seed`, with `extra_passive_noise_rad` (rad,
/// standard deviation) added to the potentiometer's noise. With `rig.sensors.noise_seed` and
/// no extra noise this is exactly `rig-simplant`'s `Sensors::from_rig`.
pub fn board_sensors(rig: &RigFile, seed: u64, extra_passive_noise_rad: f64) -> Sensors {
    let mut cfg = crate::sensors::board_config(rig);
    cfg.noise_seed = seed;
    let extra = extra_passive_noise_rad / cfg.passive_pot.rad_per_count();
    if extra.is_finite() && extra > 0.0 {
        cfg.passive_pot.noise_std_counts = cfg.passive_pot.noise_std_counts.hypot(extra);
    }
    Sensors::new(&cfg)
}

/// The board's measurement at frame `seq` (from 1), board time `t` (s), of the true state `x`
/// with the motor producing `motor_torque_nm` (N·m): the raw counts of `sensors`, converted as
/// `rig-io` does (the current sense's sign is the torque's direction). Angles: θ wrapped into
/// [−π, π) (the estimator unwraps it), φ multi-turn.
pub fn measure(
    rig: &RigFile,
    sensors: &mut Sensors,
    x: &State,
    motor_torque_nm: f64,
    seq: u64,
    t: f64,
) -> Measurement {
    let cal = &rig.sensors;
    let raw = sensors.sample(x, motor_torque_nm);
    Measurement {
        stamp: Stamp {
            seq,
            t_rx_ns: (t * 1e9) as u64,
        },
        t_board_s: t,
        theta: cal.passive_pot.counts_to_angle(raw.theta_raw),
        phi: cal.active_encoder.edges_to_angle(raw.phi_raw),
        tau_measured: cal
            .current
            .counts_to_torque(raw.tau_raw, motor_torque_nm >= 0.0),
        t_board_ms: (t * 1000.0).round() as u64 as u32,
        theta_raw: raw.theta_raw,
        tau_raw: raw.tau_raw,
        phi_raw: raw.phi_raw,
        missed_frames: 0,
        flags: if seq == 1 {
            measurement_flags::FIRST
        } else {
            0
        },
        _pad: 0,
    }
}

/// The true state as an estimate, for [`Feedback::Ideal`].
fn ideal_state(x: &State, seq: u64, t: f64) -> BusState {
    BusState {
        stamp: Stamp {
            seq,
            t_rx_ns: (t * 1e9) as u64,
        },
        t_board_s: t,
        theta: x.q[0],
        phi: x.q[1],
        theta_dot: x.qd[0],
        phi_dot: x.qd[1],
        theta_ddot: f64::NAN,
        phi_ddot: f64::NAN,
        estimator: 0,
        valid: 1,
        flags: 0,
        replica: 0,
        _pad: [0; 4],
    }
}

/// Run one closed loop of `rig`'s plant (or [`Options::plant`]) with `est` and `law`, both
/// reset first. Errors name a bad period, step or duration, or the time the simulation
/// diverged.
pub fn run<E: StateEstimator, L: ControlLaw>(
    rig: &RigFile,
    opts: &Options,
    est: &mut E,
    law: &mut L,
) -> Result<Trace, String> {
    let plant: AnyPlant = opts.plant.clone().unwrap_or_else(|| rig.simulated_plant());
    // The duty a torque asks for, at the simulated motor's torque per duty.
    let motor_gain = rig.simulated_motor().stall_torque_nm / rig.motor.stall_torque_nm;
    let period = rig.link.period_s();
    let h_max = rig.simulation.step_s;
    let tau_max = rig.safety.torque_limit_nm;
    if !(period > 0.0 && h_max > 0.0 && opts.duration_s.is_finite() && opts.duration_s >= 0.0) {
        return Err(format!(
            "closed loop: bad period ({period} s), simulation step ({h_max} s) or duration ({} s)",
            opts.duration_s
        ));
    }
    let delay = opts.actuation_delay_s.clamp(0.0, period * 0.999);
    let frames = (opts.duration_s / period).round() as u64;
    let mut sensors = board_sensors(rig, opts.seed, opts.extra_passive_noise_rad);
    est.reset();
    law.reset();
    let mut x = opts.initial;
    let mut t = 0.0;
    let mut tau_prev = 0.0;
    let mut samples = Vec::with_capacity(frames as usize + 1);
    // Integrate from t to t_end with torque held and pushes applied.
    let advance = |x: &mut State, t: &mut f64, t_end: f64, tau: f64| {
        while *t < t_end - 1e-12 {
            let h = (t_end - *t).min(h_max);
            let ext = push_torque(&opts.pushes, *t);
            *x = rk4_step(&plant, x, tau, ext, h);
            *t += h;
        }
        *t = t_end;
    };
    for k in 0..frames {
        let tk = k as f64 * period;
        let s = match opts.feedback {
            Feedback::Ideal => ideal_state(&x, k + 1, tk),
            // The motor still produces the previous frame's torque when the board samples.
            Feedback::Board => est.step(&measure(rig, &mut sensors, &x, tau_prev, k + 1, tk)),
        };
        let cmd = law.step(&s);
        let mut tau = cmd.tau_request.clamp(-tau_max, tau_max);
        if !tau.is_finite() {
            tau = 0.0;
        }
        if opts.quantise_duty {
            // As rig-io does it: the nearest duty step, toward zero at the limit.
            tau = rig
                .motor
                .command_to_torque(rig.motor.torque_to_command_within(tau, tau_max));
        }
        tau *= motor_gain;
        samples.push(Sample {
            t: tk,
            truth: x,
            est: s,
            tau,
            tau_request: cmd.tau_request,
            mode: cmd.mode,
            signals: cmd.signals,
        });
        if delay > 0.0 {
            advance(&mut x, &mut t, tk + delay, tau_prev);
        }
        advance(&mut x, &mut t, tk + period, tau);
        tau_prev = tau;
        if !x.is_finite() {
            return Err(format!(
                "closed loop: the simulation diverged at t = {t:.3} s"
            ));
        }
    }
    Ok(Trace {
        period_s: period,
        samples,
    })
}
