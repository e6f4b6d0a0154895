//! The recorded inputs through the estimator, controller and supervisor code again, each
//! stage fed the replayed output of the stage before (so a changed estimator reaches the
//! commands), on the recording's own timing.
//!
//! # What is replayed, and on which clock
//!
//! - **rig-estimator** steps on every measurement the recorded estimator stepped on (those
//!   with a recorded state: a late estimator skips frames, and the replay skips the same ones).
//! - **rig-controller** steps on every state the recorded controller stepped on (those with a
//!   recorded command). Before each step it is handed the replayed actuations the supervisor
//!   had published before the frame was read, and feeds its law through
//!   [`rig_controller::process::Answers`] as the process does.
//! - **rig-supervisor** is fed the measurements, states, commands, heartbeats, lifecycle
//!   events and operator requests at the times it handled them in the recording. The log holds
//!   those times: each actuation carries the time the supervisor decided it (when the
//!   command came, or when its deadline expired), each safety event the time it was made, and
//!   an operator request is handled when its answer was. Heartbeats and lifecycle events are
//!   handed over at the supervisor's next recorded wake-up after they were sent. With the
//!   recording's own rig file this reproduces its decisions; with another one (a shorter
//!   deadline, say) they are judged on the same wake-ups: the replay does not invent the
//!   housekeeping wake-ups the log does not show (they decided nothing), so a changed limit
//!   that would have fired between two recorded wake-ups fires at the next one.
//!
//! # Run-time parameters
//!
//! Every change the log records as applied (`/rig/params`: `rig param set`, Foxglove, and the
//! values a restarted process restored) is applied again where it was in force: an estimator
//! or controller change before that law steps the frame the change names (`applied_seq`; a balance
//! weight is redesigned there, by the same computation as the process's design thread), a
//! supervisor change at the time it was made, after that wake-up's decisions, as the process
//! polls its requests after them.
//!
//! # Restarts
//!
//! Every process start in the log (its heartbeats' pid and start time) begins a segment: the
//! replay starts that law afresh where the restarted process did, at its first recorded
//! output, with the rig file's parameters and then those it restored. A supervisor segment
//! ends where `rig up` saw the process end.

use rig_bus::msg::*;
use rig_bus::stall::SeqJump;
use rig_controller::params::Applier;
use rig_controller::process::Answers;
use rig_controller::Controller;
use rig_estimator::Estimator;
use rig_model::RigFile;
use rig_supervisor::machine::{Limits, Supervisor};
use rig_supervisor::process::apply_param;
use std::collections::HashMap;

use rig_record::Recording;

/// The supervisor's command deadline in `rig scenario`'s lock-step runs, ms (the harness passes
/// it as `--lockstep-deadline-ms`; a rig file with `simulation.lock_step` was run that way).
pub const LOCKSTEP_DEADLINE_MS: u32 = 2000;

/// One process's run in the log.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub process: ProcessKind,
    pub pid: u32,
    /// CLOCK_MONOTONIC ns at its start (0: before the log, unknown).
    pub t_start_ns: u64,
    /// Where `rig up` saw it end, ns (u64::MAX: ran to the end of the log).
    pub t_end_ns: u64,
    /// Frames (seq) of its first and last recorded outputs, if any.
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
    /// Outputs the process made that the log lacks before its first heartbeat (a logger
    /// started late, or messages it dropped): the replayed law then starts from other inputs.
    pub missing_outputs: u64,
}

/// What the replay produced, in the recording's frame order.
#[derive(Debug, Default)]
pub struct Replayed {
    pub states: Vec<State>,
    pub commands: Vec<Command>,
    pub actuations: Vec<Actuation>,
    pub safety: Vec<SafetyEvent>,
    pub segments: Vec<Segment>,
    /// Things the replay could not take from the log exactly, for the report.
    pub notes: Vec<String>,
}

/// The recording's processes, one segment per pid seen in its heartbeats.
fn segments(rec: &Recording, kind: ProcessKind) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::new();
    for hb in rec.heartbeats.iter().filter(|h| h.process == kind as u8) {
        if out.iter().any(|s| s.pid == hb.pid) {
            continue;
        }
        out.push(Segment {
            process: kind,
            pid: hb.pid,
            t_start_ns: hb.t_start_ns,
            t_end_ns: u64::MAX,
            first_seq: None,
            last_seq: None,
            missing_outputs: 0,
        });
    }
    out.sort_by_key(|s| s.t_start_ns);
    for s in &mut out {
        // rig up's word on how it ended (exited, killed as hung, stopped).
        if let Some(ev) = rec.lifecycle.iter().find(|e| {
            e.pid == s.pid
                && matches!(
                    e.event,
                    lifecycle_event::EXITED | lifecycle_event::HUNG | lifecycle_event::STOPPED
                )
        }) {
            s.t_end_ns = ev.t_ns;
        }
    }
    if out.is_empty() {
        out.push(Segment {
            process: kind,
            pid: 0,
            t_start_ns: 0,
            t_end_ns: u64::MAX,
            first_seq: None,
            last_seq: None,
            missing_outputs: 0,
        });
    }
    out
}

/// Index of the segment a time falls in (the last one started at or before it).
fn segment_at(segs: &[Segment], t: u64) -> usize {
    segs.partition_point(|s| s.t_start_ns <= t)
        .saturating_sub(1)
}

/// Outputs the log lacks from the start of each segment: the first heartbeat of the pid says
/// how many frames it had handled by then (`cycles`), the log holds `n` of them.
fn count_missing(rec: &Recording, segs: &mut [Segment], outputs_until: impl Fn(u64, u64) -> u64) {
    for s in segs.iter_mut() {
        let Some(hb) = rec
            .heartbeats
            .iter()
            .find(|h| h.pid == s.pid && h.process == s.process as u8 && h.cycles > 0)
        else {
            continue;
        };
        let logged = outputs_until(s.t_start_ns, hb.t_ns);
        s.missing_outputs = hb.cycles.saturating_sub(logged);
    }
}

/// Supervisor limits as the process sets them (lock-step runs get the harness's deadline).
pub fn supervisor_limits(rig: &RigFile) -> Limits {
    let mut limits = Limits::from_rig(rig);
    if rig.simulation.lock_step {
        limits.command_deadline_ns = u64::from(LOCKSTEP_DEADLINE_MS) * 800_000;
        limits.stall_gap_ns = None;
    }
    limits
}

/// Runs the replay.
pub fn replay(rec: &Recording, rig: &RigFile) -> Result<Replayed, String> {
    let mut out = Replayed::default();
    let frames = &rec.measurements;
    let index: HashMap<Stamp, usize> = frames
        .iter()
        .enumerate()
        .map(|(i, m)| (m.stamp, i))
        .collect();
    let per_frame = |stamp: &Stamp| index.get(stamp).copied();
    let mut rec_state = vec![None; frames.len()];
    for s in &rec.states {
        if let Some(i) = per_frame(&s.stamp) {
            rec_state[i] = Some(*s);
        }
    }
    let mut rec_command = vec![None; frames.len()];
    for c in &rec.commands {
        if let Some(i) = per_frame(&c.stamp) {
            rec_command[i] = Some(*c);
        }
    }
    let mut rec_actuation = vec![None; frames.len()];
    for a in &rec.actuations {
        if let Some(i) = per_frame(&a.stamp) {
            // The first one the supervisor published for the frame is the frame's.
            rec_actuation[i].get_or_insert(*a);
        }
    }
    let unmatched = rec.states.len() + rec.commands.len()
        - rec_state.iter().flatten().count()
        - rec_command.iter().flatten().count();
    if unmatched > 0 {
        out.notes.push(format!(
            "{unmatched} states and commands name a frame the log has no measurement for; \
             they are not replayed"
        ));
    }
    // rig-io numbers every frame it reads: a gap in the log's numbering is frames the logger
    // lost (it fell behind), not frames the stack never had.
    let mut lost = 0u64;
    let mut first_lost = None;
    for w in frames.windows(2) {
        let new_numbering =
            w[1].flags & measurement_flags::FIRST != 0 || w[1].stamp.seq <= w[0].stamp.seq;
        if !new_numbering && w[1].stamp.seq > w[0].stamp.seq + 1 {
            lost += w[1].stamp.seq - w[0].stamp.seq - 1;
            first_lost.get_or_insert(w[0].stamp.seq + 1);
        }
    }
    if let Some(k) = first_lost {
        out.notes.push(format!(
            "the log lacks {lost} measurements the stack had (the first: frame {k}): the logger \
             fell behind, and the laws' inputs there are not in the log, so the replay cannot \
             be identical after frame {}",
            k - 1
        ));
    }
    if rec.actuations.iter().any(|a| a.t_ns == 0) {
        out.notes.push(
            "the log's actuations carry no decision times (a log from before they were \
             recorded): the supervisor's time line is approximated, its decisions may differ"
                .into(),
        );
    }

    let applied = |owner: ProcessKind| {
        rec.params
            .iter()
            .enumerate()
            .filter(move |(_, e)| e.status == param_status::APPLIED && e.owner == owner as u8)
    };
    // Each owner's changes as (frame index in force from, index into the recording's params).
    let changes_of = |owner: ProcessKind| {
        let mut c: Vec<(usize, usize)> = applied(owner)
            .filter_map(|(i, e)| Some((frame_in_force(frames, e)?, i)))
            .collect();
        c.sort_unstable();
        c
    };

    // ---- rig-estimator -----------------------------------------------------------------
    let mut est_segs = segments(rec, ProcessKind::Estimator);
    let mut states: Vec<Option<State>> = vec![None; frames.len()];
    {
        let est_changes = changes_of(ProcessKind::Estimator);
        let mut next_change = 0;
        let stall = rig.safety.max_consecutive_deadline_misses;
        let mut seg = usize::MAX;
        let mut est = Estimator::from_rig(rig)?;
        let mut jump = SeqJump::new(stall);
        let mut last_seq = 0u64;
        for (i, m) in frames.iter().enumerate() {
            if rec_state[i].is_none() {
                continue;
            }
            let k = segment_at(&est_segs, m.stamp.t_rx_ns);
            if k != seg {
                // A process start: a fresh estimator, as the restarted process was.
                seg = k;
                est = Estimator::from_rig(rig)?;
                jump = SeqJump::new(stall);
                last_seq = 0;
                est_segs[k].first_seq = Some(m.stamp.seq);
            }
            est_segs[k].last_seq = Some(m.stamp.seq);
            if m.stamp.seq <= last_seq {
                est.reset();
            }
            while let Some(&(j, e)) = est_changes.get(next_change) {
                if j > i {
                    break;
                }
                next_change += 1;
                let e = &rec.params[e];
                let _ = est.set_param(e.key.as_str(), e.value);
            }
            let mut s = est.step(m);
            let first = m.flags & measurement_flags::FIRST != 0;
            if jump.on_seq(m.stamp.seq, first).is_some() {
                s.flags |= output_flags::STALLED;
            }
            last_seq = m.stamp.seq;
            states[i] = Some(s);
        }
    }
    count_missing(rec, &mut est_segs, |from, until| {
        rec.states
            .iter()
            .filter(|s| s.stamp.t_rx_ns >= from && s.stamp.t_rx_ns <= until)
            .count() as u64
    });

    // ---- the supervisor's time line ---------------------------------------------------------
    // Times the recorded supervisor is known to have been awake (it decided something).
    let mut wakes: Vec<u64> = rec
        .actuations
        .iter()
        .map(|a| a.t_ns)
        .chain(rec.safety.iter().map(|e| e.t_ns))
        .filter(|&t| t != 0)
        .collect();
    wakes.sort_unstable();
    wakes.dedup();
    let next_wake = |t: u64| -> u64 {
        let i = wakes.partition_point(|&w| w < t);
        wakes.get(i).copied().unwrap_or(t)
    };
    // When the supervisor took each frame: when rig-io read it, unless a recorded decision
    // says the supervisor had not seen it yet (rig-io publishes a pile of frames read at once
    // one after another, all with the same read time; and the supervisor takes a frame some
    // µs after rig-io read it: a timer's decision in between names the frame before). An
    // event names the newest frame it had, except a missed deadline's, which taking the next
    // frame may raise before that frame counts: those hold back only frames of the same read.
    let mut taken: Vec<u64> = frames.iter().map(|m| m.stamp.t_rx_ns).collect();
    for e in &rec.safety {
        let named_before_taking = Supervisor::names_frame_before(e.reason);
        if let Some(&k) = index.get(&e.stamp) {
            for j in k + 1..frames.len() {
                let other_read = frames[j].stamp.t_rx_ns != e.stamp.t_rx_ns;
                if (named_before_taking && other_read) || taken[j] > e.t_ns {
                    break;
                }
                taken[j] = e.t_ns + 1;
            }
        }
    }
    let mut items: Vec<Item> = Vec::with_capacity(frames.len() * 4 + rec.heartbeats.len());
    for (i, &t_rx) in taken.iter().enumerate() {
        items.push(Item::at(t_rx, Input::Measurement(i)));
        // When the supervisor handled the frame's command: the decision it recorded for it.
        let t_cmd = match rec_actuation[i] {
            Some(a) if a.t_ns != 0 && a.reason != reason::NO_COMMAND => a.t_ns,
            // The deadline expired first: the command (if any) came after.
            Some(a) if a.t_ns != 0 => a.t_ns + 1,
            // No decision recorded: the next frame came first (or no supervisor ran).
            _ => frames
                .get(i + 1)
                .map_or(t_rx + 1, |n| n.stamp.t_rx_ns.max(t_rx) + 1),
        };
        if rec_state[i].is_some() {
            let t = if rec_command[i].is_some() {
                t_cmd
            } else {
                next_wake(t_rx + 1)
            };
            items.push(Item::at(t.max(t_rx), Input::State(i)));
        }
        if rec_command[i].is_some() {
            items.push(Item::at(t_cmd.max(t_rx), Input::Command(i)));
        }
    }
    for (i, hb) in rec.heartbeats.iter().enumerate() {
        items.push(Item::at(next_wake(hb.t_ns), Input::Heartbeat(i)));
    }
    for (i, ev) in rec.lifecycle.iter().enumerate() {
        items.push(Item::at(next_wake(ev.t_ns), Input::Lifecycle(i)));
    }
    // Operator requests, each handled when its answer was made. A request the logger missed
    // (it reads a new requester's port only once connected to it) is known by its answer.
    let mut operators = rec.operators.clone();
    let mut rebuilt = 0;
    for e in rec.safety.iter().filter(|e| e.request_id != 0) {
        if !operators.iter().any(|o| o.id == e.request_id) {
            operators.push(OperatorRequest {
                t_ns: e.t_ns,
                id: e.request_id,
                request: request_of_answer(e),
                _pad: [0; 7],
            });
            rebuilt += 1;
        }
    }
    if rebuilt > 0 {
        out.notes.push(format!(
            "{rebuilt} operator requests are not in the log, only their answers: each is \
             replayed as the request its answer says (an arm, a disarm, ...)"
        ));
    }
    for (i, op) in operators.iter().enumerate() {
        let answered = rec
            .safety
            .iter()
            .find(|e| e.request_id == op.id && e.t_ns >= op.t_ns)
            .map_or(op.t_ns, |e| e.t_ns);
        items.push(Item::at(answered, Input::Operator(i)));
    }
    // A change is polled after the decisions of the wake-up it was made in (the newest
    // recorded one before it); one a restarted supervisor restored is in force from its start.
    let mut restored_sup: Vec<usize> = Vec::new();
    for (i, e) in applied(ProcessKind::Supervisor) {
        if restored(e) {
            restored_sup.push(i);
        } else {
            let w = wakes.partition_point(|&w| w <= e.t_ns);
            let t = if w == 0 { e.t_ns } else { wakes[w - 1] };
            items.push(Item::at(t, Input::Param(i)));
        }
    }
    for &w in &wakes {
        items.push(Item::at(w, Input::Tick));
    }
    items.sort_by_key(|it| (it.t, it.input.order()));

    // ---- rig-controller and rig-supervisor, in time order -----------------------------------
    let mut ctl_segs = segments(rec, ProcessKind::Controller);
    let mut sup_segs = segments(rec, ProcessKind::Supervisor);
    // A supervisor decides something every frame while it runs: one that was killed or hung
    // ended after its last recorded decision (rig up notices the death later).
    for s in sup_segs.iter_mut().filter(|s| s.t_end_ns != u64::MAX) {
        let last = wakes
            .iter()
            .copied()
            .filter(|&w| w >= s.t_start_ns && w < s.t_end_ns)
            .max();
        if let Some(w) = last {
            s.t_end_ns = w + 1;
        }
    }
    // A started supervisor takes frames only once its ports are connected: from the frame of
    // its first recorded decision (it sees heartbeats and requests from its start).
    let mut sup_active: Vec<u64> = Vec::with_capacity(sup_segs.len());
    for s in &sup_segs {
        let first = rec
            .actuations
            .iter()
            .filter(|a| a.t_ns >= s.t_start_ns && a.t_ns < s.t_end_ns)
            .map(|a| a.stamp.t_rx_ns)
            .min();
        sup_active.push(first.unwrap_or(s.t_start_ns));
    }
    let limits = supervisor_limits(rig);
    let mut ctl = ControllerRun::new(rig)?;
    ctl.changes = changes_of(ProcessKind::Controller);
    let mut commands: Vec<Option<Command>> = vec![None; frames.len()];
    let mut sup: Option<(usize, Supervisor)> = None;
    let mut sup_seg_done = vec![false; sup_segs.len()];
    let mut k = 0;
    while k < items.len() {
        let t = items[k].t;
        // The supervisor alive at t: a restarted one starts afresh, a dead one sees nothing.
        let seg = segment_at(&sup_segs, t);
        let alive = sup_segs[seg].t_start_ns <= t && t < sup_segs[seg].t_end_ns;
        if !alive {
            sup = None;
        } else if sup.as_ref().is_none_or(|(s, _)| *s != seg) && !sup_seg_done[seg] {
            sup_seg_done[seg] = true;
            let mut s = Supervisor::new(limits.clone());
            // A latched e-stop outlives the process: the newest actuation before says so.
            let latched = rec
                .actuations
                .iter()
                .rev()
                .find(|a| a.t_ns != 0 && a.t_ns < t)
                .is_some_and(|a| a.estop != 0);
            s.set_estop_recorded(latched, t);
            let (from, until) = (sup_segs[seg].t_start_ns, sup_segs[seg].t_end_ns);
            for e in restored_sup.iter().map(|&i| &rec.params[i]) {
                if e.t_ns >= from && e.t_ns < until {
                    let _ = apply_param(s.limits_mut(), e.key.as_str(), e.value);
                }
            }
            sup = Some((seg, s));
        }
        let start_ns = sup_segs[seg].t_start_ns;
        let active_ns = sup_active[seg];
        let framed = |i: usize| frames[i].stamp.t_rx_ns >= active_ns;
        // One wake-up: everything handled at t, in the order the process drains its topics.
        let end = k + items[k..].iter().take_while(|it| it.t == t).count();
        let mut polled: Vec<usize> = Vec::new();
        for it in &items[k..end] {
            match it.input {
                Input::Command(i) => {
                    let inputs = (rec, &rec_command[..], &states[..], &out.actuations[..]);
                    ctl.step_until(i, rig, inputs, &mut ctl_segs, &mut commands)?;
                    if let (Some(c), Some((_, s))) = (commands[i], sup.as_mut()) {
                        if framed(i) {
                            s.on_command(&c, t);
                        }
                    }
                }
                _ => {
                    let Some((_, s)) = sup.as_mut() else { continue };
                    match it.input {
                        Input::Heartbeat(i) if rec.heartbeats[i].t_ns >= start_ns => {
                            s.on_heartbeat(&rec.heartbeats[i], t)
                        }
                        Input::Lifecycle(i) if rec.lifecycle[i].t_ns >= start_ns => {
                            s.on_lifecycle(&rec.lifecycle[i], t)
                        }
                        Input::Measurement(i) if framed(i) => s.on_measurement(&frames[i], t),
                        Input::State(i) if framed(i) => {
                            if let Some(st) = &states[i] {
                                s.on_state(st, t)
                            }
                        }
                        Input::Param(i) => polled.push(i),
                        Input::Operator(i) => {
                            // Handled at its answer's time, which is in this segment (a
                            // requester re-sends until it hears back).
                            let r = &operators[i];
                            if r.request == operator::ESTOP_CLEAR {
                                // `rig estop --clear` removes the record before it asks; one
                                // still there is refused (the recorded answer says which).
                                let kept = rec.safety.iter().any(|e| {
                                    e.request_id == r.id
                                        && e.refused != 0
                                        && e.reason == reason::ESTOP
                                });
                                s.set_estop_recorded(kept, t);
                            }
                            s.on_operator(r, t)
                        }
                        _ => {}
                    }
                }
            }
        }
        if let Some((_, s)) = sup.as_mut() {
            s.tick(t);
            collect(s, &mut out);
            for e in polled.iter().map(|&i| &rec.params[i]) {
                let _ = apply_param(s.limits_mut(), e.key.as_str(), e.value);
            }
        }
        k = end;
    }
    // Frames whose command item never came up (no supervisor time line): still computed.
    if !frames.is_empty() {
        let inputs = (rec, &rec_command[..], &states[..], &out.actuations[..]);
        ctl.step_until(frames.len() - 1, rig, inputs, &mut ctl_segs, &mut commands)?;
    }
    count_missing(rec, &mut ctl_segs, |from, until| {
        rec.commands
            .iter()
            .filter(|s| s.stamp.t_rx_ns >= from && s.stamp.t_rx_ns <= until)
            .count() as u64
    });
    for s in &mut sup_segs {
        let acts = rec
            .actuations
            .iter()
            .filter(|a| a.t_ns >= s.t_start_ns && a.t_ns < s.t_end_ns);
        s.first_seq = acts.clone().map(|a| a.stamp.seq).next();
        s.last_seq = acts.map(|a| a.stamp.seq).next_back();
    }
    out.states = states.into_iter().flatten().collect();
    out.commands = commands.into_iter().flatten().collect();
    out.segments = est_segs
        .into_iter()
        .chain(ctl_segs)
        .chain(sup_segs)
        .filter(|s| s.pid != 0 || s.first_seq.is_some())
        .collect();
    Ok(out)
}

/// A value a restarted process applied again from its record before its loop (or assumed
/// after a damaged one): announced with the owner as its source and no frame.
fn restored(e: &ParamEvent) -> bool {
    e.applied_seq == 0 && e.source == e.owner
}

/// The frame (index) from which an applied change was in force: the frame numbered
/// `applied_seq` nearest in time to the change (rig-io's numbering restarts with rig-io), or,
/// for a value restored by a restarted process (`applied_seq` 0: in force from its first
/// step), the first frame read after it.
fn frame_in_force(frames: &[Measurement], e: &ParamEvent) -> Option<usize> {
    let after = frames.partition_point(|m| m.stamp.t_rx_ns < e.t_ns);
    if restored(e) || e.applied_seq == 0 {
        return (after < frames.len()).then_some(after);
    }
    let gap = |m: &Measurement| m.stamp.t_rx_ns.abs_diff(e.t_ns);
    frames
        .iter()
        .enumerate()
        .filter(|(_, m)| m.stamp.seq == e.applied_seq)
        .min_by_key(|(_, m)| gap(m))
        .map(|(j, _)| j)
        // A frame the logger lost: the next one read.
        .or_else(|| (after < frames.len()).then_some(after))
}

/// The request an answer answers: what the supervisor says it did, or refused to do.
fn request_of_answer(e: &SafetyEvent) -> u8 {
    match e.reason {
        reason::OPERATOR_ARM => operator::ARM,
        reason::OPERATOR_DISARM => operator::DISARM,
        reason::ESTOP_CLEARED => operator::ESTOP_CLEAR,
        reason::ESTOP if e.refused == 0 && e.to == arm_state::ESTOPPED => operator::ESTOP,
        reason::ESTOP
            if e.from == arm_state::ESTOPPED && e.detail.as_str().contains("recorded") =>
        {
            operator::ESTOP_CLEAR
        }
        reason::NONE if e.refused == 0 => operator::QUERY,
        // "Already": armed when asked to arm, disarmed when asked to disarm.
        reason::ALREADY if e.from == arm_state::DISARMED => operator::DISARM,
        reason::ALREADY if e.from == arm_state::ESTOPPED => operator::ESTOP_CLEAR,
        // Every other refusal is of an arm (the only request with conditions).
        _ => operator::ARM,
    }
}

fn collect(s: &mut Supervisor, out: &mut Replayed) {
    if let Some(a) = s.take_actuation() {
        out.actuations.push(a);
    }
    s.drain_events(|e| out.safety.push(*e));
}

/// The recording, its commands and the replayed states and actuations so far.
type Inputs<'a> = (
    &'a Recording,
    &'a [Option<Command>],
    &'a [Option<State>],
    &'a [Actuation],
);

/// The controller's run through the recorded frames, one law per process segment.
struct ControllerRun {
    law: Controller,
    /// Run-time parameters applied to `law` since its segment began.
    applier: Applier,
    /// The controller's applied changes: (frame index in force from, index into the
    /// recording's params), in frame order; `changes[next_change..]` are still to come.
    changes: Vec<(usize, usize)>,
    next_change: usize,
    seg: usize,
    last_seq: u64,
    answers: Answers,
    /// Replayed actuations looked at so far (they come in time order).
    seen: usize,
    jump: SeqJump,
    next: usize,
}

impl ControllerRun {
    fn new(rig: &RigFile) -> Result<Self, String> {
        Ok(Self {
            law: Controller::from_rig(rig)?,
            applier: Applier::new(rig),
            changes: Vec::new(),
            next_change: 0,
            seg: usize::MAX,
            last_seq: 0,
            answers: Answers::default(),
            seen: 0,
            jump: SeqJump::new(rig.safety.max_consecutive_deadline_misses),
            next: 0,
        })
    }

    /// Steps the law on every frame up to `upto` it has not stepped yet, in frame order (as
    /// the process), each command into `out`.
    fn step_until(
        &mut self,
        upto: usize,
        rig: &RigFile,
        (rec, rec_command, states, actuations): Inputs<'_>,
        segs: &mut [Segment],
        out: &mut [Option<Command>],
    ) -> Result<(), String> {
        while self.next <= upto {
            let i = self.next;
            self.next += 1;
            let (Some(recorded), Some(state)) = (rec_command[i], states[i]) else {
                continue;
            };
            let t_rx = rec.measurements[i].stamp.t_rx_ns;
            let k = segment_at(segs, t_rx);
            if k != self.seg {
                // A fresh law, with the rig file's parameters: the changes before are its
                // predecessor's (those it restored come again, after its start).
                let changes = std::mem::take(&mut self.changes);
                *self = Self {
                    seg: k,
                    seen: self.seen,
                    next: self.next,
                    next_change: self.next_change,
                    changes,
                    ..Self::new(rig)?
                };
                segs[k].first_seq = Some(state.stamp.seq);
            }
            while let Some(&(j, e)) = self.changes.get(self.next_change) {
                if j > i {
                    break;
                }
                self.next_change += 1;
                let e = &rec.params[e];
                let _ = self
                    .applier
                    .apply(&mut self.law, rig, e.key.as_str(), e.value);
            }
            segs[k].last_seq = Some(state.stamp.seq);
            if state.stamp.seq <= self.last_seq {
                self.law.reset();
            }
            // The actuations decided before the controller read them for this step (its
            // command says when; older logs: before the frame was read). A restarted process's
            // reader sees only those published since it started.
            let start = segs[k].t_start_ns;
            let read_ns = match recorded.t_answers_ns {
                0 => t_rx,
                t => t,
            };
            while self.seen < actuations.len() && actuations[self.seen].t_ns < read_ns {
                if actuations[self.seen].t_ns >= start {
                    self.answers.offer(&actuations[self.seen]);
                }
                self.seen += 1;
            }
            if let Some((tau, armed)) = self.answers.feed(self.last_seq) {
                self.law.applied(tau, armed);
            }
            let mut c = self.law.step(&state);
            // When it read its answers is the process's timing, an input here.
            c.t_answers_ns = recorded.t_answers_ns;
            // A stall is a jump the process woke to with states piled up: the pile is timing
            // the log does not hold, so the recorded flag says whether there was one.
            let jumped = self.jump.on_seq(state.stamp.seq, false).is_some();
            if jumped && recorded.flags & output_flags::STALLED != 0 {
                c.flags |= output_flags::STALLED;
            }
            self.last_seq = state.stamp.seq;
            out[i] = Some(c);
        }
        Ok(())
    }
}

/// One input of the supervisor's time line.
#[derive(Debug, Clone, Copy)]
struct Item {
    t: u64,
    input: Input,
}

impl Item {
    fn at(t: u64, input: Input) -> Self {
        Self { t, input }
    }
}

#[derive(Debug, Clone, Copy)]
enum Input {
    Heartbeat(usize),
    Lifecycle(usize),
    Measurement(usize),
    State(usize),
    Command(usize),
    Operator(usize),
    /// An applied supervisor parameter (index into the recording's params).
    Param(usize),
    Tick,
}

impl Input {
    /// The order the process drains its topics in one wake-up.
    fn order(&self) -> u8 {
        match self {
            Input::Heartbeat(_) => 0,
            Input::Lifecycle(_) => 1,
            Input::Measurement(_) => 2,
            Input::State(_) => 3,
            Input::Command(_) => 4,
            Input::Operator(_) => 5,
            Input::Tick => 6,
            // Polled after the wake-up's decisions.
            Input::Param(_) => 7,
        }
    }
}
