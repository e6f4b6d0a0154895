//! `rig top`: a live terminal view of a running stack, for the engineer at the rig.
//!
//! [`Model`] holds what the bus said ([`Model::update`] drains every subscriber); [`draw`] is a
//! pure function of the model; [`on_key`] turns a key into an operator request through the
//! same path as `rig arm` / `rig disarm` ([`rig_launch::operator::request`]) and `rig estop`
//! ([`rig_launch::operator::estop`]: recorded in the instance, asked of the supervisor and of rig-io
//! directly), each on a thread of its own so the view keeps refreshing while they wait for
//! their answers. `e` e-stops at once; `a` asks "arm? y/n" first. [`run`] is the loop: ~10
//! redraws a second, waiting on the terminal with a timeout, never spinning. It is on no
//! control path, so it allocates freely.

use crate::status::{fmt_ago, ProcessEvents, StageLatency};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Paragraph, Row, Table, Wrap};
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
/// How long the e-stop waits for the supervisor's answer, then for rig-io's status (as
/// `rig estop`; on its own thread, so at most twice this before the footer says the outcome).
const ESTOP_TIMEOUT: Duration = Duration::from_secs(1);
/// rig-io's status comes once a second: older than this, its e-stop state is marked stale.
const IO_STATUS_FRESH_NS: u64 = 3_000_000_000;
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
    lifecycle: Sub<Lifecycle>,
    /// Run-time parameter changes and refusals (`rig param`, Foxglove), shown as the note.
    params: Sub<ParamEvent>,
    latency_subs: Vec<(ProcessKind, Sub<LatencySnapshot>)>,
    now_ns: u64,
    beats: BTreeMap<u8, Heartbeat>,
    /// The second instances of a standby pair (`rig up --standby`), by process code.
    standby_beats: BTreeMap<u8, Heartbeat>,
    /// Newest last.
    events: VecDeque<SafetyEvent>,
    measurement: Option<Measurement>,
    state: Option<State>,
    command: Option<Command>,
    actuation: Option<Actuation>,
    io: Option<IoStatus>,
    /// Hang kills and the latest event per process, from `rig/lifecycle`.
    process_events: ProcessEvents,
    /// The instance's e-stop record ([`rig_bus::estop::latched`]), as last read.
    estop_record: Option<String>,
    /// measurement, state, command, actuation.
    rates: [Rate; 4],
    latency: BTreeMap<(u8, String), LatencyRow>,
    latency_errors: u64,
    /// `a` was pressed: "arm? y/n" is showing.
    confirm_arm: bool,
    /// An arm or disarm request waiting for its answer.
    pending: Option<Pending>,
    /// An e-stop under way (never held up by `pending`).
    estop_pending: Option<Pending>,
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
                .reader_named::<LatencySnapshot>(&latency_service(kind), 16)
                .map_err(e)?;
            latency_subs.push((kind, sub));
        }
        let now = now_ns();
        Ok(Model {
            instance: bus.instance().clone(),
            heartbeats: bus.reader::<Heartbeat>(128).map_err(e)?,
            safety: bus.reader::<SafetyEvent>(64).map_err(e)?,
            measurements: bus.reader::<Measurement>(256).map_err(e)?,
            states: bus.reader::<State>(256).map_err(e)?,
            commands: bus.reader::<Command>(256).map_err(e)?,
            actuations: bus.reader::<Actuation>(256).map_err(e)?,
            io_status: bus.reader::<IoStatus>(16).map_err(e)?,
            lifecycle: bus.reader::<Lifecycle>(64).map_err(e)?,
            params: bus.reader::<ParamEvent>(64).map_err(e)?,
            latency_subs,
            now_ns: now,
            beats: BTreeMap::new(),
            standby_beats: BTreeMap::new(),
            events: VecDeque::new(),
            measurement: None,
            state: None,
            command: None,
            actuation: None,
            io: None,
            process_events: ProcessEvents::new(EVENTS_KEPT),
            estop_record: rig_bus::estop::latched(bus.instance()),
            rates: [
                Rate::new(now),
                Rate::new(now),
                Rate::new(now),
                Rate::new(now),
            ],
            latency: BTreeMap::new(),
            latency_errors: 0,
            confirm_arm: false,
            pending: None,
            estop_pending: None,
            note: None,
        })
    }

    /// Drains every subscriber and collects a finished operator request's answer.
    pub fn update(&mut self, now_ns: u64) {
        self.now_ns = now_ns;
        let (beats, standby) = (&mut self.beats, &mut self.standby_beats);
        self.heartbeats.drain(|b| {
            if b.replica == 0 {
                beats.insert(b.process, *b);
            } else {
                standby.insert(b.process, *b);
            }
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
        let process_events = &mut self.process_events;
        self.lifecycle.drain(|ev| process_events.record(ev));
        let note = &mut self.note;
        self.params.drain(|ev| match ev.status {
            param_status::APPLIED => {
                *note = Some((
                    ev.t_ns,
                    Ok(format!("param {}", rig_bus::params::describe(ev))),
                ))
            }
            param_status::REFUSED => {
                *note = Some((
                    ev.t_ns,
                    Err(format!("param {}", rig_bus::params::describe(ev))),
                ))
            }
            _ => {}
        });
        // A small file in the runtime directory; ten reads a second cost nothing here.
        self.estop_record = rig_bus::estop::latched(&self.instance);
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
        for slot in [&mut self.pending, &mut self.estop_pending] {
            if let Some(note) = collect(slot, now_ns) {
                self.note = Some(note);
            }
        }
    }

    /// Sends an [`operator`] request the way `rig arm` / `rig disarm` do; the answer shows in
    /// the footer once it comes. One arm/disarm request at a time; [`operator::ESTOP`] goes to
    /// [`Model::estop`], which nothing holds up.
    pub fn request(&mut self, code: u8) {
        let what = match code {
            operator::ARM => "arm",
            operator::DISARM => "disarm",
            operator::ESTOP => return self.estop(),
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
                    .and_then(|bus| rig_launch::operator::request(&bus, code, REQUEST_TIMEOUT));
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

    /// The e-stop as `rig estop` does it ([`rig_launch::operator::estop`]): recorded in the
    /// instance, asked of the supervisor and of rig-io, then rig-io's status read back. On a
    /// thread, at once, whatever else is waiting; the outcome shows in the footer within about
    /// twice [`ESTOP_TIMEOUT`]. A second `e` while one is under way only says so: the first
    /// has already written the record and sent the requests.
    pub fn estop(&mut self) {
        if let Some(p) = &self.estop_pending {
            self.note = Some((
                self.now_ns,
                Ok(format!(
                    "e-stop already under way (sent {} ago)",
                    fmt_ago(self.age(p.since_ns))
                )),
            ));
            return;
        }
        let (tx, rx) = mpsc::channel();
        let instance = self.instance.clone();
        let spawned = std::thread::Builder::new()
            .name("rig-top-estop".into())
            .spawn(move || {
                let answer = match Bus::open(&instance, "rig-top-estop") {
                    Ok(bus) => {
                        let o = rig_launch::operator::estop(&bus, ESTOP_TIMEOUT);
                        let text = o.lines.join("; ");
                        if o.board_reached {
                            Ok(text)
                        } else {
                            Err(text)
                        }
                    }
                    // No bus: the record at least, which every process that starts obeys.
                    Err(e) => Err(format!(
                        "cannot open the bus ({e}); {}",
                        record_estop(&instance)
                    )),
                };
                let _ = tx.send(answer);
            });
        match spawned {
            Ok(_) => {
                self.estop_pending = Some(Pending {
                    what: "e-stop",
                    since_ns: self.now_ns,
                    answer: rx,
                })
            }
            Err(e) => {
                let recorded = record_estop(&self.instance);
                self.note = Some((
                    self.now_ns,
                    Err(format!(
                        "e-stop: cannot start its thread ({e}); {recorded}; run `rig estop`"
                    )),
                ))
            }
        }
    }

    /// True while an arm or disarm request waits for its answer.
    pub fn request_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// True while an e-stop waits for the supervisor's answer and rig-io's status.
    pub fn estop_pending(&self) -> bool {
        self.estop_pending.is_some()
    }

    /// The footer's note: the last request's outcome (Ok: done; Err: refused, unanswered or,
    /// for the e-stop, the board not reached), or a note about a key.
    pub fn note(&self) -> Option<Result<&str, &str>> {
        self.note.as_ref().map(|(_, r)| match r {
            Ok(t) => Ok(t.as_str()),
            Err(t) => Err(t.as_str()),
        })
    }

    /// True while "arm? y/n" is showing.
    pub fn confirming_arm(&self) -> bool {
        self.confirm_arm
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

/// Takes the answer of a finished request out of `slot`, as a footer note.
fn collect(slot: &mut Option<Pending>, now_ns: u64) -> Option<(u64, Result<String, String>)> {
    let p = slot.as_ref()?;
    let answer = match p.answer.try_recv() {
        Ok(answer) => answer,
        Err(mpsc::TryRecvError::Empty) => return None,
        Err(mpsc::TryRecvError::Disconnected) => {
            Err("the request thread ended without an answer".to_string())
        }
    };
    let what = p.what;
    *slot = None;
    Some((
        now_ns,
        answer
            .map(|a| format!("{what}: {a}"))
            .map_err(|e| format!("{what}: {e}")),
    ))
}

/// Writes the e-stop record directly (when the bus or a thread is not to be had), for the note.
fn record_estop(instance: &Instance) -> String {
    match rig_bus::estop::latch(instance, "rig top") {
        Ok(()) => format!(
            "e-stop recorded in {} (processes that start stay stopped; the running ones were \
             NOT asked)",
            rig_bus::estop::path(instance).display()
        ),
        Err(e) => format!("e-stop NOT recorded either: {e}"),
    }
}

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyAction {
    /// Nothing (an unbound key, or a release).
    None,
    Quit,
    /// `a`: show "arm? y/n".
    AskArm,
    /// `y` after `a`.
    Arm,
    /// Any other key after `a`.
    CancelArm,
    Disarm,
    /// `e`: at once, also while "arm? y/n" is showing.
    Estop,
}

/// The action of `key`, given whether "arm? y/n" is showing. Ctrl-C always quits and `e`
/// always e-stops; while the arm question shows, `y` arms and every other key only cancels it.
pub fn key_action(confirming_arm: bool, key: KeyEvent) -> KeyAction {
    if key.kind != KeyEventKind::Press {
        return KeyAction::None;
    }
    if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
        return KeyAction::Quit;
    }
    if matches!(key.code, KeyCode::Char('e') | KeyCode::Char('E')) {
        return KeyAction::Estop;
    }
    if confirming_arm {
        return match key.code {
            KeyCode::Char('y') | KeyCode::Char('Y') => KeyAction::Arm,
            _ => KeyAction::CancelArm,
        };
    }
    match key.code {
        KeyCode::Char('q') | KeyCode::Esc => KeyAction::Quit,
        KeyCode::Char('a') => KeyAction::AskArm,
        KeyCode::Char('d') => KeyAction::Disarm,
        _ => KeyAction::None,
    }
}

/// Handles one key ([`key_action`]): q / Esc / Ctrl-C quit; `e` e-stops at once
/// ([`Model::estop`]); `a` asks "arm? y/n" and `y` then arms, any other key cancels;
/// `d` disarms at once.
pub fn on_key(model: &mut Model, key: KeyEvent) -> Flow {
    match key_action(model.confirm_arm, key) {
        KeyAction::None => {}
        KeyAction::Quit => return Flow::Quit,
        KeyAction::AskArm => model.confirm_arm = true,
        KeyAction::Arm => {
            model.confirm_arm = false;
            model.request(operator::ARM);
        }
        KeyAction::CancelArm => {
            model.confirm_arm = false;
            model.note = Some((model.now_ns, Ok("arm cancelled".into())));
        }
        KeyAction::Disarm => model.request(operator::DISARM),
        KeyAction::Estop => {
            model.confirm_arm = false;
            model.estop();
        }
    }
    Flow::Continue
}

fn heartbeat_state(kind: Option<ProcessKind>, state: u8) -> String {
    match kind {
        Some(ProcessKind::Supervisor) => arm_state::name(state).to_string(),
        Some(ProcessKind::Io) => match state {
            rig_bus::msg::io_state::LINK_UP => "link up (has the port)",
            rig_bus::msg::io_state::STANDBY => "standby (watching)",
            _ => "link down",
        }
        .to_string(),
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
        Some(ProcessKind::Logger) => match state {
            rig_bus::msg::logger_state::WRITING => "writing".to_string(),
            rig_bus::msg::logger_state::NOT_WRITING => "NOT WRITING".to_string(),
            _ => format!("state {state}"),
        },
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
    // The processes table and the safety panel take the whole width: the hang and lifecycle
    // columns and the e-stop record do not fit side by side in 120 columns.
    let kinds = process_kinds(model);
    let [header, processes, safety, plant, link, latency, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length((kinds.len() + model.standby_beats.len()) as u16 + 3),
        Constraint::Length(10),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Min(4),
        Constraint::Length(3),
    ])
    .areas(frame.area());
    draw_header(frame, header, model);
    draw_processes(frame, processes, model);
    draw_safety(frame, safety, model);
    draw_plant(frame, plant, model);
    draw_link(frame, link, model);
    draw_latency(frame, latency, model);
    draw_footer(frame, footer, model);
}

/// The view of `model` drawn into an off-screen `TestBackend` of `width` × `height` cells, as
/// text: one line per row. What the tests read (here and in `tests/top_e2e.rs`).
pub fn render_text(model: &Model, width: u16, height: u16) -> String {
    let mut terminal = ratatui::Terminal::new(ratatui::backend::TestBackend::new(width, height))
        .expect("a test terminal");
    terminal
        .draw(|f| draw(f, model))
        .expect("draw into the test backend");
    let buf = terminal.backend().buffer();
    let mut out = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            out.push_str(buf[(x, y)].symbol());
        }
        out.push('\n');
    }
    out
}

/// The words of a line of the drawn view ([`render_text`]), without the tables' borders.
pub fn words(line: &str) -> Vec<&str> {
    line.split(|c: char| c.is_whitespace() || c == '│')
        .filter(|w| !w.is_empty())
        .collect()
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
    let mut spans = vec![
        Span::styled(" rig top", header_style()),
        Span::raw(format!(
            "  instance {}  ·  {alive}/{} processes alive  ·  ",
            model.instance.name(),
            ProcessKind::STACK.len()
        )),
        Span::styled(state.to_uppercase(), safety_style(state)),
    ];
    if model.estop_record.is_some() {
        spans.push(Span::raw("  ·  "));
        spans.push(Span::styled("E-STOP RECORDED", safety_style("e-stopped")));
    }
    let line = Line::from(spans);
    frame.render_widget(Paragraph::new(line), area);
}

/// The stack's processes, then any other process that sent a heartbeat.
fn process_kinds(model: &Model) -> Vec<ProcessKind> {
    let mut kinds: Vec<ProcessKind> = ProcessKind::STACK.to_vec();
    for code in model.beats.keys() {
        if let Some(k) = ProcessKind::from_code(*code) {
            if !kinds.contains(&k) {
                kinds.push(k);
            }
        }
    }
    kinds
}

/// The hang-kill count and the latest lifecycle event of a process, styled: red when the
/// event says it died, hung or was given up on.
fn lifecycle_cells(model: &Model, kind: ProcessKind) -> [Cell<'static>; 2] {
    let hung = model.process_events.hung(kind);
    let hung = Cell::from(hung.to_string()).style(if hung > 0 {
        Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
    } else {
        Style::new()
    });
    let bad = model
        .process_events
        .latest
        .get(&(kind as u8))
        .is_some_and(|ev| {
            matches!(
                ev.event,
                lifecycle_event::HUNG | lifecycle_event::EXITED | lifecycle_event::GAVE_UP
            )
        });
    let latest = Cell::from(model.process_events.latest_text(kind, model.now_ns)).style(if bad {
        Style::new().fg(Color::Red)
    } else {
        Style::new()
    });
    [hung, latest]
}

fn draw_processes(frame: &mut Frame, area: Rect, model: &Model) {
    // Under standby each pair's second instance has a row of its own, after the first's.
    let instances = process_kinds(model).into_iter().flat_map(|kind| {
        let second = model.standby_beats.contains_key(&(kind as u8));
        (0..if second { 2u8 } else { 1 }).map(move |r| (kind, r))
    });
    let rows = instances.map(|(kind, replica)| {
        let [hung, latest] = lifecycle_cells(model, kind);
        let beats = if replica == 0 {
            &model.beats
        } else {
            &model.standby_beats
        };
        let name = rig_bus::process::node_name(kind, replica);
        match beats.get(&(kind as u8)) {
            Some(b) => {
                let age = model.age(b.t_ns);
                let alive = age < ALIVE_NS;
                Row::new(vec![
                    Cell::from(name),
                    Cell::from(b.pid.to_string()),
                    Cell::from(if alive { "alive" } else { "stale" }).style(if alive {
                        Style::new().fg(Color::Green)
                    } else {
                        Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
                    }),
                    Cell::from(fmt_ago(age)),
                    Cell::from(b.restarts.to_string()),
                    hung,
                    Cell::from(fmt_ago(b.t_ns.saturating_sub(b.t_start_ns))),
                    Cell::from(b.cycles.to_string()),
                    Cell::from(heartbeat_state(Some(kind), b.state)),
                    latest,
                ])
            }
            None => Row::new(vec![
                Cell::from(name),
                Cell::from("-"),
                Cell::from("never").style(Style::new().fg(Color::Red)),
                Cell::from("-"),
                Cell::from("-"),
                hung,
                Cell::from("-"),
                Cell::from("-"),
                Cell::from(""),
                latest,
            ]),
        }
    });
    let table = titled_table(
        rows,
        &[
            ("process", Constraint::Length(18)),
            ("pid", Constraint::Length(7)),
            ("beat", Constraint::Length(5)),
            ("age", Constraint::Length(7)),
            ("rst", Constraint::Length(3)),
            ("hung", Constraint::Length(4)),
            ("up", Constraint::Length(7)),
            ("cycles", Constraint::Length(8)),
            ("state", Constraint::Length(22)),
            ("last event (rig/lifecycle)", Constraint::Fill(1)),
        ],
        " processes (heartbeats; hung = killed as hung by rig up, in the events seen) ".to_string(),
    );
    frame.render_widget(table, area);
}

fn draw_safety(frame: &mut Frame, area: Rect, model: &Model) {
    let state = model.safety_state();
    let mut first = vec![
        Span::raw("safety state: "),
        Span::styled(state, safety_style(state)),
    ];
    if let Some(why) = last_reason(model) {
        first.push(Span::raw(format!("    last reason: {}", reason::name(why))));
    }
    let mut lines = vec![Line::from(first)];
    lines.extend(estop_lines(model));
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
            fmt_ago(model.age(ev.t_ns)),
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
        Paragraph::new(lines)
            .block(Block::bordered().title(" safety (rig/safety, e-stop record, rig/io/status) ")),
        area,
    );
}

/// The [`reason`] of the newest of: the latest actuation, the latest transition. Once the
/// board stops streaming (an e-stop, a reset, an unplug) no actuation comes, and the
/// transition that followed is the newer news.
fn last_reason(model: &Model) -> Option<u8> {
    let act = model.actuation.map(|a| (a.stamp.t_rx_ns, a.reason));
    let ev = model
        .events
        .iter()
        .rev()
        .find(|e| e.refused == 0)
        .map(|e| (e.t_ns, e.reason));
    match (act, ev) {
        (Some(a), Some(e)) => Some(if e.0 > a.0 { e.1 } else { a.1 }),
        (a, e) => a.or(e).map(|x| x.1),
    }
}

/// The e-stop record and rig-io's e-stop state, one line each.
fn estop_lines(model: &Model) -> [Line<'static>; 2] {
    let alarm = Style::new().fg(Color::Red).add_modifier(Modifier::BOLD);
    let record = match &model.estop_record {
        Some(text) => Line::from(vec![
            Span::raw("e-stop record: "),
            Span::styled("LATCHED", alarm),
            Span::raw(format!("  {text}")),
        ]),
        None => Line::raw("e-stop record: none"),
    };
    let io = match model.io {
        Some(s) => {
            let age = model.age(s.t_ns);
            let stale = if age >= IO_STATUS_FRESH_NS {
                format!("  (status {} old: is rig-io running?)", fmt_ago(age))
            } else {
                String::new()
            };
            let state = io_estop::name(s.estop);
            Line::from(vec![
                Span::raw("e-stop at rig-io: "),
                if s.estop == io_estop::NONE {
                    Span::raw(state)
                } else {
                    Span::styled(state, alarm)
                },
                Span::raw(stale),
            ])
        }
        None => Line::raw("e-stop at rig-io: unknown (no status from rig-io yet)"),
    };
    [record, io]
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
    let age = |t: Option<u64>| t.map(|t| fmt_ago(model.age(t))).unwrap_or("-".into());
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
                fmt_ago(model.age(s.t_ns)),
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
            fmt_ago(model.age(r.t_ns)),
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
    let [status_area, keys_area] =
        Layout::vertical([Constraint::Length(2), Constraint::Length(1)]).areas(area);
    // Under way first (the e-stop before all), then the newest outcome; an outcome older than
    // the request under way is that request's past, and left out.
    let mut status = Vec::new();
    if let Some(p) = &model.estop_pending {
        status.push(Line::styled(
            format!(
                "e-stop: recorded and sent; waiting for rig-supervisor's answer and rig-io's \
                 status ({})",
                fmt_ago(model.age(p.since_ns))
            ),
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        ));
    }
    let note = model.note.as_ref().map(|(t, r)| {
        let ago = fmt_ago(model.age(*t));
        match r {
            Ok(text) => Line::raw(format!("{text}  ({ago} ago)")),
            Err(text) => Line::styled(format!("{text}  ({ago} ago)"), Style::new().fg(Color::Red)),
        }
    });
    let note_newer = |since: u64| model.note.as_ref().is_some_and(|(t, _)| *t > since);
    match &model.pending {
        Some(p) => {
            let waiting = Line::raw(format!(
                "{}: waiting for rig-supervisor's answer ({})",
                p.what,
                fmt_ago(model.age(p.since_ns))
            ));
            if note_newer(p.since_ns) {
                status.extend(note);
                status.push(waiting);
            } else {
                status.push(waiting);
            }
        }
        None => status.extend(note),
    }
    // The e-stop's outcome is three steps long: let it wrap onto the second line.
    frame.render_widget(
        Paragraph::new(status).wrap(Wrap { trim: true }),
        status_area,
    );
    let keys = if model.confirm_arm {
        Line::styled(
            " arm? y/n  (y arms: the controller's torque reaches the motor; any other key \
             cancels; e still e-stops) ",
            Style::new()
                .fg(Color::Black)
                .bg(Color::Yellow)
                .add_modifier(Modifier::BOLD),
        )
    } else {
        Line::raw(
            " q/Esc quit   a arm (asks y/n)   d disarm   e E-STOP at once (latched until \
             `rig estop --clear`)",
        )
    };
    frame.render_widget(Paragraph::new(keys), keys_area);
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

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::crossterm::event::KeyEventState;
    use rig_launch::clean::PrivateInstance;

    fn press(code: KeyCode) -> KeyEvent {
        KeyEvent::new(code, KeyModifiers::NONE)
    }

    fn ch(c: char) -> KeyEvent {
        press(KeyCode::Char(c))
    }

    fn private(tag: &str) -> PrivateInstance {
        PrivateInstance::new(&rig_testkit::instance_name(tag), true).expect("private instance")
    }

    fn screen(model: &Model) -> String {
        render_text(model, 120, 40)
    }

    /// The words of the processes-table row of `binary`, without the table's borders.
    fn row_words<'a>(screen: &'a str, binary: &str) -> Vec<&'a str> {
        let line = screen
            .lines()
            .find(|l| l.split(['│', ' ']).any(|w| w == binary))
            .unwrap_or_else(|| panic!("no row for {binary}:\n{screen}"));
        words(line)
    }

    #[test]
    fn e_estops_at_once_and_arming_needs_y() {
        use KeyAction::*;
        // e: at once, with or without the arm question showing.
        assert_eq!(key_action(false, ch('e')), Estop);
        assert_eq!(key_action(false, ch('E')), Estop);
        assert_eq!(key_action(true, ch('e')), Estop);
        // a only asks; y then arms; nothing else does.
        assert_eq!(key_action(false, ch('a')), AskArm);
        assert_eq!(key_action(true, ch('y')), Arm);
        assert_eq!(key_action(true, ch('Y')), Arm);
        for k in [
            ch('n'),
            ch('a'),
            ch('d'),
            ch('q'),
            ch(' '),
            press(KeyCode::Esc),
        ] {
            assert_eq!(key_action(true, k), CancelArm, "{k:?}");
        }
        assert_eq!(key_action(false, ch('y')), None, "y without a must not arm");
        // d stays immediate; q / Esc / Ctrl-C quit (Ctrl-C also from the question).
        assert_eq!(key_action(false, ch('d')), Disarm);
        assert_eq!(key_action(false, ch('q')), Quit);
        assert_eq!(key_action(false, press(KeyCode::Esc)), Quit);
        let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
        assert_eq!(key_action(false, ctrl_c), Quit);
        assert_eq!(key_action(true, ctrl_c), Quit);
        assert_eq!(key_action(false, ch('x')), None);
        // Releases do nothing (terminals that report them would act twice otherwise).
        let release = KeyEvent::new_with_kind_and_state(
            KeyCode::Char('e'),
            KeyModifiers::NONE,
            KeyEventKind::Release,
            KeyEventState::NONE,
        );
        assert_eq!(key_action(false, release), None);
    }

    #[test]
    fn on_key_arms_only_after_y_and_e_stops_at_once_through_the_durable_estop() {
        let private = private("keys");
        let instance = private.instance.clone();
        let bus = Bus::open(&instance, "rig-top-unit").expect("bus");
        let mut model = Model::new(&bus).expect("model");
        model.update(now_ns());

        // a asks, and sends nothing; any other key cancels.
        assert_eq!(on_key(&mut model, ch('a')), Flow::Continue);
        assert!(model.confirming_arm() && !model.request_pending());
        assert!(screen(&model).contains("arm? y/n"));
        on_key(&mut model, ch('n'));
        assert!(!model.confirming_arm() && !model.request_pending());
        let s = screen(&model);
        assert!(
            s.contains("arm cancelled") && !s.contains("arm? y/n"),
            "{s}"
        );

        // a, y: the arm request goes (nobody answers in this instance: it times out).
        on_key(&mut model, ch('a'));
        on_key(&mut model, ch('y'));
        assert!(model.request_pending() && !model.confirming_arm());

        // e while the arm request still waits: the e-stop goes at once all the same.
        on_key(&mut model, ch('a'));
        assert_eq!(on_key(&mut model, ch('e')), Flow::Continue);
        assert!(model.estop_pending(), "e did not start the e-stop");
        assert!(!model.confirming_arm(), "e left the arm question up");
        assert!(screen(&model).contains("e-stop: recorded and sent"));
        // operator::estop records it first, on the e-stop thread.
        let t0 = Instant::now();
        while rig_bus::estop::latched(&instance).is_none() {
            assert!(t0.elapsed() < Duration::from_secs(3), "no e-stop record");
            std::thread::sleep(Duration::from_millis(10));
        }
        on_key(&mut model, ch('e'));
        let note = model.note.as_ref().map(|n| n.1.clone());
        assert!(
            matches!(&note, Some(Ok(t)) if t.contains("already under way")),
            "{note:?}"
        );

        // No supervisor and no rig-io here: the outcome says so, in the footer.
        let t0 = Instant::now();
        while model.estop_pending() {
            assert!(
                t0.elapsed() < Duration::from_secs(6),
                "e-stop never finished"
            );
            std::thread::sleep(Duration::from_millis(20));
            model.update(now_ns());
        }
        let outcome = model.note.as_ref().map(|n| n.1.clone());
        let _ = rig_bus::estop::clear(&instance);
        match &outcome {
            Some(Err(t)) => {
                assert!(t.starts_with("e-stop: e-stop recorded in "), "{t}");
                assert!(t.contains("supervisor: no answer"), "{t}");
                assert!(t.contains("board NOT reached"), "{t}");
            }
            other => panic!("unexpected e-stop outcome {other:?}"),
        }
        let s = screen(&model);
        assert!(s.contains("board NOT reached"), "{s}");
        while model.request_pending() {
            std::thread::sleep(Duration::from_millis(20));
            model.update(now_ns());
        }
    }

    fn lifecycle(t_ns: u64, kind: ProcessKind, event: u8) -> Lifecycle {
        Lifecycle {
            t_ns,
            process: kind as u8,
            event,
            ..Default::default()
        }
    }

    #[test]
    fn safety_panel_and_processes_table_show_estop_state_hangs_and_the_new_reasons() {
        let private = private("draw");
        let bus = Bus::open(&private.instance, "rig-top-unit").expect("bus");
        let mut model = Model::new(&bus).expect("model");
        let now = 1_000 * 1_000_000_000;
        model.now_ns = now;
        let s = screen(&model);
        assert!(s.contains("e-stop record: none"), "{s}");
        assert!(s.contains("e-stop at rig-io: unknown (no status from rig-io yet)"));
        assert!(!s.contains("E-STOP RECORDED"), "{s}");

        let sec = 1_000_000_000;
        use lifecycle_event::*;
        for ev in [
            lifecycle(now - 9 * sec, ProcessKind::Controller, HUNG),
            lifecycle(now - 9 * sec, ProcessKind::Controller, EXITED),
            lifecycle(now - sec, ProcessKind::Controller, RESTARTED),
            lifecycle(now - 5 * sec, ProcessKind::Estimator, HUNG),
            lifecycle(now - 3 * sec, ProcessKind::Estimator, HUNG),
            lifecycle(now - 4 * sec, ProcessKind::Io, STARTED),
        ] {
            model.process_events.record(&ev);
        }
        model.estop_record =
            Some("e-stop latched by rig estop at CLOCK_MONOTONIC 5 ns (unix time 7 s)".into());
        model.io = Some(IoStatus {
            t_ns: now - sec / 10,
            estop: io_estop::CONFIRMED,
            link_up: 1,
            ..Default::default()
        });
        model.actuation = Some(Actuation {
            stamp: Stamp {
                seq: 1,
                t_rx_ns: now,
            },
            reason: reason::STALL,
            ..Default::default()
        });
        for (from, to, why) in [
            (arm_state::ARMED, arm_state::DISARMED, reason::STALL),
            (arm_state::ARMED, arm_state::DISARMED, reason::BOARD_RESET),
            (
                arm_state::ESTOPPED,
                arm_state::DISARMED,
                reason::ESTOP_CLEARED,
            ),
        ] {
            model.events.push_back(SafetyEvent {
                t_ns: now - sec,
                from,
                to,
                reason: why,
                ..Default::default()
            });
        }
        let s = screen(&model);
        println!("{s}");
        assert!(s.contains("last reason: stall"), "{s}");
        assert!(s.contains("armed → disarmed: board reset"), "{s}");
        assert!(s.contains("e-stopped → disarmed: e-stop cleared"), "{s}");
        assert!(
            s.contains("e-stop record: LATCHED  e-stop latched by rig estop at CLOCK_MONOTONIC"),
            "{s}"
        );
        assert!(
            s.contains("e-stop at rig-io: X confirmed by the board"),
            "{s}"
        );
        assert!(s.contains("E-STOP RECORDED"), "{s}");
        // process, pid, beat, age, rst, hung, up, cycles, (state), last event.
        let ctl = row_words(&s, "rig-controller");
        assert_eq!(ctl[5], "1", "{ctl:?}");
        assert_eq!(
            ctl[6..],
            ["-", "-", "restarted", "1.0", "s", "ago"],
            "{ctl:?}"
        );
        let est = row_words(&s, "rig-estimator");
        assert_eq!(est[5], "2", "{est:?}");
        assert_eq!(est[8..], ["HUNG", "3.0", "s", "ago"], "{est:?}");
        let io = row_words(&s, "rig-io");
        assert_eq!(io[5], "0", "{io:?}");
        assert_eq!(io[8..], ["started", "4.0", "s", "ago"], "{io:?}");
        assert_eq!(row_words(&s, "rig-logger")[5..], ["0", "-", "-", "-"]);
        // A logger that cannot write says so in its row.
        model.beats.insert(
            ProcessKind::Logger as u8,
            Heartbeat {
                t_ns: now,
                pid: 42,
                process: ProcessKind::Logger as u8,
                state: rig_bus::msg::logger_state::NOT_WRITING,
                ..Default::default()
            },
        );
        let s = screen(&model);
        assert!(s.contains("NOT WRITING"), "{s}");
        model.beats.remove(&(ProcessKind::Logger as u8));

        // The board stopped streaming: no newer actuation, the newest transition's reason.
        model.actuation.as_mut().unwrap().stamp.t_rx_ns = now - 2 * sec;
        let s = screen(&model);
        assert!(s.contains("last reason: e-stop cleared"), "{s}");

        // rig-io's status going quiet is said next to its e-stop state.
        model.io.as_mut().unwrap().t_ns = now - 5 * sec;
        let s = screen(&model);
        assert!(
            s.contains("X confirmed by the board  (status 5.0 s old: is rig-io running?)"),
            "{s}"
        );
    }
}
