//! `rig-sim`: one model of the board's sensors and one in-process closed loop, shared by the
//! simulated board (`rig-simplant`), the in-process scenario tests (`tests/scenarios.rs`) and
//! the launcher (`rig scenario` scores the whole stack into the same [`Trace`]).
//!
//! * [`sensors`] — true state → the board's raw counts (potentiometer rounded and wrapped,
//!   encoder edges floored as an edge counter, current sense clamped), with seeded noise.
//!   [`sensors::Sensors::sample`] is a pure function of the state, torque and the draws so far.
//! * [`closed_loop`] — plant (RK4) + sensors + estimator + control law at the stream period,
//!   generic over [`StateEstimator`] and [`ControlLaw`]; [`closed_loop::run`] is deterministic
//!   and errors (never panics) on a bad period, step or duration, or a diverging simulation.
//! * [`trace`] — [`Trace`] / [`Sample`], one sample per frame, and the scores taken of them.
//!
//! A leaf: it depends on the model, the bus's message types and the protocol's constants, not
//! on any process crate. The linear-algebra routines (discretisation, DARE, Kalman gain) are
//! `rig_model::linalg`. Units: s, rad, rad/s, N·m.

pub mod closed_loop;
pub mod sensors;
pub mod trace;

pub use closed_loop::{ControlLaw, StateEstimator};
pub use trace::{Sample, Trace};

/// The swing-up sweep's starts: θ̇0 = ±0.2 … ±1.2 rad/s from hanging and θ0 = ±0.1, ±0.2 rad at
/// rest (rad, rad/s).
pub const SWEEP_STARTS: [(f64, f64); 20] = [
    (0.0, 0.2),
    (0.0, -0.2),
    (0.0, 0.3),
    (0.0, -0.3),
    (0.0, 0.4),
    (0.0, -0.4),
    (0.0, 0.5),
    (0.0, -0.5),
    (0.0, 0.6),
    (0.0, -0.6),
    (0.0, 0.8),
    (0.0, -0.8),
    (0.0, 1.0),
    (0.0, -1.0),
    (0.0, 1.2),
    (0.0, -1.2),
    (0.1, 0.0),
    (-0.1, 0.0),
    (0.2, 0.0),
    (-0.2, 0.0),
];
