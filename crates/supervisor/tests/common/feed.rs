//! Feeding the supervisor's machine by hand what the stack sends it: heartbeats, a frame's
//! measurement, state and command at the times they arrive, its tick, operator requests.
//! Shared by the unit tests (`src/machine/tests.rs`, through `#[path]`) and `tests/no_alloc.rs`,
//! so the allocation test drives the machine as the unit tests do. Nothing here allocates.

use super::Supervisor;
use rig_bus::msg::{Command, Heartbeat, Measurement, OperatorRequest, ProcessKind, Stamp, State};

pub const MS: u64 = 1_000_000;

/// A heartbeat of `kind` from `pid`, sent and received at `now`.
pub fn beat(sup: &mut Supervisor, kind: ProcessKind, pid: u32, now: u64) {
    let hb = Heartbeat {
        t_ns: now,
        pid,
        process: kind as u8,
        ..Default::default()
    };
    sup.on_heartbeat(&hb, now);
}

/// Frame `seq`'s measurement of `theta`, received at `now`, the board's clock at `t_board_ms`,
/// with `flags` (`measurement_flags`); its stamp.
pub fn measurement(
    sup: &mut Supervisor,
    seq: u64,
    now: u64,
    theta: f64,
    t_board_ms: u32,
    flags: u32,
) -> Stamp {
    let stamp = Stamp { seq, t_rx_ns: now };
    let m = Measurement {
        stamp,
        theta,
        t_board_ms,
        flags,
        ..Default::default()
    };
    sup.on_measurement(&m, now);
    stamp
}

/// The rest of the frame whose measurement has `stamp`: its valid state of `theta` 0.1 ms after
/// the measurement (if `state`), a command `(tau, flags)` 0.2 ms after (if Some), and the tick
/// 3 ms after.
pub fn rest_of_frame(
    sup: &mut Supervisor,
    stamp: Stamp,
    theta: f64,
    state: bool,
    command: Option<(f64, u8)>,
) {
    let now = stamp.t_rx_ns;
    if state {
        let s = State {
            stamp,
            theta,
            valid: 1,
            ..Default::default()
        };
        sup.on_state(&s, now + 100_000);
    }
    if let Some((tau, flags)) = command {
        let c = Command {
            stamp,
            tau_request: tau,
            flags,
            ..Default::default()
        };
        sup.on_command(&c, now + 200_000);
    }
    sup.tick(now + 3 * MS);
}

/// An operator request `code` with `id`, sent and received at `now`.
pub fn request(sup: &mut Supervisor, code: u8, id: u64, now: u64) {
    let req = OperatorRequest {
        t_ns: now,
        id,
        request: code,
        _pad: [0; 7],
    };
    sup.on_operator(&req, now);
}
