//! The `rig-controller` process: wakes on each state estimate, runs
//! [`crate::Controller::step`], publishes `rig/command`.
//!
//! It also reads `rig/actuation` (what the supervisor let through: limited, zero when disarmed)
//! before each step: the actuation for the frame of the previous command is handed to
//! [`crate::Controller::applied`], so the observer integrates the torque the motor really got
//! and a disarm puts the law back to its start. If that frame's actuation has not come (late or
//! missed), the controller keeps its own quantised request as the input, unless the newest
//! actuation seen said disarmed ([`Answers`]).

use crate::Controller;
use core::time::Duration;
use rig_bus::latency::LatencyRecorder;
use rig_bus::msg::{output_flags, Actuation, Command, ProcessKind, State};
use rig_bus::now_ns;
use rig_bus::poll::wait_listening;
use rig_bus::process::{CommonArgs, Node};
use rig_bus::stall::SeqJump;
use rig_bus::standby::{flags_for, safer, Member, Offer, Pick, Signature};
use rig_model::RigFile;

/// The supervisors' answers (`rig/actuation`) the controller has read: the newest, and the
/// last few by frame. The one for the frame the law last stepped is what the board applied
/// after its last command. It is looked up by frame, not taken as the newest, because when
/// the controller is late it reads the supervisor's deadline answer for a frame together with
/// (or before) the step of that frame, and the newest alone then hides or misplaces it. That
/// also makes the answer fed to the law depend on what had been read, not on when: the replay
/// (rig-replay), which knows only when each answer was made, feeds its law through this too.
#[derive(Debug, Default, Clone, Copy)]
pub struct Answers {
    newest: Option<Actuation>,
    /// By `seq % RECENT`; a slot holds the newest frame of its residue.
    recent: [Option<Actuation>; Answers::RECENT],
}

impl Answers {
    const RECENT: usize = 4;

    /// One answer read. A warming supervisor's does not count; two supervisors answering one
    /// frame give the safer answer, as rig-io applies it; an older frame's does not replace a
    /// newer one's (unless rig-io restarted its numbering).
    pub fn offer(&mut self, a: &Actuation) {
        if a.flags & output_flags::WARMING != 0 {
            return;
        }
        let merge = |held: Option<Actuation>| match held {
            Some(l) if l.stamp.seq == a.stamp.seq => safer(&l, a),
            Some(l) if l.stamp.seq > a.stamp.seq && a.stamp.seq > Pick::RESTART_FIRST => l,
            _ => *a,
        };
        self.newest = Some(merge(self.newest));
        let slot = (a.stamp.seq % Self::RECENT as u64) as usize;
        self.recent[slot] = Some(merge(self.recent[slot]));
    }

    /// What to hand to [`Controller::applied`] before the step after the one for frame
    /// `last_seq`: (τ N·m, armed). None: no news, the law keeps its own request.
    pub fn feed(&self, last_seq: u64) -> Option<(f64, bool)> {
        let of_last = self.recent[(last_seq % Self::RECENT as u64) as usize]
            .filter(|a| last_seq != 0 && a.stamp.seq == last_seq);
        match (of_last, self.newest) {
            (Some(a), _) => Some((a.tau, a.armed != 0)),
            (None, Some(n)) if n.armed == 0 => Some((0.0, false)),
            _ => None,
        }
    }
}

/// How close a warming controller's command must be to its peer's to count as warm: the same
/// mode, the torque to 0.2 N·m.
const JOIN_TOLERANCE: [f64; 4] = [f64::INFINITY, 0.0, 0.0, 0.0];

/// What a command is compared on between the two instances of a standby pair.
fn signature(c: &Command) -> Signature {
    Signature {
        tag: c.mode,
        values: [c.tau_request, 0.0, 0.0, 0.0],
    }
}

/// The first line of `rig-controller --help`.
pub const ABOUT: &str = "Control laws: swing-up, balance, RISE";

pub fn run(args: CommonArgs) -> rig_bus::Result<()> {
    let rig = RigFile::load(args.rig.as_deref())?;
    let mut controller = Controller::from_rig(&rig)?;
    let mut s = Node::start_from_rig(ProcessKind::Controller, &args, &rig)?;
    let states = s.bus.subscriber::<State>(4)?;
    // Looked at when a state wakes us, never waking us itself (no notification to pay).
    let actuations = s.bus.reader::<Actuation>(4)?;
    let commands = s.bus.publisher::<Command>()?;
    // Standby (rig_bus::standby): the first warm state of each frame, from either estimator;
    // our commands count once they matched the peer controller's (a reader of them).
    let replica = s.replica;
    let mut pick = Pick::default();
    let mut standby = Member::of_node(&s, &rig, JOIN_TOLERANCE, signature)?;
    let mut answers = Answers::default();
    let deadline_ns = rig.timing.actuation_deadline_us as u64 * 1000;
    let mut latency = LatencyRecorder::new("controller", deadline_ns);
    let mut cycles = 0u64;
    let mut last_seq = 0u64;
    // A jump in the states we are handed is a stall of ours only if states piled up while
    // we stood still (a restarted estimator also jumps, but leaves one state; see
    // docs/FAULTS.md "Stalls").
    let mut jump = SeqJump::new(rig.safety.max_consecutive_deadline_misses);
    // Run-time parameters: looked at between two steps; a redesign runs on its own thread.
    let mut tuning = crate::params::Tuning::new(&s.bus, &rig, &mut controller)?;
    // From here on this thread's allocations are counted (the heartbeat carries them).
    s.enter_loop();
    while s.running() {
        let now = now_ns();
        let timeout = s.due_in_ns(now, 1_000_000);
        // Woken or timed out, the notification is consumed; the queue is looked at anyway.
        wait_listening(&[&states], &[], Duration::from_nanos(timeout));
        // The newest frame's first warm state (a standby pair sends each frame twice).
        let mut newest: Option<(State, bool)> = None;
        let mut queued = 0;
        states.drain(|st| match pick.offer(st.stamp.seq, st.flags, st.replica) {
            Offer::Take => {
                queued += 1;
                newest = Some((*st, false));
            }
            Offer::Restart => {
                queued = 1;
                newest = Some((*st, true));
            }
            Offer::Skip => {}
        });
        if let Some((state, restart)) = newest {
            let stalled = jump.on_seq(state.stamp.seq, false).is_some() && queued > 1;
            if restart {
                controller.reset();
            }
            // Taken just before the read: an answer decided after it (and published before the
            // read, a few hundred ns later) is the only kind the replay could miss.
            let t_answers_ns = now_ns();
            actuations.drain(|a| answers.offer(a));
            if let Some((tau, armed)) = answers.feed(last_seq) {
                controller.applied(tau, armed);
            }
            let mut command = controller.step(&state);
            command.t_answers_ns = t_answers_ns;
            command.replica = replica;
            command.flags |= flags_for(standby.as_mut(), &command, stalled, now_ns());
            // Recorded before the send: the notify wakes the supervisor, which may run
            // first on this core and would otherwise be counted here too.
            latency.record_since(state.stamp.t_rx_ns);
            commands.send(&command)?;
            cycles += 1;
            last_seq = state.stamp.seq;
        }
        if let Some(member) = standby.as_mut() {
            member.watch_peer(now_ns(), |_, _| {});
        }
        // A frame boundary: whatever changes here is in force from the next state on.
        tuning.poll(&mut controller, last_seq + 1);
        let now = now_ns();
        s.tick(now, cycles, last_seq, 0, &mut [&mut latency]);
    }
    Ok(())
}
