//! The `rig-estimator` process: wakes on each measurement, runs [`crate::Estimator::step`],
//! publishes `rig/state`. Newest measurement wins if it ever falls behind.

use crate::Estimator;
use core::time::Duration;
use rig_bus::latency::LatencyRecorder;
use rig_bus::msg::{measurement_flags, output_flags, Measurement, ProcessKind, State, Text};
use rig_bus::now_ns;
use rig_bus::params::{Decision, ParamServer};
use rig_bus::poll::wait_listening;
use rig_bus::process::{CommonArgs, Node};
use rig_bus::stall::SeqJump;
use rig_bus::standby::{flags_for, Member, Signature};
use rig_model::config::ParamOwner;
use rig_model::RigFile;

/// The first line of `rig-estimator --help`.
pub const ABOUT: &str = "Joint rates (and accelerations) from measured angles";

pub fn run(args: CommonArgs) -> rig_bus::Result<()> {
    let rig = RigFile::load(args.rig.as_deref())?;
    let mut estimator = Estimator::from_rig(&rig)?;
    let mut s = Node::start_from_rig(ProcessKind::Estimator, &args, &rig)?;
    let measurements = s.bus.subscriber::<Measurement>(4)?;
    let states = s.bus.publisher::<State>()?;
    // One of a standby pair: the peer's states (a reader: it never wakes us) tell when ours
    // are warm enough to be used (rig_bus::standby).
    let replica = s.replica;
    let mut standby = Member::of_node(&s, &rig, JOIN_TOLERANCE, signature)?;
    let deadline_ns = rig.timing.actuation_deadline_us as u64 * 1000;
    let mut latency = LatencyRecorder::new("estimator", deadline_ns);
    let mut cycles = 0u64;
    let mut last_seq = 0u64;
    // Frames that came while we stood still are skipped by `latest()`: a jump of more than
    // the stall limit says so to the supervisor (docs/FAULTS.md "Stalls").
    let mut jump = SeqJump::new(rig.safety.max_consecutive_deadline_misses);
    // Run-time parameters (the rate filters), applied between two measurements; a restarted
    // estimator starts from those in force.
    let mut params = ParamServer::new(&s.bus, ProcessKind::Estimator, ParamOwner::Estimator, &rig)?;
    let restored = params.restore(|key, value| apply_param(&mut estimator, key, value));
    for (key, value) in &restored.applied {
        eprintln!("rig-estimator: {key} = {value}, in force before the restart");
    }
    for line in &restored.problems {
        eprintln!("rig-estimator: run-time parameter record: {line}; the rig file's value holds");
    }
    // From here on this thread's allocations are counted (the heartbeat carries them).
    s.enter_loop();
    while s.running() {
        let now = now_ns();
        let timeout = s.due_in_ns(now, 1_000_000);
        // Woken or timed out, the notification is consumed; the queue is looked at anyway.
        wait_listening(&[&measurements], &[], Duration::from_nanos(timeout));
        if let Some(m) = measurements.latest() {
            // A restarted rig-io numbers frames from 1 again: start the estimate afresh.
            if m.stamp.seq <= last_seq {
                estimator.reset();
            }
            let mut state = estimator.step(&m);
            let first = m.flags & measurement_flags::FIRST != 0;
            let stalled = jump.on_seq(m.stamp.seq, first).is_some();
            state.replica = replica;
            state.flags |= flags_for(standby.as_mut(), &state, stalled, now_ns());
            // Recorded before the send (which may hand the core to the controller).
            latency.record_since(m.stamp.t_rx_ns);
            states.send(&state)?;
            cycles += 1;
            last_seq = m.stamp.seq;
        }
        if let Some(member) = standby.as_mut() {
            let now = now_ns();
            let own = estimator.last();
            let mut turns = 0;
            member.watch_peer(now, |p, join| {
                let warming = p.flags & output_flags::WARMING != 0;
                if !join.joined() && !warming && own.stamp.seq != 0 {
                    // Started on another revolution than the peer: count the same one.
                    turns = ((p.theta - own.theta) / std::f64::consts::TAU).round() as i64;
                }
            });
            if turns != 0 {
                estimator.align_turns(turns);
            }
        }
        params.poll(last_seq + 1, |_, _, key, value| {
            apply_param(&mut estimator, key, value)
        });
        let now = now_ns();
        s.tick(now, cycles, last_seq, 0, &mut [&mut latency]);
    }
    Ok(())
}

/// How close a warming estimator's state must be to its peer's to count as warm: the angle
/// (as sine and cosine, the revolution aside) to 1 mrad, the rates to 0.02 rad/s.
const JOIN_TOLERANCE: [f64; 4] = [1e-3, 1e-3, 0.02, 0.02];

/// What a state is compared on between the two instances of a standby pair.
fn signature(st: &State) -> Signature {
    Signature {
        tag: st.valid,
        values: [st.theta.sin(), st.theta.cos(), st.theta_dot, st.phi_dot],
    }
}

/// One run-time parameter, set between two measurements (and by `rig replay`, before the frame
/// it was in force from).
pub fn apply_param(estimator: &mut Estimator, key: &str, value: f64) -> Decision {
    if estimator.set_param(key, value) {
        Decision::Applied
    } else {
        let mut t = Text::<96>::default();
        t.set("no joint's estimator takes this key");
        Decision::Refused(t)
    }
}
