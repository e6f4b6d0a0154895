//! The `rig-controller` process: wakes on each state estimate, runs
//! [`crate::Controller::step`], publishes `rig/command`.
//!
//! It also reads `rig/actuation` (what the supervisor let through: limited, zero when disarmed)
//! before each step: when the newest actuation is for the frame of the previous command, it is
//! handed to [`crate::Controller::applied`], so the observer integrates the torque the motor
//! really got and a disarm puts the law back to its start. If that frame's actuation has not
//! come (late or missed), the controller keeps its own quantised request as the input, unless
//! the last actuation seen said disarmed.

use crate::Controller;
use core::time::Duration;
use rig_bus::latency::LatencyRecorder;
use rig_bus::msg::{output_flags, Actuation, Command, ProcessKind, State};
use rig_bus::now_ns;
use rig_bus::poll::wait_readable;
use rig_bus::process::{CommonArgs, Node};
use rig_bus::stall::SeqJump;
use rig_bus::standby::{flags_for, safer, Member, Offer, Pick, Signature};
use rig_model::RigFile;

#[derive(Debug, clap::Parser)]
#[command(
    name = "rig-controller",
    version,
    about = "Control laws: swing-up, balance, RISE"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
}

/// What to hand to [`Controller::applied`] before the step after the command for frame
/// `last_seq`, given the newest actuation seen: (τ N·m, armed). None: no news, keep the
/// controller's own request.
pub fn feed_actuation(newest: Option<&Actuation>, last_seq: u64) -> Option<(f64, bool)> {
    let a = newest?;
    if last_seq != 0 && a.stamp.seq == last_seq {
        Some((a.tau, a.armed != 0))
    } else if a.armed == 0 {
        Some((0.0, false))
    } else {
        None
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

/// The newest frame's actuation from the warm supervisors: with two answering, the safer of
/// their answers, as rig-io applies it.
fn newest_actuation(actuations: &rig_bus::Sub<Actuation>, last: &mut Option<Actuation>) {
    actuations.drain(|a| {
        if a.flags & output_flags::WARMING != 0 {
            return;
        }
        *last = Some(match *last {
            Some(l) if l.stamp.seq == a.stamp.seq => safer(&l, a),
            Some(l) if l.stamp.seq > a.stamp.seq && a.stamp.seq > Pick::RESTART_FIRST => l,
            _ => *a,
        });
    });
}

pub fn run(args: Args) -> rig_bus::Result<()> {
    let rig = RigFile::load(args.common.rig.as_deref())?;
    let mut controller = Controller::from_rig(&rig)?;
    let mut s = Node::start_from_rig(ProcessKind::Controller, &args.common, &rig)?;
    let states = s.bus.subscriber::<State>(4)?;
    // Looked at when a state wakes us, never waking us itself (no notification to pay).
    let actuations = s.bus.reader::<Actuation>(4)?;
    let commands = s.bus.publisher::<Command>()?;
    // Standby (rig_bus::standby): the first warm state of each frame, from either estimator;
    // our commands count once they matched the peer controller's (a reader of them).
    let replica = s.replica;
    let mut pick = Pick::default();
    let mut standby = if args.common.standby {
        let kind = ProcessKind::Controller;
        Some(Member::new(
            &s.bus,
            &rig,
            kind,
            replica,
            JOIN_TOLERANCE,
            signature,
        )?)
    } else {
        None
    };
    let mut last_actuation: Option<Actuation> = None;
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
        // Woken or timed out, the notification is consumed and the queue looked at: a
        // listener left "notified" would never wake us again (rig_bus::Sub::clear_events).
        wait_readable(&[states.fd()], Duration::from_nanos(timeout));
        states.clear_events();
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
            newest_actuation(&actuations, &mut last_actuation);
            if let Some(a) = feed_actuation(last_actuation.as_ref(), last_seq) {
                controller.applied(a.0, a.1);
            }
            let mut command = controller.step(&state);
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
            let now = now_ns();
            member.absorb(now, |_, _| {});
            member.tick(now);
        }
        // A frame boundary: whatever changes here is in force from the next state on.
        tuning.poll(&mut controller, last_seq + 1);
        let now = now_ns();
        s.tick(now, cycles, last_seq, 0, &mut [&mut latency]);
    }
    Ok(())
}
