//! How each bus message is written into MCAP: JSON messages described by JSON Schema.
//!
//! # Why JSON
//!
//! Foxglove plots JSON channels with a `jsonschema` schema directly (message paths such as
//! `/rig/state.theta_dot`), every MCAP tool reads them, and `rig log csv` and `rig plot` need no
//! generated code. CDR or protobuf would be about 3× smaller before compression and a few
//! times cheaper to encode, but neither matters here. Measured with
//! `cargo run -p rig-record --example encoding_cost` (dev profile, 2 shared cores, 100 000
//! messages each, a chunk closed every 250 messages as with `flush_ms` = 1000 at 250 Hz):
//!
//! | message | struct B | JSON B | JSON encode ns | JSON + MCAP + zstd ns | on disk B/msg |
//! |---|---|---|---|---|---|
//! | measurement | 72 | 251 | 700 | 3 200 | 81 |
//! | state | 80 | 269 | 1 600 | 5 300 | 82 |
//! | command | 80 | 179 | 730 | 2 200 | 66 |
//! | actuation | 32 | 124 | 450 | 1 500 | 46 |
//!
//! zstd takes JSON's redundant keys out again: on disk a message costs about what the raw
//! struct does. The four control topics at 250 Hz are 1000 messages/s: ≈ 3–4 ms of CPU per
//! second (under 0.5 % of one core) and ≈ 70 KB/s (≈ 250 MB/h) on disk. All of it runs on the
//! writer thread, off the wake-up path, so it never reaches the control loop either way.
//!
//! # One description, two uses
//!
//! Each message type implements [`Logged::visit`], which walks its fields through a
//! [`Visitor`]. [`JsonWriter`] turns that walk into the JSON text of one message, and
//! [`SchemaBuilder`] (driven with a default value) into the JSON Schema of the channel, so the
//! schema and the data cannot drift apart. Non-finite floats (NaN where an estimator gives no
//! acceleration) are written as `null`, since JSON has no NaN.

use rig_bus::latency::decode_snapshot;
use rig_bus::msg::*;
use rig_bus::topic::Topic;

/// Walks the fields of one message.
pub trait Visitor {
    fn u64(&mut self, name: &str, desc: &str, v: u64);
    fn i64(&mut self, name: &str, desc: &str, v: i64);
    fn f64(&mut self, name: &str, desc: &str, v: f64);
    fn str(&mut self, name: &str, desc: &str, v: &str);
    fn f64s(&mut self, name: &str, desc: &str, v: &[f64]);
    fn begin(&mut self, name: &str, desc: &str);
    fn end(&mut self);
}

/// A bus message the logger writes to MCAP.
pub trait Logged: Topic {
    /// Schema name, e.g. `rig.Measurement`.
    const SCHEMA: &'static str;
    /// One line for people, shown in the schema.
    const DESCRIPTION: &'static str;
    /// Walks the fields.
    fn visit(&self, v: &mut dyn Visitor);
    /// The stamp of the measurement a control-chain message descends from (the default
    /// [`Logged::seq`] and [`Logged::origin_ns`] read it); None for the others.
    fn stamp(&self) -> Option<Stamp> {
        None
    }
    /// Measurement sequence number this message descends from, if it has one.
    fn seq(&self) -> Option<u64> {
        self.stamp().map(|s| s.seq)
    }
    /// CLOCK_MONOTONIC time (ns) the message is about: `t_rx_ns` of its measurement, or its own
    /// `t_ns`; 0 when it carries none.
    fn origin_ns(&self) -> u64 {
        self.stamp().map_or(0, |s| s.t_rx_ns)
    }
}

fn stamp(v: &mut dyn Visitor, s: &Stamp) {
    v.begin("stamp", "identity of the measurement this descends from");
    v.u64(
        "seq",
        "measurement sequence number from rig-io, from 1",
        s.seq,
    );
    v.u64(
        "t_rx_ns",
        "CLOCK_MONOTONIC ns when rig-io read the frame",
        s.t_rx_ns,
    );
    v.end();
}

impl Logged for Measurement {
    const SCHEMA: &'static str = "rig.Measurement";
    const DESCRIPTION: &'static str =
        "one stream frame from the board in SI units (rig/measurement)";
    fn visit(&self, v: &mut dyn Visitor) {
        stamp(v, &self.stamp);
        v.f64("t_board_s", "board time, s", self.t_board_s);
        v.f64(
            "theta",
            "passive joint angle (gymnast theta, IWIP q1), rad",
            self.theta,
        );
        v.f64(
            "phi",
            "actuated joint angle (gymnast phi, IWIP q2), rad",
            self.phi,
        );
        v.f64(
            "tau_measured",
            "motor torque from current sense, N m",
            self.tau_measured,
        );
        v.u64(
            "t_board_ms",
            "board time as sent, ms",
            self.t_board_ms as u64,
        );
        v.u64(
            "theta_raw",
            "raw potentiometer counts",
            self.theta_raw as u64,
        );
        v.u64("tau_raw", "raw current-sense counts", self.tau_raw as u64);
        v.i64("phi_raw", "raw encoder edges", self.phi_raw as i64);
        v.u64(
            "missed_frames",
            "frames missing before this one",
            self.missed_frames as u64,
        );
        v.u64(
            "flags",
            "bit 0 gap, bit 1 time wrap, bit 2 first",
            self.flags as u64,
        );
    }
    fn stamp(&self) -> Option<Stamp> {
        Some(self.stamp)
    }
}

impl Logged for State {
    const SCHEMA: &'static str = "rig.State";
    const DESCRIPTION: &'static str = "estimated plant state (rig/state)";
    fn visit(&self, v: &mut dyn Visitor) {
        stamp(v, &self.stamp);
        v.f64(
            "t_board_s",
            "board time of the measurement, s",
            self.t_board_s,
        );
        v.f64("theta", "passive joint angle, rad", self.theta);
        v.f64("phi", "actuated joint angle, rad", self.phi);
        v.f64("theta_dot", "passive joint rate, rad/s", self.theta_dot);
        v.f64("phi_dot", "actuated joint rate, rad/s", self.phi_dot);
        v.f64(
            "theta_ddot",
            "passive joint acceleration (null if not estimated), rad/s^2",
            self.theta_ddot,
        );
        v.f64(
            "phi_ddot",
            "actuated joint acceleration (null if not estimated), rad/s^2",
            self.phi_ddot,
        );
        v.u64(
            "estimator",
            "1 backward3, 2 levant, 3 kalman",
            self.estimator as u64,
        );
        v.str(
            "estimator_name",
            "estimator name",
            EstimatorKind::from_code(self.estimator).map_or("unknown", |k| k.name()),
        );
        v.u64("valid", "1 once rates are meaningful", self.valid as u64);
        v.u64(
            "flags",
            "1 = stalled: first output after standing still; 2 = standby not yet warm",
            self.flags as u64,
        );
        v.u64(
            "replica",
            "instance: 0, or 1 for a standby's second",
            self.replica as u64,
        );
    }
    fn stamp(&self) -> Option<Stamp> {
        Some(self.stamp)
    }
}

impl Logged for Command {
    const SCHEMA: &'static str = "rig.Command";
    const DESCRIPTION: &'static str = "the controller's request (rig/command)";
    fn visit(&self, v: &mut dyn Visitor) {
        stamp(v, &self.stamp);
        v.f64(
            "tau_request",
            "requested torque before limiting, N m",
            self.tau_request,
        );
        v.u64(
            "t_answers_ns",
            "CLOCK_MONOTONIC ns when the controller read rig/actuation before this step (0 unknown)",
            self.t_answers_ns,
        );
        v.f64s(
            "signals",
            "controller-internal signals, meaning depends on mode",
            &self.signals,
        );
        v.u64(
            "mode",
            "0 idle, 1 swing-up, 2 balance, 3 rise, 4 test",
            self.mode as u64,
        );
        v.u64(
            "flags",
            "1 = stalled: first output after standing still; 2 = standby not yet warm",
            self.flags as u64,
        );
        v.u64(
            "replica",
            "instance: 0, or 1 for a standby's second",
            self.replica as u64,
        );
        v.str(
            "mode_name",
            "controller mode",
            ControllerMode::from_code(self.mode).map_or("unknown", |m| m.name()),
        );
    }
    fn stamp(&self) -> Option<Stamp> {
        Some(self.stamp)
    }
}

impl Logged for Actuation {
    const SCHEMA: &'static str = "rig.Actuation";
    const DESCRIPTION: &'static str = "what rig-io applies (rig/actuation)";
    fn visit(&self, v: &mut dyn Visitor) {
        stamp(v, &self.stamp);
        v.f64("tau", "torque to apply, limited, N m", self.tau);
        v.f64(
            "tau_limit",
            "largest |tau| this supervisor lets through now, N m",
            self.tau_limit,
        );
        v.u64(
            "t_ns",
            "CLOCK_MONOTONIC ns when the supervisor decided it",
            self.t_ns,
        );
        v.u64("armed", "1 when armed", self.armed as u64);
        v.u64("estop", "1 when the e-stop is latched", self.estop as u64);
        v.u64(
            "reason",
            "reason code of the latest limiting or disarm",
            self.reason as u64,
        );
        v.str("reason_name", "reason", reason::name(self.reason));
        v.u64(
            "flags",
            "2 = standby supervisor not yet warm",
            self.flags as u64,
        );
        v.u64(
            "replica",
            "instance: 0, or 1 for a standby's second",
            self.replica as u64,
        );
    }
    fn stamp(&self) -> Option<Stamp> {
        Some(self.stamp)
    }
}

impl Logged for SafetyEvent {
    const SCHEMA: &'static str = "rig.SafetyEvent";
    const DESCRIPTION: &'static str = "arm/disarm transition or answer to a request (rig/safety)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.u64("t_ns", "CLOCK_MONOTONIC ns", self.t_ns);
        stamp(v, &self.stamp);
        v.u64(
            "request_id",
            "operator request answered, 0 if spontaneous",
            self.request_id,
        );
        v.u64(
            "from",
            "state before: 0 disarmed, 1 armed, 2 e-stopped",
            self.from as u64,
        );
        v.u64("to", "state after", self.to as u64);
        v.str("from_name", "state before", arm_state::name(self.from));
        v.str("to_name", "state after", arm_state::name(self.to));
        v.u64("reason", "reason code", self.reason as u64);
        v.str("reason_name", "reason", reason::name(self.reason));
        v.u64(
            "refused",
            "1 when a request was refused",
            self.refused as u64,
        );
        v.u64(
            "replica",
            "which supervisor: 0, or 1 for the second of a standby pair",
            self.replica as u64,
        );
        v.u64(
            "pair",
            "1 when that supervisor runs as one of a standby pair (rig arm waits for both)",
            self.pair as u64,
        );
        v.str("detail", "details", self.detail.as_str());
    }
    fn origin_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Logged for OperatorRequest {
    const SCHEMA: &'static str = "rig.OperatorRequest";
    const DESCRIPTION: &'static str = "arm, disarm, e-stop or query from rig (rig/operator)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.u64("t_ns", "CLOCK_MONOTONIC ns", self.t_ns);
        v.u64("id", "request id", self.id);
        v.u64(
            "request",
            "1 arm, 2 disarm, 3 e-stop, 4 query",
            self.request as u64,
        );
    }
    fn origin_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Logged for Truth {
    const SCHEMA: &'static str = "rig.Truth";
    const DESCRIPTION: &'static str = "simulated true state (rig/truth)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.f64("t_sim_s", "simulated time, s", self.t_sim_s);
        v.u64(
            "t_board_ms",
            "board time stamp of the frame, ms",
            self.t_board_ms as u64,
        );
        v.u64("duty", "applied duty, percent", self.duty as u64);
        v.u64("direction", "1 = positive torque", self.direction as u64);
        v.u64("stopped", "1 once X latched the board", self.stopped as u64);
        v.u64(
            "linked",
            "1 while the board's port exists",
            self.linked as u64,
        );
        v.f64("theta", "passive joint angle, rad", self.theta);
        v.f64("phi", "actuated joint angle, rad", self.phi);
        v.f64("theta_dot", "passive joint rate, rad/s", self.theta_dot);
        v.f64("phi_dot", "actuated joint rate, rad/s", self.phi_dot);
        v.f64("tau_applied", "motor torque applied, N m", self.tau_applied);
        v.f64("tau_push", "external push, N m", self.tau_push);
        v.f64("energy", "total mechanical energy, J", self.energy);
        v.u64(
            "duty_commands",
            "duty commands the board executed since start",
            self.duty_commands as u64,
        );
    }
}

impl Logged for Heartbeat {
    const SCHEMA: &'static str = "rig.Heartbeat";
    const DESCRIPTION: &'static str = "liveness of one process (rig/heartbeat)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.u64("t_ns", "CLOCK_MONOTONIC ns", self.t_ns);
        v.u64(
            "t_start_ns",
            "CLOCK_MONOTONIC ns at process start",
            self.t_start_ns,
        );
        v.u64("cycles", "frames handled since start", self.cycles);
        v.u64("last_seq", "newest measurement seq handled", self.last_seq);
        v.u64("pid", "pid", self.pid as u64);
        v.u64("restarts", "restarts by rig up", self.restarts as u64);
        v.u64("process", "process code", self.process as u64);
        v.str(
            "process_name",
            "process",
            ProcessKind::from_code(self.process).map_or("unknown", |p| p.name()),
        );
        v.u64("state", "process-specific state", self.state as u64);
        v.u64(
            "replica",
            "instance: 0, or 1 for a standby's second",
            self.replica as u64,
        );
        v.u64(
            "allocations",
            "heap allocations since start (2^64-1: not counted)",
            self.allocations,
        );
    }
    fn origin_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Logged for IoStatus {
    const SCHEMA: &'static str = "rig.IoStatus";
    const DESCRIPTION: &'static str = "board link counters from rig-io (rig/io/status)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.u64("t_ns", "CLOCK_MONOTONIC ns", self.t_ns);
        v.u64("frames", "stream frames parsed", self.frames);
        v.u64("echoes", "echo lines", self.echoes);
        v.u64("malformed", "lines that failed to parse", self.malformed);
        v.u64("overlong", "overlong lines", self.overlong);
        v.u64(
            "garbage_bytes",
            "bytes outside any line",
            self.garbage_bytes,
        );
        v.u64("out_of_range", "values out of range", self.out_of_range);
        v.u64(
            "missed_frames",
            "frames missing by board time",
            self.missed_frames,
        );
        v.u64("time_wraps", "board time wrap-arounds", self.time_wraps);
        v.u64(
            "deadline_misses",
            "actuations past their deadline",
            self.deadline_misses,
        );
        v.u64(
            "superseded",
            "misses: replaced by a newer frame",
            self.superseded,
        );
        v.u64(
            "answer_timeouts",
            "misses: no actuation by the deadline",
            self.answer_timeouts,
        );
        v.u64(
            "late_actuations",
            "actuations after their frame's deadline",
            self.late_actuations,
        );
        v.u64(
            "echo_mismatches",
            "echoes matching no command",
            self.echo_mismatches,
        );
        v.u64("echo_missing", "commands without echo", self.echo_missing);
        v.u64(
            "watchdog_zero",
            "watchdog zero-duty commands",
            self.watchdog_zero,
        );
        v.u64(
            "watchdog_cuts",
            "watchdog zero-duty that took duty away",
            self.watchdog_cuts,
        );
        v.u64(
            "commands_sent",
            "commands written to the board",
            self.commands_sent,
        );
        v.u64("link_losses", "link losses", self.link_losses);
        v.u64("link_up", "1 when frames arrive", self.link_up as u64);
        v.str("port", "port path", self.port.as_str());
    }
    fn origin_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Logged for Lifecycle {
    const SCHEMA: &'static str = "rig.Lifecycle";
    const DESCRIPTION: &'static str = "process lifecycle event from rig up (rig/lifecycle)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.u64("t_ns", "CLOCK_MONOTONIC ns", self.t_ns);
        v.u64("pid", "pid", self.pid as u64);
        v.i64("status", "exit code, or -signal", self.status as i64);
        v.u64("restarts", "restarts so far", self.restarts as u64);
        v.u64("process", "process code", self.process as u64);
        v.str(
            "process_name",
            "process",
            ProcessKind::from_code(self.process).map_or("unknown", |p| p.name()),
        );
        v.u64(
            "event",
            "1 started, 2 exited, 3 restarted, 4 gave up, 5 stopped",
            self.event as u64,
        );
        v.str("text", "the line rig up printed", self.text.as_str());
    }
    fn origin_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Logged for LatencySnapshot {
    const SCHEMA: &'static str = "rig.LatencySnapshot";
    const DESCRIPTION: &'static str =
        "cumulative latency histogram of one stage, with percentiles (rig/latency/<process>)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.u64("t_ns", "CLOCK_MONOTONIC ns when taken", self.t_ns);
        v.u64(
            "t_start_ns",
            "CLOCK_MONOTONIC ns when the histogram started",
            self.t_start_ns,
        );
        v.str("stage", "stage name", self.stage.as_str());
        v.u64("pid", "pid", self.pid as u64);
        v.u64("count", "recorded values", self.count);
        v.u64(
            "deadline_misses",
            "values above the stage deadline",
            self.deadline_misses,
        );
        let (p50, p90, p99, p999, max, mean) = match decode_snapshot(self) {
            Ok(h) => (
                h.value_at_quantile(0.5),
                h.value_at_quantile(0.9),
                h.value_at_quantile(0.99),
                h.value_at_quantile(0.999),
                h.max(),
                h.mean(),
            ),
            Err(_) => (0, 0, 0, 0, 0, 0.0),
        };
        v.u64("p50_ns", "median, ns", p50);
        v.u64("p90_ns", "90th percentile, ns", p90);
        v.u64("p99_ns", "99th percentile, ns", p99);
        v.u64("p999_ns", "99.9th percentile, ns", p999);
        v.u64("max_ns", "maximum, ns", max);
        v.f64("mean_ns", "mean, ns", mean);
        let len = (self.len as usize).min(LATENCY_SNAPSHOT_BYTES);
        let mut b64 = String::with_capacity(len.div_ceil(3) * 4);
        base64_into(&self.data[..len], &mut b64);
        v.str(
            "histogram_v2_base64",
            "hdrhistogram V2 serialisation, base64",
            &b64,
        );
    }
    fn origin_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Logged for ParamEvent {
    const SCHEMA: &'static str = "rig.ParamEvent";
    const DESCRIPTION: &'static str =
        "a run-time parameter's value and bounds: an answer, or a change applied (rig/params)";
    fn visit(&self, v: &mut dyn Visitor) {
        v.u64("t_ns", "CLOCK_MONOTONIC ns", self.t_ns);
        v.u64(
            "request_id",
            "the request answered, 0 if none",
            self.request_id,
        );
        v.str("key", "dotted rig-file key", self.key.as_str());
        v.f64(
            "value",
            "value in force (after an applied set: the new one)",
            self.value,
        );
        v.f64("previous", "value before an applied set", self.previous);
        v.f64("min", "lowest value allowed", self.min);
        v.f64("max", "highest value allowed", self.max);
        v.str("unit", "unit of value, min and max", self.unit.as_str());
        v.u64(
            "status",
            "0 info, 1 applied, 2 refused, 3 pending, 4 unknown key",
            self.status as u64,
        );
        v.str("status_name", "status", param_status::name(self.status));
        v.u64(
            "applied_seq",
            "first measurement seq an applied value is in force for, 0 otherwise",
            self.applied_seq,
        );
        v.str(
            "owner",
            "process that applies it",
            ProcessKind::from_code(self.owner).map_or("unknown", |k| k.name()),
        );
        v.str(
            "source",
            "who asked: launcher (rig param) or bridge (Foxglove)",
            ProcessKind::from_code(self.source).map_or("none", |k| k.name()),
        );
        v.str(
            "detail",
            "why a set was refused, naming the bound",
            self.detail.as_str(),
        );
    }
    fn origin_ns(&self) -> u64 {
        self.t_ns
    }
}

/// Standard base64 (RFC 4648, with padding).
pub fn base64_into(data: &[u8], out: &mut String) {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        out.push(A[(n >> 18) as usize & 63] as char);
        out.push(A[(n >> 12) as usize & 63] as char);
        out.push(if c.len() > 1 {
            A[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        out.push(if c.len() > 2 {
            A[n as usize & 63] as char
        } else {
            '='
        });
    }
}

// ---------------------------------------------------------------------------------------------
// JSON text

/// Writes one message as compact JSON into a reused buffer.
pub struct JsonWriter<'a> {
    out: &'a mut Vec<u8>,
    first: bool,
}

impl<'a> JsonWriter<'a> {
    /// Clears `out` and writes `msg` into it.
    pub fn write<T: Logged>(msg: &T, out: &'a mut Vec<u8>) {
        out.clear();
        out.push(b'{');
        let mut w = JsonWriter { out, first: true };
        msg.visit(&mut w);
        w.out.push(b'}');
    }

    fn key(&mut self, name: &str) {
        if !self.first {
            self.out.push(b',');
        }
        self.first = false;
        self.out.push(b'"');
        self.out.extend_from_slice(name.as_bytes());
        self.out.extend_from_slice(b"\":");
    }

    fn num_f64(&mut self, v: f64) {
        use std::io::Write;
        if v.is_finite() {
            // Debug gives the shortest text that reads back to the same f64, with an exponent
            // for very large or small values: valid JSON either way.
            let _ = write!(self.out, "{v:?}");
        } else {
            self.out.extend_from_slice(b"null");
        }
    }
}

/// Appends `s` as a JSON string literal.
pub fn json_string(out: &mut Vec<u8>, s: &str) {
    use std::io::Write;
    out.push(b'"');
    for c in s.chars() {
        match c {
            '"' => out.extend_from_slice(b"\\\""),
            '\\' => out.extend_from_slice(b"\\\\"),
            '\n' => out.extend_from_slice(b"\\n"),
            '\r' => out.extend_from_slice(b"\\r"),
            '\t' => out.extend_from_slice(b"\\t"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => {
                let mut buf = [0u8; 4];
                out.extend_from_slice(c.encode_utf8(&mut buf).as_bytes());
            }
        }
    }
    out.push(b'"');
}

impl Visitor for JsonWriter<'_> {
    fn u64(&mut self, name: &str, _desc: &str, v: u64) {
        use std::io::Write;
        self.key(name);
        let _ = write!(self.out, "{v}");
    }
    fn i64(&mut self, name: &str, _desc: &str, v: i64) {
        use std::io::Write;
        self.key(name);
        let _ = write!(self.out, "{v}");
    }
    fn f64(&mut self, name: &str, _desc: &str, v: f64) {
        self.key(name);
        self.num_f64(v);
    }
    fn str(&mut self, name: &str, _desc: &str, v: &str) {
        self.key(name);
        json_string(self.out, v);
    }
    fn f64s(&mut self, name: &str, _desc: &str, v: &[f64]) {
        self.key(name);
        self.out.push(b'[');
        for (i, x) in v.iter().enumerate() {
            if i > 0 {
                self.out.push(b',');
            }
            self.num_f64(*x);
        }
        self.out.push(b']');
    }
    fn begin(&mut self, name: &str, _desc: &str) {
        self.key(name);
        self.out.push(b'{');
        self.first = true;
    }
    fn end(&mut self) {
        self.out.push(b'}');
        self.first = false;
    }
}

// ---------------------------------------------------------------------------------------------
// JSON Schema

/// Builds the JSON Schema of a message type from a walk over a default value.
#[derive(Default)]
pub struct SchemaBuilder {
    out: Vec<u8>,
    first: Vec<bool>,
}

impl SchemaBuilder {
    /// The JSON Schema (draft 2020-12 subset Foxglove understands) of `T`.
    pub fn schema_of<T: Logged + Default>() -> Vec<u8> {
        let mut b = SchemaBuilder::default();
        b.out.extend_from_slice(
            b"{\"$schema\":\"https://json-schema.org/draft/2020-12/schema\",\"title\":",
        );
        json_string(&mut b.out, T::SCHEMA);
        b.out.extend_from_slice(b",\"description\":");
        json_string(&mut b.out, T::DESCRIPTION);
        b.out
            .extend_from_slice(b",\"type\":\"object\",\"properties\":{");
        b.first.push(true);
        T::default().visit(&mut b);
        b.out.extend_from_slice(b"}}");
        b.out
    }

    fn prop(&mut self, name: &str, desc: &str, ty: &str) {
        let first = self.first.last_mut().map(|f| std::mem::replace(f, false));
        if first == Some(false) {
            self.out.push(b',');
        }
        json_string(&mut self.out, name);
        self.out.extend_from_slice(b":{\"type\":");
        self.out.extend_from_slice(ty.as_bytes());
        self.out.extend_from_slice(b",\"description\":");
        json_string(&mut self.out, desc);
    }
}

impl Visitor for SchemaBuilder {
    fn u64(&mut self, name: &str, desc: &str, _v: u64) {
        self.prop(name, desc, "\"integer\"");
        self.out.extend_from_slice(b",\"minimum\":0}");
    }
    fn i64(&mut self, name: &str, desc: &str, _v: i64) {
        self.prop(name, desc, "\"integer\"");
        self.out.push(b'}');
    }
    fn f64(&mut self, name: &str, desc: &str, _v: f64) {
        self.prop(name, desc, "[\"number\",\"null\"]");
        self.out.push(b'}');
    }
    fn str(&mut self, name: &str, desc: &str, _v: &str) {
        self.prop(name, desc, "\"string\"");
        self.out.push(b'}');
    }
    fn f64s(&mut self, name: &str, desc: &str, v: &[f64]) {
        self.prop(name, desc, "\"array\"");
        use std::io::Write;
        let _ = write!(
            self.out,
            ",\"items\":{{\"type\":[\"number\",\"null\"]}},\"minItems\":{n},\"maxItems\":{n}}}",
            n = v.len()
        );
    }
    fn begin(&mut self, name: &str, desc: &str) {
        self.prop(name, desc, "\"object\"");
        self.out.extend_from_slice(b",\"properties\":{");
        self.first.push(true);
    }
    fn end(&mut self) {
        self.first.pop();
        self.out.extend_from_slice(b"}}");
    }
}

// ---------------------------------------------------------------------------------------------
// foxglove.Log

/// Schema name of Foxglove's log message.
pub const FOXGLOVE_LOG: &str = "foxglove.Log";

/// Foxglove's `foxglove.Log` JSON Schema (as published in foxglove/schemas).
pub const FOXGLOVE_LOG_SCHEMA: &str = r#"{"title":"foxglove.Log","description":"A log message","$comment":"Generated by https://github.com/foxglove/schemas","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"description":"Timestamp of log message"},"level":{"title":"foxglove.LogLevel","description":"Log level","oneOf":[{"title":"UNKNOWN","const":0},{"title":"DEBUG","const":1},{"title":"INFO","const":2},{"title":"WARNING","const":3},{"title":"ERROR","const":4},{"title":"FATAL","const":5}]},"message":{"type":"string","description":"Log message"},"name":{"type":"string","description":"Process or node name"},"file":{"type":"string","description":"Filename"},"line":{"type":"integer","minimum":0,"description":"Line number in the file"}}}"#;

/// `foxglove.LogLevel` values.
pub mod log_level {
    pub const INFO: u8 = 2;
    pub const WARNING: u8 = 3;
    pub const ERROR: u8 = 4;
}

/// Writes one `foxglove.Log` message (wall-clock time in ns since the epoch).
pub fn foxglove_log(out: &mut Vec<u8>, wall_ns: u64, level: u8, name: &str, message: &str) {
    use std::io::Write;
    out.clear();
    let _ = write!(
        out,
        "{{\"timestamp\":{{\"sec\":{},\"nsec\":{}}},\"level\":{level},\"message\":",
        wall_ns / 1_000_000_000,
        wall_ns % 1_000_000_000
    );
    json_string(out, message);
    out.extend_from_slice(b",\"name\":");
    json_string(out, name);
    out.extend_from_slice(b",\"file\":\"\",\"line\":0}");
}

/// The `foxglove.Log` line for a safety event: level and text.
pub fn safety_log(e: &SafetyEvent) -> (u8, String) {
    let level = if e.to == arm_state::ESTOPPED {
        log_level::ERROR
    } else if e.refused != 0
        || (e.to == arm_state::DISARMED
            && e.from == arm_state::ARMED
            && e.reason != reason::OPERATOR_DISARM)
    {
        log_level::WARNING
    } else {
        log_level::INFO
    };
    let what = if e.refused != 0 {
        format!(
            "request {} refused ({})",
            e.request_id,
            arm_state::name(e.from)
        )
    } else {
        format!("{} -> {}", arm_state::name(e.from), arm_state::name(e.to))
    };
    let mut text = format!("{what}: {}", reason::name(e.reason));
    if !e.detail.as_str().is_empty() {
        text.push_str(" (");
        text.push_str(e.detail.as_str());
        text.push(')');
    }
    if e.stamp.seq != 0 {
        text.push_str(&format!(" at seq {}", e.stamp.seq));
    }
    (level, text)
}

/// The `foxglove.Log` line for a lifecycle event: level, process name and text.
pub fn lifecycle_log(e: &Lifecycle) -> (u8, &'static str, String) {
    let process = ProcessKind::from_code(e.process).map_or("unknown", |p| p.binary());
    let level = match e.event {
        lifecycle_event::GAVE_UP => log_level::ERROR,
        lifecycle_event::EXITED if e.status != 0 => log_level::WARNING,
        _ => log_level::INFO,
    };
    let text = if e.text.as_str().is_empty() {
        let what = match e.event {
            lifecycle_event::STARTED => "started",
            lifecycle_event::EXITED => "exited",
            lifecycle_event::RESTARTED => "restarted",
            lifecycle_event::GAVE_UP => "gave up restarting",
            lifecycle_event::STOPPED => "stopped",
            _ => "unknown event",
        };
        format!(
            "{process} (pid {}) {what}, status {}, restarts {}",
            e.pid, e.status, e.restarts
        )
    } else {
        e.text.as_str().to_string()
    };
    (level, process, text)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(bytes: &[u8]) -> serde_json::Value {
        serde_json::from_slice(bytes)
            .unwrap_or_else(|e| panic!("invalid JSON {e}: {}", String::from_utf8_lossy(bytes)))
    }

    #[test]
    fn json_round_trips_values_and_nan_is_null() {
        let s = State {
            stamp: Stamp {
                seq: 42,
                t_rx_ns: 123_456_789,
            },
            theta: 1e-300,
            phi: -3.25,
            theta_dot: 1.0 / 3.0,
            phi_dot: 6.02e23,
            theta_ddot: f64::NAN,
            phi_ddot: f64::INFINITY,
            estimator: 2,
            valid: 1,
            ..Default::default()
        };
        let mut buf = Vec::new();
        JsonWriter::write(&s, &mut buf);
        let v = parse(&buf);
        assert_eq!(v["stamp"]["seq"], 42);
        assert_eq!(v["theta"].as_f64(), Some(1e-300));
        assert_eq!(v["theta_dot"].as_f64(), Some(1.0 / 3.0));
        assert_eq!(v["phi_dot"].as_f64(), Some(6.02e23));
        assert!(v["theta_ddot"].is_null());
        assert!(v["phi_ddot"].is_null());
        assert_eq!(v["estimator_name"], "levant");
    }

    #[test]
    fn schemas_are_json_and_list_every_field() {
        fn check<T: Logged + Default>() {
            let schema = parse(&SchemaBuilder::schema_of::<T>());
            let mut buf = Vec::new();
            JsonWriter::write(&T::default(), &mut buf);
            let msg = parse(&buf);
            let props = schema["properties"].as_object().unwrap();
            let fields = msg.as_object().unwrap();
            assert_eq!(
                props.keys().collect::<Vec<_>>(),
                fields.keys().collect::<Vec<_>>(),
                "{}",
                T::SCHEMA
            );
        }
        check::<Measurement>();
        check::<State>();
        check::<Command>();
        check::<Actuation>();
        check::<SafetyEvent>();
        check::<OperatorRequest>();
        check::<Truth>();
        check::<Heartbeat>();
        check::<IoStatus>();
        check::<Lifecycle>();
        check::<LatencySnapshot>();
        parse(FOXGLOVE_LOG_SCHEMA.as_bytes());
    }

    #[test]
    fn strings_are_escaped() {
        let mut e = SafetyEvent::default();
        e.detail.set("a \"quoted\"\\ line\n\u{1}");
        let mut buf = Vec::new();
        JsonWriter::write(&e, &mut buf);
        assert_eq!(parse(&buf)["detail"], "a \"quoted\"\\ line\n\u{1}");
        foxglove_log(&mut buf, 1_700_000_000_123_456_789, 3, "x\"y", "m");
        let v = parse(&buf);
        assert_eq!(v["timestamp"]["nsec"], 123_456_789);
        assert_eq!(v["name"], "x\"y");
    }

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (input, want) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            let mut s = String::new();
            base64_into(input.as_bytes(), &mut s);
            assert_eq!(s, want);
        }
    }
}
