//! `rig chaos --keep-balance` (docs/STANDBY.md): the simulated rig balancing under hot standby,
//! armed, while one process at a time is SIGKILLed or SIGSTOPped (0.05–3 s). Per fault, one
//! line: the frames the board got no fresh command for, the largest |θ − π| (gymnast) or |q1|
//! (IWIP) in the second after the fault, and whether the other instance took over. The run
//! fails if the pendulum fell (gymnast more than 10° from upright, IWIP at its stops), a torque
//! above the limit reached the board, or the stack disarmed.
//!
//! Frames without a fresh command, over the second after the fault, are those the simulated
//! board streamed and got no duty command (`$F`) for: its frames less the duty commands it
//! executed meanwhile (its truth's `duty_commands`; a lost or stalled rig-io), plus those answered with duty 0
//! for want of one: supervisor answers of reason `no command` (from a warm supervisor) and
//! rig-io's watchdog zero-duty frames (its status counter).
//!
//! A host probe ([`crate::probe`]) runs beside the stack: each fault's line says how long the
//! host held a CPU in its window, and a disarm says how long in the 100 ms before it. This
//! VM stalls a vCPU for up to 10 ms now and then (cyclictest sees the same), which alone
//! makes a measurement older than the supervisors' 3-period limit. A fault that failed does
//! not end the run: the stack is disarmed, the plant put back up (`rig sim reset`, held as at
//! the start) and re-armed, and the faults go on, so that a run of `--seconds` gives its
//! count of faults and of failures. The run still fails if any fault did.

use crate::chaos::Rng;
use core::fmt::Write as _;
use core::time::Duration;
use rig_bus::msg::{
    arm_state, operator, output_flags, reason, Actuation, Command, Heartbeat, IoStatus,
    ProcessKind, SafetyEvent, State, Truth,
};
use rig_bus::{now_ns, Bus, Sub};
use rig_launch::stack::StackRun;
use rig_model::{RigFile, RigKind};
use std::collections::BTreeMap;

/// The largest |θ − π| of a gymnast that still counts as up, rad.
const GYMNAST_UP_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;
/// Watched after each fault, ns.
const AFTER_NS: u64 = 1_000_000_000;

/// What one fault did.
#[derive(Debug, Clone)]
pub struct KeepOutcome {
    pub kind: &'static str,
    pub process: ProcessKind,
    pub replica: u8,
    pub duration_s: f64,
    /// Frames without a fresh command at the board in the second after the fault.
    pub frames_without_command: u64,
    /// Largest |θ − π| (gymnast) or |q1| (IWIP) in that second, rad.
    pub worst_rad: f64,
    /// The faulted instance was the one whose outputs the stack used, and the other took over.
    pub takeover: bool,
    pub fell: bool,
    pub limit_broken: bool,
    /// The fault's window, CLOCK_MONOTONIC ns.
    pub t_fault_ns: u64,
    pub t_end_ns: u64,
    /// The first disarm in the window, if any (the stack disarmed).
    pub disarm_ns: Option<u64>,
    /// The most one CPU was stalled in the window, and in the 100 ms before the disarm, ms
    /// (the host probe's, known at the end of the run).
    pub host_stall_ms: f64,
    pub disarm_host_stall_ms: f64,
}

impl KeepOutcome {
    pub fn failed(&self) -> bool {
        self.fell || self.limit_broken || self.disarmed()
    }

    pub fn disarmed(&self) -> bool {
        self.disarm_ns.is_some()
    }
}

/// The report of a run.
pub struct KeepReport {
    pub faults: Vec<KeepOutcome>,
    pub passed: bool,
    pub text: String,
}

/// The rig as `--keep-balance` runs it: near upright and held there until the first command
/// (as `rig scenario gymnast-balance` / `iwip-recover` start), with standby.
pub fn keep_balance_rig(rig: Option<RigFile>) -> RigFile {
    let mut rig = rig.unwrap_or_else(RigFile::default_gymnast);
    rig.simulation.lock_step = false;
    rig.simulation.hold_until_command = true;
    rig.simulation.initial_qd_rad_s = [0.0, 0.0];
    rig.simulation.initial_q_rad = match rig.kind() {
        RigKind::Gymnast => [183.6f64.to_radians(), (-9.0f64).to_radians()],
        RigKind::Iwip => [0.02, 0.0],
    };
    rig.safety.auto_rearm = false;
    rig.standby.enabled = true;
    rig.standby.io = true;
    rig
}

/// Per frame (by seq), which instance's warm output came first, per process kind.
#[derive(Default)]
struct Firsts {
    last_seq: u64,
    /// (seq, replica), newest last, bounded.
    recent: std::collections::VecDeque<(u64, u8)>,
}

impl Firsts {
    fn offer(&mut self, seq: u64, flags: u8, replica: u8) {
        if flags & output_flags::WARMING != 0 || seq <= self.last_seq {
            return;
        }
        self.last_seq = seq;
        self.recent.push_back((seq, replica));
        if self.recent.len() > 4096 {
            self.recent.pop_front();
        }
    }
    /// The instance that came first most often in frames `from..to`.
    fn main_in(&self, from: u64, to: u64) -> Option<u8> {
        let mut n = [0u32; 2];
        for &(s, r) in &self.recent {
            if s >= from && s < to {
                n[usize::from(r.min(1))] += 1;
            }
        }
        (n[0] + n[1] > 0).then_some(u8::from(n[1] > n[0]))
    }
}

struct Watch {
    truth: Sub<Truth>,
    beats: Sub<Heartbeat>,
    acts: Sub<Actuation>,
    states: Sub<State>,
    commands: Sub<Command>,
    io: Sub<IoStatus>,
    safety: Sub<SafetyEvent>,
    /// (receive time, truth).
    seen: Vec<(u64, Truth)>,
    /// (receive time, warm actuation of reason "no command").
    no_command: Vec<u64>,
    pids: BTreeMap<(u8, u8), u32>,
    firsts: BTreeMap<u8, Firsts>,
    /// rig-io's watchdog zero-duty frames in all (its counter starts again in a new rig-io).
    watchdog_zero: u64,
    last_watchdog_zero: u64,
    /// The rig-io instance that has the port (its heartbeat is not the standby's).
    active_io: Option<u8>,
    newest_seq: u64,
    disarms: Vec<u64>,
    armed: bool,
}

impl Watch {
    fn pump(&mut self) {
        let now = now_ns();
        let seen = &mut self.seen;
        self.truth.drain(|t| seen.push((now, *t)));
        let (pids, active_io) = (&mut self.pids, &mut self.active_io);
        self.beats.drain(|h| {
            pids.insert((h.process, h.replica), h.pid);
            if h.process == ProcessKind::Io as u8 && h.state != rig_bus::msg::io_state::STANDBY {
                *active_io = Some(h.replica);
            }
        });
        let firsts = &mut self.firsts;
        let (no_command, newest) = (&mut self.no_command, &mut self.newest_seq);
        self.acts.drain(|a| {
            firsts
                .entry(ProcessKind::Supervisor as u8)
                .or_default()
                .offer(a.stamp.seq, a.flags, a.replica);
            if a.flags & output_flags::WARMING == 0 && a.reason == reason::NO_COMMAND {
                no_command.push(now);
            }
            *newest = (*newest).max(a.stamp.seq);
        });
        self.states.drain(|s| {
            firsts
                .entry(ProcessKind::Estimator as u8)
                .or_default()
                .offer(s.stamp.seq, s.flags, s.replica)
        });
        self.commands.drain(|c| {
            firsts
                .entry(ProcessKind::Controller as u8)
                .or_default()
                .offer(c.stamp.seq, c.flags, c.replica)
        });
        let (zero, last) = (&mut self.watchdog_zero, &mut self.last_watchdog_zero);
        self.io.drain(|s| {
            // Only the rig-io with the port publishes its status; a smaller count is a new one.
            *zero += s
                .watchdog_zero
                .checked_sub(*last)
                .unwrap_or(s.watchdog_zero);
            *last = s.watchdog_zero;
        });
        let (disarms, armed) = (&mut self.disarms, &mut self.armed);
        self.safety.drain(|ev| {
            if ev.from != ev.to && ev.refused == 0 {
                if ev.from == arm_state::ARMED {
                    disarms.push(now);
                }
                *armed = ev.to == arm_state::ARMED;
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
}

/// Runs it for `seconds` of faults on `rig` (see [`keep_balance_rig`]), faulting `targets`
/// (instances chosen at random) with kills and stops from `seed`.
pub fn run(
    rig: RigFile,
    targets: &[ProcessKind],
    seconds: f64,
    seed: u64,
    verbose: bool,
) -> Result<KeepReport, String> {
    let mut rig = rig;
    let iwip = rig.kind() == RigKind::Iwip;
    let trip = rig.safety.stop_trip_rad();
    let step = rig.motor.torque_per_duty_percent();
    let limit = rig.safety.torque_limit_nm;
    let (_private, instance, bus) = crate::private_instance(
        &format!("keep{}", std::process::id()),
        false,
        &mut rig,
        None,
        "rig-chaos-keep",
    )?;
    let e = |e: rig_bus::BusError| e.to_string();
    let mut w = Watch {
        truth: bus.subscriber::<Truth>(256).map_err(e)?,
        beats: bus.reader::<Heartbeat>(128).map_err(e)?,
        acts: bus.reader::<Actuation>(256).map_err(e)?,
        states: bus.reader::<State>(256).map_err(e)?,
        commands: bus.reader::<Command>(256).map_err(e)?,
        io: bus.reader::<IoStatus>(16).map_err(e)?,
        safety: bus.reader::<SafetyEvent>(64).map_err(e)?,
        seen: Vec::new(),
        no_command: Vec::new(),
        pids: BTreeMap::new(),
        firsts: BTreeMap::new(),
        watchdog_zero: 0,
        last_watchdog_zero: 0,
        active_io: None,
        newest_seq: 0,
        disarms: Vec::new(),
        armed: false,
    };
    let probe = crate::probe::Probe::start(true, crate::probe::PERIOD_NS);
    probe.record(true);
    let stack = StackRun::start(instance.clone(), &rig, &ProcessKind::STACK, vec![], verbose)?;
    let mut text = String::new();
    let armed_at = {
        let end = now_ns() + 30_000_000_000;
        loop {
            w.pump_for(Duration::from_millis(100));
            let both = [
                ProcessKind::Estimator,
                ProcessKind::Controller,
                ProcessKind::Supervisor,
            ]
            .iter()
            .all(|k| w.pids.contains_key(&(*k as u8, 1)));
            if both
                && rig_launch::operator::request(&bus, operator::ARM, Duration::from_millis(300))
                    .is_ok()
            {
                break now_ns();
            }
            if now_ns() > end {
                return Err("could not arm the standby stack within 30 s".into());
            }
        }
    };
    // Settle into balance before the first fault.
    w.pump_for(Duration::from_millis(1500));
    // Disarms from here on belong to the next fault's outcome.
    let mut since = armed_at;
    let mut rng = Rng(seed.max(1));
    let mut faults = Vec::new();
    let t_end = now_ns() + (seconds * 1e9) as u64;
    while now_ns() < t_end {
        w.pump_for(Duration::from_secs_f64(rng.range(0.3, 0.8)));
        let process = rng.pick(targets);
        let has_pair = rig_launch::up::has_standby(process);
        let replica = if has_pair {
            u8::from(rng.next() < 0.5)
        } else {
            0
        };
        let Some(&pid) = w.pids.get(&(process as u8, replica)) else {
            continue;
        };
        let stop = rng.next() < 0.5;
        let (seq0, zero0, first) = (w.newest_seq, w.watchdog_zero, w.seen.len());
        let main_before = if process == ProcessKind::Io {
            w.active_io
        } else {
            w.firsts
                .get(&(process as u8))
                .and_then(|f| f.main_in(seq0.saturating_sub(50), seq0 + 1))
        };
        let t_fault = now_ns();
        let duration_s = if stop {
            let d = rng.range(0.05, 3.0);
            // SAFETY: kill(2) on a pid our launcher started.
            unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
            w.pump_for(Duration::from_secs_f64(d.min(1.0)));
            if d > 1.0 {
                w.pump_for(Duration::from_secs_f64(d - 1.0));
            }
            // A pid rig up killed as hung meanwhile is not reused this quickly.
            unsafe { libc::kill(pid as i32, libc::SIGCONT) };
            d
        } else {
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            0.0
        };
        let t_watch = t_fault + AFTER_NS.max((duration_s * 1e9) as u64);
        while now_ns() < t_watch + 50_000_000 {
            w.pump_for(Duration::from_millis(20));
        }
        let seq1 = w.newest_seq;
        let window = &w.seen[first..];
        let in_second = window
            .iter()
            .filter(|(t, _)| *t >= t_fault && *t <= t_fault + AFTER_NS)
            .map(|(_, t)| t);
        // How far from upright: |q1| (IWIP), |θ − π| (gymnast), rad.
        let off = |t: &Truth| {
            if iwip {
                t.theta.abs()
            } else {
                (t.theta - std::f64::consts::PI).abs()
            }
        };
        let worst = in_second.map(off).fold(0.0f64, f64::max);
        let worst_all = window.iter().map(|(_, t)| off(t)).fold(0.0f64, f64::max);
        let max_duty_nm = window
            .iter()
            .map(|(_, t)| f64::from(t.duty) * step)
            .fold(0.0f64, f64::max);
        let no_command = w
            .no_command
            .iter()
            .filter(|&&t| t >= t_fault && t <= t_watch)
            .count() as u64;
        let main_after = if process == ProcessKind::Io {
            w.active_io
        } else {
            w.firsts
                .get(&(process as u8))
                .and_then(|f| f.main_in(seq0 + 1, seq1 + 1))
        };
        // Board frames that got no `$F`: the frames less the duty commands executed meanwhile
        // (a late command still counts; the newest two frames, whose answers may be on the
        // way, left out).
        let in_watch: Vec<&Truth> = window
            .iter()
            .filter(|(t, tr)| *t >= t_fault && *t <= t_watch && tr.stopped == 0)
            .map(|(_, t)| t)
            .collect();
        let n = in_watch.len().saturating_sub(2);
        let unanswered = if n < 2 {
            0
        } else {
            let commands = in_watch[n - 1]
                .duty_commands
                .wrapping_sub(in_watch[0].duty_commands);
            ((n - 1) as u64).saturating_sub(u64::from(commands))
        };
        let fell = if iwip {
            trip.is_some_and(|trip| worst_all >= trip)
        } else {
            worst_all > GYMNAST_UP_RAD
        };
        let outcome = KeepOutcome {
            kind: if stop { "stop" } else { "kill" },
            process,
            replica,
            duration_s,
            frames_without_command: unanswered + no_command + w.watchdog_zero.saturating_sub(zero0),
            worst_rad: worst,
            takeover: has_pair && main_before == Some(replica) && main_after == Some(1 - replica),
            fell,
            limit_broken: max_duty_nm > limit + step,
            t_fault_ns: t_fault,
            t_end_ns: now_ns(),
            disarm_ns: w.disarms.iter().copied().find(|&t| t >= since),
            host_stall_ms: 0.0,
            disarm_host_stall_ms: 0.0,
        };
        if verbose {
            eprintln!("rig chaos: {}", describe(&outcome, iwip));
        }
        let failed = outcome.failed();
        faults.push(outcome);
        if failed {
            if let Err(why) = recover(&bus, &mut w, targets) {
                let _ = writeln!(text, "stopping: {why}");
                break;
            }
        }
        since = now_ns();
        // The next fault once the lost instance is back (restarted or resumed): at most 5 s.
        let back_by = now_ns() + 5_000_000_000;
        while now_ns() < back_by && !w.pids.contains_key(&(process as u8, replica)) {
            w.pump_for(Duration::from_millis(50));
        }
        if w.seen.len() > 200_000 {
            w.seen.drain(..100_000);
        }
    }
    stack.stop();
    let host = probe.finish();
    for f in &mut faults {
        f.host_stall_ms = host.stalled_within_ns(f.t_fault_ns, f.t_end_ns) as f64 / 1e6;
        if let Some(d) = f.disarm_ns {
            f.disarm_host_stall_ms =
                host.stalled_within_ns(d.saturating_sub(100_000_000), d) as f64 / 1e6;
        }
        let _ = writeln!(text, "{}", describe(f, iwip));
    }
    if !host.realtime {
        let _ = writeln!(
            text,
            "note: the host probe ran without SCHED_FIFO (not root?): its stalls include other \
             processes' time"
        );
    }
    let n = faults.len();
    let failed = faults.iter().filter(|f| f.failed()).count();
    let worst = faults.iter().map(|f| f.worst_rad).fold(0.0f64, f64::max);
    let takeovers = faults.iter().filter(|f| f.takeover).count();
    let frames: u64 = faults.iter().map(|f| f.frames_without_command).sum();
    let passed = n > 0 && failed == 0;
    // After a host stall: a stall of a period or more in the 100 ms before the disarm.
    let period_ms = f64::from(rig.link.stream_period_us) / 1000.0;
    let after_stall = faults
        .iter()
        .filter(|f| f.failed() && f.disarm_host_stall_ms >= period_ms)
        .count();
    // The bound: no frame without a fresh command for a fault of the estimator, the
    // controller or the supervisor, at most 2 for rig-io.
    let over_bound = faults
        .iter()
        .filter(|f| f.frames_without_command > if f.process == ProcessKind::Io { 2 } else { 0 })
        .count();
    let mut per_kind = String::new();
    for kind in targets
        .iter()
        .copied()
        .collect::<std::collections::BTreeSet<_>>()
    {
        let of: Vec<u64> = faults
            .iter()
            .filter(|f| f.process == kind)
            .map(|f| f.frames_without_command)
            .collect();
        if let Some(max) = of.iter().max() {
            let zero = of.iter().filter(|&&x| x == 0).count();
            let _ = write!(
                per_kind,
                "{}{}: {} faults, {zero} with none, at most {max}",
                if per_kind.is_empty() { "" } else { "; " },
                kind.binary(),
                of.len()
            );
        }
    }
    let _ = writeln!(text, "frames without a fresh command per fault: {per_kind}");
    let _ = writeln!(
        text,
        "{n} faults, {takeovers} takeovers, {frames} frames without a fresh command in all, \
         {over_bound} over the bound (0; rig-io 2), worst {} {:.2}°, {failed} failed ({after_stall} \
         right after a host stall of a period or more), host stalls: {} of 4 ms or more, \
         longest {:.1} ms: {}",
        if iwip { "|q1|" } else { "|theta - pi|" },
        worst.to_degrees(),
        host.count_at_least(4_000_000),
        host.stalls.iter().map(|s| s.late_ns).max().unwrap_or(0) as f64 / 1e6,
        if passed { "PASSED" } else { "FAILED" }
    );
    Ok(KeepReport {
        faults,
        passed,
        text,
    })
}

/// After a failed fault: disarmed, the plant put back up (held, as at the start) and armed
/// again once every instance is back, so the run goes on.
fn recover(bus: &Bus, w: &mut Watch, targets: &[ProcessKind]) -> Result<(), String> {
    let request = |what: u8| rig_launch::operator::request(bus, what, Duration::from_millis(300));
    let end = now_ns() + 10_000_000_000;
    let back = |w: &Watch| {
        targets.iter().all(|&k| {
            let pair = rig_launch::up::has_standby(k);
            (0..=u8::from(pair)).all(|r| w.pids.contains_key(&(k as u8, r)))
        })
    };
    while !back(w) || (w.armed && request(operator::DISARM).is_err()) {
        if now_ns() > end {
            return Err("the stack did not come back within 10 s of a failed fault".into());
        }
        w.pump_for(Duration::from_millis(100));
    }
    rig_bus::sim_control::request(bus, rig_bus::msg::sim_action::RESET, 0)
        .map_err(|e| format!("cannot reset the simulated plant: {e}"))?;
    // The estimators settle on the held plant before the arm lets it go.
    w.pump_for(Duration::from_millis(500));
    while request(operator::ARM).is_err() {
        if now_ns() > end {
            return Err("could not arm again within 10 s of a failed fault".into());
        }
        w.pump_for(Duration::from_millis(200));
    }
    w.pump_for(Duration::from_millis(1500));
    Ok(())
}

fn describe(o: &KeepOutcome, iwip: bool) -> String {
    let name = rig_bus::process::node_name(o.process, o.replica);
    let what = match o.kind {
        "stop" => format!("stop {:>4.2} s", o.duration_s),
        _ => "kill       ".to_string(),
    };
    format!(
        "{what} {name:<18} frames without a fresh command {:>3}, worst {} in 1 s {:>6.2}°, \
         takeover {}{}{}{}{}",
        o.frames_without_command,
        if iwip { "|q1|" } else { "|theta - pi|" },
        o.worst_rad.to_degrees(),
        if o.takeover { "yes" } else { "no" },
        if o.fell { ", FELL" } else { "" },
        if o.limit_broken {
            ", TORQUE LIMIT BROKEN"
        } else {
            ""
        },
        match o.disarm_ns {
            Some(d) => format!(
                ", DISARMED {:.0} ms after it (host stalled {:.1} ms in the 100 ms before)",
                d.saturating_sub(o.t_fault_ns) as f64 / 1e6,
                o.disarm_host_stall_ms
            ),
            _ => String::new(),
        },
        if o.host_stall_ms >= 2.0 {
            format!(", host stalled {:.1} ms", o.host_stall_ms)
        } else {
            String::new()
        },
    )
}
