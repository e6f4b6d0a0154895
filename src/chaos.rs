//! `rig chaos`: SIGKILLs processes of a running stack at random moments, lets the launcher
//! restart them, and measures from the simulated board's point of view (`rig/truth`) how long
//! torque stayed on after each kill, how long until the stack was back (process alive again,
//! re-armed, actuations flowing), and whether any limit was broken.

use crate::stack::StackRun;
use rig_bus::msg::{arm_state, operator, Actuation, Heartbeat, ProcessKind, SafetyEvent, Truth};
use rig_bus::{now_ns, Bus, Sub};
use rig_model::RigFile;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Duration;

#[derive(Debug, Clone)]
pub struct ChaosOptions {
    pub seconds: f64,
    pub kill: Vec<ProcessKind>,
    pub seed: u64,
    pub rig: Option<RigFile>,
    /// Let the supervisor re-arm by itself after a restart (otherwise chaos re-arms).
    pub auto_rearm: bool,
    pub verbose: bool,
}

/// What one kill did.
#[derive(Debug, Clone)]
pub struct KillOutcome {
    pub process: ProcessKind,
    pub pid: u32,
    /// Time the board still applied non-zero duty after the kill, s (simulated board time).
    pub torque_after_s: f64,
    /// The same in stream periods.
    pub torque_after_periods: f64,
    /// Wall time until the process was back, re-armed, with actuations flowing, s (None: never).
    pub back_after_s: Option<f64>,
    /// |τ| above the limit seen at the board during this kill's window.
    pub limit_broken: bool,
    /// Max |τ| at the board in this window, N·m.
    pub max_tau_nm: f64,
    /// Max |passive angle| seen, rad (IWIP: stops at 0.2).
    pub max_passive_rad: f64,
    /// The supervisor disarmed during this kill's window.
    pub disarmed: bool,
    /// Duty the board applied when the kill happened, percent.
    pub duty_at_kill: u8,
    /// Wall time until the killed process's successor sent its first heartbeat, s.
    pub restarted_after_s: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct ChaosReport {
    pub kills: Vec<KillOutcome>,
    pub passed: bool,
    pub text: String,
}

/// Seeded xorshift: repeatable kill schedules.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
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
    disarms: u64,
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
        let disarms = &mut self.disarms;
        self.safety.drain(|ev| {
            if ev.from == arm_state::ARMED && ev.to != arm_state::ARMED {
                *disarms += 1;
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
}

pub fn run(opts: &ChaosOptions) -> Result<ChaosReport, String> {
    let mut rig = opts.rig.clone().unwrap_or_else(RigFile::default_gymnast);
    rig.simulation.lock_step = false;
    rig.safety.auto_rearm = opts.auto_rearm;
    if rig.kind() == rig_model::RigKind::Gymnast {
        // A swinging gymnast keeps the swing-up commanding torque all the time.
        rig.simulation.initial_qd_rad_s = [1.0, 0.0];
        rig.simulation.hold_until_command = false;
        // Re-arming mid-swing must be possible, or the measurement would wait for the
        // pendulum to calm down: on the simulator the whole circle is the arm envelope.
        rig.safety.arm_passive_ranges_rad = vec![[-std::f64::consts::PI, std::f64::consts::PI]];
        rig.safety.arm_max_rate_rad_s = 1000.0;
    } else {
        // Faults are the subject, not the recovery from 0.16 rad: start near upright.
        rig.simulation.initial_q_rad = [0.02, 0.0];
        rig.simulation.hold_until_command = true;
    }
    let limit = rig.safety.torque_limit_nm;
    let period_s = rig.link.period_s();
    let private =
        crate::clean::PrivateInstance::new(&format!("chaos{}", std::process::id()), false)?;
    let instance = private.instance.clone();
    rig.logging.directory = instance.runtime_dir().join("logs");
    let bus = Bus::open(&instance, "rig-chaos").map_err(|e| e.to_string())?;
    let e = |e: rig_bus::BusError| e.to_string();
    let mut w = Watch {
        truth: bus.subscriber::<Truth>(256).map_err(e)?,
        heartbeats: bus.subscriber::<Heartbeat>(128).map_err(e)?,
        actuations: bus.subscriber::<Actuation>(16).map_err(e)?,
        safety: bus.subscriber::<SafetyEvent>(64).map_err(e)?,
        disarms: 0,
        seen: Vec::new(),
        pids: BTreeMap::new(),
        last_act: None,
    };
    let stack = StackRun::start(instance.clone(), &rig, &[], vec![], opts.verbose)?;
    let mut text = String::new();
    if !arm(&bus, &mut w, Duration::from_secs(20)) {
        return Err("could not arm the stack within 20 s".into());
    }
    let mut rng = Rng(opts.seed.max(1));
    let mut kills = Vec::new();
    let t_end = now_ns() + (opts.seconds * 1e9) as u64;
    while now_ns() < t_end && !opts.kill.is_empty() {
        w.pump_for(Duration::from_secs_f64(1.0 + 1.5 * rng.next()));
        let target = opts.kill[(rng.next() * opts.kill.len() as f64) as usize % opts.kill.len()];
        let Some(&(pid, _)) = w.pids.get(&(target as u8)) else {
            let _ = writeln!(text, "no heartbeat from {} yet; skipping", target.name());
            continue;
        };
        // Kill while the motor is driven, so the measurement means something (the swing-up
        // passes through zero duty often).
        let wait_end = now_ns() + 2_000_000_000;
        while now_ns() < wait_end && w.seen.last().is_none_or(|s| s.truth.duty == 0) {
            w.pump_for(Duration::from_millis(2));
        }
        let duty_at_kill = w.seen.last().map_or(0, |s| s.truth.duty);
        let first = w.seen.len();
        let disarms_before = w.disarms;
        let t_kill = now_ns();
        // SAFETY: kill(2) on a pid our launcher started.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        // Watch until the process is back with a new pid and the stack re-armed.
        let mut back = None;
        let mut restarted_after = None;
        let give_up = t_kill + 10_000_000_000;
        while now_ns() < give_up {
            w.pump_for(Duration::from_millis(20));
            let restarted = w
                .pids
                .get(&(target as u8))
                .is_some_and(|(p, t)| *p != pid && now_ns().saturating_sub(*t) < 300_000_000);
            if restarted {
                restarted_after.get_or_insert((now_ns() - t_kill) as f64 / 1e9);
                if !w.armed_and_flowing() && !opts.auto_rearm {
                    let _ =
                        crate::operator::request(&bus, operator::ARM, Duration::from_millis(300));
                }
                w.pump_for(Duration::from_millis(20));
                if w.armed_and_flowing() {
                    back = Some((now_ns() - t_kill) as f64 / 1e9);
                    break;
                }
            }
        }
        let window = &w.seen[first..];
        let torque_after_s = torque_after(window, t_kill);
        let max_tau = window
            .iter()
            .map(|s| s.truth.tau_applied.abs())
            .fold(0.0, f64::max);
        let max_passive = window
            .iter()
            .map(|s| s.truth.theta.abs())
            .fold(0.0, f64::max);
        let outcome = KillOutcome {
            process: target,
            pid,
            torque_after_s,
            torque_after_periods: torque_after_s / period_s,
            back_after_s: back,
            limit_broken: max_tau > limit + 1e-9,
            max_tau_nm: max_tau,
            max_passive_rad: max_passive,
            disarmed: w.disarms > disarms_before,
            duty_at_kill,
            restarted_after_s: restarted_after,
        };
        let _ = writeln!(
            text,
            "kill {:<10} pid {:<7} duty {:>3} % at kill, torque on after kill {:>7.1} ms ({:>4.1} periods)  restarted after {:>8}  back after {:>8}  max |tau| {:.3} N·m  max |passive| {:.3} rad{}{}",
            target.name(),
            pid,
            duty_at_kill,
            torque_after_s * 1e3,
            outcome.torque_after_periods,
            restarted_after.map_or("never".to_string(), |b| format!("{:.0} ms", b * 1e3)),
            back.map_or("never".to_string(), |b| format!("{:.0} ms", b * 1e3)),
            max_tau,
            max_passive,
            if outcome.disarmed { "  (disarmed)" } else { "" },
            if outcome.limit_broken { "  LIMIT BROKEN" } else { "" }
        );
        kills.push(outcome);
        // Keep memory bounded on long runs.
        if w.seen.len() > 200_000 {
            w.seen.clear();
        }
    }
    stack.stop();
    let broken = kills.iter().any(|k| k.limit_broken);
    let not_back = kills.iter().any(|k| k.back_after_s.is_none());
    let slow_zero = kills.iter().any(|k| {
        matches!(
            k.process,
            ProcessKind::Controller | ProcessKind::Estimator | ProcessKind::Supervisor
        ) && k.torque_after_periods > 3.0
    });
    let passed = !broken && !not_back && !slow_zero && !kills.is_empty();
    let _ = writeln!(
        text,
        "{} kills: {}{}{}{}",
        kills.len(),
        if broken {
            "a torque limit was broken; "
        } else {
            ""
        },
        if not_back {
            "the stack did not come back after every kill; "
        } else {
            ""
        },
        if slow_zero {
            "torque stayed on longer than 3 periods after a kill; "
        } else {
            ""
        },
        if passed {
            "every kill handled"
        } else {
            "FAILED"
        }
    );
    Ok(ChaosReport {
        kills,
        passed,
        text,
    })
}

fn arm(bus: &Bus, w: &mut Watch, timeout: Duration) -> bool {
    let end = now_ns() + timeout.as_nanos() as u64;
    while now_ns() < end {
        w.pump_for(Duration::from_millis(50));
        if crate::operator::request(bus, operator::ARM, Duration::from_millis(300)).is_ok() {
            w.pump_for(Duration::from_millis(50));
            return true;
        }
    }
    false
}

/// Board time from the kill until the duty was zero, s. Uses the truth sample received at or
/// before the kill as the reference and the first later sample with duty 0.
fn torque_after(window: &[Seen], t_kill_ns: u64) -> f64 {
    let Some(at_kill) = window
        .iter()
        .rev()
        .find(|s| s.wall_ns <= t_kill_ns)
        .or(window.first())
    else {
        return 0.0;
    };
    // Board time at the kill, interpolated from the sample's receive time.
    let t0 = at_kill.truth.t_sim_s + (t_kill_ns.saturating_sub(at_kill.wall_ns)) as f64 / 1e9;
    match window
        .iter()
        .find(|s| s.truth.t_sim_s >= at_kill.truth.t_sim_s && s.truth.duty == 0)
    {
        Some(s) => (s.truth.t_sim_s - t0).max(0.0),
        None => window
            .last()
            .map_or(0.0, |s| (s.truth.t_sim_s - t0).max(0.0)),
    }
}
