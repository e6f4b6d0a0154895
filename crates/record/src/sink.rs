//! The MCAP side of the logger: files, channels, flushing and rotation. Runs on the writer
//! thread only.
//!
//! - One file per logger start and rotation part, named
//!   `rig-<instance>-<YYYYmmdd-HHMMSS>-<n>.mcap` (local time of opening; `n` counts files of
//!   this instance in the directory, so a restarted logger never reuses a name).
//! - Every channel is registered when a file opens, so an empty topic is still listed.
//! - [`McapSink::flush`] closes the current chunk and pushes it to the disk (`fdatasync`): after a
//!   crash everything up to the last flush is readable (`rig log recover`).
//! - [`McapSink::finish`] writes the summary and footer: a complete, indexed file.
//! - Metadata records: `rig` (the rig file text), `software` (versions), `logger` (instance,
//!   which start of the logger this is, which part of that start, times, clock offset), and on
//!   finish `logger_stats` (messages written and dropped).

use crate::queue::{Item, Queued, LATENCY_PROCESSES};
use crate::schema::{self, JsonWriter, Logged, SchemaBuilder};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use rig_bus::msg::*;
use rig_bus::topic::{latency_service, Topic};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// The logger's own `foxglove.Log` channel.
pub const LOG_TOPIC: &str = "/log";

/// MCAP topic of a service: its name with a leading slash (Foxglove's convention).
pub fn mcap_topic(service: &str) -> String {
    format!("/{service}")
}

/// A file that counts what was written and makes `flush` durable.
pub struct DurableFile {
    inner: BufWriter<File>,
    file: File,
    /// Shared with the [`McapSink`], since mcap's `Writer` gives no access to its stream.
    written: Arc<AtomicU64>,
}

impl DurableFile {
    fn create(path: &Path) -> io::Result<Self> {
        let file = File::options().write(true).create_new(true).open(path)?;
        let clone = file.try_clone()?;
        Ok(Self {
            inner: BufWriter::with_capacity(256 * 1024, file),
            file: clone,
            written: Arc::new(AtomicU64::new(0)),
        })
    }
}

impl Write for DurableFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.written.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()?;
        self.file.sync_data()
    }
}

impl Seek for DurableFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.inner.seek(pos)
    }
}

/// What the sink needs to know, fixed for the life of the logger.
#[derive(Debug, Clone)]
pub struct SinkConfig {
    pub dir: PathBuf,
    pub instance: String,
    /// Text of the rig file, stored as metadata.
    pub rig_text: String,
    /// Where the rig file came from (a path, or `compiled-in gymnast`).
    pub rig_source: String,
    /// Which start of the logger this is for this instance and directory (from 1).
    pub start: u64,
    /// Wall-clock ns since the epoch when the logger started.
    pub start_wall_ns: u64,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC at start, ns: maps `t_rx_ns` to wall-clock time.
    pub clock_offset_ns: i64,
    pub rotate_bytes: u64,
    pub rotate_ns: u64,
    /// zstd level (0 = library default).
    pub compression_level: u32,
}

impl SinkConfig {
    /// A single file in `dir` (no rotation), started now, for a tool or a test that writes a
    /// log of its own: first start, no clock offset, the library's compression.
    pub fn single_file(
        dir: &std::path::Path,
        instance: &str,
        rig_text: &str,
        rig_source: &str,
    ) -> Self {
        Self {
            dir: dir.to_path_buf(),
            instance: instance.into(),
            rig_text: rig_text.into(),
            rig_source: rig_source.into(),
            start: 1,
            start_wall_ns: wall_ns(),
            clock_offset_ns: 0,
            rotate_bytes: u64::MAX,
            rotate_ns: u64::MAX,
            compression_level: 0,
        }
    }
}

/// Channel ids of one open file.
struct Channels {
    fixed: [u16; 11],
    latency: [u16; LATENCY_PROCESSES.len()],
    log: u16,
}

/// An open MCAP file.
pub struct McapSink {
    writer: Writer<DurableFile>,
    channels: Channels,
    seq: BTreeMap<u16, u32>,
    buf: Vec<u8>,
    path: PathBuf,
    opened_mono_ns: u64,
    pub messages: u64,
    clock_offset_ns: i64,
    written: Arc<AtomicU64>,
}

/// Software version: crate version plus `git describe` at build time when available.
pub fn software_version() -> String {
    match option_env!("RIG_GIT_DESCRIBE") {
        Some(g) if !g.is_empty() => format!("{} ({g})", env!("CARGO_PKG_VERSION")),
        _ => env!("CARGO_PKG_VERSION").to_string(),
    }
}

/// "`path`: `what`: `e`": the file and what failed on it.
fn err(path: &Path, what: &str, e: impl std::fmt::Display) -> rig_bus::Error {
    rig_bus::Error::new(format!("{}: {what}: {e}", path.display()))
}

/// Local time as `YYYYmmdd-HHMMSS`.
pub fn local_stamp(wall_ns: u64) -> String {
    let t = (wall_ns / 1_000_000_000) as libc::time_t;
    // SAFETY: localtime_r writes into the zeroed struct we own.
    let mut tm: libc::tm = unsafe { std::mem::zeroed() };
    let ok = unsafe { !libc::localtime_r(&t, &mut tm).is_null() };
    if !ok {
        return format!("t{}", wall_ns / 1_000_000_000);
    }
    format!(
        "{:04}{:02}{:02}-{:02}{:02}{:02}",
        tm.tm_year + 1900,
        tm.tm_mon + 1,
        tm.tm_mday,
        tm.tm_hour,
        tm.tm_min,
        tm.tm_sec
    )
}

/// UTC time as RFC 3339 (`2024-05-01T12:00:00.123Z`).
pub fn utc_rfc3339(wall_ns: u64) -> String {
    let secs = (wall_ns / 1_000_000_000) as i64;
    let ms = (wall_ns / 1_000_000) % 1000;
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Civil-from-days (H. Hinnant).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// CLOCK_REALTIME, ns since the epoch.
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Highest file number `n` of `rig-<instance>-*-<n>.mcap` in `dir` (0 if none).
pub fn highest_file_number(dir: &Path, instance: &str) -> u64 {
    let prefix = format!("rig-{instance}-");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut max = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(rest) = name.strip_prefix(&prefix) else {
            continue;
        };
        let rest = rest
            .strip_suffix(".mcap")
            .or_else(|| rest.strip_suffix(".recovered.mcap"))
            .unwrap_or(rest);
        // rest = YYYYmmdd-HHMMSS-<n>
        if let Some(n) = rest.rsplit('-').next().and_then(|n| n.parse::<u64>().ok()) {
            if rest.len() > 16 {
                max = max.max(n);
            }
        }
    }
    max
}

/// Counts logger starts per instance in `dir/.rig-logger-<instance>.starts`; returns this one.
pub fn next_start_number(dir: &Path, instance: &str) -> u64 {
    let path = dir.join(format!(".rig-logger-{instance}.starts"));
    let prev = std::fs::read_to_string(&path)
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .unwrap_or(0);
    let n = prev + 1;
    if let Err(e) = std::fs::write(&path, format!("{n}\n")) {
        eprintln!(
            "rig-logger: cannot record the start count in {}: {e}",
            path.display()
        );
    }
    n
}

impl McapSink {
    /// Opens the next file in `cfg.dir` (part `part` of this logger start).
    pub fn open(cfg: &SinkConfig, part: u64, previous: Option<&Path>) -> rig_bus::Result<Self> {
        std::fs::create_dir_all(&cfg.dir).map_err(|e| err(&cfg.dir, "cannot create", e))?;
        let now_wall = wall_ns();
        let (file, path) = {
            let mut n = highest_file_number(&cfg.dir, &cfg.instance) + 1;
            loop {
                let name = format!("rig-{}-{}-{n}.mcap", cfg.instance, local_stamp(now_wall));
                let path = cfg.dir.join(name);
                match DurableFile::create(&path) {
                    Ok(f) => break (f, path),
                    Err(e) if e.kind() == io::ErrorKind::AlreadyExists => n += 1,
                    Err(e) => return Err(err(&path, "cannot create", e)),
                }
            }
        };
        let written = file.written.clone();
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(cfg.compression_level)
            // The writer thread is the only one writing; no zstd worker threads on 2 cores.
            .compression_threads(0)
            .profile("")
            .library(format!("rig-logger {}", software_version()))
            .create(file)
            .map_err(|e| err(&path, "cannot start MCAP", e))?;
        let channels =
            register_channels(&mut writer).map_err(|e| err(&path, "cannot add channels", e))?;
        let mut sink = McapSink {
            writer,
            channels,
            seq: BTreeMap::new(),
            buf: Vec::with_capacity(16 * 1024),
            path,
            opened_mono_ns: rig_bus::now_ns(),
            messages: 0,
            clock_offset_ns: cfg.clock_offset_ns,
            written,
        };
        sink.write_start_metadata(cfg, part, previous, now_wall)?;
        let text = format!(
            "rig-logger {} start {} part {part}: {}",
            software_version(),
            cfg.start,
            sink.path.display()
        );
        sink.log(
            rig_bus::now_ns(),
            schema::log_level::INFO,
            "rig-logger",
            &text,
        )?;
        Ok(sink)
    }

    fn write_start_metadata(
        &mut self,
        cfg: &SinkConfig,
        part: u64,
        previous: Option<&Path>,
        now_wall: u64,
    ) -> rig_bus::Result<()> {
        let mut rig = BTreeMap::new();
        rig.insert("text".to_string(), cfg.rig_text.clone());
        rig.insert("source".to_string(), cfg.rig_source.clone());
        let mut sw = BTreeMap::new();
        sw.insert("rig-logger".to_string(), software_version());
        sw.insert("mcap".to_string(), "0.26".to_string());
        let mut lg = BTreeMap::new();
        lg.insert("instance".into(), cfg.instance.clone());
        lg.insert("start".into(), cfg.start.to_string());
        lg.insert("part".into(), part.to_string());
        lg.insert("start_time_utc".into(), utc_rfc3339(cfg.start_wall_ns));
        lg.insert("file_opened_utc".into(), utc_rfc3339(now_wall));
        lg.insert("pid".into(), std::process::id().to_string());
        lg.insert("clock_offset_ns".into(), cfg.clock_offset_ns.to_string());
        lg.insert(
            "time_base".into(),
            "log_time: logger receive time; publish_time: the message's own stamp \
             (t_rx_ns or t_ns); both CLOCK_MONOTONIC + clock_offset_ns"
                .into(),
        );
        if let Some(p) = previous {
            lg.insert("previous_file".into(), p.display().to_string());
        }
        for (name, metadata) in [("rig", rig), ("software", sw), ("logger", lg)] {
            self.writer
                .write_metadata(&Metadata {
                    name: name.to_string(),
                    metadata,
                })
                .map_err(|e| err(&self.path, "cannot write metadata", e))?;
        }
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes handed to the file so far (the file's size once the open chunk is flushed).
    pub fn bytes(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Nanoseconds (CLOCK_MONOTONIC) since this file was opened.
    pub fn age_ns(&self, now: u64) -> u64 {
        now.saturating_sub(self.opened_mono_ns)
    }

    fn wall(&self, mono: u64) -> u64 {
        (mono as i64).saturating_add(self.clock_offset_ns).max(0) as u64
    }

    fn next_seq(&mut self, channel: u16) -> u32 {
        let s = self.seq.entry(channel).or_insert(0);
        *s = s.wrapping_add(1);
        *s
    }

    fn put(&mut self, channel: u16, rx_ns: u64, origin_ns: u64) -> rig_bus::Result<()> {
        let sequence = self.next_seq(channel);
        let log_time = self.wall(rx_ns);
        let publish_time = if origin_ns == 0 {
            log_time
        } else {
            self.wall(origin_ns)
        };
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: channel,
                    sequence,
                    log_time,
                    publish_time,
                },
                &self.buf,
            )
            .map_err(|e| err(&self.path, "write failed", e))?;
        self.messages += 1;
        Ok(())
    }

    fn put_msg<T: Logged>(&mut self, channel: u16, rx_ns: u64, m: &T) -> rig_bus::Result<()> {
        JsonWriter::write(m, &mut self.buf);
        self.put(channel, rx_ns, m.origin_ns())
    }

    /// Writes a `foxglove.Log` line on `/log`.
    pub fn log(&mut self, rx_ns: u64, level: u8, name: &str, text: &str) -> rig_bus::Result<()> {
        let wall = self.wall(rx_ns);
        schema::foxglove_log(&mut self.buf, wall, level, name, text);
        self.put(self.channels.log, rx_ns, 0)
    }

    /// Writes one queued message (and its `/log` line for safety and lifecycle events).
    pub fn write(&mut self, q: &Queued) -> rig_bus::Result<()> {
        let c = &self.channels.fixed;
        let rx = q.rx_ns;
        match &q.item {
            Item::Measurement(m) => self.put_msg(c[0], rx, m),
            Item::State(m) => self.put_msg(c[1], rx, m),
            Item::Command(m) => self.put_msg(c[2], rx, m),
            Item::Actuation(m) => self.put_msg(c[3], rx, m),
            Item::Safety(m) => {
                self.put_msg(c[4], rx, m)?;
                let (level, text) = schema::safety_log(m);
                self.log(rx, level, "rig-supervisor", &text)
            }
            Item::Operator(m) => self.put_msg(c[5], rx, m),
            Item::Truth(m) => self.put_msg(c[6], rx, m),
            Item::Heartbeat(m) => self.put_msg(c[7], rx, m),
            Item::IoStatus(m) => self.put_msg(c[8], rx, m),
            Item::Lifecycle(m) => {
                self.put_msg(c[9], rx, m)?;
                let (level, name, text) = schema::lifecycle_log(m);
                self.log(rx, level, name, &text)
            }
            Item::Params(m) => self.put_msg(c[10], rx, m),
            Item::Latency(process, m) => {
                let ch =
                    self.channels.latency[(*process as usize).min(LATENCY_PROCESSES.len() - 1)];
                self.put_msg(ch, rx, &**m)
            }
        }
    }

    /// Closes the current chunk and makes it durable.
    pub fn flush(&mut self) -> rig_bus::Result<()> {
        self.writer
            .flush()
            .map_err(|e| err(&self.path, "flush failed", e))
    }

    /// Writes the statistics metadata, summary and footer, and closes the file.
    pub fn finish(mut self, reason: &str, dropped: u64) -> rig_bus::Result<PathBuf> {
        let mut st = BTreeMap::new();
        st.insert("messages".to_string(), self.messages.to_string());
        st.insert("dropped_queue_full_total".to_string(), dropped.to_string());
        st.insert("closed_because".to_string(), reason.to_string());
        st.insert("closed_utc".to_string(), utc_rfc3339(wall_ns()));
        self.writer
            .write_metadata(&Metadata {
                name: "logger_stats".to_string(),
                metadata: st,
            })
            .map_err(|e| err(&self.path, "cannot write metadata", e))?;
        self.writer
            .finish()
            .map_err(|e| err(&self.path, "cannot finish", e))?;
        let mut file = self.writer.into_inner();
        file.flush()
            .map_err(|e| err(&self.path, "flush failed", e))?;
        Ok(self.path)
    }
}

fn register_channels(w: &mut Writer<DurableFile>) -> mcap::McapResult<Channels> {
    fn add<T: Logged + Default>(
        w: &mut Writer<DurableFile>,
        service: &str,
    ) -> mcap::McapResult<u16> {
        let schema = w.add_schema(T::SCHEMA, "jsonschema", &SchemaBuilder::schema_of::<T>())?;
        let mut md = BTreeMap::new();
        md.insert("service".to_string(), service.to_string());
        w.add_channel(schema, &mcap_topic(service), "json", &md)
    }
    let fixed = [
        add::<Measurement>(w, Measurement::NAME)?,
        add::<State>(w, State::NAME)?,
        add::<Command>(w, Command::NAME)?,
        add::<Actuation>(w, Actuation::NAME)?,
        add::<SafetyEvent>(w, SafetyEvent::NAME)?,
        add::<OperatorRequest>(w, OperatorRequest::NAME)?,
        add::<Truth>(w, Truth::NAME)?,
        add::<Heartbeat>(w, Heartbeat::NAME)?,
        add::<IoStatus>(w, IoStatus::NAME)?,
        add::<Lifecycle>(w, Lifecycle::NAME)?,
        add::<ParamEvent>(w, ParamEvent::NAME)?,
    ];
    let mut latency = [0u16; LATENCY_PROCESSES.len()];
    for (slot, p) in latency.iter_mut().zip(LATENCY_PROCESSES) {
        *slot = add::<LatencySnapshot>(w, &latency_service(p))?;
    }
    let log_schema = w.add_schema(
        schema::FOXGLOVE_LOG,
        "jsonschema",
        schema::FOXGLOVE_LOG_SCHEMA.as_bytes(),
    )?;
    let log = w.add_channel(log_schema, LOG_TOPIC, "json", &BTreeMap::new())?;
    Ok(Channels {
        fixed,
        latency,
        log,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formatting() {
        assert_eq!(utc_rfc3339(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            utc_rfc3339(1_709_210_096_789_000_000),
            "2024-02-29T12:34:56.789Z"
        );
    }

    #[test]
    fn file_numbers_are_found() {
        let dir = std::env::temp_dir().join(format!("rig-logger-fn-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for n in [
            "rig-a-20240101-000000-3.mcap",
            "rig-a-20240101-000000-12.mcap",
            "rig-b-20240101-000000-40.mcap",
            "other.mcap",
        ] {
            std::fs::write(dir.join(n), b"").unwrap();
        }
        assert_eq!(highest_file_number(&dir, "a"), 12);
        assert_eq!(highest_file_number(&dir, "b"), 40);
        assert_eq!(highest_file_number(&dir, "c"), 0);
        assert_eq!(next_start_number(&dir, "a"), 1);
        assert_eq!(next_start_number(&dir, "a"), 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
