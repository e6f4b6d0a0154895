//! `rig-replay` (run as `rig replay`): a recorded run fed through the estimator, controller and
//! supervisor code again — the same libraries the processes run — with the log's own rig file
//! or a changed one, compared with what was recorded. It is a binary of its own so that the
//! launcher links none of the laws.
//!
//! - [`Recording`] (rig-record): the log (one file or its parts) read back into bus messages;
//! - [`engine`]: the replay itself, on the recording's timing, segment by segment across
//!   process restarts;
//! - [`compare`]: recorded against replayed, per topic;
//! - [`run`] ties them together, writes the replay's MCAP and renders the report.
//!
//! Replaying a log with its own rig file on the same build reproduces every state, command
//! and actuation to the bit, and every safety event's transition, reason and frame: that is
//! the regression check "this build still behaves the same". The loop is open: the plant's
//! motion (`rig/measurement`, `rig/truth`) is the recording's, whatever the replayed law
//! commands.

pub mod compare;
pub mod engine;

use compare::TopicDiff;
use engine::{Replayed, Segment};
use rig_model::RigFile;
use rig_record::queue::{Item, Queued};
use rig_record::sink::{McapSink, SinkConfig};
pub use rig_record::Recording;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What to replay, and how.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// The log: one file, or the parts of one run.
    pub logs: Vec<PathBuf>,
    /// A rig file to use instead of the one stored in the log.
    pub rig: Option<PathBuf>,
    /// Rig-file keys to change, `(key, value)`.
    pub sets: Vec<(String, String)>,
    /// Where to write the replay's MCAP (None: nowhere).
    pub out: Option<PathBuf>,
}

/// The outcome.
#[derive(Debug)]
pub struct Report {
    pub recording: Recording,
    pub replayed: Replayed,
    /// The rig file the replay ran with, and whether it is the log's own.
    pub rig: RigFile,
    pub rig_text: String,
    pub own_rig: bool,
    pub diffs: Vec<TopicDiff>,
    pub wall_s: f64,
    /// Simulated or recorded time the log spans, s.
    pub span_s: f64,
    pub written: Option<PathBuf>,
}

impl Report {
    /// Every topic identical.
    pub fn identical(&self) -> bool {
        self.diffs.iter().all(TopicDiff::identical)
    }

    /// The report for people.
    pub fn render(&self) -> String {
        let mut o = String::new();
        let files: Vec<String> = self
            .recording
            .files
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        let _ = writeln!(
            o,
            "replay of {} ({} frames, {:.1} s) with {}",
            files.join(" + "),
            self.recording.measurements.len(),
            self.span_s,
            if self.own_rig {
                "its own rig file".to_string()
            } else {
                "a changed rig file".to_string()
            }
        );
        let _ = writeln!(
            o,
            "  the laws replayed in {:.2} s of wall time: {:.0}x real time (reading, comparing and writing not counted)",
            self.wall_s,
            self.span_s / self.wall_s.max(1e-9)
        );
        let _ = writeln!(
            o,
            "segments (a process start each; laws start afresh there):"
        );
        for s in &self.replayed.segments {
            let _ = writeln!(o, "  {}", segment_line(s));
        }
        for n in &self.replayed.notes {
            let _ = writeln!(o, "note: {n}");
        }
        for d in &self.diffs {
            let _ = writeln!(o, "{}", diff_line(d));
        }
        let _ = writeln!(
            o,
            "(safety events are compared by transition, reason, refusal, request and frame: \
             their times and the ages quoted in their texts are the supervisor's wake-ups)"
        );
        if let Some(p) = &self.written {
            let _ = writeln!(o, "wrote {}", p.display());
        }
        if self.identical() {
            let _ = writeln!(o, "identical");
        } else {
            let first = self
                .diffs
                .iter()
                .filter_map(|d| d.first.as_ref().map(|f| (d.topic, f)))
                .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
            match first {
                Some((topic, (seq, t, field))) => {
                    let _ = writeln!(
                        o,
                        "differs: first at frame {seq} ({t:.3} s), {topic}.{field}"
                    );
                }
                None => {
                    let _ = writeln!(o, "differs");
                }
            }
        }
        o
    }
}

fn segment_line(s: &Segment) -> String {
    let span = match (s.first_seq, s.last_seq) {
        (Some(a), Some(b)) => format!("frames {a}..{b}"),
        _ => "no outputs in the log".to_string(),
    };
    let start = if s.missing_outputs > 0 {
        format!(
            "; the log lacks its first {} outputs, so its replay starts from another state and \
             cannot be identical at first",
            s.missing_outputs
        )
    } else {
        String::new()
    };
    format!("{} pid {}: {span}{start}", s.process.binary(), s.pid)
}

fn diff_line(d: &TopicDiff) -> String {
    let mut line = format!("{:<10}", d.topic);
    if d.identical() {
        let _ = write!(line, " identical ({} messages)", d.compared);
        return line;
    }
    let _ = write!(line, " {} of {} differ", d.differing, d.compared);
    if d.missing > 0 {
        let _ = write!(line, ", {} recorded not replayed", d.missing);
    }
    if d.extra > 0 {
        let _ = write!(line, ", {} replayed not recorded", d.extra);
    }
    if let Some((seq, t, field)) = &d.first {
        let _ = write!(line, "; first at frame {seq} ({t:.3} s): {field}");
    }
    if let Some((field, v)) = &d.largest {
        let _ = write!(line, "; largest |difference| {v:.6e} in {field}");
    }
    line
}

/// The rig file to replay with: the log's own, or `--rig`, with `--set` applied.
fn rig_for(opts: &Options, rec: &Recording) -> Result<(String, RigFile, bool), String> {
    let (text, own) = match &opts.rig {
        Some(p) => (
            std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?,
            false,
        ),
        None => (rec.rig_text.clone(), true),
    };
    if opts.sets.is_empty() {
        let rig = RigFile::from_str(&text).map_err(|e| match &opts.rig {
            Some(p) => format!("{}: {e}", p.display()),
            None => format!("the log's rig file: {e}"),
        })?;
        Ok((text, rig, own))
    } else {
        let (text, rig) = rig_model::config::with_overrides(&text, &opts.sets)?;
        Ok((text, rig, false))
    }
}

/// Refuses an output that is one of the inputs (however it is spelled).
fn check_output(out: &Path, logs: &[PathBuf]) -> Result<(), String> {
    let canon = |p: &Path| std::fs::canonicalize(p).ok();
    if let Some(o) = canon(out) {
        if logs.iter().any(|l| canon(l).as_ref() == Some(&o)) {
            return Err(format!(
                "-o {}: that is the log being replayed; choose another file",
                out.display()
            ));
        }
    }
    if out.extension().is_none_or(|e| e != "mcap") {
        return Err(format!(
            "-o {}: the output must end in .mcap",
            out.display()
        ));
    }
    Ok(())
}

/// Reads, replays, compares and (with `out`) writes.
pub fn run(opts: &Options) -> Result<Report, String> {
    if let Some(out) = &opts.out {
        check_output(out, &opts.logs)?;
    }
    let recording = Recording::load(&opts.logs)?;
    let (rig_text, rig, own_rig) = rig_for(opts, &recording)?;
    let started = std::time::Instant::now();
    let replayed = engine::replay(&recording, &rig)?;
    let wall_s = started.elapsed().as_secs_f64();
    let frames = &recording.measurements;
    let span_s = match (frames.first(), frames.last()) {
        (Some(a), Some(b)) => (b.t_board_s - a.t_board_s).max(0.0),
        _ => 0.0,
    };
    // Differences are placed on the board's clock (a lock-step run's wall clock runs at the
    // machine's speed), from the log's first frame.
    let board: std::collections::HashMap<rig_bus::msg::Stamp, f64> =
        frames.iter().map(|m| (m.stamp, m.t_board_s)).collect();
    let b0 = frames.first().map_or(0.0, |m| m.t_board_s);
    let time_of = |s: &rig_bus::msg::Stamp| board.get(s).map_or(f64::NAN, |t| t - b0);
    // Once `rig up` stops the stack, what each process saw in its last moments (rig-io gone,
    // the logger going) is not in the log: decisions are compared up to there.
    let stopping = recording
        .lifecycle
        .iter()
        .filter(|e| e.event == rig_bus::msg::lifecycle_event::STOPPED)
        .map(|e| e.t_ns)
        .min()
        .unwrap_or(u64::MAX);
    fn until<T: Copy>(xs: &[T], stopping: u64, t_ns: impl Fn(&T) -> u64) -> Vec<T> {
        xs.iter().filter(|x| t_ns(x) < stopping).copied().collect()
    }
    let rec_act = until(&recording.actuations, stopping, |a| a.t_ns);
    let rep_act = until(&replayed.actuations, stopping, |a| a.t_ns);
    let rec_safety = until(&recording.safety, stopping, |e| e.t_ns);
    let rep_safety = until(&replayed.safety, stopping, |e| e.t_ns);
    let mut replayed = replayed;
    let cut = recording.safety.len() - rec_safety.len() + replayed.safety.len() - rep_safety.len();
    if cut > 0 {
        replayed.notes.push(format!(
            "{cut} safety decisions made after rig up began stopping the stack are not \
             compared (what the supervisor saw then is not in the log)"
        ));
    }
    let diffs = vec![
        compare::per_frame(
            "state",
            &recording.states,
            &replayed.states,
            |m| m.stamp,
            &time_of,
        ),
        compare::per_frame(
            "command",
            &recording.commands,
            &replayed.commands,
            |m| m.stamp,
            &time_of,
        ),
        compare::per_frame("actuation", &rec_act, &rep_act, |m| m.stamp, &time_of),
        compare::safety(&rec_safety, &rep_safety, &time_of),
    ];
    let mut report = Report {
        recording,
        replayed,
        rig,
        rig_text,
        own_rig,
        diffs,
        wall_s,
        span_s,
        written: None,
    };
    if let Some(out) = &opts.out {
        write(&report, out)?;
        report.written = Some(out.clone());
    }
    Ok(report)
}

/// The replay as an MCAP log like any other: the recorded plant side (measurements, truth,
/// heartbeats, lifecycle, operator requests) and the replayed state, command, actuation and
/// safety topics, with the rig file the replay ran with.
pub fn write(report: &Report, out: &Path) -> Result<(), String> {
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    // Written beside the target under a private name, then renamed: a replay that fails
    // leaves no half file, and an existing file is replaced whole.
    let tmp = dir.join(format!(".rig-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let source = format!(
        "replay of {}",
        report
            .recording
            .files
            .first()
            .map_or(String::new(), |p| p.display().to_string())
    );
    let mut cfg = SinkConfig::single_file(&tmp, "replay", &report.rig_text, &source);
    cfg.clock_offset_ns = report.recording.clock_offset_ns;
    let result = (|| {
        let mut sink = McapSink::open(&cfg, 1, None)?;
        let rec = &report.recording;
        let rp = &report.replayed;
        let mut items: Vec<Queued> =
            Vec::with_capacity(rec.measurements.len() * 4 + rec.heartbeats.len() + rec.truth.len());
        let q = |rx_ns: u64, item: Item| Queued { rx_ns, item };
        items.extend(
            rec.measurements
                .iter()
                .map(|m| q(m.stamp.t_rx_ns, Item::Measurement(*m))),
        );
        items.extend(
            rp.states
                .iter()
                .map(|m| q(m.stamp.t_rx_ns, Item::State(*m))),
        );
        items.extend(
            rp.commands
                .iter()
                .map(|m| q(m.stamp.t_rx_ns, Item::Command(*m))),
        );
        items.extend(
            rp.actuations
                .iter()
                .map(|m| q(m.t_ns.max(m.stamp.t_rx_ns), Item::Actuation(*m))),
        );
        items.extend(rp.safety.iter().map(|m| q(m.t_ns, Item::Safety(*m))));
        items.extend(rec.operators.iter().map(|m| q(m.t_ns, Item::Operator(*m))));
        items.extend(
            rec.heartbeats
                .iter()
                .map(|m| q(m.t_ns, Item::Heartbeat(*m))),
        );
        items.extend(rec.lifecycle.iter().map(|m| q(m.t_ns, Item::Lifecycle(*m))));
        // Truth carries simulated time only: placed at its frame's measurement.
        let frame_at = |t_board_ms: u32| {
            rec.measurements
                .binary_search_by_key(&t_board_ms, |m| m.t_board_ms)
                .ok()
                .map(|i| rec.measurements[i].stamp.t_rx_ns)
        };
        items.extend(rec.truth.iter().map(|m| {
            q(
                frame_at(m.t_board_ms).unwrap_or(t0_of(rec)),
                Item::Truth(*m),
            )
        }));
        items.sort_by_key(|it| it.rx_ns);
        for it in &items {
            sink.write(it)?;
        }
        let path = sink.finish("replay done", 0)?;
        std::fs::rename(&path, out)
            .map_err(|e| format!("cannot move the replay to {}: {e}", out.display()))
    })();
    let _ = std::fs::remove_dir_all(&tmp);
    result
}

fn t0_of(rec: &Recording) -> u64 {
    rec.measurements.first().map_or(0, |m| m.stamp.t_rx_ns)
}
