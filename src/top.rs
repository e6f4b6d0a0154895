//! `rig top`: a live terminal view of a running stack, for the engineer at the rig.
//!
//! [`Model`] holds what the bus said ([`Model::update`] drains every subscriber); [`draw`] is a
//! pure function of the model; [`on_key`] turns a key into an operator request through the
//! same path as `rig arm` / `rig disarm` / `rig estop` ([`crate::operator::request`], on a
//! thread of its own so the view keeps refreshing while the supervisor answers). [`run`] is
//! the loop: ~10 redraws a second, waiting on the terminal with a timeout, never spinning. It
//! is on no control path, so it allocates freely.

use crate::status::StageLatency;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Paragraph, Row, Table};
use ratatui::Frame;
use rig_bus::clock::now_ns;
use rig_bus::latency::decode_snapshot;
use rig_bus::msg::*;
use rig_bus::topic::latency_service;
use rig_bus::{Bus, Instance, Shutdown, Sub, Topic};
use std::collections::{BTreeMap, VecDeque};
use std::io::IsTerminal;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// A heartbeat older than this marks its process stale (as in `rig status`).
const ALIVE_NS: u64 = 500_000_000;
/// Topic rates are counted over this window.
const RATE_WINDOW_NS: u64 = 1_000_000_000;
/// Latest values older than this are shown as stale.
const FRESH_NS: u64 = 500_000_000;
/// A latency snapshot older than this (they come once a second) is marked stale.
const LATENCY_FRESH_NS: u64 = 3_000_000_000;
/// Safety events kept for the view.
const EVENTS_KEPT: usize = 8;
/// How long an operator request waits for the supervisor's answer (as `rig arm`).
const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);
/// Redraw period.
const TICK: Duration = Duration::from_millis(100);

/// Messages per second of one topic, from the measurement receive times (`t_rx_ns`) the
/// messages carry, so the figure does not depend on when the view drained them.
struct Rate {
    start_ns: u64,
    stamps: VecDeque<u64>,
}

impl Rate {
    fn new(start_ns: u64) -> Self {
        Rate {
            start_ns,
            stamps: VecDeque::new(),
        }
    }

    fn record(&mut self, t_ns: u64) {
        // Samples that queued before the view started would inflate the first second.
        if t_ns >= self.start_ns {
            self.stamps.push_back(t_ns);
        }
    }

    fn prune(&mut self, now: u64) {
        let keep_from = now.saturating_sub(2 * RATE_WINDOW_NS);
        while self.stamps.front().is_some_and(|&t| t < keep_from) {
            self.stamps.pop_front();
        }
    }

    /// Hz over the last window (or since the start, if shorter); None in the first 0.2 s.
    fn hz(&self, now: u64) -> Option<f64> {
        let from = now.saturating_sub(RATE_WINDOW_NS).max(self.start_ns);
        let span = now.saturating_sub(from);
        if span < 200_000_000 {
            return None;
        }
        let n = self.stamps.iter().filter(|&&t| t > from).count();
        Some(n as f64 / (span as f64 / 1e9))
    }
}

/// An operator request waiting for the supervisor's answer on its own thread.
struct Pending {
    what: &'static str,
    since_ns: u64,
    answer: mpsc::Receiver<Result<String, String>>,
}

/// The newest latency snapshot of one stage.
struct LatencyRow {
    stage: StageLatency,
    t_ns: u64,
}

/// What the view shows, as last read from the bus.
pub struct Model {
    instance: Instance,
    heartbeats: Sub<Heartbeat>,
    safety: Sub<SafetyEvent>,
    measurements: Sub<Measurement>,
    states: Sub<State>,
    commands: Sub<Command>,
    actuations: Sub<Actuation>,
    io_status: Sub<IoStatus>,
    latency_subs: Vec<(ProcessKind, Sub<LatencySnapshot>)>,
    now_ns: u64,
    beats: BTreeMap<u8, Heartbeat>,
    /// Newest last.
    events: VecDeque<SafetyEvent>,
    measurement: Option<Measurement>,
    state: Option<State>,
    command: Option<Command>,
    actuation: Option<Actuation>,
    io: Option<IoStatus>,
    /// measurement, state, command, actuation.
    rates: [Rate; 4],
    latency: BTreeMap<(u8, String), LatencyRow>,
    latency_errors: u64,
    confirm_estop: bool,
    pending: Option<Pending>,
    /// The last operator request's outcome (or a note about keys), for the footer.
    note: Option<(u64, Result<String, String>)>,
}

/// What the loop does after a key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Quit,
}

impl Model {
    /// Subscribes to every topic the view shows, in `bus`'s instance.
    pub fn new(bus: &Bus) -> Result<Model, String> {
        let e = |e: rig_bus::BusError| e.to_string();
        let mut latency_subs = Vec::new();
        for kind in ProcessKind::STACK {
            let sub = bus
                .subscriber_named::<LatencySnapshot>(&latency_service(kind), 16)
                .map_err(e)?;
            latency_subs.push((kind, sub));
        }
        let now = now_ns();
        Ok(Model {
            instance: bus.instance().clone(),
            heartbeats: bus.subscriber::<Heartbeat>(128).map_err(e)?,
            safety: bus.subscriber::<SafetyEvent>(64).map_err(e)?,
            measurements: bus.subscriber::<Measurement>(256).map_err(e)?,
            states: bus.subscriber::<State>(256).map_err(e)?,
            commands: bus.subscriber::<Command>(256).map_err(e)?,
            actuations: bus.subscriber::<Actuation>(256).map_err(e)?,
            io_status: bus.subscriber::<IoStatus>(16).map_err(e)?,
            latency_subs,
            now_ns: now,
            beats: BTreeMap::new(),
            events: VecDeque::new(),
            measurement: None,
            state: None,
            command: None,
            actuation: None,
            io: None,
            rates: [
                Rate::new(now),
                Rate::new(now),
                Rate::new(now),
                Rate::new(now),
            ],
            latency: BTreeMap::new(),
            latency_errors: 0,
            confirm_estop: false,
            pending: None,
            note: None,
        })
    }

    /// Drains every subscriber and collects a finished operator request's answer.
    pub fn update(&mut self, now_ns: u64) {
        self.now_ns = now_ns;
        let beats = &mut self.beats;
        self.heartbeats.drain(|b| {
            beats.insert(b.process, *b);
        });
        let events = &mut self.events;
        self.safety.drain(|ev| {
            events.push_back(*ev);
            if events.len() > EVENTS_KEPT {
                events.pop_front();
            }
        });
        let [r_meas, r_state, r_cmd, r_act] = &mut self.rates;
        let last = &mut self.measurement;
        self.measurements.drain(|m| {
            r_meas.record(m.stamp.t_rx_ns);
            *last = Some(*m);
        });
        let last = &mut self.state;
        self.states.drain(|m| {
            r_state.record(m.stamp.t_rx_ns);
            *last = Some(*m);
        });
        let last = &mut self.command;
        self.commands.drain(|m| {
            r_cmd.record(m.stamp.t_rx_ns);
            *last = Some(*m);
        });
        let last = &mut self.actuation;
        self.actuations.drain(|m| {
            r_act.record(m.stamp.t_rx_ns);
            *last = Some(*m);
        });
        for r in &mut self.rates {
            r.prune(now_ns);
        }
        let last = &mut self.io;
        self.io_status.drain(|s| *last = Some(*s));
        for (kind, sub) in &self.latency_subs {
            let rows = &mut self.latency;
            let errors = &mut self.latency_errors;
            sub.drain(|s| match decode_snapshot(s) {
                Ok(h) => {
                    let q = |x: f64| h.value_at_quantile(x);
                    let stage = s.stage.as_str().to_string();
                    rows.insert(
                        (*kind as u8, stage.clone()),
                        LatencyRow {
                            stage: StageLatency {
                                process: *kind,
                                stage,
                                count: s.count,
                                misses: s.deadline_misses,
                                p: [q(0.5), q(0.9), q(0.99), q(0.999), h.max()],
                            },
                            t_ns: s.t_ns,
                        },
                    );
                }
                Err(_) => *errors += 1,
            });
        }
        if let Some(p) = &self.pending {
            let outcome = match p.answer.try_recv() {
                Ok(answer) => Some(answer),
                Err(mpsc::TryRecvError::Empty) => None,
                Err(mpsc::TryRecvError::Disconnected) => Some(Err(format!(
                    "{}: the request thread ended without an answer",
                    p.what
                ))),
            };
            if let Some(answer) = outcome {
                let what = p.what;
                self.pending = None;
                self.note = Some((
                    now_ns,
                    answer
                        .map(|a| format!("{what}: {a}"))
                        .map_err(|e| format!("{what}: {e}")),
                ));
            }
        }
    }

    /// Sends an [`operator`] request the way `rig arm` / `rig disarm` / `rig estop` do; the
    /// answer shows in the footer once it comes. One request at a time.
    pub fn request(&mut self, code: u8) {
        let what = match code {
            operator::ARM => "arm",
            operator::DISARM => "disarm",
            operator::ESTOP => "e-stop",
            _ => "request",
        };
        if let Some(p) = &self.pending {
            self.note = Some((
                self.now_ns,
                Err(format!(
                    "{what} not sent: the {} request is still waiting for its answer",
                    p.what
                )),
            ));
            return;
        }
        let (tx, rx) = mpsc::channel();
        let instance = self.instance.clone();
        let spawned = std::thread::Builder::new()
            .name("rig-top-operator".into())
            .spawn(move || {
                let answer = Bus::open(&instance, "rig-top-operator")
                    .map_err(|e| e.to_string())
                    .and_then(|bus| crate::operator::request(&bus, code, REQUEST_TIMEOUT));
                let _ = tx.send(answer);
            });
        match spawned {
            Ok(_) => {
                self.pending = Some(Pending {
                    what,
                    since_ns: self.now_ns,
                    answer: rx,
                })
            }
            Err(e) => self.note = Some((self.now_ns, Err(format!("{what}: cannot start: {e}")))),
        }
    }

    /// True while an operator request waits for its answer.
    pub fn request_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// The safety state as the supervisor last applied it: the newest actuation if fresh,
    /// else the supervisor's heartbeat.
    pub fn safety_state(&self) -> &'static str {
        match self.actuation {
            Some(a) if self.age(a.stamp.t_rx_ns) < FRESH_NS => {
                if a.estop == 1 {
                    "e-stopped"
                } else if a.armed == 1 {
                    "armed"
                } else {
                    "disarmed"
                }
            }
            _ => match self.beats.get(&(ProcessKind::Supervisor as u8)) {
                Some(b) if self.age(b.t_ns) < ALIVE_NS => arm_state::name(b.state),
                _ => "unknown (rig-supervisor not alive)",
            },
        }
    }

    fn age(&self, t_ns: u64) -> u64 {
        self.now_ns.saturating_sub(t_ns)
    }
}

/// Handles one key: q / Esc / Ctrl-C quit, `a` arm, `d` disarm, `e` asks for confirmation
/// (`y`) before the e-stop; any other key cancels the confirmation.
pub fn on_key(model: &mut Model, key: KeyEvent) -> Flow {
    if key.kind != KeyEventKind::Press {
        return Flow::Continue;
    }
    if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
        return Flow::Quit;
    }
    if model.confirm_estop {
        model.confirm_estop = false;
        if matches!(key.code, KeyCode::Char('y') | KeyCode::Char('Y')) {
            model.request(operator::ESTOP);
        } else {
            model.note = Some((model.now_ns, Ok("e-stop cancelled".into())));
        }
        return Flow::Continue;
    }
    match key.code {
        KeyCode::Char('q') | KeyCode::Esc => return Flow::Quit,
        KeyCode::Char('a') => model.request(operator::ARM),
        KeyCode::Char('d') => model.request(operator::DISARM),
        KeyCode::Char('e') => model.confirm_estop = true,
        _ => {}
    }
    Flow::Continue
}

fn fmt_age(ns: u64) -> String {
    if ns < 1_000_000_000 {
        format!("{} ms", ns / 1_000_000)
    } else if ns < 100_000_000_000 {
        format!("{:.1} s", ns as f64 / 1e9)
    } else {
        format!("{:.0} s", ns as f64 / 1e9)
    }
}

fn heartbeat_state(kind: Option<ProcessKind>, state: u8) -> String {
    match kind {
        Some(ProcessKind::Supervisor) => arm_state::name(state).to_string(),
        Some(ProcessKind::Io) => if state == 1 { "link up" } else { "link down" }.to_string(),
        Some(ProcessKind::Simplant) => {
            use simplant_state::*;
            let mut s = match state & 3 {
                IDLE => "idle",
                STREAMING => "streaming",
                STOPPED => "X latched",
                _ => "unknown",
            }
            .to_string();
            if state & LOCK_STEP != 0 {
                s.push_str(", lock-step");
            }
            if state & AT_GATE != 0 {
                s.push_str(", at gate");
            }
            s
        }
        _ if state == 0 => "-".to_string(),
        _ => format!("state {state}"),
    }
}

fn safety_style(state: &str) -> Style {
    match state {
        "armed" => Style::new().fg(Color::Yellow).add_modifier(Modifier::BOLD),
        "disarmed" => Style::new().fg(Color::Green),
        _ => Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
    }
}

fn header_style() -> Style {
    Style::new().add_modifier(Modifier::BOLD)
}

/// Draws the whole view from `model`; no I/O, so tests render it into a `TestBackend`.
pub fn draw(frame: &mut Frame, model: &Model) {
    let [header, top, plant, link, latency, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(10),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Min(4),
        Constraint::Length(2),
    ])
    .areas(frame.area());
    let [processes, safety] =
        Layout::horizontal([Constraint::Length(72), Constraint::Fill(1)]).areas(top);
    draw_header(frame, header, model);
    draw_processes(frame, processes, model);
    draw_safety(frame, safety, model);
    draw_plant(frame, plant, model);
    draw_link(frame, link, model);
    draw_latency(frame, latency, model);
    draw_footer(frame, footer, model);
}

fn draw_header(frame: &mut Frame, area: Rect, model: &Model) {
    let alive = ProcessKind::STACK
        .iter()
        .filter(|k| {
            model
                .beats
                .get(&(**k as u8))
                .is_some_and(|b| model.age(b.t_ns) < ALIVE_NS)
        })
        .count();
    let state = model.safety_state();
    let line = Line::from(vec![
        Span::styled(" rig top", header_style()),
        Span::raw(format!(
            "  instance {}  ·  {alive}/{} processes alive  ·  ",
            model.instance.name(),
            ProcessKind::STACK.len()
        )),
        Span::styled(state.to_uppercase(), safety_style(state)),
    ]);
    frame.render_widget(Paragraph::new(line), area);
}

fn draw_processes(frame: &mut Frame, area: Rect, model: &Model) {
    let mut kinds: Vec<ProcessKind> = ProcessKind::STACK.to_vec();
    for code in model.beats.keys() {
        if let Some(k) = ProcessKind::from_code(*code) {
            if !kinds.contains(&k) {
                kinds.push(k);
            }
        }
    }
    let rows = kinds
        .iter()
        .map(|kind| match model.beats.get(&(*kind as u8)) {
            Some(b) => {
                let age = model.age(b.t_ns);
                let alive = age < ALIVE_NS;
                Row::new(vec![
                    Cell::from(kind.binary()),
                    Cell::from(b.pid.to_string()),
                    Cell::from(if alive { "alive" } else { "stale" }).style(if alive {
                        Style::new().fg(Color::Green)
                    } else {
                        Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
                    }),
                    Cell::from(fmt_age(age)),
                    Cell::from(b.restarts.to_string()),
                    Cell::from(fmt_age(b.t_ns.saturating_sub(b.t_start_ns))),
                    Cell::from(b.cycles.to_string()),
                    Cell::from(heartbeat_state(Some(*kind), b.state)),
                ])
            }
            None => Row::new(vec![
                Cell::from(kind.binary()),
                Cell::from("-"),
                Cell::from("never").style(Style::new().fg(Color::Red)),
                Cell::from("-"),
                Cell::from("-"),
                Cell::from("-"),
                Cell::from("-"),
                Cell::from(""),
            ]),
        });
    let table = titled_table(
        rows,
        &[
            ("process", Constraint::Length(14)),
            ("pid", Constraint::Length(7)),
            ("beat", Constraint::Length(5)),
            ("age", Constraint::Length(7)),
            ("rst", Constraint::Length(3)),
            ("up", Constraint::Length(7)),
            ("cycles", Constraint::Length(8)),
            ("state", Constraint::Fill(1)),
        ],
        " processes (heartbeats) ".to_string(),
    );
    frame.render_widget(table, area);
}

fn draw_safety(frame: &mut Frame, area: Rect, model: &Model) {
    let state = model.safety_state();
    let mut lines = vec![Line::from(vec![
        Span::raw("safety state: "),
        Span::styled(state, safety_style(state)),
    ])];
    if let Some(a) = model.actuation {
        lines.push(Line::raw(format!(
            "last reason: {}",
            reason::name(a.reason)
        )));
    }
    if model.events.is_empty() {
        lines.push(Line::raw("no transitions seen yet"));
    } else {
        lines.push(Line::styled("transitions, newest first:", header_style()));
    }
    for ev in model.events.iter().rev() {
        let what = if ev.refused == 1 {
            format!("refused ({})", arm_state::name(ev.to))
        } else {
            format!("{} → {}", arm_state::name(ev.from), arm_state::name(ev.to))
        };
        let text = format!(
            "{:>6}  {what}: {}",
            fmt_age(model.age(ev.t_ns)),
            reason::name(ev.reason)
        );
        let style = if ev.refused == 1 {
            Style::new().fg(Color::Red)
        } else {
            Style::new()
        };
        lines.push(Line::styled(text, style));
        let detail = ev.detail.as_str();
        if !detail.is_empty() {
            lines.push(Line::styled(format!("        {detail}"), style));
        }
    }
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" safety (rig/safety) ")),
        area,
    );
}

fn draw_plant(frame: &mut Frame, area: Rect, model: &Model) {
    let now = model.now_ns;
    let stale = |t: u64| -> Style {
        if now.saturating_sub(t) < FRESH_NS {
            Style::new()
        } else {
            Style::new().fg(Color::DarkGray)
        }
    };
    let rate = |i: usize| match model.rates[i].hz(now) {
        Some(hz) => format!("{hz:.1} Hz"),
        None => "- Hz".into(),
    };
    let age = |t: Option<u64>| t.map(|t| fmt_age(model.age(t))).unwrap_or("-".into());
    let none = || "no message yet".to_string();
    let meas = model
        .measurement
        .map(|m| {
            format!(
                "θ {:+.4} rad  φ {:+.4} rad  τ measured {:+.3} N·m  board time {:.3} s",
                m.theta, m.phi, m.tau_measured, m.t_board_s
            )
        })
        .unwrap_or_else(none);
    let state = model
        .state
        .map(|s| {
            format!(
                "θ {:+.4} rad  φ {:+.4} rad  θ̇ {:+.3} rad/s  φ̇ {:+.3} rad/s  {}{}",
                s.theta,
                s.phi,
                s.theta_dot,
                s.phi_dot,
                EstimatorKind::from_code(s.estimator)
                    .map(|k| k.name())
                    .unwrap_or("?"),
                if s.valid == 1 { "" } else { " (warming up)" }
            )
        })
        .unwrap_or_else(none);
    let cmd = model
        .command
        .map(|c| {
            format!(
                "mode {}  τ requested {:+.3} N·m",
                ControllerMode::from_code(c.mode)
                    .map(|m| m.name())
                    .unwrap_or("unknown"),
                c.tau_request
            )
        })
        .unwrap_or_else(none);
    let act = model
        .actuation
        .map(|a| {
            format!(
                "τ applied {:+.3} N·m  armed {}  e-stop {}  reason {}",
                a.tau,
                if a.armed == 1 { "yes" } else { "no" },
                if a.estop == 1 { "LATCHED" } else { "no" },
                reason::name(a.reason)
            )
        })
        .unwrap_or_else(none);
    let t = [
        model.measurement.map(|m| m.stamp.t_rx_ns),
        model.state.map(|m| m.stamp.t_rx_ns),
        model.command.map(|m| m.stamp.t_rx_ns),
        model.actuation.map(|m| m.stamp.t_rx_ns),
    ];
    let values = [meas, state, cmd, act];
    let names = [
        Measurement::NAME,
        State::NAME,
        Command::NAME,
        Actuation::NAME,
    ];
    let rows = (0..4).map(|i| {
        Row::new(vec![
            Cell::from(names[i]),
            Cell::from(rate(i)),
            Cell::from(age(t[i])),
            Cell::from(values[i].clone()),
        ])
        .style(t[i].map(stale).unwrap_or_default())
    });
    let table = titled_table(
        rows,
        &[
            ("topic", Constraint::Length(16)),
            ("rate", Constraint::Length(9)),
            ("age", Constraint::Length(7)),
            ("latest", Constraint::Fill(1)),
        ],
        " plant ".to_string(),
    );
    frame.render_widget(table, area);
}

fn draw_link(frame: &mut Frame, area: Rect, model: &Model) {
    let block = Block::bordered().title(" link (rig-io, rig/io/status) ");
    let Some(s) = model.io else {
        frame.render_widget(
            Paragraph::new("no status from rig-io yet").block(block),
            area,
        );
        return;
    };
    let lines = vec![
        Line::from(vec![
            if s.link_up == 1 {
                Span::styled("link up", Style::new().fg(Color::Green))
            } else {
                Span::styled(
                    "link DOWN",
                    Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
                )
            },
            Span::raw(format!(
                "  {}  status {} old  link losses {}",
                s.port.as_str(),
                fmt_age(model.age(s.t_ns)),
                s.link_losses
            )),
        ]),
        Line::raw(format!(
            "frames {}  echoes {}  commands sent {}  malformed lines {}  overlong lines {}  \
             garbage bytes {}  out-of-range {}",
            s.frames,
            s.echoes,
            s.commands_sent,
            s.malformed,
            s.overlong,
            s.garbage_bytes,
            s.out_of_range
        )),
        Line::raw(format!(
            "deadline misses {} (superseded {}, timed out {})  late actuations {}  \
             missed frames {}  board-time wraps {}",
            s.deadline_misses,
            s.superseded,
            s.answer_timeouts,
            s.late_actuations,
            s.missed_frames,
            s.time_wraps
        )),
        Line::raw(format!(
            "watchdog zero-duty {} (cuts {})  echo mismatches {}  echoes missing {}",
            s.watchdog_zero, s.watchdog_cuts, s.echo_mismatches, s.echo_missing
        )),
    ];
    frame.render_widget(Paragraph::new(lines).block(block), area);
}

fn draw_latency(frame: &mut Frame, area: Rect, model: &Model) {
    let us = |ns: u64| format!("{:.1}", ns as f64 / 1000.0);
    let rows = model.latency.values().map(|r| {
        let s = &r.stage;
        let old = model.age(r.t_ns) >= LATENCY_FRESH_NS;
        Row::new(vec![
            format!("{}/{}", s.process.name(), s.stage),
            s.count.to_string(),
            us(s.p[0]),
            us(s.p[2]),
            us(s.p[4]),
            s.misses.to_string(),
            fmt_age(model.age(r.t_ns)),
        ])
        .style(if old {
            Style::new().fg(Color::DarkGray)
        } else {
            Style::new()
        })
    });
    let title = if model.latency_errors > 0 {
        format!(
            " latency (rig/latency/*, since each process started; {} undecodable) ",
            model.latency_errors
        )
    } else {
        " latency (rig/latency/*, since each process started) ".to_string()
    };
    let table = titled_table(
        rows,
        &[
            ("stage", Constraint::Length(24)),
            ("count", Constraint::Length(9)),
            ("p50 µs", Constraint::Length(9)),
            ("p99 µs", Constraint::Length(9)),
            ("max µs", Constraint::Length(9)),
            ("misses", Constraint::Length(7)),
            ("snapshot", Constraint::Length(9)),
        ],
        title,
    );
    frame.render_widget(table, area);
}

/// A bordered table with a styled header: (header, width) per column.
fn titled_table<'a>(
    rows: impl IntoIterator<Item = Row<'a>>,
    columns: &[(&'a str, Constraint)],
    title: String,
) -> Table<'a> {
    Table::new(rows, columns.iter().map(|c| c.1))
        .header(Row::new(columns.iter().map(|c| c.0)).style(header_style()))
        .block(Block::bordered().title(title))
}

fn draw_footer(frame: &mut Frame, area: Rect, model: &Model) {
    let status = match (&model.pending, &model.note) {
        (Some(p), _) => Line::raw(format!(
            "{}: waiting for rig-supervisor's answer ({})",
            p.what,
            fmt_age(model.age(p.since_ns))
        )),
        (None, Some((t, Ok(text)))) => {
            Line::raw(format!("{text}  ({} ago)", fmt_age(model.age(*t))))
        }
        (None, Some((t, Err(text)))) => Line::styled(
            format!("{text}  ({} ago)", fmt_age(model.age(*t))),
            Style::new().fg(Color::Red),
        ),
        (None, None) => Line::raw(""),
    };
    let keys = if model.confirm_estop {
        Line::styled(
            " E-STOP? It sends X to the board, latched until the board is power-cycled. \
             Press y to confirm, any other key cancels. ",
            Style::new()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
        )
    } else {
        Line::raw(" q/Esc quit   a arm   d disarm   e e-stop (asks to confirm)")
    };
    frame.render_widget(Paragraph::new(vec![status, keys]), area);
}

/// Restores the terminal when dropped: on every return and while unwinding from a panic
/// (ratatui's panic hook restores it too, before the message is printed).
struct RestoreTerminal;

impl Drop for RestoreTerminal {
    fn drop(&mut self) {
        ratatui::restore();
        let _ = ratatui::crossterm::execute!(std::io::stdout(), ratatui::crossterm::cursor::Show);
    }
}

/// `rig top`: the live view until q, Esc, Ctrl-C, SIGINT, SIGTERM or SIGHUP.
pub fn run(instance: &Instance) -> Result<(), String> {
    if !std::io::stdout().is_terminal() {
        return Err(
            "rig top needs a terminal and stdout is not one; for a one-shot text report use \
             `rig status`"
                .into(),
        );
    }
    let bus = Bus::open(instance, "rig-top").map_err(|e| e.to_string())?;
    let mut model = Model::new(&bus)?;
    // Raw mode turns Ctrl-C into a key; these are signals sent from elsewhere (kill, a
    // closed terminal): they set a flag the loop sees within one tick.
    let shutdown = Shutdown::install();
    let hangup = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let _ = signal_hook::flag::register(signal_hook::consts::SIGHUP, hangup.clone());
    let _restore = RestoreTerminal;
    let mut terminal =
        ratatui::try_init().map_err(|e| format!("cannot set up the terminal: {e}"))?;
    let mut next_draw = Instant::now();
    loop {
        if shutdown.requested() || hangup.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(());
        }
        if Instant::now() >= next_draw {
            model.update(now_ns());
            terminal
                .draw(|f| draw(f, &model))
                .map_err(|e| format!("cannot draw: {e}"))?;
            next_draw = Instant::now() + TICK;
        }
        let timeout = next_draw.saturating_duration_since(Instant::now());
        let ready = match event::poll(timeout) {
            Ok(r) => r,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => false,
            Err(e) => return Err(format!("cannot read the terminal: {e}")),
        };
        if !ready {
            continue;
        }
        match event::read() {
            Ok(Event::Key(key)) => {
                if on_key(&mut model, key) == Flow::Quit {
                    return Ok(());
                }
                next_draw = Instant::now(); // show the key's effect at once
            }
            Ok(Event::Resize(..)) => next_draw = Instant::now(),
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("cannot read the terminal: {e}")),
        }
    }
}
