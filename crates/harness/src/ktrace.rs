//! The kernel's own account of a `rig bench` window (`--trace`): a private tracefs instance
//! records scheduler, timer-interrupt and workqueue events, and the summary answers two
//! questions the probes can only approximate:
//!
//! - **Was the CPU there at all?** While the bench's probe sleeps to 1 ms deadlines on every
//!   CPU, each CPU takes a timer interrupt at least every probe period (1 ms at 250 Hz). A
//!   stretch of 1.5 periods or more in which a CPU logged no event at all — not even that interrupt — is time the vCPU was
//!   not running (the hypervisor had it) or ran with interrupts off. Nothing in the stack can
//!   meet a deadline through that.
//! - **How long did the tty layer hold the bytes?** A pty (and a USB serial adapter) hands
//!   received bytes to the reader through `flush_to_ldisc`, run by a normally scheduled kernel
//!   worker. Its queue → start delay is the part of a frame's transit no process of ours sees;
//!   for the slow ones the summary says what the CPU ran instead.
//!
//! Needs root (tracefs); where it is refused, `rig bench` says so and reports without it.
//! Timestamps use the `mono` trace clock, the same CLOCK_MONOTONIC as `rig_bus::now_ns`.

use hdrhistogram::Histogram;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::BufRead;
use std::path::{Path, PathBuf};

/// A CPU silent for 1.5 probe periods logged not even the probe's timer interrupt.
pub fn silent_ns(probe_period_ns: u64) -> u64 {
    probe_period_ns * 3 / 2
}

const EVENTS: [&str; 5] = [
    "sched/sched_switch",
    "sched/sched_wakeup",
    "irq_vectors/local_timer_entry",
    "workqueue/workqueue_queue_work",
    "workqueue/workqueue_execute_start",
];

/// A running trace; dropping it removes the tracefs instance.
pub struct KernelTrace {
    dir: PathBuf,
}

/// Where tracefs is, mounting it if it is not (as `perf` and `trace-cmd` do).
fn tracefs() -> Result<PathBuf, String> {
    for p in ["/sys/kernel/tracing", "/sys/kernel/debug/tracing"] {
        if Path::new(p).join("instances").is_dir() {
            return Ok(PathBuf::from(p));
        }
    }
    let target = c"/sys/kernel/tracing";
    // SAFETY: constant NUL-terminated strings; mount(2) reads them only.
    let rc = unsafe {
        libc::mount(
            c"nodev".as_ptr(),
            target.as_ptr(),
            c"tracefs".as_ptr(),
            0,
            std::ptr::null(),
        )
    };
    if rc == 0 && Path::new("/sys/kernel/tracing/instances").is_dir() {
        Ok(PathBuf::from("/sys/kernel/tracing"))
    } else {
        Err(format!(
            "tracefs is not mounted and mounting it at /sys/kernel/tracing failed: {}",
            std::io::Error::last_os_error()
        ))
    }
}

fn write(dir: &Path, file: &str, value: &str) -> Result<(), String> {
    std::fs::write(dir.join(file), value).map_err(|e| format!("{}: {e}", dir.join(file).display()))
}

impl KernelTrace {
    /// Starts recording into a fresh instance sized for `seconds` of events at a frame rate
    /// of `rate_hz`.
    pub fn start(seconds: f64, rate_hz: f64) -> Result<KernelTrace, String> {
        let root = tracefs()?;
        let dir = root
            .join("instances")
            .join(format!("rig-bench-{}", std::process::id()));
        std::fs::create_dir(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let t = KernelTrace { dir };
        let d = &t.dir;
        write(d, "trace_clock", "mono")?;
        // ~21 000 events/s per CPU at 250 Hz, about 100 bytes each in the ring buffer (60 s
        // filled 120 MB per CPU); four times the events at 1 kHz. Capped at 1 GiB per CPU.
        let kb = (seconds * 2_500.0 * (rate_hz / 250.0).max(1.0)).clamp(16_384.0, 1_048_576.0);
        let kb = kb as u64;
        write(d, "buffer_size_kb", &kb.to_string())?;
        for ev in EVENTS {
            // Events a kernel lacks (local_timer_entry is x86-only) are simply not recorded.
            let _ = write(d, &format!("events/{ev}/enable"), "1");
        }
        write(d, "tracing_on", "1")?;
        Ok(t)
    }

    /// Stops recording and summarises the events in [t0, t1] (ns, CLOCK_MONOTONIC); a CPU
    /// counts as silent after `silent_ns` without an event; tty work that waited `slow_ns` or
    /// more is looked at individually.
    pub fn finish(
        self,
        t0: u64,
        t1: u64,
        silent_ns: u64,
        slow_ns: u64,
    ) -> Result<TraceSummary, String> {
        write(&self.dir, "tracing_on", "0")?;
        let mut lost = 0u64;
        if let Ok(cpus) = std::fs::read_dir(self.dir.join("per_cpu")) {
            for c in cpus.flatten() {
                if let Ok(s) = std::fs::read_to_string(c.path().join("stats")) {
                    lost += s
                        .lines()
                        .filter_map(|l| l.strip_prefix("overrun: "))
                        .filter_map(|v| v.trim().parse::<u64>().ok())
                        .sum::<u64>();
                }
            }
        }
        let f = std::fs::File::open(self.dir.join("trace"))
            .map_err(|e| format!("{}: {e}", self.dir.join("trace").display()))?;
        let mut s = Summariser::new(t0, t1, silent_ns, slow_ns);
        for line in std::io::BufReader::with_capacity(1 << 20, f)
            .lines()
            .map_while(Result::ok)
        {
            s.line(&line);
        }
        let mut sum = s.finish();
        sum.lost = lost;
        Ok(sum)
    }
}

impl Drop for KernelTrace {
    fn drop(&mut self) {
        let _ = write(&self.dir, "tracing_on", "0");
        let _ = std::fs::remove_dir(&self.dir);
    }
}

/// A stretch in which one CPU logged nothing, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Silence {
    pub cpu: usize,
    pub from_ns: u64,
    pub to_ns: u64,
}

/// One `flush_to_ldisc` that waited at least the slow threshold to start.
#[derive(Debug, Clone, Copy)]
pub struct SlowWork {
    pub queued_ns: u64,
    pub started_ns: u64,
    pub cpu: usize,
    /// Of the wait, the time the CPU it ran on was silent, ns.
    pub silent_ns: u64,
}

pub struct TraceSummary {
    pub t0: u64,
    pub t1: u64,
    /// A stretch without events this long is a silence, ns.
    pub silent_ns: u64,
    /// tty work that waited this long is slow, ns.
    pub slow_ns: u64,
    pub events: u64,
    /// Events the ring buffer overwrote (the summary is then incomplete).
    pub lost: u64,
    pub cpus: usize,
    /// Per CPU, in time order.
    pub silences: Vec<Silence>,
    /// `flush_to_ldisc` queue → start, ns.
    pub tty_wait: Histogram<u64>,
    pub slow_work: Vec<SlowWork>,
    /// What the CPUs ran, outside silences, while slow tty work waited: (task(prio), ns),
    /// largest first.
    pub ran_instead: Vec<(String, u64)>,
}

/// One parsed trace line: CPU, time (ns), event name, the event's fields.
fn parse(line: &str) -> Option<(usize, u64, &str, &str)> {
    if line.starts_with('#') {
        return None;
    }
    // "<comm>-<pid> [001] d..2. 20440.871547: sched_switch: prev_comm=..."; the comm may hold
    // anything, so look for the CPU field from the left.
    let open = line.find(" [")?;
    let rest = &line[open + 2..];
    let close = rest.find(']')?;
    let cpu = rest[..close].trim().parse().ok()?;
    let mut it = rest[close + 1..].split_ascii_whitespace();
    let _flags = it.next()?;
    let ts = it.next()?.strip_suffix(':')?;
    let (sec, frac) = ts.split_once('.')?;
    let frac_ns: u64 = format!("{frac:0<9}").get(..9)?.parse().ok()?;
    let t = sec.parse::<u64>().ok()? * 1_000_000_000 + frac_ns;
    let after_ts = &rest[close + 1..];
    let ev_at = after_ts.find(ts)? + ts.len() + 1;
    let tail = after_ts[ev_at..].trim_start();
    let (ev, fields) = tail.split_once(':')?;
    Some((cpu, t, ev, fields.trim_start()))
}

fn field<'a>(fields: &'a str, key: &str) -> Option<&'a str> {
    let i = fields.find(key)? + key.len();
    fields[i..].split_ascii_whitespace().next()
}

struct Summariser {
    t0: u64,
    t1: u64,
    silent_ns: u64,
    slow_ns: u64,
    events: u64,
    last: Vec<Option<u64>>,
    silences: Vec<Silence>,
    /// Per CPU: (since, task id) of each switch.
    runs: Vec<Vec<(u64, u32)>>,
    tasks: HashMap<String, u32>,
    queued: HashMap<u64, u64>,
    tty_wait: Histogram<u64>,
    slow: Vec<(u64, u64, usize)>,
}

impl Summariser {
    fn new(t0: u64, t1: u64, silent_ns: u64, slow_ns: u64) -> Self {
        Summariser {
            t0,
            t1,
            silent_ns,
            slow_ns,
            events: 0,
            last: Vec::new(),
            silences: Vec::new(),
            runs: Vec::new(),
            tasks: HashMap::new(),
            queued: HashMap::new(),
            tty_wait: Histogram::new_with_bounds(1, 10_000_000_000, 3)
                .expect("static histogram bounds"),
            slow: Vec::new(),
        }
    }

    fn line(&mut self, line: &str) {
        let Some((cpu, t, ev, fields)) = parse(line) else {
            return;
        };
        if t < self.t0 || t > self.t1 {
            return;
        }
        if cpu >= self.last.len() {
            self.last.resize(cpu + 1, None);
            self.runs.resize(cpu + 1, Vec::new());
        }
        self.events += 1;
        if let Some(prev) = self.last[cpu] {
            if t.saturating_sub(prev) >= self.silent_ns {
                self.silences.push(Silence {
                    cpu,
                    from_ns: prev,
                    to_ns: t,
                });
            }
        }
        self.last[cpu] = Some(t);
        match ev {
            "sched_switch" => {
                let next = fields.split_once("==> next_comm=").map(|(_, n)| n);
                if let Some(n) = next {
                    let comm = n.rsplit_once(" next_pid=").map_or(n, |(c, _)| c);
                    let prio = field(n, "next_prio=").unwrap_or("?");
                    let key = format!("{comm}({prio})");
                    let id = self.tasks.len() as u32;
                    let id = *self.tasks.entry(key).or_insert(id);
                    self.runs[cpu].push((t, id));
                }
            }
            "workqueue_queue_work" if fields.contains("function=flush_to_ldisc") => {
                if let Some(w) =
                    field(fields, "struct=").and_then(|w| u64::from_str_radix(w, 16).ok())
                {
                    // Traced only when the work was not pending: any earlier entry for this
                    // work ran or was cancelled (a pty closed), so this one replaces it.
                    self.queued.insert(w, t);
                }
            }
            "workqueue_execute_start" if fields.ends_with("flush_to_ldisc") => {
                let w = field(fields, "struct ")
                    .map(|w| w.trim_end_matches(':'))
                    .and_then(|w| u64::from_str_radix(w, 16).ok());
                if let Some(q) = w.and_then(|w| self.queued.remove(&w)) {
                    let d = t.saturating_sub(q);
                    let _ = self.tty_wait.record(d.max(1));
                    if d >= self.slow_ns {
                        self.slow.push((q, t, cpu));
                    }
                }
            }
            _ => {}
        }
    }

    fn finish(self) -> TraceSummary {
        let silent_on = |cpu: usize, a: u64, b: u64| -> u64 {
            self.silences
                .iter()
                .filter(|s| s.cpu == cpu && s.from_ns < b && s.to_ns > a)
                .map(|s| s.to_ns.min(b) - s.from_ns.max(a))
                .sum()
        };
        let names: HashMap<u32, &str> = self.tasks.iter().map(|(k, v)| (*v, k.as_str())).collect();
        let mut ran: HashMap<&str, u64> = HashMap::new();
        let mut slow_work = Vec::with_capacity(self.slow.len());
        for &(q, s, cpu) in &self.slow {
            slow_work.push(SlowWork {
                queued_ns: q,
                started_ns: s,
                cpu,
                silent_ns: silent_on(cpu, q, s),
            });
            // Who had the CPU the work ran on, outside its silences.
            let runs = &self.runs[cpu];
            let first = runs.partition_point(|r| r.0 <= q).saturating_sub(1);
            for (i, r) in runs.iter().enumerate().skip(first) {
                if r.0 >= s {
                    break;
                }
                let from = r.0.max(q);
                let to = runs.get(i + 1).map_or(s, |n| n.0.min(s));
                if to > from {
                    let busy = (to - from).saturating_sub(silent_on(cpu, from, to));
                    *ran.entry(names.get(&r.1).copied().unwrap_or("?"))
                        .or_default() += busy;
                }
            }
        }
        let mut ran_instead: Vec<(String, u64)> =
            ran.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
        ran_instead.sort_by_key(|r| std::cmp::Reverse(r.1));
        TraceSummary {
            t0: self.t0,
            t1: self.t1,
            silent_ns: self.silent_ns,
            slow_ns: self.slow_ns,
            events: self.events,
            lost: 0,
            cpus: self.last.len(),
            silences: self.silences,
            tty_wait: self.tty_wait,
            slow_work,
            ran_instead,
        }
    }
}

impl TraceSummary {
    /// Any CPU silent for at least `min_ns` within [t0, t1].
    pub fn silent_within(&self, t0: u64, t1: u64, min_ns: u64) -> bool {
        self.silences
            .iter()
            .any(|s| s.to_ns - s.from_ns >= min_ns && s.from_ns <= t1 && s.to_ns >= t0)
    }

    /// Any slow tty work within [t0, t1].
    pub fn slow_work_within(&self, t0: u64, t1: u64) -> bool {
        self.slow_work
            .iter()
            .any(|w| w.queued_ns <= t1 && w.started_ns >= t0)
    }

    /// The longest CPU silence and tty wait overlapping [t0, t1], for a miss nothing explains.
    pub fn describe_window(&self, t0: u64, t1: u64) -> String {
        let silence = self
            .silences
            .iter()
            .filter(|s| s.from_ns <= t1 && s.to_ns >= t0)
            .max_by_key(|s| s.to_ns - s.from_ns);
        let wait = self
            .slow_work
            .iter()
            .filter(|w| w.queued_ns <= t1 && w.started_ns >= t0)
            .map(|w| w.started_ns - w.queued_ns)
            .max();
        format!(
            "{:.1} ms window: longest silence {}, longest tty wait {}",
            (t1 - t0) as f64 / 1e6,
            silence.map_or(
                format!("none >= {:.2} ms", self.silent_ns as f64 / 1e6),
                |s| format!(
                    "{:.2} ms (cpu{})",
                    (s.to_ns - s.from_ns) as f64 / 1e6,
                    s.cpu
                )
            ),
            wait.map_or(
                format!("none >= {:.2} ms", self.slow_ns as f64 / 1e6),
                |w| format!("{:.2} ms", w as f64 / 1e6)
            ),
        )
    }

    /// One CPU's silences: (how many, their total, the longest), ns.
    pub fn cpu_silences(&self, cpu: usize) -> (usize, u64, u64) {
        self.silences
            .iter()
            .filter(|s| s.cpu == cpu)
            .map(|s| s.to_ns - s.from_ns)
            .fold((0, 0, 0), |(n, t, m), d| (n + 1, t + d, m.max(d)))
    }

    /// Report lines for `rig bench`.
    pub fn report(&self, text: &mut String) {
        let window_s = (self.t1 - self.t0) as f64 / 1e9;
        let _ = writeln!(
            text,
            "kernel trace (tracefs, {} events in {window_s:.1} s{}):",
            self.events,
            if self.lost > 0 {
                format!(
                    "; {} events LOST to the ring buffer, figures incomplete",
                    self.lost
                )
            } else {
                String::new()
            }
        );
        for cpu in 0..self.cpus {
            let (n, total, longest) = self.cpu_silences(cpu);
            let _ = writeln!(
                text,
                "  cpu{cpu} silent (no event, not even the probe's timer) >= {:.2} ms: {} times, {:.0} ms in all ({:.2} % of the window), longest {:.1} ms",
                self.silent_ns as f64 / 1e6,
                n,
                total as f64 / 1e6,
                total as f64 / 1e7 / window_s,
                longest as f64 / 1e6,
            );
        }
        let h = &self.tty_wait;
        let mostly_silent = self
            .slow_work
            .iter()
            .filter(|w| 2 * w.silent_ns >= w.started_ns - w.queued_ns)
            .count();
        let _ = writeln!(
            text,
            "  tty flip-buffer work (flush_to_ldisc: pty bytes → reader), queued → running: {} runs, p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} ms; {} waited >= {:.2} ms, {mostly_silent} of them mostly while their CPU was silent",
            h.len(),
            h.value_at_quantile(0.5) as f64 / 1e3,
            h.value_at_quantile(0.99) as f64 / 1e3,
            h.value_at_quantile(0.999) as f64 / 1e3,
            h.max() as f64 / 1e6,
            self.slow_work.len(),
            self.slow_ns as f64 / 1e6,
        );
        if !self.ran_instead.is_empty() {
            let top: Vec<String> = self
                .ran_instead
                .iter()
                .take(6)
                .map(|(k, v)| format!("{k} {:.1} ms", *v as f64 / 1e6))
                .collect();
            let _ = writeln!(
                text,
                "    what those CPUs ran meanwhile (task(kernel prio: <100 real-time, lower is higher)): {}",
                top.join(", ")
            );
        }
    }

    pub fn json(&self) -> serde_json::Value {
        let per_cpu: Vec<serde_json::Value> = (0..self.cpus)
            .map(|cpu| {
                let (n, total, longest) = self.cpu_silences(cpu);
                serde_json::json!({"cpu": cpu, "silences": n, "silent_ns": total, "longest_ns": longest})
            })
            .collect();
        serde_json::json!({
            "events": self.events, "lost": self.lost, "cpus": per_cpu,
            "tty_wait": crate::bench::distribution_json(&self.tty_wait),
            "tty_slow": self.slow_work.len(),
            "ran_instead_ns": self.ran_instead.iter().take(10).map(|(k, v)| serde_json::json!([k, v])).collect::<Vec<_>>(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Lines as this machine's kernel (6.18) prints them, shortened to what the summary reads.
    const TRACE: &str = "\
# tracer: nop
          <idle>-0       [000] d.h1. 100.000000: local_timer_entry: vector=236
    rig-simplant-1483    [001] d..1. 100.000100: workqueue_queue_work: work struct=00000000aa function=flush_to_ldisc workqueue=events_unbound req_cpu=256 cpu=-1
          <idle>-0       [000] d..2. 100.000110: sched_switch: prev_comm=swapper/0 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=kworker/u8:3 next_pid=9 next_prio=120
    kworker/u8:3-9       [000] ..... 100.000140: workqueue_execute_start: work struct 00000000aa: function flush_to_ldisc
          <idle>-0       [001] d.h1. 100.001000: local_timer_entry: vector=236
    rig-simplant-1483    [001] d..1. 100.004100: workqueue_queue_work: work struct=00000000aa function=flush_to_ldisc workqueue=events_unbound req_cpu=256 cpu=-1
    rig-estimator-77     [000] d..2. 100.004200: sched_switch: prev_comm=kworker/u8:3 prev_pid=9 prev_prio=120 prev_state=S ==> next_comm=rig estimator next_pid=77 next_prio=14
          <idle>-0       [000] d.h1. 100.005000: local_timer_entry: vector=236
    kworker/u8:3-9       [000] d..2. 100.006200: sched_switch: prev_comm=rig estimator prev_pid=77 prev_prio=14 prev_state=S ==> next_comm=kworker/u8:3 next_pid=9 next_prio=120
    kworker/u8:3-9       [000] ..... 100.006300: workqueue_execute_start: work struct 00000000aa: function flush_to_ldisc
          <idle>-0       [001] d.h1. 100.007000: local_timer_entry: vector=236
";

    fn summary(t0: u64, t1: u64) -> TraceSummary {
        let mut s = Summariser::new(t0, t1, silent_ns(1_000_000), 1_000_000);
        TRACE.lines().for_each(|l| s.line(l));
        s.finish()
    }

    #[test]
    fn parses_cpu_time_event_and_fields() {
        let (cpu, t, ev, f) = parse(TRACE.lines().nth(4).unwrap()).unwrap();
        assert_eq!(
            (cpu, t, ev),
            (0, 100_000_140_000, "workqueue_execute_start")
        );
        assert_eq!(f, "work struct 00000000aa: function flush_to_ldisc");
        assert!(parse("# tracer: nop").is_none());
        assert!(parse("garbage [x] 1.2: y").is_none());
    }

    #[test]
    fn silences_tty_waits_and_who_ran_instead() {
        let s = summary(0, u64::MAX);
        assert_eq!(s.events, 11);
        // cpu0: 100.000140 → 100.004200 (4.06 ms) and 100.005000 → 100.006200 (1.2 ms < 1.5);
        // cpu1: 100.001000 → 100.004100 (3.1 ms) and 100.004100 → 100.007000 (2.9 ms).
        let gaps: Vec<(usize, u64)> = s
            .silences
            .iter()
            .map(|x| (x.cpu, x.to_ns - x.from_ns))
            .collect();
        assert_eq!(gaps, vec![(1, 3_100_000), (0, 4_060_000), (1, 2_900_000)]);
        assert_eq!(s.cpu_silences(1), (2, 6_000_000, 3_100_000));
        assert_eq!(s.cpu_silences(0), (1, 4_060_000, 4_060_000));
        assert_eq!(s.tty_wait.len(), 2);
        assert_eq!(s.slow_work.len(), 1);
        let w = s.slow_work[0];
        assert_eq!(
            (w.queued_ns, w.started_ns, w.cpu),
            (100_004_100_000, 100_006_300_000, 0)
        );
        // cpu0's 4.06 ms silence ends 0.1 ms into the wait; its timer at 100.005 breaks the rest.
        assert_eq!(w.silent_ns, 100_000);
        // While it waited, cpu0 ran the estimator (a comm with a space) 2.0 ms and the worker.
        assert_eq!(
            s.ran_instead[0],
            ("rig estimator(14)".to_string(), 2_000_000)
        );
        assert!(s.slow_work_within(100_005_000_000, 100_005_000_001));
        assert!(!s.slow_work_within(100_007_000_000, 100_008_000_000));
        // At 100.002 both CPUs are in a silence, cpu0's the longer (4.06 ms).
        assert!(s.silent_within(100_002_000_000, 100_002_000_001, 4_000_000));
        assert!(!s.silent_within(100_002_000_000, 100_002_000_001, 4_100_000));
        assert!(!s.silent_within(100_007_100_000, 100_008_000_000, 1_500_000));
    }

    #[test]
    fn only_the_window_counts() {
        let s = summary(100_004_000_000, 100_006_250_000);
        assert_eq!(s.events, 4);
        assert_eq!(
            s.tty_wait.len(),
            0,
            "the second flush starts after the window"
        );
    }
}
