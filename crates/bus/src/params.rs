//! Run-time parameters over the bus: `rig/param/request` (from `rig param` and `rig-bridge`)
//! and `rig/params` (answers and every applied change, recorded by the logger).
//!
//! Why publish-subscribe with a reply topic rather than iceoryx2 request-response or a
//! blackboard: every answer and every change is then an ordinary message on `rig/params`, which
//! the logger records (the MCAP's `/rig/params`), `rig top` and the bridge read like any other
//! topic, and late subscribers get the recent changes as history; the same fixed-size message,
//! [`Topic`] settings and readers serve it as every other service, with nothing new to open or
//! clean. A request reaches every owner at once (each answers for its own keys), which
//! request-response, one server per service, does not give without a router.
//!
//! The owner ([`ParamServer`]) reads requests with a [`Bus::reader`] at its loop's wake-ups:
//! nobody notifies it, so a tool asking costs the control path nothing until the owner looks,
//! and a change is applied between two frames. Checking a request, the answer and its detail
//! text do not allocate ([`Text`] is written with `write!`).
//!
//! An applied value outlives its owner: each owner keeps the values in force in a record in the
//! instance's runtime directory (`<runtime dir>/params.<process>`, e.g. `params.supervisor`, [`record_path`]), rewritten
//! at each applied change (once per operator action, never per frame; no allocation), and a
//! restarted owner starts from it ([`ParamServer::restore`]). Without it, a torque limit lowered
//! with `rig param set` would silently go back up when the supervisor dies or hangs and is
//! restarted. `rig up` removes the records when it starts ([`clear_records`]): a new stack
//! starts from its rig file.

use crate::bus::{Bus, BusError, Pub, Sub};
use crate::clock::now_ns;
use crate::msg::*;
use core::fmt::Write;
use rig_model::config::{ParamOwner, RuntimeParam};
use rig_model::RigFile;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What the owner does with a set that is within bounds.
pub enum Decision {
    /// Applied now (from the next frame on).
    Applied,
    /// Accepted; the owner calls [`ParamServer::complete`] when it is in force (an LQR
    /// redesign running off the control path).
    Pending,
    /// Refused by the owner (e.g. the new design is not stable).
    Refused(Text<96>),
}

/// The run-time parameters one process owns, and their current values.
pub struct ParamServer {
    kind: ProcessKind,
    params: Vec<RuntimeParam>,
    requests: Sub<ParamRequest>,
    events: Pub<ParamEvent>,
    record: Record,
}

/// The owner's record of the values in force: paths built and the text buffer reserved once, so
/// that rewriting it in the loop does not allocate (std builds short paths' C strings on the
/// stack).
struct Record {
    path: PathBuf,
    tmp: PathBuf,
    text: Vec<u8>,
}

/// Path of `kind`'s record of its applied run-time parameters in `instance`.
pub fn record_path(instance: &crate::Instance, kind: ProcessKind) -> PathBuf {
    instance
        .runtime_dir()
        .join(format!("params.{}", kind.name()))
}

/// Removes every process's record (a new stack starts from its rig file); how many there were.
pub fn clear_records(instance: &crate::Instance) -> usize {
    let Ok(dir) = std::fs::read_dir(instance.runtime_dir()) else {
        return 0;
    };
    dir.flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("params."))
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

/// What [`ParamServer::restore`] found in the record a predecessor left.
#[derive(Debug, Default)]
pub struct Restored {
    /// Keys applied again, with their values.
    pub applied: Vec<(&'static str, f64)>,
    /// Lines for people: entries not applied (unknown key, out of bounds, refused) and why.
    pub problems: Vec<String>,
    /// The record is there but could not be read or parsed in full: the owner must assume the
    /// worst (the supervisor holds its torque limit at the bound's minimum).
    pub damaged: bool,
}

/// Parses a record: `key = value` lines, `#` comments. Err names the first bad line.
fn parse_record(text: &str) -> Result<Vec<(&str, f64)>, String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let parsed = line
            .split_once('=')
            .and_then(|(k, v)| Some((k.trim(), v.trim().parse::<f64>().ok()?)));
        match parsed {
            Some((k, v)) if !k.is_empty() => out.push((k, v)),
            _ => return Err(format!("line {}: {line:?} is not `key = number`", n + 1)),
        }
    }
    Ok(out)
}

impl ParamServer {
    /// The parameters of `rig` that `owner` applies (none: still answers nothing, costs one
    /// empty read per wake-up).
    pub fn new(
        bus: &Bus,
        kind: ProcessKind,
        owner: ParamOwner,
        rig: &RigFile,
    ) -> Result<Self, BusError> {
        let params = rig
            .runtime_params()
            .into_iter()
            .filter(|p| p.owner == owner)
            .collect();
        let requests = bus.reader::<ParamRequest>(16)?;
        // Requests queued before we started were for a predecessor.
        requests.latest();
        let path = record_path(bus.instance(), kind);
        let mut tmp = path.clone().into_os_string();
        // Per process: the two instances of a standby pair keep one record between them.
        tmp.push(format!(".{}.tmp", std::process::id()));
        Ok(ParamServer {
            kind,
            params,
            requests,
            events: bus.publisher::<ParamEvent>()?,
            record: Record {
                path,
                tmp: tmp.into(),
                text: Vec::with_capacity(8192),
            },
        })
    }

    /// Applies again the values a predecessor (this process before a restart) had in force,
    /// from its record; call before the loop. `set` is asked as for a request (the bounds are
    /// checked first); each value applied is announced on `rig/params` as applied, with this
    /// process as its source. No record: nothing to do.
    pub fn restore(&mut self, mut set: impl FnMut(&str, f64) -> Decision) -> Restored {
        let mut out = Restored::default();
        let path = self.record.path.clone();
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return out,
            Err(e) => {
                out.damaged = true;
                out.problems
                    .push(format!("{}: cannot be read: {e}", path.display()));
                return out;
            }
        };
        let entries = match parse_record(&text) {
            Ok(v) => v,
            Err(e) => {
                out.damaged = true;
                out.problems.push(format!("{}: {e}", path.display()));
                return out;
            }
        };
        for (key, value) in entries {
            let Some(i) = self.index(key) else {
                out.problems
                    .push(format!("{key}: not a run-time parameter of this rig file"));
                continue;
            };
            let p = &self.params[i];
            if value.to_bits() == p.value.to_bits() {
                // The rig file's value (the record lists every key): nothing to restore.
                continue;
            }
            if !(value >= p.min && value <= p.max) {
                out.problems.push(format!(
                    "{key} = {value} lies outside {} .. {} {}",
                    p.min, p.max, p.unit
                ));
                continue;
            }
            let pkey = p.key;
            match set(pkey, value) {
                Decision::Applied => {
                    self.own_change(i, value, "restored after a restart");
                    out.applied.push((pkey, value));
                }
                Decision::Pending => out
                    .problems
                    .push(format!("{key}: cannot be applied before the loop")),
                Decision::Refused(why) => out.problems.push(format!("{key}: {}", why.as_str())),
            }
        }
        // The record now says what is in force.
        self.save();
        out
    }

    /// Key `i` is at `value` by the owner's own doing (no request): announced on `rig/params`
    /// as applied, with the owner as its source and `why`.
    fn own_change(&mut self, i: usize, value: f64, why: &str) {
        let previous = self.params[i].value;
        self.params[i].value = value;
        let req = ParamRequest {
            source: self.kind as u8,
            ..Default::default()
        };
        let mut ev = self.event(i, param_status::APPLIED, &req);
        ev.previous = previous;
        ev.detail.set(why);
        let _ = self.events.send(&ev);
    }

    /// Puts `key` at `value` without a request (within its bounds, else nothing): the owner's
    /// own decision, e.g. the worst case after a damaged record. Announced on `rig/params` with
    /// `why`, and recorded. Call before the loop.
    pub fn assume(&mut self, key: &str, value: f64, why: &str) -> bool {
        let Some(i) = self.index(key) else {
            return false;
        };
        let p = &self.params[i];
        if !(value >= p.min && value <= p.max) {
            return false;
        }
        self.own_change(i, value, why);
        self.save();
        true
    }

    /// Rewrites the record with the values in force: to a temporary name, then renamed, so a
    /// reader never sees half of it. Not synced to disk: it must outlive a process, not a
    /// power cut. Does not allocate (the text buffer is reserved, the paths are short).
    fn save(&mut self) {
        let Record { path, tmp, text } = &mut self.record;
        text.clear();
        let _ = writeln!(
            text,
            "# run-time parameters in force, read by a restarted process (rig param)"
        );
        for p in &self.params {
            // `{:?}` prints the shortest text that reads back to the same f64.
            let _ = writeln!(text, "{} = {:?}", p.key, p.value);
        }
        if let Err(e) = write_atomically(tmp, path, text) {
            // Said on stderr once per applied change (an operator action), never per frame.
            eprintln!(
                "rig: cannot record the run-time parameters in {}: {e}; a restarted process \
                 would start from the rig file's values",
                path.display()
            );
        }
    }

    /// The parameters owned and their current values.
    pub fn params(&self) -> &[RuntimeParam] {
        &self.params
    }

    fn event(&self, i: usize, status: u8, req: &ParamRequest) -> ParamEvent {
        let p = &self.params[i];
        ParamEvent {
            t_ns: now_ns(),
            request_id: req.id,
            value: p.value,
            previous: p.value,
            min: p.min,
            max: p.max,
            status,
            owner: self.kind as u8,
            source: req.source,
            index: i as u8,
            count: self.params.len() as u8,
            key: Text::new(p.key),
            unit: Text::new(p.unit),
            ..Default::default()
        }
    }

    /// Handles the requests queued since the last call. `set(request id, source, key, value)`
    /// is called for a set of one of ours within its bounds; `next_seq` is the first frame a change applied now is
    /// in force for. Returns how many requests were read.
    pub fn poll(
        &mut self,
        next_seq: u64,
        mut set: impl FnMut(u64, u8, &str, f64) -> Decision,
    ) -> usize {
        // Copied out first (at most the reader's buffer, on the stack): handling one needs
        // `self`, and the order must stay (a set followed by a get must see the set).
        let mut queued = [ParamRequest::default(); 16];
        let mut n = 0;
        self.requests.drain(|r| {
            if n < queued.len() {
                queued[n] = *r;
                n += 1;
            }
        });
        for req in queued.into_iter().take(n) {
            match req.op {
                param_op::LIST => {
                    for i in 0..self.params.len() {
                        let _ = self.events.send(&self.event(i, param_status::INFO, &req));
                    }
                }
                param_op::GET => {
                    if let Some(i) = self.index(req.key.as_str()) {
                        let _ = self.events.send(&self.event(i, param_status::INFO, &req));
                    }
                }
                param_op::SET => {
                    let Some(i) = self.index(req.key.as_str()) else {
                        continue;
                    };
                    let p = &self.params[i];
                    let mut ev = self.event(i, param_status::REFUSED, &req);
                    let v = req.value;
                    if !v.is_finite() {
                        let _ = write!(ev.detail, "{} must be a finite number", p.key);
                    } else if v < p.min {
                        let _ = write!(
                            ev.detail,
                            "{v} is below the bound min = {} {} of {}",
                            p.min, p.unit, p.key
                        );
                    } else if v > p.max {
                        let _ = write!(
                            ev.detail,
                            "{v} is above the bound max = {} {} of {}",
                            p.max, p.unit, p.key
                        );
                    } else {
                        match set(req.id, req.source, p.key, v) {
                            Decision::Applied => {
                                ev.status = param_status::APPLIED;
                                ev.value = v;
                                ev.applied_seq = next_seq;
                                self.params[i].value = v;
                                self.save();
                            }
                            Decision::Pending => {
                                ev.status = param_status::PENDING;
                                ev.value = v;
                            }
                            Decision::Refused(why) => ev.detail = why,
                        }
                    }
                    let _ = self.events.send(&ev);
                }
                _ => {}
            }
        }
        n
    }

    fn index(&self, key: &str) -> Option<usize> {
        self.params.iter().position(|p| p.key == key)
    }

    /// A [`Decision::Pending`] set is in force from frame `seq` on (`refused`: it could not be
    /// applied, with why).
    pub fn complete(
        &mut self,
        request_id: u64,
        source: u8,
        key: &str,
        value: f64,
        seq: u64,
        refused: Option<Text<96>>,
    ) {
        let Some(i) = self.index(key) else {
            return;
        };
        let req = ParamRequest {
            id: request_id,
            source,
            ..Default::default()
        };
        let mut ev = self.event(i, param_status::APPLIED, &req);
        match refused {
            Some(why) => {
                ev.status = param_status::REFUSED;
                ev.detail = why;
            }
            None => {
                ev.value = value;
                ev.applied_seq = seq;
                self.params[i].value = value;
                self.save();
            }
        }
        let _ = self.events.send(&ev);
    }
}

fn write_atomically(tmp: &Path, path: &Path, text: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(tmp)?;
    f.write_all(text)?;
    drop(f);
    std::fs::rename(tmp, path)
}

/// The asking side: `rig param` and `rig-bridge`.
pub struct ParamClient {
    requests: Pub<ParamRequest>,
    events: Sub<ParamEvent>,
    source: ProcessKind,
    next_id: u64,
}

/// How long an owner has to answer: it looks at every wake-up (each frame, at least every few
/// ms), and an LQR redesign takes well under this.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

impl ParamClient {
    pub fn new(bus: &Bus, source: ProcessKind) -> Result<Self, BusError> {
        let events = bus.reader::<ParamEvent>(64)?;
        // The history is past changes, not answers to us.
        events.latest();
        Ok(ParamClient {
            requests: bus.publisher::<ParamRequest>()?,
            events,
            source,
            // Unique across clients of one instance: time-based start, then counting.
            next_id: now_ns() | 1,
        })
    }

    /// Sends a request; returns its id.
    pub fn send(&mut self, op: u8, key: &str, value: f64) -> Result<u64, BusError> {
        self.next_id += 2;
        let id = self.next_id;
        self.requests.send(&ParamRequest {
            t_ns: now_ns(),
            id,
            value,
            op,
            source: self.source as u8,
            key: Text::new(key),
            ..Default::default()
        })?;
        Ok(id)
    }

    /// Every event on `rig/params` since the last call (answers to anyone, and changes).
    pub fn drain(&self, f: impl FnMut(&ParamEvent)) -> usize {
        self.events.drain(f)
    }

    /// Sends a request and collects the answers with its id until `done` says enough (or
    /// [`ANSWER_TIMEOUT`]). Other events are handed to `other`.
    pub fn ask(
        &mut self,
        op: u8,
        key: &str,
        value: f64,
        mut done: impl FnMut(&[ParamEvent]) -> bool,
        mut other: impl FnMut(&ParamEvent),
    ) -> Result<Vec<ParamEvent>, BusError> {
        let id = self.send(op, key, value)?;
        let start = Instant::now();
        let mut got = Vec::new();
        while start.elapsed() < ANSWER_TIMEOUT {
            self.events.drain(|e| {
                if e.request_id == id {
                    got.push(*e);
                } else {
                    other(e);
                }
            });
            if done(&got) {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        Ok(got)
    }

    /// One set, waiting for its final answer (applied or refused, past a pending).
    pub fn set(&mut self, key: &str, value: f64) -> Result<Option<ParamEvent>, BusError> {
        let got = self.ask(
            param_op::SET,
            key,
            value,
            |g| g.iter().any(|e| e.status != param_status::PENDING),
            |_| {},
        )?;
        Ok(got
            .into_iter()
            .rev()
            .find(|e| e.status != param_status::PENDING))
    }

    /// One get.
    pub fn get(&mut self, key: &str) -> Result<Option<ParamEvent>, BusError> {
        let got = self.ask(param_op::GET, key, 0.0, |g| !g.is_empty(), |_| {})?;
        Ok(got.into_iter().next())
    }

    /// Every parameter the rig file declares, as its owners answer (`expected` keys: stops as
    /// soon as all have answered).
    pub fn list(&mut self, expected: usize) -> Result<Vec<ParamEvent>, BusError> {
        let mut got = self.ask(param_op::LIST, "", 0.0, |g| g.len() >= expected, |_| {})?;
        got.sort_by(|a, b| a.key.as_str().cmp(b.key.as_str()));
        Ok(got)
    }
}

/// One line for people: `controller.balance.lqr_r = 2 1/(N m)^2 [0.1 .. 10] (applied from
/// frame 1234)`.
pub fn describe(e: &ParamEvent) -> String {
    let mut s = format!(
        "{} = {} {} [{} .. {}]",
        e.key.as_str(),
        e.value,
        e.unit.as_str(),
        e.min,
        e.max
    );
    match e.status {
        param_status::APPLIED => s.push_str(&format!(
            " (applied from frame {}, was {})",
            e.applied_seq, e.previous
        )),
        param_status::REFUSED => s = format!("refused: {}", e.detail.as_str()),
        param_status::PENDING => s.push_str(" (pending)"),
        _ => {}
    }
    s
}

#[cfg(test)]
mod tests {
    use super::parse_record;

    #[test]
    fn a_record_reads_back_its_values_and_a_bad_line_is_named() {
        let text = "# comment\n\nsafety.torque_limit_nm = 0.6\ncontroller.balance.lqr_r = 1e-3\n";
        assert_eq!(
            parse_record(text).unwrap(),
            vec![
                ("safety.torque_limit_nm", 0.6),
                ("controller.balance.lqr_r", 1e-3)
            ]
        );
        // `{:?}` (what the record is written with) reads back to the same bits.
        let v: f64 = 0.1 + 0.2;
        let line = format!("k = {v:?}");
        assert_eq!(parse_record(&line).unwrap()[0].1.to_bits(), v.to_bits());
        let err = parse_record("a = 1\nsafety.torque_limit_nm = 0.6 N m\n").unwrap_err();
        assert!(err.contains("line 2") && err.contains("0.6 N m"), "{err}");
        assert!(parse_record("= 3").is_err());
        assert!(parse_record("k 3").is_err());
    }
}
