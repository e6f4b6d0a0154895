//! `rig status` and `rig latency`: read what the stack publishes for a short window and print it.

use rig_bus::clock::now_ns;
use rig_bus::latency::decode_snapshot;
use rig_bus::msg::*;
use rig_bus::topic::latency_service;
use rig_bus::{Bus, Sub, Topic};
use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

/// Lifecycle events `rig status` lists (the newest of those seen).
const EVENTS_LISTED: usize = 16;

/// Name of a [`lifecycle_event`] code, for people. A hang is in capitals: it is the one that
/// says something was wrong without the process saying so itself.
pub fn lifecycle_name(code: u8) -> &'static str {
    match code {
        lifecycle_event::STARTED => "started",
        lifecycle_event::EXITED => "exited",
        lifecycle_event::RESTARTED => "restarted",
        lifecycle_event::GAVE_UP => "gave up",
        lifecycle_event::STOPPED => "stopped",
        lifecycle_event::HUNG => "HUNG",
        _ => "unknown",
    }
}

/// "3 ms", "4.2 s", "310 s": how long ago, compact.
pub fn fmt_ago(ns: u64) -> String {
    if ns < 1_000_000_000 {
        format!("{} ms", ns / 1_000_000)
    } else if ns < 100_000_000_000 {
        format!("{:.1} s", ns as f64 / 1e9)
    } else {
        format!("{:.0} s", ns as f64 / 1e9)
    }
}

/// What `rig/lifecycle` said about the processes, from the events seen (a new subscriber's
/// history, up to [`Lifecycle`]'s 8, and everything since).
#[derive(Debug, Clone, Default)]
pub struct ProcessEvents {
    /// The newest events seen, oldest first, at most `keep`.
    pub recent: VecDeque<Lifecycle>,
    keep: usize,
    /// [`lifecycle_event::HUNG`] events seen, per [`ProcessKind`] code.
    pub hung_kills: BTreeMap<u8, u32>,
    /// The newest event seen, per [`ProcessKind`] code.
    pub latest: BTreeMap<u8, Lifecycle>,
}

impl ProcessEvents {
    /// Keeps the newest `keep` events for listing (the counts cover all of them).
    pub fn new(keep: usize) -> Self {
        ProcessEvents {
            keep,
            ..Default::default()
        }
    }

    pub fn record(&mut self, ev: &Lifecycle) {
        if ev.event == lifecycle_event::HUNG {
            *self.hung_kills.entry(ev.process).or_default() += 1;
        }
        // Events come oldest first from one publisher; keep the newest by time all the same.
        match self.latest.get(&ev.process) {
            Some(l) if l.t_ns > ev.t_ns => {}
            _ => {
                self.latest.insert(ev.process, *ev);
            }
        }
        self.recent.push_back(*ev);
        while self.recent.len() > self.keep {
            self.recent.pop_front();
        }
    }

    /// Hang kills seen for `kind`.
    pub fn hung(&self, kind: ProcessKind) -> u32 {
        self.hung_kills.get(&(kind as u8)).copied().unwrap_or(0)
    }

    /// "HUNG 3.2 s ago", "restarted 41 s ago", or "-".
    pub fn latest_text(&self, kind: ProcessKind, now_ns: u64) -> String {
        match self.latest.get(&(kind as u8)) {
            Some(ev) => format!(
                "{} {} ago",
                lifecycle_name(ev.event),
                fmt_ago(now_ns.saturating_sub(ev.t_ns))
            ),
            None => "-".into(),
        }
    }
}

/// The "recent process events" section of `rig status`. Every line is indented, so none
/// starts with a process name (scripts find a process's row by its first word).
pub fn format_process_events(events: &ProcessEvents, now_ns: u64) -> String {
    let mut out = String::from(
        "recent process events (rig/lifecycle from rig up, oldest first; with an event in the \
         window come up to 8 from before it):\n",
    );
    if events.recent.is_empty() {
        // iceoryx2 hands a new subscriber the publisher's history only when the publisher next
        // sends: a quiet `rig up` shows nothing from before the window.
        out.push_str("  none seen (the earlier ones come only along with rig up's next event)\n");
    }
    for ev in &events.recent {
        let process = ProcessKind::from_code(ev.process)
            .map(|k| k.name().to_string())
            .unwrap_or_else(|| format!("process {}", ev.process));
        out.push_str(&format!(
            "  {:>8} ago  {:<11} {:<9}  {}\n",
            fmt_ago(now_ns.saturating_sub(ev.t_ns)),
            process,
            lifecycle_name(ev.event),
            ev.text.as_str()
        ));
    }
    out
}

/// The e-stop lines of `rig status`: the instance's durable record and where rig-io says the
/// e-stop stands at the board (`None`: no status from rig-io).
pub fn format_estop(record: Option<&str>, io_estop_code: Option<u8>) -> String {
    let mut out = match record {
        Some(text) => format!(
            "e-stop record: LATCHED: {text} (`rig estop --clear` once the board was \
             power-cycled)\n"
        ),
        None => "e-stop record: none\n".to_string(),
    };
    let io = match io_estop_code {
        Some(code) => {
            let mut s = io_estop::name(code).to_string();
            if record.is_some() && code == io_estop::NONE {
                s.push_str(" (the record is there but rig-io has not latched it)");
            } else if record.is_none() && code != io_estop::NONE {
                s.push_str(" (latched at rig-io but not recorded in the instance)");
            }
            s
        }
        None => "unknown (no status from rig-io)".to_string(),
    };
    out.push_str(&format!("e-stop at rig-io: {io}\n"));
    out
}

struct TopicStat {
    name: &'static str,
    count: u64,
    newest_seq: u64,
}

/// Which instance of a standby pair its consumers use (`rig up --standby`): of the frames
/// seen, how many had their first warm output from each instance, and whether each one's
/// newest output was still warming.
#[derive(Debug, Clone, Copy, Default)]
pub struct Roles {
    last_seq: u64,
    firsts: [u64; 2],
    warming: [bool; 2],
    seen: [bool; 2],
}

impl Roles {
    /// One output of frame `seq` from `replica` with `flags`, in the order published.
    pub fn offer(&mut self, seq: u64, flags: u8, replica: u8) {
        let r = usize::from(replica.min(1));
        self.seen[r] = true;
        self.warming[r] = flags & rig_bus::msg::output_flags::WARMING != 0;
        if !self.warming[r] && seq > self.last_seq {
            self.last_seq = seq;
            self.firsts[r] += 1;
        }
    }

    /// "active, 97 % of frames first", "standby, warm", "standby, warming", or "" when
    /// this instance sent nothing.
    pub fn text(&self, replica: u8) -> String {
        let r = usize::from(replica.min(1));
        if !self.seen[r] {
            return String::new();
        }
        if self.warming[r] {
            return "standby, warming".into();
        }
        let total = (self.firsts[0] + self.firsts[1]).max(1);
        let share = 100.0 * self.firsts[r] as f64 / total as f64;
        if self.firsts[r] >= self.firsts[1 - r] {
            format!("active, first in {share:.0} % of frames")
        } else {
            format!("standby, warm (first in {share:.0} %)")
        }
    }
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
    let hb = bus.reader::<Heartbeat>(128).map_err(e)?;
    let meas = bus.reader::<Measurement>(256).map_err(e)?;
    let state = bus.reader::<State>(256).map_err(e)?;
    let cmd = bus.reader::<Command>(256).map_err(e)?;
    let act = bus.reader::<Actuation>(256).map_err(e)?;
    let truth = bus.reader::<Truth>(256).map_err(e)?;
    let io = bus.reader::<IoStatus>(16).map_err(e)?;
    let lifecycle = bus.reader::<Lifecycle>(64).map_err(e)?;
    let mut events = ProcessEvents::new(EVENTS_LISTED);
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
    let mut beats: BTreeMap<(u8, u8), Heartbeat> = BTreeMap::new();
    // Estimator, controller and supervisor roles under standby (by ProcessKind code).
    let mut roles: BTreeMap<u8, Roles> = BTreeMap::new();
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
        state.drain(|m| {
            stats[1].count += 1;
            stats[1].newest_seq = stats[1].newest_seq.max(m.stamp.seq);
            let r = roles.entry(ProcessKind::Estimator as u8).or_default();
            r.offer(m.stamp.seq, m.flags, m.replica);
        });
        cmd.drain(|m| {
            stats[2].count += 1;
            stats[2].newest_seq = stats[2].newest_seq.max(m.stamp.seq);
            let r = roles.entry(ProcessKind::Controller as u8).or_default();
            r.offer(m.stamp.seq, m.flags, m.replica);
        });
        act.drain(|m| {
            stats[3].count += 1;
            stats[3].newest_seq = stats[3].newest_seq.max(m.stamp.seq);
            let r = roles.entry(ProcessKind::Supervisor as u8).or_default();
            r.offer(m.stamp.seq, m.flags, m.replica);
            if m.flags & rig_bus::msg::output_flags::WARMING == 0 {
                last_act = Some(*m);
            }
        });
        sample(&truth, &mut stats[4], |m| m.t_board_ms as u64);
        hb.drain(|b| {
            beats.insert((b.process, b.replica), *b);
        });
        io.drain(|s| last_io = Some(*s));
        lifecycle.drain(|ev| events.record(ev));
        std::thread::sleep(Duration::from_millis(10));
    }
    let secs = t0.elapsed().as_secs_f64().max(1e-3);
    let now = now_ns();
    let mut out = String::new();
    out.push_str(&format!("instance {}\n", bus.instance().name()));
    out.push_str(
        "process      pid      alive  restarts  heartbeat age  cycles     hung  last event\n",
    );
    // The stack's processes, and rig-bridge when it runs (`--foxglove off`: no row).
    let mut kinds = ProcessKind::STACK.to_vec();
    if beats.contains_key(&(ProcessKind::Bridge as u8, 0)) {
        kinds.push(ProcessKind::Bridge);
    }
    // Under standby the second instance of a pair has a row of its own ("controller.1"),
    // and both rows say which one the stack uses.
    let standby = beats.keys().any(|(_, r)| *r == 1);
    let rows = kinds.into_iter().flat_map(|k| {
        // rig-io has a second row only when it runs one (`standby.io`).
        let pair = standby
            && rig_launch::up::has_standby(k)
            && (k != ProcessKind::Io || beats.contains_key(&(k as u8, 1)));
        (0..if pair { 2u8 } else { 1 }).map(move |r| (k, r))
    });
    for (kind, replica) in rows {
        let name = if replica == 0 {
            kind.name().to_string()
        } else {
            format!("{}.{replica}", kind.name())
        };
        let io_pair = beats.contains_key(&(ProcessKind::Io as u8, 1));
        let role = if kind == ProcessKind::Io && !io_pair {
            String::new()
        } else if standby && kind == ProcessKind::Io {
            // The standby rig-io says so in its heartbeat; it publishes nothing until it
            // takes the port over.
            match beats.get(&(kind as u8, replica)) {
                Some(b) if b.state == rig_bus::msg::io_state::STANDBY => "  [standby]".into(),
                Some(_) => "  [active: has the port]".into(),
                None => String::new(),
            }
        } else if standby {
            roles
                .get(&(kind as u8))
                .map(|r| r.text(replica))
                .filter(|t| !t.is_empty())
                .map(|t| format!("  [{t}]"))
                .unwrap_or_default()
        } else {
            String::new()
        };
        match beats.get(&(kind as u8, replica)) {
            Some(b) => {
                let age_ms = now.saturating_sub(b.t_ns) as f64 / 1e6;
                let alive = age_ms < 500.0;
                out.push_str(&format!(
                    "{:<12} {:<8} {:<6} {:<9} {:>10.0} ms  {:<10} {:<5} {}{role}\n",
                    name,
                    b.pid,
                    if alive { "yes" } else { "no" },
                    b.restarts,
                    age_ms,
                    b.cycles,
                    events.hung(kind),
                    events.latest_text(kind, now)
                ));
            }
            None => out.push_str(&format!(
                "{:<12} {:<8} {:<6} {:<9} {:>13}  {:<10} {:<5} {}\n",
                name,
                "-",
                "no",
                "-",
                "never",
                "-",
                events.hung(kind),
                events.latest_text(kind, now)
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
    let armed = match (&last_act, beats.get(&(ProcessKind::Supervisor as u8, 0))) {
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
    let logger = beats
        .get(&(ProcessKind::Logger as u8, 0))
        .filter(|b| now.saturating_sub(b.t_ns) < 500_000_000);
    if logger.is_some_and(|b| b.state == rig_bus::msg::logger_state::NOT_WRITING) {
        out.push_str(
            "logging: rig-logger is running but NOT WRITING (no file could be opened, or a \
             write failed: a full disk?); it tries again every second (its stderr says more)\n",
        );
    }
    if logger.is_none() {
        // Arming does not wait for the logger unless the rig file lists it in
        // `safety.required_processes`: say plainly that nothing is being kept.
        out.push_str(
            "logging: rig-logger is NOT running: nothing is recorded (list \"logger\" in \
             safety.required_processes to refuse arming without it)\n",
        );
    }
    out.push_str(&format_estop(
        rig_bus::estop::latched(bus.instance()).as_deref(),
        last_io.map(|s| s.estop),
    ));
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
    out.push('\n');
    out.push_str(&format_process_events(&events, now));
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
            .reader_named::<LatencySnapshot>(&latency_service(kind), 16)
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

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(t_s: u64, kind: ProcessKind, event: u8, text: &str) -> Lifecycle {
        Lifecycle {
            t_ns: t_s * 1_000_000_000,
            pid: 100 + kind as u32,
            process: kind as u8,
            event,
            text: Text::new(text),
            ..Default::default()
        }
    }

    #[test]
    fn every_lifecycle_event_has_a_name() {
        use lifecycle_event::*;
        let names: Vec<&str> = [STARTED, EXITED, RESTARTED, GAVE_UP, STOPPED, HUNG]
            .into_iter()
            .map(lifecycle_name)
            .collect();
        assert_eq!(
            names,
            [
                "started",
                "exited",
                "restarted",
                "gave up",
                "stopped",
                "HUNG"
            ]
        );
        assert_eq!(lifecycle_name(0), "unknown");
        assert_eq!(lifecycle_name(99), "unknown");
    }

    #[test]
    fn hung_kills_are_counted_per_process_and_the_latest_event_is_kept() {
        use lifecycle_event::*;
        let mut e = ProcessEvents::new(3);
        let est = ProcessKind::Estimator;
        e.record(&ev(1, est, STARTED, "rig-estimator started (pid 102)"));
        e.record(&ev(2, ProcessKind::Io, STARTED, "rig-io started (pid 101)"));
        e.record(&ev(5, est, HUNG, "rig-estimator (pid 102) hung: killed"));
        e.record(&ev(
            5,
            est,
            EXITED,
            "rig-estimator (pid 102) killed as hung",
        ));
        e.record(&ev(6, est, RESTARTED, "rig-estimator restarted"));
        e.record(&ev(9, est, HUNG, "rig-estimator (pid 102) hung: killed"));
        assert_eq!(e.hung(est), 2);
        assert_eq!(e.hung(ProcessKind::Io), 0);
        assert_eq!(e.hung(ProcessKind::Controller), 0);
        let now = 10 * 1_000_000_000 + 500_000_000;
        assert_eq!(e.latest_text(est, now), "HUNG 1.5 s ago");
        assert_eq!(e.latest_text(ProcessKind::Io, now), "started 8.5 s ago");
        assert_eq!(e.latest_text(ProcessKind::Logger, now), "-");
        // Only the newest 3 are listed; the counts cover everything seen.
        assert_eq!(e.recent.len(), 3);
        assert_eq!(e.recent.front().unwrap().event, EXITED);
        // An older event arriving late does not replace the latest.
        e.record(&ev(3, est, STARTED, "late"));
        assert_eq!(e.latest_text(est, now), "HUNG 1.5 s ago");
    }

    #[test]
    fn process_events_list_time_ago_process_event_and_text_indented() {
        use lifecycle_event::*;
        let mut e = ProcessEvents::new(8);
        let none = format_process_events(&e, 0);
        assert!(none.contains("none seen"), "{none}");
        e.record(&ev(
            4,
            ProcessKind::Controller,
            HUNG,
            "rig-controller (pid 103) hung: heartbeat 2100 ms old (limit 2000 ms): killed",
        ));
        e.record(&ev(7, ProcessKind::Supervisor, GAVE_UP, "giving up on it"));
        let out = format_process_events(&e, 10_000_000_000);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines.len(), 3, "{out}");
        assert!(lines[0].starts_with("recent process events"), "{out}");
        let first: Vec<&str> = lines[1].split_whitespace().collect();
        assert_eq!(
            &first[..5],
            ["6.0", "s", "ago", "controller", "HUNG"],
            "{out}"
        );
        assert!(lines[1].ends_with("heartbeat 2100 ms old (limit 2000 ms): killed"));
        assert!(lines[2].contains("supervisor") && lines[2].contains("gave up"));
        // Scripts find a process's row by its first word: no event line may look like one.
        for l in &lines[1..] {
            assert!(l.starts_with("  "), "not indented: {l:?}");
        }
    }

    #[test]
    fn estop_lines_show_the_record_and_rig_io_and_say_when_they_disagree() {
        let clear = format_estop(None, Some(io_estop::NONE));
        assert_eq!(clear, "e-stop record: none\ne-stop at rig-io: none\n");
        let rec = "e-stop latched by rig estop at CLOCK_MONOTONIC 5 ns (unix time 7 s)";
        let both = format_estop(Some(rec), Some(io_estop::CONFIRMED));
        assert!(
            both.contains(&format!("e-stop record: LATCHED: {rec}")),
            "{both}"
        );
        assert!(
            both.contains("e-stop at rig-io: X confirmed by the board\n"),
            "{both}"
        );
        assert!(
            !both.contains("disagree") && !both.contains("not latched"),
            "{both}"
        );
        let pending = format_estop(Some(rec), Some(io_estop::PENDING));
        assert!(
            pending.contains("latched, not yet sent (link down)"),
            "{pending}"
        );
        let io_behind = format_estop(Some(rec), Some(io_estop::NONE));
        assert!(
            io_behind.contains("rig-io has not latched it"),
            "{io_behind}"
        );
        let unrecorded = format_estop(None, Some(io_estop::SENT));
        assert!(unrecorded.contains("X sent (latched at rig-io but not recorded"));
        let no_io = format_estop(None, None);
        assert!(no_io.contains("e-stop at rig-io: unknown (no status from rig-io)"));
    }
}
