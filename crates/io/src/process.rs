//! The `rig-io` process: the serial port on one side, `rig/measurement` and `rig/actuation` on
//! the other, [`Link`] in between.
//!
//! One thread, one `ppoll` on the port and the actuation listener, with a time-out at the next
//! thing due (the pending frame's deadline, the silent-board check, heartbeat, latency and
//! status reports, the next reopen attempt). Per frame: read → [`Link::on_bytes`] → publish the
//! measurement → wait → [`Link::on_actuation`] or, at the deadline, [`Link::poll_timers`] →
//! one `write(2)`. Nothing in that path allocates.
//!
//! Port loss (read error, EOF, hang-up, a failed write) is reported on stderr in one line and
//! in `rig/io/status` and the heartbeat (state 0). Run on its own, `rig-io` closes the port and
//! reopens it *by path* with back-off (50 ms doubling to 1 s, waiting in `ppoll`): a restarted
//! simulator makes a new pseudo-terminal and points the same symlink at it; a replugged adapter
//! reappears at its path. Started by `rig up` with `--port-fd`, it works on the descriptor
//! `rig up` opened and keeps a duplicate of (so `rig up` can write duty 0 the moment `rig-io`
//! dies or hangs): on its loss it exits with [`EXIT_PORT_LOST`] and `rig up` reopens the port
//! and starts it again (docs/FAULTS.md "Who owns the port").
//!
//! The e-stop reaches `rig-io` three ways: the supervisor's actuation, `rig estop` on
//! `rig/operator` directly (so a dead or hung supervisor cannot hold it up), and the
//! instance's e-stop record, read at start and once a second. While it is latched nothing but
//! `$X` is written; `rig estop --clear` (with the record gone) ends it.

use core::time::Duration;

use rig_bus::latency::LatencyRecorder;
use rig_bus::msg::{
    io_state, operator, Actuation, Heartbeat, IoStatus, Measurement, OperatorRequest, ProcessKind,
    Text,
};
use rig_bus::poll::wait_listening;
use rig_bus::process::{node_name, CommonArgs, Node};
use rig_bus::{now_ns, Pub, Sub};
use rig_model::RigFile;

use crate::link::{Answer, Link, LinkParams, Outgoing};
use crate::standby::{active_state, fence, wait_exiting, Active, Verdict, Watch, WatchParams};
use rig_port::{Port, ReadOutcome};

/// First reopen delay after the port is lost, ns.
pub const REOPEN_MIN_NS: u64 = 50_000_000;
/// Longest reopen delay, ns.
pub const REOPEN_MAX_NS: u64 = 1_000_000_000;
/// `rig/io/status` period, ns.
pub const STATUS_PERIOD_NS: u64 = 1_000_000_000;

/// Shortest gap between two status messages published because of a new deadline miss (shared
/// with the monitors that place misses in time).
pub use rig_bus::msg::MISS_STATUS_GAP_NS;
/// Exit status of a `rig-io` whose inherited port (`--port-fd`) was lost: `rig up` reopens
/// the port and starts it again, without counting a crash.
pub use rig_bus::process::EXIT_PORT_LOST;

/// SCHED_FIFO priority of a standby `rig-io` while it watches: below every process of the
/// chain, above everything at normal scheduling.
const STANDBY_PRIORITY: u8 = 1;

/// How often the instance's e-stop record is looked at, ns.
const ESTOP_CHECK_NS: u64 = 1_000_000_000;

/// Longest single wait (keeps the shutdown flag checked even if a signal is missed), ns.
const MAX_WAIT_NS: u64 = 100_000_000;
/// Reads that find nothing although poll said "readable", in a row, before the port is taken
/// as broken (a hung-up descriptor that does not report an error would otherwise spin).
const MAX_SPURIOUS_WAKEUPS: u32 = 16;
/// Shortest wait for the answer to the link test sent at open (it queues behind the `$F,0`
/// echo and possibly a stream line), ns.
const IDENTIFY_WAIT_MIN_NS: u64 = 100_000_000;

/// The first line of `rig-io --help`.
pub const ABOUT: &str = "The board link: serial port <-> rig/measurement, rig/actuation";

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Serial device (default: the rig file's link.port, else the instance's simulated board,
    /// <runtime root>/<instance>/board).
    #[arg(long)]
    pub port: Option<String>,
    /// Use this already-open descriptor of the port (inherited from `rig up`, which keeps a
    /// duplicate) instead of opening `--port`, which then only names it. On its loss rig-io
    /// exits with status 3 and `rig up` reopens the port.
    #[arg(long, value_name = "FD")]
    pub port_fd: Option<i32>,
    /// Baud rate (default: the rig file's link.baud).
    #[arg(long, value_parser = rig_bus::args::baud)]
    pub baud: Option<u32>,
    /// List the serial ports the system knows and exit.
    #[arg(long)]
    pub list_ports: bool,
    /// Simulator lock-step only (`rig scenario`): wait up to this long for each frame's
    /// actuation, and for the board, instead of the rig file's real-time deadlines. The
    /// simulated plant waits for the answer, so a host stall must not become a zero-duty
    /// frame. Never use it with a real board.
    #[arg(long, value_name = "MS", value_parser = rig_bus::args::millis)]
    pub lockstep_deadline_ms: Option<u32>,
    /// Start as the standby of a `rig up --standby` pair: watch the active `rig-io` and take
    /// its port (`--port-fd`, shared) over when it stops reading it, never touching the port
    /// before (docs/STANDBY.md "rig-io"). `rig up` sets it.
    #[arg(long, requires = "port_fd", requires = "standby")]
    pub passive: bool,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// Asks for fine timer slack so a 2.5 ms deadline is not stretched by the default 50 µs
/// (best effort).
fn fine_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes an unsigned long and affects only this thread.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 10_000 as libc::c_ulong, 0, 0, 0);
    }
}

/// Everything the loop owns.
struct Io {
    link: Link,
    port: Option<Port>,
    /// `--port-fd`, until adopted; then `Adopted` and never reopened by path.
    inherited: Inherited,
    path: String,
    baud: u32,
    /// The low-latency warnings given so far (each once, however often the port reopens).
    warned: rig_port::lowlat::Warned,
    out: Outgoing,
    next_open_ns: u64,
    backoff_ns: u64,
    open_failures: u64,
    link_losses: u64,
    spurious: u32,
    loop_latency: LatencyRecorder,
    meas_latency: LatencyRecorder,
    measurements: Pub<Measurement>,
    status: Pub<IoStatus>,
    was_up: bool,
    cut_reported: bool,
    /// (time by which the link test should have been answered, answers counted at open).
    identify_due: Option<(u64, u64)>,
    /// `--lockstep-deadline-ms` was given: only a pseudo-terminal (the simulator) may be
    /// opened, a real motor must not hold its duty for a lock-step deadline.
    lockstep: bool,
}

/// Where the port comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Inherited {
    /// Opened by path (run on its own).
    No,
    /// A descriptor from `rig up`, not yet taken over.
    Fd(i32),
    /// Taken over; once lost, rig-io exits for `rig up` to reopen it.
    Adopted,
}

impl Io {
    /// Writes `self.out` (if anything is in it) and tells the link. Returns false if the port
    /// broke.
    fn flush(&mut self, now: u64) -> bool {
        if self.out.is_empty() {
            return true;
        }
        let ok = match &self.port {
            Some(p) => p.write_all(self.out.bytes()).is_ok(),
            None => false,
        };
        self.link.written(&self.out, now, ok);
        self.out.clear();
        ok
    }

    /// Opens (or adopts) the port. Err: a port this run must not use (a real board with
    /// lock-step deadlines), nothing written to it.
    fn try_open(&mut self, now: u64) -> rig_bus::Result<()> {
        let refuse = |path: &str| {
            format!(
                "--lockstep-deadline-ms: {path} is not a pseudo-terminal, so not the simulated \
                 board; lock-step deadlines would let a real motor hold its duty that long \
                 (refused, nothing written)"
            )
        };
        if self.lockstep {
            // Before opening: not even the opening's duty 0 goes to a port that is refused.
            let pty = match self.inherited {
                Inherited::Fd(fd) => Some(rig_port::is_pseudo_terminal_fd(fd)),
                _ => rig_port::is_pseudo_terminal_path(&self.path),
            };
            if pty == Some(false) {
                return Err(refuse(&self.path).into());
            }
        }
        let opened = match self.inherited {
            Inherited::No => Port::open(&self.path, self.baud),
            Inherited::Fd(fd) => {
                self.inherited = Inherited::Adopted;
                // SAFETY: `--port-fd` is a descriptor `rig up` opened for us and nothing else
                // in this process touches.
                unsafe { Port::adopt(fd, &self.path, self.baud) }
            }
            Inherited::Adopted => return Ok(()),
        };
        match opened {
            // Again once open: the path could have been swapped meanwhile.
            Ok(p) if self.lockstep && !p.is_pseudo_terminal() => {
                return Err(refuse(&self.path).into())
            }
            Ok(p) => {
                eprintln!("rig-io: {} open at {} baud", self.path, self.baud);
                if !p.is_pseudo_terminal() {
                    // At every open (a replugged FTDI adapter is back at 16 ms), each warning
                    // once per process; it never fails the open (docs/SERIAL.md).
                    let tuned = rig_port::lowlat::tune_for_low_latency(p.fd(), &self.path);
                    for w in self.warned.first_time(tuned) {
                        eprintln!("rig-io: {w}");
                    }
                }
                self.port = Some(p);
                self.backoff_ns = REOPEN_MIN_NS;
                self.open_failures = 0;
                self.spurious = 0;
                self.out.clear();
                self.link.on_open(now, &mut self.out);
                let wait = (self.link.params().echo_timeout_ns).max(IDENTIFY_WAIT_MIN_NS);
                // While e-stopped only X is sent: no link test to wait for.
                self.identify_due =
                    (!self.link.estopped()).then(|| (now + wait, self.link.counters().identified));
                if !self.flush(now) {
                    self.lost(now, "write failed right after opening");
                }
            }
            Err(e) => {
                if self.open_failures == 0 {
                    eprintln!("rig-io: {e}; retrying (up to every 1 s)");
                }
                self.open_failures += 1;
                self.next_open_ns = now.saturating_add(self.backoff_ns);
                self.backoff_ns = (self.backoff_ns * 2).min(REOPEN_MAX_NS);
            }
        }
        Ok(())
    }

    /// A standby's warm takeover: the port from `rig up`'s descriptor, as the old `rig-io`
    /// left it (not flushed, not configured again), the link continuing from `last`.
    fn take_over(&mut self, now: u64, last: &Measurement) -> rig_bus::Result<()> {
        let Inherited::Fd(fd) = self.inherited else {
            return Err("a takeover needs --port-fd".into());
        };
        self.inherited = Inherited::Adopted;
        // SAFETY: `--port-fd` is a descriptor `rig up` opened for us; nothing else in this
        // process touches it, and the standby never read it.
        let port = unsafe { Port::take_over(fd, &self.path) }?;
        self.port = Some(port);
        self.out.clear();
        self.link.on_takeover(now, last, &mut self.out);
        if !self.flush(now) {
            self.lost(now, "write failed right after the takeover");
        }
        Ok(())
    }

    fn lost(&mut self, now: u64, why: &str) {
        eprintln!("rig-io: link down: {} lost ({why}); reopening", self.path);
        self.port = None;
        self.link.on_close();
        self.link_losses += 1;
        self.backoff_ns = REOPEN_MIN_NS;
        self.next_open_ns = now.saturating_add(REOPEN_MIN_NS);
        self.open_failures = 0;
    }

    /// Reads what the port has, publishing a measurement per frame.
    fn read_port(&mut self) {
        let mut buf = [0u8; 256];
        let Some(port) = &self.port else {
            return;
        };
        match port.read(&mut buf) {
            Ok(ReadOutcome::Data(n)) => {
                // The lines completed by this read had their last byte read just now.
                let t_rx = now_ns();
                self.spurious = 0;
                let (pubm, lat) = (&self.measurements, &mut self.meas_latency);
                self.link.on_bytes(&buf[..n], t_rx, |m| {
                    // A publish failure (shared memory trouble) loses this frame's
                    // measurement; the watchdog then answers the frame with duty 0.
                    // Timed before the send, which may hand the core to the estimator.
                    let ready_ns = now_ns().saturating_sub(m.stamp.t_rx_ns);
                    if pubm.send(m).is_ok() {
                        lat.record(ready_ns);
                    }
                });
            }
            Ok(ReadOutcome::Empty) => {
                self.spurious += 1;
                if self.spurious >= MAX_SPURIOUS_WAKEUPS {
                    self.lost(now_ns(), "readable but nothing to read");
                }
            }
            Err(e) => self.lost(now_ns(), &e.to_string()),
        }
    }

    /// Latches the e-stop (from `rig estop` or the record) and writes `$X` now if it can.
    fn estop(&mut self, by: &str) {
        let now = now_ns();
        self.out.clear();
        if self.link.latch_estop(&mut self.out) {
            if !self.flush(now) {
                self.lost(now, "write failed");
            }
            eprintln!("rig-io: e-stop ({by}): X sent to the board");
        } else if !self.link.is_open() {
            eprintln!("rig-io: e-stop ({by}): link down, X goes out as soon as it is back");
        }
    }

    /// Ends the e-stop: duty 0, link test, streaming on.
    fn clear_estop(&mut self) {
        let now = now_ns();
        self.out.clear();
        self.link.clear_estop(now, &mut self.out);
        if !self.flush(now) {
            self.lost(now, "write failed");
        }
        eprintln!("rig-io: e-stop cleared: duty 0, asking the board to stream again");
    }

    /// `rig/operator`: only the e-stop and its clearing concern rig-io.
    fn on_operator(&mut self, r: &OperatorRequest, instance: &rig_bus::Instance) {
        match r.request {
            operator::ESTOP if !self.link.estopped() => self.estop("rig estop"),
            operator::ESTOP_CLEAR => {
                if !self.link.estopped() {
                    return;
                }
                if let Some(text) = rig_bus::estop::latched(instance) {
                    eprintln!("rig-io: e-stop not cleared: still recorded ({text})");
                    return;
                }
                self.clear_estop();
            }
            _ => {}
        }
    }

    /// `rig/operator` while standing by: the e-stop is latched (and cleared) in the link only,
    /// for a takeover to honour; the active one reaches the board.
    fn on_standby_operator(
        &mut self,
        r: &OperatorRequest,
        instance: &rig_bus::Instance,
        name: &str,
    ) {
        match r.request {
            operator::ESTOP if !self.link.estopped() => {
                self.link.latch_estop(&mut self.out);
                eprintln!("{name}: e-stop latched (standby): only X if it takes over");
            }
            operator::ESTOP_CLEAR
                if self.link.estopped() && rig_bus::estop::latched(instance).is_none() =>
            {
                self.link.clear_estop(now_ns(), &mut self.out);
            }
            _ => {}
        }
    }

    fn on_actuation(&mut self, a: &Actuation) {
        let now = now_ns();
        self.out.clear();
        match self.link.on_actuation(a, now, &mut self.out) {
            Answer::Commanded { t_rx_ns, .. } => {
                if self.flush(now) {
                    self.loop_latency.record_since(t_rx_ns);
                    self.cut_reported = false;
                } else {
                    self.lost(now_ns(), "write failed");
                }
            }
            Answer::EStop => {
                eprintln!("rig-io: e-stop: sending X to the board; commanding nothing more");
                if !self.flush(now) {
                    self.lost(now_ns(), "write failed");
                }
            }
            Answer::Ignored => {}
        }
    }

    fn timers(&mut self, now: u64) {
        if let Some((due, before)) = self.identify_due {
            if self.link.counters().identified > before {
                self.identify_due = None;
            } else if now >= due && self.port.is_some() {
                // Diagnostic only: a board that does not answer `$A` may still stream.
                eprintln!(
                    "rig-io: no answer to the link test from {} (is it the board, at {} baud?)",
                    self.path, self.baud
                );
                self.identify_due = None;
            }
        }
        self.out.clear();
        let ev = self.link.poll_timers(now, &mut self.out);
        // The watchdog's duty 0 goes out first; only then is it reported (stderr may block).
        if !self.flush(now) {
            self.lost(now, "write failed");
        }
        if ev.went_silent {
            eprintln!(
                "rig-io: board silent for {} ms: duty 0, asking it to stream again",
                self.link.params().silent_ns / 1_000_000
            );
        }
        if ev.cut && !self.cut_reported {
            // Once per streak, not per frame.
            self.cut_reported = true;
            match ev.deadline_missed {
                Some(seq) => eprintln!(
                    "rig-io: watchdog: no actuation for frame {seq} within {} us: duty 0",
                    self.link.params().deadline_ns / 1000
                ),
                None => eprintln!("rig-io: watchdog: board silent: duty 0"),
            }
        }
    }

    fn publish_status(&self) {
        let c = self.link.counters();
        let lc = self.link.link_counters();
        let s = IoStatus {
            t_ns: now_ns(),
            frames: c.frames,
            echoes: c.echoes,
            malformed: lc.malformed + lc.unknown,
            overlong: lc.overlong,
            garbage_bytes: lc.garbage_bytes,
            out_of_range: lc.out_of_range,
            missed_frames: self.link.tracker().missing(),
            time_wraps: c.time_wraps,
            deadline_misses: c.deadline_misses,
            superseded: c.superseded,
            answer_timeouts: c.answer_timeouts,
            late_actuations: c.late_actuations,
            echo_mismatches: c.echo_mismatches,
            echo_missing: c.echo_missing,
            watchdog_zero: c.watchdog_zero,
            watchdog_cuts: c.watchdog_cuts,
            commands_sent: c.commands_sent,
            link_losses: self.link_losses,
            link_up: u8::from(self.link.link_up()),
            estop: self.link.estop_code(),
            _pad: [0; 6],
            port: Text::new(&self.path),
        };
        let _ = self.status.send(&s);
    }
}

/// How a standby's watch ended.
enum StandbyEnd {
    /// Take the port over, continuing from this frame.
    Warm(Measurement),
    /// Open the port as a fresh `rig-io` does.
    Cold,
    /// Asked to stop while standing by.
    Stop,
    /// The port from `rig up` is gone.
    PortLost,
}

/// The standby's loop (`--passive`, [`crate::standby`]): woken by operator requests and when
/// the watch is due (2.5 periods after the newest frame, which it then reads without
/// waking); it never reads or writes the port. Not woken by each frame: a fourth listener
/// woken with the chain's own on every frame cost the chain frames on a 2-core VM whenever
/// a process restarted (3-4 per restart, against 0 with timed wake-ups). An e-stop
/// asked for meanwhile is latched in `io.link`, so a takeover sends `$X` and nothing else.
fn stand_by(
    s: &mut Node,
    io: &mut Io,
    fd: i32,
    watch: &mut Watch,
    operators: &Sub<OperatorRequest>,
    actuations: &Sub<Actuation>,
    vote: &mut rig_bus::standby::Vote,
) -> rig_bus::Result<StandbyEnd> {
    let frames = s.bus.reader::<Measurement>(8)?;
    let beats = s.bus.reader::<Heartbeat>(64)?;
    let name = node_name(ProcessKind::Io, s.replica);
    eprintln!(
        "{name}: standby: watching the active rig-io; the port is its until it stops reading"
    );
    while s.running() {
        let now = now_ns();
        let due = watch
            .due_ns()
            .min(now + s.due_in_ns(now, 0))
            .min(now + MAX_WAIT_NS);
        // Woken or timed out, the notification is consumed (rig_bus::poll::wait_listening).
        wait_listening(
            &[operators],
            &[],
            Duration::from_nanos(due.saturating_sub(now)),
        );
        let now = now_ns();
        let late_ns = now.saturating_sub(due);
        if late_ns > 0 && watch.stood_still(late_ns) {
            // Woken late: the machine may have stood still for all of us; the active gets
            // time to catch up before its silence counts.
            watch.on_own_stall(now);
        }
        frames.drain(|m| watch.on_measurement(m, now));
        beats.drain(|hb| watch.on_heartbeat(hb, now));
        // Who answers, so that a takeover votes from its first frame on.
        actuations.drain(|a| vote.note(a, now));
        operators.drain(|r| io.on_standby_operator(r, &s.instance, &name));
        // The port is looked at only once frames stopped coming (never per frame): FIONREAD
        // write-locks the tty's termios semaphore, which the active one's read and the tty
        // layer's worker (at normal priority) take too.
        let (pending, active) = if watch.frames_overdue(now) {
            if rig_port::fd_hung_up(fd) {
                return Ok(StandbyEnd::PortLost);
            }
            match rig_port::pending_input(fd) {
                Ok(0) => (0, Active::Unknown),
                Ok(n) => (n, active_state(watch.active_pid())),
                Err(_) => return Ok(StandbyEnd::PortLost),
            }
        } else {
            (0, Active::Unknown)
        };
        let verdict = watch.check(now, pending, active);
        let pid = match verdict {
            Verdict::Wait => {
                s.tick(
                    now,
                    0,
                    watch.last().map_or(0, |m| m.stamp.seq),
                    io_state::STANDBY,
                    &mut [],
                );
                continue;
            }
            Verdict::Warm { pid, .. } | Verdict::Cold { pid } => pid,
        };
        // The old one must never write again: stopped for good before we touch the port.
        let fenced = pid.map(|pid| (pid, fence(pid), wait_exiting(pid, FENCE_WAIT)));
        if rig_bus::estop::latched(&s.instance).is_some() && !io.link.estopped() {
            io.link.latch_estop(&mut io.out);
        }
        let old = match fenced {
            Some((pid, true, gone)) => {
                format!(
                    "killed the active rig-io (pid {pid}, {active:?}{})",
                    if gone { "" } else { ", not yet exiting" }
                )
            }
            Some((pid, false, _)) => format!("the active rig-io (pid {pid}) is gone"),
            None => "no active rig-io".into(),
        };
        return Ok(match verdict {
            Verdict::Warm { last, .. } => {
                eprintln!(
                    "{name}: takeover: {pending} bytes unread {} us after frame {}; {old}; \
                     answering from frame {} on",
                    now.saturating_sub(last.stamp.t_rx_ns) / 1000,
                    last.stamp.seq,
                    last.stamp.seq + 1
                );
                StandbyEnd::Warm(last)
            }
            _ => {
                eprintln!(
                    "{name}: takeover: {old} for {} ms; opening the port (duty 0 first)",
                    watch.params().lonely_ns / 1_000_000
                );
                StandbyEnd::Cold
            }
        });
    }
    Ok(StandbyEnd::Stop)
}

/// How long a takeover waits for the fenced rig-io to be on its way out (a `write(2)` it
/// is inside finishes first).
const FENCE_WAIT: Duration = Duration::from_millis(2);

pub fn run(args: Args) -> rig_bus::Result<()> {
    if args.list_ports {
        for p in rig_port::list_ports()? {
            println!("{p}");
        }
        return Ok(());
    }
    let rig = RigFile::load(args.common.rig.as_deref())?;
    let mut params = LinkParams::from_rig(&rig)?;
    if let Some(ms) = args.lockstep_deadline_ms {
        params.deadline_ns = u64::from(ms.max(1)) * 1_000_000;
        params.silent_ns = params.silent_ns.max(params.deadline_ns * 2);
        eprintln!("rig-io: lock-step deadlines: {ms} ms per frame (simulator only)");
    }
    // The standby watches at the lowest real-time priority, below the whole chain (its
    // wake-ups must not delay a frame), and takes its own when it takes the port over.
    let mut realtime = rig_bus::process::realtime_request(ProcessKind::Io, &rig);
    let own_priority = realtime.priority;
    if args.passive && realtime.priority > 0 {
        realtime.priority = STANDBY_PRIORITY;
    }
    let mut s = Node::start(
        ProcessKind::Io,
        &args.common,
        &realtime,
        rig.timing.heartbeat_period_ms,
    )?;
    fine_timer_slack();
    let path = args
        .port
        .clone()
        .or_else(|| rig.link.port.clone())
        .unwrap_or_else(|| s.instance.board_link().display().to_string());
    let baud = args.baud.unwrap_or(rig.link.baud);
    if baud == 0 {
        return Err("--baud: must be > 0".into());
    }
    // The safer of the supervisors' answers (rig_bus::standby::Vote); with one supervisor,
    // its answer at once, as before.
    let mut vote = rig_bus::standby::Vote::new(u64::from(rig.standby.vote_wait_us) * 1000);
    let operators = s.bus.subscriber::<OperatorRequest>(16)?;
    // Old requests queued before we started are not for us (the record says what holds).
    operators.latest();
    let mut io = Io {
        link: Link::new(params),
        port: None,
        inherited: args.port_fd.map_or(Inherited::No, Inherited::Fd),
        path,
        baud,
        warned: Default::default(),
        out: Outgoing::new(),
        next_open_ns: 0,
        backoff_ns: REOPEN_MIN_NS,
        open_failures: 0,
        link_losses: 0,
        spurious: 0,
        loop_latency: LatencyRecorder::new("io.loop", params.deadline_ns),
        meas_latency: LatencyRecorder::new("io.measurement", params.deadline_ns),
        measurements: s.bus.publisher::<Measurement>()?,
        status: s.bus.publisher::<IoStatus>()?,
        was_up: false,
        cut_reported: false,
        identify_due: None,
        lockstep: args.lockstep_deadline_ms.is_some(),
    };
    let mut next_status_ns = now_ns();
    let mut last_status_ns = 0u64;
    let mut status_misses = 0u64;
    if let Some(text) = rig_bus::estop::latched(&s.instance) {
        eprintln!("rig-io: {text}: sending nothing but X until `rig estop --clear`");
        io.link.latch_estop(&mut io.out);
    }
    let mut port_lost = false;
    let mut stopped = false;
    let mut takeover = None;
    let mut answers = None;
    if args.passive {
        let fd = args.port_fd.ok_or("--passive needs --port-fd")?;
        let p = WatchParams::new(
            u64::from(rig.link.stream_period_us) * 1000,
            u64::from(rig.timing.heartbeat_timeout_ms) * 1_000_000,
            params.silent_ns,
            rig.standby.join_frames,
            s.replica,
        );
        let mut watch = Watch::new(p, now_ns());
        // Read without waking: a standby holds no listener on `rig/actuation` (one that is
        // never woken, then killed and replaced, cost the active rig-io its supervisors'
        // wake-ups for seconds on end).
        let reader = s.bus.reader::<Actuation>(8)?;
        let end = stand_by(
            &mut s, &mut io, fd, &mut watch, &operators, &reader, &mut vote,
        )?;
        if own_priority > 0 && realtime.enabled && !matches!(end, StandbyEnd::Stop) {
            if let Err(e) = rig_bus::rt::set_fifo(own_priority) {
                eprintln!("rig-io: warning: taking the port over at normal priority: {e}");
            }
        }
        // Answers queued for frames the old one had: none is for a frame of ours, but they
        // say who answers.
        let now = now_ns();
        reader.drain(|a| vote.note(a, now));
        answers = Some(reader);
        match end {
            StandbyEnd::Warm(last) => takeover = Some(last),
            StandbyEnd::Cold => {}
            StandbyEnd::Stop => stopped = true,
            StandbyEnd::PortLost => port_lost = true,
        }
    }
    // Two supervisors answer each frame under `rig up --standby`: the buffer holds both. A
    // standby's reader gets its listener now (quick: the service is open), before its first
    // frame is published, so the answers wake it.
    let actuations = match answers {
        Some(r) => r.woken()?,
        None => s.bus.subscriber::<Actuation>(8)?,
    };
    if let Some(last) = takeover {
        vote.resume(last.stamp.seq);
        io.take_over(now_ns(), &last)?;
    }
    let mut next_estop_check_ns = now_ns() + ESTOP_CHECK_NS;
    let mut estop_code = io.link.estop_code();
    let estop_watch = rig_bus::estop::Watch::new(&s.instance);
    // From here on this thread's allocations are counted (the heartbeat carries them).
    s.enter_loop();

    while s.running() && !port_lost && !stopped {
        let now = now_ns();
        if io.port.is_none() && now >= io.next_open_ns {
            if io.inherited == Inherited::Adopted {
                // The descriptor from `rig up` is gone: it reopens the port, not us.
                port_lost = true;
                break;
            }
            io.try_open(now)?;
        }
        let mut due = now.saturating_add(MAX_WAIT_NS);
        due = due.min(now + s.due_in_ns(now, 0));
        due = due.min(next_status_ns);
        if let Some(t) = io.link.next_deadline_ns() {
            due = due.min(t);
        }
        if let Some(t) = vote.due_ns() {
            due = due.min(t);
        }
        if io.port.is_none() {
            due = due.min(io.next_open_ns);
        }
        due = due.min(next_estop_check_ns);
        let port = io.port.as_ref().map(Port::fd);
        // Bits 0 and 1 the listeners (consumed when readable or on a time-out: a listener left
        // "notified" once cost every frame its supervisors' answers, for good), bit 2 the port.
        let mask = wait_listening(
            &[&actuations, &operators],
            port.as_slice(),
            Duration::from_nanos(due.saturating_sub(now)),
        );

        if mask & 0b100 != 0 {
            io.read_port();
        }
        // The queues are looked at on every wake-up.
        operators.drain(|r| io.on_operator(r, &s.instance));
        // Oldest first: only the one for the pending frame is acted upon. Without a port
        // they are still drained, so stale ones do not pile up.
        actuations.drain(|a| {
            if let Some(a) = vote.offer(a, now_ns()) {
                io.on_actuation(&a);
            }
        });
        if let Some(a) = vote.expire(now_ns()) {
            // The other supervisor did not answer within the wait: this one's alone.
            io.on_actuation(&a);
        }
        let now = now_ns();
        io.timers(now);
        if now >= next_estop_check_ns {
            // Once a second, off the per-frame path: a record written while a request was lost.
            next_estop_check_ns = now + ESTOP_CHECK_NS;
            let recorded = estop_watch.latched_now();
            if !io.link.estopped() && recorded {
                io.estop("the instance's e-stop record");
            } else if io.link.estopped() && !recorded {
                // The clear request was missed (we were starting): the record is gone. A
                // supervisor still e-stopped latches us again with its next actuation.
                io.clear_estop();
            }
        }
        if io.link.estop_code() != estop_code {
            // `rig estop` waits for this to say whether the board was reached.
            estop_code = io.link.estop_code();
            io.publish_status();
        }

        let up = io.link.link_up();
        if up != io.was_up {
            io.was_up = up;
            if up {
                eprintln!("rig-io: link up: frames arriving from {}", io.path);
            }
            io.publish_status();
            next_status_ns = now + STATUS_PERIOD_NS;
        }
        // A new deadline miss is reported at once (at most every MISS_STATUS_GAP_NS), so a
        // monitor can tell when it happened; otherwise once a second.
        let misses = io.link.counters().deadline_misses;
        let miss_due =
            misses != status_misses && now >= last_status_ns.saturating_add(MISS_STATUS_GAP_NS);
        if now >= next_status_ns || miss_due {
            io.publish_status();
            status_misses = misses;
            last_status_ns = now;
            next_status_ns = now + STATUS_PERIOD_NS;
        }
        s.tick(
            now,
            io.link.counters().frames,
            io.link.last_seq(),
            u8::from(up),
            &mut [&mut io.loop_latency, &mut io.meas_latency],
        );
    }

    // SIGTERM/SIGINT: duty 0, then streaming off.
    if io.port.is_some() {
        io.out.clear();
        io.link.on_shutdown(&mut io.out);
        let _ = io.flush(now_ns());
    }
    io.publish_status();
    s.finish(&mut [&mut io.loop_latency, &mut io.meas_latency]);
    if port_lost {
        eprintln!(
            "rig-io: the port from rig up ({}) is gone: exiting with status {EXIT_PORT_LOST} so \
             that it reopens it",
            io.path
        );
        std::process::exit(i32::from(EXIT_PORT_LOST));
    }
    let c = io.link.counters();
    eprintln!(
        "rig-io: stopped after {} frames: {} deadline misses ({} superseded, {} timed out; {} \
         answers came late), {} watchdog zero-duty, {} stale actuations, {} echo mismatches, {} \
         echoes missing, {} link losses",
        c.frames,
        c.deadline_misses,
        c.superseded,
        c.answer_timeouts,
        c.late_actuations,
        c.watchdog_zero,
        c.stale_actuations,
        c.echo_mismatches,
        c.echo_missing,
        io.link_losses
    );
    Ok(())
}
