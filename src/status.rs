//! `rig status` and `rig latency`: read what the stack publishes for a short window and print it.

use rig_bus::clock::now_ns;
use rig_bus::latency::decode_snapshot;
use rig_bus::msg::*;
use rig_bus::topic::latency_service;
use rig_bus::{Bus, Sub, Topic};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

struct TopicStat {
    name: &'static str,
    count: u64,
    newest_seq: u64,
}

fn sample<T: Topic>(sub: &Sub<T>, stat: &mut TopicStat, seq: impl Fn(&T) -> u64) {
    sub.drain(|m| {
        stat.count += 1;
        stat.newest_seq = stat.newest_seq.max(seq(m));
    });
}

/// Prints processes, topic rates and the armed state, from `window` of listening.
pub fn status(bus: &Bus, window: Duration) -> Result<String, String> {
    let e = |e: rig_bus::BusError| e.to_string();
    let hb = bus.subscriber::<Heartbeat>(128).map_err(e)?;
    let meas = bus.subscriber::<Measurement>(256).map_err(e)?;
    let state = bus.subscriber::<State>(256).map_err(e)?;
    let cmd = bus.subscriber::<Command>(256).map_err(e)?;
    let act = bus.subscriber::<Actuation>(256).map_err(e)?;
    let truth = bus.subscriber::<Truth>(256).map_err(e)?;
    let io = bus.subscriber::<IoStatus>(16).map_err(e)?;
    let mut stats = [
        TopicStat {
            name: Measurement::NAME,
            count: 0,
            newest_seq: 0,
        },
        TopicStat {
            name: State::NAME,
            count: 0,
            newest_seq: 0,
        },
        TopicStat {
            name: Command::NAME,
            count: 0,
            newest_seq: 0,
        },
        TopicStat {
            name: Actuation::NAME,
            count: 0,
            newest_seq: 0,
        },
        TopicStat {
            name: Truth::NAME,
            count: 0,
            newest_seq: 0,
        },
    ];
    let mut beats: BTreeMap<u8, Heartbeat> = BTreeMap::new();
    let mut last_act: Option<Actuation> = None;
    let mut last_io: Option<IoStatus> = None;
    // Discard samples that queued before the window opened, so the rate is honest.
    meas.latest();
    state.latest();
    cmd.latest();
    act.latest();
    truth.latest();
    let t0 = Instant::now();
    while t0.elapsed() < window + Duration::from_millis(50) {
        sample(&meas, &mut stats[0], |m| m.stamp.seq);
        sample(&state, &mut stats[1], |m| m.stamp.seq);
        sample(&cmd, &mut stats[2], |m| m.stamp.seq);
        act.drain(|m| {
            stats[3].count += 1;
            stats[3].newest_seq = stats[3].newest_seq.max(m.stamp.seq);
            last_act = Some(*m);
        });
        sample(&truth, &mut stats[4], |m| m.t_board_ms as u64);
        hb.drain(|b| {
            beats.insert(b.process, *b);
        });
        io.drain(|s| last_io = Some(*s));
        std::thread::sleep(Duration::from_millis(10));
    }
    let secs = t0.elapsed().as_secs_f64().max(1e-3);
    let now = now_ns();
    let mut out = String::new();
    out.push_str(&format!("instance {}\n", bus.instance().name()));
    out.push_str("process      pid      alive  restarts  heartbeat age  cycles\n");
    for kind in ProcessKind::STACK {
        match beats.get(&(kind as u8)) {
            Some(b) => {
                let age_ms = now.saturating_sub(b.t_ns) as f64 / 1e6;
                let alive = age_ms < 500.0;
                out.push_str(&format!(
                    "{:<12} {:<8} {:<6} {:<9} {:>10.0} ms  {}\n",
                    kind.name(),
                    b.pid,
                    if alive { "yes" } else { "no" },
                    b.restarts,
                    age_ms,
                    b.cycles
                ));
            }
            None => out.push_str(&format!(
                "{:<12} {:<8} {:<6} {:<9} {:>13}  -\n",
                kind.name(),
                "-",
                "no",
                "-",
                "never"
            )),
        }
    }
    out.push_str("\ntopic              rate (Hz)  newest seq\n");
    for s in &stats {
        out.push_str(&format!(
            "{:<18} {:>9.1}  {}\n",
            s.name,
            s.count as f64 / secs,
            if s.count > 0 {
                s.newest_seq.to_string()
            } else {
                "-".into()
            }
        ));
    }
    let armed = match (&last_act, beats.get(&(ProcessKind::Supervisor as u8))) {
        (Some(a), _) if a.estop == 1 => "e-stopped".to_string(),
        (Some(a), _) => format!(
            "{} (last reason: {})",
            if a.armed == 1 { "armed" } else { "disarmed" },
            reason::name(a.reason)
        ),
        (None, Some(b)) => arm_state::name(b.state).to_string(),
        (None, None) => "unknown (no supervisor)".to_string(),
    };
    out.push_str(&format!("\narmed: {armed}\n"));
    if let Some(s) = last_io {
        out.push_str(&format!(
            "link {} ({}): frames {} malformed {} overlong {} garbage bytes {} out-of-range {} \
             missed frames {} board-time wraps {} deadline misses {} watchdog zero-duty {}\n",
            if s.link_up == 1 { "up" } else { "DOWN" },
            s.port.as_str(),
            s.frames,
            s.malformed,
            s.overlong,
            s.garbage_bytes,
            s.out_of_range,
            s.missed_frames,
            s.time_wraps,
            s.deadline_misses,
            s.watchdog_zero
        ));
    }
    Ok(out)
}

/// One line of the latency report.
#[derive(Debug, Clone)]
pub struct StageLatency {
    pub process: ProcessKind,
    pub stage: String,
    pub count: u64,
    pub misses: u64,
    /// p50, p90, p99, p99.9, max in ns.
    pub p: [u64; 5],
}

/// Collects the newest snapshot of each stage of each process within `window`.
pub fn collect_latency(bus: &Bus, window: Duration) -> Result<Vec<StageLatency>, String> {
    let mut subs = Vec::new();
    for kind in ProcessKind::STACK {
        let sub = bus
            .subscriber_named::<LatencySnapshot>(&latency_service(kind), 16)
            .map_err(|e| e.to_string())?;
        subs.push((kind, sub));
    }
    let mut newest: BTreeMap<(u8, String), StageLatency> = BTreeMap::new();
    let start = Instant::now();
    while start.elapsed() < window {
        for (kind, sub) in &subs {
            sub.drain(|s| {
                if let Ok(h) = decode_snapshot(s) {
                    let q = |x: f64| h.value_at_quantile(x);
                    newest.insert(
                        (*kind as u8, s.stage.as_str().to_string()),
                        StageLatency {
                            process: *kind,
                            stage: s.stage.as_str().to_string(),
                            count: s.count,
                            misses: s.deadline_misses,
                            p: [q(0.5), q(0.9), q(0.99), q(0.999), h.max()],
                        },
                    );
                }
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(newest.into_values().collect())
}

pub fn format_latency(rows: &[StageLatency]) -> String {
    let us = |ns: u64| ns as f64 / 1000.0;
    let mut out = String::from(
        "stage                      count   p50 µs   p90 µs   p99 µs p99.9 µs   max µs  misses\n",
    );
    for r in rows {
        out.push_str(&format!(
            "{:<24} {:>8} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>7}\n",
            format!("{}/{}", r.process.name(), r.stage),
            r.count,
            us(r.p[0]),
            us(r.p[1]),
            us(r.p[2]),
            us(r.p[3]),
            us(r.p[4]),
            r.misses
        ));
    }
    if rows.is_empty() {
        out.push_str("(no latency snapshots received: is the stack running in this instance?)\n");
    }
    out
}
