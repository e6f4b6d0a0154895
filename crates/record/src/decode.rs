//! The bus messages back from their MCAP JSON ([`crate::schema`] writes it), for tools that
//! feed a recording through the stack's code again (`rig replay`).
//!
//! Lossless for what the stack computes with: floats are written with the shortest text that
//! reads back to the same `f64` and parsed with `serde_json`'s round-trip float parser; `null`
//! (a non-finite float, JSON has no NaN) reads back as NaN. Names derived for people
//! (`reason_name`, `mode_name`, …) are ignored; padding reads back as zero. A missing field is an
//! error that names it, except the few added since the first logs (they default to 0 and say so
//! in their doc).

use rig_bus::msg::*;
use serde::Deserialize;

/// A message type that can be read back from its logged JSON.
pub trait Decode: Sized {
    /// Parses one message, with an error naming the field that was wrong.
    fn decode(json: &[u8]) -> Result<Self, String>;
}

fn parse<'a, T: Deserialize<'a>>(json: &'a [u8]) -> Result<T, String> {
    serde_json::from_slice(json).map_err(|e| e.to_string())
}

/// `null` (non-finite when written) → NaN.
fn f(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

/// Narrows an integer field, naming it when it does not fit.
fn narrow<T: TryFrom<u64>>(name: &str, v: u64) -> Result<T, String> {
    T::try_from(v).map_err(|_| format!("{name}: {v} out of range"))
}

#[derive(Deserialize)]
struct JStamp {
    seq: u64,
    t_rx_ns: u64,
}

impl From<JStamp> for Stamp {
    fn from(s: JStamp) -> Self {
        Stamp {
            seq: s.seq,
            t_rx_ns: s.t_rx_ns,
        }
    }
}

#[derive(Deserialize)]
struct JMeasurement {
    stamp: JStamp,
    t_board_s: Option<f64>,
    theta: Option<f64>,
    phi: Option<f64>,
    tau_measured: Option<f64>,
    t_board_ms: u64,
    theta_raw: u64,
    tau_raw: u64,
    phi_raw: i64,
    missed_frames: u64,
    flags: u64,
}

impl Decode for Measurement {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JMeasurement = parse(json)?;
        Ok(Measurement {
            stamp: j.stamp.into(),
            t_board_s: f(j.t_board_s),
            theta: f(j.theta),
            phi: f(j.phi),
            tau_measured: f(j.tau_measured),
            t_board_ms: narrow("t_board_ms", j.t_board_ms)?,
            theta_raw: narrow("theta_raw", j.theta_raw)?,
            tau_raw: narrow("tau_raw", j.tau_raw)?,
            phi_raw: i32::try_from(j.phi_raw)
                .map_err(|_| format!("phi_raw: {} out of range", j.phi_raw))?,
            missed_frames: narrow("missed_frames", j.missed_frames)?,
            flags: narrow("flags", j.flags)?,
            _pad: 0,
        })
    }
}

#[derive(Deserialize)]
struct JState {
    stamp: JStamp,
    t_board_s: Option<f64>,
    theta: Option<f64>,
    phi: Option<f64>,
    theta_dot: Option<f64>,
    phi_dot: Option<f64>,
    theta_ddot: Option<f64>,
    phi_ddot: Option<f64>,
    estimator: u64,
    valid: u64,
    flags: u64,
    /// Added with standby instances: 0 in older logs.
    #[serde(default)]
    replica: u64,
}

impl Decode for State {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JState = parse(json)?;
        Ok(State {
            stamp: j.stamp.into(),
            t_board_s: f(j.t_board_s),
            theta: f(j.theta),
            phi: f(j.phi),
            theta_dot: f(j.theta_dot),
            phi_dot: f(j.phi_dot),
            theta_ddot: f(j.theta_ddot),
            phi_ddot: f(j.phi_ddot),
            estimator: narrow("estimator", j.estimator)?,
            valid: narrow("valid", j.valid)?,
            flags: narrow("flags", j.flags)?,
            replica: narrow("replica", j.replica)?,
            _pad: [0; 4],
        })
    }
}

#[derive(Deserialize)]
struct JCommand {
    stamp: JStamp,
    tau_request: Option<f64>,
    /// Added for rig replay's answers: 0 (unknown) in older logs.
    #[serde(default)]
    t_answers_ns: u64,
    signals: Vec<Option<f64>>,
    mode: u64,
    flags: u64,
    /// Added with standby instances: 0 in older logs.
    #[serde(default)]
    replica: u64,
}

impl Decode for Command {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JCommand = parse(json)?;
        if j.signals.len() != COMMAND_SIGNALS {
            return Err(format!(
                "signals: {} values, expected {COMMAND_SIGNALS}",
                j.signals.len()
            ));
        }
        let mut signals = [0.0; COMMAND_SIGNALS];
        for (s, v) in signals.iter_mut().zip(j.signals) {
            *s = f(v);
        }
        Ok(Command {
            stamp: j.stamp.into(),
            tau_request: f(j.tau_request),
            t_answers_ns: j.t_answers_ns,
            signals,
            mode: narrow("mode", j.mode)?,
            flags: narrow("flags", j.flags)?,
            replica: narrow("replica", j.replica)?,
            _pad: [0; 5],
        })
    }
}

#[derive(Deserialize)]
struct JActuation {
    stamp: JStamp,
    tau: Option<f64>,
    /// Added with the standby vote's limit: NaN (unknown) in older logs.
    #[serde(default)]
    tau_limit: Option<f64>,
    /// Added after the first logs: 0 (unknown) in those.
    #[serde(default)]
    t_ns: u64,
    armed: u64,
    estop: u64,
    reason: u64,
    /// Added with standby instances: 0 in older logs.
    #[serde(default)]
    flags: u64,
    #[serde(default)]
    replica: u64,
}

impl Decode for Actuation {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JActuation = parse(json)?;
        Ok(Actuation {
            stamp: j.stamp.into(),
            tau: f(j.tau),
            tau_limit: f(j.tau_limit),
            t_ns: j.t_ns,
            armed: narrow("armed", j.armed)?,
            estop: narrow("estop", j.estop)?,
            reason: narrow("reason", j.reason)?,
            flags: narrow("flags", j.flags)?,
            replica: narrow("replica", j.replica)?,
            _pad: [0; 3],
        })
    }
}

#[derive(Deserialize)]
struct JSafety {
    t_ns: u64,
    stamp: JStamp,
    request_id: u64,
    from: u64,
    to: u64,
    reason: u64,
    refused: u64,
    /// Added with standby's `rig arm` of both supervisors: 0 in older logs.
    #[serde(default)]
    replica: u64,
    /// Added with it: 0 in older logs.
    #[serde(default)]
    pair: u64,
    detail: String,
}

impl Decode for SafetyEvent {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JSafety = parse(json)?;
        Ok(SafetyEvent {
            t_ns: j.t_ns,
            stamp: j.stamp.into(),
            request_id: j.request_id,
            from: narrow("from", j.from)?,
            to: narrow("to", j.to)?,
            reason: narrow("reason", j.reason)?,
            refused: narrow("refused", j.refused)?,
            replica: narrow("replica", j.replica)?,
            pair: narrow("pair", j.pair)?,
            _pad: [0; 2],
            detail: Text::new(&j.detail),
        })
    }
}

#[derive(Deserialize)]
struct JOperator {
    t_ns: u64,
    id: u64,
    request: u64,
}

impl Decode for OperatorRequest {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JOperator = parse(json)?;
        Ok(OperatorRequest {
            t_ns: j.t_ns,
            id: j.id,
            request: narrow("request", j.request)?,
            _pad: [0; 7],
        })
    }
}

#[derive(Deserialize)]
struct JHeartbeat {
    t_ns: u64,
    t_start_ns: u64,
    cycles: u64,
    last_seq: u64,
    pid: u64,
    restarts: u64,
    process: u64,
    state: u64,
    allocations: u64,
    /// Added with standby instances: 0 in older logs.
    #[serde(default)]
    replica: u64,
}

impl Decode for Heartbeat {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JHeartbeat = parse(json)?;
        Ok(Heartbeat {
            t_ns: j.t_ns,
            t_start_ns: j.t_start_ns,
            cycles: j.cycles,
            last_seq: j.last_seq,
            pid: narrow("pid", j.pid)?,
            restarts: narrow("restarts", j.restarts)?,
            process: narrow("process", j.process)?,
            state: narrow("state", j.state)?,
            replica: narrow("replica", j.replica)?,
            _pad: [0; 5],
            allocations: j.allocations,
        })
    }
}

#[derive(Deserialize)]
struct JLifecycle {
    t_ns: u64,
    pid: u64,
    status: i64,
    restarts: u64,
    process: u64,
    event: u64,
    text: String,
}

impl Decode for Lifecycle {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JLifecycle = parse(json)?;
        let mut ev = Lifecycle {
            t_ns: j.t_ns,
            pid: narrow("pid", j.pid)?,
            status: i32::try_from(j.status)
                .map_err(|_| format!("status: {} out of range", j.status))?,
            restarts: narrow("restarts", j.restarts)?,
            process: narrow("process", j.process)?,
            event: narrow("event", j.event)?,
            ..Default::default()
        };
        ev.text = Text::new(&j.text);
        Ok(ev)
    }
}

#[derive(Deserialize)]
struct JTruth {
    t_sim_s: Option<f64>,
    t_board_ms: u64,
    duty: u64,
    direction: u64,
    stopped: u64,
    linked: u64,
    theta: Option<f64>,
    phi: Option<f64>,
    theta_dot: Option<f64>,
    phi_dot: Option<f64>,
    tau_applied: Option<f64>,
    tau_push: Option<f64>,
    energy: Option<f64>,
    /// Absent in logs from before it existed.
    #[serde(default)]
    duty_commands: u64,
}

impl Decode for Truth {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JTruth = parse(json)?;
        Ok(Truth {
            t_sim_s: f(j.t_sim_s),
            t_board_ms: narrow("t_board_ms", j.t_board_ms)?,
            duty: narrow("duty", j.duty)?,
            direction: narrow("direction", j.direction)?,
            stopped: narrow("stopped", j.stopped)?,
            linked: narrow("linked", j.linked)?,
            theta: f(j.theta),
            phi: f(j.phi),
            theta_dot: f(j.theta_dot),
            phi_dot: f(j.phi_dot),
            tau_applied: f(j.tau_applied),
            tau_push: f(j.tau_push),
            energy: f(j.energy),
            duty_commands: narrow("duty_commands", j.duty_commands)?,
            _pad: [0; 4],
        })
    }
}

#[derive(Deserialize)]
struct JParam {
    t_ns: u64,
    request_id: u64,
    key: String,
    value: Option<f64>,
    previous: Option<f64>,
    min: Option<f64>,
    max: Option<f64>,
    unit: String,
    status: u64,
    applied_seq: u64,
    owner: String,
    source: String,
    detail: String,
}

/// A process name as the log writes it (`none`/`unknown`: 0).
fn kind_code(name: &str) -> u8 {
    ProcessKind::from_name(name).map_or(0, |k| k as u8)
}

/// `index` and `count` (a list answer's position) are not logged: they read back as 0.
impl Decode for ParamEvent {
    fn decode(json: &[u8]) -> Result<Self, String> {
        let j: JParam = parse(json)?;
        Ok(ParamEvent {
            t_ns: j.t_ns,
            request_id: j.request_id,
            applied_seq: j.applied_seq,
            value: f(j.value),
            previous: f(j.previous),
            min: f(j.min),
            max: f(j.max),
            status: narrow("status", j.status)?,
            owner: kind_code(&j.owner),
            source: kind_code(&j.source),
            key: Text::new(&j.key),
            unit: Text::new(&j.unit),
            detail: Text::new(&j.detail),
            ..Default::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::{JsonWriter, Logged};

    /// Written by the logger and read back, a message is the same to the bit (NaN for NaN).
    fn round_trip<T: Logged + Decode + PartialEq>(m: T) {
        let mut buf = Vec::new();
        JsonWriter::write(&m, &mut buf);
        let back = T::decode(&buf)
            .unwrap_or_else(|e| panic!("{}: {e}\n{}", T::SCHEMA, String::from_utf8_lossy(&buf)));
        let (mut a, mut b) = (Vec::new(), Vec::new());
        JsonWriter::write(&m, &mut a);
        JsonWriter::write(&back, &mut b);
        assert_eq!(a, b, "{}", T::SCHEMA);
    }

    /// Awkward floats: the smallest subnormal, values with long shortest forms, ± large.
    const FLOATS: [f64; 6] = [
        5e-324,
        0.1 + 0.2,
        -1.2345678901234567,
        1.0e300,
        -2.2250738585072014e-308,
        0.0,
    ];

    #[test]
    fn every_replayed_message_reads_back_as_written() {
        for (i, &x) in FLOATS.iter().enumerate() {
            let stamp = Stamp {
                seq: u64::MAX - i as u64,
                t_rx_ns: 123_456_789_012 + i as u64,
            };
            round_trip(Measurement {
                stamp,
                t_board_s: x,
                theta: -x,
                phi: x * 0.5,
                tau_measured: x,
                t_board_ms: u32::MAX,
                theta_raw: 1023,
                tau_raw: 17,
                phi_raw: i32::MIN + i as i32,
                missed_frames: 3,
                flags: 0b1_0101,
                _pad: 0,
            });
            round_trip(State {
                stamp,
                t_board_s: x,
                theta: x,
                phi: -x,
                theta_dot: x,
                phi_dot: x,
                theta_ddot: f64::NAN,
                phi_ddot: x,
                estimator: 3,
                valid: 1,
                flags: 1,
                replica: 1,
                _pad: [0; 4],
            });
            round_trip(Command {
                stamp,
                tau_request: x,
                t_answers_ns: 7 + i as u64,
                signals: [x, -x, f64::NAN, 1.5, 0.0, x],
                mode: 2,
                flags: 1,
                replica: 1,
                _pad: [0; 5],
            });
            round_trip(Actuation {
                stamp,
                tau: x,
                tau_limit: 3.5 - x,
                t_ns: 42 + i as u64,
                armed: 1,
                estop: 0,
                reason: 7,
                flags: 2,
                replica: 1,
                _pad: [0; 3],
            });
            round_trip(SafetyEvent {
                t_ns: 9,
                stamp,
                request_id: 77,
                from: 0,
                to: 1,
                reason: 3,
                refused: 1,
                replica: 1,
                pair: 1,
                _pad: [0; 2],
                detail: Text::new("newest state 13.1 ms old — \"quoted\"\n"),
            });
        }
        round_trip(OperatorRequest {
            t_ns: 5,
            id: u64::MAX,
            request: operator::ESTOP,
            _pad: [0; 7],
        });
        round_trip(Heartbeat {
            t_ns: 1,
            t_start_ns: 2,
            cycles: 3,
            last_seq: 4,
            pid: 5,
            restarts: 6,
            process: 7,
            state: 1,
            replica: 1,
            _pad: [0; 5],
            allocations: u64::MAX,
        });
        let mut ev = Lifecycle {
            t_ns: 1,
            pid: 2,
            status: -9,
            restarts: 1,
            process: 3,
            event: lifecycle_event::HUNG,
            ..Default::default()
        };
        ev.text = Text::new("rig-controller (pid 2) hung");
        round_trip(ev);
        for (i, &x) in FLOATS.iter().enumerate() {
            round_trip(ParamEvent {
                t_ns: 3,
                request_id: u64::MAX - 1,
                applied_seq: 1234 + i as u64,
                value: x,
                previous: -x,
                min: 0.0,
                max: f64::INFINITY,
                status: param_status::APPLIED,
                owner: ProcessKind::Supervisor as u8,
                source: ProcessKind::Bridge as u8,
                key: Text::new("safety.torque_limit_nm"),
                unit: Text::new("N m"),
                detail: Text::new("restored after a restart"),
                ..Default::default()
            });
        }
    }

    #[test]
    fn a_broken_message_names_what_was_wrong() {
        let e = Measurement::decode(br#"{"stamp":{"seq":1,"t_rx_ns":2}}"#).unwrap_err();
        assert!(
            e.contains("t_board_s") || e.contains("missing field"),
            "{e}"
        );
        let e = State::decode(b"{not json").unwrap_err();
        assert!(!e.is_empty());
        let e = Actuation::decode(
            br#"{"stamp":{"seq":1,"t_rx_ns":2},"tau":0.0,"armed":300,"estop":0,"reason":0}"#,
        )
        .unwrap_err();
        assert!(e.contains("armed"), "{e}");
    }
}
