//! `rig bench`: how fast is the loop and where does the time go, on this machine.
//!
//! Runs the whole stack against `rig-simplant` in real time, takes the latency histograms every
//! process publishes after a warm-up and again at the end, and reports the difference (so the
//! warm-up is excluded). In the same invocation it measures a floor: the same number of bare
//! iceoryx2 hops with the same wake-up mechanism (notify + poll on the listener fd) between
//! minimal relay processes (`rig bench-hop`), so the report can say what the stack adds over the
//! transport. Figures only; no pass/fail — these machines are shared and noisy.

use crate::stack::StackRun;
use hdrhistogram::Histogram;
use rig_bus::latency::decode_snapshot;
use rig_bus::msg::{Heartbeat, IoStatus, LatencySnapshot, Measurement, ProcessKind, Stamp};
use rig_bus::topic::latency_service;
use rig_bus::{now_ns, Bus, Instance, Sub};
use rig_model::RigFile;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Duration;

#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub seconds: f64,
    pub warmup_s: f64,
    pub rate_hz: f64,
    /// Busy threads on every core at normal priority.
    pub hog: bool,
    pub json: Option<std::path::PathBuf>,
    /// Record the kernel's scheduler and tty events meanwhile (root; see `crate::ktrace`).
    pub trace: bool,
    pub verbose: bool,
}

/// One stage's distribution over the measuring window.
pub struct StageResult {
    pub name: String,
    pub hist: Histogram<u64>,
    pub misses: u64,
}

pub struct BenchReport {
    pub text: String,
    pub json: String,
}

/// The stages in pipeline order, as (process, stage name, label).
const STAGES: [(ProcessKind, &str, &str); 5] = [
    (
        ProcessKind::Io,
        "io.measurement",
        "frame rx -> measurement published",
    ),
    (
        ProcessKind::Estimator,
        "estimator",
        "frame rx -> state published",
    ),
    (
        ProcessKind::Controller,
        "controller",
        "frame rx -> command published",
    ),
    (
        ProcessKind::Supervisor,
        "supervisor",
        "frame rx -> actuation published",
    ),
    (
        ProcessKind::Io,
        "io.loop",
        "frame rx -> command bytes written (end to end)",
    ),
];

/// The rig file for a benchmark at `rate_hz`: the gymnast, with a faster link above 250 Hz.
pub fn bench_rig(rate_hz: f64) -> Result<RigFile, String> {
    let mut rig = RigFile::default_gymnast();
    rig.simulation.lock_step = false;
    let period_us = (1e6 / rate_hz).round() as u32;
    if period_us != rig.link.stream_period_us {
        rig.link.stream_period_us = period_us;
        if rate_hz > 250.0 {
            rig.link.baud = 921_600;
        }
        rig.timing.actuation_deadline_us = period_us * 6 / 10;
        rig.timing.io_watchdog_ms = (5 * period_us / 1000).max(5);
        rig.safety.stale_measurement_ms = (3 * period_us / 1000).max(3);
        rig.safety.stale_state_ms = rig.safety.stale_measurement_ms;
        // The faster link answers within the period: the observer's modelled delay follows
        // (stream line + PC + answer at 921600 baud ≈ 0.2 ms + 0.5 ms).
        if let rig_model::config::ControllerConfig::Gymnast(c) = &mut rig.controller {
            c.observer.actuation_delay_s = c
                .observer
                .actuation_delay_s
                .min(0.7 * period_us as f64 * 1e-6);
        }
    }
    rig.validate()
        .map_err(|e| format!("benchmark rig at {rate_hz} Hz: {e}"))?;
    Ok(rig)
}

struct Snapshots {
    subs: Vec<(ProcessKind, Sub<LatencySnapshot>)>,
    newest: BTreeMap<(u8, String), (Histogram<u64>, u64)>,
}

impl Snapshots {
    fn new(bus: &Bus) -> Result<Self, String> {
        let mut subs = Vec::new();
        for p in [
            ProcessKind::Io,
            ProcessKind::Estimator,
            ProcessKind::Controller,
            ProcessKind::Supervisor,
            ProcessKind::Simplant,
        ] {
            subs.push((
                p,
                bus.subscriber_named::<LatencySnapshot>(&latency_service(p), 16)
                    .map_err(|e| e.to_string())?,
            ));
        }
        Ok(Self {
            subs,
            newest: BTreeMap::new(),
        })
    }
    /// Waits until every stage has a snapshot taken after `after_ns`.
    fn fresh(
        &mut self,
        after_ns: u64,
        timeout: Duration,
    ) -> BTreeMap<(u8, String), (Histogram<u64>, u64)> {
        let end = now_ns() + timeout.as_nanos() as u64;
        let mut got: BTreeMap<(u8, String), (Histogram<u64>, u64)> = BTreeMap::new();
        while now_ns() < end {
            for (p, sub) in &self.subs {
                sub.drain(|s| {
                    if s.t_ns >= after_ns {
                        if let Ok(h) = decode_snapshot(s) {
                            got.insert(
                                (*p as u8, s.stage.as_str().to_string()),
                                (h, s.deadline_misses),
                            );
                        }
                    }
                });
            }
            if STAGES
                .iter()
                .all(|(p, st, _)| got.contains_key(&(*p as u8, st.to_string())))
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.newest.extend(got.clone());
        got
    }
}

fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may contain spaces) start after the last ')'.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: u64 = f.get(11)?.parse().ok()?;
    let stime: u64 = f.get(12)?.parse().ok()?;
    Some(utime + stime)
}

fn clock_ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

fn start_hog(
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Vec<std::thread::JoinHandle<()>> {
    let n = std::thread::available_parallelism().map_or(2, |n| n.get());
    (0..n)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 1u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    }
                    std::hint::black_box(x);
                }
            })
        })
        .collect()
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn row(out: &mut String, name: &str, h: &Histogram<u64>, misses: u64) {
    let _ = writeln!(
        out,
        "{:<16} {:>8} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>7}",
        name,
        h.len(),
        us(h.min()),
        us(h.value_at_quantile(0.5)),
        us(h.value_at_quantile(0.9)),
        us(h.value_at_quantile(0.99)),
        us(h.value_at_quantile(0.999)),
        us(h.max()),
        misses
    );
}

pub(crate) fn distribution_json(h: &Histogram<u64>) -> serde_json::Value {
    let points: Vec<serde_json::Value> = h
        .iter_quantiles(2)
        .map(|v| serde_json::json!({"value_ns": v.value_iterated_to(), "quantile": v.quantile_iterated_to(), "count": v.count_since_last_iteration()}))
        .collect();
    serde_json::json!({
        "count": h.len(), "min_ns": h.min(), "max_ns": h.max(), "mean_ns": h.mean(),
        "p50_ns": h.value_at_quantile(0.5), "p90_ns": h.value_at_quantile(0.9),
        "p99_ns": h.value_at_quantile(0.99), "p999_ns": h.value_at_quantile(0.999),
        "distribution": points,
    })
}

/// Runs the stack benchmark and then the floor, returns the report.
pub fn run(opts: &BenchOptions) -> Result<BenchReport, String> {
    let rig = bench_rig(opts.rate_hz)?;
    // A benchmark's log (~20 MB a minute) is not kept.
    let private =
        crate::clean::PrivateInstance::new(&format!("bench{}", std::process::id()), true)?;
    let instance = private.instance.clone();
    let mut rig = rig;
    rig.logging.directory = instance.runtime_dir().join("logs");
    let bus = Bus::open(&instance, "rig-bench").map_err(|e| e.to_string())?;
    let mut snaps = Snapshots::new(&bus)?;
    let heartbeats = bus
        .subscriber::<Heartbeat>(128)
        .map_err(|e| e.to_string())?;
    let io_status = bus.subscriber::<IoStatus>(64).map_err(|e| e.to_string())?;
    let deadline_ns = u64::from(rig.timing.actuation_deadline_us) * 1000;
    let period_ns = u64::from(rig.link.stream_period_us) * 1000;
    // The probes wake four times a frame period (1 ms at 250 Hz, as cyclictest; 250 µs at
    // 1 kHz), so that a stall big enough to cost a 0.6 ms deadline shows; the same size is
    // the threshold for "a stall coincides with a miss".
    let probe_period_ns = (period_ns / 4).clamp(250_000, crate::probe::PERIOD_NS);
    // A missed frame arrived up to a deadline and two periods before rig-io counted it; its
    // count is published at most MISS_STATUS_GAP_NS after the previous status.
    let slack_ns = deadline_ns + 2 * period_ns;
    let lookback_ns = rig_bus::msg::MISS_STATUS_GAP_NS + slack_ns;
    let probe = crate::probe::Probe::start(true, probe_period_ns);
    let probe_normal = crate::probe::Probe::start(false, probe_period_ns);
    let hog_stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let hogs = if opts.hog {
        start_hog(hog_stop.clone())
    } else {
        vec![]
    };
    let stack = StackRun::start(instance.clone(), &rig, &[], vec![], opts.verbose)?;
    // Warm-up, then the baseline snapshots.
    std::thread::sleep(Duration::from_secs_f64(opts.warmup_s.max(1.0)));
    let t_base = now_ns();
    let base = snaps.fresh(t_base, Duration::from_secs(5));
    let mut pids: BTreeMap<u8, u32> = BTreeMap::new();
    heartbeats.drain(|h| {
        pids.insert(h.process, h.pid);
    });
    let cpu0: BTreeMap<u8, u64> = pids
        .iter()
        .filter_map(|(k, p)| cpu_ticks(*p).map(|t| (*k, t)))
        .collect();
    // Setting up the trace's buffers takes a while: before the baseline status, so that no
    // status falls between the baseline and the recording.
    let ktrace = if opts.trace {
        match crate::ktrace::KernelTrace::start(opts.seconds, opts.rate_hz) {
            Ok(t) => {
                // The first miss moment's window reaches back before the baseline status:
                // record that long before it.
                std::thread::sleep(Duration::from_nanos(lookback_ns));
                Some(t)
            }
            Err(e) => {
                eprintln!("rig bench: --trace: {e}; reporting without the kernel trace");
                None
            }
        }
    } else {
        None
    };
    let io0 = io_status.latest();
    let wall0 = now_ns();
    probe.record(true);
    probe_normal.record(true);
    // Every status in the window: rig-io publishes one soon after each new deadline miss, so
    // each miss can be set against what the probe saw at that moment.
    let mut statuses: Vec<IoStatus> = io0.into_iter().collect();
    let t_stop = wall0 + (opts.seconds * 1e9) as u64;
    while now_ns() < t_stop {
        let left = Duration::from_nanos(t_stop.saturating_sub(now_ns()));
        if rig_bus::poll::wait_readable(&[io_status.fd()], left.min(Duration::from_millis(200)))
            != 0
        {
            io_status.clear_events();
            io_status.drain(|s| statuses.push(*s));
        }
    }
    probe.record(false);
    probe_normal.record(false);
    let t_end = now_ns();
    let wall_s = (t_end - wall0) as f64 / 1e9;
    let cpu1: BTreeMap<u8, u64> = pids
        .iter()
        .filter_map(|(k, p)| cpu_ticks(*p).map(|t| (*k, t)))
        .collect();
    let end = snaps.fresh(t_end, Duration::from_secs(5));
    let io1 = statuses.last().copied().filter(|_| statuses.len() > 1);
    stack.stop();
    let silent_ns = crate::ktrace::silent_ns(probe_period_ns);
    let slow_ns = (deadline_ns / 2).min(1_000_000);
    let trace_from = wall0.saturating_sub(lookback_ns);
    let ktrace = ktrace.and_then(|t| match t.finish(trace_from, t_end, silent_ns, slow_ns) {
        Ok(s) => Some(s),
        Err(e) => {
            eprintln!("rig bench: --trace: reading the trace failed: {e}");
            None
        }
    });
    let host = probe.finish();
    let host_normal = probe_normal.finish();

    let mut text = String::new();
    let _ = writeln!(
        text,
        "rig bench: {:.0} Hz, {:.0} s measured after {:.0} s warm-up{}",
        opts.rate_hz,
        opts.seconds,
        opts.warmup_s,
        if opts.hog {
            ", CPU hog on every core"
        } else {
            ""
        }
    );
    let _ = writeln!(
        text,
        "stage (cumulative from frame rx)  count   min µs   p50 µs   p90 µs   p99 µs p99.9 µs   max µs  misses"
    );
    let mut json_stages = serde_json::Map::new();
    let mut e2e: Option<Histogram<u64>> = None;
    for (p, st, label) in STAGES {
        let key = (p as u8, st.to_string());
        let (Some((h1, m1)), Some((h0, m0))) = (end.get(&key), base.get(&key)) else {
            let _ = writeln!(text, "{st:<16} (no snapshot)");
            continue;
        };
        let mut h = h1.clone();
        if h.subtract(h0).is_err() {
            h = h1.clone();
        }
        let misses = m1.saturating_sub(*m0);
        row(&mut text, st, &h, misses);
        let mut j = distribution_json(&h);
        j["label"] = serde_json::json!(label);
        j["deadline_misses"] = serde_json::json!(misses);
        json_stages.insert(st.to_string(), j);
        if st == "io.loop" {
            e2e = Some(h);
        }
    }
    let delta = |f: fn(&IoStatus) -> u64| match (io0, io1) {
        (Some(a), Some(b)) => f(&b).saturating_sub(f(&a)),
        _ => 0,
    };
    let misses = delta(|s| s.deadline_misses);
    let frames = delta(|s| s.frames);
    let superseded = delta(|s| s.superseded);
    let timeouts = delta(|s| s.answer_timeouts);
    let late = delta(|s| s.late_actuations);
    // Each status that brought new misses: was there a host stall in the time the missed
    // frame(s) could have been handled?
    let mut miss_events = 0u64;
    let mut explained = 0u64;
    let mut explained_normal = 0u64;
    // With the kernel trace: moments with a silent CPU, and the rest with slow tty work.
    let (mut silent_moments, mut tty_moments) = (0u64, 0u64);
    let mut unexplained: Vec<String> = Vec::new();
    for w in statuses.windows(2) {
        if w[1].deadline_misses > w[0].deadline_misses {
            miss_events += 1;
            // A miss is published at once unless the previous status went out less than
            // MISS_STATUS_GAP_NS before; then it may have happened any time since that one.
            let gap_limited =
                w[1].t_ns.saturating_sub(w[0].t_ns) <= rig_bus::msg::MISS_STATUS_GAP_NS + period_ns;
            let t0 = if gap_limited { w[0].t_ns } else { w[1].t_ns }.saturating_sub(slack_ns);
            // A stall that delays a frame past its deadline shows in the probe as at least
            // the stall minus the probe's sleep, so its period is the threshold.
            if host.stalls_within(t0, w[1].t_ns, probe_period_ns) > 0 {
                explained += 1;
            }
            if host_normal.stalls_within(t0, w[1].t_ns, probe_period_ns) > 0 {
                explained_normal += 1;
            }
            if let Some(k) = &ktrace {
                if k.silent_within(t0, w[1].t_ns, silent_ns) {
                    silent_moments += 1;
                } else if k.slow_work_within(t0, w[1].t_ns) {
                    tty_moments += 1;
                } else if unexplained.len() < 10 {
                    unexplained.push(format!(
                        "    +{:.3} s, {} new: {}",
                        w[1].t_ns.saturating_sub(wall0) as f64 / 1e9,
                        w[1].deadline_misses - w[0].deadline_misses,
                        k.describe_window(t0, w[1].t_ns)
                    ));
                }
            }
        }
    }
    if let Some(h) = &e2e {
        let _ = writeln!(
            text,
            "T: 0 rig-io  I:{}µs C:{:>8} Min:{:>7.1} Avg:{:>7.1} Max:{:>8.1}  p99:{:.1} µs",
            (1e6 / opts.rate_hz).round(),
            h.len(),
            us(h.min()),
            h.mean() / 1000.0,
            us(h.max()),
            us(h.value_at_quantile(0.99)),
        );
    }
    let _ = writeln!(
        text,
        "deadline misses (rig-io: frames without an actuation by the {:.1} ms deadline): {misses} of {frames} \
         = {superseded} superseded (two frames in one read) + {timeouts} timed out; {late} answers came late",
        deadline_ns as f64 / 1e6
    );
    let _ = writeln!(
        text,
        "host probe ({} CPUs, {}, every {:.0} µs): wake-up p50 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; stalls >= {:.1} ms: {}, >= 1 ms: {}, >= {:.1} ms: {}",
        host.cpus,
        if host.realtime { "SCHED_FIFO 99, pinned" } else { "normal scheduling: refused SCHED_FIFO" },
        probe_period_ns as f64 / 1e3,
        us(host.hist.value_at_quantile(0.5)),
        us(host.hist.value_at_quantile(0.999)),
        us(host.hist.max()),
        period_ns as f64 / 2e6,
        host.count_at_least(period_ns / 2),
        host.count_at_least(1_000_000),
        deadline_ns as f64 / 1e6,
        host.count_at_least(deadline_ns),
    );
    let _ = writeln!(
        text,
        "  {miss_events} moments with new misses; {explained} of them coincide with a probe stall >= {:.2} ms (the host's, not the stack's)",
        probe_period_ns as f64 / 1e6
    );
    let _ = writeln!(
        text,
        "  the same probe with normal scheduling (what the tty layer's kernel worker gets): max {:.1} ms, stalls >= {:.2} ms: {}; {explained_normal} of the miss moments coincide with one",
        host_normal.hist.max() as f64 / 1e6,
        probe_period_ns as f64 / 1e6,
        host_normal.count_at_least(probe_period_ns),
    );
    if let Some(k) = &ktrace {
        k.report(&mut text);
        let _ = writeln!(
            text,
            "  of the {miss_events} miss moments: {silent_moments} with a CPU silent >= {:.2} ms (the host had it), {tty_moments} more with tty work waiting >= {:.2} ms, {} with neither (the stack's own, or a cause the trace does not show)",
            silent_ns as f64 / 1e6,
            slow_ns as f64 / 1e6,
            miss_events - silent_moments - tty_moments
        );
        for u in &unexplained {
            let _ = writeln!(text, "{u}");
        }
    }
    // The simulated board's own lateness: a tick late by half a period or more sends its line
    // together with the next one, which rig-io counts as superseded.
    let sim_key = (ProcessKind::Simplant as u8, "simplant.tick".to_string());
    let mut sim_late = None;
    if let (Some((h1, _)), Some((h0, _))) = (end.get(&sim_key), base.get(&sim_key)) {
        let mut h = h1.clone();
        if h.subtract(h0).is_ok() {
            let late = h.count_between(period_ns / 2, u64::MAX);
            let _ = writeln!(
                text,
                "simulated board: {} periods, {late} ticked >= {:.1} ms late (max {:.1} ms): each sends two lines at once",
                h.len(),
                period_ns as f64 / 2e6,
                h.max() as f64 / 1e6
            );
            sim_late = Some(late);
        }
    }
    let _ = writeln!(text, "CPU per process (% of one core):");
    let tck = clock_ticks_per_s();
    let mut json_cpu = serde_json::Map::new();
    for (k, t1) in &cpu1 {
        if let (Some(t0), Some(kind)) = (cpu0.get(k), ProcessKind::from_code(*k)) {
            let pct = (t1 - t0) as f64 / tck / wall_s * 100.0;
            let _ = writeln!(text, "  {:<11} {:>5.1} %", kind.name(), pct);
            json_cpu.insert(kind.name().to_string(), serde_json::json!(pct));
        }
    }
    // The floor: same hop count, same wake-up mechanism, no work.
    let floor_probe = crate::probe::Probe::start(true, probe_period_ns);
    floor_probe.record(true);
    let fl = floor(
        &instance,
        opts.rate_hz,
        opts.seconds.min(30.0),
        opts.warmup_s,
        deadline_ns,
    )?;
    let floor_host = floor_probe.finish();
    let floor = &fl.hist;
    hog_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for h in hogs {
        let _ = h.join();
    }
    let _ = writeln!(
        text,
        "floor: 4 bare iceoryx2 hops between minimal processes (notify + poll), same rate:"
    );
    row(&mut text, "floor.4hops", floor, fl.missed);
    let _ = writeln!(
        text,
        "  floor periods not completed within the deadline: {} of {} (host probe meanwhile: {} stalls >= {:.1} ms)",
        fl.missed,
        fl.periods,
        floor_host.count_at_least(period_ns / 2),
        period_ns as f64 / 2e6
    );
    if let Some(h) = &e2e {
        let r50 = h.value_at_quantile(0.5) as f64 / floor.value_at_quantile(0.5).max(1) as f64;
        let r99 = h.value_at_quantile(0.99) as f64 / floor.value_at_quantile(0.99).max(1) as f64;
        let _ = writeln!(
            text,
            "stack / floor: p50 {r50:.2}x, p99 {r99:.2}x (the stack's end-to-end also includes parsing, control and the serial write)"
        );
    }
    let json = serde_json::json!({
        "rate_hz": opts.rate_hz, "seconds": opts.seconds, "warmup_s": opts.warmup_s, "hog": opts.hog,
        "stages": json_stages, "cpu_percent": json_cpu, "floor_4hops": distribution_json(floor),
        "floor_periods": fl.periods, "floor_missed": fl.missed,
        "io_deadline_misses": misses, "frames": frames, "superseded": superseded,
        "answer_timeouts": timeouts, "late_actuations": late, "miss_moments": miss_events,
        "miss_moments_with_host_stall": explained,
        "miss_moments_with_normal_priority_stall": explained_normal, "simulator_ticks_late": sim_late,
        "host_probe": distribution_json(&host.hist),
        "host_stalls_ge_half_period": host.count_at_least(period_ns / 2),
        "host_stalls_ge_deadline": host.count_at_least(deadline_ns),
        "kernel_trace": ktrace.as_ref().map(|k| {
            let mut j = k.json();
            j["miss_moments_with_silent_cpu"] = serde_json::json!(silent_moments);
            j["miss_moments_with_slow_tty_work_only"] = serde_json::json!(tty_moments);
            j
        }),
    })
    .to_string();
    if let Some(path) = &opts.json {
        std::fs::write(path, &json).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(BenchReport { text, json })
}

/// Service names of the floor's hops.
fn hop(i: usize) -> String {
    format!("bench/hop{i}")
}

/// Three relay processes and this one: publish on hop0, they relay hop0→1→2→3, we receive
/// hop3; records publish→receive over the 4 hops.
/// The floor's result: the 4-hop latency, and how many measured periods did not complete their
/// 4 hops within `deadline_ns`.
struct Floor {
    hist: Histogram<u64>,
    periods: u64,
    missed: u64,
}

fn floor(
    instance: &Instance,
    rate_hz: f64,
    seconds: f64,
    warmup_s: f64,
    deadline_ns: u64,
) -> Result<Floor, String> {
    let bus = Bus::open(instance, "rig-bench-floor").map_err(|e| e.to_string())?;
    let out = bus
        .publisher_named::<Measurement>(&hop(0))
        .map_err(|e| e.to_string())?;
    let back = bus
        .subscriber_named::<Measurement>(&hop(3), 4)
        .map_err(|e| e.to_string())?;
    let exe = crate::up::bin_dir().join("rig");
    let mut relays = Vec::new();
    for i in 0..3 {
        relays.push(
            std::process::Command::new(&exe)
                .args([
                    "--instance",
                    instance.name(),
                    "bench-hop",
                    "--from",
                    &hop(i),
                    "--to",
                    &hop(i + 1),
                ])
                .spawn()
                .map_err(|e| format!("cannot start the floor relay: {e}"))?,
        );
    }
    // The sender/receiver runs at rig-io's priority, as the stack's end points do.
    let rt = RigFile::default_gymnast().realtime;
    rig_bus::rt::apply_quiet(&rig_bus::rt::RealtimeRequest::new(
        rt.priority_for(rig_model::config::ProcessName::Io),
        &[],
        false,
    ));
    let mut hist =
        Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).map_err(|e| e.to_string())?;
    let period_ns = (1e9 / rate_hz) as u64;
    let t_start = now_ns();
    let t_measure = t_start + (warmup_s.max(1.0) * 1e9) as u64;
    let t_stop = t_measure + (seconds * 1e9) as u64;
    let mut next = t_start;
    let mut seq = 0;
    let (mut periods, mut missed) = (0u64, 0u64);
    while now_ns() < t_stop {
        next += period_ns;
        rig_bus::clock::sleep_until_ns(next);
        seq += 1;
        let t0 = now_ns();
        let measured = t0 >= t_measure;
        let mut on_time = false;
        let _ = out.send(&Measurement {
            stamp: Stamp { seq, t_rx_ns: t0 },
            ..Default::default()
        });
        // Wait for this seq to come round (or the period to end).
        loop {
            let left = (next + period_ns).saturating_sub(now_ns());
            if left == 0 {
                break;
            }
            if rig_bus::poll::wait_readable(&[back.fd()], Duration::from_nanos(left)) != 0 {
                back.clear_events();
                if let Some(m) = back.latest() {
                    if m.stamp.seq == seq {
                        let d = now_ns() - m.stamp.t_rx_ns;
                        on_time = d <= deadline_ns;
                        if measured {
                            hist.saturating_record(d);
                        }
                        break;
                    }
                }
            }
        }
        if measured {
            periods += 1;
            missed += u64::from(!on_time);
        }
    }
    for mut r in relays {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(r.id() as i32, libc::SIGTERM) };
        let _ = r.wait();
    }
    Ok(Floor {
        hist,
        periods,
        missed,
    })
}

/// `rig bench-hop`: the floor's relay: receive on `from`, publish the same message on `to`.
pub fn relay(instance: &Instance, from: &str, to: &str) -> Result<(), String> {
    let shutdown = rig_bus::Shutdown::install();
    let bus = Bus::open(instance, "rig-bench-hop").map_err(|e| e.to_string())?;
    let rx = bus
        .subscriber_named::<Measurement>(from, 4)
        .map_err(|e| e.to_string())?;
    let tx = bus
        .publisher_named::<Measurement>(to)
        .map_err(|e| e.to_string())?;
    let rt = RigFile::default_gymnast().realtime;
    rig_bus::rt::apply(
        "rig-bench-hop",
        &rig_bus::rt::RealtimeRequest::new(
            rt.priority_for(rig_model::config::ProcessName::Estimator),
            &rt.cpu_affinity,
            rt.mlockall,
        ),
    );
    while !shutdown.requested() {
        if rig_bus::poll::wait_readable(&[rx.fd()], Duration::from_millis(100)) != 0 {
            rx.clear_events();
            if let Some(m) = rx.latest() {
                tx.send(&m).map_err(|e| e.to_string())?;
            }
        }
    }
    Ok(())
}
