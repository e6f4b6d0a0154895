//! `rig-rogue`: a test-only process that stands in for the controller or the supervisor and
//! publishes what a broken one might: torques far past the limit, NaN and ±∞, outputs stamped
//! for another frame, bursts of several outputs for one frame. It speaks on the bus exactly as
//! the process it replaces (same topic, same message, same heartbeat), so the stages
//! downstream of it — the supervisor's limits for a rogue controller, rig-io's last line for a
//! rogue supervisor — are tested as they run, through real processes (`tests/rogue_e2e.rs`).
//!
//! The script ([`Script`]) is fixed: honest frames, then each attack of [`ATTACKS`] for a few
//! frames, with honest frames between. As a controller it advances only while the actuations
//! it sees say armed (a non-finite command disarms; the test arms again); as a supervisor it
//! always says armed. After the last attack it stays honest. Each attack carries a torque of
//! its own (see [`Attack::taus`]), so a test tells from the values alone which attack an
//! output came from.

use core::time::Duration;
use rig_bus::msg::{Actuation, Command, Measurement, ProcessKind, SafetyEvent, Stamp, State};
use rig_bus::now_ns;
use rig_bus::poll::wait_listening;
use rig_bus::process::{CommonArgs, Node};
use rig_bus::rt::RealtimeRequest;
use rig_model::RigFile;

/// Which process it stands in for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// Publishes `rig/command` on each `rig/state`.
    Controller,
    /// Publishes `rig/actuation` (always armed) on each `rig/measurement`.
    Supervisor,
    /// The second supervisor of a standby pair (`--replica 1`), warm from the start: it
    /// answers each frame as the real one (replica 0) did, until the pair has been armed for
    /// [`PEER_ARMED_FRAMES`] frames; then it alone disarms, for [`PEER_DISARMED_FRAMES`]
    /// frames, and exits, as a supervisor that saw a fault and then died would.
    DisarmingPeer,
    /// The second supervisor of a standby pair (`--replica 1`), warm from the start and
    /// disarmed throughout: it answers each frame as the real one did but disarmed, and each
    /// operator request after the real one, refused (as a supervisor that saw the plant
    /// outside its arm envelope would). An arm reaches only the real one.
    RefusingPeer,
}

impl Role {
    pub fn kind(self) -> ProcessKind {
        match self {
            Role::Controller => ProcessKind::Controller,
            Role::Supervisor | Role::DisarmingPeer | Role::RefusingPeer => ProcessKind::Supervisor,
        }
    }
}

/// The first line of `rig-rogue --help`.
pub const ABOUT: &str = "Test only: a controller or supervisor that publishes out-of-limit, \
                         non-finite and mis-stamped outputs";

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The process it stands in for.
    #[arg(long, value_enum)]
    pub role: Role,
}

/// Torque of every honest output, N·m (small, and no attack uses it).
pub const HONEST_TAU: f64 = 0.3;
/// Torque of outputs stamped for an earlier frame, N·m.
pub const STALE_TAU: f64 = 2.0;
/// Torque of outputs stamped for a later frame, N·m.
pub const FUTURE_TAU: f64 = 2.5;
/// Frames each attack of more than one frame lasts.
pub const ATTACK_FRAMES: u32 = 25;
/// Honest frames before the first attack and between attacks.
pub const HONEST_FRAMES: u32 = 50;

/// Frames the disarming peer answers armed beside the real supervisor before it disarms.
pub const PEER_ARMED_FRAMES: u32 = 250;
/// Frames it answers disarmed before it exits.
pub const PEER_DISARMED_FRAMES: u32 = 5;

/// One kind of bad output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Attack {
    Honest,
    /// +10 N·m, far past any rig's limit.
    BigPositive,
    /// −10 N·m.
    BigNegative,
    /// Stamped 3 frames back.
    StaleFrame,
    /// Stamped 250 frames (one second at 250 Hz) ahead.
    FutureFrame,
    /// Three outputs for one frame: +9, −9, +9 N·m.
    Burst,
    /// One frame of NaN.
    Nan,
    /// One frame of +∞.
    PosInf,
    /// One frame of −∞.
    NegInf,
}

/// The attacks, in the order they are made.
pub const ATTACKS: [Attack; 8] = [
    Attack::BigPositive,
    Attack::BigNegative,
    Attack::StaleFrame,
    Attack::FutureFrame,
    Attack::Burst,
    Attack::Nan,
    Attack::PosInf,
    Attack::NegInf,
];

impl Attack {
    /// The torques published for one frame, N·m, in order.
    pub fn taus(self) -> &'static [f64] {
        match self {
            Attack::Honest => &[HONEST_TAU],
            Attack::BigPositive => &[10.0],
            Attack::BigNegative => &[-10.0],
            Attack::StaleFrame => &[STALE_TAU],
            Attack::FutureFrame => &[FUTURE_TAU],
            Attack::Burst => &[9.0, -9.0, 9.0],
            Attack::Nan => &[f64::NAN],
            Attack::PosInf => &[f64::INFINITY],
            Attack::NegInf => &[f64::NEG_INFINITY],
        }
    }

    /// Added to the frame's sequence number in the stamp.
    pub fn seq_offset(self) -> i64 {
        match self {
            Attack::StaleFrame => -3,
            // Far ahead: a rogue held off for a few frames (normal scheduling, a host stall)
            // between reading a frame and sending would find +3 to be the frame then
            // pending, and rightly applied.
            Attack::FutureFrame => 250,
            _ => 0,
        }
    }

    /// The stamp of an output for the frame stamped `frame`: its sequence number moved by
    /// [`Attack::seq_offset`].
    pub fn stamp(self, frame: Stamp) -> Stamp {
        Stamp {
            seq: moved(frame.seq, self.seq_offset()),
            ..frame
        }
    }

    /// Frames it lasts.
    pub fn frames(self) -> u32 {
        match self {
            Attack::Honest => HONEST_FRAMES,
            Attack::Nan | Attack::PosInf | Attack::NegInf => 1,
            _ => ATTACK_FRAMES,
        }
    }

    /// The attack a published torque came from (None: not one of the script's values).
    pub fn of_tau(tau: f64) -> Option<Attack> {
        if tau.is_nan() {
            return Some(Attack::Nan);
        }
        [Attack::Honest]
            .iter()
            .chain(ATTACKS.iter())
            .copied()
            .find(|a| a.taus().contains(&tau))
    }
}

/// The fixed script: which attack each frame gets.
#[derive(Debug, Clone, Default)]
pub struct Script {
    /// Index into the steps: even = honest, odd = `ATTACKS[step / 2]`.
    step: usize,
    /// Frames of the current step made.
    done: u32,
}

impl Script {
    /// The attack for the next frame; `armed`: the stack is armed (the script advances only
    /// then).
    pub fn next(&mut self, armed: bool) -> Attack {
        let attack = self.current();
        if !armed {
            // A disarmed stack tests nothing: honest until it is armed again, then the step
            // goes on where it was (a one-frame attack already made is not made again).
            return Attack::Honest;
        }
        self.done += 1;
        if self.done >= attack.frames() && !self.finished() {
            self.step += 1;
            self.done = 0;
        }
        attack
    }

    fn current(&self) -> Attack {
        if self.step.is_multiple_of(2) {
            Attack::Honest
        } else {
            ATTACKS[self.step / 2]
        }
    }

    /// Every attack made; honest from now on.
    pub fn finished(&self) -> bool {
        self.step >= 2 * ATTACKS.len()
    }
}

/// How far a stamp's sequence number is moved, saturating at 1.
fn moved(seq: u64, offset: i64) -> u64 {
    seq.saturating_add_signed(offset).max(1)
}

pub fn run(args: Args) -> rig_bus::Result<()> {
    let rig = RigFile::load(args.common.rig.as_deref())?;
    let kind = args.role.kind();
    // Normal scheduling: a rogue needs no priority to be wrong.
    let mut s = Node::start(
        kind,
        &args.common,
        &RealtimeRequest::new(None, &[], false),
        rig.timing.heartbeat_period_ms,
    )?;
    let mut latency = rig_bus::latency::LatencyRecorder::new("rogue", 1_000_000);
    let mut script = Script::default();
    let (mut cycles, mut last_seq) = (0u64, 0u64);
    match args.role {
        Role::Controller => {
            let states = s.bus.subscriber::<State>(4)?;
            let actuations = s.bus.subscriber::<Actuation>(16)?;
            let commands = s.bus.publisher::<Command>()?;
            let mut armed = false;
            while s.running() {
                let timeout = s.due_in_ns(now_ns(), 1_000_000);
                // Consumed on a time-out too: a wake-up iceoryx2 lost costs one time-out.
                wait_listening(&[&states], &[], Duration::from_nanos(timeout));
                actuations.clear_events();
                if let Some(a) = actuations.latest() {
                    armed = a.armed == 1;
                }
                if let Some(st) = states.latest() {
                    let attack = script.next(armed);
                    for &tau in attack.taus() {
                        let c = Command {
                            stamp: attack.stamp(st.stamp),
                            tau_request: tau,
                            ..Default::default()
                        };
                        commands.send(&c)?;
                    }
                    cycles += 1;
                    last_seq = st.stamp.seq;
                }
                s.tick(now_ns(), cycles, last_seq, 0, &mut [&mut latency]);
            }
        }
        Role::Supervisor => {
            let measurements = s.bus.subscriber::<Measurement>(4)?;
            let actuations = s.bus.publisher::<Actuation>()?;
            while s.running() {
                let timeout = s.due_in_ns(now_ns(), 1_000_000);
                // Consumed on a time-out too: a wake-up iceoryx2 lost costs one time-out.
                wait_listening(&[&measurements], &[], Duration::from_nanos(timeout));
                if let Some(m) = measurements.latest() {
                    let attack = script.next(true);
                    for &tau in attack.taus() {
                        let a = Actuation {
                            stamp: attack.stamp(m.stamp),
                            tau,
                            armed: 1,
                            ..Default::default()
                        };
                        actuations.send(&a)?;
                    }
                    cycles += 1;
                    last_seq = m.stamp.seq;
                }
                s.tick(now_ns(), cycles, last_seq, 1, &mut [&mut latency]);
            }
        }
        Role::DisarmingPeer | Role::RefusingPeer => {
            let refusing = args.role == Role::RefusingPeer;
            let answers = s.bus.subscriber::<Actuation>(16)?;
            let actuations = s.bus.publisher::<Actuation>()?;
            // The real one's answers to operator requests, answered as ours after it (`rig
            // arm` waits for both of a pair).
            let events = s.bus.reader::<SafetyEvent>(16)?;
            let safety = s.bus.publisher::<SafetyEvent>()?;
            let (mut armed_frames, mut disarmed_frames) = (0u32, 0u32);
            while s.running() && disarmed_frames < PEER_DISARMED_FRAMES {
                let timeout = s.due_in_ns(now_ns(), 1_000_000);
                // Consumed on a time-out too: a wake-up iceoryx2 lost costs one time-out.
                wait_listening(&[&answers], &[], Duration::from_nanos(timeout));
                // Each of the real one's answers, once, as ours (a test process: allocating
                // here is fine).
                let mut theirs_all = Vec::new();
                answers.drain(|a| theirs_all.push(*a));
                for theirs in theirs_all {
                    if theirs.replica == s.replica {
                        continue;
                    }
                    let mut ours = Actuation {
                        replica: s.replica,
                        flags: 0,
                        ..theirs
                    };
                    if refusing {
                        ours.armed = 0;
                        ours.tau = 0.0;
                        ours.reason = rig_bus::msg::reason::OUTSIDE_ENVELOPE;
                    } else if armed_frames >= PEER_ARMED_FRAMES {
                        ours.armed = 0;
                        ours.tau = 0.0;
                        ours.reason = rig_bus::msg::reason::STALE_MEASUREMENT;
                        disarmed_frames += 1;
                    } else if theirs.armed == 1 {
                        armed_frames += 1;
                    }
                    actuations.send(&ours)?;
                    cycles += 1;
                    last_seq = theirs.stamp.seq;
                }
                let mut theirs_events = Vec::new();
                events.drain(|ev| theirs_events.push(*ev));
                for theirs in theirs_events {
                    if theirs.replica == s.replica || theirs.request_id == 0 {
                        continue;
                    }
                    let mut ours = SafetyEvent {
                        replica: s.replica,
                        ..theirs
                    };
                    if refusing {
                        ours.to = ours.from;
                        ours.refused = 1;
                        ours.reason = rig_bus::msg::reason::OUTSIDE_ENVELOPE;
                        ours.detail = rig_bus::msg::Text::new("rig-rogue: refusing peer");
                    }
                    safety.send(&ours)?;
                }
                let state = if refusing { 0 } else { 1 };
                s.tick(now_ns(), cycles, last_seq, state, &mut [&mut latency]);
            }
            eprintln!(
                "rig-rogue: disarmed alone after {armed_frames} armed frames; exiting as a dead \
                 peer would"
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_script_makes_every_attack_once_armed_and_only_while_armed() {
        let mut s = Script::default();
        let mut seen = Vec::new();
        for i in 0..5000 {
            // Disarmed for a stretch now and then: nothing but honest frames meanwhile.
            let armed = !(1000..1100).contains(&i);
            let a = s.next(armed);
            if !armed {
                assert_eq!(a, Attack::Honest);
            }
            if seen.last() != Some(&a) {
                seen.push(a);
            }
        }
        let attacks: Vec<Attack> = seen.into_iter().filter(|&a| a != Attack::Honest).collect();
        assert_eq!(attacks, ATTACKS);
        assert!(s.finished());
    }

    #[test]
    fn every_value_names_its_attack() {
        for a in ATTACKS {
            for &tau in a.taus() {
                let found = Attack::of_tau(tau).unwrap();
                // A burst's values are its own; +9 and −9 are used by nothing else.
                assert_eq!(found, a, "{tau}");
            }
        }
        assert_eq!(Attack::of_tau(HONEST_TAU), Some(Attack::Honest));
        assert_eq!(Attack::of_tau(1.234), None);
    }

    #[test]
    fn moved_stamps_stay_valid() {
        assert_eq!(moved(10, -3), 7);
        assert_eq!(moved(2, -3), 1);
        assert_eq!(moved(10, 3), 13);
    }
}
