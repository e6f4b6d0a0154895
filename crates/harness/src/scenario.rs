//! `rig scenario NAME`: the whole stack — every process, the simulated board over its
//! pseudo-terminal, lock-step — through a named scenario, scored from `rig/truth`.
//!
//! Lock-step makes the outcome a property of the software, not of the machine's load, so the
//! targets can be asserted. The plant is held at its initial state until the first non-zero
//! duty (the stack is armed first); scenario time counts from that release.

use rig_bus::msg::{operator, Command, ControllerMode, Heartbeat, ProcessKind, State, Truth};
use rig_launch::stack::StackRun;
use rig_model::config::{EstimatorKind, Push};
use rig_model::sim::State as SimState;
use rig_model::{RigFile, RigKind};
use rig_sim::{Sample, Trace};
use std::collections::HashMap;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[path = "fast_swingup.rs"]
pub mod fast_swingup;
#[path = "free_swing.rs"]
pub mod free_swing;
#[path = "replay_score.rs"]
mod replay_score;
#[path = "robust.rs"]
pub mod robust;
pub use replay_score::score_replay;

/// Scenario names, for the command line.
pub const NAMES: [&str; 9] = [
    "gymnast-swingup",
    fast_swingup::NAME,
    "gymnast-balance",
    "iwip-recover",
    "iwip-push",
    "iwip-chatter",
    free_swing::NAME,
    robust::GYMNAST,
    robust::IWIP,
];

/// `rig scenario` on the command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ScenarioArgs {
    name: String,
    /// Estimator for both joints: backward3, levant or kalman (default: the rig file's).
    #[arg(long)]
    estimator: Option<String>,
    /// Initial state THETA,PHI[,THETA_DOT,PHI_DOT] in rad (rad/s).
    #[arg(long, allow_hyphen_values = true)]
    initial: Option<String>,
    /// --initial is in degrees (deg/s).
    #[arg(long)]
    deg: bool,
    /// Simulated seconds after release (default per scenario).
    #[arg(long, value_parser = rig_bus::args::positive_seconds)]
    seconds: Option<f64>,
    /// Base rig file (default: the compiled-in one of the scenario's kind).
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Print the stack's lifecycle lines.
    #[arg(long, short)]
    verbose: bool,
    /// gymnast-swingup only: run 20 small pushes from hanging with sensor-noise seeds
    /// 1..=N and print one line per run and a summary (exit 1 if any run fails).
    #[arg(long, value_name = "N", conflicts_with = "initial")]
    sweep: Option<u64>,
    /// Change one rig-file key of the run (repeatable), e.g. `--set
    /// controller.balance.lqr_r=2`: the closed-loop counterpart of `rig replay --set`.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = rig_model::config::parse_set)]
    sets: Vec<(String, String)>,
    #[command(flatten)]
    log: free_swing::LogArgs,
    #[command(flatten)]
    robust: robust::RobustArgs,
}

impl ScenarioArgs {
    /// `--rig` (or the scenario's compiled-in rig file) with the `--set` keys changed.
    fn rig_file(&self) -> Result<Option<RigFile>, String> {
        let given = self
            .rig
            .as_ref()
            .map(|p| RigFile::from_path(p).map_err(|e| e.to_string()))
            .transpose()?;
        if self.sets.is_empty() {
            return Ok(given);
        }
        let base = match given {
            Some(r) => r,
            None if self.name.starts_with("iwip") => RigFile::default_iwip(),
            None => RigFile::default_gymnast(),
        };
        let (_, rig) = rig_model::config::with_overrides(&base.to_toml()?, &self.sets)?;
        Ok(Some(rig))
    }

    /// Runs the scenario (or the sweep) and prints its report; exit 1 when a target was missed.
    pub fn run(&self) -> Result<ExitCode, String> {
        let opts = ScenarioOptions {
            estimator: self.estimator.as_deref().map(parse_estimator).transpose()?,
            initial: self
                .initial
                .as_deref()
                .map(|t| parse_initial(t, self.deg))
                .transpose()?,
            seconds: self.seconds,
            rig: self.rig_file()?,
            verbose: self.verbose,
            log_dir: match self.name.as_str() {
                free_swing::NAME => None,
                _ => self.log.log_dir.clone(),
            },
        };
        if self.log.output.is_some() && self.name != free_swing::NAME {
            return Err("-o FILE is for free-swing; other scenarios take --log-dir DIR".into());
        }
        let passed = match self.sweep {
            n if self.name == fast_swingup::NAME => fast_swingup::run(&opts, n)?,
            None if robust::is_robust(&self.name) => robust::run(&self.name, &opts, &self.robust)?,
            None if self.name == free_swing::NAME => {
                let report = free_swing::run(&opts, &self.log)?.report;
                print!("{}", report.text);
                println!("{}", if report.passed { "PASSED" } else { "FAILED" });
                report.passed
            }
            Some(n) => sweep(&self.name, &opts, n)?,
            None => {
                let report = run(&self.name, &opts)?;
                print!("{}", report.text);
                println!("{}", if report.passed { "PASSED" } else { "FAILED" });
                report.passed
            }
        };
        Ok(if passed {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        })
    }
}

/// For `--estimator`: the estimator's name as in the rig file.
pub fn parse_estimator(name: &str) -> Result<EstimatorKind, String> {
    match name {
        "backward3" => Ok(EstimatorKind::Backward3),
        "levant" => Ok(EstimatorKind::Levant),
        "kalman" => Ok(EstimatorKind::Kalman),
        other => Err(format!(
            "--estimator {other:?}: expected backward3, levant or kalman"
        )),
    }
}

/// What the user may change.
#[derive(Debug, Clone, Default)]
pub struct ScenarioOptions {
    pub estimator: Option<EstimatorKind>,
    /// Initial [passive, active, passive rate, active rate], rad and rad/s.
    pub initial: Option<[f64; 4]>,
    /// Scenario length after release, s (default per scenario).
    pub seconds: Option<f64>,
    /// Base rig file (default: the compiled-in one of the scenario's kind).
    pub rig: Option<RigFile>,
    pub verbose: bool,
    /// Where the run's MCAP log goes (default: the private instance's `logs` directory).
    pub log_dir: Option<PathBuf>,
}

/// The outcome.
#[derive(Debug, Clone)]
pub struct ScenarioReport {
    pub name: String,
    pub passed: bool,
    pub text: String,
    pub trace: Trace,
    /// Simulated seconds per wall-clock second from release to the end (lock-step speed).
    pub realtime_factor: f64,
}

/// One run of the stack: what the plant did, and how long it took on the wall clock.
struct Run {
    trace: Trace,
    /// Wall-clock seconds from release to the last sample.
    wall_s: f64,
    /// Where the logger wrote the run's MCAP.
    log_dir: PathBuf,
}

impl Run {
    /// Simulated seconds after release.
    fn sim_s(&self) -> f64 {
        self.trace.samples.last().map_or(0.0, |x| x.t)
    }
}

/// The lock-step speed line of a report, and the factor.
fn pace(out: &mut String, sim_s: f64, wall_s: f64) -> f64 {
    let rtf = sim_s / wall_s.max(1e-9);
    let _ = writeln!(
        out,
        "  lock-step: {sim_s:.1} s simulated in {wall_s:.2} s of wall time = {rtf:.1}x real time"
    );
    rtf
}

struct Spec {
    kind: RigKind,
    /// Hold the plant still until the first non-zero duty (false: it moves from the start,
    /// e.g. a push that the controller must see).
    hold: bool,
    initial: [f64; 4],
    seconds: f64,
    pushes: Vec<Push>,
    /// Extra ADC noise on the passive pot, counts (chatter comparison).
    passive_noise_counts: Option<f64>,
}

impl Spec {
    /// Scenario time starts at this frame: the first after the arming gate where the armed
    /// stack drives the motor (a held plant is released then), or any for a moving plant.
    fn releases_at(&self, t: &Truth) -> bool {
        (t.duty != 0 || !self.hold) && t.t_sim_s > ARM_GATE_S
    }
}

/// The sample of one `rig/truth` frame, `rel` s after release: the torque the plant got, the
/// mode idle until the commands say otherwise.
fn truth_sample(t: &Truth, rel: f64) -> Sample {
    Sample {
        t: rel,
        truth: SimState::new(
            nalgebra::Vector2::new(t.theta, t.phi),
            nalgebra::Vector2::new(t.theta_dot, t.phi_dot),
        ),
        est: Default::default(),
        tau: t.tau_applied,
        tau_request: t.tau_applied,
        mode: ControllerMode::Idle as u8,
        signals: [t.energy, t.tau_push, 0.0, 0.0, 0.0, 0.0],
    }
}

fn spec(name: &str) -> Result<Spec, String> {
    let deg = PI / 180.0;
    Ok(match name {
        "gymnast-swingup" => Spec {
            kind: RigKind::Gymnast,
            hold: false,
            initial: [0.0, 0.0, 0.5, 0.0],
            seconds: 50.0,
            pushes: vec![],
            passive_noise_counts: None,
        },
        "gymnast-balance" => Spec {
            kind: RigKind::Gymnast,
            hold: true,
            initial: [183.6 * deg, -9.0 * deg, 0.0, 0.0],
            seconds: 10.0,
            pushes: vec![],
            passive_noise_counts: None,
        },
        "iwip-recover" => Spec {
            kind: RigKind::Iwip,
            hold: true,
            initial: [0.16, 0.0, 0.0, 0.0],
            seconds: 10.0,
            pushes: vec![],
            passive_noise_counts: None,
        },
        "iwip-push" => Spec {
            kind: RigKind::Iwip,
            hold: true,
            initial: [0.16, 0.0, 0.0, 0.0],
            seconds: 30.0,
            pushes: RigFile::default_iwip().simulation.pushes,
            passive_noise_counts: None,
        },
        // Starts nearer upright than iwip-recover: with the extra noise the measured q1 of the
        // initial swing-back would cross the supervisor's trip at 0.18 rad.
        "iwip-chatter" => Spec {
            kind: RigKind::Iwip,
            hold: true,
            initial: [0.10, 0.0, 0.0, 0.0],
            seconds: 10.0,
            pushes: vec![],
            passive_noise_counts: Some(2.0),
        },
        other => {
            return Err(format!(
                "unknown scenario {other:?}; known: {}",
                NAMES.join(", ")
            ))
        }
    })
}

/// Runs scenario `name`; Ok(report) whether or not targets were met (see `passed`).
pub fn run(name: &str, opts: &ScenarioOptions) -> Result<ScenarioReport, String> {
    if name == free_swing::NAME {
        return free_swing::run(opts, &free_swing::LogArgs::default()).map(|r| r.report);
    }
    if robust::is_robust(name) {
        return Err(format!(
            "{name} runs many plants and prints as it goes: use robust::run (`rig scenario {name}`)"
        ));
    }
    let s = spec(name)?;
    if name == "iwip-chatter" {
        return chatter(&s, opts);
    }
    let r = run_stack(&s, opts, opts.estimator, name)?;
    let mut text = String::new();
    let passed = score(name, &s, &r.trace, &mut text);
    let realtime_factor = pace(&mut text, r.sim_s(), r.wall_s);
    Ok(ScenarioReport {
        name: name.into(),
        passed,
        text,
        trace: r.trace,
        realtime_factor,
    })
}

fn base_rig(s: &Spec, opts: &ScenarioOptions) -> Result<RigFile, String> {
    let rig = match &opts.rig {
        Some(r) => r.clone(),
        None => match s.kind {
            RigKind::Gymnast => RigFile::default_gymnast(),
            RigKind::Iwip => RigFile::default_iwip(),
        },
    };
    if rig.kind() != s.kind {
        return Err(format!(
            "this scenario needs a {:?} rig file, got {:?}",
            s.kind,
            rig.kind()
        ));
    }
    Ok(rig)
}

/// How often a scenario takes the samples off the bus.
const POLL: Duration = Duration::from_millis(4);

/// rig-io's and the supervisor's wall-clock wait for a frame's answer in a scenario, ms.
const LOCKSTEP_DEADLINE_MS: u32 = 2000;

/// Simulated time at which the simulator waits for the stack to be armed, s (the estimator
/// settles in a few frames).
const ARM_GATE_S: f64 = 0.2;

/// How a run's stack is set up beyond its rig file.
struct StackSetup {
    /// Arm the stack at the arming gate (false: it stays disarmed and the simulator has no
    /// gate, for the free swing).
    arm: bool,
    /// The logger's directory (default: the private instance's `logs`).
    log_dir: Option<PathBuf>,
}

/// Starts the stack for one run, arms it, records truth until `seconds` after release.
fn run_stack(
    s: &Spec,
    opts: &ScenarioOptions,
    estimator: Option<EstimatorKind>,
    tag: &str,
) -> Result<Run, String> {
    let setup = StackSetup {
        arm: true,
        log_dir: opts.log_dir.clone(),
    };
    run_stack_with(s, opts, estimator, tag, &setup)
}

/// [`run_stack`] with its [`StackSetup`].
fn run_stack_with(
    s: &Spec,
    opts: &ScenarioOptions,
    estimator: Option<EstimatorKind>,
    tag: &str,
    setup: &StackSetup,
) -> Result<Run, String> {
    let mut rig = base_rig(s, opts)?;
    let initial = opts.initial.unwrap_or(s.initial);
    let seconds = opts.seconds.unwrap_or(s.seconds);
    rig.simulation.initial_q_rad = [initial[0], initial[1]];
    rig.simulation.initial_qd_rad_s = [initial[2], initial[3]];
    rig.simulation.pushes = s.pushes.clone();
    rig.simulation.lock_step = true;
    rig.simulation.hold_until_command = s.hold;
    // In lock-step the plant waits for the stack, so a wall-clock stall of the host has no
    // physical consequence; the wall-clock limits (a few periods, meant for a real motor) would
    // only turn host stalls into spurious disarms — this VM stalls processes for up to 0.4 s,
    // which disarmed 3 of 6 swing-ups under the earlier 200 ms limits. Every wall-clock limit
    // is therefore far beyond any stall: rig-io and the supervisor wait LOCKSTEP_DEADLINE_MS for
    // a frame's answer, the freshness and heartbeat limits exceed that, and the simulator waits
    // longest, so it never moves on without the stack's answer.
    let d = LOCKSTEP_DEADLINE_MS;
    rig.simulation.lock_step_timeout_ms = rig.simulation.lock_step_timeout_ms.max(3 * d);
    rig.safety.stale_measurement_ms = rig.safety.stale_measurement_ms.max(2 * d);
    rig.safety.stale_state_ms = rig.safety.stale_state_ms.max(2 * d);
    rig.timing.heartbeat_timeout_ms = rig.timing.heartbeat_timeout_ms.max(2 * d);
    rig.safety.max_consecutive_deadline_misses = rig.safety.max_consecutive_deadline_misses.max(50);
    if let Some(k) = estimator {
        rig.estimator.kind = k;
        rig.estimator.passive_kind = None;
        rig.estimator.active_kind = None;
    }
    if let Some(n) = s.passive_noise_counts {
        rig.sensors.passive_pot.noise_std_counts = n;
    }
    // The run's MCAP log stays in <runtime root>/<instance>/logs; the rest goes when the run ends.
    let (_private, instance, bus) = crate::private_instance(
        &format!(
            "scn{}{}",
            std::process::id(),
            tag.replace('-', "").chars().take(12).collect::<String>()
        ),
        false,
        &mut rig,
        setup.log_dir.as_deref(),
        "rig-scenario",
    )?;
    // Readers, looked at every POLL: a listener would add a wake-up per frame to the lock-step
    // chain on two cores. The buffers hold 256 frames, over 30 ms of wall time at 8000 frames/s.
    let truth = bus.reader::<Truth>(256).map_err(|e| e.to_string())?;
    let states = bus.reader::<State>(256).map_err(|e| e.to_string())?;
    let commands = bus.reader::<Command>(256).map_err(|e| e.to_string())?;
    let beats = bus.reader::<Heartbeat>(64).map_err(|e| e.to_string())?;
    let lockstep = vec!["--lockstep-deadline-ms".to_string(), d.to_string()];
    let mut io_args = vec![
        (rig_bus::msg::ProcessKind::Io, lockstep.clone()),
        (rig_bus::msg::ProcessKind::Supervisor, lockstep),
    ];
    if setup.arm {
        io_args.push((
            rig_bus::msg::ProcessKind::Simplant,
            vec!["--arm-gate-s".to_string(), ARM_GATE_S.to_string()],
        ));
    }
    let stack = StackRun::start(instance.clone(), &rig, &[], io_args, opts.verbose)?;
    // Wait until simulated time stands at the arming gate with a settled estimate, then arm
    // (the supervisor checks the arm envelope): the stack is armed at the gate's frame in every
    // run, so the run repeats exactly.
    // The simulator's heartbeat says when time stands at the gate (it keeps beating while time
    // stands still; the last frame's rig/truth may have gone out before we connected).
    let (mut at_gate, mut valid) = (false, false);
    let ready = wait(Duration::from_secs(30), || {
        beats.drain(|b| {
            at_gate |= b.process == ProcessKind::Simplant as u8
                && b.state & rig_bus::msg::simplant_state::AT_GATE != 0
        });
        beats.clear_events();
        valid |= states.latest().is_some_and(|st| st.valid == 1);
        ((at_gate || !setup.arm) && valid).then_some(())
    });
    if ready.is_none() {
        return Err(format!(
            "the stack did not come up within 30 s: simulator at the arming gate \
             ({ARM_GATE_S} s): {at_gate}; valid state estimate: {valid}"
        ));
    }
    if setup.arm {
        let mut armed = Err(String::new());
        for _ in 0..20 {
            armed = rig_launch::operator::request(&bus, operator::ARM, Duration::from_millis(500));
            if armed.is_ok() {
                break;
            }
        }
        armed.map_err(|e| format!("could not arm: {e}"))?;
    }
    let mut samples: Vec<Sample> = Vec::new();
    let mut released_at: Option<f64> = None;
    // Modes are joined to truth after the run by frame (board ms -> seq from rig/state, seq ->
    // mode from rig/command): commands arrive after their frame's truth, and taking the newest
    // at hand would make the mode sequence depend on wall-clock timing.
    let mut seq_of_ms: HashMap<u32, u64> = HashMap::new();
    let mut mode_of_seq: HashMap<u64, u8> = HashMap::new();
    let mut sample_ms: Vec<u32> = Vec::new();
    let mut last_frame_ms: Option<u32> = None;
    let mut lost = 0u64;
    let mut released_wall: Option<Instant> = None;
    let wall = Instant::now();
    let mut last_progress = Instant::now();
    let wall_limit = Duration::from_secs_f64(seconds * 6.0 + 60.0);
    loop {
        if wall.elapsed() > wall_limit {
            return Err(format!(
                "scenario did not reach {seconds} s of simulated time within {} s of wall time",
                wall_limit.as_secs()
            ));
        }
        std::thread::sleep(POLL);
        if last_progress.elapsed() > Duration::from_secs(10) {
            return Err("the simulator stopped advancing (no rig/truth for 10 s)".into());
        }
        states.drain(|st| {
            seq_of_ms.insert((st.t_board_s * 1000.0).round() as u32, st.stamp.seq);
        });
        commands.drain(|c| {
            mode_of_seq.insert(c.stamp.seq, c.mode);
        });
        let mut done = false;
        let taken = truth.drain(|t| {
            // The frames after the last one taken (a late reader finds several at once) are
            // not part of the run: its length must not depend on wall-clock timing.
            if done {
                return;
            }
            if let Some(prev) = last_frame_ms {
                let step = (rig.link.stream_period_us / 1000).max(1);
                let gap = t.t_board_ms.wrapping_sub(prev) / step;
                lost += gap.saturating_sub(1) as u64;
            }
            last_frame_ms = Some(t.t_board_ms);
            // Scenario time starts when the armed stack first drives the motor (a held plant
            // is released then), or at the first frame after the gate for a moving one.
            if released_at.is_none() && s.releases_at(t) {
                released_at = Some(t.t_sim_s);
                released_wall = Some(Instant::now());
            }
            let Some(t0) = released_at else { return };
            let rel = t.t_sim_s - t0;
            sample_ms.push(t.t_board_ms);
            samples.push(truth_sample(t, rel));
            if rel >= seconds {
                done = true;
            }
        });
        if taken > 0 {
            last_progress = Instant::now();
        }
        if done {
            break;
        }
    }
    let wall_s = released_wall.map_or(0.0, |t| t.elapsed().as_secs_f64());
    stack.stop();
    states.drain(|st| {
        seq_of_ms.insert((st.t_board_s * 1000.0).round() as u32, st.stamp.seq);
    });
    commands.drain(|c| {
        mode_of_seq.insert(c.stamp.seq, c.mode);
    });
    let mut mode = ControllerMode::Idle as u8;
    for (x, ms) in samples.iter_mut().zip(&sample_ms) {
        if let Some(m) = seq_of_ms.get(ms).and_then(|q| mode_of_seq.get(q)) {
            mode = *m;
        }
        x.mode = mode;
    }
    if opts.verbose && lost > 0 {
        eprintln!("rig scenario: {lost} truth samples not received (scoring uses the rest)");
    }
    Ok(Run {
        trace: Trace {
            period_s: rig.link.period_s(),
            samples,
        },
        wall_s,
        log_dir: rig.logging.directory.clone(),
    })
}

fn wait<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

fn check(out: &mut String, ok: bool, what: &str) -> bool {
    let _ = writeln!(out, "  [{}] {what}", if ok { "ok" } else { "FAIL" });
    ok
}

/// Scores a trace against the scenario's targets (issue 5); writes the figures to `out`.
fn score(name: &str, s: &Spec, trace: &Trace, out: &mut String) -> bool {
    let limit = RigFile::default_gymnast().safety.torque_limit_nm + 1e-9;
    let max_tau = trace.max_abs_tau();
    let mut ok = true;
    let _ = writeln!(
        out,
        "scenario {name}: {:.1} s simulated after release",
        trace.samples.last().map_or(0.0, |x| x.t)
    );
    match name {
        "gymnast-swingup" => {
            let balance = ControllerMode::Balance as u8;
            let first_balance = trace
                .samples
                .iter()
                .find(|x| x.mode == balance)
                .map(|x| x.t);
            let entries = trace
                .samples
                .windows(2)
                .filter(|w| w[0].mode != balance && w[1].mode == balance)
                .count();
            let last = trace.samples.last();
            let _ = writeln!(
                out,
                "  first balance mode at {}, {entries} entries into balance; final theta {:.3} rad, phi {:.3} rad",
                first_balance.map_or("never".to_string(), |t| format!("{t:.2} s")),
                last.map_or(f64::NAN, |x| rig_model::calibration::wrap_pi(x.truth.q[0])),
                last.map_or(f64::NAN, |x| x.truth.q[1]),
            );
            let tb = trace.gymnast_time_to_balance(0.15, 0.6, 20.0);
            ok &= check(
                out,
                tb.is_some_and(|t| t <= 30.0),
                &format!(
                    "balanced within 30 s and held >= 20 s: {}",
                    tb.map_or("never".to_string(), |t| format!("balanced at {t:.2} s"))
                ),
            );
        }
        "gymnast-balance" => {
            let err = |x: &Sample| rig_model::calibration::wrap_pi(x.truth.q[0] - PI);
            let (overshoot, settle) = trace.step_figures(err, 0.05);
            let worst_after_1s = trace
                .samples
                .iter()
                .filter(|x| x.t >= 1.0)
                .map(|x| err(x).abs())
                .fold(0.0, f64::max);
            let saturated = trace
                .samples
                .iter()
                .filter(|x| x.t >= 0.5 && x.tau.abs() >= limit - 0.08)
                .count() as f64
                / trace.samples.len().max(1) as f64;
            let _ = writeln!(
                out,
                "  overshoot {:.1} %, settling (5 % band) {settle:.2} s",
                overshoot * 100.0
            );
            ok &= check(
                out,
                worst_after_1s < 5f64.to_radians(),
                &format!(
                    "|theta - pi| after 1 s <= 5 deg: worst {:.2} deg",
                    worst_after_1s.to_degrees()
                ),
            );
            ok &= check(
                out,
                saturated < 0.02,
                &format!(
                    "motor not saturated after 0.5 s: {:.1} % of frames at the limit",
                    saturated * 100.0
                ),
            );
            // Held at the handstand, not beside it: the encoder's half-edge bias alone held it
            // 1.2 deg off before the balance integral on phi (rig file).
            let late: Vec<f64> = trace
                .samples
                .iter()
                .filter(|x| x.t >= 5.0)
                .map(err)
                .collect();
            let mean_late = late.iter().sum::<f64>() / late.len().max(1) as f64;
            ok &= check(
                out,
                !late.is_empty() && mean_late.abs() < 0.5f64.to_radians(),
                &format!(
                    "mean theta - pi from 5 s on within 0.5 deg: {:+.2} deg",
                    mean_late.to_degrees()
                ),
            );
        }
        "iwip-recover" | "iwip-push" => {
            let max_q1 = trace.max_abs_passive();
            ok &= check(
                out,
                max_q1 < 0.2 - 1e-6,
                &format!("never at the +-0.2 rad stops: max |q1| {max_q1:.4} rad"),
            );
            let first_push = s.pushes.first().map(|p| p.t_s);
            let t_in = first_time_within(trace, 0.0, first_push, 0.01);
            ok &= check(
                out,
                t_in.is_some_and(|t| t <= 3.0),
                &format!(
                    "|q1| < 0.01 rad within 3 s of release: {}",
                    t_in.map_or("never".into(), |t| format!("{t:.2} s"))
                ),
            );
            for (i, p) in s.pushes.iter().enumerate() {
                let next = s.pushes.get(i + 1).map(|n| n.t_s);
                let t_in = first_time_within(trace, p.t_s + p.duration_s, next, 0.01);
                ok &= check(
                    out,
                    t_in.is_some_and(|t| t - p.t_s <= 3.0),
                    &format!(
                        "push {:+.2} N·m at {:.1} s recovered (|q1| < 0.01 rad): {}",
                        p.torque_nm,
                        p.t_s,
                        t_in.map_or("never".into(), |t| format!("after {:.2} s", t - p.t_s))
                    ),
                );
            }
        }
        _ => {}
    }
    ok &= check(
        out,
        max_tau <= limit,
        &format!("|tau| <= 3.823 N·m throughout: max {max_tau:.3} N·m"),
    );
    ok
}

/// First time >= t0 from which |q1| stays below `tol` until `until` (the next push) or the end.
fn first_time_within(trace: &Trace, t0: f64, until: Option<f64>, tol: f64) -> Option<f64> {
    let until = until.unwrap_or(f64::INFINITY);
    let window: Vec<&Sample> = trace
        .samples
        .iter()
        .filter(|x| x.t >= t0 && x.t < until)
        .collect();
    let last_bad = window.iter().rposition(|x| x.truth.q[0].abs() >= tol);
    match last_bad {
        None => window.first().map(|x| x.t),
        Some(i) if i + 1 < window.len() => Some(window[i + 1].t),
        Some(_) => None,
    }
}

/// The chattering comparison: the same noisy q1 through numerical differentiation and through
/// the Levant differentiator; the torque's total variation per second must drop >= 5x.
fn chatter(s: &Spec, opts: &ScenarioOptions) -> Result<ScenarioReport, String> {
    let numeric_run = run_stack(s, opts, Some(EstimatorKind::Backward3), "chatnum")?;
    let levant_run = run_stack(s, opts, Some(EstimatorKind::Levant), "chatlev")?;
    let (sim_s, wall_s) = (
        numeric_run.sim_s() + levant_run.sim_s(),
        numeric_run.wall_s + levant_run.wall_s,
    );
    let (numeric, levant) = (numeric_run.trace, levant_run.trace);
    let tv_num = numeric.torque_tv_per_s(1.0);
    let tv_lev = levant.torque_tv_per_s(1.0);
    let ratio = tv_num / tv_lev.max(1e-12);
    let mut text = String::new();
    let _ = writeln!(
        text,
        "scenario iwip-chatter: q1 with {} counts of ADC noise",
        s.passive_noise_counts.unwrap_or(0.0)
    );
    let _ = writeln!(
        text,
        "  torque total variation, numerical differentiation: {tv_num:.3} N·m/s"
    );
    let _ = writeln!(
        text,
        "  torque total variation, Levant differentiator:     {tv_lev:.3} N·m/s"
    );
    let mut passed = check(
        &mut text,
        ratio >= 5.0,
        &format!("Levant chatters >= 5x less: ratio {ratio:.1}"),
    );
    let max_q1 = levant.max_abs_passive();
    passed &= check(
        &mut text,
        max_q1 < 0.2,
        &format!("Levant run never at the stops: max |q1| {max_q1:.4} rad"),
    );
    let realtime_factor = pace(&mut text, sim_s, wall_s);
    Ok(ScenarioReport {
        name: "iwip-chatter".into(),
        passed,
        text,
        trace: levant,
        realtime_factor,
    })
}

/// The swing-up sweep's starts (rad, rad/s), defined beside the closed loop so that the
/// in-process explorers use the same ones.
pub use rig_sim::SWEEP_STARTS;

/// `rig scenario gymnast-swingup --sweep N`: every start of [`SWEEP_STARTS`] with sensor-noise
/// seeds 1…N, one line per run on stdout as it finishes, then a summary. Returns whether every
/// run met the scenario's targets.
pub fn sweep(name: &str, opts: &ScenarioOptions, seeds: u64) -> Result<bool, String> {
    if name != "gymnast-swingup" {
        return Err(format!(
            "--sweep is for gymnast-swingup (its starts are small pushes from hanging), not {name}"
        ));
    }
    if opts.initial.is_some() {
        return Err("--sweep sets the initial states itself: drop --initial".into());
    }
    let s = spec(name)?;
    let base = base_rig(&s, opts)?;
    let (mut passed, mut total) = (0u32, 0u32);
    let mut times: Vec<f64> = Vec::new();
    let mut max_tau: f64 = 0.0;
    let wall = Instant::now();
    for seed in 1..=seeds.max(1) {
        for (theta0, theta_dot0) in SWEEP_STARTS {
            let mut rig = base.clone();
            rig.sensors.noise_seed = seed;
            let o = ScenarioOptions {
                initial: Some([theta0, 0.0, theta_dot0, 0.0]),
                rig: Some(rig),
                ..opts.clone()
            };
            let r = run(name, &o)?;
            let t = r.trace.gymnast_time_to_balance(0.15, 0.6, 20.0);
            let tau = r.trace.max_abs_tau();
            total += 1;
            passed += u32::from(r.passed);
            max_tau = max_tau.max(tau);
            times.extend(t);
            println!(
                "seed {seed} theta0 {theta0:+.2} rad theta_dot0 {theta_dot0:+.2} rad/s: {} max |tau| {tau:.3} N·m, {:.1}x real time{}",
                t.map_or("never balanced".into(), |t| format!("balanced at {t:.2} s,")),
                r.realtime_factor,
                if r.passed { "" } else { "  FAILED" }
            );
        }
    }
    let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
    let worst = times.iter().copied().fold(0.0, f64::max);
    println!(
        "sweep: {passed} of {total} met the targets; time to balance mean {mean:.2} s, worst {worst:.2} s; max |tau| {max_tau:.3} N·m; {:.0} s of wall time",
        wall.elapsed().as_secs_f64()
    );
    Ok(passed == total)
}

/// For `--initial` parsing: "a,b[,c,d]" in rad (or degrees with `deg`).
pub fn parse_initial(text: &str, degrees: bool) -> Result<[f64; 4], String> {
    let vals: Result<Vec<f64>, _> = text.split(',').map(|v| v.trim().parse::<f64>()).collect();
    let vals = vals.map_err(|e| format!("--initial {text:?}: {e}"))?;
    if vals.len() != 2 && vals.len() != 4 {
        return Err(format!(
            "--initial {text:?}: give THETA,PHI or THETA,PHI,THETA_DOT,PHI_DOT"
        ));
    }
    let k = if degrees { PI / 180.0 } else { 1.0 };
    let mut out = [0.0; 4];
    for (o, v) in out.iter_mut().zip(vals) {
        *o = v * k;
    }
    Ok(out)
}
