//! The `rig-supervisor` process: waits on measurement, state, command, operator and heartbeat
//! notifications plus the current frame's deadline, feeds [`Supervisor`], publishes
//! `rig/actuation` and `rig/safety`.

use crate::machine::{Limits, Supervisor};
use core::time::Duration;
use rig_bus::latency::LatencyRecorder;
use rig_bus::msg::*;
use rig_bus::now_ns;
use rig_bus::poll::wait_listening;
use rig_bus::process::{CommonArgs, Node};
use rig_bus::standby::{Member, Offer, Pick, Signature};
use rig_model::RigFile;

/// The first line of `rig-supervisor --help`.
pub const ABOUT: &str = "Arm/disarm, torque limit, liveness, e-stop";

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Simulator lock-step only (`rig scenario`): wait up to this long for each frame's
    /// command instead of the real-time deadline, since the simulated plant waits for the
    /// answer. Never use it with a real board.
    #[arg(long, value_name = "MS", value_parser = rig_bus::args::millis)]
    pub lockstep_deadline_ms: Option<u32>,
}

/// Housekeeping period (staleness and liveness checks when nothing else wakes us); frames
/// wake us every period anyway while the stack runs.
const HOUSEKEEPING_NS: u64 = 4_000_000;

/// How often the instance's e-stop record is looked at, ns.
const ESTOP_CHECK_NS: u64 = 1_000_000_000;

pub fn run(args: Args) -> rig_bus::Result<()> {
    let rig = RigFile::load(args.common.rig.as_deref())?;
    let printer = spawn_printer(rig_bus::process::node_name(
        ProcessKind::Supervisor,
        args.common.replica,
    ));
    let mut s = Node::start_from_rig(ProcessKind::Supervisor, &args.common, &rig)?;
    // A new frame wakes us in real time, to hold its command deadline. In lock-step that
    // deadline is seconds long and the command follows the measurement anyway: a reader there
    // saves a wake-up per frame on the critical path's cores.
    let measurements = if args.lockstep_deadline_ms.is_some() {
        s.bus.reader::<Measurement>(4)
    } else {
        s.bus.subscriber::<Measurement>(4)
    }?;
    // States, heartbeats and lifecycle events are read on every wake-up but never wake us
    // (readers: nobody pays a notification for them): a state always precedes its frame's
    // command, and the others matter at the housekeeping rate.
    let states = s.bus.reader::<State>(4)?;
    let commands = s.bus.subscriber::<Command>(4)?;
    let operators = s.bus.subscriber::<OperatorRequest>(16)?;
    let heartbeats = s.bus.reader::<Heartbeat>(64)?;
    // The heartbeats we can see start here (rig replay feeds them from this time).
    s.inputs_open();
    let lifecycle = s.bus.reader::<Lifecycle>(16)?;
    // The history is the past: a hang before we started is not ours to judge.
    lifecycle.latest();
    let actuations = s.bus.publisher::<Actuation>()?;
    let safety = s.bus.publisher::<SafetyEvent>()?;
    let deadline_ns = rig.timing.actuation_deadline_us as u64 * 1000;
    let mut latency = LatencyRecorder::new("supervisor", deadline_ns);
    let mut limits = Limits::from_rig(&rig);
    if let Some(ms) = args.lockstep_deadline_ms {
        // rig-io gets the same flag and waits a little longer than we do.
        limits.command_deadline_ns = u64::from(ms.max(1)) * 800_000;
        // The simulated plant waits for the stack, so a wall-clock gap is no stall there.
        limits.stall_gap_ns = None;
        eprintln!("rig-supervisor: lock-step deadlines: {ms} ms per frame (simulator only)");
    }
    let mut sup = Supervisor::new(limits.clone());
    // Standby (rig_bus::standby): the first warm command of each frame, from either
    // controller; our actuations count (rig-io votes on them) once they matched the peer
    // supervisor's, read here without waking us.
    let replica = s.replica;
    let mut pick = Pick::default();
    let mut standby = Member::of_node(&s, &rig, JOIN_TOLERANCE, signature)?.map(|member| Standby {
        member,
        peer_armed_frames: 0,
        join_frames: rig.standby.join_frames,
    });
    // A latched e-stop outlives every process: one recorded before we started holds.
    let mut estop_recorded = rig_bus::estop::latched(&s.instance);
    if let Some(text) = &estop_recorded {
        eprintln!("rig-supervisor: {text}: staying e-stopped until `rig estop --clear`");
    }
    sup.set_estop_recorded(estop_recorded.is_some(), now_ns());
    let mut next_estop_check_ns = now_ns() + ESTOP_CHECK_NS;
    // Old operator requests queued before we started are not for us.
    operators.latest();
    let mut last_seq = 0;
    let estop_watch = rig_bus::estop::Watch::new(&s.instance);
    // Run-time parameters (torque limit, arm envelope), applied between two frames.
    let mut params = rig_bus::params::ParamServer::new(
        &s.bus,
        ProcessKind::Supervisor,
        rig_model::config::ParamOwner::Supervisor,
        &rig,
    )?;
    restore_params(&mut params, &mut sup);
    // From here on this thread's allocations are counted (the heartbeat carries them).
    s.enter_loop();
    while s.running() {
        let now = now_ns();
        let until = sup
            .next_deadline_ns()
            .saturating_sub(now)
            .min(HOUSEKEEPING_NS)
            .min(s.due_in_ns(now, 50_000))
            .max(50_000);
        // A readable listener's notification is consumed, and on a time-out every one's.
        wait_listening(
            &[&commands, &measurements, &operators],
            &[],
            Duration::from_nanos(until),
        );
        // Order matters: a new frame first (it expires the previous one), then its state and
        // command; heartbeats and operator requests in between are harmless.
        let now = now_ns();
        heartbeats.drain(|hb| sup.on_heartbeat(hb, now));
        lifecycle.drain(|ev| sup.on_lifecycle(ev, now));
        measurements.drain(|m| sup.on_measurement(m, now));
        states.drain(|st| {
            if st.flags & output_flags::WARMING == 0 {
                sup.on_state(st, now);
            }
        });
        commands.drain(|c| {
            if pick.offer(c.stamp.seq, c.flags, c.replica) != Offer::Skip {
                sup.on_command(c, now);
            }
        });
        operators.drain(|r| {
            if r.request == operator::ESTOP_CLEAR {
                // `rig estop --clear` removes the record first: look again before judging.
                estop_recorded = rig_bus::estop::latched(&s.instance);
                sup.set_estop_recorded(estop_recorded.is_some(), now);
            }
            sup.on_operator(r, now)
        });
        sup.tick(now_ns());
        if let Some(sb) = standby.as_mut() {
            let now = now_ns();
            sb.look_at_peer(&mut sup, now);
            if sup.take_own_stall() && sb.member.join.on_own_stall(now) {
                // We stood still while the peer held the frames: what we concluded about the
                // frames we missed is void (its answer and events go with it). Start again as
                // a fresh instance, disarmed; warm again and rejoin, armed if the peer is.
                sup = Supervisor::new(limits_in_force(&sup, &limits));
                sup.set_estop_recorded(estop_recorded.is_some(), now);
                sb.peer_armed_frames = 0;
            }
        }
        if let Some(mut act) = sup.take_actuation() {
            act.replica = replica;
            if let Some(sb) = standby.as_mut() {
                // Our own stalls are the machine's to judge (above), never flagged here.
                act.flags |= sb.member.own(&act, false, now_ns());
            }
            // Recorded before the send (which may hand the core to rig-io).
            latency.record_since(act.stamp.t_rx_ns);
            actuations.send(&act)?;
            last_seq = act.stamp.seq;
        }
        let pair = u8::from(standby.is_some());
        sup.drain_events(|ev| {
            // Which of a standby pair answered: `rig arm` waits for both (and, alone, for
            // none but this one).
            let ev = SafetyEvent {
                replica,
                pair,
                ..*ev
            };
            let _ = safety.send(&ev);
            // Printed by another thread: a slow or full stderr must never hold up this loop.
            let _ = printer.0.try_send(ev);
        });
        let now = now_ns();
        if sup.state() == arm_state::ESTOPPED && estop_recorded.is_none() {
            // Latched here (an operator request that did not come through `rig estop`):
            // record it, so a restarted supervisor or rig-io stays stopped too. Once per
            // e-stop, never per cycle.
            if let Err(err) = rig_bus::estop::latch(&s.instance, "rig-supervisor") {
                eprintln!("rig-supervisor: cannot record the e-stop: {err}");
            }
            estop_recorded = rig_bus::estop::latched(&s.instance);
            next_estop_check_ns = now + ESTOP_CHECK_NS;
        }
        if now >= next_estop_check_ns {
            // Once a second, off the per-frame path: `rig estop --clear` removed the record,
            // or something wrote one while our operator requests were lost. The text is read
            // (allocating) only when that changed.
            next_estop_check_ns = now + ESTOP_CHECK_NS;
            if estop_watch.latched_now() != estop_recorded.is_some() {
                estop_recorded = rig_bus::estop::latched(&s.instance);
            }
            sup.set_estop_recorded(estop_recorded.is_some(), now);
        }
        params.poll(last_seq + 1, |_, _, key, value| {
            apply_param(sup.limits_mut(), key, value)
        });
        s.tick(
            now,
            sup.counters().frames,
            last_seq,
            sup.state(),
            &mut [&mut latency],
        );
    }
    // Leave the motor at zero on the way out (rig-io's watchdog would do it anyway).
    let mut idle = sup.idle_actuation(now_ns());
    idle.replica = replica;
    let _ = actuations.send(&idle);
    // Let the printer finish the lines still queued.
    drop(printer.0);
    if let Some(t) = printer.1 {
        let _ = t.join();
    }
    Ok(())
}

/// How close a warming supervisor's answer must be to its peer's to count as warm: the same
/// arm state, the torque to 0.2 N·m (the controllers' own tolerance).
const JOIN_TOLERANCE: [f64; 4] = [f64::INFINITY, 0.0, 0.0, 0.0];

/// What an actuation is compared on between the two supervisors of a standby pair.
fn signature(a: &Actuation) -> Signature {
    Signature {
        tag: a.armed | (a.estop << 1),
        values: [a.tau, 0.0, 0.0, 0.0],
    }
}

/// The limits a restarted machine starts from: those in force (run-time changes kept), which
/// `Limits` the machine holds; `base` only supplies what is not run-time settable.
fn limits_in_force(sup: &Supervisor, base: &Limits) -> Limits {
    let mut l = base.clone();
    l.torque_limit_nm = sup.limits().torque_limit_nm;
    l.safety.arm_max_rate_rad_s = sup.limits().safety.arm_max_rate_rad_s;
    l
}

/// One supervisor of a standby pair.
struct Standby {
    member: Member<Actuation>,
    /// Frames in a row the warm peer answered armed.
    peer_armed_frames: u32,
    join_frames: u32,
}

impl Standby {
    /// Reads the peer's answers: for the join decision, to join armed beside an armed peer
    /// (only a fresh machine does: `Supervisor::join_armed`), and to follow its disarm
    /// (`Supervisor::on_peer_answer`).
    fn look_at_peer(&mut self, sup: &mut Supervisor, now: u64) {
        let armed_frames = &mut self.peer_armed_frames;
        // The join or leave line is said here, once per event.
        self.member.watch_peer(now, |a, _| {
            if a.flags & output_flags::WARMING == 0 {
                *armed_frames = if a.armed != 0 { *armed_frames + 1 } else { 0 };
                // Its disarm is ours too: it must hold when the peer then dies or hangs.
                sup.on_peer_answer(a, now);
            }
        });
        let join = &self.member.join;
        sup.set_peer_live(join.peer_live(now));
        if !join.joined() && *armed_frames >= self.join_frames && sup.state() == arm_state::DISARMED
        {
            sup.join_armed(now);
        }
    }
}

/// One run-time parameter of the supervisor, set between two frames (and by `rig replay`, at
/// the recorded change's time).
pub fn apply_param(limits: &mut Limits, key: &str, value: f64) -> rig_bus::params::Decision {
    match key {
        // The bound (the rig file's limit) is the ceiling: it only goes down from there.
        "safety.torque_limit_nm" => limits.torque_limit_nm = value,
        "safety.arm_max_rate_rad_s" => limits.safety.arm_max_rate_rad_s = value,
        _ => {
            let mut t = Text::<96>::default();
            t.set("not handled by rig-supervisor");
            return rig_bus::params::Decision::Refused(t);
        }
    }
    rig_bus::params::Decision::Applied
}

/// A supervisor restarted while the stack runs starts from the limits its predecessor had in
/// force (`rig param set`), not the rig file's: a lowered torque limit must not go back up
/// because the supervisor died or hung. A record that cannot be read is the worst case: the
/// torque limit drops to its lowest allowed value until someone sets it again.
fn restore_params(params: &mut rig_bus::params::ParamServer, sup: &mut Supervisor) {
    let restored = params.restore(|key, value| apply_param(sup.limits_mut(), key, value));
    for (key, value) in &restored.applied {
        eprintln!("rig-supervisor: {key} = {value}, in force before the restart");
    }
    for line in &restored.problems {
        eprintln!("rig-supervisor: run-time parameter record: {line}");
    }
    if restored.damaged {
        let floor = params
            .params()
            .iter()
            .find(|p| p.key == "safety.torque_limit_nm")
            .map_or(0.0, |p| p.min);
        sup.limits_mut().torque_limit_nm = floor;
        params.assume(
            "safety.torque_limit_nm",
            floor,
            "the parameter record was damaged",
        );
        eprintln!(
            "rig-supervisor: the record is damaged, so the torque limit may have been lowered: \
             holding it at {floor} N·m until `rig param set safety.torque_limit_nm VALUE`"
        );
    }
}

/// Events kept for printing when stderr is slow, before new ones are dropped.
const PRINT_QUEUE: usize = 64;

/// A thread that prints each transition or refusal as one line on stderr. Created before the
/// real-time setup, so it keeps normal scheduling; the bounded channel's buffer is allocated
/// here, so sending from the loop does not allocate and never blocks (`try_send`; a full queue
/// drops the line, `rig/safety` has it).
type Printer = (
    std::sync::mpsc::SyncSender<SafetyEvent>,
    Option<std::thread::JoinHandle<()>>,
);

fn spawn_printer(name: String) -> Printer {
    let (tx, rx) = std::sync::mpsc::sync_channel::<SafetyEvent>(PRINT_QUEUE);
    let handle = std::thread::Builder::new()
        .name("safety-print".into())
        .spawn(move || {
            for ev in rx {
                eprintln!("{name}: {}", describe(&ev));
            }
        })
        .ok();
    (tx, handle)
}

/// One line for people: "armed -> disarmed: stale state — newest state 13.1 ms old".
pub fn describe(ev: &SafetyEvent) -> String {
    format!(
        "{} -> {}: {}{}{}",
        arm_state::name(ev.from),
        arm_state::name(ev.to),
        reason::name(ev.reason),
        if ev.refused == 1 { " (refused)" } else { "" },
        if ev.detail.as_str().is_empty() {
            String::new()
        } else {
            format!(" — {}", ev.detail.as_str())
        }
    )
}
