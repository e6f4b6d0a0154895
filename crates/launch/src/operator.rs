//! `rig arm`, `rig disarm`, `rig estop [--clear]`: a request on `rig/operator`, the
//! supervisor's answer (with the reason for a refusal) read back from `rig/safety` by request
//! id; the e-stop also recorded in the instance and confirmed from rig-io's status.

use rig_bus::clock::now_ns;
use rig_bus::msg::{
    arm_state, io_estop, operator, Heartbeat, IoStatus, OperatorRequest, ProcessKind, SafetyEvent,
};
use rig_bus::Bus;
use std::time::{Duration, Instant};

/// Sends `request` and waits up to `timeout` for the answer. Ok(text) if done, Err(text) if
/// refused or unanswered. Opens its ports for this one request (see [`Operator`]). An arm is
/// done only when every running supervisor armed (both of a standby pair: [`Operator::request`]).
pub fn request(bus: &Bus, request: u8, timeout: Duration) -> Result<String, String> {
    Operator::new(bus)?.request(request, timeout)
}

/// A supervisor whose newest heartbeat is older than this when a request starts is not
/// running (longer than the shipped rigs' `timing.heartbeat_timeout_ms`).
const LIVE_NS: u64 = 150_000_000;

/// How long an arm waits, after the first answer, to learn from the heartbeats whether a
/// second supervisor runs (a new reader gets the heartbeats sent after it opened: one period).
const LEARN_NS: u64 = 150_000_000;

/// An operator's ports to the supervisor, kept open across requests: every new port makes the
/// processes on the other side connect to it from their loops (iceoryx2 connects lazily, on
/// the next receive or send), so a tool that asks repeatedly keeps one.
pub struct Operator {
    /// For messages.
    instance: String,
    answers: rig_bus::Sub<SafetyEvent>,
    publisher: rig_bus::Pub<OperatorRequest>,
    /// Which supervisors run (both of a standby pair answer an arm).
    heartbeats: rig_bus::Sub<Heartbeat>,
}

impl Operator {
    pub fn new(bus: &Bus) -> Result<Self, String> {
        Ok(Self {
            instance: bus.instance().name().to_string(),
            answers: bus
                .subscriber::<SafetyEvent>(64)
                .map_err(|e| e.to_string())?,
            publisher: bus
                .publisher::<OperatorRequest>()
                .map_err(|e| e.to_string())?,
            heartbeats: bus.reader::<Heartbeat>(64).map_err(|e| e.to_string())?,
        })
    }

    /// As [`request`]. Any request but an arm is done with the first answer (a disarm or an
    /// e-stop that reaches one supervisor of a standby pair reaches both: each follows its
    /// peer's disarm at once). An arm must reach every running supervisor, since the one that
    /// armed follows a peer that stayed disarmed within a few frames: it is re-sent until each
    /// answered (a repeated request is answered again, never acted on twice), Ok only when
    /// each armed, and otherwise Err naming each and what it said, after a disarm of those
    /// that armed (disarmed wins; none is ever armed against its refusal).
    pub fn request(&self, request: u8, timeout: Duration) -> Result<String, String> {
        let (answers, publisher) = (&self.answers, &self.publisher);
        answers.latest(); // history of older events is not our answer
        let id = new_id();
        let req = OperatorRequest {
            t_ns: now_ns(),
            id,
            request,
            _pad: [0; 7],
        };
        let all = request == operator::ARM;
        let start_ns = now_ns();
        let start = Instant::now();
        let mut last_send = Instant::now() - Duration::from_secs(1);
        // Per supervisor instance: the answer, and the newest heartbeat.
        let mut got: [Option<SafetyEvent>; 2] = [None; 2];
        let mut beat = [0u64; 2];
        let running = |beat: &[u64; 2], r: usize| beat[r] != 0 && beat[r] + LIVE_NS >= start_ns;
        while start.elapsed() < timeout {
            let waiting = (0..2).any(|r| got[r].is_none() && running(&beat, r));
            // Re-send while unanswered: the supervisor may have just connected, or one of a
            // pair missed it.
            if (got == [None; 2] || waiting) && last_send.elapsed() > Duration::from_millis(250) {
                publisher.send(&req).map_err(|e| e.to_string())?;
                last_send = Instant::now();
            }
            self.heartbeats.drain(|hb| {
                if hb.process == ProcessKind::Supervisor as u8 {
                    let r = usize::from(hb.replica.min(1));
                    beat[r] = beat[r].max(hb.t_ns);
                }
            });
            answers.drain(|ev| {
                if ev.request_id == id {
                    got[usize::from(ev.replica.min(1))] = Some(*ev);
                }
            });
            let first = got[0].or(got[1]);
            // Anything but an arm, or an arm answered by a supervisor that runs alone: the
            // first answer is the answer (waiting to learn from the heartbeats would hold up
            // every arm without standby, and a lock-step scenario's release with it).
            if let Some(ev) = first.filter(|ev| !all || ev.pair == 0) {
                return answer_of(&ev);
            }
            let learnt = got.iter().all(Option::is_some) || now_ns() >= start_ns + LEARN_NS;
            let each = (0..2).all(|r| got[r].is_some() || !running(&beat, r));
            if first.is_some() && learnt && each {
                return self.arm_outcome(&got, &beat, start_ns, timeout);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        if got != [None; 2] {
            return self.arm_outcome(&got, &beat, start_ns, timeout);
        }
        let what = match request {
            operator::ARM => "arm",
            operator::DISARM => "disarm",
            operator::ESTOP => "e-stop",
            operator::ESTOP_CLEAR => "e-stop clear",
            _ => "request",
        };
        Err(format!(
            "no answer to {what} from rig-supervisor within {} ms (is it running in instance {:?}?)",
            timeout.as_millis(),
            self.instance
        ))
    }

    /// What an arm came to, from each supervisor's answer (None: not answered although its
    /// heartbeat said it runs).
    fn arm_outcome(
        &self,
        got: &[Option<SafetyEvent>; 2],
        beat: &[u64; 2],
        start_ns: u64,
        timeout: Duration,
    ) -> Result<String, String> {
        let armed = |ev: &SafetyEvent| ev.refused == 0 && ev.to == arm_state::ARMED;
        let asked: Vec<usize> = (0..2)
            .filter(|&r| got[r].is_some() || (beat[r] != 0 && beat[r] + LIVE_NS >= start_ns))
            .collect();
        let answered: Vec<SafetyEvent> = got.iter().flatten().copied().collect();
        if let [only] = answered[..] {
            if asked.len() == 1 {
                // One supervisor (no standby): its answer, as it always was.
                return answer_of(&only);
            }
        }
        let name = |r: usize| rig_bus::process::node_name(ProcessKind::Supervisor, r as u8);
        if asked.iter().all(|&r| got[r].as_ref().is_some_and(armed)) {
            let (a, b) = (answered[0].to_string(), answered[1].to_string());
            return Ok(if a == b {
                format!("{a} (both supervisors)")
            } else {
                format!("{}: {a}; {}: {b}", name(0), name(1))
            });
        }
        let mut lines: Vec<String> = asked
            .iter()
            .map(|&r| match &got[r] {
                Some(ev) if ev.refused == 1 => format!("{}: refused: {ev}", name(r)),
                Some(ev) => format!("{}: {ev}", name(r)),
                None => format!("{}: no answer within {} ms", name(r), timeout.as_millis()),
            })
            .collect();
        if answered.iter().any(armed) {
            // Not left to the follow of its peer's disarm (which takes a few frames and
            // needs the peer to keep answering): the pair ends disarmed, as it started.
            let again = self.disarm_once();
            lines.push(format!(
                "not armed: the arm must reach both supervisors of the standby pair; {again}"
            ));
        } else {
            lines.push("not armed".to_string());
        }
        Err(lines.join("; "))
    }

    /// Asks for a disarm once (after an arm that reached only one supervisor): what came of it.
    fn disarm_once(&self) -> String {
        let id = new_id();
        let req = OperatorRequest {
            t_ns: now_ns(),
            id,
            request: operator::DISARM,
            _pad: [0; 7],
        };
        if self.publisher.send(&req).is_err() {
            return "the disarm could not be sent (each armed one follows its peer's disarm)"
                .into();
        }
        let start = Instant::now();
        let mut done = false;
        while !done && start.elapsed() < Duration::from_millis(500) {
            self.answers.drain(|ev| done |= ev.request_id == id);
            std::thread::sleep(Duration::from_millis(5));
        }
        if done {
            "disarmed again".into()
        } else {
            "a disarm was sent, unanswered (each armed one follows its peer's disarm)".into()
        }
    }
}

/// A request id: unique per process and time, never 0.
fn new_id() -> u64 {
    now_ns() ^ ((std::process::id() as u64) << 40) | 1
}

/// One supervisor's answer as the operator is told it.
fn answer_of(ev: &SafetyEvent) -> Result<String, String> {
    let text = ev.to_string();
    if ev.refused == 1 {
        Err(format!("refused: {text}"))
    } else {
        Ok(text)
    }
}

/// What `rig estop` (and `rig top`'s e-stop) achieved.
#[derive(Debug, Clone)]
pub struct EstopOutcome {
    /// One line per step, for people.
    pub lines: Vec<String>,
    /// rig-io wrote `X` to the board (or the board confirmed it).
    pub board_reached: bool,
}

/// Newest `rig/io/status` within `timeout` satisfying `done`.
fn wait_io(bus: &Bus, timeout: Duration, done: impl Fn(&IoStatus) -> bool) -> Option<IoStatus> {
    let sub = bus.reader::<IoStatus>(16).ok()?;
    let start = Instant::now();
    let mut newest = None;
    loop {
        sub.drain(|s| newest = Some(*s));
        if newest.as_ref().is_some_and(&done) || start.elapsed() >= timeout {
            return newest;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The e-stop, durable: recorded in the instance first (every process that (re)starts reads
/// the record and stays stopped), then asked of the supervisor and of rig-io, which both listen
/// on `rig/operator` (a dead or hung supervisor cannot hold it up); then whether the board was
/// reached, from rig-io's status. See docs/FAULTS.md "E-stop".
pub fn estop(bus: &Bus, timeout: Duration) -> EstopOutcome {
    let mut lines = Vec::new();
    match rig_bus::estop::latch(bus.instance(), "rig estop") {
        Ok(()) => lines.push(format!(
            "e-stop recorded in {}",
            rig_bus::estop::path(bus.instance()).display()
        )),
        Err(e) => lines.push(format!(
            "e-stop NOT recorded ({}: {e}): a restarted process would not know",
            rig_bus::estop::path(bus.instance()).display()
        )),
    }
    match request(bus, operator::ESTOP, timeout) {
        Ok(text) => lines.push(format!("supervisor: {text}")),
        Err(e) => lines.push(format!("supervisor: {e}")),
    }
    let io = wait_io(bus, timeout, |s| s.estop >= io_estop::SENT);
    let board_reached = io.is_some_and(|s| s.estop >= io_estop::SENT);
    lines.push(match io {
        Some(s) if board_reached => format!("board: {}", io_estop::name(s.estop)),
        Some(s) => format!(
            "board NOT reached (rig-io: {}, link {}): rig-io sends X as soon as the link is back",
            io_estop::name(s.estop),
            if s.link_up == 1 { "up" } else { "down" }
        ),
        None => {
            "board NOT reached: rig-io is not running; a rig-io that starts sends X at once".into()
        }
    });
    EstopOutcome {
        lines,
        board_reached,
    }
}

/// `rig estop --clear`: removes the record, then asks the supervisor (e-stopped -> disarmed)
/// and rig-io (duty 0, streaming on again) to end the e-stop. Only once the board was
/// power-cycled: a board that latched `X` ignores everything until then. Ok(lines) when the
/// supervisor cleared it.
pub fn estop_clear(bus: &Bus, timeout: Duration) -> Result<Vec<String>, Vec<String>> {
    let mut lines = Vec::new();
    match rig_bus::estop::clear(bus.instance()) {
        Ok(true) => lines.push("e-stop record removed".to_string()),
        Ok(false) => lines.push("no e-stop record".to_string()),
        Err(e) => {
            lines.push(format!(
                "cannot remove {}: {e}",
                rig_bus::estop::path(bus.instance()).display()
            ));
            return Err(lines);
        }
    }
    let answer = request(bus, operator::ESTOP_CLEAR, timeout);
    let ok = answer.is_ok();
    lines.push(format!("supervisor: {}", answer.unwrap_or_else(|e| e)));
    let io = wait_io(bus, timeout, |s| {
        s.estop == io_estop::NONE && s.link_up == 1
    });
    lines.push(match io {
        Some(s) if s.estop == io_estop::NONE && s.link_up == 1 => {
            "board: streaming again".to_string()
        }
        Some(s) if s.estop != io_estop::NONE => {
            format!("board: rig-io still latched ({})", io_estop::name(s.estop))
        }
        Some(_) => "board: not streaming (still latched? power-cycle it)".to_string(),
        None => "board: rig-io is not running".to_string(),
    });
    if ok {
        Ok(lines)
    } else {
        Err(lines)
    }
}
