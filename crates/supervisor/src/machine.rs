//! The arm/disarm state machine.
//!
//! Three states — disarmed, armed, e-stopped (latched) — and a reason code for every
//! transition and every refusal. Per frame, the supervisor turns the controller's command for
//! that frame into an [`Actuation`] (torque limited, zero unless armed); if no command for the
//! frame arrives by its deadline, it sends zero torque for that frame and counts a miss.
//! Time is CLOCK_MONOTONIC ns passed in by the caller, so tests control the clock.

use core::fmt;
use rig_bus::msg::{
    arm_state, lifecycle_event, measurement_flags, operator, output_flags, reason, Actuation,
    Command, Heartbeat, Lifecycle, Measurement, OperatorRequest, ProcessKind, SafetyEvent, Stamp,
    State, Text,
};
use rig_bus::stall::SeqJump;
use rig_model::config::{SafetyConfig, MAX_MISS_WINDOW_FRAMES};
use rig_model::RigFile;

/// Most events one call can emit (more is a bug; extra ones are dropped and counted).
const OUTBOX: usize = 8;
/// Processes are indexed by their [`ProcessKind`] code.
const KINDS: usize = 8;
/// Instances per process kind (hot standby: two).
const REPLICAS: usize = 2;
/// Operator requests remembered by id, to repeat their answers ([`Supervisor::on_operator`]).
const RECENT_REQUESTS: usize = 4;

/// Everything the supervisor needs from the rig file, in the units it works in.
#[derive(Debug, Clone)]
pub struct Limits {
    /// N·m.
    pub torque_limit_nm: f64,
    /// |passive angle| at or beyond which it disarms, rad (None: no stops).
    pub stop_trip_rad: Option<f64>,
    pub stale_measurement_ns: u64,
    pub stale_state_ns: u64,
    pub heartbeat_timeout_ns: u64,
    /// After t_rx, by when the command for the frame must have arrived, ns.
    pub command_deadline_ns: u64,
    pub max_consecutive_misses: u32,
    /// Disarm when more than `max_misses_in_window` of the last `miss_window` frames missed.
    pub miss_window: u32,
    pub max_misses_in_window: u32,
    /// A jump of more frames than this in the measurements (or a flagged output of the
    /// estimator or controller) is a stall.
    pub stall_frames: u32,
    /// The supervisor's own loop standing still longer than this is a stall, ns (None: not
    /// judged by the wall clock, as in lock-step, where the plant waits too).
    pub stall_gap_ns: Option<u64>,
    pub auto_rearm: bool,
    /// Required processes by [`ProcessKind`] code.
    pub required: [bool; KINDS],
    /// For the arm envelope check.
    pub safety: SafetyConfig,
}

impl Limits {
    pub fn from_rig(rig: &RigFile) -> Self {
        let s = &rig.safety;
        let mut required = [false; KINDS];
        for p in &s.required_processes {
            required[rig_bus::process::kind_of(*p) as usize] = true;
        }
        // The supervisor itself is obviously alive when it runs.
        required[ProcessKind::Supervisor as usize] = false;
        Self {
            torque_limit_nm: s.torque_limit_nm,
            stop_trip_rad: s.stop_trip_rad(),
            stale_measurement_ns: s.stale_measurement_ms as u64 * 1_000_000,
            stale_state_ns: s.stale_state_ms as u64 * 1_000_000,
            heartbeat_timeout_ns: rig.timing.heartbeat_timeout_ms as u64 * 1_000_000,
            // Leave rig-io a fifth of its deadline to write the bytes.
            command_deadline_ns: rig.timing.actuation_deadline_us as u64 * 800,
            max_consecutive_misses: s.max_consecutive_deadline_misses.max(1),
            miss_window: s.miss_window_frames.clamp(1, MAX_MISS_WINDOW_FRAMES),
            max_misses_in_window: s.max_misses_in_window,
            stall_frames: s.max_consecutive_deadline_misses.max(1),
            stall_gap_ns: Some(
                u64::from(s.max_consecutive_deadline_misses.max(1))
                    * u64::from(rig.link.stream_period_us)
                    * 1000,
            ),
            auto_rearm: s.auto_rearm,
            required,
            safety: s.clone(),
        }
    }
}

/// Counters for status and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub frames: u64,
    pub commands: u64,
    pub misses: u64,
    pub limited: u64,
    pub arms: u64,
    pub disarms: u64,
    pub refusals: u64,
    pub dropped_events: u64,
}

/// The words of an event's detail, with the numbers they quote: `Copy` and allocation-free,
/// so the per-cycle checks can carry a reason around; the text is written (into the event's
/// fixed-size [`Text`], on the stack) only when an event is made.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Detail {
    /// Fixed words ("" for none).
    Fixed(&'static str),
    /// The newest measurement is this old, ns.
    MeasurementAge(u64),
    /// The newest state estimate is this old, ns.
    StateAge(u64),
    /// No heartbeat ever from this [`ProcessKind`] code.
    NoHeartbeat(u8),
    /// The newest heartbeat of this [`ProcessKind`] code is `age_ns` old.
    HeartbeatAge { kind: u8, age_ns: u64 },
    /// A required process came back with another pid.
    Restarted {
        kind: u8,
        old_pid: u32,
        new_pid: u32,
    },
    /// |passive angle| at or beyond the trip angle, rad.
    MechanicalStop { theta_abs: f64, trip: f64 },
    /// This many frames in a row missed their command; `who` produced no output.
    ConsecutiveMisses { frames: u32, who: &'static str },
    /// The last frames missed their command (refusing to arm).
    RecentMisses(u32),
    /// More than the allowed share of the last frames had no fresh command.
    WindowMisses { misses: u32, window: u32 },
    /// `who` stood still: the frames it consumed jumped by `skipped`.
    Stalled { who: &'static str, skipped: u64 },
    /// The supervisor's own loop stood still this long, ns.
    LoopGap(u64),
    /// `rig up` killed this [`ProcessKind`] code as hung.
    Hung(u8),
    /// The board's clock went back at this frame.
    BoardReset { seq: u64, t_board_ms: u32 },
    /// The state estimate is outside the arm envelope.
    OutsideEnvelope {
        theta: f64,
        theta_dot: f64,
        phi_dot: f64,
    },
    /// An operator request code it does not know.
    UnknownRequest(u8),
    /// The standby peer's answer said disarmed, for this [`reason`] code.
    Peer(u8),
}

fn kind_name(code: u8) -> &'static str {
    ProcessKind::from_code(code).map_or("?", |k| k.name())
}

impl fmt::Display for Detail {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ms = |ns: u64| ns as f64 / 1e6;
        match *self {
            Detail::Fixed(s) => f.write_str(s),
            Detail::MeasurementAge(ns) => write!(f, "newest measurement {:.1} ms old", ms(ns)),
            Detail::StateAge(ns) => write!(f, "newest state {:.1} ms old", ms(ns)),
            Detail::NoHeartbeat(kind) => write!(f, "no heartbeat from {}", kind_name(kind)),
            Detail::HeartbeatAge { kind, age_ns } => {
                write!(f, "{} heartbeat {:.0} ms old", kind_name(kind), ms(age_ns))
            }
            Detail::Restarted {
                kind,
                old_pid,
                new_pid,
            } => write!(
                f,
                "{} restarted (pid {old_pid} -> {new_pid})",
                kind_name(kind)
            ),
            Detail::MechanicalStop { theta_abs, trip } => {
                write!(f, "|theta| = {theta_abs:.3} rad >= {trip:.3} rad")
            }
            Detail::ConsecutiveMisses { frames, who } => write!(
                f,
                "{frames} consecutive frames without a command (no {who} output)"
            ),
            Detail::RecentMisses(frames) => {
                write!(f, "no command for the last {frames} frame(s)")
            }
            Detail::WindowMisses { misses, window } => write!(
                f,
                "{misses} of the last {window} frames without a fresh command"
            ),
            Detail::Stalled { who, skipped } => {
                write!(f, "{who} stood still: woke {skipped} frames later")
            }
            Detail::Hung(kind) => write!(f, "{} hung: rig up killed it", kind_name(kind)),
            Detail::LoopGap(ns) => {
                write!(f, "supervisor stood still for {:.1} ms", ms(ns))
            }
            Detail::BoardReset { seq, t_board_ms } => write!(
                f,
                "board clock went back to {t_board_ms} ms at frame {seq}: the board was reset"
            ),
            Detail::OutsideEnvelope {
                theta,
                theta_dot,
                phi_dot,
            } => write!(
                f,
                "theta {theta:.3} rad, rates {theta_dot:.2}/{phi_dot:.2} rad/s"
            ),
            Detail::UnknownRequest(code) => write!(f, "unknown request code {code}"),
            Detail::Peer(why) => write!(f, "its answer: {}", reason::name(why)),
        }
    }
}

/// A reason to disarm or to refuse arming: a [`reason`] code and its detail.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Refusal {
    reason: u8,
    detail: Detail,
}

impl Refusal {
    fn new(reason: u8, detail: Detail) -> Self {
        Self { reason, detail }
    }
}

/// Room for a detail's text before it goes into the event's [`Text`] (which keeps fewer bytes
/// and cuts at a character boundary itself, so what it keeps does not depend on this size).
const DETAIL_ROOM: usize = 128;

/// A stack buffer that keeps the first bytes written to it, cut at a character boundary.
struct DetailBuf {
    bytes: [u8; DETAIL_ROOM],
    len: usize,
    full: bool,
}

impl DetailBuf {
    fn new() -> Self {
        Self {
            bytes: [0; DETAIL_ROOM],
            len: 0,
            full: false,
        }
    }
    fn as_str(&self) -> &str {
        // Only whole characters are ever copied in.
        core::str::from_utf8(&self.bytes[..self.len]).unwrap_or("")
    }
}

impl fmt::Write for DetailBuf {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        if self.full {
            return Ok(());
        }
        let mut end = s.len().min(DETAIL_ROOM - self.len);
        if end < s.len() {
            self.full = true;
            while !s.is_char_boundary(end) {
                end -= 1;
            }
        }
        self.bytes[self.len..self.len + end].copy_from_slice(&s.as_bytes()[..end]);
        self.len += end;
        Ok(())
    }
}

/// The event text of a detail, written without allocating.
fn detail_text(detail: Detail) -> DetailBuf {
    let mut buf = DetailBuf::new();
    let _ = fmt::write(&mut buf, format_args!("{detail}"));
    buf
}

const NO_DETAIL: Detail = Detail::Fixed("");

/// Reasons after which the supervisor never re-arms by itself, whatever `auto_rearm` says:
/// each is a fault a person must look at (a pendulum on its stops, a non-finite value, a
/// board that reset, a process that stood still, an e-stop).
fn blocks_auto_rearm(why: u8) -> bool {
    matches!(
        why,
        reason::MECHANICAL_STOP
            | reason::NON_FINITE
            | reason::BOARD_RESET
            | reason::STALL
            | reason::ESTOP
            // The peer's reason is the peer's to clear: `rig arm` arms both again.
            | reason::PEER_DISARMED
    )
}

/// Warm peer answers in a row that say disarmed while this supervisor is armed, before it
/// follows (when the peer never said armed in between): an arm both took, one a frame or two
/// after the other, passes; an arm the peer refused does not.
pub const PEER_DISAGREE_FRAMES: u32 = 3;

/// Words of a [`MissWindow`].
const WINDOW_WORDS: usize = MAX_MISS_WINDOW_FRAMES as usize / 64;

/// The outcome (fresh command or miss) of the last `len` frames, in a fixed bit set.
#[derive(Debug, Clone, Copy)]
struct MissWindow {
    bits: [u64; WINDOW_WORDS],
    len: u32,
    pos: u32,
    misses: u32,
}

impl MissWindow {
    fn new(len: u32) -> Self {
        Self {
            bits: [0; WINDOW_WORDS],
            len: len.clamp(1, MAX_MISS_WINDOW_FRAMES),
            pos: 0,
            misses: 0,
        }
    }

    /// Records one frame; returns the misses now in the window.
    fn push(&mut self, miss: bool) -> u32 {
        let (w, b) = ((self.pos / 64) as usize, self.pos % 64);
        let old = (self.bits[w] >> b) & 1 == 1;
        if old {
            self.misses -= 1;
        }
        if miss {
            self.bits[w] |= 1 << b;
            self.misses += 1;
        } else {
            self.bits[w] &= !(1 << b);
        }
        self.pos = (self.pos + 1) % self.len;
        self.misses
    }

    fn clear(&mut self) {
        *self = Self::new(self.len);
    }
}
const STATE_NOT_FINITE: Detail = Detail::Fixed("state estimate not finite");

/// The state machine.
pub struct Supervisor {
    limits: Limits,
    state: u8,
    /// The operator wants it armed (cleared by disarm/e-stop); auto re-arm needs it.
    intent_armed: bool,
    last_reason: u8,
    last_meas: Option<Measurement>,
    last_state: Option<State>,
    pending: Option<Stamp>,
    pending_deadline_ns: u64,
    consecutive_misses: u32,
    window: MissWindow,
    meas_seq: SeqJump,
    last_tick_ns: u64,
    /// The first fault since the operator's last arm after which auto re-arm is not allowed.
    rearm_block: Option<u8>,
    /// An e-stop record exists in the instance (the process keeps this up to date).
    estop_recorded: bool,
    /// Newest heartbeat time and pid per process kind and instance (standby pairs: two).
    heartbeat_ns: [[u64; REPLICAS]; KINDS],
    heartbeat_pid: [[u32; REPLICAS]; KINDS],
    /// A warm peer supervisor runs (`rig up --standby`): a stall of this one's own is not a
    /// fault of the stack (the peer kept the frames going), see [`Supervisor::take_own_stall`].
    peer_live: bool,
    own_stall: bool,
    /// The peer's last warm answer said armed ([`Supervisor::on_peer_answer`]).
    peer_was_armed: bool,
    /// The peer's warm answers in a row that said disarmed while this one was armed.
    peer_disarmed_run: u32,
    /// The last few requests answered, by id, newest at `recent_next - 1`. `rig arm` re-sends
    /// until both supervisors of a standby pair answered: the one that answered must repeat
    /// its answer, not act again, even with another request in between (a `rig disarm`).
    recent_requests: [(u64, SafetyEvent); RECENT_REQUESTS],
    recent_next: usize,
    counters: Counters,
    out_actuation: Option<Actuation>,
    out_events: [SafetyEvent; OUTBOX],
    out_len: usize,
}

fn finite(xs: &[f64]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

impl Supervisor {
    pub fn new(limits: Limits) -> Self {
        let (window, stall_frames) = (limits.miss_window, limits.stall_frames);
        Self {
            limits,
            state: arm_state::DISARMED,
            intent_armed: false,
            last_reason: reason::STARTUP,
            last_meas: None,
            last_state: None,
            pending: None,
            pending_deadline_ns: 0,
            consecutive_misses: 0,
            window: MissWindow::new(window),
            meas_seq: SeqJump::new(stall_frames),
            last_tick_ns: 0,
            rearm_block: None,
            estop_recorded: false,
            heartbeat_ns: [[0; REPLICAS]; KINDS],
            heartbeat_pid: [[0; REPLICAS]; KINDS],
            peer_live: false,
            own_stall: false,
            peer_was_armed: false,
            peer_disarmed_run: 0,
            recent_requests: [(0, SafetyEvent::default()); RECENT_REQUESTS],
            recent_next: 0,
            counters: Counters::default(),
            out_actuation: None,
            out_events: [SafetyEvent::default(); OUTBOX],
            out_len: 0,
        }
    }

    /// The limits in force.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The limits in force, changed between two frames by run-time parameters (`rig param`:
    /// the torque limit only downwards, the arm envelope's rate; `rig_bus::params`).
    pub fn limits_mut(&mut self) -> &mut Limits {
        &mut self.limits
    }

    pub fn state(&self) -> u8 {
        self.state
    }
    pub fn counters(&self) -> Counters {
        self.counters
    }
    pub fn last_reason(&self) -> u8 {
        self.last_reason
    }

    /// Takes the actuation produced by the last calls, if any.
    pub fn take_actuation(&mut self) -> Option<Actuation> {
        self.out_actuation.take()
    }

    /// Hands the safety events produced by the last calls to `f` and clears them.
    pub fn drain_events(&mut self, mut f: impl FnMut(&SafetyEvent)) {
        for ev in &self.out_events[..self.out_len] {
            f(ev);
        }
        self.out_len = 0;
    }

    /// When the next deadline falls (for the caller's wait), ns; u64::MAX if none.
    pub fn next_deadline_ns(&self) -> u64 {
        if self.pending.is_some() {
            self.pending_deadline_ns
        } else {
            u64::MAX
        }
    }

    fn emit(&mut self, ev: SafetyEvent) {
        if self.out_len < OUTBOX {
            self.out_events[self.out_len] = ev;
            self.out_len += 1;
        } else {
            self.counters.dropped_events += 1;
        }
    }

    fn stamp(&self) -> Stamp {
        self.last_meas.map(|m| m.stamp).unwrap_or_default()
    }

    fn event(&self, now: u64, to: u8, why: u8, detail: Detail) -> SafetyEvent {
        SafetyEvent {
            t_ns: now,
            stamp: self.stamp(),
            request_id: 0,
            from: self.state,
            to,
            reason: why,
            refused: 0,
            replica: 0,
            pair: 0,
            _pad: [0; 2],
            detail: Text::new(detail_text(detail).as_str()),
        }
    }

    fn transition(&mut self, now: u64, to: u8, why: u8, detail: Detail) {
        if self.state == to {
            return;
        }
        let ev = self.event(now, to, why, detail);
        self.state = to;
        self.last_reason = why;
        if to == arm_state::ARMED {
            self.counters.arms += 1;
            self.consecutive_misses = 0;
            self.window.clear();
        } else {
            self.counters.disarms += 1;
        }
        self.emit(ev);
    }

    /// Disarms for a fault (no-op unless armed). A fault that needs a person blocks auto
    /// re-arm even when it comes while disarmed (the stack may be waiting to re-arm).
    fn fault(&mut self, now: u64, f: Refusal) {
        if blocks_auto_rearm(f.reason) && self.rearm_block.is_none() {
            self.rearm_block = Some(f.reason);
            if self.state != arm_state::ARMED && self.limits.auto_rearm && self.intent_armed {
                // No transition to report, but the re-arm the operator expects will not come:
                // say why (an event from and to the same state).
                let ev = self.event(now, self.state, f.reason, f.detail);
                self.emit(ev);
            }
        }
        if self.state == arm_state::ARMED {
            self.transition(now, arm_state::DISARMED, f.reason, f.detail);
        }
    }

    fn actuation(&self, now: u64, stamp: Stamp, tau: f64, why: u8) -> Actuation {
        Actuation {
            stamp,
            tau,
            tau_limit: self.limits.torque_limit_nm,
            t_ns: now,
            armed: (self.state == arm_state::ARMED) as u8,
            estop: (self.state == arm_state::ESTOPPED) as u8,
            reason: why,
            flags: 0,
            replica: 0,
            _pad: [0; 3],
        }
    }

    pub fn on_measurement(&mut self, m: &Measurement, now: u64) {
        // A frame still waiting for its command when the next one comes has missed.
        self.expire(now, true);
        self.counters.frames += 1;
        self.last_meas = Some(*m);
        if m.flags & measurement_flags::BOARD_RESET != 0 {
            let detail = Detail::BoardReset {
                seq: m.stamp.seq,
                t_board_ms: m.t_board_ms,
            };
            self.fault(now, Refusal::new(reason::BOARD_RESET, detail));
        }
        if m.flags & measurement_flags::STALLED != 0 {
            let detail = Detail::Fixed("rig-io read a pile of frames at once: it stood still");
            self.fault(now, Refusal::new(reason::STALL, detail));
        }
        let first = m.flags & measurement_flags::FIRST != 0;
        if let Some(skipped) = self.meas_seq.on_seq(m.stamp.seq, first) {
            let detail = Detail::Stalled {
                who: "supervisor",
                skipped,
            };
            self.own_stall_fault(now, detail);
        }
        if !finite(&[m.theta, m.phi, m.tau_measured]) {
            self.fault(
                now,
                Refusal::new(reason::NON_FINITE, Detail::Fixed("measurement not finite")),
            );
        }
        if let Some(trip) = self.limits.stop_trip_rad {
            if m.theta.abs() >= trip {
                let detail = Detail::MechanicalStop {
                    theta_abs: m.theta.abs(),
                    trip,
                };
                self.fault(now, Refusal::new(reason::MECHANICAL_STOP, detail));
            }
        }
        self.pending = Some(m.stamp);
        self.pending_deadline_ns = m
            .stamp
            .t_rx_ns
            .saturating_add(self.limits.command_deadline_ns);
    }

    pub fn on_state(&mut self, s: &State, now: u64) {
        self.last_state = Some(*s);
        if s.flags & output_flags::STALLED != 0 {
            let detail = Detail::Fixed("estimator woke to a jump in its input: it stood still");
            self.fault(now, Refusal::new(reason::STALL, detail));
        }
        if !finite(&[s.theta, s.phi, s.theta_dot, s.phi_dot]) {
            self.fault(now, Refusal::new(reason::NON_FINITE, STATE_NOT_FINITE));
        }
    }

    pub fn on_heartbeat(&mut self, hb: &Heartbeat, now: u64) {
        let idx = hb.process as usize;
        if idx >= KINDS {
            return;
        }
        let r = usize::from(hb.replica).min(REPLICAS - 1);
        let old_pid = self.heartbeat_pid[idx][r];
        // With a live standby instance of the same kind, a restart of the other is a takeover,
        // not a lost process: the peer's outputs covered every frame.
        if old_pid != 0
            && old_pid != hb.pid
            && self.limits.required[idx]
            && !self.other_alive(idx, r, now)
        {
            let detail = Detail::Restarted {
                kind: hb.process,
                old_pid,
                new_pid: hb.pid,
            };
            self.fault(now, Refusal::new(reason::PROCESS_MISSING, detail));
        }
        self.heartbeat_pid[idx][r] = hb.pid;
        self.heartbeat_ns[idx][r] = self.heartbeat_ns[idx][r].max(hb.t_ns);
    }

    /// Whether the other instance than `replica` of kind `idx` beat within the heartbeat
    /// time-out (standby pairs; never true without standby).
    fn other_alive(&self, idx: usize, replica: usize, now: u64) -> bool {
        let t = self.heartbeat_ns[idx][(replica + 1) % REPLICAS];
        t != 0 && now.saturating_sub(t) <= self.limits.heartbeat_timeout_ns
    }

    /// The process tells whether a warm peer supervisor runs (`rig up --standby`). While one
    /// does, this supervisor's own stalls (a loop gap, a jump in the frames it saw) are not
    /// faults: they are noted for [`Supervisor::take_own_stall`] and the process leaves the
    /// pair to warm again.
    pub fn set_peer_live(&mut self, live: bool) {
        self.peer_live = live;
    }

    /// Whether this supervisor stood still while a warm peer ran, since the last call.
    pub fn take_own_stall(&mut self) -> bool {
        core::mem::take(&mut self.own_stall)
    }

    /// A stall of this supervisor itself: a fault, unless a warm peer covered it.
    fn own_stall_fault(&mut self, now: u64, detail: Detail) {
        if self.peer_live {
            self.own_stall = true;
        } else {
            self.fault(now, Refusal::new(reason::STALL, detail));
        }
    }

    /// One warm answer of the standby peer (never a warming one: the process filters those).
    /// Disarmed over armed must outlive the peer that said it: rig-io's vote takes the safer
    /// of two answers, but once the peer that disarmed dies or hangs, this one's armed answer
    /// would go out alone and power the motor without anyone's `rig arm`. So this one follows
    /// the peer's disarm at once: when the peer goes from armed to disarmed, or when it keeps
    /// answering disarmed while this one is armed ([`PEER_DISAGREE_FRAMES`] answers: an arm
    /// the peer refused, or took a frame later). Only `rig arm` arms it again.
    pub fn on_peer_answer(&mut self, a: &Actuation, now: u64) {
        let armed = a.armed != 0 && a.estop == 0;
        let was_armed = core::mem::replace(&mut self.peer_was_armed, armed);
        if armed || self.state != arm_state::ARMED {
            self.peer_disarmed_run = 0;
            return;
        }
        self.peer_disarmed_run += 1;
        if was_armed || self.peer_disarmed_run >= PEER_DISAGREE_FRAMES {
            self.follow_peer(now, a.reason);
        }
    }

    /// Disarms because the standby peer did, for `peer_reason` (also `rig replay`'s way in,
    /// at the recorded decision's time).
    pub fn follow_peer(&mut self, now: u64, peer_reason: u8) {
        if self.state == arm_state::ARMED {
            let f = Refusal::new(reason::PEER_DISARMED, Detail::Peer(peer_reason));
            self.fault(now, f);
        }
        self.peer_disarmed_run = 0;
    }

    /// A supervisor started while its warm peer is armed joins armed, if it would accept
    /// `rig arm` now. Only a fresh one (never armed or faulted since its start): this is the
    /// only way to become armed without an operator's request. Returns whether it armed.
    pub fn join_armed(&mut self, now: u64) -> bool {
        if self.state != arm_state::DISARMED
            || self.last_reason != reason::STARTUP
            || self.rearm_block.is_some()
            || self.arm_refusal(now).is_some()
        {
            return false;
        }
        self.intent_armed = true;
        self.transition(now, arm_state::ARMED, reason::JOINED_PEER, NO_DETAIL);
        true
    }

    /// A lifecycle event from `rig up`: a process of the control path killed as hung is a
    /// stall (a restarted one would otherwise look like a plain restart and be re-armed).
    pub fn on_lifecycle(&mut self, ev: &Lifecycle, now: u64) {
        if ev.event != lifecycle_event::HUNG {
            return;
        }
        let idx = ev.process as usize;
        // One of a standby pair killed as hung while its peer runs: the peer took over.
        if idx < KINDS && self.other_alive(idx, usize::from(ev.replica).min(REPLICAS - 1), now) {
            return;
        }
        let control_path = matches!(
            ProcessKind::from_code(ev.process),
            Some(ProcessKind::Io | ProcessKind::Estimator | ProcessKind::Controller)
        );
        if control_path || (idx < KINDS && self.limits.required[idx]) {
            let detail = Detail::Hung(ev.process);
            self.fault(now, Refusal::new(reason::STALL, detail));
        }
    }

    /// The controller's command: becomes this frame's actuation.
    pub fn on_command(&mut self, c: &Command, now: u64) {
        if c.flags & output_flags::STALLED != 0 {
            let detail = Detail::Fixed("controller woke to a jump in its input: it stood still");
            self.fault(now, Refusal::new(reason::STALL, detail));
        }
        // A controller that computes NaN or ±∞ is broken whatever frame the command is for:
        // a late one, or one stamped for another frame, disarms too.
        let non_finite_armed = !c.tau_request.is_finite() && self.state == arm_state::ARMED;
        if non_finite_armed {
            let detail = Detail::Fixed("commanded torque not finite");
            self.fault(now, Refusal::new(reason::NON_FINITE, detail));
        }
        let Some(pending) = self.pending else {
            return; // no frame waiting (late command for an expired frame)
        };
        if c.stamp.seq != pending.seq {
            return;
        }
        self.pending = None;
        self.counters.commands += 1;
        self.consecutive_misses = 0;
        self.window.push(false);
        let mut tau = 0.0;
        let mut why = self.last_reason;
        if non_finite_armed {
            why = reason::NON_FINITE;
        } else if self.state == arm_state::ARMED {
            // Finite here: a non-finite command disarmed above.
            let lim = self.limits.torque_limit_nm;
            tau = c.tau_request.clamp(-lim, lim);
            why = if tau != c.tau_request {
                self.counters.limited += 1;
                reason::TORQUE_LIMITED
            } else {
                reason::NONE
            };
        }
        self.out_actuation = Some(self.actuation(now, c.stamp, tau, why));
    }

    /// Whether an event for `reason` may be raised while taking a frame and still name the
    /// frame before: [`Self::on_measurement`] expires the pending frame (missed deadlines)
    /// before the new one counts. Every other event names the newest frame it had, which
    /// `rig replay` relies on to place the frames.
    pub fn names_frame_before(reason: u8) -> bool {
        matches!(
            reason,
            reason::DEADLINE_MISSES | reason::CONTROLLER_LOST | reason::ESTIMATOR_LOST
        )
    }

    /// A frame whose command did not come by its deadline gets zero torque. `force`: the next
    /// frame is here, so the pending one has missed whatever the clock says.
    fn expire(&mut self, now: u64, force: bool) {
        let Some(pending) = self.pending else {
            return;
        };
        if !force && now < self.pending_deadline_ns {
            return;
        }
        self.pending = None;
        self.counters.misses += 1;
        self.consecutive_misses += 1;
        let misses = self.window.push(true);
        if !force {
            self.out_actuation = Some(self.actuation(now, pending, 0.0, reason::NO_COMMAND));
        }
        if misses > self.limits.max_misses_in_window {
            let detail = Detail::WindowMisses {
                misses,
                window: self.window.len,
            };
            self.fault(now, Refusal::new(reason::DEADLINE_MISSES, detail));
        }
        if self.consecutive_misses >= self.limits.max_consecutive_misses {
            let state_has_frame = self.last_state.is_some_and(|s| s.stamp.seq >= pending.seq);
            let (why, who) = if state_has_frame {
                (reason::CONTROLLER_LOST, "controller")
            } else {
                (reason::ESTIMATOR_LOST, "estimator")
            };
            let detail = Detail::ConsecutiveMisses {
                frames: self.consecutive_misses,
                who,
            };
            self.fault(now, Refusal::new(why, detail));
        }
    }

    /// Liveness and staleness checks; call after every wake-up.
    pub fn tick(&mut self, now: u64) {
        let gap = now.saturating_sub(self.last_tick_ns);
        if self.last_tick_ns != 0 && self.limits.stall_gap_ns.is_some_and(|g| gap > g) {
            self.own_stall_fault(now, Detail::LoopGap(gap));
        }
        self.last_tick_ns = now;
        self.expire(now, false);
        if self.state == arm_state::ARMED {
            if let Some(f) = self.fault_now(now) {
                self.fault(now, f);
            }
        } else if self.state == arm_state::DISARMED
            && self.limits.auto_rearm
            && self.intent_armed
            && self.rearm_block.is_none()
            && !matches!(
                self.last_reason,
                reason::OPERATOR_DISARM | reason::ESTOP | reason::STARTUP
            )
            && self.arm_refusal(now).is_none()
        {
            self.transition(
                now,
                arm_state::ARMED,
                reason::AUTO_REARM,
                Detail::Fixed("conditions restored"),
            );
        }
    }

    /// A reason to disarm now, if any (staleness, liveness).
    fn fault_now(&self, now: u64) -> Option<Refusal> {
        let age = |t: u64| now.saturating_sub(t);
        match self.last_meas {
            Some(m) if age(m.stamp.t_rx_ns) <= self.limits.stale_measurement_ns => {}
            Some(m) => {
                return Some(Refusal::new(
                    reason::STALE_MEASUREMENT,
                    Detail::MeasurementAge(age(m.stamp.t_rx_ns)),
                ))
            }
            None => {
                return Some(Refusal::new(
                    reason::STALE_MEASUREMENT,
                    Detail::Fixed("no measurement yet"),
                ))
            }
        }
        match self.last_state {
            Some(s) if age(s.stamp.t_rx_ns) <= self.limits.stale_state_ns => {}
            Some(s) => {
                return Some(Refusal::new(
                    reason::STALE_STATE,
                    Detail::StateAge(age(s.stamp.t_rx_ns)),
                ))
            }
            None => {
                return Some(Refusal::new(
                    reason::STALE_STATE,
                    Detail::Fixed("no state yet"),
                ))
            }
        }
        for (idx, required) in self.limits.required.iter().enumerate() {
            if !required {
                continue;
            }
            // Either instance of a standby pair keeps the process kind alive.
            let newest = self.heartbeat_ns[idx].iter().copied().max().unwrap_or(0);
            let hb_age = age(newest);
            if newest == 0 || hb_age > self.limits.heartbeat_timeout_ns {
                let code = idx as u8;
                let why = match ProcessKind::from_code(code) {
                    Some(ProcessKind::Controller) => reason::CONTROLLER_LOST,
                    Some(ProcessKind::Estimator) => reason::ESTIMATOR_LOST,
                    _ => reason::PROCESS_MISSING,
                };
                let detail = if newest == 0 {
                    Detail::NoHeartbeat(code)
                } else {
                    Detail::HeartbeatAge {
                        kind: code,
                        age_ns: hb_age,
                    }
                };
                return Some(Refusal::new(why, detail));
            }
        }
        None
    }

    /// Why arming would be refused now, if it would.
    fn arm_refusal(&self, now: u64) -> Option<Refusal> {
        if let Some(f) = self.fault_now(now) {
            return Some(f);
        }
        if self.consecutive_misses > 0 {
            return Some(Refusal::new(
                reason::CONTROLLER_LOST,
                Detail::RecentMisses(self.consecutive_misses),
            ));
        }
        let s = self.last_state?;
        if s.valid == 0 {
            return Some(Refusal::new(
                reason::STALE_STATE,
                Detail::Fixed("estimator not settled yet"),
            ));
        }
        if !finite(&[s.theta, s.phi, s.theta_dot, s.phi_dot]) {
            return Some(Refusal::new(reason::NON_FINITE, STATE_NOT_FINITE));
        }
        if !self
            .limits
            .safety
            .in_arm_envelope(s.theta, [s.theta_dot, s.phi_dot])
        {
            return Some(Refusal::new(
                reason::OUTSIDE_ENVELOPE,
                Detail::OutsideEnvelope {
                    theta: s.theta,
                    theta_dot: s.theta_dot,
                    phi_dot: s.phi_dot,
                },
            ));
        }
        None
    }

    /// An operator request; always produces exactly one answer event carrying its id.
    pub fn on_operator(&mut self, req: &OperatorRequest, now: u64) {
        if let Some(&(_, answer)) = self
            .recent_requests
            .iter()
            .find(|(id, _)| *id != 0 && *id == req.id)
        {
            // The requester re-sends until it hears back: repeat the answer, act once.
            self.emit(answer);
            return;
        }
        let before = self.out_len;
        let mut answer = match req.request {
            operator::ARM => {
                if self.state == arm_state::ESTOPPED {
                    let detail = Detail::Fixed("e-stop is latched: power-cycle the board");
                    self.refusal(now, Refusal::new(reason::ESTOP, detail))
                } else if self.state == arm_state::ARMED {
                    self.event(now, self.state, reason::ALREADY, NO_DETAIL)
                } else if let Some(f) = self.arm_refusal(now) {
                    self.refusal(now, f)
                } else {
                    self.intent_armed = true;
                    self.rearm_block = None;
                    self.transition(now, arm_state::ARMED, reason::OPERATOR_ARM, NO_DETAIL);
                    self.out_len = before; // the answer below is the transition event
                    self.event_after(now, arm_state::DISARMED, reason::OPERATOR_ARM)
                }
            }
            operator::DISARM => {
                self.intent_armed = false;
                if self.state == arm_state::ARMED {
                    self.transition(now, arm_state::DISARMED, reason::OPERATOR_DISARM, NO_DETAIL);
                    self.out_len = before;
                    self.event_after(now, arm_state::ARMED, reason::OPERATOR_DISARM)
                } else {
                    self.event(now, self.state, reason::ALREADY, NO_DETAIL)
                }
            }
            operator::ESTOP => {
                self.intent_armed = false;
                self.rearm_block.get_or_insert(reason::ESTOP);
                let from = self.state;
                let detail = Detail::Fixed("operator e-stop");
                self.transition(now, arm_state::ESTOPPED, reason::ESTOP, detail);
                self.out_len = before;
                self.event_after(now, from, reason::ESTOP)
            }
            operator::ESTOP_CLEAR => {
                if self.estop_recorded {
                    let detail = Detail::Fixed("the e-stop is still recorded: rig estop --clear");
                    self.refusal(now, Refusal::new(reason::ESTOP, detail))
                } else if self.state == arm_state::ESTOPPED {
                    let detail = Detail::Fixed("the board must have been power-cycled");
                    self.transition(now, arm_state::DISARMED, reason::ESTOP_CLEARED, detail);
                    self.out_len = before;
                    self.event_after(now, arm_state::ESTOPPED, reason::ESTOP_CLEARED)
                } else {
                    self.event(now, self.state, reason::ALREADY, NO_DETAIL)
                }
            }
            operator::QUERY => self.event(now, self.state, reason::NONE, NO_DETAIL),
            other => self.refusal(
                now,
                Refusal::new(reason::NONE, Detail::UnknownRequest(other)),
            ),
        };
        answer.request_id = req.id;
        self.recent_requests[self.recent_next] = (req.id, answer);
        self.recent_next = (self.recent_next + 1) % RECENT_REQUESTS;
        self.emit(answer);
    }

    fn refusal(&mut self, now: u64, f: Refusal) -> SafetyEvent {
        self.counters.refusals += 1;
        let mut ev = self.event(now, self.state, f.reason, f.detail);
        ev.refused = 1;
        ev
    }

    /// The event for a transition that already happened (from `from` to the current state).
    fn event_after(&self, now: u64, from: u8, why: u8) -> SafetyEvent {
        let mut ev = self.event(now, self.state, why, NO_DETAIL);
        ev.from = from;
        ev
    }

    /// Whether the instance holds an e-stop record (`rig_bus::estop`), as the process last
    /// found it. A record latches the e-stop (a supervisor started after `rig estop` stays
    /// stopped); while it exists the e-stop cannot be cleared.
    pub fn set_estop_recorded(&mut self, recorded: bool, now: u64) {
        self.estop_recorded = recorded;
        if recorded && self.state != arm_state::ESTOPPED {
            self.intent_armed = false;
            self.rearm_block.get_or_insert(reason::ESTOP);
            let detail = Detail::Fixed("e-stop recorded in the instance");
            self.transition(now, arm_state::ESTOPPED, reason::ESTOP, detail);
        }
    }

    /// The fault that now keeps the supervisor from re-arming by itself, if any.
    pub fn rearm_block(&self) -> Option<u8> {
        self.rearm_block
    }

    /// The actuation to send when nothing else is known (start-up, e-stop): zero torque.
    pub fn idle_actuation(&self, now: u64) -> Actuation {
        self.actuation(now, self.stamp(), 0.0, self.last_reason)
    }
}

#[cfg(test)]
mod tests;
