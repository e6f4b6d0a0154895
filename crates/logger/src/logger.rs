//! The `rig-logger` process: a wake-up thread that drains shared memory, and a writer thread
//! that serialises and writes MCAP.
//!
//! # Why two threads
//!
//! The control loop must never wait for the logger. Publishers already never wait (iceoryx2
//! safe overflow: a subscriber that falls behind loses its oldest samples). On top of that,
//! the logger's wake-up thread does nothing but copy samples out of shared memory into a
//! fixed-capacity queue ([`rig_record::queue`]): no serialisation, no file I/O, no allocation. It
//! wakes every 20 ms (sooner when a topic's buffer fills faster, as in a fast lock-step run:
//! [`DrainPeriod`]; and at every heartbeat) and takes what each topic holds: its subscribers
//! are readers without a listener, so no publisher on the control path pays a notification for
//! the logger, and one wake-up takes many frames' samples (the buffers hold far more). The
//! writer thread
//! sleeps until the wake-up thread unparks it (once per batch: 512 items or 20 ms, whichever
//! comes first, so the two threads do not ping-pong per sample) or until the next flush is
//! due, then encodes JSON, compresses and writes. A backlog beyond the queue capacity is counted as
//! dropped, reported on stderr and in the file (`/log` and `logger_stats`), never waited for.
//!
//! Latency stages published on `rig/latency/logger`: `logger.drain` (measurement `t_rx_ns` →
//! copied off the bus) and `logger.write` (`t_rx_ns` → handed to the MCAP writer).

use rig_bus::latency::LatencyRecorder;
use rig_bus::msg::*;
use rig_bus::process::Node;
use rig_bus::rt::RealtimeRequest;
use rig_bus::topic::{latency_service, Topic};
use rig_bus::{now_ns, Bus, Context, Error, Instance, Shutdown, Sub};
use rig_model::config::ProcessName;
use rig_model::config::RigFile;
use rig_record::queue::{queue, Consumer, Item, Producer, QUEUE_CAPACITY};
use rig_record::sink::{self, McapSink, SinkConfig};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What `rig-logger` was asked to do.
#[derive(Debug, Clone)]
pub struct LoggerOptions {
    pub instance: Instance,
    /// Rig file path (None: the compiled-in gymnast).
    pub rig: Option<PathBuf>,
    /// Overrides the rig file's `logging.directory`.
    pub log_dir: Option<PathBuf>,
    /// Queue capacity (items).
    pub queue_capacity: usize,
}

impl LoggerOptions {
    pub fn new(instance: Instance) -> Self {
        Self {
            instance,
            rig: None,
            log_dir: None,
            queue_capacity: QUEUE_CAPACITY,
        }
    }
}

/// A subscriber of one topic, type-erased for the wake-up loop.
trait Source {
    /// Copies every pending sample into the queue; returns how many.
    fn drain(&self, ctx: &mut DrainCtx) -> usize;
    /// Samples the subscriber's buffer holds (per publisher).
    fn capacity(&self) -> usize;
}

struct DrainCtx {
    producer: Producer,
    now: u64,
    last_seq: u64,
    drain_latency: LatencyRecorder,
}

struct TopicSource<T: Topic> {
    sub: Sub<T>,
    wrap: fn(&T) -> Item,
}

impl<T: Topic> Source for TopicSource<T> {
    fn drain(&self, ctx: &mut DrainCtx) -> usize {
        self.sub.drain(|m| {
            let item = (self.wrap)(m);
            if let Item::Measurement(m) = &item {
                ctx.last_seq = ctx.last_seq.max(m.stamp.seq);
                ctx.drain_latency
                    .record(ctx.now.saturating_sub(m.stamp.t_rx_ns));
            }
            ctx.producer.push(ctx.now, item);
        })
    }
    fn capacity(&self) -> usize {
        T::MAX_BUFFER
    }
}

struct LatencySource {
    sub: Sub<LatencySnapshot>,
    process: u8,
}

impl Source for LatencySource {
    fn drain(&self, ctx: &mut DrainCtx) -> usize {
        self.sub.drain(|s| {
            ctx.producer.push_latency(ctx.now, self.process, s);
        })
    }
    fn capacity(&self) -> usize {
        LatencySnapshot::MAX_BUFFER
    }
}

fn topic<T: Topic>(bus: &Bus, wrap: fn(&T) -> Item) -> rig_bus::Result<Box<dyn Source>> {
    let sub = bus.reader::<T>(T::MAX_BUFFER)?;
    Ok(Box::new(TopicSource { sub, wrap }))
}

/// The wake-up thread looks at the bus at most this far apart, ns (and at every heartbeat).
/// The subscribers are readers (no listener): a publisher on the control path pays nothing for
/// the logger, where a listener cost it one notification (a datagram and a wake-up) per
/// message. The per-frame buffers hold 1024 frames (1 s at 1 kHz; 20 ms is 5 frames of the
/// gymnast, 20 of the IWIP). It was 5 ms: 200 wake-ups a second, each asking 17 topics for
/// their samples, a third of the logger's CPU at 250 Hz.
const DRAIN_PERIOD_MAX_NS: u64 = 20_000_000;
/// … and at least this far apart, however fast the topics fill (a lock-step run), ns.
const DRAIN_PERIOD_MIN_NS: u64 = 1_000_000;

/// How far apart the wake-up thread drains the bus: halved (down to [`DRAIN_PERIOD_MIN_NS`])
/// when a drain found a topic's buffer more than a quarter full, doubled back (up to
/// [`DRAIN_PERIOD_MAX_NS`]) when every topic was under a sixteenth full. A lock-step run makes
/// thousands of frames a second: the period follows it down, so a buffer never comes near full
/// (a sample lost there is lost for good), and back up when the run ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct DrainPeriod {
    ns: u64,
}

impl DrainPeriod {
    const fn new() -> Self {
        Self {
            ns: DRAIN_PERIOD_MAX_NS,
        }
    }

    /// A drain took `n` samples from a buffer of `capacity`, for each source.
    fn after_drain(&mut self, fills: impl Iterator<Item = (usize, usize)>) {
        let (mut high, mut low) = (false, true);
        for (n, cap) in fills {
            let cap = cap.max(1);
            high |= n * 4 > cap;
            low &= n * 16 < cap;
        }
        if high {
            self.ns = (self.ns / 2).max(DRAIN_PERIOD_MIN_NS);
        } else if low {
            self.ns = (self.ns * 2).min(DRAIN_PERIOD_MAX_NS);
        }
    }
}

/// The writer is woken when this many items are queued …
const WRITER_BATCH_ITEMS: usize = 512;
/// … or when the oldest unannounced item is this old, ns.
const WRITER_BATCH_NS: u64 = 20_000_000;

fn resolve_rig(opts: &LoggerOptions) -> rig_bus::Result<(RigFile, String, String)> {
    match &opts.rig {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read rig file {}", p.display()))?;
            let rig = RigFile::from_str(&text).context(p.display())?;
            Ok((rig, text, p.display().to_string()))
        }
        None => Ok((
            RigFile::default_gymnast(),
            rig_model::config::GYMNAST_TOML.to_string(),
            "compiled-in rigs/gymnast.toml".to_string(),
        )),
    }
}

/// Shared between the two threads.
struct Shared {
    dropped: AtomicU64,
    /// Messages taken off the bus that could not be written (no file open, a write failed).
    unwritten: AtomicU64,
    /// Writing is failing now (no file, or the last write failed): the heartbeat says so.
    not_writing: AtomicBool,
    written: AtomicU64,
    writer_failed: AtomicBool,
    write_latency: Mutex<LatencyRecorder>,
}

/// Runs the logger until SIGINT/SIGTERM (or `shutdown` is requested). Returns the files written.
pub fn run(opts: &LoggerOptions, shutdown: &Shutdown) -> rig_bus::Result<Vec<PathBuf>> {
    let (rig, rig_text, rig_source) = resolve_rig(opts)?;
    let dir = opts
        .log_dir
        .clone()
        .unwrap_or_else(|| rig.logging.directory.clone());
    // A directory that cannot be made now (read-only, full disk) is tried again by the writer
    // every second: the logger keeps running and says what it could not keep.
    if let Err(e) = std::fs::create_dir_all(&dir) {
        eprintln!(
            "rig-logger: cannot create log directory {}: {e}",
            dir.display()
        );
    }
    let start_wall = sink::wall_ns();
    let start_mono = now_ns();
    let cfg = SinkConfig {
        dir: dir.clone(),
        instance: opts.instance.name().to_string(),
        rig_text,
        rig_source,
        start: sink::next_start_number(&dir, opts.instance.name()),
        start_wall_ns: start_wall,
        clock_offset_ns: start_wall as i64 - start_mono as i64,
        rotate_bytes: rig.logging.rotate_mb as u64 * 1024 * 1024,
        rotate_ns: rig.logging.rotate_s as u64 * 1_000_000_000,
        compression_level: 0,
    };
    let flush_ns = (rig.logging.flush_ms.clamp(1, 1000)) as u64 * 1_000_000;

    // Open the first file before subscribing, so a bad directory is said at once; the writer
    // tries again every second and counts what it could not write meanwhile.
    let first = match McapSink::open(&cfg, 1, None) {
        Ok(f) => {
            eprintln!("rig-logger: writing {}", f.path().display());
            Some(f)
        }
        Err(e) => {
            eprintln!("rig-logger: {e}; NOT WRITING: trying again every 1 s");
            None
        }
    };

    // Not on the control path: a priority only if the rig file gives one, and no mlockall
    // (the logger maps every topic's memory and needs none of it locked).
    let rt = RealtimeRequest::new(rig.realtime.priority_for(ProcessName::Logger), &[], false);
    let mut node = Node::join(
        ProcessKind::Logger,
        opts.instance.clone(),
        shutdown.clone(),
        &rt,
        rig.timing.heartbeat_period_ms,
    )?;
    let bus = &node.bus;
    let mut sources: Vec<Box<dyn Source>> = vec![
        topic::<Measurement>(bus, |m| Item::Measurement(*m))?,
        topic::<State>(bus, |m| Item::State(*m))?,
        topic::<Command>(bus, |m| Item::Command(*m))?,
        topic::<Actuation>(bus, |m| Item::Actuation(*m))?,
        topic::<SafetyEvent>(bus, |m| Item::Safety(*m))?,
        topic::<OperatorRequest>(bus, |m| Item::Operator(*m))?,
        topic::<Truth>(bus, |m| Item::Truth(*m))?,
        topic::<Heartbeat>(bus, |m| Item::Heartbeat(*m))?,
        topic::<IoStatus>(bus, |m| Item::IoStatus(*m))?,
        topic::<Lifecycle>(bus, |m| Item::Lifecycle(*m))?,
        topic::<ParamEvent>(bus, |m| Item::Params(*m))?,
    ];
    for (i, p) in rig_record::queue::LATENCY_PROCESSES.into_iter().enumerate() {
        let sub =
            bus.reader_named::<LatencySnapshot>(&latency_service(p), LatencySnapshot::MAX_BUFFER)?;
        sources.push(Box::new(LatencySource {
            sub,
            process: i as u8,
        }));
    }

    let (producer, consumer) = queue(opts.queue_capacity);
    let shared = Arc::new(Shared {
        dropped: AtomicU64::new(0),
        unwritten: AtomicU64::new(0),
        not_writing: AtomicBool::new(first.is_none()),
        written: AtomicU64::new(0),
        writer_failed: AtomicBool::new(false),
        write_latency: Mutex::new(LatencyRecorder::new("logger.write", 0)),
    });
    let writer = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("rig-logger-writer".into())
            .spawn(move || writer_loop(cfg, first, consumer, flush_ns, &shared))
            .context("cannot start the writer thread")?
    };

    let mut ctx = DrainCtx {
        producer,
        now: now_ns(),
        last_seq: 0,
        drain_latency: LatencyRecorder::new("logger.drain", 0),
    };
    let mut reported_dropped = 0u64;
    let mut next_report = 0u64;
    let mut cycles = 0u64;
    let mut pending = 0usize;
    let mut last_unpark = now_ns();
    let mut last_drain = now_ns();
    let mut period = DrainPeriod::new();
    let mut drained = vec![0usize; sources.len()];
    while !shutdown.requested() {
        // A period, not a wait on the topics: see DRAIN_PERIOD_MAX_NS. Behind (a stall), it
        // starts again from now instead of catching up in a burst. The heartbeat may be due
        // sooner (the IWIP's 10 ms): the bus is drained then too.
        let now = now_ns();
        let next = last_drain.saturating_add(period.ns).max(now);
        let wake = next.min(now.saturating_add(node.due_in_ns(now, 0)));
        rig_bus::clock::sleep_until_ns(wake);
        last_drain = wake;
        ctx.now = now_ns();
        let mut n = 0;
        for (s, d) in sources.iter().zip(drained.iter_mut()) {
            *d = s.drain(&mut ctx);
            n += *d;
        }
        period.after_drain(
            sources
                .iter()
                .zip(&drained)
                .map(|(s, d)| (*d, s.capacity())),
        );
        if n > 0 {
            cycles += 1;
            pending += n;
        }
        // Wake the writer per batch, not per sample: two context switches saved per message.
        if pending > 0
            && (pending >= WRITER_BATCH_ITEMS || ctx.now >= last_unpark + WRITER_BATCH_NS)
        {
            shared
                .dropped
                .store(ctx.producer.dropped, Ordering::Relaxed);
            writer.thread().unpark();
            pending = 0;
            last_unpark = ctx.now;
        }
        if ctx.producer.dropped > reported_dropped && ctx.now >= next_report {
            next_report = ctx.now + 1_000_000_000;
            eprintln!(
                "rig-logger: writer backlog: {} messages dropped so far (queue of {} full)",
                ctx.producer.dropped, opts.queue_capacity
            );
            reported_dropped = ctx.producer.dropped;
        }
        let now = now_ns();
        let state = if shared.not_writing.load(Ordering::Relaxed) {
            rig_bus::msg::logger_state::NOT_WRITING
        } else {
            rig_bus::msg::logger_state::WRITING
        };
        node.beat(now, cycles, ctx.last_seq, state);
        if node.report_due(now) {
            let mut write = shared
                .write_latency
                .lock()
                .unwrap_or_else(|e| e.into_inner());
            node.report(now, &mut [&mut ctx.drain_latency, &mut write]);
        }
        if writer.is_finished() {
            break;
        }
    }
    // Take what is still pending, then let the writer finish the file.
    ctx.now = now_ns();
    for s in &sources {
        s.drain(&mut ctx);
    }
    shared
        .dropped
        .store(ctx.producer.dropped, Ordering::Relaxed);
    drop(ctx);
    writer.thread().unpark();
    let files = writer
        .join()
        .map_err(|_| Error::new("the writer thread panicked"))??;
    let dropped = shared.dropped.load(Ordering::Relaxed);
    eprintln!(
        "rig-logger: stopped; {} messages written, {dropped} dropped, {} could not be written",
        shared.written.load(Ordering::Relaxed),
        shared.unwritten.load(Ordering::Relaxed)
    );
    if shared.writer_failed.load(Ordering::Relaxed) {
        // Exit status 1 on a clean stop: not everything was kept.
        return Err(Error::new(format!(
            "not everything was kept: {} messages could not be written (see above)",
            shared.unwritten.load(Ordering::Relaxed)
        )));
    }
    Ok(files)
}

/// The writer thread: serialise, write, flush every `flush_ns`, rotate, finish.
fn writer_loop(
    cfg: SinkConfig,
    first: Option<McapSink>,
    consumer: Consumer,
    flush_ns: u64,
    shared: &Shared,
) -> rig_bus::Result<Vec<PathBuf>> {
    use std::sync::mpsc::TryRecvError;
    let mut files = Vec::new();
    let mut part = 1u64;
    let mut sink = first;
    let mut next_flush = now_ns() + flush_ns;
    let mut reported_dropped = 0u64;
    let mut dirty = false;
    let mut retry_at = 0u64;
    loop {
        let mut disconnected = false;
        // Take everything queued.
        loop {
            match consumer.rx.try_recv() {
                Ok(q) => {
                    if sink.is_none() && now_ns() >= retry_at {
                        match McapSink::open(
                            &cfg,
                            part + 1,
                            files.last().map(|p: &PathBuf| p.as_path()),
                        ) {
                            Ok(s) => {
                                part += 1;
                                let lost = shared.unwritten.load(Ordering::Relaxed);
                                eprintln!(
                                    "rig-logger: writing again, {} ({lost} messages could not \
                                     be written so far)",
                                    s.path().display()
                                );
                                shared.not_writing.store(false, Ordering::Relaxed);
                                sink = Some(s);
                            }
                            Err(_) => {
                                // Said once, when writing stopped; quietly again every second.
                                retry_at = now_ns() + 1_000_000_000;
                            }
                        }
                    }
                    if let Some(s) = sink.as_mut() {
                        match s.write(&q) {
                            Ok(()) => {
                                dirty = true;
                                shared.written.fetch_add(1, Ordering::Relaxed);
                                if let Some(t) = q.item.t_rx_ns() {
                                    if let Ok(mut l) = shared.write_latency.lock() {
                                        l.record_since(t);
                                    }
                                }
                            }
                            Err(e) => {
                                // Said once per outage (a failed flush may have said it).
                                if !shared.not_writing.swap(true, Ordering::Relaxed) {
                                    eprintln!(
                                        "rig-logger: {e}; NOT WRITING: closing this file and \
                                         trying a new one every 1 s (rig status says so)"
                                    );
                                }
                                shared.writer_failed.store(true, Ordering::Relaxed);
                                shared.unwritten.fetch_add(1, Ordering::Relaxed);
                                if let Some(s) = sink.take() {
                                    let path = s.path().to_path_buf();
                                    // Its footer, if the disk takes it; else `rig log recover`.
                                    let _ = s.finish(
                                        "write error",
                                        shared.dropped.load(Ordering::Relaxed),
                                    );
                                    files.push(path);
                                }
                                retry_at = now_ns() + 1_000_000_000;
                            }
                        }
                    } else {
                        shared.unwritten.fetch_add(1, Ordering::Relaxed);
                    }
                    consumer.recycle(q);
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    disconnected = true;
                    break;
                }
            }
        }
        let now = now_ns();
        let dropped = shared.dropped.load(Ordering::Relaxed);
        if let Some(s) = sink.as_mut() {
            if dropped > reported_dropped {
                let text =
                    format!("writer backlog: {dropped} messages dropped so far (queue full)");
                let _ = s.log(
                    now,
                    rig_record::schema::log_level::WARNING,
                    "rig-logger",
                    &text,
                );
                reported_dropped = dropped;
            }
        }
        if disconnected {
            if let Some(s) = sink.take() {
                let path = s.path().to_path_buf();
                match s.finish("logger stopped", dropped) {
                    Ok(_) => eprintln!("rig-logger: finished {}", path.display()),
                    Err(e) => {
                        eprintln!("rig-logger: {e}");
                        shared.writer_failed.store(true, Ordering::Relaxed);
                    }
                }
                files.push(path);
            }
            return Ok(files);
        }
        if now >= next_flush {
            next_flush = now + flush_ns;
            if dirty {
                dirty = false;
                if let Some(s) = sink.as_mut() {
                    if let Err(e) = s.flush() {
                        if !shared.not_writing.swap(true, Ordering::Relaxed) {
                            eprintln!("rig-logger: {e}; NOT WRITING until it succeeds again");
                        }
                        shared.writer_failed.store(true, Ordering::Relaxed);
                    } else {
                        shared.not_writing.store(false, Ordering::Relaxed);
                    }
                }
            }
        }
        let rotate = sink
            .as_mut()
            .is_some_and(|s| s.bytes() >= cfg.rotate_bytes || s.age_ns(now) >= cfg.rotate_ns);
        if rotate {
            if let Some(s) = sink.take() {
                let path = s.path().to_path_buf();
                match s.finish("rotation", dropped) {
                    Ok(_) => eprintln!("rig-logger: finished {} (rotation)", path.display()),
                    // Not fatal: the next file is tried (a full disk is said by its open).
                    Err(e) => eprintln!("rig-logger: {e} (rotation)"),
                }
                match McapSink::open(&cfg, part + 1, Some(&path)) {
                    Ok(s) => {
                        eprintln!("rig-logger: writing {}", s.path().display());
                        part += 1;
                        sink = Some(s);
                    }
                    Err(e) => {
                        eprintln!("rig-logger: {e}; NOT WRITING: trying again every 1 s");
                        shared.not_writing.store(true, Ordering::Relaxed);
                        retry_at = now + 1_000_000_000;
                    }
                }
                files.push(path);
            }
        }
        std::thread::park_timeout(Duration::from_nanos(
            next_flush.saturating_sub(now_ns()).max(1),
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The drain period follows a fast run down and comes back up when it ends; a quiet stack
    /// keeps the longest period.
    #[test]
    fn the_drain_period_follows_how_fast_the_buffers_fill() {
        let mut p = DrainPeriod::new();
        // 250 Hz for 20 ms: 5 of 1024 frames, one heartbeat of 128.
        p.after_drain([(5, 1024), (1, 128), (0, 16)].into_iter());
        assert_eq!(p.ns, DRAIN_PERIOD_MAX_NS);
        // A lock-step run at 15 000 frames/s: 300 frames in 20 ms, more than a quarter.
        p.after_drain([(300, 1024), (1, 128)].into_iter());
        assert_eq!(p.ns, DRAIN_PERIOD_MAX_NS / 2);
        // 150 in 10 ms: between a sixteenth and a quarter, stays.
        p.after_drain([(150, 1024), (1, 128)].into_iter());
        assert_eq!(p.ns, DRAIN_PERIOD_MAX_NS / 2);
        // Never below the minimum, however full.
        for _ in 0..20 {
            p.after_drain([(1024, 1024)].into_iter());
        }
        assert_eq!(p.ns, DRAIN_PERIOD_MIN_NS);
        // The run ended: back up to the longest period.
        for _ in 0..20 {
            p.after_drain([(0, 1024), (0, 128)].into_iter());
        }
        assert_eq!(p.ns, DRAIN_PERIOD_MAX_NS);
    }
}
