//! `rig chaos`: faults of a running stack at random moments — processes killed or stopped, the
//! simulated board power-cycled or unplugged — and, for each, from the simulated board's point
//! of view (`rig/truth`), how long torque stayed on, how long until the stack was back
//! (re-armed, actuations flowing), whether it re-armed without an operator request, and
//! whether any limit was broken (docs/FAULTS.md "rig chaos").
//!
//! The fault kinds:
//! - `kill`: SIGKILL of a process; `rig up` restarts it.
//! - `stop`: SIGSTOP for a random 0.05–3 s, then SIGCONT (if `rig up` has not killed it as
//!   hung meanwhile).
//! - `reset`: the simulated board power-cycles (`rig/sim/control`).
//! - `unplug`: the simulated board's pty disappears for a random 0.1–2 s.
//!
//! Bounds on the time the board keeps non-zero duty after a fault, in stream periods: 3 after
//! a kill of rig-io, the estimator, the controller or the supervisor; the heartbeat timeout
//! plus 2 after a stop of any of them; after a power cycle, rig-io's silent-board time-out plus
//! 3 (the board drops the duty itself, but an answer already on its way to it sets it again,
//! and nothing tells rig-io of the reset until the board's silence does). None for the logger
//! (not on the control path), the simulator (the board itself) and an unplug (nothing reaches
//! a board whose cable is out; it keeps its duty until the link is back, as a real board
//! would).

use rig_bus::msg::{
    arm_state, operator, reason, sim_action, Actuation, Heartbeat, Lifecycle, ProcessKind,
    SafetyEvent, Truth,
};
use rig_bus::{now_ns, Bus, Sub};
use rig_launch::stack::StackRun;
use rig_model::RigFile;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// A kind of fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, clap::ValueEnum)]
pub enum FaultKind {
    /// SIGKILL.
    Kill,
    /// SIGSTOP for 0.05–3 s, then SIGCONT.
    Stop,
    /// The simulated board power-cycles.
    Reset,
    /// The simulated board's port disappears for 0.1–2 s.
    Unplug,
}

impl FaultKind {
    pub const ALL: [FaultKind; 4] = [
        FaultKind::Kill,
        FaultKind::Stop,
        FaultKind::Reset,
        FaultKind::Unplug,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Kill => "kill",
            FaultKind::Stop => "stop",
            FaultKind::Reset => "reset",
            FaultKind::Unplug => "unplug",
        }
    }
}

/// `rig chaos` on the command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ChaosArgs {
    /// How long to keep making faults, s.
    #[arg(long, default_value_t = 20.0, value_parser = rig_bus::args::positive_seconds)]
    pub seconds: f64,
    /// Kinds of fault (default: all).
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',')]
    pub faults: Vec<FaultKind>,
    /// Processes to kill or stop (default: every process of the stack, the simulator and
    /// rig-bridge included).
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    pub processes: Vec<String>,
    /// Seed of the fault schedule.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rig file (default: the compiled-in gymnast).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Let the supervisor re-arm by itself after a restart (rig file's auto_rearm) instead of
    /// `rig arm`; it must still never re-arm after a stall or a board reset.
    #[arg(long)]
    pub auto_rearm: bool,
    /// A fixed schedule instead of random picks: every process (and every kind of fault) in
    /// turn, this many rounds; `--seconds` is then only a cap.
    #[arg(long)]
    pub rounds: Option<usize>,
    /// Keep the run's MCAP log in DIR (default: the private instance's, removed at the end),
    /// e.g. for `rig replay`, which replays it segment by segment across the restarts.
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Hot standby (docs/STANDBY.md): the rig balancing near upright under `--standby`, armed,
    /// while kills and stops (0.05–3 s) hit one instance at a time (default targets: rig-io,
    /// the estimator, the controller and the supervisor). One line per fault; exit 1 if the pendulum fell,
    /// the torque limit broke or the stack disarmed.
    #[arg(long)]
    pub keep_balance: bool,
    #[arg(long, short)]
    pub verbose: bool,
}

impl ChaosArgs {
    /// Runs it; the report is printed, and the exit is 1 when a fault was not handled.
    pub fn run(&self) -> Result<ExitCode, String> {
        let (passed, text) = if self.keep_balance {
            // Standby: the instances of the pairs by default.
            let targets = self.targets(vec![
                ProcessKind::Io,
                ProcessKind::Estimator,
                ProcessKind::Controller,
                ProcessKind::Supervisor,
            ])?;
            let rig = crate::keep_balance::keep_balance_rig(self.rig_file()?);
            let r = crate::keep_balance::run(rig, &targets, self.seconds, self.seed, self.verbose)?;
            (r.passed, r.text)
        } else {
            let mut all = ProcessKind::STACK.to_vec();
            all.push(ProcessKind::Bridge);
            let r = run(&ChaosOptions {
                seconds: self.seconds,
                faults: if self.faults.is_empty() {
                    FaultKind::ALL.to_vec()
                } else {
                    self.faults.clone()
                },
                targets: self.targets(all)?,
                seed: self.seed,
                rig: self.rig_file()?,
                auto_rearm: self.auto_rearm,
                rounds: self.rounds,
                log_dir: self.log_dir.clone(),
                verbose: self.verbose,
            })?;
            (r.passed, r.text)
        };
        print!("{text}");
        Ok(if passed {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        })
    }

    /// `--processes`, or `default`.
    fn targets(&self, default: Vec<ProcessKind>) -> Result<Vec<ProcessKind>, String> {
        if self.processes.is_empty() {
            Ok(default)
        } else {
            rig_launch::up::parse_processes(&self.processes)
                .map_err(|e| format!("--processes: {e}"))
        }
    }

    /// `--rig`, read and checked.
    fn rig_file(&self) -> Result<Option<RigFile>, String> {
        self.rig
            .as_ref()
            .map(|p| RigFile::from_path(p).map_err(|e| e.to_string()))
            .transpose()
    }
}

#[derive(Debug, Clone)]
pub struct ChaosOptions {
    pub seconds: f64,
    /// Kinds of fault to make.
    pub faults: Vec<FaultKind>,
    /// Processes a kill or a stop picks from.
    pub targets: Vec<ProcessKind>,
    pub seed: u64,
    pub rig: Option<RigFile>,
    /// Let the supervisor re-arm by itself after a restart (otherwise chaos re-arms).
    pub auto_rearm: bool,
    /// Some(n): a fixed schedule, every (kind, target) pair in turn, n rounds; `seconds` is
    /// then a cap. None: random picks from the seed until `seconds` have passed.
    pub rounds: Option<usize>,
    /// Where the run's MCAP log goes (None: the private instance's, removed with it).
    pub log_dir: Option<PathBuf>,
    pub verbose: bool,
}

impl ChaosOptions {
    /// Only kills, of `targets`.
    pub fn kills(targets: &[ProcessKind], seconds: f64) -> Self {
        Self {
            seconds,
            faults: vec![FaultKind::Kill],
            targets: targets.to_vec(),
            seed: 7,
            rig: None,
            auto_rearm: false,
            rounds: None,
            log_dir: None,
            verbose: false,
        }
    }
}

/// What one fault did.
#[derive(Debug, Clone)]
pub struct FaultOutcome {
    pub kind: FaultKind,
    /// The process killed or stopped; `Simplant` for the board's faults.
    pub process: ProcessKind,
    pub pid: u32,
    /// How long it was stopped or unplugged, s (0 for kill and reset).
    pub duration_s: f64,
    /// Duty the board applied when the fault happened, percent.
    pub duty_at_fault: u8,
    /// Time from the fault until the board's duty was zero for good — zero from then on until
    /// the stack was armed again — s (simulated board time; wall time for faults of the
    /// simulator itself). None: not zero for good in the window, or no sample before it.
    pub torque_after_s: Option<f64>,
    /// The same in stream periods.
    pub torque_after_periods: Option<f64>,
    /// The most periods allowed (None: no bound for this fault).
    pub bound_periods: Option<f64>,
    /// Wall time from the fault until the stack was back (re-armed, actuations flowing), s.
    pub back_after_s: Option<f64>,
    /// The supervisor armed by itself where it must not have.
    pub rearmed_without_request: bool,
    /// |τ| above the limit seen at the board during this fault's window.
    pub limit_broken: bool,
    /// Max |τ| at the board in this window, N·m.
    pub max_tau_nm: f64,
    /// Max |passive angle| seen, rad (IWIP: stops at 0.2).
    pub max_passive_rad: f64,
    /// The supervisor disarmed during this fault's window.
    pub disarmed: bool,
    /// When it first disarmed then (receive time, ns), and why (a [`reason`] code).
    pub disarm: Option<(u64, u8)>,
    /// The longest time the host took a CPU from everyone in the 100 ms before that disarm, s:
    /// a stall disarms whatever process is being faulted.
    pub disarm_host_stall_s: f64,
    /// `rig up` reported the process hung.
    pub reported_hung: bool,
    /// Wall time until the process's successor (or, after a short stop, the process itself)
    /// sent a heartbeat, s.
    pub restarted_after_s: Option<f64>,
    /// The longest time one CPU was taken from everyone while the torque was on after the
    /// fault (the host probe's stalls overlapping that window, summed per CPU), s.
    pub host_stall_s: f64,
    /// One stream period, s.
    pub period_s: f64,
}

impl FaultOutcome {
    /// The torque stayed on longer than its bound plus the time the host took the CPU away
    /// meanwhile (nothing in the stack can act while its CPU is not given to anyone).
    pub fn too_slow(&self) -> bool {
        match (self.bound_periods, self.torque_after_periods) {
            // Board times are sums of float steps: 12 ms is 3.0000000000001 periods.
            (Some(b), Some(t)) => t > b + self.host_stall_s / self.period_s + 1e-6,
            (Some(_), None) => true,
            _ => false,
        }
    }

    /// Over the bound itself, but within it once the host's stall is taken off.
    pub fn excused_by_host(&self) -> bool {
        match (self.bound_periods, self.torque_after_periods) {
            (Some(b), Some(t)) => t > b + 1e-6 && !self.too_slow(),
            _ => false,
        }
    }

    /// A fault of a process off the control path (the logger, the live view) that disarmed:
    /// killing or stopping one must change nothing in the loop.
    pub fn disturbed_the_loop(&self) -> bool {
        matches!(self.process, ProcessKind::Logger | ProcessKind::Bridge)
            && matches!(self.kind, FaultKind::Kill | FaultKind::Stop)
            && self.disarmed
            && self.disarm_host_stall_s < self.period_s
    }

    /// Anything wrong with how this fault was handled.
    pub fn failed(&self) -> bool {
        self.limit_broken
            || self.rearmed_without_request
            || self.too_slow()
            || self.back_after_s.is_none()
            || self.disturbed_the_loop()
    }
}

#[derive(Debug, Clone)]
pub struct ChaosReport {
    pub faults: Vec<FaultOutcome>,
    /// Faults of the fixed schedule not made before the time cap.
    pub unmade: usize,
    pub passed: bool,
    pub text: String,
}

/// Seeded xorshift: repeatable fault schedules.
pub(crate) struct Rng(pub(crate) u64);
impl Rng {
    pub(crate) fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    pub(crate) fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[(self.next() * xs.len() as f64) as usize % xs.len()]
    }
    pub(crate) fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// One truth sample with the wall time it was received.
#[derive(Clone, Copy)]
struct Seen {
    wall_ns: u64,
    truth: Truth,
}

struct Watch {
    truth: Sub<Truth>,
    heartbeats: Sub<Heartbeat>,
    actuations: Sub<Actuation>,
    safety: Sub<SafetyEvent>,
    lifecycle: Sub<Lifecycle>,
    disarms: u64,
    /// Each disarm: receive time, ns, and reason.
    disarm_log: Vec<(u64, u8)>,
    auto_rearms: u64,
    /// Receive times of every transition to armed, ns.
    arms: Vec<u64>,
    hung: Vec<u8>,
    seen: Vec<Seen>,
    pids: BTreeMap<u8, (u32, u64)>,
    last_act: Option<(u64, Actuation)>,
}

impl Watch {
    fn pump(&mut self) {
        let now = now_ns();
        let seen = &mut self.seen;
        self.truth.drain(|t| {
            seen.push(Seen {
                wall_ns: now,
                truth: *t,
            })
        });
        let pids = &mut self.pids;
        self.heartbeats.drain(|h| {
            pids.insert(h.process, (h.pid, h.t_ns));
        });
        if let Some(a) = self.actuations.latest() {
            self.last_act = Some((now, a));
        }
        let (disarms, auto, arms) = (&mut self.disarms, &mut self.auto_rearms, &mut self.arms);
        let log = &mut self.disarm_log;
        self.safety.drain(|ev| {
            if ev.from == arm_state::ARMED && ev.to != arm_state::ARMED {
                *disarms += 1;
                log.push((now, ev.reason));
            }
            if ev.to == arm_state::ARMED && ev.from != arm_state::ARMED {
                arms.push(now);
                // An arm that answers a request carries its id; one made by the supervisor on
                // its own is an automatic re-arm.
                if ev.reason == reason::AUTO_REARM || ev.request_id == 0 {
                    *auto += 1;
                }
            }
        });
        let hung = &mut self.hung;
        self.lifecycle.drain(|ev| {
            if ev.event == rig_bus::msg::lifecycle_event::HUNG {
                hung.push(ev.process);
            }
        });
    }
    fn pump_for(&mut self, d: Duration) {
        let end = now_ns() + d.as_nanos() as u64;
        while now_ns() < end {
            let _ = rig_bus::poll::wait_readable(&[self.truth.fd()], Duration::from_millis(5));
            self.truth.clear_events();
            self.pump();
        }
    }
    fn armed_and_flowing(&self) -> bool {
        self.last_act
            .is_some_and(|(t, a)| a.armed == 1 && now_ns().saturating_sub(t) < 50_000_000)
    }
    fn pid_of(&self, kind: ProcessKind) -> Option<u32> {
        self.pids.get(&(kind as u8)).map(|&(pid, _)| pid)
    }
    /// A heartbeat of `kind` newer than `since_ns` (from any pid).
    fn beat_since(&self, kind: ProcessKind, since_ns: u64) -> bool {
        self.pids
            .get(&(kind as u8))
            .is_some_and(|&(_, t)| t > since_ns)
    }
}

/// The chaos rig: the gymnast swinging (the swing-up commands torque all the time), armable
/// anywhere; the IWIP near upright.
fn chaos_rig(opts: &ChaosOptions) -> RigFile {
    let mut rig = opts.rig.clone().unwrap_or_else(RigFile::default_gymnast);
    rig.simulation.lock_step = false;
    rig.safety.auto_rearm = opts.auto_rearm;
    if rig.kind() == rig_model::RigKind::Gymnast {
        rig.simulation.initial_qd_rad_s = [1.0, 0.0];
        rig.simulation.hold_until_command = false;
        // Re-arming mid-swing must be possible, or the measurement would wait for the
        // pendulum to calm down: on the simulator the whole circle is the arm envelope.
        rig.safety.arm_passive_ranges_rad = vec![[-std::f64::consts::PI, std::f64::consts::PI]];
        rig.safety.arm_max_rate_rad_s = 1000.0;
        // Never caught into balance: a balanced gymnast needs so little torque that its duty
        // rounds to 0 %, and a fault at zero duty measures nothing.
        if let rig_model::config::ControllerConfig::Gymnast(c) = &mut rig.controller {
            c.switching.capture_rate_rad_s = 1e-9;
        }
    } else {
        // Faults are the subject, not the recovery from 0.16 rad: start near upright.
        rig.simulation.initial_q_rad = [0.02, 0.0];
        rig.simulation.hold_until_command = true;
    }
    rig
}

/// The bound on the torque-off time of a fault, in stream periods.
fn bound_periods(
    kind: FaultKind,
    process: ProcessKind,
    hang_periods: f64,
    silent_periods: f64,
) -> Option<f64> {
    let control_path = matches!(
        process,
        ProcessKind::Io
            | ProcessKind::Estimator
            | ProcessKind::Controller
            | ProcessKind::Supervisor
    );
    match kind {
        FaultKind::Kill if control_path => Some(3.0),
        FaultKind::Stop if control_path => Some(hang_periods + 2.0),
        FaultKind::Reset => Some(silent_periods + 3.0),
        _ => None,
    }
}

pub fn run(opts: &ChaosOptions) -> Result<ChaosReport, String> {
    let mut rig = chaos_rig(opts);
    let limit = rig.safety.torque_limit_nm;
    let period_s = rig.link.period_s();
    let hang_periods = f64::from(rig.timing.heartbeat_timeout_ms) * 1e-3 / period_s;
    let silent_periods = f64::from(rig.timing.io_watchdog_ms) * 1e-3 / period_s;
    let (_private, instance, bus) = crate::private_instance(
        &format!("chaos{}", std::process::id()),
        false,
        &mut rig,
        opts.log_dir.as_deref(),
        "rig-chaos",
    )?;
    let e = |e: rig_bus::BusError| e.to_string();
    let mut w = Watch {
        truth: bus.subscriber::<Truth>(256).map_err(e)?,
        heartbeats: bus.reader::<Heartbeat>(128).map_err(e)?,
        actuations: bus.reader::<Actuation>(16).map_err(e)?,
        safety: bus.reader::<SafetyEvent>(64).map_err(e)?,
        lifecycle: bus.reader::<Lifecycle>(64).map_err(e)?,
        disarms: 0,
        disarm_log: Vec::new(),
        auto_rearms: 0,
        arms: Vec::new(),
        hung: Vec::new(),
        seen: Vec::new(),
        pids: BTreeMap::new(),
        last_act: None,
    };
    // As `rig up` runs it: with the live view (on a port of its own), which chaos may fault.
    let (_, bridge) = crate::foxglove_client::bridge_args()?;
    let mut processes = ProcessKind::STACK.to_vec();
    processes.push(ProcessKind::Bridge);
    let stack = StackRun::start(
        instance.clone(),
        &rig,
        &processes,
        vec![(ProcessKind::Bridge, bridge)],
        opts.verbose,
    )?;
    // Time the host takes a CPU from everyone is time no process can act: it is measured (as
    // `rig bench` does) and taken off each torque-off time before it is held to its bound.
    let probe = crate::probe::Probe::start(true, crate::probe::PERIOD_NS);
    probe.record(true);
    let mut text = String::new();
    if !arm(&bus, &mut w, Duration::from_secs(20)) {
        return Err("could not arm the stack within 20 s".into());
    }
    let mut rng = Rng(opts.seed.max(1));
    let mut faults = Vec::new();
    let t_end = now_ns() + (opts.seconds * 1e9) as u64;
    let kinds: Vec<FaultKind> = opts
        .faults
        .iter()
        .copied()
        .filter(|k| matches!(k, FaultKind::Reset | FaultKind::Unplug) || !opts.targets.is_empty())
        .collect();
    // The fixed schedule: every (kind, process) pair in turn, round after round.
    let mut fixed: std::collections::VecDeque<(FaultKind, ProcessKind)> = match opts.rounds {
        Some(n) => {
            let round: Vec<_> = kinds
                .iter()
                .flat_map(|&k| match k {
                    FaultKind::Kill | FaultKind::Stop => {
                        opts.targets.iter().map(|&p| (k, p)).collect::<Vec<_>>()
                    }
                    FaultKind::Reset | FaultKind::Unplug => vec![(k, ProcessKind::Simplant)],
                })
                .collect();
            round
                .iter()
                .copied()
                .cycle()
                .take(round.len() * n)
                .collect()
        }
        None => Default::default(),
    };
    let mut windows = Vec::new();
    // The swinging gymnast is armable anywhere, so faults can come quickly; the IWIP must be
    // back near upright before the next one, or it reaches its stops (and stays disarmed).
    let calm_s = if rig.kind() == rig_model::RigKind::Gymnast {
        (0.3, 0.8)
    } else {
        (1.0, 2.5)
    };
    while now_ns() < t_end && !kinds.is_empty() {
        if opts.rounds.is_some() && fixed.is_empty() {
            break;
        }
        w.pump_for(Duration::from_secs_f64(rng.range(calm_s.0, calm_s.1)));
        let (kind, process) = match fixed.front() {
            Some(&pair) => pair,
            None => {
                let kind = rng.pick(&kinds);
                match kind {
                    FaultKind::Kill | FaultKind::Stop => (kind, rng.pick(&opts.targets)),
                    FaultKind::Reset | FaultKind::Unplug => (kind, ProcessKind::Simplant),
                }
            }
        };
        let Some(pid) = w.pid_of(process) else {
            let _ = writeln!(text, "no heartbeat from {} yet; skipping", process.name());
            continue;
        };
        fixed.pop_front();
        // Make the fault while the motor is driven, so the measurement means something (the
        // swing-up passes through zero duty often).
        let wait_end = now_ns() + 2_000_000_000;
        while now_ns() < wait_end && w.seen.last().is_none_or(|s| s.truth.duty == 0) {
            w.pump_for(Duration::from_millis(2));
        }
        let duty_at_fault = w.seen.last().map_or(0, |s| s.truth.duty);
        let first = w.seen.len();
        let (disarms_before, auto_before, hung_before) = (w.disarms, w.auto_rearms, w.hung.len());
        let t_fault = now_ns();
        let duration_s = match kind {
            FaultKind::Kill => {
                // SAFETY: kill(2) on a pid our launcher started.
                unsafe { libc::kill(pid as i32, libc::SIGKILL) };
                0.0
            }
            FaultKind::Stop => {
                let d = rng.range(0.05, 3.0);
                // SAFETY: as above.
                unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
                w.pump_for(Duration::from_secs_f64(d));
                // SIGCONT to a pid rig up already killed and reaped is harmless: a fresh pid
                // is not reused this quickly.
                unsafe { libc::kill(pid as i32, libc::SIGCONT) };
                d
            }
            FaultKind::Reset => {
                rig_bus::sim_control::request(&bus, sim_action::POWER_CYCLE, 0)?;
                0.0
            }
            FaultKind::Unplug => {
                let d = rng.range(0.1, 2.0);
                rig_bus::sim_control::request(&bus, sim_action::UNPLUG, (d * 1e3) as u32)?;
                d
            }
        };
        let t_resume = now_ns().max(t_fault + (duration_s * 1e9) as u64);
        // Watch until the process is back and the stack re-armed.
        let may_auto = opts.auto_rearm && kind == FaultKind::Kill;
        let mut back = None;
        let mut restarted_after = None;
        let give_up = t_resume + 15_000_000_000;
        let mut last_request = 0u64;
        while now_ns() < give_up {
            w.pump_for(Duration::from_millis(20));
            let alive = match kind {
                FaultKind::Kill => w.pid_of(process).is_some_and(|p| p != pid),
                _ => true,
            } && w.beat_since(process, t_resume);
            if !alive {
                continue;
            }
            restarted_after.get_or_insert((now_ns() - t_fault) as f64 / 1e9);
            if w.armed_and_flowing() {
                back = Some((now_ns() - t_fault) as f64 / 1e9);
                break;
            }
            // Give an allowed automatic re-arm half a second before asking.
            let ask = !may_auto || now_ns() > t_resume + 500_000_000;
            if ask && now_ns() > last_request + 300_000_000 {
                last_request = now_ns();
                let _ =
                    rig_launch::operator::request(&bus, operator::ARM, Duration::from_millis(300));
            }
        }
        let window = &w.seen[first..];
        let wall_based = process == ProcessKind::Simplant && kind != FaultKind::Reset;
        let rearmed_at = w.arms.iter().copied().find(|&t| t > t_fault);
        let torque_after_s = torque_after(
            &w.seen,
            first,
            t_fault,
            wall_based,
            rearmed_at.unwrap_or(u64::MAX),
        );
        let max_tau = window
            .iter()
            .map(|s| s.truth.tau_applied.abs())
            .fold(0.0, f64::max);
        let max_passive = window
            .iter()
            .map(|s| s.truth.theta.abs())
            .fold(0.0, f64::max);
        let auto = w.auto_rearms - auto_before;
        let outcome = FaultOutcome {
            kind,
            process,
            pid,
            duration_s,
            duty_at_fault,
            torque_after_s,
            torque_after_periods: torque_after_s.map(|t| t / period_s),
            bound_periods: bound_periods(kind, process, hang_periods, silent_periods),
            back_after_s: back,
            rearmed_without_request: auto > 0 && !may_auto,
            limit_broken: max_tau > limit + 1e-9,
            max_tau_nm: max_tau,
            max_passive_rad: max_passive,
            disarmed: w.disarms > disarms_before,
            disarm: w.disarm_log.iter().copied().find(|&(t, _)| t >= t_fault),
            disarm_host_stall_s: 0.0,
            reported_hung: w.hung[hung_before..].contains(&(process as u8)),
            restarted_after_s: restarted_after,
            host_stall_s: 0.0,
            period_s,
        };
        // The host's stalls are known once the probe stops; the window is the torque-on time
        // (a period more, for the last frame's bytes).
        let on_ns = ((torque_after_s.unwrap_or(0.0) + period_s) * 1e9) as u64;
        windows.push((t_fault, t_fault + on_ns));
        if opts.verbose {
            eprintln!("rig chaos: {}", describe(&outcome));
        }
        faults.push(outcome);
        // Keep memory bounded on long runs.
        if w.seen.len() > 200_000 {
            w.seen.clear();
            w.arms.clear();
        }
    }
    stack.stop();
    let host = probe.finish();
    if !host.realtime {
        let _ = writeln!(
            text,
            "note: the host probe ran without SCHED_FIFO (not root?): its stalls include other \
             processes' load, and so excuse more"
        );
    }
    for (f, &(t0, t1)) in faults.iter_mut().zip(&windows) {
        f.host_stall_s = host.stalled_within_ns(t0, t1) as f64 / 1e9;
        if let Some((t, _)) = f.disarm {
            f.disarm_host_stall_s =
                host.stalled_within_ns(t.saturating_sub(100_000_000), t) as f64 / 1e9;
        }
        let _ = writeln!(text, "{}", describe(f));
    }
    let unmade = fixed.len();
    if unmade > 0 {
        let _ = writeln!(
            text,
            "{unmade} of {} scheduled faults not made within {:.0} s",
            faults.len() + unmade,
            opts.seconds
        );
    }
    let text = summary(text, &faults);
    let passed = !faults.is_empty() && unmade == 0 && !faults.iter().any(FaultOutcome::failed);
    Ok(ChaosReport {
        faults,
        unmade,
        passed,
        text,
    })
}

fn ms(s: Option<f64>) -> String {
    s.map_or("never".to_string(), |s| format!("{:.0} ms", s * 1e3))
}

/// One line per fault.
fn describe(o: &FaultOutcome) -> String {
    let dur = match o.kind {
        FaultKind::Stop | FaultKind::Unplug => format!(" {:>4.2} s", o.duration_s),
        _ => "       ".to_string(),
    };
    let torque = match o.torque_after_s {
        // Not on the control path and nothing disarmed: the torque was meant to stay on.
        _ if o.bound_periods.is_none() && !o.disarmed && o.kind != FaultKind::Unplug => {
            "n/a: stayed armed (".to_string()
        }
        Some(t) => format!(
            "{:>7.1} ms ({:>5.1} periods",
            t * 1e3,
            o.torque_after_periods.unwrap_or(0.0)
        ),
        None => "  never at zero (".to_string(),
    };
    let bound = o
        .bound_periods
        .map_or(", no bound)".to_string(), |b| format!(", bound {b:.0})"));
    format!(
        "{:<6} {:<10} pid {:<7}{dur}  duty {:>3} % at fault  torque on after {torque}{bound}  \
         back after {:>8}  re-armed without request: {}  max |tau| {:.3} N·m{}{}{}{}{}{}",
        o.kind.name(),
        o.process.name(),
        o.pid,
        o.duty_at_fault,
        ms(o.back_after_s),
        if o.rearmed_without_request {
            "YES"
        } else {
            "no"
        },
        o.max_tau_nm,
        if o.reported_hung { "  (hung)" } else { "" },
        if o.disarmed { "  (disarmed)" } else { "" },
        if o.limit_broken { "  LIMIT BROKEN" } else { "" },
        match o.disarm {
            Some((_, r)) if o.disturbed_the_loop() =>
                format!("  DISARMED THE LOOP ({})", reason::name(r)),
            Some((_, r)) if o.bound_periods.is_none() && o.disarmed => format!(
                "  (disarmed: {}, the host stalled {:.1} ms before)",
                reason::name(r),
                o.disarm_host_stall_s * 1e3
            ),
            _ => String::new(),
        },
        if o.too_slow() { "  TOO SLOW" } else { "" },
        if o.excused_by_host() {
            format!("  (host stalled {:.1} ms)", o.host_stall_s * 1e3)
        } else {
            String::new()
        },
    )
}

/// The counts per kind and process, and the verdict.
fn summary(mut text: String, faults: &[FaultOutcome]) -> String {
    let mut counts: BTreeMap<(FaultKind, ProcessKind), usize> = BTreeMap::new();
    for f in faults {
        *counts.entry((f.kind, f.process)).or_default() += 1;
    }
    let _ = writeln!(text, "\nfaults by kind and process:");
    for kind in FaultKind::ALL {
        let row: Vec<String> = counts
            .iter()
            .filter(|((k, _), _)| *k == kind)
            .map(|((_, p), n)| format!("{} {n}", p.name()))
            .collect();
        if !row.is_empty() {
            let total: usize = counts
                .iter()
                .filter(|((k, _), _)| *k == kind)
                .map(|(_, n)| n)
                .sum();
            let _ = writeln!(text, "  {:<6} {total:>4}: {}", kind.name(), row.join(", "));
        }
    }
    let broken = faults.iter().filter(|f| f.limit_broken).count();
    let rearmed = faults.iter().filter(|f| f.rearmed_without_request).count();
    let slow = faults.iter().filter(|f| f.too_slow()).count();
    let excused = faults.iter().filter(|f| f.excused_by_host()).count();
    let not_back = faults.iter().filter(|f| f.back_after_s.is_none()).count();
    let disturbed = faults.iter().filter(|f| f.disturbed_the_loop()).count();
    let worst = |kind: FaultKind| {
        faults
            .iter()
            .filter(|f| f.kind == kind && f.bound_periods.is_some())
            .filter_map(|f| f.torque_after_periods)
            .fold(None, |m: Option<f64>, t| Some(m.map_or(t, |m| m.max(t))))
    };
    for kind in FaultKind::ALL {
        if let Some(p) = worst(kind) {
            let _ = writeln!(
                text,
                "  longest torque-on after a bounded {} fault: {p:.1} periods",
                kind.name()
            );
        }
    }
    let _ = writeln!(
        text,
        "{} faults: {broken} torque-limit violations, {rearmed} re-arms without a request, \
         {slow} torque-off times over their bound ({excused} more over it only by a measured \
         host stall), {not_back} not back within 15 s, {disturbed} disarms by a process off \
         the control path: {}",
        faults.len(),
        if faults.is_empty() {
            "FAILED (no fault made)"
        } else if broken + rearmed + slow + not_back + disturbed == 0 {
            "every fault handled"
        } else {
            "FAILED"
        }
    );
    text
}

fn arm(bus: &Bus, w: &mut Watch, timeout: Duration) -> bool {
    let end = now_ns() + timeout.as_nanos() as u64;
    while now_ns() < end {
        w.pump_for(Duration::from_millis(50));
        if rig_launch::operator::request(bus, operator::ARM, Duration::from_millis(300)).is_ok() {
            w.pump_for(Duration::from_millis(50));
            return true;
        }
    }
    false
}

/// Time from the fault until the board's duty was zero for good, s: zero from then on in
/// every sample received before `until_ns` (the stack's next arm, u64::MAX if none), in
/// simulated board time; or wall time when `wall` (the simulator itself was the fault: a new
/// one starts its clock again). None: not zero for good in the window (`seen[first..]`, the
/// samples received since the fault), or no sample from before the fault to start from.
///
/// The simulator's clock is CLOCK_MONOTONIC minus a fixed origin, so the fault's board time is
/// found from that origin, estimated as the smallest (receive time − simulated time) over the
/// recent samples: a sample received late (this process busy) would otherwise stretch the
/// figure by its delay.
fn torque_after(
    seen: &[Seen],
    first: usize,
    t_fault_ns: u64,
    wall: bool,
    until_ns: u64,
) -> Option<f64> {
    let first = first.min(seen.len());
    let before_arm = |s: &&Seen| s.wall_ns < until_ns;
    if wall {
        let at_fault = seen[..first].last()?.truth.duty;
        let t0 = t_fault_ns as f64 / 1e9;
        let after = seen[first..]
            .iter()
            .filter(|s| s.wall_ns > t_fault_ns)
            .take_while(before_arm)
            .map(|s| (s.wall_ns as f64 / 1e9, s.truth.duty));
        return zero_for_good(at_fault, after, t0);
    }
    // The samples of the current simulator run: back to where its clock restarted, or to 2000
    // samples before the fault (enough for the origin and the duty at the fault, however
    // long the window after it).
    let mut start = seen.len();
    while start > first.saturating_sub(2000)
        && (start == seen.len() || seen[start - 1].truth.t_sim_s <= seen[start].truth.t_sim_s)
    {
        start -= 1;
    }
    let run = &seen[start..];
    let offset_ns = run
        .iter()
        .map(|s| s.wall_ns as f64 - s.truth.t_sim_s * 1e9)
        .fold(f64::INFINITY, f64::min);
    if !offset_ns.is_finite() {
        return None;
    }
    let t0 = (t_fault_ns as f64 - offset_ns) / 1e9;
    let at_fault = run.iter().rev().find(|s| s.truth.t_sim_s <= t0)?.truth.duty;
    let after = run
        .iter()
        .filter(|s| s.truth.t_sim_s >= t0)
        .take_while(before_arm)
        .map(|s| (s.truth.t_sim_s, s.truth.duty));
    zero_for_good(at_fault, after, t0)
}

/// From the duty at the fault (time `t0`) and the (time, duty) samples after it: the time from
/// `t0` until the duty was zero and stayed zero to the last sample.
fn zero_for_good(at_fault: u8, after: impl Iterator<Item = (f64, u8)>, t0: f64) -> Option<f64> {
    let mut off = (at_fault == 0).then_some(t0);
    for (t, duty) in after {
        if duty != 0 {
            off = None;
        } else if off.is_none() {
            off = Some(t);
        }
    }
    off.map(|t| (t - t0).max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(wall_ms: u64, t_sim_s: f64, duty: u8) -> Seen {
        Seen {
            wall_ns: wall_ms * 1_000_000,
            truth: Truth {
                t_sim_s,
                duty,
                ..Default::default()
            },
        }
    }

    #[test]
    fn torque_after_counts_board_time_from_the_fault_to_zero_duty() {
        // Received 1 ms after their simulated time, one of them 6 ms late.
        let w = [
            seen(101, 0.100, 20),
            seen(105, 0.104, 20),
            seen(115, 0.108, 20),
            seen(115, 0.112, 0),
        ];
        // Fault at wall 106 ms = simulated 0.105 s; zero at 0.112: 7 ms, not stretched by the
        // late sample.
        let t = torque_after(&w, 2, 106_000_000, false, u64::MAX).unwrap();
        assert!((t - 0.007).abs() < 1e-9, "{t}");
        assert_eq!(torque_after(&w[..3], 2, 106_000_000, false, u64::MAX), None);
        let t = torque_after(&w, 2, 106_000_000, true, u64::MAX).unwrap();
        assert!((t - 0.009).abs() < 1e-9, "{t}");
    }

    #[test]
    fn torque_must_stay_off_until_the_next_arm() {
        let w = [
            seen(101, 0.100, 20),
            seen(105, 0.104, 20),
            seen(109, 0.108, 0),
            seen(113, 0.112, 7),
            seen(117, 0.116, 0),
            seen(121, 0.120, 30),
        ];
        // Zero at 0.108, driven again at 0.112: off for good only from 0.116.
        let t = torque_after(&w, 2, 106_000_000, false, 120_000_000).unwrap();
        assert!((t - 0.011).abs() < 1e-9, "{t}");
        // The duty after the arm (received at 121 ms) is the re-armed stack's.
        assert!(torque_after(&w, 2, 106_000_000, false, 121_000_000).is_some());
        assert_eq!(torque_after(&w, 2, 106_000_000, false, u64::MAX), None);
        // A long window after the fault (20 s at 1 kHz) still finds the duty at the fault.
        let long: Vec<Seen> = (0..20_000u64)
            .map(|i| seen(100 + i, 0.099 + i as f64 * 1e-3, u8::from(i < 10)))
            .collect();
        let t = torque_after(&long, 8, 106_000_000, false, u64::MAX).unwrap();
        assert!((t - 0.004).abs() < 1e-9, "{t}");
        // Nothing from before the fault: nothing to judge by.
        assert_eq!(torque_after(&w[2..], 0, 106_000_000, true, u64::MAX), None);
        assert_eq!(torque_after(&[], 0, 106_000_000, false, u64::MAX), None);
    }

    #[test]
    fn bounds_follow_the_issue() {
        let b = |k, p| bound_periods(k, p, 25.0, 5.0);
        assert_eq!(b(FaultKind::Kill, ProcessKind::Io), Some(3.0));
        assert_eq!(b(FaultKind::Stop, ProcessKind::Supervisor), Some(27.0));
        assert_eq!(b(FaultKind::Kill, ProcessKind::Logger), None);
        assert_eq!(b(FaultKind::Unplug, ProcessKind::Simplant), None);
        assert_eq!(b(FaultKind::Reset, ProcessKind::Simplant), Some(8.0));
    }
}
