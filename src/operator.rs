//! `rig arm`, `rig disarm`, `rig estop`: a request on `rig/operator`, the supervisor's answer
//! (with the reason for a refusal) read back from `rig/safety` by request id.

use rig_bus::clock::now_ns;
use rig_bus::msg::{arm_state, operator, reason, OperatorRequest, SafetyEvent};
use rig_bus::Bus;
use std::time::{Duration, Instant};

/// Sends `request` and waits up to `timeout` for the answer. Ok(text) if done, Err(text) if
/// refused or unanswered.
pub fn request(bus: &Bus, request: u8, timeout: Duration) -> Result<String, String> {
    let answers = bus
        .subscriber::<SafetyEvent>(64)
        .map_err(|e| e.to_string())?;
    let publisher = bus
        .publisher::<OperatorRequest>()
        .map_err(|e| e.to_string())?;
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
            let text = format!(
                "{} -> {}: {}{}",
                arm_state::name(ev.from),
                arm_state::name(ev.to),
                reason::name(ev.reason),
                if ev.detail.as_str().is_empty() {
                    String::new()
                } else {
                    format!(" ({})", ev.detail.as_str())
                }
            );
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
        _ => "request",
    };
    Err(format!(
        "no answer to {what} from rig-supervisor within {} ms (is it running in instance {:?}?)",
        timeout.as_millis(),
        bus.instance().name()
    ))
}
