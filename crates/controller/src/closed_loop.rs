//! Deterministic in-process closed-loop simulation: plant (RK4) + board sensors + estimator +
//! controller, without processes or shared memory.
//!
//! Per stream frame k (period T from `[link]`): the true state at t_k = kT is turned into a
//! [`Measurement`] — ideal (the true angles and rates are handed to the controller directly) or
//! as the board produces it (`[sensors]` calibration: angle → potentiometer counts with the
//! configured ADC noise, rounded and wrapped modulo one revolution → angle; angle → encoder edges,
//! rounded → angle) — then [`Estimator::step`] and [`Controller::step`]; the torque is clamped to
//! `safety.torque_limit_nm`, optionally quantised to integer PWM duty (stall torque / 100 per
//! step, as `rig-io` sends it), and held (zero-order hold) from t_k + `actuation_delay_s` for one
//! period while the plant is integrated with RK4 at `[simulation].step_s`. Pushes are external
//! torque pulses on the passive joint. Noise comes from a seeded SplitMix64 + Box–Muller
//! generator, so a run is a pure function of its inputs.
//!
//! [`Trace`] has the scoring helpers used by the tests (time to balance, overshoot, settling,
//! torque total variation). Units: s, rad, rad/s, N·m.

use rig_bus::msg::{ControllerMode, Measurement, Stamp, State as BusState};
use rig_estimator::Estimator;
use rig_model::calibration::wrap_pi;
use rig_model::config::{Push, RigFile};
use rig_model::sim::{rk4_step, State};
use rig_model::AnyPlant;

use crate::Controller;

/// How the controller sees the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sensors {
    /// The true state, rates included (no estimator).
    Ideal,
    /// The board's quantised sensors through the rig file's estimator.
    Board,
}

/// One closed-loop run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Initial true state (angles rad, rates rad/s).
    pub initial: State,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Sensor model.
    pub sensors: Sensors,
    /// Quantise the applied torque to integer percent duty.
    pub quantise_duty: bool,
    /// Additional white noise on the passive angle before quantisation, rad (standard deviation).
    pub extra_passive_noise_rad: f64,
    /// External torque pulses on the passive joint.
    pub pushes: Vec<Push>,
    /// Noise seed.
    pub seed: u64,
    /// Time from the frame to the torque taking effect, s (0 ≤ delay < period).
    pub actuation_delay_s: f64,
    /// The simulated plant, if not the rig file's model (e.g. with friction the controller
    /// does not know about).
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
            sensors: Sensors::Board,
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
            sensors: Sensors::Ideal,
            quantise_duty: false,
            extra_passive_noise_rad: 0.0,
            pushes: Vec::new(),
            seed: 0,
            actuation_delay_s: 0.0,
            plant: None,
        }
    }
}

/// One frame of a run.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Frame time, s.
    pub t: f64,
    /// True state at the frame.
    pub truth: State,
    /// What the controller was given.
    pub est: BusState,
    /// Torque applied over the following period, N·m.
    pub tau: f64,
    /// Torque requested by the controller (before clamping and quantisation), N·m.
    pub tau_request: f64,
    /// [`ControllerMode`] code.
    pub mode: u8,
    /// The controller's signals.
    pub signals: [f64; 6],
}

/// The recorded run.
#[derive(Debug, Clone)]
pub struct Trace {
    /// Stream period, s.
    pub period_s: f64,
    /// One sample per frame.
    pub samples: Vec<Sample>,
}

/// Deterministic Gaussian noise (SplitMix64 + Box–Muller).
#[derive(Debug, Clone)]
pub struct Noise {
    state: u64,
    spare: Option<f64>,
}

impl Noise {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Noise {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            spare: None,
        }
    }

    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f64::consts::TAU * u2;
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

fn push_torque(pushes: &[Push], t: f64) -> f64 {
    pushes
        .iter()
        .filter(|p| t >= p.t_s && t < p.t_s + p.duration_s)
        .map(|p| p.torque_nm)
        .sum()
}

/// The board's measurement of the true state `x` at frame `seq`, time `t` (s).
pub fn measure(
    rig: &RigFile,
    x: &State,
    seq: u64,
    t: f64,
    extra_noise_rad: f64,
    noise: &mut Noise,
) -> Measurement {
    let pot = &rig.sensors.passive_pot;
    let enc = &rig.sensors.active_encoder;
    let n = pot.counts_per_rev as f64;
    let theta = x.q[0] + extra_noise_rad * noise.gaussian();
    let c = pot.angle_to_counts(theta) + pot.noise_std_counts * noise.gaussian();
    let counts = c.round().rem_euclid(n) as u16;
    let edges = enc.angle_to_edges(x.q[1]).round() as i32;
    let t_ms = (t * 1000.0).round();
    Measurement {
        stamp: Stamp {
            seq,
            t_rx_ns: (t * 1e9) as u64,
        },
        t_board_s: t,
        theta: pot.counts_to_angle(counts),
        phi: enc.edges_to_angle(edges),
        tau_measured: 0.0,
        t_board_ms: t_ms as u64 as u32,
        theta_raw: counts,
        tau_raw: 0,
        phi_raw: edges,
        missed_frames: 0,
        flags: if seq == 1 {
            rig_bus::msg::measurement_flags::FIRST
        } else {
            0
        },
        _pad: 0,
    }
}

/// Run one closed loop with the rig file's plant, estimator and controller.
pub fn run(rig: &RigFile, opts: &Options) -> Result<Trace, String> {
    let mut est = Estimator::from_rig(rig)?;
    let mut ctl = Controller::from_rig(rig)?;
    run_with(rig, opts, &mut est, &mut ctl)
}

/// Run one closed loop with a given estimator and controller (reset first).
pub fn run_with(
    rig: &RigFile,
    opts: &Options,
    est: &mut Estimator,
    ctl: &mut Controller,
) -> Result<Trace, String> {
    let plant: AnyPlant = opts.plant.clone().unwrap_or_else(|| rig.plant_model());
    let period = rig.link.period_s();
    let h_max = rig.simulation.step_s;
    let tau_max = rig.safety.torque_limit_nm;
    if !(period > 0.0 && h_max > 0.0 && opts.duration_s.is_finite() && opts.duration_s >= 0.0) {
        return Err("closed loop: bad period, step or duration".into());
    }
    let delay = opts.actuation_delay_s.clamp(0.0, period * 0.999);
    let frames = (opts.duration_s / period).round() as u64;
    let mut noise = Noise::new(opts.seed);
    est.reset();
    ctl.reset();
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
        let s = match opts.sensors {
            Sensors::Ideal => BusState {
                stamp: Stamp {
                    seq: k + 1,
                    t_rx_ns: (tk * 1e9) as u64,
                },
                t_board_s: tk,
                theta: x.q[0],
                phi: x.q[1],
                theta_dot: x.qd[0],
                phi_dot: x.qd[1],
                theta_ddot: f64::NAN,
                phi_ddot: f64::NAN,
                estimator: 0,
                valid: 1,
                flags: 0,
                _pad: [0; 5],
            },
            Sensors::Board => {
                let m = measure(rig, &x, k + 1, tk, opts.extra_passive_noise_rad, &mut noise);
                est.step(&m)
            }
        };
        let cmd = ctl.step(&s);
        let mut tau = cmd.tau_request.clamp(-tau_max, tau_max);
        if !tau.is_finite() {
            tau = 0.0;
        }
        if opts.quantise_duty {
            tau = rig
                .motor
                .command_to_torque(rig.motor.torque_to_command(tau));
        }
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

impl Trace {
    /// Largest |applied τ|, N·m.
    pub fn max_abs_tau(&self) -> f64 {
        self.samples.iter().map(|s| s.tau.abs()).fold(0.0, f64::max)
    }

    /// Largest |true passive angle| (θ or q1), rad.
    pub fn max_abs_passive(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| s.truth.q[0].abs())
            .fold(0.0, f64::max)
    }

    /// Largest |applied τ| from time `t0` on, N·m.
    pub fn max_abs_tau_after(&self, t0: f64) -> f64 {
        self.samples
            .iter()
            .filter(|s| s.t >= t0)
            .map(|s| s.tau.abs())
            .fold(0.0, f64::max)
    }

    /// Total variation of the applied torque per second over [t0, end), N·m/s.
    pub fn torque_tv_per_s(&self, t0: f64) -> f64 {
        let s: Vec<&Sample> = self.samples.iter().filter(|s| s.t >= t0).collect();
        if s.len() < 2 {
            return 0.0;
        }
        let tv: f64 = s.windows(2).map(|w| (w[1].tau - w[0].tau).abs()).sum();
        tv / (s[s.len() - 1].t - s[0].t)
    }

    /// Gymnast: the first time from which the true state stays within `tol_theta` (rad) of
    /// the handstand with |φ| < `tol_phi` (rad), in balance mode, for `hold_s` (s) — and to the
    /// end of the run. None if never.
    pub fn gymnast_time_to_balance(
        &self,
        tol_theta: f64,
        tol_phi: f64,
        hold_s: f64,
    ) -> Option<f64> {
        let ok = |s: &Sample| {
            wrap_pi(s.truth.q[0] - std::f64::consts::PI).abs() < tol_theta
                && s.truth.q[1].abs() < tol_phi
                && s.mode == ControllerMode::Balance as u8
        };
        // Last failing sample; balanced from the one after it to the end.
        let last_bad = self.samples.iter().rposition(|s| !ok(s));
        let start = match last_bad {
            None => 0,
            Some(i) => i + 1,
        };
        let first = self.samples.get(start)?;
        let end = self.samples.last()?.t;
        (end - first.t >= hold_s).then_some(first.t)
    }

    /// Step-response figures of the error signal `err(sample)` relative to its initial value e0:
    /// (overshoot as a fraction of |e0| — the largest excursion past zero, settling time to the
    /// ±`band`·|e0| band, s).
    pub fn step_figures(&self, err: impl Fn(&Sample) -> f64, band: f64) -> (f64, f64) {
        let e0 = self.samples.first().map_or(0.0, &err);
        if e0 == 0.0 {
            return (0.0, 0.0);
        }
        let mut overshoot: f64 = 0.0;
        let mut settle = 0.0;
        for s in &self.samples {
            let e = err(s) / e0;
            overshoot = overshoot.max(-e);
            if e.abs() > band {
                settle = s.t + self.period_s;
            }
        }
        (overshoot, settle)
    }
}
