//! The board link's logic, without a port or a bus: bytes and actuations in, measurements and
//! command bytes out.
//!
//! [`Link`] is what `rig-io` does per frame (`docs/DESIGN.md` "Timing" and "Safety",
//! `docs/PROTOCOL.md` "Per cycle"), as a plain state machine driven by the caller with
//! CLOCK_MONOTONIC times, so tests can drive it exhaustively without shared memory or a serial
//! port:
//!
//! - [`Link::on_open`]: the port was (re)opened. Duty 0 goes out *first* — a restarted `rig-io`
//!   does not know what the board was left doing — then a link test, then streaming on.
//! - [`Link::on_bytes`]: bytes read from the port, stamped with the time the read returned (the
//!   moment the lines' last bytes were read). Stream frames become [`Measurement`]s in SI units
//!   (calibration from the rig file, through `rig_model::calibration`), numbered from 1; echoes
//!   are checked against what was sent, never waited for.
//! - [`Link::on_actuation`]: the answer to the pending frame. Torque is limited again (last
//!   line of defence), turned into duty and direction, and becomes `$I` (only on a direction
//!   change, and never for duty 0) plus `$F` — the `$F` every frame is the board's keep-alive.
//!   An actuation for any other frame than the pending one is ignored. `estop` sends `$X` once
//!   and latches: nothing is commanded after it.
//! - [`Link::latch_estop`]: an e-stop that did not come through an actuation (`rig estop`
//!   straight to `rig-io`, or the instance's e-stop record at start). `$X` goes out now if the
//!   port is open, else at the next open; every open while latched sends `$X` again (the board
//!   may have been power-cycled meanwhile). [`Link::clear_estop`] ends it (`rig estop
//!   --clear`): duty 0, link test, streaming on, as at open.
//! - [`Link::poll_timers`]: the watchdogs. A frame whose actuation has not arrived by
//!   `actuation_deadline_us` after its receive time gets `$F,0` on its own (this is what stops
//!   the motor when the supervisor, controller or estimator dies). A board silent for
//!   `io_watchdog_ms` is made sure to hold duty 0 and is asked to stream again (a board that was
//!   reset powers up with streaming off).
//! - A board that was reset (its clock went back) or went silent may have lost the direction
//!   it was told: the link forgets it, so `$I` is sent again before the next non-zero duty. The
//!   frame after a reset carries `BOARD_RESET`, on which the supervisor disarms.
//! - [`Link::on_shutdown`]: duty 0, then streaming off.
//!
//! Commands are collected in an [`Outgoing`] (fixed buffer) which the caller writes with one
//! `write(2)` and then confirms with [`Link::written`]; only written commands count as sent
//! (the "last duty sent" the silent-board watchdog relies on must be what the board got).
//!
//! Nothing here allocates or panics, whatever the bytes and whatever the actuation values.

use rig_bus::msg::{measurement_flags, Actuation, Measurement, Stamp};
use rig_model::calibration::{AngleUnwrapper, MotorConfig};
use rig_model::config::SensorsConfig;
use rig_model::RigFile;

use crate::protocol::{parse_line, BoardLine, Command, FrameTracker, LineFramer, LinkCounters};

/// How often a silent board is asked to stream again, ns.
pub const STREAM_RETRY_NS: u64 = 1_000_000_000;

/// Most commands one [`Outgoing`] holds (`$F,0 $A $B,1` at open; `$I $F` per frame).
pub const OUT_COMMANDS: usize = 4;

/// Sent commands whose echo is still expected.
const ECHO_QUEUE: usize = 16;

/// The numbers [`Link`] works with, from the rig file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkParams {
    /// Board stream period, ms (for gap detection).
    pub period_ms: u32,
    /// Time from a frame's receive time by which its actuation must have arrived, ns.
    pub deadline_ns: u64,
    /// The board counts as silent after this long without a frame, ns.
    pub silent_ns: u64,
    /// An echo not seen this long after its command counts as missing, ns.
    pub echo_timeout_ns: u64,
    /// The rig's torque limit, N·m at the output (applied again here).
    pub torque_limit_nm: f64,
    /// Motor: torque ⇄ duty.
    pub motor: MotorConfig,
    /// Sensor calibration: counts → SI.
    pub sensors: SensorsConfig,
    /// More frames than this in one read are a stall (`safety.max_consecutive_deadline_misses`).
    pub stall_frames: u32,
}

impl LinkParams {
    /// From a rig file; refuses values that would make the watchdogs meaningless.
    pub fn from_rig(rig: &RigFile) -> Result<Self, String> {
        let p = LinkParams {
            period_ms: (rig.link.stream_period_us / 1000).max(1),
            deadline_ns: u64::from(rig.timing.actuation_deadline_us) * 1000,
            silent_ns: u64::from(rig.timing.io_watchdog_ms) * 1_000_000,
            echo_timeout_ns: u64::from(rig.link.echo_timeout_ms) * 1_000_000,
            torque_limit_nm: rig.safety.torque_limit_nm,
            motor: rig.motor,
            sensors: rig.sensors,
            stall_frames: rig.safety.max_consecutive_deadline_misses.max(1),
        };
        if p.deadline_ns == 0 {
            return Err("timing.actuation_deadline_us: must be > 0".into());
        }
        if p.silent_ns == 0 {
            return Err("timing.io_watchdog_ms: must be > 0".into());
        }
        if !(p.torque_limit_nm.is_finite() && p.torque_limit_nm >= 0.0) {
            return Err(format!(
                "safety.torque_limit_nm: must be finite and >= 0, got {}",
                p.torque_limit_nm
            ));
        }
        Ok(p)
    }

    /// The largest duty the torque limit allows, percent.
    pub fn max_duty(&self) -> u8 {
        self.motor.max_duty_within(self.torque_limit_nm)
    }
}

/// Commands to write, encoded back to back in a fixed buffer.
#[derive(Debug, Clone, Copy)]
pub struct Outgoing {
    buf: [u8; OUT_COMMANDS * crate::protocol::COMMAND_MAX_LEN],
    len: usize,
    cmds: [Command; OUT_COMMANDS],
    n: usize,
}

impl Default for Outgoing {
    fn default() -> Self {
        Self::new()
    }
}

impl Outgoing {
    /// Nothing to send.
    pub const fn new() -> Self {
        Self {
            buf: [0; OUT_COMMANDS * crate::protocol::COMMAND_MAX_LEN],
            len: 0,
            cmds: [Command::Stop; OUT_COMMANDS],
            n: 0,
        }
    }

    /// Appends a command; false (and nothing appended) when full.
    pub fn push(&mut self, cmd: Command) -> bool {
        if self.n >= OUT_COMMANDS {
            return false;
        }
        let n = cmd.encode(&mut self.buf[self.len..]);
        if n == 0 {
            return false;
        }
        self.len += n;
        self.cmds[self.n] = cmd;
        self.n += 1;
        true
    }

    /// The bytes for the wire.
    pub fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// The commands, in order.
    pub fn commands(&self) -> &[Command] {
        &self.cmds[..self.n]
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    pub fn clear(&mut self) {
        self.len = 0;
        self.n = 0;
    }
}

/// What [`Link`] counted (beyond the framer's [`LinkCounters`] and the [`FrameTracker`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Stream frames turned into measurements.
    pub frames: u64,
    /// Echo lines received.
    pub echoes: u64,
    /// Echoes that matched no command waiting for its echo.
    pub echo_mismatches: u64,
    /// Commands whose echo did not come within the echo timeout.
    pub echo_missing: u64,
    /// Answers to the link test (`$A,Feedback Control Of Robotic Gymnast`).
    pub identified: u64,
    /// Frames whose actuation did not arrive before the deadline (or never: superseded).
    pub deadline_misses: u64,
    /// Of `deadline_misses`: frames a newer frame replaced before their deadline was checked
    /// (two frames in one read: `rig-io` was late reading the port, or the board sent them back
    /// to back).
    pub superseded: u64,
    /// Of `deadline_misses`: frames whose deadline passed with no actuation.
    pub answer_timeouts: u64,
    /// Actuations for the frame that had just missed its deadline (late, not lost).
    pub late_actuations: u64,
    /// `$F,0` the watchdogs sent on their own.
    pub watchdog_zero: u64,
    /// Of `watchdog_zero`: those that took non-zero (or unknown) duty away.
    pub watchdog_cuts: u64,
    /// Actuations ignored: for another frame than the pending one, or after its deadline.
    pub stale_actuations: u64,
    /// Actuations whose torque was beyond the limit (or not finite) and was limited here.
    pub limited: u64,
    /// Board time wrapped around u32::MAX.
    pub time_wraps: u64,
    /// Board time went backwards (board reset).
    pub board_resets: u64,
    /// `$X` echoes: the board confirmed the e-stop.
    pub estop_echoes: u64,
    /// Commands written to the board.
    pub commands_sent: u64,
}

/// What [`Link::on_actuation`] made of an actuation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// Commands for the pending frame are in the [`Outgoing`]; `t_rx_ns` is that frame's.
    Commanded { seq: u64, t_rx_ns: u64 },
    /// `$X` is in the [`Outgoing`].
    EStop,
    /// Not for the pending frame, or too late, or after the e-stop: nothing to send.
    Ignored,
}

/// What [`Link::poll_timers`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TimerEvents {
    /// The pending frame's deadline passed: `Some(seq)`.
    pub deadline_missed: Option<u64>,
    /// The watchdog took non-zero (or unknown) duty away.
    pub cut: bool,
    /// The board just went silent (no frame for `silent_ns`).
    pub went_silent: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Pending {
    seq: u64,
    t_rx_ns: u64,
    deadline_ns: u64,
}

/// Board milliseconds (u32, wraps after 49.7 days) to a 64-bit count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct BoardClock {
    last: Option<u32>,
    high: u64,
}

impl BoardClock {
    /// (unwrapped ms, wrapped just now, time went back).
    fn on_frame(&mut self, t: u32) -> (u64, bool, bool) {
        let (mut wrapped, mut reset) = (false, false);
        if let Some(last) = self.last {
            // Same rule as FrameTracker: a forward step is < 2^31 ms; anything else is the
            // board restarting its clock.
            if t.wrapping_sub(last) >= 1 << 31 {
                reset = true;
                self.high = 0;
            } else if t < last {
                wrapped = true;
                self.high = self.high.wrapping_add(1 << 32);
            }
        }
        self.last = Some(t);
        (self.high | u64::from(t), wrapped, reset)
    }
}

/// Fixed-capacity FIFO of commands waiting for their echo.
#[derive(Debug, Clone, Copy)]
struct EchoQueue {
    cmds: [(Command, u64); ECHO_QUEUE],
    start: usize,
    len: usize,
}

impl EchoQueue {
    const fn new() -> Self {
        Self {
            cmds: [(Command::Stop, 0); ECHO_QUEUE],
            start: 0,
            len: 0,
        }
    }

    fn get(&self, i: usize) -> (Command, u64) {
        self.cmds[(self.start + i) % ECHO_QUEUE]
    }

    fn pop(&mut self) {
        if self.len > 0 {
            self.start = (self.start + 1) % ECHO_QUEUE;
            self.len -= 1;
        }
    }

    /// Adds a command; when full the oldest is forgotten (returns true then).
    fn push(&mut self, cmd: Command, t: u64) -> bool {
        let dropped = self.len == ECHO_QUEUE;
        if dropped {
            self.pop();
        }
        self.cmds[(self.start + self.len) % ECHO_QUEUE] = (cmd, t);
        self.len += 1;
        dropped
    }

    /// Matches an echo: drops every entry up to and including the first equal one; returns
    /// (matched, entries skipped before it). Unmatched: the queue is left as it was.
    fn take(&mut self, cmd: Command) -> (bool, u64) {
        let Some(i) = (0..self.len).find(|&i| self.get(i).0 == cmd) else {
            return (false, 0);
        };
        for _ in 0..=i {
            self.pop();
        }
        (true, i as u64)
    }

    /// Drops entries sent before `t`; returns how many.
    fn expire(&mut self, t: u64) -> u64 {
        let mut n = 0;
        while self.len > 0 && self.get(0).1 < t {
            self.pop();
            n += 1;
        }
        n
    }

    fn clear(&mut self) {
        self.start = 0;
        self.len = 0;
    }
}

/// The PC side of the board link: see the module docs.
#[derive(Debug, Clone)]
pub struct Link {
    p: LinkParams,
    framer: LineFramer,
    tracker: FrameTracker,
    clock: BoardClock,
    theta_unwrap: AngleUnwrapper,
    seq: u64,
    /// The next frame is the first since start, reopen or silence.
    first: bool,
    pending: Option<Pending>,
    /// The newest frame that missed its deadline (0: none), to tell late actuations.
    last_missed_seq: u64,
    open: bool,
    opened_ns: u64,
    last_frame_ns: Option<u64>,
    silent: bool,
    next_stream_retry_ns: u64,
    /// Last duty and direction written (None: unknown, e.g. right after opening).
    last_duty: Option<u8>,
    last_dir: Option<bool>,
    /// An e-stop was asked for: `$X` goes out once, then nothing.
    estop: bool,
    estop_sent: bool,
    /// The board echoed `$X`.
    estop_confirmed: bool,
    echoes: EchoQueue,
    c: Counters,
}

impl Link {
    /// A link that is not open yet.
    pub fn new(p: LinkParams) -> Self {
        Self {
            tracker: FrameTracker::new(p.period_ms),
            p,
            framer: LineFramer::new(),
            clock: BoardClock::default(),
            theta_unwrap: AngleUnwrapper::new(),
            seq: 0,
            first: true,
            pending: None,
            last_missed_seq: 0,
            open: false,
            opened_ns: 0,
            last_frame_ns: None,
            silent: true,
            next_stream_retry_ns: 0,
            last_duty: None,
            last_dir: None,
            estop: false,
            estop_sent: false,
            estop_confirmed: false,
            echoes: EchoQueue::new(),
            c: Counters::default(),
        }
    }

    pub fn params(&self) -> &LinkParams {
        &self.p
    }

    /// The port was opened at `now`: start afresh (partial lines, board time, angle unwrapping)
    /// and queue duty 0 first, then a link test, then streaming on.
    pub fn on_open(&mut self, now: u64, out: &mut Outgoing) {
        self.framer.reset();
        self.tracker.reset();
        self.clock = BoardClock::default();
        self.first = true;
        self.open_at(now);
        self.last_frame_ns = None;
        self.silent = true;
        if self.estop {
            // Latched: nothing but `$X` (again: the board may have been power-cycled).
            out.push(Command::Stop);
            return;
        }
        out.push(Command::Duty(0));
        out.push(Command::LinkTest);
        out.push(Command::Stream(true));
    }

    /// The port was taken over at `now` from another `rig-io` that stopped working it (a hot
    /// standby's takeover, docs/STANDBY.md), `last` being the newest measurement it
    /// published. Nothing is queued: the board holds the duty of a fresh command, and duty 0
    /// here would be the very gap the takeover exists to avoid. The link continues where the
    /// other left off: frames numbered on from `last.stamp.seq`, θ in the same revolution,
    /// board time and gap detection from `last`'s board time, no `FIRST` flag (the estimator
    /// keeps its state). What the other sent is unknown: the direction is sent again before
    /// the next non-zero duty, and echoes of its commands count as mismatches. A latched
    /// e-stop queues `$X`.
    pub fn on_takeover(&mut self, now: u64, last: &Measurement, out: &mut Outgoing) {
        self.framer.reset();
        self.tracker.reset();
        let _ = self.tracker.on_frame(last.t_board_ms);
        // The board's 64-bit time of `last`: its wrap count comes back with its next frame.
        let total_ms = (last.t_board_s * 1e3).round().max(0.0) as u64;
        self.clock = BoardClock {
            last: Some(last.t_board_ms),
            high: total_ms & !0xffff_ffff,
        };
        // The wrapped reading of `last` gives the unwrapper its history; the turns make its
        // output `last.theta` again.
        self.theta_unwrap.reset();
        let wrapped = self.p.sensors.passive_pot.counts_to_angle(last.theta_raw);
        let here = self.theta_unwrap.unwrap(wrapped);
        let turns = ((last.theta - here) / core::f64::consts::TAU).round();
        if turns.is_finite() {
            self.theta_unwrap.shift_turns(turns as i64);
        }
        self.seq = last.stamp.seq;
        self.first = false;
        self.last_missed_seq = 0;
        self.open_at(now);
        self.last_frame_ns = Some(last.stamp.t_rx_ns);
        self.silent = false;
        if self.estop {
            out.push(Command::Stop);
        }
    }

    /// What any open, fresh or taken over, starts from: nothing pending, and nothing known of
    /// what the board was told (it may have been power-cycled, or driven by another process).
    fn open_at(&mut self, now: u64) {
        self.pending = None;
        self.open = true;
        self.opened_ns = now;
        self.next_stream_retry_ns = now.saturating_add(STREAM_RETRY_NS);
        self.last_duty = None;
        self.last_dir = None;
        self.echoes.clear();
    }

    /// Latches the e-stop from outside the actuation path. Queues `$X` if the port is open
    /// (else [`Link::on_open`] sends it). Returns true if something was queued.
    pub fn latch_estop(&mut self, out: &mut Outgoing) -> bool {
        self.estop = true;
        self.pending = None;
        if self.open && !self.estop_sent {
            return out.push(Command::Stop);
        }
        false
    }

    /// Ends a latched e-stop (the operator cleared it after power-cycling the board): queues
    /// what an open queues — duty 0, the link test, streaming on — so a fresh board streams
    /// again. Returns true if it was latched.
    pub fn clear_estop(&mut self, now: u64, out: &mut Outgoing) -> bool {
        if !self.estop {
            return false;
        }
        self.estop = false;
        self.estop_sent = false;
        self.estop_confirmed = false;
        if self.open {
            // A power-cycled board is a new board: start as at an open.
            self.on_open(now, out);
        }
        true
    }

    /// The port was lost or closed.
    pub fn on_close(&mut self) {
        self.open = false;
        self.pending = None;
        self.framer.reset();
        self.silent = true;
        self.first = true;
        self.last_duty = None;
        self.last_dir = None;
        self.echoes.clear();
        // A latched e-stop is sent again at the next open.
        self.estop_sent = false;
        self.estop_confirmed = false;
    }

    /// Bytes read from the port, the read having returned at `t_rx_ns`. Calls `on_measurement`
    /// for every stream frame they complete, in order.
    pub fn on_bytes(
        &mut self,
        bytes: &[u8],
        t_rx_ns: u64,
        mut on_measurement: impl FnMut(&Measurement),
    ) {
        // Frames that queued up while nobody read the port arrive in one read.
        let mut frames_in_read = 0u32;
        for &b in bytes {
            let Some(line) = self.framer.push_byte(b) else {
                continue;
            };
            match parse_line(line) {
                Ok(BoardLine::Stream {
                    t_ms,
                    theta_raw,
                    phi_raw,
                    tau_raw,
                }) => {
                    let mut m = self.frame(t_ms, theta_raw, phi_raw, tau_raw, t_rx_ns);
                    frames_in_read += 1;
                    if frames_in_read > self.p.stall_frames {
                        m.flags |= measurement_flags::STALLED;
                    }
                    on_measurement(&m);
                }
                Ok(BoardLine::Echo(cmd)) => {
                    self.c.echoes += 1;
                    if cmd == Command::Stop {
                        self.c.estop_echoes += 1;
                        self.estop_confirmed = true;
                    }
                    let (matched, skipped) = self.echoes.take(cmd);
                    if matched {
                        self.c.echo_missing += skipped;
                    } else {
                        self.c.echo_mismatches += 1;
                    }
                }
                Ok(BoardLine::Identify) => self.c.identified += 1,
                Err(e) => self.framer.counters_mut().count_error(&e),
            }
        }
    }

    fn frame(
        &mut self,
        t_ms: u32,
        theta_raw: u16,
        phi_raw: i32,
        tau_raw: u16,
        t_rx: u64,
    ) -> Measurement {
        let missing = self.tracker.on_frame(t_ms).map_or(0, |s| s.missing);
        let prev_board_ms = self.clock.last;
        let (ms, wrapped, mut reset) = self.clock.on_frame(t_ms);
        if let (Some(prev), Some(prev_rx)) = (prev_board_ms, self.last_frame_ns) {
            // A board that reset soon after power-up counts from 0 to past its old time while
            // silent: its clock went back although its stamps did not. Seen as more wall time
            // passing than board time, by more than the silence time-out, across a silence
            // this link declared (a late reader of queued frames declares none: it reads them
            // before its timers run). The very next frame (one stream period on) is the same
            // board's, delivered late: a board or a tty worker held off while this link's timer
            // ran (a reset board's clock lands on exactly that millisecond only by chance).
            let board_ms = u64::from(t_ms.wrapping_sub(prev));
            let wall_ms = t_rx.saturating_sub(prev_rx) / 1_000_000;
            let silent_ms = self.p.silent_ns / 1_000_000;
            let next_frame = board_ms == u64::from(self.p.period_ms);
            if !reset
                && self.silent
                && !next_frame
                && board_ms < 1 << 31
                && wall_ms > board_ms + silent_ms
            {
                reset = true;
            }
        }
        let mut flags = 0;
        if missing > 0 {
            flags |= measurement_flags::GAP;
        }
        if wrapped {
            flags |= measurement_flags::TIME_WRAP;
            self.c.time_wraps += 1;
        }
        if reset {
            self.c.board_resets += 1;
            flags |= measurement_flags::BOARD_RESET;
            // A board that powered up holds duty 0 and its power-up direction, whatever it
            // was told before: tell it again before the next non-zero duty.
            self.last_dir = None;
            self.last_duty = None;
        }
        // A reset board is a new link as far as the estimator is concerned.
        if self.first || reset {
            flags |= measurement_flags::FIRST;
            self.theta_unwrap.reset();
        }
        self.first = false;
        let s = &self.p.sensors;
        // The pot wraps once per revolution (at θ = −π/2 for the gymnast): unwrapped here so
        // θ is continuous from the first frame on.
        let theta = self
            .theta_unwrap
            .unwrap(s.passive_pot.counts_to_angle(theta_raw));
        let phi = s.active_encoder.edges_to_angle(phi_raw);
        // A unipolar current sense gives |τ|; its sign is the direction the motor was told.
        let tau = s
            .current
            .counts_to_torque(tau_raw, self.last_dir.unwrap_or(true));
        if self.pending.is_some() {
            // A newer frame came before the older one was answered (or timed out): missed.
            self.c.deadline_misses += 1;
            self.c.superseded += 1;
            self.last_missed_seq = self.pending.map_or(0, |p| p.seq);
        }
        self.seq += 1;
        self.c.frames += 1;
        self.pending = Some(Pending {
            seq: self.seq,
            t_rx_ns: t_rx,
            deadline_ns: t_rx.saturating_add(self.p.deadline_ns),
        });
        self.last_frame_ns = Some(t_rx);
        self.silent = false;
        Measurement {
            stamp: Stamp {
                seq: self.seq,
                t_rx_ns: t_rx,
            },
            t_board_s: ms as f64 * 1e-3,
            theta,
            phi,
            tau_measured: tau,
            t_board_ms: t_ms,
            theta_raw,
            tau_raw,
            phi_raw,
            missed_frames: missing,
            flags,
            _pad: 0,
        }
    }

    /// An actuation arrived at `now`. Only the one for the pending frame, before its deadline,
    /// is acted upon.
    pub fn on_actuation(&mut self, a: &Actuation, now: u64, out: &mut Outgoing) -> Answer {
        let late = (self.last_missed_seq != 0 && a.stamp.seq == self.last_missed_seq)
            || self
                .pending
                .is_some_and(|p| p.seq == a.stamp.seq && now > p.deadline_ns);
        if late {
            self.c.late_actuations += 1;
        }
        let Some(p) = self.pending else {
            self.c.stale_actuations += 1;
            return Answer::Ignored;
        };
        if a.stamp.seq != p.seq || now > p.deadline_ns {
            // Older frame (or a different rig-io's numbering), or too late to be of use: the
            // watchdog answers this frame.
            self.c.stale_actuations += 1;
            return Answer::Ignored;
        }
        self.pending = None;
        if self.estop {
            return Answer::Ignored;
        }
        if a.estop != 0 {
            self.estop = true;
            out.push(Command::Stop);
            return Answer::EStop;
        }
        let lim = self.p.torque_limit_nm;
        let tau = if a.armed == 0 {
            0.0
        } else if !a.tau.is_finite() {
            self.c.limited += 1;
            0.0
        } else if a.tau.abs() > lim {
            self.c.limited += 1;
            a.tau.clamp(-lim, lim)
        } else {
            a.tau
        };
        // Rounded toward zero at the limit: the nearest duty step could be above it.
        let cmd = self.p.motor.torque_to_command_within(tau, lim);
        // Direction only when it changes, and not for duty 0 (it moves nothing).
        if cmd.duty_percent > 0 && self.last_dir != Some(cmd.positive) {
            out.push(Command::Direction(cmd.positive));
        }
        out.push(Command::Duty(cmd.duty_percent));
        Answer::Commanded {
            seq: p.seq,
            t_rx_ns: p.t_rx_ns,
        }
    }

    /// The watchdogs, at `now`; queues what they send.
    pub fn poll_timers(&mut self, now: u64, out: &mut Outgoing) -> TimerEvents {
        let mut ev = TimerEvents::default();
        let missing = self
            .echoes
            .expire(now.saturating_sub(self.p.echo_timeout_ns));
        self.c.echo_missing += missing;
        if let Some(p) = self.pending {
            if now >= p.deadline_ns {
                self.pending = None;
                self.last_missed_seq = p.seq;
                self.c.deadline_misses += 1;
                self.c.answer_timeouts += 1;
                ev.deadline_missed = Some(p.seq);
                if !self.estop {
                    ev.cut |= self.zero(out);
                }
            }
        }
        if self.open && !self.estop {
            let since = self.last_frame_ns.unwrap_or(self.opened_ns);
            if now >= since.saturating_add(self.p.silent_ns) {
                if !self.silent {
                    self.silent = true;
                    self.first = true;
                    ev.went_silent = true;
                    // It may have reset while silent: the direction it holds is unknown.
                    self.last_dir = None;
                    // A board that reset streams nothing until told: ask at once, not at the
                    // next retry (up to a second later).
                    self.next_stream_retry_ns = now;
                }
                if self.last_duty != Some(0) && !out.commands().contains(&Command::Duty(0)) {
                    ev.cut |= self.zero(out);
                }
                if now >= self.next_stream_retry_ns {
                    // A board that was reset streams nothing until told again.
                    self.next_stream_retry_ns = now.saturating_add(STREAM_RETRY_NS);
                    out.push(Command::Stream(true));
                }
            }
        }
        ev
    }

    /// Queues a watchdog `$F,0`; true when it takes non-zero or unknown duty away.
    fn zero(&mut self, out: &mut Outgoing) -> bool {
        out.push(Command::Duty(0));
        self.c.watchdog_zero += 1;
        let cut = self.last_duty != Some(0);
        if cut {
            self.c.watchdog_cuts += 1;
        }
        cut
    }

    /// The earliest time [`Link::poll_timers`] has something to do.
    pub fn next_deadline_ns(&self) -> Option<u64> {
        let mut t = self.pending.map(|p| p.deadline_ns);
        if self.open && !self.estop {
            let check = self
                .last_frame_ns
                .unwrap_or(self.opened_ns)
                .saturating_add(self.p.silent_ns);
            // Silent with duty 0 held, only the streaming retry is left to do; otherwise the
            // silence check (already past when zero duty is still owed).
            let silence = if self.silent && self.last_duty == Some(0) {
                self.next_stream_retry_ns
            } else {
                check
            };
            t = Some(t.map_or(silence, |t| t.min(silence)));
        }
        t
    }

    /// Duty 0, then streaming off (not after an e-stop: the board takes nothing any more).
    pub fn on_shutdown(&mut self, out: &mut Outgoing) {
        self.pending = None;
        if self.estop {
            return;
        }
        out.push(Command::Duty(0));
        out.push(Command::Stream(false));
    }

    /// `out` was written to the port at `now` (`ok` = completely): what the board now holds.
    pub fn written(&mut self, out: &Outgoing, now: u64, ok: bool) {
        if out.is_empty() {
            return;
        }
        if !ok {
            // The board may have got part of it: nothing is known any more, so the silent-board
            // watchdog keeps owing duty 0.
            self.last_duty = None;
            self.last_dir = None;
            return;
        }
        for &cmd in out.commands() {
            self.c.commands_sent += 1;
            match cmd {
                Command::Duty(d) => self.last_duty = Some(d),
                Command::Direction(d) => self.last_dir = Some(d),
                Command::Stop => {
                    self.estop_sent = true;
                    self.last_duty = Some(0);
                }
                Command::LinkTest | Command::Stream(_) => {}
            }
            // The link test is answered by the identify line, not an echo.
            if cmd != Command::LinkTest && self.echoes.push(cmd, now) {
                self.c.echo_missing += 1;
            }
        }
    }

    /// Whether frames are arriving (port open and the board not silent).
    pub fn link_up(&self) -> bool {
        self.open && !self.silent
    }

    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Whether the e-stop latched.
    pub fn estopped(&self) -> bool {
        self.estop
    }

    /// Whether `$X` was written.
    pub fn estop_sent(&self) -> bool {
        self.estop_sent
    }

    /// Where the e-stop stands, as an `io_estop` code of `rig/io/status`.
    pub fn estop_code(&self) -> u8 {
        use rig_bus::msg::io_estop;
        match (self.estop, self.estop_sent, self.estop_confirmed) {
            (false, _, _) => io_estop::NONE,
            (true, false, _) => io_estop::PENDING,
            (true, true, false) => io_estop::SENT,
            (true, true, true) => io_estop::CONFIRMED,
        }
    }

    /// Sequence number of the newest frame (0 before the first).
    pub fn last_seq(&self) -> u64 {
        self.seq
    }

    /// Last duty written, if known.
    pub fn last_duty(&self) -> Option<u8> {
        self.last_duty
    }

    /// Last direction written, if known.
    pub fn last_direction(&self) -> Option<bool> {
        self.last_dir
    }

    pub fn counters(&self) -> &Counters {
        &self.c
    }

    /// The framer's counters (lines, malformed, garbage, …).
    pub fn link_counters(&self) -> &LinkCounters {
        self.framer.counters()
    }

    /// The frame tracker (missing frames, duplicates, …).
    pub fn tracker(&self) -> &FrameTracker {
        &self.tracker
    }
}

#[cfg(test)]
mod tests;
