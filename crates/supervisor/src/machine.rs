//! The arm/disarm state machine.
//!
//! Three states — disarmed, armed, e-stopped (latched) — and a reason code for every
//! transition and every refusal. Per frame, the supervisor turns the controller's command for
//! that frame into an [`Actuation`] (torque limited, zero unless armed); if no command for the
//! frame arrives by its deadline, it sends zero torque for that frame and counts a miss.
//! Time is CLOCK_MONOTONIC ns passed in by the caller, so tests control the clock.

use rig_bus::msg::{
    arm_state, operator, reason, Actuation, Command, Heartbeat, Measurement, OperatorRequest,
    ProcessKind, SafetyEvent, Stamp, State, Text,
};
use rig_model::config::{ProcessName, SafetyConfig};
use rig_model::RigFile;

/// Most events one call can emit (more is a bug; extra ones are dropped and counted).
const OUTBOX: usize = 8;
/// Processes are indexed by their [`ProcessKind`] code.
const KINDS: usize = 8;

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
            let kind = match p {
                ProcessName::Io => ProcessKind::Io,
                ProcessName::Estimator => ProcessKind::Estimator,
                ProcessName::Controller => ProcessKind::Controller,
                ProcessName::Supervisor => ProcessKind::Supervisor,
                ProcessName::Logger => ProcessKind::Logger,
                ProcessName::Simplant => ProcessKind::Simplant,
            };
            required[kind as usize] = true;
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
    heartbeat_ns: [u64; KINDS],
    heartbeat_pid: [u32; KINDS],
    last_request: Option<(u64, SafetyEvent)>,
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
            heartbeat_ns: [0; KINDS],
            heartbeat_pid: [0; KINDS],
            last_request: None,
            counters: Counters::default(),
            out_actuation: None,
            out_events: [SafetyEvent::default(); OUTBOX],
            out_len: 0,
        }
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

    fn event(&self, now: u64, to: u8, why: u8, detail: &str) -> SafetyEvent {
        SafetyEvent {
            t_ns: now,
            stamp: self.stamp(),
            request_id: 0,
            from: self.state,
            to,
            reason: why,
            refused: 0,
            _pad: [0; 4],
            detail: Text::new(detail),
        }
    }

    fn transition(&mut self, now: u64, to: u8, why: u8, detail: &str) {
        if self.state == to {
            return;
        }
        let ev = self.event(now, to, why, detail);
        self.state = to;
        self.last_reason = why;
        if to == arm_state::ARMED {
            self.counters.arms += 1;
            self.consecutive_misses = 0;
        } else {
            self.counters.disarms += 1;
        }
        self.emit(ev);
    }

    /// Disarms for a fault (no-op unless armed).
    fn fault(&mut self, now: u64, why: u8, detail: &str) {
        if self.state == arm_state::ARMED {
            self.transition(now, arm_state::DISARMED, why, detail);
        }
    }

    fn actuation(&self, stamp: Stamp, tau: f64, why: u8) -> Actuation {
        Actuation {
            stamp,
            tau,
            armed: (self.state == arm_state::ARMED) as u8,
            estop: (self.state == arm_state::ESTOPPED) as u8,
            reason: why,
            _pad: [0; 5],
        }
    }

    pub fn on_measurement(&mut self, m: &Measurement, now: u64) {
        // A frame still waiting for its command when the next one comes has missed.
        self.expire(now, true);
        self.counters.frames += 1;
        self.last_meas = Some(*m);
        if !finite(&[m.theta, m.phi, m.tau_measured]) {
            self.fault(now, reason::NON_FINITE, "measurement not finite");
        }
        if let Some(trip) = self.limits.stop_trip_rad {
            if m.theta.abs() >= trip {
                let detail = format!("|theta| = {:.3} rad >= {:.3} rad", m.theta.abs(), trip);
                self.fault(now, reason::MECHANICAL_STOP, &detail);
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
        if !finite(&[s.theta, s.phi, s.theta_dot, s.phi_dot]) {
            self.fault(now, reason::NON_FINITE, "state estimate not finite");
        }
    }

    pub fn on_heartbeat(&mut self, hb: &Heartbeat, now: u64) {
        let idx = hb.process as usize;
        if idx >= KINDS {
            return;
        }
        let old_pid = self.heartbeat_pid[idx];
        if old_pid != 0 && old_pid != hb.pid && self.limits.required[idx] {
            let name = ProcessKind::from_code(hb.process).map_or("?", |k| k.name());
            let detail = format!("{name} restarted (pid {old_pid} -> {})", hb.pid);
            self.fault(now, reason::PROCESS_MISSING, &detail);
        }
        self.heartbeat_pid[idx] = hb.pid;
        self.heartbeat_ns[idx] = self.heartbeat_ns[idx].max(hb.t_ns);
    }

    /// The controller's command: becomes this frame's actuation.
    pub fn on_command(&mut self, c: &Command, now: u64) {
        let Some(pending) = self.pending else {
            return; // no frame waiting (late command for an expired frame)
        };
        if c.stamp.seq != pending.seq {
            return;
        }
        self.pending = None;
        self.counters.commands += 1;
        self.consecutive_misses = 0;
        let mut tau = 0.0;
        let mut why = self.last_reason;
        if self.state == arm_state::ARMED {
            if !c.tau_request.is_finite() {
                self.fault(now, reason::NON_FINITE, "commanded torque not finite");
                why = reason::NON_FINITE;
            } else {
                let lim = self.limits.torque_limit_nm;
                tau = c.tau_request.clamp(-lim, lim);
                why = if tau != c.tau_request {
                    self.counters.limited += 1;
                    reason::TORQUE_LIMITED
                } else {
                    reason::NONE
                };
            }
        }
        self.out_actuation = Some(self.actuation(c.stamp, tau, why));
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
        if !force {
            self.out_actuation = Some(self.actuation(pending, 0.0, reason::NO_COMMAND));
        }
        if self.consecutive_misses >= self.limits.max_consecutive_misses {
            let state_has_frame = self.last_state.is_some_and(|s| s.stamp.seq >= pending.seq);
            let (why, who) = if state_has_frame {
                (reason::CONTROLLER_LOST, "controller")
            } else {
                (reason::ESTIMATOR_LOST, "estimator")
            };
            let detail = format!(
                "{} consecutive frames without a command (no {who} output)",
                self.consecutive_misses
            );
            self.fault(now, why, &detail);
        }
    }

    /// Liveness and staleness checks; call after every wake-up.
    pub fn tick(&mut self, now: u64) {
        self.expire(now, false);
        if self.state == arm_state::ARMED {
            if let Some((why, detail)) = self.fault_now(now) {
                self.fault(now, why, &detail);
            }
        } else if self.state == arm_state::DISARMED
            && self.limits.auto_rearm
            && self.intent_armed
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
                "conditions restored",
            );
        }
    }

    /// A reason to disarm now, if any (staleness, liveness).
    fn fault_now(&self, now: u64) -> Option<(u8, String)> {
        let age = |t: u64| now.saturating_sub(t);
        match self.last_meas {
            Some(m) if age(m.stamp.t_rx_ns) <= self.limits.stale_measurement_ns => {}
            Some(m) => {
                return Some((
                    reason::STALE_MEASUREMENT,
                    format!(
                        "newest measurement {:.1} ms old",
                        age(m.stamp.t_rx_ns) as f64 / 1e6
                    ),
                ))
            }
            None => return Some((reason::STALE_MEASUREMENT, "no measurement yet".into())),
        }
        match self.last_state {
            Some(s) if age(s.stamp.t_rx_ns) <= self.limits.stale_state_ns => {}
            Some(s) => {
                return Some((
                    reason::STALE_STATE,
                    format!(
                        "newest state {:.1} ms old",
                        age(s.stamp.t_rx_ns) as f64 / 1e6
                    ),
                ))
            }
            None => return Some((reason::STALE_STATE, "no state yet".into())),
        }
        for (idx, required) in self.limits.required.iter().enumerate() {
            if !required {
                continue;
            }
            let hb_age = age(self.heartbeat_ns[idx]);
            if self.heartbeat_ns[idx] == 0 || hb_age > self.limits.heartbeat_timeout_ns {
                let kind = ProcessKind::from_code(idx as u8);
                let why = match kind {
                    Some(ProcessKind::Controller) => reason::CONTROLLER_LOST,
                    Some(ProcessKind::Estimator) => reason::ESTIMATOR_LOST,
                    _ => reason::PROCESS_MISSING,
                };
                let name = kind.map_or("?", |k| k.name());
                let detail = if self.heartbeat_ns[idx] == 0 {
                    format!("no heartbeat from {name}")
                } else {
                    format!("{name} heartbeat {:.0} ms old", hb_age as f64 / 1e6)
                };
                return Some((why, detail));
            }
        }
        None
    }

    /// Why arming would be refused now, if it would.
    fn arm_refusal(&self, now: u64) -> Option<(u8, String)> {
        if let Some(f) = self.fault_now(now) {
            return Some(f);
        }
        if self.consecutive_misses > 0 {
            return Some((
                reason::CONTROLLER_LOST,
                format!(
                    "no command for the last {} frame(s)",
                    self.consecutive_misses
                ),
            ));
        }
        let s = self.last_state?;
        if s.valid == 0 {
            return Some((reason::STALE_STATE, "estimator not settled yet".into()));
        }
        if !finite(&[s.theta, s.phi, s.theta_dot, s.phi_dot]) {
            return Some((reason::NON_FINITE, "state estimate not finite".into()));
        }
        if !self
            .limits
            .safety
            .in_arm_envelope(s.theta, [s.theta_dot, s.phi_dot])
        {
            return Some((
                reason::OUTSIDE_ENVELOPE,
                format!(
                    "theta {:.3} rad, rates {:.2}/{:.2} rad/s",
                    s.theta, s.theta_dot, s.phi_dot
                ),
            ));
        }
        None
    }

    /// An operator request; always produces exactly one answer event carrying its id.
    pub fn on_operator(&mut self, req: &OperatorRequest, now: u64) {
        if let Some((id, answer)) = self.last_request {
            if id == req.id {
                // The requester re-sends until it hears back: repeat the answer, act once.
                self.emit(answer);
                return;
            }
        }
        let before = self.out_len;
        let mut answer = match req.request {
            operator::ARM => {
                if self.state == arm_state::ESTOPPED {
                    self.refusal(
                        now,
                        reason::ESTOP,
                        "e-stop is latched: power-cycle the board",
                    )
                } else if self.state == arm_state::ARMED {
                    self.event(now, self.state, reason::ALREADY, "")
                } else if let Some((why, detail)) = self.arm_refusal(now) {
                    self.refusal(now, why, &detail)
                } else {
                    self.intent_armed = true;
                    self.transition(now, arm_state::ARMED, reason::OPERATOR_ARM, "");
                    self.out_len = before; // the answer below is the transition event
                    self.event_after(now, arm_state::DISARMED, reason::OPERATOR_ARM)
                }
            }
            operator::DISARM => {
                self.intent_armed = false;
                if self.state == arm_state::ARMED {
                    self.transition(now, arm_state::DISARMED, reason::OPERATOR_DISARM, "");
                    self.out_len = before;
                    self.event_after(now, arm_state::ARMED, reason::OPERATOR_DISARM)
                } else {
                    self.event(now, self.state, reason::ALREADY, "")
                }
            }
            operator::ESTOP => {
                self.intent_armed = false;
                let from = self.state;
                self.transition(now, arm_state::ESTOPPED, reason::ESTOP, "operator e-stop");
                self.out_len = before;
                self.event_after(now, from, reason::ESTOP)
            }
            operator::QUERY => self.event(now, self.state, reason::NONE, ""),
            other => self.refusal(now, reason::NONE, &format!("unknown request code {other}")),
        };
        answer.request_id = req.id;
        self.last_request = Some((req.id, answer));
        self.emit(answer);
    }

    fn refusal(&mut self, now: u64, why: u8, detail: &str) -> SafetyEvent {
        self.counters.refusals += 1;
        let mut ev = self.event(now, self.state, why, detail);
        ev.refused = 1;
        ev
    }

    /// The event for a transition that already happened (from `from` to the current state).
    fn event_after(&self, now: u64, from: u8, why: u8) -> SafetyEvent {
        let mut ev = self.event(now, self.state, why, "");
        ev.from = from;
        ev
    }

    /// The actuation to send when nothing else is known (start-up, e-stop): zero torque.
    pub fn idle_actuation(&self) -> Actuation {
        self.actuation(self.stamp(), 0.0, self.last_reason)
    }
}

#[cfg(test)]
mod tests;
