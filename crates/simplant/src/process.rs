//! The `rig-simplant` process (default mode): the simulated board on a pty, the plant behind
//! it, and the bus side — `rig/truth` once per stream period, heartbeats, and latency
//! histograms (`simplant.tick`: how late each real-time period was processed; in lock-step
//! `simplant.answer`: the PC's wall-clock answer time per frame).
//!
//! Everything runs on one thread: the board loop serves the pty in slices of at most 100 ms
//! (`run_until`), and between slices the process sends its heartbeat and latency snapshots and
//! checks for SIGTERM/SIGINT (which also interrupt the loop's `ppoll`). On exit the pty and its
//! symlink are removed and the truth CSV is flushed.
//!
//! ## Board faults on request (`rig/sim/control`, [`crate::control`])
//!
//! In real time the simulated board acts out two faults of a real one, once per request id:
//!
//! * **Power cycle** ([`sim_action::POWER_CYCLE`]): the board browns out and restarts while its
//!   USB adapter stays up. Duty 0, streaming off (the PC must send `$B,1` again), an `X` latch
//!   released, queued output and any partial command lost; the board's millisecond clock (the
//!   stream's `$<t>`) and its encoder count (`phi_raw`) start again from 0, while the plant's
//!   simulated time and physics go on (`Truth::t_sim_s` does not jump; `Truth::t_board_ms`
//!   restarts). The pty stays open.
//! * **Unplug** ([`sim_action::UNPLUG`], `duration_ms` clamped to 10..=10000): the USB cable is
//!   pulled. The pty is closed (the PC side's descriptor hangs up: `EIO`) and the link removed;
//!   after `duration_ms` a new pty is opened and the same link points at it. Meanwhile the board
//!   keeps running with its duty and direction, the plant keeps simulating, `rig/truth` keeps
//!   coming with `linked = 0`, and the bytes the board sends are lost.
//!
//! Each fault prints one line on stderr (an unplug one at each end). The control subscriber's
//! listener descriptor is in the board loop's `ppoll` ([`BoardLoop::set_wake_fd`]), so a
//! request ends the current slice at once and is acted on within a few ms. Lock-step mode
//! refuses requests with a line on stderr (a fault at a wall-clock moment would break the run's
//! repeatability); it notices them at its next slice.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use rig_bus::latency::LatencyRecorder;
use rig_bus::msg::{arm_state, sim_action, ProcessKind, SafetyEvent, SimControl, Truth};
use rig_bus::process::{CommonArgs, Node};
use rig_bus::{Context, Error, Pub, Sub, Topic};
use rig_model::RigFile;

use crate::board::StreamSample;
use crate::board_loop::{BoardLoop, BoardLoopConfig};
use crate::cli::{Args, BoardArgs, Cmd};
use crate::control::{action_name, clamp_unplug_ms, RecentIds};
use crate::hook::{CsvTruth, SimHook, TruthSink};
use crate::lockstep::{LockStepConfig, LockStepLoop};
use crate::physics::SimPlant;
use crate::pty::{monotonic_ns, set_timer_slack_ns, Pty};
use crate::sensors::Sensors;

/// Heartbeat `state` of `rig-simplant` (defined with the message in `rig-bus`).
pub use rig_bus::msg::simplant_state as heartbeat_state;

/// Longest slice between housekeeping passes, ns.
const SLICE_NS: u64 = 100_000_000;

/// Slice while waiting at the arming gate, ns (how soon an arm is noticed).
const GATE_POLL_NS: u64 = 2_000_000;

/// Default `--max-burst`: longer than any line of the protocol (35 bytes), so a paced line goes
/// out in two writes, its `$` and the rest, each at its own byte's wire time.
pub const LINE_BURST: u16 = 64;

/// Runs the command line.
pub fn run(args: Args) -> rig_bus::Result<()> {
    match args.cmd {
        Some(Cmd::Check(a)) => crate::check::run(&a),
        Some(Cmd::BenchLockstep(a)) => crate::bench::run(&a),
        None => run_board(&args.common, &args.board),
    }
}

/// The mode, pacing and lock-step settings a run uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Lock-step (else real time).
    pub lock_step: bool,
    /// Bytes paced at the baud rate.
    pub pace: bool,
    /// Lock-step settings (also used for baud and period in real time).
    pub lock: LockStepConfig,
}

impl Mode {
    /// From the rig file and the flags.
    pub fn from_args(rig: &RigFile, a: &BoardArgs) -> rig_bus::Result<Mode> {
        let lock_step = if a.lockstep {
            true
        } else if a.realtime {
            false
        } else {
            rig.simulation.lock_step
        };
        let pace = if a.pace {
            true
        } else if a.no_pace {
            false
        } else {
            !lock_step
        };
        let period_ns = u64::from(rig.link.stream_period_us) * 1000;
        let end_ns = match a.duration {
            Some(d) if !(d.is_finite() && d > 0.0) => {
                return Err(format!("--duration {d}: must be a positive number of seconds").into())
            }
            Some(d) => Some((d * 1e9).round() as u64),
            None => None,
        };
        let gate_ns = match a.arm_gate_s {
            Some(g) if !(g.is_finite() && g >= 0.0) => {
                return Err(
                    format!("--arm-gate-s {g}: must be a non-negative number of seconds").into(),
                )
            }
            Some(_) if !lock_step => {
                return Err(
                    "--arm-gate-s needs lock-step (--lockstep or simulation.lock_step)".into(),
                )
            }
            Some(g) => Some((g * 1e9).round() as u64),
            None => None,
        };
        let timeout_ms = a
            .lock_step_timeout_ms
            .unwrap_or(rig.simulation.lock_step_timeout_ms)
            .max(1);
        Ok(Mode {
            lock_step,
            pace,
            lock: LockStepConfig {
                baud: rig.link.baud,
                period_ns,
                timeout_ns: u64::from(timeout_ms) * 1_000_000,
                answer_delay_ns: a.answer_delay_us.map(|us| us * 1000),
                pc_latency_ns: a.pc_latency_us * 1000,
                pace,
                end_ns,
                // 0 only from a `BoardArgs::default()`, which has no clap default.
                max_burst: usize::from(if a.max_burst == 0 {
                    LINE_BURST
                } else {
                    a.max_burst
                }),
                gate_ns,
            },
        })
    }
}

/// The process's truth sink: bus, optional CSV, latency recorders.
pub struct ProcessSink {
    publisher: Option<Pub<Truth>>,
    csv: Option<CsvTruth<File>>,
    /// `simplant.tick` (real time) or `simplant.answer` (lock-step).
    pub latency: LatencyRecorder,
    /// Frames published.
    pub published: u64,
    /// Publish errors.
    pub publish_errors: u64,
}

impl ProcessSink {
    fn finish(&mut self) -> rig_bus::Result<()> {
        match self.csv.as_mut() {
            Some(c) => c.finish().context("truth CSV"),
            None => Ok(()),
        }
    }
}

impl TruthSink for ProcessSink {
    fn frame(&mut self, truth: &Truth, raw: &StreamSample) {
        if let Some(p) = &self.publisher {
            match p.send(truth) {
                Ok(()) => self.published += 1,
                Err(_) => self.publish_errors += 1,
            }
        }
        if let Some(c) = &mut self.csv {
            c.frame(truth, raw);
        }
    }

    fn tick_late(&mut self, late_ns: u64) {
        self.latency.record(late_ns);
    }

    fn answered(&mut self, wait_ns: u64, _timed_out: bool) {
        self.latency.record(wait_ns);
    }
}

/// Opens the truth CSV.
pub fn open_csv(path: &Path) -> rig_bus::Result<CsvTruth<File>> {
    let f = File::create(path).with_context(|| format!("--truth-out {}", path.display()))?;
    Ok(CsvTruth::new(f))
}

/// Either board loop, as the process drives it.
enum Served {
    RealTime(BoardLoop<SimHook<ProcessSink>>),
    LockStep(LockStepLoop<SimHook<ProcessSink>>),
}

impl Served {
    fn hook_mut(&mut self) -> &mut SimHook<ProcessSink> {
        match self {
            Served::RealTime(l) => l.hook_mut(),
            Served::LockStep(l) => l.hook_mut(),
        }
    }

    fn hook(&self) -> &SimHook<ProcessSink> {
        match self {
            Served::RealTime(l) => l.hook(),
            Served::LockStep(l) => l.hook(),
        }
    }

    fn run_until(&mut self, until_ns: u64, stop: impl Fn() -> bool) -> std::io::Result<()> {
        match self {
            Served::RealTime(l) => l.run_until(until_ns, stop),
            Served::LockStep(l) => l.run_until(until_ns, stop),
        }
    }

    fn board_state(&self) -> u8 {
        use heartbeat_state::*;
        let (board, lock) = match self {
            Served::RealTime(l) => (l.board(), 0),
            Served::LockStep(l) if l.at_gate() => (l.board(), LOCK_STEP + AT_GATE),
            Served::LockStep(l) => (l.board(), LOCK_STEP),
        };
        lock + if board.stopped() {
            STOPPED
        } else if board.streaming() {
            STREAMING
        } else {
            IDLE
        }
    }

    fn summary(&self) -> String {
        match self {
            Served::RealTime(l) => {
                let s = l.stats();
                format!(
                    "real time: {} periods, {} overruns, max tick late {:.3} ms, {} bytes in, \
                     {} out, {} lost, {} power cycles, {} unplugs",
                    s.periods,
                    s.overruns,
                    s.max_tick_late_ns as f64 / 1e6,
                    s.rx_bytes,
                    s.tx_bytes,
                    s.tx_lost_bytes,
                    s.power_cycles,
                    s.unplugs
                )
            }
            Served::LockStep(l) => {
                let s = l.stats();
                format!(
                    "lock-step: {} frames, {} answered, {} timeouts, max answer wait {:.3} ms, \
                     simulated {:.3} s, {} bytes in, {} out",
                    s.frames,
                    s.answers,
                    s.timeouts,
                    s.max_answer_wait_ns as f64 / 1e6,
                    l.virtual_now_ns() as f64 / 1e9,
                    s.rx_bytes,
                    s.tx_bytes
                )
            }
        }
    }
}

/// The board's port while unplugged.
#[derive(Debug, Clone, Copy)]
struct Unplugged {
    /// CLOCK_MONOTONIC when the port went away, ns.
    since_ns: u64,
    /// When it comes back, ns.
    until_ns: u64,
}

/// Requests on `rig/sim/control` and the faults they start.
struct Faults {
    sub: Sub<SimControl>,
    seen: RecentIds,
    baud: u32,
    link: PathBuf,
    unplugged: Option<Unplugged>,
}

impl Faults {
    /// When the port must come back, if it is away.
    fn replug_at(&self) -> Option<u64> {
        self.unplugged.map(|u| u.until_ns)
    }

    /// Takes the pending requests and acts on each new one; plugs the port back in when due.
    /// Called after every slice: cheap (a non-blocking read of the listener and the queue).
    fn serve(&mut self, served: &mut Served) -> rig_bus::Result<()> {
        // Consume the notification first, then the samples: a request published after the
        // drain notifies again, so it wakes the next slice instead of waiting in the queue.
        self.sub.clear_events();
        let mut pending = [SimControl::default(); SimControl::MAX_BUFFER];
        let mut n = 0;
        self.sub.drain(|req| {
            if n < pending.len() {
                pending[n] = *req;
                n += 1;
            }
        });
        for req in &pending[..n] {
            if self.seen.first_time(req.id) {
                self.act(served, req)?;
            }
        }
        self.replug_if_due(served)
    }

    fn act(&mut self, served: &mut Served, req: &SimControl) -> rig_bus::Result<()> {
        let name = action_name(req.action);
        let id = req.id;
        let Served::RealTime(lp) = served else {
            eprintln!(
                "rig-simplant: {name} (request {id}) refused: lock-step mode does not act out \
                 board faults (they would break the run's repeatability)"
            );
            return Ok(());
        };
        let now = monotonic_ns();
        let after_ms = now.saturating_sub(req.t_ns) as f64 / 1e6;
        match req.action {
            sim_action::POWER_CYCLE => {
                lp.power_cycle(now).context("pseudo-terminal")?;
                eprintln!(
                    "rig-simplant: power cycle (request {id}, {after_ms:.1} ms after it was \
                     sent): board restarted: duty 0, not streaming, X released, clock and \
                     encoder count from 0"
                );
            }
            sim_action::UNPLUG => {
                let ms = clamp_unplug_ms(req.duration_ms);
                let until_ns = now + u64::from(ms) * 1_000_000;
                match &mut self.unplugged {
                    Some(u) => {
                        u.until_ns = until_ns;
                        eprintln!(
                            "rig-simplant: unplug (request {id}) while unplugged: {} back in \
                             {ms} ms",
                            self.link.display()
                        );
                    }
                    None => {
                        lp.unplug(now).context("pseudo-terminal")?;
                        self.unplugged = Some(Unplugged {
                            since_ns: now,
                            until_ns,
                        });
                        eprintln!(
                            "rig-simplant: unplugged (request {id}, {after_ms:.1} ms after it \
                             was sent) for {ms} ms: pty closed, {} removed; the board keeps \
                             running",
                            self.link.display()
                        );
                    }
                }
            }
            sim_action::RESET => {
                let plant = lp.hook_mut().plant_mut();
                plant.reset_motion();
                let s = plant.state();
                eprintln!(
                    "rig-simplant: reset (request {id}, {after_ms:.1} ms after it was sent): \
                     plant back at q = [{:.3}, {:.3}] rad, q̇ = [{:.3}, {:.3}] rad/s",
                    s.q[0], s.q[1], s.qd[0], s.qd[1]
                );
            }
            other => eprintln!("rig-simplant: unknown sim action {other} (request {id}) ignored"),
        }
        Ok(())
    }

    fn replug_if_due(&mut self, served: &mut Served) -> rig_bus::Result<()> {
        let (Some(u), Served::RealTime(lp)) = (self.unplugged, served) else {
            return Ok(());
        };
        let now = monotonic_ns();
        if now < u.until_ns {
            return Ok(());
        }
        let pty = Pty::open(self.baud, Some(&self.link)).with_context(|| {
            format!("pseudo-terminal at {} after an unplug", self.link.display())
        })?;
        eprintln!(
            "rig-simplant: plugged back in after {:.0} ms: board on {} (link {})",
            now.saturating_sub(u.since_ns) as f64 / 1e6,
            pty.slave_path().display(),
            self.link.display()
        );
        lp.replug(pty);
        self.unplugged = None;
        Ok(())
    }
}

fn run_board(common: &CommonArgs, a: &BoardArgs) -> rig_bus::Result<()> {
    let mut rig = RigFile::load(common.rig.as_deref())?;
    a.scenario.apply(&mut rig);
    let mode = Mode::from_args(&rig, a)?;
    let mut started = Node::start_from_rig(ProcessKind::Simplant, common, &rig)?;
    let link = a
        .link
        .clone()
        .unwrap_or_else(|| started.instance.board_link());
    // Subscribed before the first line is printed: whoever waits for that line (tests, `rig
    // up`) may send requests at once.
    let mut faults = Faults {
        sub: started
            .bus
            .subscriber::<SimControl>(SimControl::MAX_BUFFER)?,
        seen: RecentIds::new(),
        baud: rig.link.baud,
        link: link.clone(),
        unplugged: None,
    };
    let pty = Pty::open(rig.link.baud, Some(&link))
        .with_context(|| format!("pseudo-terminal at {}", link.display()))?;
    println!(
        "rig-simplant: board on {} (link {}), {} baud, period {} us, {}{}",
        pty.slave_path().display(),
        link.display(),
        rig.link.baud,
        rig.link.stream_period_us,
        if mode.lock_step {
            "lock-step"
        } else {
            "real time"
        },
        if mode.pace { ", paced" } else { ", unpaced" }
    );
    let _ = std::io::stdout().flush();

    let csv = a.truth_out.as_deref().map(open_csv).transpose()?;
    let period_ns = mode.lock.period_ns;
    let sink = ProcessSink {
        publisher: Some(started.bus.publisher::<Truth>()?),
        csv,
        latency: if mode.lock_step {
            LatencyRecorder::new("simplant.answer", mode.lock.timeout_ns)
        } else {
            LatencyRecorder::new("simplant.tick", period_ns)
        },
        published: 0,
        publish_errors: 0,
    };
    let plant = SimPlant::new(&rig);
    let sensors = Sensors::from_rig(&rig);
    set_timer_slack_ns(1_000);

    let mut served = if mode.lock_step {
        let hook = SimHook::new(plant, sensors, 0, false, sink);
        Served::LockStep(LockStepLoop::new(pty, mode.lock, hook))
    } else {
        let origin = monotonic_ns();
        let hook = SimHook::new(plant, sensors, origin, true, sink);
        let cfg = BoardLoopConfig {
            // Unpaced real time: a wire so fast that every byte is due at once.
            baud: if mode.pace { rig.link.baud } else { u32::MAX },
            period_ns,
            max_burst: mode.lock.max_burst,
        };
        let mut lp = BoardLoop::new(pty, cfg, hook);
        lp.set_first_tick(origin + period_ns);
        // How a request wakes the loop: the control listener's descriptor is in the same
        // `ppoll` as the pty's, so a request ends the slice at once (µs after the publisher's
        // notification) and costs nothing until one comes. Shortening the slice instead would
        // still leave up to a slice of delay, and would run the housekeeping pass (and its
        // syscalls) every few ms for requests that come a few times per run.
        lp.set_wake_fd(Some(faults.sub.fd()));
        Served::RealTime(lp)
    };

    // The arming gate: watch the supervisor's transitions while simulated time waits.
    let safety = match mode.lock.gate_ns {
        Some(_) => Some(started.bus.subscriber::<SafetyEvent>(16)?),
        None => None,
    };
    let shutdown = started.shutdown.clone();
    let stop = || shutdown.requested();
    let end_s = a.duration;
    let mut result = Ok(());
    loop {
        let now = monotonic_ns();
        let gated = matches!(&served, Served::LockStep(l) if l.at_gate());
        let slice = started
            .due_in_ns(now, 0)
            .min(if gated { GATE_POLL_NS } else { SLICE_NS })
            .min(
                faults
                    .replug_at()
                    .map_or(u64::MAX, |t| t.saturating_sub(now)),
            )
            .clamp(1_000_000, SLICE_NS);
        if let Err(err) = served.run_until(now + slice, stop) {
            result = Err(Error::from(err).context("pseudo-terminal"));
            break;
        }
        if let Err(err) = faults.serve(&mut served) {
            result = Err(err);
            break;
        }
        let now = monotonic_ns();
        let frames = served.hook().frames();
        let state = served.board_state();
        started.tick(
            now,
            frames,
            frames,
            state,
            &mut [&mut served.hook_mut().sink_mut().latency],
        );
        if shutdown.requested() {
            break;
        }
        if let (Served::LockStep(l), Some(sub)) = (&mut served, &safety) {
            let mut armed = false;
            sub.drain(|ev| armed |= ev.to == arm_state::ARMED && ev.refused == 0);
            sub.clear_events();
            if armed {
                l.open_gate();
            }
        }
        let done = match &served {
            Served::LockStep(l) => l.finished(),
            Served::RealTime(l) => end_s.is_some_and(|d| l.hook().sim_time_s() >= d),
        };
        if done {
            break;
        }
    }
    started.finish(&mut [&mut served.hook_mut().sink_mut().latency]);
    eprintln!("rig-simplant: {}", served.summary());
    let finish = served.hook_mut().sink_mut().finish();
    drop(served); // closes the pty and removes the symlink
    result.and(finish)
}
