//! `rig replay LOG --score NAME`: a scenario's targets scored on a replay of its log.
//!
//! The loop is open: the plant's motion (`rig/truth`) is the recording's, whatever the
//! replayed law commands. The trace is the scenario's own (truth from the log, released at
//! the same frame), with the applied torque, the request and the mode taken from the replay:
//! the scores on the plant's motion are the recording's, those on the commands (torque limit,
//! chatter, mode) are the replay's.

use super::{score, spec, truth_sample};
use rig_bus::msg::{Actuation, Command, ControllerMode};
use rig_model::RigFile;
use rig_record::Recording;
use rig_sim::Trace;
use std::collections::HashMap;

/// Scores a replay's log (`rig-replay -o`: the recording's plant side, the replay's commands
/// and actuations) with scenario `name`'s targets: (passed, the score's text).
pub fn score_replay(name: &str, replay: &Recording) -> Result<(bool, String), String> {
    let s = spec(name)?;
    let rec = replay;
    if rec.truth.is_empty() {
        return Err(format!(
            "--score {name}: the log holds no rig/truth (a run on a real board): scenarios \
             score the simulated plant's true state"
        ));
    }
    // The frame of each board time stamp, and the replay's outputs per frame.
    let frame_of_ms: HashMap<u32, u64> = rec
        .measurements
        .iter()
        .map(|m| (m.t_board_ms, m.stamp.seq))
        .collect();
    let act: HashMap<u64, &Actuation> =
        replay.actuations.iter().map(|a| (a.stamp.seq, a)).collect();
    let cmd: HashMap<u64, &Command> = replay.commands.iter().map(|c| (c.stamp.seq, c)).collect();
    let mut samples = Vec::with_capacity(rec.truth.len());
    let mut released_at = None;
    let mut mode = ControllerMode::Idle as u8;
    for t in &rec.truth {
        if released_at.is_none() && s.releases_at(t) {
            released_at = Some(t.t_sim_s);
        }
        let Some(t0) = released_at else { continue };
        let seq = frame_of_ms.get(&t.t_board_ms);
        let c = seq.and_then(|q| cmd.get(q));
        if let Some(c) = c {
            mode = c.mode;
        }
        // The scenario's sample, with the replay's torque, request and mode.
        let mut x = truth_sample(t, t.t_sim_s - t0);
        x.tau = seq.and_then(|q| act.get(q)).map_or(0.0, |a| a.tau);
        x.tau_request = c.map_or(x.tau, |c| c.tau_request);
        x.mode = mode;
        samples.push(x);
    }
    let trace = Trace {
        period_s: RigFile::from_str(&replay.rig_text)
            .map_err(|e| format!("the replay's rig file: {e}"))?
            .link
            .period_s(),
        samples,
    };
    let mut out = String::from(
        "open loop: the plant's motion is the recording's (it did not react to the replayed \
         commands); the scores on torque and mode are the replay's\n",
    );
    let passed = score(name, &s, &trace, &mut out);
    Ok((passed, out))
}
