//! `rig bench`: how fast is the loop and where does the time go, on this machine.
//!
//! Runs the whole stack against `rig-simplant` in real time, takes the latency histograms every
//! process publishes after a warm-up and again at the end, and reports the difference (so the
//! warm-up is excluded). In the same invocation it measures a floor: the same number of bare
//! iceoryx2 hops with the same wake-up mechanism (notify + poll on the listener fd) between
//! minimal relay processes (`rig bench-hop`, [`floor`]), so the report can say what the stack
//! adds over the transport. Figures only; no pass/fail — these machines are shared and noisy.
//!
//! Two floors. The transport floor is those bare hops. The machine floor is what the host probe
//! (a SCHED_FIFO timer wake-up, as cyclictest measures it) says one wake-up costs in the same
//! run, times the [`WAKEUPS`] of the chain after a frame is read: a stack can do no better on
//! this machine whatever its transport. Both the stack and the transport floor pay the CPU's
//! idle-state exits on every wake-up; the stack holds PM QoS (`[realtime] pm_qos`) against
//! them, the benchmark holds it for its whole run too, and `--ab-pm-qos` runs everything a
//! second time without it, so that its gain is a ratio from one invocation.
//!
//! `--ab-foxglove` runs the stack a second time with `rig-bridge` and a Foxglove client
//! subscribed to every topic it advertises ([`crate::foxglove_client`]), so that what a live
//! view costs the loop is a ratio from one invocation too: the bridge runs at normal
//! scheduling and reads the bus without waking anyone, so the loop should not see it.
//!
//! `--ab-standby` runs the stack a second time under hot standby (`rig up --standby`,
//! docs/STANDBY.md): two instances each of rig-io, the estimator, the controller and the
//! supervisor. Each instance's stages get a row of their own (`estimator.1`); the end-to-end
//! stage is the active rig-io's, and its p50 and p99 against the run without standby are the
//! cost of standby, as ratios from one invocation.
//!
//! [`run`] goes in three steps with the data handed from one to the next: `measure` (the
//! stack, the host probes, the optional kernel trace, then the floor; nothing interpreted),
//! `attribute` (per-stage differences, rig-io's counters over the window, and for each moment
//! with new deadline misses whether the host had a stall then), `render` (the text and the
//! JSON). The JSON goes to `--json` when given.

pub mod floor;

use crate::ktrace::TraceSummary;
use crate::probe::ProbeResult;
use floor::Floor;
use hdrhistogram::Histogram;
use rig_bus::latency::decode_snapshot;
use rig_bus::msg::{Heartbeat, IoStatus, LatencySnapshot, ProcessKind};
use rig_bus::topic::latency_service;
use rig_bus::{now_ns, Bus, Sub};
use rig_launch::stack::StackRun;
use rig_model::RigFile;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// `rig bench` on the command line.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Measuring window after the warm-up, s.
    #[arg(long, default_value_t = 20.0, value_parser = rig_bus::args::positive_seconds)]
    pub seconds: f64,
    /// Warm-up excluded from the figures, s.
    #[arg(long, default_value_t = 3.0, value_parser = rig_bus::args::seconds)]
    pub warmup: f64,
    /// Frame rate, Hz (250 = the board's default link; faster uses 921600 baud).
    #[arg(long, default_value_t = 250.0, value_parser = rig_bus::args::rate_hz)]
    pub rate: f64,
    /// Run a CPU hog on every core meanwhile.
    #[arg(long)]
    pub hog: bool,
    /// Write the full percentile distributions here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also record the kernel's scheduler, timer and tty events (tracefs, needs root) and
    /// say which deadline misses had a CPU taken away or the tty worker waiting.
    #[arg(long)]
    pub trace: bool,
    /// Run everything twice, with and without PM QoS (`/dev/cpu_dma_latency`), and report the
    /// ratio.
    #[arg(long)]
    pub ab_pm_qos: bool,
    /// Run the stack a second time with rig-bridge and a Foxglove client streaming every
    /// topic, and report the ratio against the run without.
    #[arg(long)]
    pub ab_foxglove: bool,
    /// Also run the stack under hot standby (two instances of rig-io, the estimator, the
    /// controller and the supervisor) and report what it costs the loop, as ratios.
    #[arg(long)]
    pub ab_standby: bool,
    #[arg(long, short)]
    pub verbose: bool,
}

impl BenchArgs {
    /// Runs the benchmark and prints the report (always exit 0: figures, no verdict).
    pub fn run(&self) -> Result<ExitCode, String> {
        let report = run(&BenchOptions {
            seconds: self.seconds,
            warmup_s: self.warmup,
            rate_hz: self.rate,
            hog: self.hog,
            json: self.json.clone(),
            trace: self.trace,
            ab_pm_qos: self.ab_pm_qos,
            ab_foxglove: self.ab_foxglove,
            ab_standby: self.ab_standby,
            verbose: self.verbose,
        })?;
        print!("{}", report.text);
        Ok(ExitCode::SUCCESS)
    }
}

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
    /// A second run without PM QoS, for the A/B ratio.
    pub ab_pm_qos: bool,
    /// A run with rig-bridge and a Foxglove client streaming every topic, for the A/B ratio.
    pub ab_foxglove: bool,
    /// A run under hot standby, for the A/B ratio.
    pub ab_standby: bool,
    pub verbose: bool,
}

/// Wake-ups in the chain after rig-io reads a frame: the estimator, the controller, the
/// supervisor, and rig-io again for the actuation (the transport floor's 4 hops).
pub const WAKEUPS: u64 = 4;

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

/// Latency snapshots by (process code, stage name, pid): the histogram and the deadline
/// misses. By pid, because both instances of a standby pair publish the same stages.
type StageSnapshots = BTreeMap<(u8, String, u32), (Histogram<u64>, u64)>;

struct Snapshots {
    subs: Vec<(ProcessKind, Sub<LatencySnapshot>)>,
    newest: StageSnapshots,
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
    /// Waits until every stage has a snapshot taken after `after_ns`, from `pairs` instances
    /// for the stages of the estimator, the controller and the supervisor (2 under standby;
    /// rig-io's stages come from the active one only).
    fn fresh(&mut self, after_ns: u64, timeout: Duration, pairs: usize) -> StageSnapshots {
        let end = now_ns() + timeout.as_nanos() as u64;
        let mut got: StageSnapshots = BTreeMap::new();
        while now_ns() < end {
            for (p, sub) in &self.subs {
                sub.drain(|s| {
                    if s.t_ns >= after_ns {
                        if let Ok(h) = decode_snapshot(s) {
                            got.insert(
                                (*p as u8, s.stage.as_str().to_string(), s.pid),
                                (h, s.deadline_misses),
                            );
                        }
                    }
                });
            }
            let have = |p: ProcessKind, st: &str| {
                got.keys()
                    .filter(|(k, s, _)| *k == p as u8 && s == st)
                    .count()
            };
            if STAGES
                .iter()
                .all(|(p, st, _)| have(*p, st) >= if *p == ProcessKind::Io { 1 } else { pairs })
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.newest.extend(got.clone());
        got
    }
}

/// What a process used so far: CPU time and the times it went to sleep (its wake-ups).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct CpuUse {
    /// CPU time, ns.
    ns: u64,
    /// Voluntary context switches (each one a sleep, so a wake-up after it).
    wakeups: u64,
}

/// Per thread from `/proc/<pid>/task/*/schedstat` (the scheduler's own account, in ns; the
/// tick-based utime + stime of `/proc/<pid>/stat` has 10 ms steps, coarse for 1-2 % over 20 s)
/// and `voluntary_ctxt_switches`, summed over the threads alive at the end (the stack's
/// threads live as long as their process). Falls back to the ticks without schedstat.
fn cpu_use(pid: u32) -> Option<CpuUse> {
    let mut u = CpuUse::default();
    let mut threads = 0;
    for t in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let dir = t.path();
        let Some(ns) = std::fs::read_to_string(dir.join("schedstat"))
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        else {
            continue;
        };
        u.ns += ns;
        threads += 1;
        if let Ok(st) = std::fs::read_to_string(dir.join("status")) {
            u.wakeups += st
                .lines()
                .find_map(|l| l.strip_prefix("voluntary_ctxt_switches:"))
                .and_then(|v| v.trim().parse::<u64>().ok())
                .unwrap_or(0);
        }
    }
    if threads == 0 {
        u.ns = (cpu_ticks(pid)? as f64 / clock_ticks_per_s() * 1e9) as u64;
    }
    Some(u)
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

/// Runs the stack benchmark and then the floor, returns the report (and writes its JSON to
/// `opts.json` when given).
pub fn run(opts: &BenchOptions) -> Result<BenchReport, String> {
    let measured = measure(opts, true, false, false)?;
    let attribution = attribute(&measured);
    // The A/B runs asked for: (PM QoS held, live view, standby) each.
    let second = |asked: bool, pm_qos: bool, live: bool, standby: bool| {
        asked
            .then(|| {
                measure(opts, pm_qos, live, standby).map(|m| {
                    let a = attribute(&m);
                    (m, a)
                })
            })
            .transpose()
    };
    let without = second(opts.ab_pm_qos, false, false, false)?;
    let live = second(opts.ab_foxglove, true, true, false)?;
    let standby = second(opts.ab_standby, true, false, true)?;
    let report = render(
        opts,
        &measured,
        &attribution,
        without.as_ref(),
        live.as_ref(),
        standby.as_ref(),
    );
    if let Some(path) = &opts.json {
        std::fs::write(path, &report.json).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(report)
}

/// The time scales of one run, all ns, from the benchmark's rig file.
struct Timing {
    /// The board's stream period.
    period_ns: u64,
    /// rig-io's per-frame actuation deadline.
    deadline_ns: u64,
    /// The host probes' wake-up period; also the smallest stall that explains a miss.
    probe_period_ns: u64,
    /// A missed frame arrived up to this long before rig-io counted it.
    slack_ns: u64,
    /// How far before a status its new misses may lie (and the kernel trace starts).
    lookback_ns: u64,
    /// A CPU without any kernel-trace event this long was not running.
    silent_ns: u64,
    /// tty work waiting this long is slow.
    slow_ns: u64,
}

impl Timing {
    fn of(rig: &RigFile) -> Timing {
        let deadline_ns = u64::from(rig.timing.actuation_deadline_us) * 1000;
        let period_ns = u64::from(rig.link.stream_period_us) * 1000;
        // The probes wake four times a frame period (1 ms at 250 Hz, as cyclictest; 250 µs at
        // 1 kHz), so that a stall big enough to cost a 0.6 ms deadline shows; the same size is
        // the threshold for "a stall coincides with a miss".
        let probe_period_ns = (period_ns / 4).clamp(250_000, crate::probe::PERIOD_NS);
        // A missed frame arrived up to a deadline and two periods before rig-io counted it; its
        // count is published at most MISS_STATUS_GAP_NS after the previous status.
        let slack_ns = deadline_ns + 2 * period_ns;
        Timing {
            period_ns,
            deadline_ns,
            probe_period_ns,
            slack_ns,
            lookback_ns: rig_bus::msg::MISS_STATUS_GAP_NS + slack_ns,
            silent_ns: crate::ktrace::silent_ns(probe_period_ns),
            slow_ns: (deadline_ns / 2).min(1_000_000),
        }
    }
}

/// What one run measured, nothing interpreted yet.
struct Measured {
    timing: Timing,
    /// Latency snapshots after the warm-up and at the end of the window.
    base: StageSnapshots,
    end: StageSnapshots,
    /// rig-io's status at the start of the window, then every one published in it.
    io0: Option<IoStatus>,
    statuses: Vec<IoStatus>,
    /// Start of the window, ns (bus clock), and its length, s.
    wall0: u64,
    wall_s: f64,
    /// CPU use per process instance (by code and replica) at the start and the end of the
    /// window.
    cpu0: BTreeMap<(u8, u8), CpuUse>,
    cpu1: BTreeMap<(u8, u8), CpuUse>,
    /// Which instance each pid is (0, or 1 for the second of a standby pair).
    replicas: BTreeMap<u32, u8>,
    /// The host probes during the window: SCHED_FIFO 99, and normal scheduling.
    host: ProbeResult,
    host_normal: ProbeResult,
    ktrace: Option<TraceSummary>,
    floor: Floor,
    /// The real-time probe during the floor.
    floor_host: ProbeResult,
    /// The PM QoS bound held over the run, µs; None when not asked for, or refused (`Err`).
    pm_qos: Option<Result<u32, String>>,
    /// With rig-bridge and a Foxglove client (`--ab-foxglove`): what the client received.
    live: Option<crate::foxglove_client::Streamed>,
}

/// The stack in a private instance for the warm-up and the window, with the probes (and the
/// kernel trace) recording during the window; then the floor, in the same instance.
fn measure(
    opts: &BenchOptions,
    pm_qos: bool,
    live: bool,
    standby: bool,
) -> Result<Measured, String> {
    let mut rig = bench_rig(opts.rate_hz)?;
    rig.realtime.pm_qos &= pm_qos;
    rig.standby.enabled = standby;
    let pairs = if standby { 2 } else { 1 };
    // Held by the benchmark too, so that the probes and the floor run under the same bound as
    // the stack (which holds its own while it runs).
    let held = rig
        .realtime
        .pm_qos_bound_us()
        .map(|b| rig_bus::pm_qos::PmQos::hold(b).map_err(|e| rig_bus::pm_qos::refusal(&e)));
    let pm_qos = held.as_ref().map(|h| match h {
        Ok(q) => Ok(q.bound_us),
        Err(e) => Err(e.clone()),
    });
    // A benchmark's log (~20 MB a minute) is not kept.
    let (_private, instance, bus) = crate::private_instance(
        &format!("bench{}", std::process::id()),
        true,
        &mut rig,
        None,
        "rig-bench",
    )?;
    let mut snaps = Snapshots::new(&bus)?;
    let heartbeats = bus
        .subscriber::<Heartbeat>(128)
        .map_err(|e| e.to_string())?;
    let io_status = bus.subscriber::<IoStatus>(64).map_err(|e| e.to_string())?;
    let timing = Timing::of(&rig);
    let probe = crate::probe::Probe::start(true, timing.probe_period_ns);
    let probe_normal = crate::probe::Probe::start(false, timing.probe_period_ns);
    let hog_stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let hogs = if opts.hog {
        start_hog(hog_stop.clone())
    } else {
        vec![]
    };
    let (processes, extra, port) = if live {
        let (port, args) = crate::foxglove_client::bridge_args()?;
        let mut p = ProcessKind::STACK.to_vec();
        p.push(ProcessKind::Bridge);
        (p, vec![(ProcessKind::Bridge, args)], Some(port))
    } else {
        (vec![], vec![], None)
    };
    let stack = StackRun::start(instance.clone(), &rig, &processes, extra, opts.verbose)?;
    let client = port
        .map(|p| crate::foxglove_client::StreamingClient::start(p, Duration::from_secs(20)))
        .transpose()?;
    // Warm-up, then the baseline snapshots.
    std::thread::sleep(Duration::from_secs_f64(opts.warmup_s.max(1.0)));
    let t_base = now_ns();
    let base = snaps.fresh(t_base, Duration::from_secs(5), pairs);
    let mut pids: BTreeMap<(u8, u8), u32> = BTreeMap::new();
    heartbeats.drain(|h| {
        pids.insert((h.process, h.replica), h.pid);
    });
    let replicas: BTreeMap<u32, u8> = pids.iter().map(|((_, r), p)| (*p, *r)).collect();
    let cpu0: BTreeMap<(u8, u8), CpuUse> = pids
        .iter()
        .filter_map(|(k, p)| cpu_use(*p).map(|t| (*k, t)))
        .collect();
    // Setting up the trace's buffers takes a while: before the baseline status, so that no
    // status falls between the baseline and the recording.
    let ktrace = if opts.trace {
        match crate::ktrace::KernelTrace::start(opts.seconds, opts.rate_hz) {
            Ok(t) => {
                // The first miss moment's window reaches back before the baseline status:
                // record that long before it.
                std::thread::sleep(Duration::from_nanos(timing.lookback_ns));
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
    let cpu1: BTreeMap<(u8, u8), CpuUse> = pids
        .iter()
        .filter_map(|(k, p)| cpu_use(*p).map(|t| (*k, t)))
        .collect();
    let end = snaps.fresh(t_end, Duration::from_secs(5), pairs);
    let live = client.map(|c| c.stop());
    stack.stop();
    let trace_from = wall0.saturating_sub(timing.lookback_ns);
    let ktrace =
        ktrace.and_then(
            |t| match t.finish(trace_from, t_end, timing.silent_ns, timing.slow_ns) {
                Ok(s) => Some(s),
                Err(e) => {
                    eprintln!("rig bench: --trace: reading the trace failed: {e}");
                    None
                }
            },
        );
    let host = probe.finish();
    let host_normal = probe_normal.finish();
    // The floor: same hop count, same wake-up mechanism, no work.
    let floor_probe = crate::probe::Probe::start(true, timing.probe_period_ns);
    floor_probe.record(true);
    let floor = floor::floor(
        &instance,
        opts.rate_hz,
        opts.seconds.min(30.0),
        opts.warmup_s,
        timing.deadline_ns,
    )?;
    let floor_host = floor_probe.finish();
    hog_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for h in hogs {
        let _ = h.join();
    }
    Ok(Measured {
        timing,
        base,
        end,
        io0,
        statuses,
        wall0,
        wall_s,
        cpu0,
        cpu1,
        replicas,
        host,
        host_normal,
        ktrace,
        floor,
        floor_host,
        pm_qos,
        live,
    })
}

/// One stage over the window: its name and label, and its distribution and deadline misses
/// (None when a snapshot is missing).
struct Stage {
    /// The stage, with the instance for the second of a standby pair (`estimator.1`).
    name: String,
    label: &'static str,
    figures: Option<(Histogram<u64>, u64)>,
}

/// rig-io's counters over the window.
struct IoCounts {
    misses: u64,
    frames: u64,
    superseded: u64,
    timeouts: u64,
    late: u64,
}

/// A miss moment that neither a silent CPU nor slow tty work explains (kernel trace only).
struct Unexplained {
    /// Since the start of the window, s.
    at_s: f64,
    new_misses: u64,
    /// What the trace shows in the moment's window.
    window: String,
}

/// The moments (rig-io statuses) with new deadline misses, and what coincides with each.
#[derive(Default)]
struct MissMoments {
    total: u64,
    /// With a stall of the real-time probe, and of the normal-priority one.
    host_stall: u64,
    normal_stall: u64,
    /// Kernel trace: with a silent CPU, else with slow tty work; the first ten with neither.
    silent: u64,
    tty: u64,
    unexplained: Vec<Unexplained>,
}

/// The simulated board's ticks over the window: count, how many half a period or more late,
/// the latest, ns.
struct SimTicks {
    ticks: u64,
    late: u64,
    max_ns: u64,
}

/// What the measurements mean.
struct Attribution {
    stages: Vec<Stage>,
    io: IoCounts,
    moments: MissMoments,
    sim: Option<SimTicks>,
    /// Per process: CPU use and wake-ups.
    cpu: Vec<ProcessCpu>,
}

/// One process's CPU use over the window.
struct ProcessCpu {
    kind: ProcessKind,
    /// 0, or 1 for the second of a standby pair.
    replica: u8,
    /// % of one core.
    percent: f64,
    /// Voluntary context switches per second.
    wakeups_per_s: f64,
}

impl Attribution {
    /// The end-to-end stage (`io.loop`), when it has figures.
    fn e2e(&self) -> Option<&Histogram<u64>> {
        self.stages
            .iter()
            .find(|s| s.name == "io.loop")
            .and_then(|s| s.figures.as_ref().map(|(h, _)| h))
    }
}

/// `end` less `base` for one stage (`end` alone when the histograms cannot be subtracted).
fn stage_delta(m: &Measured, key: &(u8, String, u32)) -> Option<(Histogram<u64>, u64)> {
    let ((h1, m1), (h0, m0)) = (m.end.get(key)?, m.base.get(key)?);
    let mut h = h1.clone();
    if h.subtract(h0).is_err() {
        h = h1.clone();
    }
    Some((h, m1.saturating_sub(*m0)))
}

fn attribute(m: &Measured) -> Attribution {
    let t = &m.timing;
    // One row per instance that reported the stage (instance 0 first); a stage nobody
    // reported keeps its row, without figures.
    let mut stages = Vec::new();
    for (p, name, label) in STAGES {
        let mut keys: Vec<(u8, &(u8, String, u32))> = m
            .end
            .keys()
            .filter(|(k, s, _)| *k == p as u8 && s == name)
            .map(|k| (m.replicas.get(&k.2).copied().unwrap_or(0), k))
            .collect();
        keys.sort();
        if keys.is_empty() {
            stages.push(Stage {
                name: name.to_string(),
                label,
                figures: None,
            });
        }
        for (replica, key) in keys {
            stages.push(Stage {
                name: if replica == 0 {
                    name.to_string()
                } else {
                    format!("{name}.{replica}")
                },
                label,
                figures: stage_delta(m, key),
            });
        }
    }
    let io1 = m.statuses.last().copied().filter(|_| m.statuses.len() > 1);
    let delta = |f: fn(&IoStatus) -> u64| match (m.io0, io1) {
        (Some(a), Some(b)) => f(&b).saturating_sub(f(&a)),
        _ => 0,
    };
    let io = IoCounts {
        misses: delta(|s| s.deadline_misses),
        frames: delta(|s| s.frames),
        superseded: delta(|s| s.superseded),
        timeouts: delta(|s| s.answer_timeouts),
        late: delta(|s| s.late_actuations),
    };
    // Each status that brought new misses: was there a host stall in the time the missed
    // frame(s) could have been handled?
    let mut moments = MissMoments::default();
    for w in m.statuses.windows(2) {
        if w[1].deadline_misses > w[0].deadline_misses {
            moments.total += 1;
            // A miss is published at once unless the previous status went out less than
            // MISS_STATUS_GAP_NS before; then it may have happened any time since that one.
            let gap_limited = w[1].t_ns.saturating_sub(w[0].t_ns)
                <= rig_bus::msg::MISS_STATUS_GAP_NS + t.period_ns;
            let t0 = if gap_limited { w[0].t_ns } else { w[1].t_ns }.saturating_sub(t.slack_ns);
            // A stall that delays a frame past its deadline shows in the probe as at least
            // the stall minus the probe's sleep, so its period is the threshold.
            if m.host.stalls_within(t0, w[1].t_ns, t.probe_period_ns) > 0 {
                moments.host_stall += 1;
            }
            if m.host_normal
                .stalls_within(t0, w[1].t_ns, t.probe_period_ns)
                > 0
            {
                moments.normal_stall += 1;
            }
            if let Some(k) = &m.ktrace {
                if k.silent_within(t0, w[1].t_ns, t.silent_ns) {
                    moments.silent += 1;
                } else if k.slow_work_within(t0, w[1].t_ns) {
                    moments.tty += 1;
                } else if moments.unexplained.len() < 10 {
                    moments.unexplained.push(Unexplained {
                        at_s: w[1].t_ns.saturating_sub(m.wall0) as f64 / 1e9,
                        new_misses: w[1].deadline_misses - w[0].deadline_misses,
                        window: k.describe_window(t0, w[1].t_ns),
                    });
                }
            }
        }
    }
    // The simulated board's own lateness: a tick late by half a period or more sends its line
    // together with the next one, which rig-io counts as superseded.
    let sim_key = m
        .end
        .keys()
        .find(|(k, s, _)| *k == ProcessKind::Simplant as u8 && s == "simplant.tick");
    let sim = match (
        sim_key.and_then(|k| m.end.get(k)),
        sim_key.and_then(|k| m.base.get(k)),
    ) {
        (Some((h1, _)), Some((h0, _))) => {
            let mut h = h1.clone();
            h.subtract(h0).ok().map(|_| SimTicks {
                ticks: h.len(),
                late: h.count_between(t.period_ns / 2, u64::MAX),
                max_ns: h.max(),
            })
        }
        _ => None,
    };
    let cpu = m
        .cpu1
        .iter()
        .filter_map(
            |(k, u1)| match (m.cpu0.get(k), ProcessKind::from_code(k.0)) {
                (Some(u0), Some(kind)) => Some(ProcessCpu {
                    kind,
                    replica: k.1,
                    percent: u1.ns.saturating_sub(u0.ns) as f64 / 1e9 / m.wall_s * 100.0,
                    wakeups_per_s: u1.wakeups.saturating_sub(u0.wakeups) as f64 / m.wall_s,
                }),
                _ => None,
            },
        )
        .collect();
    Attribution {
        stages,
        io,
        moments,
        sim,
        cpu,
    }
}

/// The machine floor of one run: [`WAKEUPS`] × the real-time host probe's wake-up, ns, at p50
/// and p99.
fn machine_floor(m: &Measured) -> (u64, u64) {
    let h = &m.host.hist;
    (
        WAKEUPS * h.value_at_quantile(0.5),
        WAKEUPS * h.value_at_quantile(0.99),
    )
}

/// `a / b` for latencies (0 when `b` is).
fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// One line on PM QoS in the run.
fn pm_qos_line(m: &Measured) -> String {
    match &m.pm_qos {
        Some(Ok(b)) => format!("held at {b} µs ({})", rig_bus::pm_qos::DEVICE),
        Some(Err(e)) => format!("refused: {e}"),
        None => "not held".to_string(),
    }
}

/// The machine floor, the stack over it and PM QoS, as JSON.
fn floor_json(m: &Measured, a: &Attribution) -> serde_json::Value {
    let (f50, f99) = machine_floor(m);
    let (s50, s99) = a.e2e().map_or((0, 0), |h| {
        (h.value_at_quantile(0.5), h.value_at_quantile(0.99))
    });
    serde_json::json!({
        "machine_floor": {
            "wakeups": WAKEUPS,
            "probe_p50_us": us(m.host.hist.value_at_quantile(0.5)),
            "probe_p99_us": us(m.host.hist.value_at_quantile(0.99)),
            "p50_us": us(f50), "p99_us": us(f99),
        },
        "stack_over_machine_floor": { "p50": ratio(s50, f50), "p99": ratio(s99, f99) },
        "pm_qos": {
            "idle_states": rig_bus::pm_qos::idle_states(),
            "held": matches!(m.pm_qos, Some(Ok(_))),
            "bound_us": m.pm_qos.as_ref().and_then(|r| r.as_ref().ok()),
            "refused": m.pm_qos.as_ref().and_then(|r| r.as_ref().err()),
        },
    })
}

/// Each stage's distribution, label and deadline misses, by name (stages without a snapshot
/// left out).
fn stages_json(a: &Attribution) -> serde_json::Map<String, serde_json::Value> {
    let mut out = serde_json::Map::new();
    for s in &a.stages {
        if let Some((h, misses)) = &s.figures {
            let mut j = distribution_json(h);
            j["label"] = serde_json::json!(s.label);
            j["deadline_misses"] = serde_json::json!(misses);
            out.insert(s.name.clone(), j);
        }
    }
    out
}

/// io.loop p50 and p99 of run A, then of run B, ns (0 without a snapshot): an A/B's figures.
fn loop_p50_p99(a: &Attribution, b: &Attribution) -> (u64, u64, u64, u64) {
    let q = |x: &Attribution, p: f64| x.e2e().map_or(0, |h| h.value_at_quantile(p));
    (q(a, 0.5), q(a, 0.99), q(b, 0.5), q(b, 0.99))
}

/// The report's text and JSON; `without` is the run without PM QoS (`--ab-pm-qos`).
fn render(
    opts: &BenchOptions,
    m: &Measured,
    a: &Attribution,
    without: Option<&(Measured, Attribution)>,
    live: Option<&(Measured, Attribution)>,
    standby: Option<&(Measured, Attribution)>,
) -> BenchReport {
    let t = &m.timing;
    let (host, host_normal) = (&m.host, &m.host_normal);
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
    for s in &a.stages {
        match &s.figures {
            Some((h, misses)) => row(&mut text, &s.name, h, *misses),
            None => {
                let _ = writeln!(text, "{:<16} (no snapshot)", s.name);
            }
        }
    }
    let json_stages = stages_json(a);
    if let Some(h) = a.e2e() {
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
    let io = &a.io;
    let _ = writeln!(
        text,
        "deadline misses (rig-io: frames without an actuation by the {:.1} ms deadline): {} of {} \
         = {} superseded (two frames in one read) + {} timed out; {} answers came late",
        t.deadline_ns as f64 / 1e6,
        io.misses,
        io.frames,
        io.superseded,
        io.timeouts,
        io.late
    );
    let _ = writeln!(
        text,
        "host probe ({} CPUs, {}, every {:.0} µs): wake-up p50 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; stalls >= {:.1} ms: {}, >= 1 ms: {}, >= {:.1} ms: {}",
        host.cpus,
        if host.realtime { "SCHED_FIFO 99, pinned" } else { "normal scheduling: refused SCHED_FIFO" },
        t.probe_period_ns as f64 / 1e3,
        us(host.hist.value_at_quantile(0.5)),
        us(host.hist.value_at_quantile(0.999)),
        us(host.hist.max()),
        t.period_ns as f64 / 2e6,
        host.count_at_least(t.period_ns / 2),
        host.count_at_least(1_000_000),
        t.deadline_ns as f64 / 1e6,
        host.count_at_least(t.deadline_ns),
    );
    let mo = &a.moments;
    let _ = writeln!(
        text,
        "  {} moments with new misses; {} of them coincide with a probe stall >= {:.2} ms (the host's, not the stack's)",
        mo.total,
        mo.host_stall,
        t.probe_period_ns as f64 / 1e6
    );
    let _ = writeln!(
        text,
        "  the same probe with normal scheduling (what the tty layer's kernel worker gets): max {:.1} ms, stalls >= {:.2} ms: {}; {} of the miss moments coincide with one",
        host_normal.hist.max() as f64 / 1e6,
        t.probe_period_ns as f64 / 1e6,
        host_normal.count_at_least(t.probe_period_ns),
        mo.normal_stall,
    );
    if let Some(k) = &m.ktrace {
        k.report(&mut text);
        let _ = writeln!(
            text,
            "  of the {} miss moments: {} with a CPU silent >= {:.2} ms (the host had it), {} more with tty work waiting >= {:.2} ms, {} with neither (the stack's own, or a cause the trace does not show)",
            mo.total,
            mo.silent,
            t.silent_ns as f64 / 1e6,
            mo.tty,
            t.slow_ns as f64 / 1e6,
            mo.total - mo.silent - mo.tty
        );
        for u in &mo.unexplained {
            let _ = writeln!(
                text,
                "    +{:.3} s, {} new: {}",
                u.at_s, u.new_misses, u.window
            );
        }
    }
    if let Some(s) = &a.sim {
        let _ = writeln!(
            text,
            "simulated board: {} periods, {} ticked >= {:.1} ms late (max {:.1} ms): each sends two lines at once",
            s.ticks,
            s.late,
            t.period_ns as f64 / 2e6,
            s.max_ns as f64 / 1e6
        );
    }
    let _ = writeln!(
        text,
        "CPU per process (% of one core; wake-ups: voluntary context switches):"
    );
    let mut json_cpu = serde_json::Map::new();
    let mut json_wakeups = serde_json::Map::new();
    for c in &a.cpu {
        let name = if c.replica == 0 {
            c.kind.name().to_string()
        } else {
            format!("{}.{}", c.kind.name(), c.replica)
        };
        let _ = writeln!(
            text,
            "  {:<13} {:>5.2} %  {:>6.0} wake-ups/s = {:>4.1} per frame",
            name,
            c.percent,
            c.wakeups_per_s,
            c.wakeups_per_s / opts.rate_hz
        );
        json_cpu.insert(name.clone(), serde_json::json!(c.percent));
        json_wakeups.insert(name, serde_json::json!(c.wakeups_per_s));
    }
    let fl = &m.floor;
    let floor = &fl.hist;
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
        m.floor_host.count_at_least(t.period_ns / 2),
        t.period_ns as f64 / 2e6
    );
    if let Some(h) = a.e2e() {
        let r50 = h.value_at_quantile(0.5) as f64 / floor.value_at_quantile(0.5).max(1) as f64;
        let r99 = h.value_at_quantile(0.99) as f64 / floor.value_at_quantile(0.99).max(1) as f64;
        let _ = writeln!(
            text,
            "stack / floor: p50 {r50:.2}x, p99 {r99:.2}x (the stack's end-to-end also includes parsing, control and the serial write)"
        );
    }
    let (f50, f99) = machine_floor(m);
    let _ = writeln!(
        text,
        "machine floor: {WAKEUPS} wake-ups x the host probe's: p50 {:.1} µs, p99 {:.1} µs; PM QoS {} ({})",
        us(f50),
        us(f99),
        pm_qos_line(m),
        rig_bus::pm_qos::idle_states(),
    );
    if let Some(h) = a.e2e() {
        let _ = writeln!(
            text,
            "stack / machine floor: p50 {:.2}x, p99 {:.2}x",
            ratio(h.value_at_quantile(0.5), f50),
            ratio(h.value_at_quantile(0.99), f99),
        );
    }
    let ab = without.map(|(mb, ab)| {
        let (a50, a99, b50, b99) = loop_p50_p99(a, ab);
        let probe = |x: &Measured| x.host.hist.value_at_quantile(0.5);
        let _ = writeln!(
            text,
            "PM QoS A/B: io.loop p50 {:.1} µs with, {:.1} µs without = {:.2}x; p99 {:.1} / {:.1} µs = {:.2}x; host probe p50 {:.1} / {:.1} µs; deadline misses {} / {}",
            us(a50),
            us(b50),
            ratio(b50, a50),
            us(a99),
            us(b99),
            ratio(b99, a99),
            us(probe(m)),
            us(probe(mb)),
            a.io.misses,
            ab.io.misses,
        );
        let mut j = floor_json(mb, ab);
        j["io_loop"] = ab.e2e().map_or(serde_json::Value::Null, distribution_json);
        j["host_probe"] = distribution_json(&mb.host.hist);
        j["floor_4hops"] = distribution_json(&mb.floor.hist);
        j["io_deadline_misses"] = serde_json::json!(ab.io.misses);
        serde_json::json!({
            "without": j,
            "gain_p50": ratio(b50, a50),
            "gain_p99": ratio(b99, a99),
        })
    });
    let fox = live.map(|(ml, al)| {
        let (a50, a99, b50, b99) = loop_p50_p99(a, al);
        let got = ml.live.clone().unwrap_or_default();
        let bridge_cpu = al
            .cpu
            .iter()
            .find(|c| c.kind == ProcessKind::Bridge)
            .map(|c| c.percent);
        let _ = writeln!(
            text,
            "Foxglove A/B: io.loop p50 {:.1} µs without a client, {:.1} µs with one streaming every topic = {:.2}x; p99 {:.1} / {:.1} µs = {:.2}x; deadline misses {} / {}; the client got {} messages ({:.1} MB) on {} channels{}; rig-bridge {}",
            us(a50),
            us(b50),
            ratio(b50, a50),
            us(a99),
            us(b99),
            ratio(b99, a99),
            a.io.misses,
            al.io.misses,
            got.messages,
            got.bytes as f64 / 1e6,
            got.channels,
            got.error.as_deref().map_or(String::new(), |e| format!(" (stopped early: {e})")),
            bridge_cpu.map_or("CPU not measured".into(), |c| format!("{c:.1} % of a core")),
        );
        let stages = stages_json(al);
        serde_json::json!({
            "with_client": {
                "stages": stages,
                "io_deadline_misses": al.io.misses,
                "host_probe": distribution_json(&ml.host.hist),
                "bridge_cpu_percent": bridge_cpu,
                "client_channels": got.channels,
                "client_messages": got.messages,
                "client_bytes": got.bytes,
                "client_error": got.error,
            },
            "ratio_p50": ratio(b50, a50),
            "ratio_p99": ratio(b99, a99),
        })
    });
    let sby = standby.map(|(ms, asb)| {
        let (a50, a99, b50, b99) = loop_p50_p99(a, asb);
        // A run without io.loop figures (its rig-io restarted, e.g. after a host stall long
        // enough for `rig up` to kill the simulator as hung) has no ratio: not 0.
        let gain = |b: u64, a: u64| (a > 0 && b > 0).then(|| ratio(b, a));
        let gain_text =
            |b: u64, a: u64| gain(b, a).map_or("n/a (no io.loop figures)".into(), |g| format!("{g:.2}x"));
        let _ = writeln!(
            text,
            "standby A/B: io.loop p50 {:.1} µs without, {:.1} µs with standby = {}; p99 {:.1} / {:.1} µs = {}; deadline misses {} / {}; host probe p50 {:.1} / {:.1} µs",
            us(a50),
            us(b50),
            gain_text(b50, a50),
            us(a99),
            us(b99),
            gain_text(b99, a99),
            a.io.misses,
            asb.io.misses,
            us(m.host.hist.value_at_quantile(0.5)),
            us(ms.host.hist.value_at_quantile(0.5)),
        );
        let _ = writeln!(text, "  with standby, per instance:");
        for s in &asb.stages {
            if let Some((h, misses)) = &s.figures {
                row(&mut text, &format!("  {}", s.name), h, *misses);
            }
        }
        let cpu: serde_json::Map<String, serde_json::Value> = asb
            .cpu
            .iter()
            .map(|c| {
                let name = if c.replica == 0 {
                    c.kind.name().to_string()
                } else {
                    format!("{}.{}", c.kind.name(), c.replica)
                };
                (name, serde_json::json!(c.percent))
            })
            .collect();
        serde_json::json!({
            "with_standby": {
                "stages": stages_json(asb),
                "cpu_percent": cpu,
                "io_deadline_misses": asb.io.misses,
                "host_probe": distribution_json(&ms.host.hist),
            },
            "ratio_p50": gain(b50, a50),
            "ratio_p99": gain(b99, a99),
        })
    });
    let mut json = serde_json::json!({
        "rate_hz": opts.rate_hz, "seconds": opts.seconds, "warmup_s": opts.warmup_s, "hog": opts.hog,
        "stages": json_stages, "cpu_percent": json_cpu, "wakeups_per_s": json_wakeups, "floor_4hops": distribution_json(floor),
        "floor_periods": fl.periods, "floor_missed": fl.missed,
        "io_deadline_misses": io.misses, "frames": io.frames, "superseded": io.superseded,
        "answer_timeouts": io.timeouts, "late_actuations": io.late, "miss_moments": mo.total,
        "miss_moments_with_host_stall": mo.host_stall,
        "miss_moments_with_normal_priority_stall": mo.normal_stall,
        "simulator_ticks_late": a.sim.as_ref().map(|s| s.late),
        "host_probe": distribution_json(&host.hist),
        "host_stalls_ge_half_period": host.count_at_least(t.period_ns / 2),
        "host_stalls_ge_deadline": host.count_at_least(t.deadline_ns),
        "kernel_trace": m.ktrace.as_ref().map(|k| {
            let mut j = k.json();
            j["miss_moments_with_silent_cpu"] = serde_json::json!(mo.silent);
            j["miss_moments_with_slow_tty_work_only"] = serde_json::json!(mo.tty);
            j
        }),
    });
    if let (Some(o), serde_json::Value::Object(f)) = (json.as_object_mut(), floor_json(m, a)) {
        o.extend(f);
        o.insert("ab_pm_qos".into(), ab.unwrap_or(serde_json::Value::Null));
        o.insert("ab_foxglove".into(), fox.unwrap_or(serde_json::Value::Null));
        o.insert("ab_standby".into(), sby.unwrap_or(serde_json::Value::Null));
    }
    let json = json.to_string();
    BenchReport { text, json }
}
