//! The log tools behind `rig log info|recover|csv` and `rig plot` (see [`crate::plot`]).
//!
//! Every tool reads leniently ([`crate::read`]), so it works on a file cut off by a crash as
//! well as on a finished one, and reports a damaged or foreign file as an error that says what
//! is wrong instead of panicking.

use crate::read::{self, ChannelInfo, Rec, Scan};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

pub use crate::plot::{plot, plot_runs, PlotOptions, PlotReport, TimeBase};

// ---------------------------------------------------------------------------------------------
// info

/// Sequence-number statistics of one stamped topic.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SeqStats {
    pub first: u64,
    pub last: u64,
    /// Places where seq jumped forward by more than 1.
    pub gaps: u64,
    /// Seqs missing in those gaps.
    pub missing: u64,
    /// Seqs equal to the one before.
    pub duplicates: u64,
    /// Seqs smaller than the one before (a restarted rig-io starts again at 1).
    pub backsteps: u64,
    /// The largest gaps, as (last seq before, first seq after), at most 5.
    pub largest: Vec<(u64, u64)>,
}

/// What `info` found for one channel.
#[derive(Debug, Clone)]
pub struct ChannelStats {
    pub channel: ChannelInfo,
    pub count: u64,
    /// log_time of the first and last message, ns since the epoch.
    pub first_ns: u64,
    pub last_ns: u64,
    /// For topics whose messages carry `stamp.seq`.
    pub seq: Option<SeqStats>,
}

/// Everything `rig log info` prints.
#[derive(Debug, Clone)]
pub struct Info {
    pub path: PathBuf,
    pub bytes: u64,
    pub scan: Scan,
    pub channels: Vec<ChannelStats>,
    pub metadata: Vec<Metadata>,
    pub messages: u64,
}

impl Info {
    /// The stats of a channel by topic (as accepted by [`csv`]).
    pub fn channel(&self, topic: &str) -> Option<&ChannelStats> {
        let want = normalise_topic(topic);
        self.channels.iter().find(|c| c.channel.topic == want)
    }

    /// A metadata record by name.
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|m| m.name == name)
            .map(|m| &m.metadata)
    }
}

#[derive(Deserialize)]
struct SeqOnly {
    seq: u64,
}
#[derive(Deserialize)]
struct StampOnly {
    stamp: Option<SeqOnly>,
}

fn push_gap(s: &mut SeqStats, before: u64, after: u64) {
    s.largest.push((before, after));
    s.largest.sort_by_key(|(b, a)| std::cmp::Reverse(a - b));
    s.largest.truncate(5);
}

/// Reads `path` and summarises it: channels, counts, time span, seq gaps, completeness.
pub fn info(path: &Path) -> Result<Info, String> {
    let bytes = read::read_file(path)?;
    info_of(path, &bytes)
}

/// [`info`] of a file's contents already in memory (`path` names it in messages): what `rig log
/// info` reads, also for fuzzing the reader.
pub fn info_of(path: &Path, bytes: &[u8]) -> Result<Info, String> {
    let mut channels: BTreeMap<u16, ChannelStats> = BTreeMap::new();
    let mut metadata = Vec::new();
    let mut messages = 0u64;
    let scan = read::scan(bytes, |rec| {
        match rec {
            Rec::Channel(c) => {
                channels.insert(
                    c.id,
                    ChannelStats {
                        channel: c.clone(),
                        count: 0,
                        first_ns: 0,
                        last_ns: 0,
                        seq: None,
                    },
                );
            }
            Rec::Message {
                channel,
                header,
                data,
            } => {
                messages += 1;
                let Some(st) = channels.get_mut(&channel.id) else {
                    return Ok(());
                };
                if st.count == 0 {
                    st.first_ns = header.log_time;
                }
                st.first_ns = st.first_ns.min(header.log_time);
                st.last_ns = st.last_ns.max(header.log_time);
                st.count += 1;
                if channel.message_encoding == "json" {
                    if let Ok(StampOnly { stamp: Some(s) }) = serde_json::from_slice(data) {
                        match &mut st.seq {
                            None => {
                                st.seq = Some(SeqStats {
                                    first: s.seq,
                                    last: s.seq,
                                    ..Default::default()
                                })
                            }
                            Some(q) => {
                                if s.seq == q.last + 1 {
                                } else if s.seq > q.last {
                                    q.gaps += 1;
                                    q.missing += s.seq - q.last - 1;
                                    let before = q.last;
                                    push_gap(q, before, s.seq);
                                } else if s.seq == q.last {
                                    q.duplicates += 1;
                                } else {
                                    q.backsteps += 1;
                                }
                                q.last = s.seq;
                            }
                        }
                    }
                }
            }
            Rec::Metadata(m) => metadata.push(m.clone()),
            Rec::Schema { .. } => {}
        }
        Ok(())
    })
    .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(Info {
        path: path.to_path_buf(),
        bytes: bytes.len() as u64,
        scan,
        channels: channels.into_values().collect(),
        metadata,
        messages,
    })
}

fn fmt_wall(ns: u64) -> String {
    crate::sink::utc_rfc3339(ns)
}

impl fmt::Display for Info {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "file:      {} ({} bytes)",
            self.path.display(),
            self.bytes
        )?;
        if self.scan.complete {
            writeln!(f, "status:    complete (summary and footer present)")?;
        } else {
            writeln!(
                f,
                "status:    TRUNCATED: {}; every message before that is readable \
                 (run `rig log recover` for a complete copy)",
                self.scan.stopped.as_deref().unwrap_or("no footer")
            )?;
        }
        let used: Vec<_> = self.channels.iter().filter(|c| c.count > 0).collect();
        if let (Some(a), Some(b)) = (
            used.iter().map(|c| c.first_ns).min(),
            used.iter().map(|c| c.last_ns).max(),
        ) {
            writeln!(
                f,
                "time:      {} .. {} ({:.3} s)",
                fmt_wall(a),
                fmt_wall(b),
                (b - a) as f64 * 1e-9
            )?;
        }
        writeln!(f, "messages:  {}", self.messages)?;
        for name in ["software", "logger"] {
            if let Some(m) = self.metadata(name) {
                let items: Vec<String> = m
                    .iter()
                    .filter(|(k, _)| *k != "time_base")
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect();
                writeln!(f, "{name:<10} {}", items.join(" "))?;
            }
        }
        if let Some(m) = self.metadata("rig") {
            writeln!(
                f,
                "rig:       {} ({} bytes of rig file stored)",
                m.get("source").map_or("?", |s| s.as_str()),
                m.get("text").map_or(0, |t| t.len())
            )?;
        }
        if let Some(m) = self.metadata("logger_stats") {
            let items: Vec<String> = m.iter().map(|(k, v)| format!("{k}={v}")).collect();
            writeln!(f, "stats:     {}", items.join(" "))?;
        }
        writeln!(f)?;
        writeln!(
            f,
            "{:<26} {:<22} {:>8} {:>9} {:>8}  seq",
            "topic", "schema", "count", "span s", "rate Hz"
        )?;
        for c in &self.channels {
            let span = (c.last_ns.saturating_sub(c.first_ns)) as f64 * 1e-9;
            let rate = if span > 0.0 && c.count > 1 {
                format!("{:.1}", (c.count - 1) as f64 / span)
            } else {
                "-".into()
            };
            let seq = match &c.seq {
                None => String::new(),
                Some(q) => {
                    let mut s = format!("{}..{}", q.first, q.last);
                    if q.gaps == 0 {
                        s.push_str(", no gaps");
                    } else {
                        s.push_str(&format!(", {} gaps, {} missing", q.gaps, q.missing));
                        let l: Vec<String> =
                            q.largest.iter().map(|(a, b)| format!("{a}->{b}")).collect();
                        s.push_str(&format!(" (largest {})", l.join(" ")));
                    }
                    if q.duplicates > 0 {
                        s.push_str(&format!(", {} duplicates", q.duplicates));
                    }
                    if q.backsteps > 0 {
                        s.push_str(&format!(", {} restarts of seq", q.backsteps));
                    }
                    s
                }
            };
            writeln!(
                f,
                "{:<26} {:<22} {:>8} {:>9.3} {:>8}  {seq}",
                c.channel.topic, c.channel.schema_name, c.count, span, rate
            )?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// recover

/// What `recover` did.
#[derive(Debug, Clone)]
pub struct RecoverReport {
    pub output: PathBuf,
    pub messages: u64,
    pub channels: u64,
    pub metadata: u64,
    /// How the input ended (complete, or where reading stopped).
    pub input: Scan,
}

impl fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "wrote {}: {} messages on {} channels, {} metadata records",
            self.output.display(),
            self.messages,
            self.channels,
            self.metadata
        )?;
        match &self.input.stopped {
            Some(why) if !self.input.complete => write!(f, "; input: {why}"),
            _ => write!(f, "; input was already complete"),
        }
    }
}

/// Default output of `recover`: `X.mcap` → `X.recovered.mcap`.
pub fn default_recover_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "log".into());
    input.with_file_name(format!("{stem}.recovered.mcap"))
}

/// Rewrites every complete record of `input` (typically cut off by a crash) into a new, valid,
/// indexed file `output`. Refuses to overwrite an existing file.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, String> {
    let bytes = read::read_file(input)?;
    if output.exists() {
        return Err(format!(
            "{} already exists; choose another output with -o",
            output.display()
        ));
    }
    let file = std::fs::File::options()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|e| format!("cannot create {}: {e}", output.display()))?;
    let result = recover_into(input, &bytes, file, output);
    if result.is_err() {
        let _ = std::fs::remove_file(output);
    }
    result
}

fn recover_into(
    input: &Path,
    bytes: &[u8],
    file: std::fs::File,
    output: &Path,
) -> Result<RecoverReport, String> {
    let werr = |e: mcap::McapError| format!("{}: {e}", output.display());
    let mut w = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .library(format!(
            "rig log recover {}",
            crate::sink::software_version()
        ))
        .create(std::io::BufWriter::new(file))
        .map_err(werr)?;
    let mut schema_map: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channel_map: BTreeMap<u16, u16> = BTreeMap::new();
    let (mut messages, mut channels, mut metadata) = (0u64, 0u64, 0u64);
    let scan = read::scan(bytes, |rec| {
        match rec {
            Rec::Schema {
                id,
                name,
                encoding,
                data,
            } => {
                let new = w.add_schema(name, encoding, data).map_err(werr)?;
                schema_map.insert(id, new);
            }
            Rec::Channel(c) => {
                let schema = schema_map.get(&c.schema_id).copied().unwrap_or(0);
                let new = w
                    .add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
                    .map_err(werr)?;
                channel_map.insert(c.id, new);
                channels += 1;
            }
            Rec::Message {
                channel,
                header,
                data,
            } => {
                let Some(&id) = channel_map.get(&channel.id) else {
                    return Ok(());
                };
                w.write_to_known_channel(
                    &MessageHeader {
                        channel_id: id,
                        ..*header
                    },
                    data,
                )
                .map_err(werr)?;
                messages += 1;
            }
            Rec::Metadata(m) => {
                w.write_metadata(m).map_err(werr)?;
                metadata += 1;
            }
        }
        Ok(())
    })
    .map_err(|e| format!("{}: {e}", input.display()))?;
    let mut md = BTreeMap::new();
    md.insert("source".to_string(), input.display().to_string());
    md.insert("source_complete".to_string(), scan.complete.to_string());
    md.insert(
        "source_stopped".to_string(),
        scan.stopped.clone().unwrap_or_default(),
    );
    md.insert("messages".to_string(), messages.to_string());
    w.write_metadata(&Metadata {
        name: "recovery".to_string(),
        metadata: md,
    })
    .map_err(werr)?;
    w.finish().map_err(werr)?;
    let mut inner = w.into_inner();
    inner
        .flush()
        .map_err(|e| format!("{}: {e}", output.display()))?;
    inner
        .get_ref()
        .sync_all()
        .map_err(|e| format!("{}: {e}", output.display()))?;
    Ok(RecoverReport {
        output: output.to_path_buf(),
        messages,
        channels,
        metadata,
        input: scan,
    })
}

// ---------------------------------------------------------------------------------------------
// csv

/// MCAP topic for what a user typed: `rig/state`, `/rig/state` and `state` all mean
/// `/rig/state`; `latency/io` means `/rig/latency/io`; `/log` stays.
pub fn normalise_topic(topic: &str) -> String {
    let t = topic.trim().trim_start_matches('/');
    if t == "log" {
        "/log".into()
    } else if t.starts_with("rig/") {
        format!("/{t}")
    } else {
        format!("/rig/{t}")
    }
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, String)>) {
    use serde_json::Value;
    let key = |k: &str| {
        if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match v {
        Value::Object(m) => {
            for (k, v) in m {
                flatten(&key(k), v, out);
            }
        }
        Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                flatten(&key(&i.to_string()), v, out);
            }
        }
        Value::Null => out.push((prefix.to_string(), String::new())),
        Value::Bool(b) => out.push((prefix.to_string(), b.to_string())),
        Value::Number(n) => out.push((prefix.to_string(), n.to_string())),
        Value::String(s) => out.push((prefix.to_string(), csv_field(s))),
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Writes the messages of `topic` as CSV with a header row: `log_time_ns`, then every field
/// (nested fields as `stamp.seq`, arrays as `signals.0`…; null is an empty cell). Returns the
/// number of rows. Works on any JSON topic of the file.
pub fn csv(path: &Path, topic: &str, out: &mut dyn Write) -> Result<u64, String> {
    let bytes = read::read_file(path)?;
    let want = normalise_topic(topic);
    let mut topics = Vec::new();
    let mut found = false;
    let mut header: Option<Vec<String>> = None;
    let mut rows = 0u64;
    let mut cells = Vec::new();
    let werr = |e: std::io::Error| format!("cannot write CSV: {e}");
    read::scan(&bytes, |rec| {
        match rec {
            Rec::Channel(c) => {
                topics.push(c.topic.clone());
                if c.topic == want {
                    if c.message_encoding != "json" {
                        return Err(format!(
                            "{want} is encoded as {:?}; only JSON channels can be exported",
                            c.message_encoding
                        ));
                    }
                    found = true;
                }
            }
            Rec::Message {
                channel,
                header: h,
                data,
            } if channel.topic == want => {
                let v: serde_json::Value = serde_json::from_slice(data).map_err(|e| {
                    format!("message {} of {want} is not valid JSON: {e}", h.sequence)
                })?;
                cells.clear();
                flatten("", &v, &mut cells);
                let hdr = header.get_or_insert_with(|| {
                    cells.iter().map(|(k, _)| k.clone()).collect::<Vec<_>>()
                });
                if rows == 0 {
                    write!(out, "log_time_ns").map_err(werr)?;
                    for k in hdr.iter() {
                        write!(out, ",{}", csv_field(k)).map_err(werr)?;
                    }
                    writeln!(out).map_err(werr)?;
                }
                write!(out, "{}", h.log_time).map_err(werr)?;
                let same = cells.len() == hdr.len()
                    && cells.iter().zip(hdr.iter()).all(|((k, _), h)| k == h);
                if same {
                    for (_, v) in &cells {
                        write!(out, ",{v}").map_err(werr)?;
                    }
                } else {
                    for k in hdr.iter() {
                        let v = cells
                            .iter()
                            .find(|(c, _)| c == k)
                            .map_or("", |(_, v)| v.as_str());
                        write!(out, ",{v}").map_err(werr)?;
                    }
                }
                writeln!(out).map_err(werr)?;
                rows += 1;
            }
            _ => {}
        }
        Ok(())
    })
    .map_err(|e| format!("{}: {e}", path.display()))?;
    if !found {
        return Err(format!(
            "{}: no topic {want}; topics in the file: {}",
            path.display(),
            topics.join(", ")
        ));
    }
    out.flush().map_err(werr)?;
    Ok(rows)
}
