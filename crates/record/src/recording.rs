//! A recorded run, read back from one or more MCAP files (the parts of one `rig up` or `rig
//! scenario` log) into the bus messages the stack exchanged.

use crate::decode::Decode;
use crate::read::{self, Rec};
use rig_bus::msg::*;
use std::path::{Path, PathBuf};

/// Everything a replay needs from a log, each topic in time order.
#[derive(Debug, Default)]
pub struct Recording {
    pub files: Vec<PathBuf>,
    /// The rig file the run used (the log's `rig` metadata).
    pub rig_text: String,
    pub rig_source: String,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC of the recording, ns (maps stamps to wall time).
    pub clock_offset_ns: i64,
    /// By `t_rx_ns`.
    pub measurements: Vec<Measurement>,
    pub states: Vec<State>,
    pub commands: Vec<Command>,
    pub actuations: Vec<Actuation>,
    /// By `t_ns`.
    pub safety: Vec<SafetyEvent>,
    pub operators: Vec<OperatorRequest>,
    pub heartbeats: Vec<Heartbeat>,
    pub lifecycle: Vec<Lifecycle>,
    /// Run-time parameter answers and changes (`rig param`, Foxglove), by `t_ns`.
    pub params: Vec<ParamEvent>,
    /// The simulator's truth, by simulated time (copied into a replay's log, for plots).
    pub truth: Vec<Truth>,
}

fn decode_into<T: Decode>(
    out: &mut Vec<T>,
    data: &[u8],
    path: &Path,
    topic: &str,
    n: u64,
) -> Result<(), String> {
    let m = T::decode(data).map_err(|e| {
        format!(
            "{}: message {n} on {topic} cannot be read: {e}",
            path.display()
        )
    })?;
    out.push(m);
    Ok(())
}

impl Recording {
    /// Reads `paths` (one log, possibly in parts). A file that is not MCAP, is cut off or
    /// damaged, or holds a message that does not read back is an error naming it: a replay
    /// of part of a run would compare against outputs whose inputs are missing.
    pub fn load(paths: &[PathBuf]) -> Result<Recording, String> {
        if paths.is_empty() {
            return Err("no log given".into());
        }
        let mut rec = Recording::default();
        for path in paths {
            let bytes = read::read_file(path)?;
            let mut n = 0u64;
            let mut rig_text = None;
            let mut rig_source = None;
            let scan = read::scan(&bytes, |r| {
                match r {
                    Rec::Metadata(md) if md.name == "rig" => {
                        rig_text = md.metadata.get("text").cloned();
                        rig_source = md.metadata.get("source").cloned();
                    }
                    Rec::Metadata(md) if md.name == "logger" => {
                        if let Some(o) = md.metadata.get("clock_offset_ns") {
                            rec.clock_offset_ns = o.parse().unwrap_or(0);
                        }
                    }
                    Rec::Message { channel, data, .. } => {
                        n += 1;
                        let t = channel.topic.as_str();
                        match t {
                            "/rig/measurement" => {
                                decode_into(&mut rec.measurements, data, path, t, n)?
                            }
                            "/rig/state" => decode_into(&mut rec.states, data, path, t, n)?,
                            "/rig/command" => decode_into(&mut rec.commands, data, path, t, n)?,
                            "/rig/actuation" => decode_into(&mut rec.actuations, data, path, t, n)?,
                            "/rig/safety" => decode_into(&mut rec.safety, data, path, t, n)?,
                            "/rig/operator" => decode_into(&mut rec.operators, data, path, t, n)?,
                            "/rig/heartbeat" => decode_into(&mut rec.heartbeats, data, path, t, n)?,
                            "/rig/lifecycle" => decode_into(&mut rec.lifecycle, data, path, t, n)?,
                            "/rig/truth" => decode_into(&mut rec.truth, data, path, t, n)?,
                            "/rig/params" => decode_into(&mut rec.params, data, path, t, n)?,
                            _ => {}
                        }
                    }
                    _ => {}
                }
                Ok(())
            })
            .map_err(|e| format!("{}: {e}", path.display()))?;
            if let Some(why) = scan.stopped {
                return Err(format!(
                    "{}: the log is cut off or damaged ({why}); `rig log recover {}` writes \
                     what it holds into a complete file, which can then be replayed",
                    path.display(),
                    path.display()
                ));
            }
            if !scan.complete {
                return Err(format!(
                    "{}: the log was not closed (its logger was killed); `rig log recover {}` \
                     writes what it holds into a complete file, which can then be replayed",
                    path.display(),
                    path.display()
                ));
            }
            let Some(text) = rig_text else {
                return Err(format!(
                    "{}: no rig file stored in the log (metadata `rig`): not a rig log",
                    path.display()
                ));
            };
            if rec.rig_text.is_empty() {
                rec.rig_text = text;
                rec.rig_source = rig_source.unwrap_or_default();
            } else if rec.rig_text != text {
                return Err(format!(
                    "{}: its rig file differs from {}'s: not parts of one run",
                    path.display(),
                    rec.files[0].display()
                ));
            }
            rec.files.push(path.clone());
        }
        // The logger writes topic by topic as it drains them, and parts may come in any order.
        rec.measurements
            .sort_by_key(|m| (m.stamp.t_rx_ns, m.stamp.seq));
        rec.states.sort_by_key(|m| (m.stamp.t_rx_ns, m.stamp.seq));
        rec.commands.sort_by_key(|m| (m.stamp.t_rx_ns, m.stamp.seq));
        rec.actuations
            .sort_by_key(|m| (m.stamp.t_rx_ns, m.stamp.seq, m.t_ns));
        rec.safety.sort_by_key(|m| m.t_ns);
        rec.operators.sort_by_key(|m| m.t_ns);
        rec.heartbeats.sort_by_key(|m| m.t_ns);
        rec.lifecycle.sort_by_key(|m| m.t_ns);
        rec.params.sort_by_key(|m| m.t_ns);
        rec.truth.sort_by(|a, b| a.t_sim_s.total_cmp(&b.t_sim_s));
        // The same message in two parts (a rotation boundary) counts once.
        rec.measurements.dedup_by_key(|m| m.stamp);
        rec.states.dedup_by_key(|m| m.stamp);
        rec.commands.dedup_by_key(|m| m.stamp);
        if rec.measurements.is_empty() {
            return Err(format!(
                "{}: no measurements (rig/measurement) in the log: nothing to replay",
                rec.files[0].display()
            ));
        }
        Ok(rec)
    }
}
