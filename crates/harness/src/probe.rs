//! A cyclictest-style host probe for `rig bench`: one thread per CPU, pinned, at the highest
//! SCHED_FIFO priority, sleeping to absolute deadlines (1 ms by default) and recording how late it woke.
//!
//! Nothing on the machine outranks the probe, so a late wake-up is time the CPU was not given
//! to anyone on it — the hypervisor descheduled the vCPU, or the kernel ran with interrupts or
//! preemption off. Deadline misses of the stack that coincide with such stalls are the host's,
//! not the stack's; [`Probe::stalls_within`] does that attribution.

use hdrhistogram::Histogram;
use rig_bus::now_ns;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// Default probe period (cyclictest's), ns.
pub const PERIOD_NS: u64 = 1_000_000;
/// Episodes kept per CPU (allocated up front).
const MAX_EPISODES: usize = 100_000;

/// One late wake-up: when the probe should have woken and how late it was, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stall {
    pub cpu: usize,
    pub due_ns: u64,
    pub late_ns: u64,
}

struct PerCpu {
    hist: Histogram<u64>,
    stalls: Vec<Stall>,
    /// SCHED_FIFO and pinning were granted.
    realtime: bool,
}

/// The running probe.
pub struct Probe {
    stop: Arc<AtomicBool>,
    recording: Arc<AtomicBool>,
    /// Each thread owns its data and hands it back when joined (nothing shared per wake-up).
    threads: Vec<JoinHandle<PerCpu>>,
}

/// What the probe saw while recording.
pub struct ProbeResult {
    /// Wake-up latency over all CPUs.
    pub hist: Histogram<u64>,
    /// Wake-ups later than 0.5 ms, in time order.
    pub stalls: Vec<Stall>,
    pub cpus: usize,
    /// Every probe thread got SCHED_FIFO 99 and its CPU.
    pub realtime: bool,
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static histogram bounds")
}

impl Probe {
    /// Starts one probe thread per available CPU (not yet recording): at SCHED_FIFO 99 when
    /// `realtime`, else with normal scheduling — what kernel workers (e.g. the tty layer's
    /// flip-buffer work, which moves bytes from a pty or USB adapter to the reader) experience.
    /// Wakes every `period_ns`; wake-ups later than half of it are kept as stall episodes.
    pub fn start(realtime: bool, period_ns: u64) -> Probe {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let stop = Arc::new(AtomicBool::new(false));
        let recording = Arc::new(AtomicBool::new(false));
        let threads = (0..cpus)
            .map(|cpu| {
                let (stop, recording) = (stop.clone(), recording.clone());
                std::thread::spawn(move || {
                    let granted = rig_bus::rt::apply_quiet(&rig_bus::rt::RealtimeRequest::new(
                        realtime.then_some(99),
                        &[cpu],
                        false,
                    ));
                    let mut d = PerCpu {
                        hist: histogram(),
                        stalls: Vec::with_capacity(MAX_EPISODES),
                        realtime: granted && realtime,
                    };
                    let mut due = now_ns() + period_ns;
                    while !stop.load(Ordering::Relaxed) {
                        rig_bus::clock::sleep_until_ns(due);
                        let late = now_ns().saturating_sub(due);
                        if recording.load(Ordering::Relaxed) {
                            d.hist.saturating_record(late.max(1));
                            if late > period_ns / 2 && d.stalls.len() < MAX_EPISODES {
                                d.stalls.push(Stall {
                                    cpu,
                                    due_ns: due,
                                    late_ns: late,
                                });
                            }
                        }
                        // After a stall, the next deadline is a period from now (no burst of
                        // catch-up wake-ups, as cyclictest).
                        due = (due + period_ns).max(now_ns() + period_ns / 2);
                    }
                    d
                })
            })
            .collect();
        Probe {
            stop,
            recording,
            threads,
        }
    }

    /// Start or stop recording.
    pub fn record(&self, on: bool) {
        self.recording.store(on, Ordering::Relaxed);
    }

    /// Stops the threads and returns what they recorded.
    pub fn finish(self) -> ProbeResult {
        self.stop.store(true, Ordering::Relaxed);
        let mut r = ProbeResult {
            hist: histogram(),
            stalls: Vec::new(),
            cpus: self.threads.len(),
            realtime: true,
        };
        for t in self.threads {
            match t.join() {
                Ok(d) => {
                    let _ = r.hist.add(&d.hist);
                    r.stalls.extend_from_slice(&d.stalls);
                    r.realtime &= d.realtime;
                }
                Err(_) => r.realtime = false,
            }
        }
        r.stalls.sort_by_key(|s| s.due_ns);
        r
    }
}

impl ProbeResult {
    /// Stalls of at least `min_late_ns` overlapping [t0, t1] (a stall covers
    /// [due, due + late]).
    pub fn stalls_within(&self, t0: u64, t1: u64, min_late_ns: u64) -> usize {
        self.stalls
            .iter()
            .filter(|s| s.late_ns >= min_late_ns && s.due_ns <= t1 && s.due_ns + s.late_ns >= t0)
            .count()
    }

    /// The most time one CPU was stalled within [t0, t1], ns: per CPU, the parts of its
    /// stalls inside the window summed; the largest of those sums.
    pub fn stalled_within_ns(&self, t0: u64, t1: u64) -> u64 {
        let mut per_cpu = vec![0u64; self.cpus.max(1)];
        for s in &self.stalls {
            let (a, b) = (s.due_ns.max(t0), (s.due_ns + s.late_ns).min(t1));
            if b > a {
                if let Some(sum) = per_cpu.get_mut(s.cpu) {
                    *sum += b - a;
                }
            }
        }
        per_cpu.into_iter().max().unwrap_or(0)
    }

    /// Stalls of at least `min_late_ns`.
    pub fn count_at_least(&self, min_late_ns: u64) -> usize {
        self.stalls
            .iter()
            .filter(|s| s.late_ns >= min_late_ns)
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stall_overlap() {
        let r = ProbeResult {
            hist: Histogram::new(3).unwrap(),
            stalls: vec![
                Stall {
                    cpu: 0,
                    due_ns: 100,
                    late_ns: 50,
                },
                Stall {
                    cpu: 1,
                    due_ns: 1000,
                    late_ns: 3000,
                },
            ],
            cpus: 2,
            realtime: true,
        };
        assert_eq!(r.stalls_within(0, 99, 0), 0);
        assert_eq!(r.stalls_within(140, 160, 0), 1);
        assert_eq!(r.stalls_within(151, 999, 0), 0);
        assert_eq!(r.stalls_within(3500, 4000, 0), 1);
        assert_eq!(r.stalls_within(0, 10_000, 100), 1);
        assert_eq!(r.count_at_least(50), 2);
        assert_eq!(r.stalled_within_ns(0, 10_000), 3000);
        assert_eq!(r.stalled_within_ns(120, 2000), 1000);
        assert_eq!(r.stalled_within_ns(200, 900), 0);
    }
}
