//! Hot standby (`rig up --standby`, docs/STANDBY.md): two instances ("replicas" 0 and 1) of
//! the estimator, the controller and the supervisor compute every frame from the same inputs
//! and publish on the same topics. Their outputs carry [`crate::msg`]'s `replica` field and,
//! until the instance is warm, [`output_flags::WARMING`]; consumers skip warming outputs and
//! take the first warm output for each frame ([`Pick`]), so a replica that dies or hangs costs
//! no frame as long as its peer runs.
//!
//! [`Join`] is the decision, per instance, of when its outputs count. The promises:
//!
//! - An instance that sees no warm peer output for [`JoinParams::alone_ns`] is alone and joins
//!   at once (cold, as without standby): a stack of one instance behaves as before. "Sees" is
//!   a read of the peer's outputs that long after it started, never the clock alone.
//! - An instance that sees a warm peer joins only after its own outputs matched the peer's for
//!   [`JoinParams::frames`] frames in a row (same frame, the discrete tag equal, every value
//!   within its tolerance): its filter, differentiator, integrator and mode state are then
//!   those of its peer, to within the tolerance.
//! - A joined instance that stood still (a jump in its input, SIGSTOP) while its peer ran
//!   leaves ([`Join::on_own_stall`]) and warms again instead of raising a stall: its peer
//!   kept the frames going. Alone, it stays joined and the stall is the supervisor's, as
//!   before.
//!
//! Pure and allocation-free: time is passed in, tests drive it directly.

use crate::msg::{output_flags, reason, Actuation};

/// Values compared between the two instances' outputs of one frame.
pub const SIGNATURE_VALUES: usize = 4;

/// What one output of an instance is compared on: a discrete tag (the controller's mode, the
/// estimator's `valid`, the supervisor's arm state) that must be equal, and values that must
/// agree within [`JoinParams::tolerance`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Signature {
    pub tag: u8,
    pub values: [f64; SIGNATURE_VALUES],
}

/// How [`Join`] decides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JoinParams {
    /// Frames in a row that must match the peer's before a warming instance joins.
    pub frames: u32,
    /// No warm peer output for this long: the instance is alone and joins, ns.
    pub alone_ns: u64,
    /// Largest difference, per value of the [`Signature`], that still matches.
    pub tolerance: [f64; SIGNATURE_VALUES],
}

impl JoinParams {
    /// From the rig file's `[standby]`: `join_frames`, and alone after five stream periods
    /// (at least 20 ms) without a warm peer output.
    pub fn from_rig(rig: &rig_model::RigFile, tolerance: [f64; SIGNATURE_VALUES]) -> Self {
        Self {
            frames: rig.standby.join_frames.max(1),
            alone_ns: (5 * u64::from(rig.link.stream_period_us) * 1000).max(20_000_000),
            tolerance,
        }
    }
}

/// Why an instance joined or left.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JoinEvent {
    /// No warm peer: joined cold.
    Alone,
    /// Matched the peer's outputs for this many frames.
    Warm { frames: u32 },
    /// Stood still while its peer ran: warming again.
    Left,
}

impl core::fmt::Display for JoinEvent {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            JoinEvent::Alone => f.write_str("no warm peer: active from its first frame"),
            JoinEvent::Warm { frames } => {
                write!(f, "warm: matched its peer for {frames} frames; joined")
            }
            JoinEvent::Left => f.write_str("stood still while its peer ran: warming again"),
        }
    }
}

/// Own outputs kept for comparison with the peer's (the peer may answer a few frames later).
const RING: usize = 8;

/// One instance's join decision ([`crate::standby`]).
#[derive(Debug, Clone)]
pub struct Join {
    params: JoinParams,
    joined: bool,
    matched: u32,
    started_ns: u64,
    /// Newest warm peer output: when it was seen (0: never) and its frame.
    peer_seen_ns: u64,
    /// When the peer's outputs were last read (0: never). Being alone is a conclusion from a
    /// read: a clock that ran out before anything was read says nothing of the peer.
    looked_ns: u64,
    peer_seq: u64,
    /// Last matched peer frame (each frame counts once).
    matched_seq: u64,
    own: [(u64, Signature); RING],
    event: Option<JoinEvent>,
}

impl Join {
    pub fn new(params: JoinParams, now_ns: u64) -> Self {
        Self {
            params,
            joined: false,
            matched: 0,
            started_ns: now_ns,
            peer_seen_ns: 0,
            looked_ns: 0,
            peer_seq: 0,
            matched_seq: 0,
            own: [(
                0,
                Signature {
                    tag: 0,
                    values: [0.0; SIGNATURE_VALUES],
                },
            ); RING],
            event: None,
        }
    }

    /// Whether this instance's outputs count now.
    pub fn joined(&self) -> bool {
        self.joined
    }

    /// Whether a warm peer was seen within [`JoinParams::alone_ns`] of `now`.
    pub fn peer_live(&self, now_ns: u64) -> bool {
        self.peer_seen_ns != 0 && now_ns.saturating_sub(self.peer_seen_ns) <= self.params.alone_ns
    }

    /// The newest frame a warm peer answered.
    pub fn peer_seq(&self) -> u64 {
        self.peer_seq
    }

    /// The join or leave since the last call, to be said once (off the per-frame path).
    pub fn take_event(&mut self) -> Option<JoinEvent> {
        self.event.take()
    }

    /// This instance's own output for frame `seq`. Returns the flags to add to it
    /// ([`output_flags::WARMING`] while not joined).
    pub fn on_own(&mut self, seq: u64, sig: Signature, now_ns: u64) -> u8 {
        self.own[(seq % RING as u64) as usize] = (seq, sig);
        self.tick(now_ns);
        if self.joined {
            0
        } else {
            output_flags::WARMING
        }
    }

    /// A peer output (from the other replica) for frame `seq`; `warming` from its flags.
    pub fn on_peer(&mut self, seq: u64, sig: Signature, warming: bool, now_ns: u64) {
        if warming {
            return;
        }
        self.peer_seen_ns = now_ns;
        self.peer_seq = self.peer_seq.max(seq);
        if self.joined || seq <= self.matched_seq {
            return;
        }
        let (own_seq, own) = self.own[(seq % RING as u64) as usize];
        if own_seq != seq {
            // Not computed by us (yet, or any more): neither a match nor a mismatch.
            return;
        }
        self.matched_seq = seq;
        if matches(&own, &sig, &self.params.tolerance) {
            self.matched += 1;
            if self.matched >= self.params.frames {
                self.joined = true;
                self.event = Some(JoinEvent::Warm {
                    frames: self.matched,
                });
            }
        } else {
            self.matched = 0;
        }
    }

    /// The peer's outputs were all read, up to `now_ns` (each through [`Join::on_peer`]).
    pub fn on_look(&mut self, now_ns: u64) {
        self.looked_ns = self.looked_ns.max(now_ns);
    }

    /// Joins alone once no warm peer has been seen for [`JoinParams::alone_ns`], judged by a
    /// read of the peer's outputs ([`Join::on_look`]) made at least that long after this
    /// instance started: a peer's outputs take a moment to reach a new reader, and a restarted
    /// instance that reaches its first frame late has read nothing yet (judged by the clock
    /// alone, it joined cold beside a warm peer).
    pub fn tick(&mut self, now_ns: u64) {
        if self.joined {
            return;
        }
        let looked_after_wait =
            self.looked_ns.saturating_sub(self.started_ns) >= self.params.alone_ns;
        if looked_after_wait && !self.peer_live(now_ns) {
            self.joined = true;
            self.event = Some(JoinEvent::Alone);
        }
    }

    /// This instance found that it stood still. Returns true if it left (a warm peer ran
    /// meanwhile: the stall is not the stack's), false if it stays joined (alone: the stall
    /// is to be reported as without standby).
    pub fn on_own_stall(&mut self, now_ns: u64) -> bool {
        if !self.peer_live(now_ns) {
            return false;
        }
        if self.joined {
            self.event = Some(JoinEvent::Left);
        }
        self.joined = false;
        self.matched = 0;
        true
    }
}

fn matches(a: &Signature, b: &Signature, tol: &[f64; SIGNATURE_VALUES]) -> bool {
    a.tag == b.tag
        && a.values
            .iter()
            .zip(&b.values)
            .zip(tol)
            // NaN never matches: a non-finite output is no proof of warmth.
            .all(|((x, y), t)| (x - y).abs() <= *t)
}

/// An output of a standby pair's instance: what [`Member`] needs to read of it.
pub trait Replicated {
    /// The frame it answers.
    fn seq(&self) -> u64;
    /// Its [`output_flags`].
    fn flags(&self) -> u8;
    /// Which instance made it.
    fn replica(&self) -> u8;
}

macro_rules! replicated {
    ($($t:ty),*) => {$(
        impl Replicated for $t {
            fn seq(&self) -> u64 {
                self.stamp.seq
            }
            fn flags(&self) -> u8 {
                self.flags
            }
            fn replica(&self) -> u8 {
                self.replica
            }
        }
    )*};
}
replicated!(crate::msg::State, crate::msg::Command, Actuation);

/// One instance of a standby pair as its process loop uses it: its [`Join`], a reader of the
/// topic it publishes on (the peer's outputs, read without waking), and what its outputs are
/// compared on.
pub struct Member<T: crate::topic::Topic + Replicated> {
    pub join: Join,
    peers: crate::bus::Sub<T>,
    replica: u8,
    /// `rig-controller.1`, for the join and leave lines.
    name: String,
    signature: fn(&T) -> Signature,
}

/// The flags to add to an output of a process that may be one of a standby pair: its
/// [`Member::own`] if it is one, else [`output_flags::STALLED`] after a stall of its own.
pub fn flags_for<T: crate::topic::Topic + Replicated>(
    member: Option<&mut Member<T>>,
    out: &T,
    stalled: bool,
    now_ns: u64,
) -> u8 {
    match member {
        // A warm peer ran while we stood still: ours to warm again, not a stall.
        Some(member) => member.own(out, stalled, now_ns),
        None if stalled => output_flags::STALLED,
        None => 0,
    }
}

impl<T: crate::topic::Topic + Replicated> Member<T> {
    /// Instance `replica` of `kind` on `bus`, its outputs compared by `signature` within
    /// `tolerance` (the rig file's `[standby]` for the rest).
    pub fn new(
        bus: &crate::bus::Bus,
        rig: &rig_model::RigFile,
        kind: crate::msg::ProcessKind,
        replica: u8,
        tolerance: [f64; SIGNATURE_VALUES],
        signature: fn(&T) -> Signature,
    ) -> Result<Self, crate::bus::BusError> {
        Ok(Self {
            join: Join::new(JoinParams::from_rig(rig, tolerance), crate::clock::now_ns()),
            peers: bus.reader::<T>(16)?,
            replica,
            name: crate::process::node_name(kind, replica),
            signature,
        })
    }

    /// The member `node` is, if it is one of a standby pair (`--standby`), else None: as
    /// [`Member::new`] with the node's bus, kind and replica.
    pub fn of_node(
        node: &crate::process::Node,
        rig: &rig_model::RigFile,
        tolerance: [f64; SIGNATURE_VALUES],
        signature: fn(&T) -> Signature,
    ) -> Result<Option<Self>, crate::bus::BusError> {
        if !node.standby {
            return Ok(None);
        }
        Self::new(
            &node.bus,
            rig,
            node.kind,
            node.replica,
            tolerance,
            signature,
        )
        .map(Some)
    }

    /// Reads what the peer published since the last call; `each` sees every peer output
    /// first (with the join as it stands).
    pub fn absorb(&mut self, now_ns: u64, mut each: impl FnMut(&T, &Join)) {
        let (join, replica, signature) = (&mut self.join, self.replica, self.signature);
        self.peers.drain(|p| {
            if p.replica() != replica {
                each(p, join);
                let warming = p.flags() & output_flags::WARMING != 0;
                join.on_peer(p.seq(), signature(p), warming, now_ns);
            }
        });
        join.on_look(now_ns);
    }

    /// Our own output for its frame, before it is sent. `stalled`: we found that we stood
    /// still. Returns the flags to add to it: [`output_flags::WARMING`] while not joined, and
    /// [`output_flags::STALLED`] for a stall that is ours to report (none ran meanwhile: a warm
    /// peer that ran makes us leave instead).
    pub fn own(&mut self, out: &T, stalled: bool, now_ns: u64) -> u8 {
        let mut report = stalled;
        if stalled {
            // What the peer sent while we stood still (read after our send otherwise, off the
            // critical path).
            self.absorb(now_ns, |_, _| {});
            if self.join.on_own_stall(now_ns) {
                report = false;
            }
        }
        let mut flags = self.join.on_own(out.seq(), (self.signature)(out), now_ns);
        if report {
            flags |= output_flags::STALLED;
        }
        flags
    }

    /// A loop turn's look at the peer: [`Member::absorb`] (`each` sees every peer output
    /// first), then [`Member::tick`].
    pub fn watch_peer(&mut self, now_ns: u64, each: impl FnMut(&T, &Join)) {
        self.absorb(now_ns, each);
        self.tick(now_ns);
    }

    /// After our send: the join's clock, and its line once per join or leave (never per
    /// frame).
    pub fn tick(&mut self, now_ns: u64) {
        self.join.tick(now_ns);
        if let Some(ev) = self.join.take_event() {
            eprintln!("{}: {ev}", self.name);
        }
    }
}

/// The consumer's side: the first warm output per frame, once. Frames only go forward, except
/// when the producer chain restarted from frame 1 (a restarted rig-io): an older frame among
/// the first [`Pick::RESTART_FIRST`] counts as a new run. An older frame beyond those is a late
/// copy (a replica that stood still mid-frame) and is skipped.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pick {
    last_seq: u64,
    /// Which replica's output was taken last, and since when it has been the one.
    last_replica: u8,
}

/// What [`Pick::offer`] says about one output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Use it: the first warm output of a newer frame.
    Take,
    /// Use it, and start afresh: the frames went back (a restarted rig-io).
    Restart,
    /// Skip it: warming, or a frame already taken (the other replica's copy), or older.
    Skip,
}

impl Pick {
    /// A lower frame number up to this is a restarted chain (rig-io numbers from 1; the
    /// estimator may skip a frame or two while it starts) rather than a late copy.
    pub const RESTART_FIRST: u64 = 8;

    /// Decides on one output of frame `seq` with `flags` from `replica`.
    pub fn offer(&mut self, seq: u64, flags: u8, replica: u8) -> Offer {
        if flags & output_flags::WARMING != 0 {
            return Offer::Skip;
        }
        if seq > self.last_seq {
            self.last_seq = seq;
            self.last_replica = replica;
            Offer::Take
        } else if seq < self.last_seq && seq <= Self::RESTART_FIRST {
            self.last_seq = seq;
            self.last_replica = replica;
            Offer::Restart
        } else {
            Offer::Skip
        }
    }

    /// The newest frame taken.
    pub fn last_seq(&self) -> u64 {
        self.last_seq
    }

    /// The replica whose output was taken last.
    pub fn last_replica(&self) -> u8 {
        self.last_replica
    }
}

/// The safer of two supervisors' answers for one frame: disarmed over armed, the e-stop over
/// none, the smaller torque (none where they push opposite ways).
pub fn safer(a: &Actuation, b: &Actuation) -> Actuation {
    let armed = a.armed != 0 && b.armed != 0;
    let tau = if !armed || a.tau.signum() != b.tau.signum() {
        0.0
    } else if a.tau.abs() <= b.tau.abs() {
        a.tau
    } else {
        b.tau
    };
    // The reason of the answer that decided (the disarmed one, else the smaller torque).
    let decider = if (a.armed == 0) != (b.armed == 0) {
        if a.armed == 0 {
            a
        } else {
            b
        }
    } else if a.tau.abs() <= b.tau.abs() {
        a
    } else {
        b
    };
    Actuation {
        tau,
        // The lower of the two (a NaN, unknown, loses).
        tau_limit: a.tau_limit.min(b.tau_limit),
        armed: u8::from(armed),
        estop: a.estop | b.estop,
        reason: decider.reason,
        t_ns: a.t_ns.max(b.t_ns),
        ..*decider
    }
}

/// rig-io's side: the actuation to apply for each frame, from one or two supervisors. The
/// promises:
///
/// - A warming supervisor's answer is never used.
/// - With one supervisor answering, its answer goes out at once (no wait, as without standby).
/// - With two answering (each answered one of the last two frames), the first answer is held
///   until the other's for the same frame comes, then [`safer`] of the two goes out; or, if
///   the other's does not come within the wait, the held one goes out alone
///   ([`Vote::due_ns`], [`Vote::expire`]) and the late supervisor is left out until it answers
///   again.
/// - An answer that is already the safest (disarmed, or e-stop) goes out at once.
/// - An answer that goes out without its peer's (the peer late, or silent for a while) is held
///   to the peer's torque limit ([`Actuation::tau_limit`]) while the peer's newest answer,
///   warming or not, came less than [`PEER_LIMIT_NS`] ago: the lower limit binds on every
///   frame, also while a host stall holds one supervisor back, while it hangs until `rig up`
///   kills it, and while it restarts. Timed by arrival, so a rig-io that numbers frames from 1
///   again keeps it. A peer silent for longer is gone, and the one left decides alone.
/// - A standby rig-io [`Vote::note`]s every answer while it waits, so that after a takeover it
///   knows at once that two supervisors answer (a fresh vote would let the first answer of
///   its first frame out alone: the less safe one, half the time).
#[derive(Debug, Clone, Copy)]
pub struct Vote {
    wait_ns: u64,
    /// Newest frame each supervisor answered (warm).
    answered: [u64; 2],
    /// When each supervisor's newest answer (warming or not) came, CLOCK_MONOTONIC ns, and
    /// the limit it gave (answers of one supervisor come in the order it made them).
    limit: [(u64, f64); 2],
    held: Option<(Actuation, u64)>,
    /// The newest frame an answer went out for: later copies for it are dropped here.
    sent_seq: u64,
}

/// How long a supervisor's torque limit still binds its peer's lone answers after its newest
/// answer came, ns: longer than `rig up` takes to find it hung (`timing.heartbeat_timeout_ms`,
/// 50-100 ms as shipped) and restart it (its first answers, while it warms, carry its limit
/// again), at any stream rate.
pub const PEER_LIMIT_NS: u64 = 1_000_000_000;

impl Vote {
    /// `wait_ns`: the rig file's `standby.vote_wait_us`.
    pub fn new(wait_ns: u64) -> Self {
        Self {
            wait_ns,
            answered: [0; 2],
            limit: [(0, f64::NAN); 2],
            held: None,
            sent_seq: 0,
        }
    }

    /// Keeps `a`'s supervisor's limit, warming or not, as of `now_ns`.
    fn note_limit(&mut self, a: &Actuation, now_ns: u64) {
        self.limit[usize::from(a.replica.min(1))] = (now_ns.max(1), a.tau_limit);
    }

    /// `a`, going out at `now_ns` without its peer's answer, held to the peer's limit if it
    /// binds.
    fn alone(&self, a: &Actuation, now_ns: u64) -> Actuation {
        let (seen, lim) = self.limit[1 - usize::from(a.replica.min(1))];
        let recent = seen != 0 && now_ns.saturating_sub(seen) <= PEER_LIMIT_NS;
        // NaN (a peer that gives none) binds nothing; a negative limit is no limit to use.
        if !recent || lim.is_nan() || lim < 0.0 || a.tau.abs() <= lim {
            return *a;
        }
        Actuation {
            tau: a.tau.clamp(-lim, lim),
            tau_limit: a.tau_limit.min(lim),
            reason: reason::TORQUE_LIMITED,
            ..*a
        }
    }

    /// An answer seen at `now_ns` but not for us to apply (a standby rig-io's): only who
    /// answers, and their limits, are kept.
    pub fn note(&mut self, a: &Actuation, now_ns: u64) {
        self.note_limit(a, now_ns);
        if a.flags & output_flags::WARMING == 0 {
            let r = usize::from(a.replica.min(1));
            self.answered[r] = self.answered[r].max(a.stamp.seq);
        }
    }

    /// A standby rig-io takes over after frame `seq`, the newest it saw published: each
    /// supervisor it saw answering in the 8 frames before counts as answering now, so the
    /// first frames it answers are voted although the answers it noted are a few frames old
    /// (the takeover waits 2.5 periods).
    pub fn resume(&mut self, seq: u64) {
        for a in &mut self.answered {
            if *a != 0 && *a + 8 >= seq {
                *a = (*a).max(seq);
            }
        }
    }

    /// One supervisor's answer; returns what to apply now, if anything.
    pub fn offer(&mut self, a: &Actuation, now_ns: u64) -> Option<Actuation> {
        let out = self.decide(a, now_ns);
        self.sent(out)
    }

    fn sent(&mut self, out: Option<Actuation>) -> Option<Actuation> {
        let a = out?;
        // A frame answered already (the other supervisor's copy after a lone or safest
        // answer) is not answered again; a lower frame number is a restarted rig-io's.
        if a.stamp.seq == self.sent_seq {
            return None;
        }
        self.sent_seq = a.stamp.seq;
        Some(a)
    }

    fn decide(&mut self, a: &Actuation, now_ns: u64) -> Option<Actuation> {
        self.note_limit(a, now_ns);
        if a.flags & output_flags::WARMING != 0 {
            return None;
        }
        let r = usize::from(a.replica.min(1));
        let seq = a.stamp.seq;
        if seq.saturating_add(Pick::RESTART_FIRST) < self.answered[r] {
            // The frames went back: a rig-io that opened the port afresh numbers them from 1.
            // What was answered under the old numbers says nothing of who answers now (kept,
            // the peer would count as voting, and a dead one would hold each answer for the
            // whole wait until the new numbers caught up with the old).
            self.answered = [0; 2];
            self.held = None;
            self.sent_seq = 0;
        }
        let other = self.answered[1 - r];
        self.answered[r] = self.answered[r].max(seq);
        if let Some((h, _)) = self.held {
            if h.stamp.seq == seq && usize::from(h.replica.min(1)) != r {
                self.held = None;
                return Some(safer(&h, a));
            }
            if h.stamp.seq < seq {
                // Its frame is over; whatever comes next is for a newer one.
                self.held = None;
            }
        }
        let other_votes = other != 0 && other + 2 >= seq;
        if !other_votes || a.armed == 0 || a.estop != 0 {
            return Some(self.alone(a, now_ns));
        }
        self.held = Some((*a, now_ns.saturating_add(self.wait_ns)));
        None
    }

    /// When a held answer must go out alone, if one is held.
    pub fn due_ns(&self) -> Option<u64> {
        self.held.map(|(_, due)| due)
    }

    /// The held answer, alone, once its wait is over.
    pub fn expire(&mut self, now_ns: u64) -> Option<Actuation> {
        match self.held {
            Some((h, due)) if now_ns >= due => {
                self.held = None;
                let out = self.alone(&h, now_ns);
                self.sent(Some(out))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Stamp;

    const MS: u64 = 1_000_000;

    fn params() -> JoinParams {
        JoinParams {
            frames: 3,
            alone_ns: 20 * MS,
            tolerance: [0.01; SIGNATURE_VALUES],
        }
    }

    fn sig(tag: u8, x: f64) -> Signature {
        Signature {
            tag,
            values: [x, 0.0, 0.0, 0.0],
        }
    }

    #[test]
    fn an_instance_without_a_peer_joins_alone_after_the_wait() {
        let mut j = Join::new(params(), 0);
        assert_eq!(j.on_own(1, sig(1, 0.0), MS), output_flags::WARMING);
        j.on_look(2 * MS);
        assert!(!j.joined());
        // The wait is over, but the last read of the peer's outputs was before its end.
        assert_eq!(j.on_own(6, sig(1, 0.0), 21 * MS), output_flags::WARMING);
        j.on_look(21 * MS);
        j.tick(21 * MS);
        assert!(j.joined());
        assert_eq!(j.on_own(7, sig(1, 0.0), 25 * MS), 0);
        assert_eq!(j.take_event(), Some(JoinEvent::Alone));
        assert_eq!(j.take_event(), None);
    }

    /// A restarted instance that reaches its first frame after the wait (a slow start on a
    /// loaded machine) has read nothing of its peer yet: the clock alone must not make it
    /// join cold beside a warm peer. The read after its send finds the peer, and it warms.
    #[test]
    fn a_late_first_frame_beside_a_warm_peer_does_not_join_alone() {
        let mut j = Join::new(params(), 0);
        assert_eq!(j.on_own(100, sig(1, 0.5), 30 * MS), output_flags::WARMING);
        j.tick(30 * MS);
        assert!(!j.joined());
        // The peer's outputs, read after our send: a live peer.
        j.on_peer(99, sig(1, 0.5), false, 31 * MS);
        j.on_peer(100, sig(1, 0.5), false, 31 * MS);
        j.on_look(31 * MS);
        j.tick(31 * MS);
        assert!(!j.joined());
        assert!(j.peer_live(31 * MS));
        assert_eq!(j.take_event(), None);
        // It joins by matching, as any instance beside a warm peer.
        let mut t = 31 * MS;
        for seq in 101..=102 {
            t += 4 * MS;
            assert_eq!(j.on_own(seq, sig(1, 0.5), t), output_flags::WARMING);
            j.on_peer(seq, sig(1, 0.5), false, t);
            j.on_look(t);
            j.tick(t);
        }
        assert!(j.joined());
        assert_eq!(j.take_event(), Some(JoinEvent::Warm { frames: 3 }));
    }

    #[test]
    fn a_warming_instance_joins_only_after_matching_its_peer_frames_in_a_row() {
        let mut j = Join::new(params(), 0);
        let mut t = MS;
        for seq in 1..=2 {
            j.on_own(seq, sig(1, 0.5), t);
            j.on_peer(seq, sig(1, 0.5), false, t);
            t += 4 * MS;
        }
        // A mismatch (value out of tolerance) starts the count again.
        j.on_own(3, sig(1, 0.6), t);
        j.on_peer(3, sig(1, 0.5), false, t);
        // A different tag is a mismatch whatever the values.
        j.on_own(4, sig(2, 0.5), t);
        j.on_peer(4, sig(1, 0.5), false, t);
        for seq in 5..=6 {
            t += 4 * MS;
            j.on_own(seq, sig(1, 0.5), t);
            j.on_peer(seq, sig(1, 0.505), false, t);
            assert!(!j.joined(), "joined after {seq}");
        }
        // Copies of one frame count once.
        j.on_peer(6, sig(1, 0.5), false, t);
        assert!(!j.joined());
        // Over a long run the peer keeps it from joining alone.
        for _ in 0..10 {
            t += 4 * MS;
            j.on_look(t);
            j.tick(t);
            j.on_peer(6, sig(1, 0.5), false, t);
        }
        assert!(!j.joined());
        j.on_own(7, sig(1, 0.5), t);
        j.on_peer(7, sig(1, 0.5), false, t);
        assert!(j.joined());
        assert_eq!(j.take_event(), Some(JoinEvent::Warm { frames: 3 }));
    }

    #[test]
    fn warming_peers_and_non_finite_values_prove_nothing() {
        let mut j = Join::new(params(), 0);
        for seq in 1..=10 {
            j.on_own(seq, sig(1, 0.5), seq * MS);
            j.on_peer(seq, sig(1, 0.5), true, seq * MS);
        }
        assert!(!j.joined());
        assert!(!j.peer_live(10 * MS));
        let mut j = Join::new(params(), 0);
        for seq in 1..=10 {
            j.on_own(seq, sig(1, f64::NAN), seq * MS);
            j.on_peer(seq, sig(1, f64::NAN), false, seq * MS);
        }
        assert!(!j.joined());
    }

    #[test]
    fn a_stall_leaves_only_when_a_peer_ran_meanwhile() {
        let mut j = Join::new(params(), 0);
        j.on_look(30 * MS);
        j.tick(30 * MS);
        assert!(j.joined());
        j.take_event();
        // Alone: the stall stays ours to report.
        assert!(!j.on_own_stall(200 * MS));
        assert!(j.joined());
        j.on_peer(50, sig(1, 0.0), false, 210 * MS);
        assert!(j.on_own_stall(215 * MS));
        assert!(!j.joined());
        assert_eq!(j.take_event(), Some(JoinEvent::Left));
    }

    #[test]
    fn pick_takes_the_first_warm_copy_of_each_frame() {
        let mut p = Pick::default();
        assert_eq!(p.offer(1, 0, 0), Offer::Take);
        assert_eq!(p.offer(1, 0, 1), Offer::Skip);
        assert_eq!(p.offer(2, output_flags::WARMING, 1), Offer::Skip);
        assert_eq!(p.offer(2, output_flags::STALLED, 1), Offer::Take);
        assert_eq!(p.last_replica(), 1);
        // A late copy of an older frame is skipped; a chain restarted from 1 is taken.
        for seq in 3..200 {
            assert_eq!(p.offer(seq, 0, 0), Offer::Take);
        }
        assert_eq!(p.offer(150, 0, 1), Offer::Skip);
        assert_eq!(p.offer(9, 0, 1), Offer::Skip);
        assert_eq!(p.offer(2, 0, 0), Offer::Restart);
        assert_eq!(p.offer(3, 0, 0), Offer::Take);
    }

    fn act(seq: u64, replica: u8, tau: f64, armed: bool) -> Actuation {
        Actuation {
            stamp: Stamp { seq, t_rx_ns: 0 },
            tau,
            tau_limit: 10.0,
            armed: u8::from(armed),
            replica,
            ..Default::default()
        }
    }

    fn limited(seq: u64, replica: u8, tau: f64, tau_limit: f64) -> Actuation {
        Actuation {
            tau_limit,
            ..act(seq, replica, tau, true)
        }
    }

    /// A lowered limit in one supervisor (a `rig param set` only it saw) binds the answers
    /// that go out without its own: late (the wait expired), silent a few frames, or warming
    /// after a restart, also across a rig-io that numbers frames afresh. Gone for longer than
    /// [`PEER_LIMIT_NS`], it binds no more.
    #[test]
    fn a_lone_answer_is_held_to_its_peers_lower_limit() {
        let mut v = Vote::new(500_000);
        let tau = |a: Option<Actuation>| a.map(|a| (a.tau, a.tau_limit, a.reason));
        assert_eq!(
            v.offer(&limited(1, 0, 2.0, 3.8), 0).map(|a| a.tau),
            Some(2.0)
        );
        // Both answer: the smaller torque, and the lower limit with it.
        assert_eq!(v.offer(&limited(2, 1, 0.6, 0.6), 0), None);
        assert_eq!(
            tau(v.offer(&limited(2, 0, 2.0, 3.8), 10)),
            Some((0.6, 0.6, 0))
        );
        // The low one late: the held answer goes out alone, at its peer's limit.
        assert_eq!(v.offer(&limited(3, 0, -2.0, 3.8), 20), None);
        assert_eq!(
            tau(v.expire(500_020)),
            Some((-0.6, 0.6, reason::TORQUE_LIMITED))
        );
        // Within its peer's limit, unchanged.
        assert_eq!(v.offer(&limited(4, 0, 0.5, 3.8), 600_000), None);
        assert_eq!(tau(v.expire(1_100_000)), Some((0.5, 3.8, 0)));
        // Silent (no longer waited for), then warming after a restart: still bound.
        assert_eq!(
            tau(v.offer(&limited(10, 0, 2.0, 3.8), 2_000_000)),
            Some((0.6, 0.6, reason::TORQUE_LIMITED))
        );
        let mut warming = limited(11, 1, 0.0, 0.5);
        warming.flags = output_flags::WARMING;
        assert_eq!(v.offer(&warming, 2_100_000), None);
        assert_eq!(
            tau(v.offer(&limited(200, 0, 2.0, 3.8), 3_000_000)),
            Some((0.5, 0.5, reason::TORQUE_LIMITED))
        );
        // Frames numbered from 1 again (a cold takeover): out at once (the peer answered only
        // the old numbers), still bound.
        assert_eq!(
            tau(v.offer(&limited(1, 0, 2.0, 3.8), 3_100_000)),
            Some((0.5, 0.5, reason::TORQUE_LIMITED))
        );
        // Gone for good: the one left decides alone.
        let later = 2_100_000 + PEER_LIMIT_NS + 1;
        assert_eq!(
            tau(v.offer(&limited(5, 0, 2.0, 3.8), later)),
            Some((2.0, 3.8, 0))
        );
    }

    #[test]
    fn the_safer_answer_wins() {
        let s = safer(&act(1, 0, 2.0, true), &act(1, 1, 0.5, true));
        assert_eq!((s.tau, s.armed), (0.5, 1));
        let s = safer(&act(1, 0, -2.0, true), &act(1, 1, -3.0, true));
        assert_eq!(s.tau, -2.0);
        let s = safer(&act(1, 0, 2.0, true), &act(1, 1, -0.1, true));
        assert_eq!(s.tau, 0.0);
        let s = safer(&act(1, 0, 2.0, true), &act(1, 1, 0.0, false));
        assert_eq!((s.tau, s.armed), (0.0, 0));
        let mut e = act(1, 1, 1.0, true);
        e.estop = 1;
        assert_eq!(safer(&act(1, 0, 1.0, true), &e).estop, 1);
    }

    #[test]
    fn one_supervisor_goes_out_at_once_two_are_voted_and_a_silent_one_is_left_out() {
        let mut v = Vote::new(500_000);
        // Alone: at once.
        assert_eq!(v.offer(&act(1, 0, 1.0, true), 0).map(|a| a.tau), Some(1.0));
        // A warming peer changes nothing.
        let mut w = act(2, 1, 0.1, true);
        w.flags = output_flags::WARMING;
        assert_eq!(v.offer(&w, 0), None);
        assert_eq!(v.offer(&act(2, 0, 1.0, true), 0).map(|a| a.tau), Some(1.0));
        // The peer answers warm: the first answer of a frame waits for the other's.
        assert_eq!(v.offer(&act(3, 1, 0.4, true), 0), None);
        assert_eq!(v.offer(&act(3, 0, 1.0, true), 5).map(|a| a.tau), Some(0.4));
        assert_eq!(v.offer(&act(4, 0, 1.0, true), 10), None);
        assert_eq!(v.due_ns(), Some(500_010));
        assert_eq!(v.offer(&act(4, 1, 0.4, true), 20).map(|a| a.tau), Some(0.4));
        // A disarmed answer needs no vote.
        assert_eq!(
            v.offer(&act(5, 1, 0.0, false), 30).map(|a| a.armed),
            Some(0)
        );
        // The peer goes silent: the held answer goes out alone after the wait ...
        assert_eq!(v.offer(&act(6, 0, 1.0, true), 40), None);
        assert_eq!(v.expire(100), None);
        assert_eq!(v.expire(500_040).map(|a| a.tau), Some(1.0));
        assert_eq!(v.offer(&act(7, 0, 1.0, true), 600_000), None);
        assert_eq!(v.expire(1_100_000).map(|a| a.tau), Some(1.0));
        // ... and two frames later it is no longer waited for.
        assert_eq!(
            v.offer(&act(8, 0, 1.0, true), 1_200_000).map(|a| a.tau),
            Some(1.0)
        );
    }

    /// A standby rig-io that noted both supervisors' answers votes from its first frame on.
    #[test]
    fn frames_numbered_afresh_forget_who_answered_the_old_ones() {
        let mut v = Vote::new(300_000);
        for seq in 5000..5004 {
            v.offer(&act(seq, 0, 0.5, true), seq * MS);
            v.offer(&act(seq, 1, 0.5, true), seq * MS);
        }
        // Both vote: the first answer of a frame waits for the other's.
        assert!(v.offer(&act(5004, 0, 0.5, true), 5004 * MS).is_none());
        assert!(v.offer(&act(5004, 1, 0.5, true), 5004 * MS).is_some());
        // A cold open: frames from 1 again, and only supervisor 0 still answers. Its answer
        // goes out at once; it is not held for a peer that answered only the old numbers.
        let t = 6000 * MS;
        assert_eq!(
            v.offer(&act(1, 0, 0.5, true), t).map(|a| a.stamp.seq),
            Some(1)
        );
        assert!(v.due_ns().is_none());
        // Once the peer answers a new frame, the two are voted again.
        assert!(v.offer(&act(2, 0, 0.5, true), t + 4 * MS).is_some());
        assert!(v.offer(&act(2, 1, 0.5, true), t + 4 * MS).is_none());
        assert!(v.offer(&act(3, 0, 0.5, true), t + 8 * MS).is_none());
        assert!(v
            .offer(&act(3, 1, 0.4, true), t + 8 * MS)
            .is_some_and(|a| a.tau == 0.4));
    }

    #[test]
    fn a_vote_that_noted_both_supervisors_holds_its_first_answer() {
        let mut fresh = Vote::new(500_000);
        let mut noted = Vote::new(500_000);
        for seq in 1..=5 {
            noted.note(&act(seq, 0, 3.8, true), 0);
            noted.note(&act(seq, 1, 0.6, true), 0);
        }
        assert_eq!(
            fresh.offer(&act(6, 0, 3.8, true), 0).map(|a| a.tau),
            Some(3.8)
        );
        assert_eq!(noted.offer(&act(6, 0, 3.8, true), 0), None);
        assert_eq!(
            noted.offer(&act(6, 1, 0.6, true), 5).map(|a| a.tau),
            Some(0.6)
        );
        // Noted a few frames before the takeover: still voted after `resume`.
        let mut late = Vote::new(500_000);
        late.note(&act(5, 0, 3.8, true), 0);
        late.note(&act(5, 1, 0.6, true), 0);
        late.resume(7);
        assert_eq!(late.offer(&act(9, 0, 3.8, true), 0), None);
        assert_eq!(
            late.offer(&act(9, 1, 0.6, true), 5).map(|a| a.tau),
            Some(0.6)
        );
    }
}
