//! The estimator's output as the controller's tests feed it. Shared by the unit tests
//! (`src/tests.rs`, through `#[path]`) and the integration tests.
#![allow(dead_code)]

use rig_bus::msg::{Stamp, State};

/// Frame `seq`'s valid state at board time `t` (s), received at `t`: angles `q` (θ, φ) and
/// rates `qd`, rad and rad/s.
pub fn state_at(seq: u64, t: f64, q: [f64; 2], qd: [f64; 2]) -> State {
    State {
        stamp: Stamp {
            seq,
            t_rx_ns: (t * 1e9) as u64,
        },
        t_board_s: t,
        theta: q[0],
        phi: q[1],
        theta_dot: qd[0],
        phi_dot: qd[1],
        valid: 1,
        ..Default::default()
    }
}
