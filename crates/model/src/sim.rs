//! Fixed-step fourth-order Runge–Kutta integration of a [`Plant`].
//!
//! The motor torque and the external torque on the passive joint are held constant across a
//! step (zero-order hold, as a PWM duty is between commands). The simulator (`rig-simplant`) and
//! the tests drive plants through this; a step of 1e-4 s keeps the energy drift of a frictionless
//! 20 s run far below 1e-5 J for both rigs (see the tests), and the step is configurable.

use nalgebra::Vector2;

use crate::plant::Plant;

/// Configuration and velocity of a 2-DoF plant: `q` in rad, `qd` in rad/s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    /// Joint angles `[passive, active]`, rad.
    pub q: Vector2<f64>,
    /// Joint rates `[passive, active]`, rad/s.
    pub qd: Vector2<f64>,
}

impl State {
    /// A state from angles (rad) and rates (rad/s).
    pub fn new(q: Vector2<f64>, qd: Vector2<f64>) -> Self {
        State { q, qd }
    }

    /// `[q1, q2, q̇1, q̇2]`.
    pub fn to_vector(&self) -> nalgebra::Vector4<f64> {
        nalgebra::Vector4::new(self.q[0], self.q[1], self.qd[0], self.qd[1])
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.q.iter().chain(self.qd.iter()).all(|x| x.is_finite())
    }
}

/// One RK4 step of length `dt` (s) with motor torque `tau` and external passive-joint torque
/// `external_passive` (N·m) held over the step.
pub fn rk4_step<P: Plant + ?Sized>(
    plant: &P,
    s: &State,
    tau: f64,
    external_passive: f64,
    dt: f64,
) -> State {
    let f = |q: &Vector2<f64>, qd: &Vector2<f64>| plant.dynamics(q, qd, tau, external_passive);
    let k1q = s.qd;
    let k1v = f(&s.q, &s.qd);
    let q2 = s.q + k1q * (0.5 * dt);
    let v2 = s.qd + k1v * (0.5 * dt);
    let k2q = v2;
    let k2v = f(&q2, &v2);
    let q3 = s.q + k2q * (0.5 * dt);
    let v3 = s.qd + k2v * (0.5 * dt);
    let k3q = v3;
    let k3v = f(&q3, &v3);
    let q4 = s.q + k3q * dt;
    let v4 = s.qd + k3v * dt;
    let k4q = v4;
    let k4v = f(&q4, &v4);
    State {
        q: s.q + (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (dt / 6.0),
        qd: s.qd + (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0),
    }
}

/// Integrate over `duration` (s) with held inputs, in equal steps no longer than `max_step` (s).
/// A non-positive or non-finite duration returns the state unchanged.
pub fn integrate<P: Plant + ?Sized>(
    plant: &P,
    s: &State,
    tau: f64,
    external_passive: f64,
    duration: f64,
    max_step: f64,
) -> State {
    if !(duration > 0.0 && duration.is_finite() && max_step > 0.0) {
        return *s;
    }
    let n = (duration / max_step).ceil().max(1.0) as u64;
    let h = duration / n as f64;
    let mut x = *s;
    for _ in 0..n {
        x = rk4_step(plant, &x, tau, external_passive, h);
    }
    x
}

/// A plant with its state and clock, advanced at a fixed internal step.
#[derive(Debug, Clone)]
pub struct Sim<P: Plant> {
    /// The plant model.
    pub plant: P,
    /// Current state.
    pub state: State,
    /// Simulated time, s.
    pub t: f64,
    /// Internal RK4 step, s (default 1e-4).
    pub step_s: f64,
}

/// An RK4 step `step_s` (s) as asked for, or 1e-4 s where it is not positive and finite.
pub fn valid_step_s(step_s: f64) -> f64 {
    if step_s > 0.0 && step_s.is_finite() {
        step_s
    } else {
        1e-4
    }
}

impl<P: Plant> Sim<P> {
    /// A simulation starting at `t = 0` in `state` with internal step `step_s` (s; non-positive
    /// or non-finite values fall back to 1e-4).
    pub fn new(plant: P, state: State, step_s: f64) -> Self {
        let step_s = valid_step_s(step_s);
        Sim {
            plant,
            state,
            t: 0.0,
            step_s,
        }
    }

    /// Advance to time `t_end` (s) with held inputs; the last step is shortened to land exactly on
    /// `t_end`. Does nothing if `t_end` is not after the current time.
    pub fn advance_to(&mut self, t_end: f64, tau: f64, external_passive: f64) {
        while self.t < t_end {
            let h = (t_end - self.t).min(self.step_s);
            if h < 1e-12 {
                self.t = t_end;
                break;
            }
            self.state = rk4_step(&self.plant, &self.state, tau, external_passive, h);
            self.t += h;
        }
    }

    /// Total energy of the current state, J.
    pub fn energy(&self) -> f64 {
        self.plant.energy(&self.state.q, &self.state.qd)
    }
}
