//! `rig arm`, `rig disarm`, `rig estop [--clear]`: a request on `rig/operator`, the
//! supervisor's answer (with the reason for a refusal) read back from `rig/safety` by request
//! id; the e-stop also recorded in the instance and confirmed from rig-io's status.

use rig_bus::clock::now_ns;
use rig_bus::msg::{io_estop, operator, IoStatus, OperatorRequest, SafetyEvent};
use rig_bus::Bus;
use std::time::{Duration, Instant};

/// Sends `request` and waits up to `timeout` for the answer. Ok(text) if done, Err(text) if
/// refused or unanswered. Opens its ports for this one request (see [`Operator`]).
pub fn request(bus: &Bus, request: u8, timeout: Duration) -> Result<String, String> {
    Operator::new(bus)?.request(request, timeout)
}

/// An operator's ports to the supervisor, kept open across requests: every new port makes the
/// processes on the other side connect to it from their loops (iceoryx2 connects lazily, on
/// the next receive or send), so a tool that asks repeatedly keeps one.
pub struct Operator {
    /// For messages.
    instance: String,
    answers: rig_bus::Sub<SafetyEvent>,
    publisher: rig_bus::Pub<OperatorRequest>,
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
        })
    }

    /// As [`request`].
    pub fn request(&self, request: u8, timeout: Duration) -> Result<String, String> {
        let (answers, publisher) = (&self.answers, &self.publisher);
        answers.latest(); // history of older events is not our answer
        let id = now_ns() ^ ((std::process::id() as u64) << 40) | 1;
        let req = OperatorRequest {
            t_ns: now_ns(),
            id,
            request,
            _pad: [0; 7],
        };
        let start = Instant::now();
        let mut last_send = Instant::now() - Duration::from_secs(1);
        while start.elapsed() < timeout {
            // Re-send while unanswered: the supervisor may have just connected.
            if last_send.elapsed() > Duration::from_millis(250) {
                publisher.send(&req).map_err(|e| e.to_string())?;
                last_send = Instant::now();
            }
            let mut answer = None;
            answers.drain(|ev| {
                if ev.request_id == id {
                    answer = Some(*ev);
                }
            });
            if let Some(ev) = answer {
                let text = ev.to_string();
                return if ev.refused == 1 {
                    Err(format!("refused: {text}"))
                } else {
                    Ok(text)
                };
            }
            std::thread::sleep(Duration::from_millis(5));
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
