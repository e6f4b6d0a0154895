//! Trajectory swing-up of the gymnast: an iLQR planner with box torque limits and a
//! horizon search, giving a nominal trajectory and time-varying LQR gains to track it
//! (docs/CONTROL.md "Trajectory swing-up").
//!
//! * Model: x = [θ, φ, θ̇, φ̇] (rad, rad/s), u = τ (N·m), the rig file's `[plant]` model
//!   ([`rig_model::Plant::dynamics`], friction included when the rig file gives any), torque
//!   held over each step of `dt_s` and integrated with `substeps` RK4 steps.
//! * Limits: |τ| ≤ τ_plan and the DC motor's speed–torque line |τ + τ_stall φ̇/ω₀| ≤ τ_plan,
//!   both as hard bounds on u that move with φ̇ (box-DDP: a control at its bound gets no
//!   feedback in the backward pass and is clamped in the forward pass); |φ| ≤ `phi_limit_rad`
//!   as a quadratic penalty outside the range (φ is a state, not an input).
//! * Cost: ½ r u² dt per step plus the φ penalty, and at the end ½ eᵀ Q_f e with
//!   e = [wrap(θ − π), φ, θ̇, φ̇] scaled by the capture box, so the terminal cost is about 1 at
//!   the box's edge.
//! * Horizon search ([`plan_shortest`]): solve at the longest horizon, then shorten it step by
//!   step, each solve warm-started from the previous torque resampled to the new length, and
//!   keep the shortest whose open-loop rollout ends inside the capture box.
//! * Tracking gains ([`tvlqr`]): a backward Riccati recursion along the final trajectory with
//!   the tracking weights (the balance LQR's Q and R, times dt) and a terminal weight, on the
//!   Jacobians of the same discrete model. Unlike the planner's own feedback these gains are
//!   not zeroed where the plan saturates: the tracker has the headroom between τ_plan and the
//!   real limit.
//!
//! Jacobians are central finite differences of the discrete step (the model is smooth apart
//! from Coulomb friction's sign). Everything here allocates and is meant for the planner
//! thread ([`crate::trajectory::Planner`]), never the control path.

use nalgebra::{Matrix4, RowVector4, Vector4};
use rig_model::calibration::wrap_pi;
use rig_model::Plant;
use std::f64::consts::PI;

pub mod planner;
pub mod tracker;
pub use planner::{PlanSlot, Planner, TrackWeights};
pub use tracker::{TrackStatus, Tracked, Tracker, TrackerConfig};

/// Continuous-time dynamics ẋ = f(x, u) the planner works on (the nonlinear plant, or a
/// linear system in the tests).
pub trait Dynamics {
    /// ẋ for state x (rad, rad/s) and torque u (N·m).
    fn xdot(&self, x: &Vector4<f64>, u: f64) -> Vector4<f64>;
    /// Total energy minus that of the handstand, J (0 if the dynamics have no energy).
    fn energy_above_top(&self, _x: &Vector4<f64>) -> f64 {
        0.0
    }
}

/// A [`Plant`] as planner dynamics.
#[derive(Debug, Clone, Copy)]
pub struct PlantDynamics<P: Plant>(pub P);

impl<P: Plant> Dynamics for PlantDynamics<P> {
    fn xdot(&self, x: &Vector4<f64>, u: f64) -> Vector4<f64> {
        let q = nalgebra::Vector2::new(x[0], x[1]);
        let qd = nalgebra::Vector2::new(x[2], x[3]);
        let qdd = self.0.dynamics(&q, &qd, u, 0.0);
        Vector4::new(x[2], x[3], qdd[0], qdd[1])
    }

    fn energy_above_top(&self, x: &Vector4<f64>) -> f64 {
        let q = nalgebra::Vector2::new(x[0], x[1]);
        let qd = nalgebra::Vector2::new(x[2], x[3]);
        self.0.energy(&q, &qd) - self.0.potential_energy(&self.0.upright())
    }
}

/// ẋ = A x + B u (the linearisation, for tests where the answer is known).
#[derive(Debug, Clone, Copy)]
pub struct LinearDynamics {
    /// A, 1/s.
    pub a: Matrix4<f64>,
    /// B.
    pub b: Vector4<f64>,
    /// The state the linearisation is about (x is absolute, A acts on x − x0).
    pub x0: Vector4<f64>,
}

impl Dynamics for LinearDynamics {
    fn xdot(&self, x: &Vector4<f64>, u: f64) -> Vector4<f64> {
        self.a * (x - self.x0) + self.b * u
    }
}

/// Planner settings (from `[controller.swing_up.trajectory]` and the rig file's motor and
/// safety sections).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanConfig {
    /// Step of the plan = the stream period, s.
    pub dt_s: f64,
    /// RK4 steps per plan step.
    pub substeps: u32,
    /// Torque bound the plan uses, N·m (a fraction of the real limit: the rest is the
    /// tracker's headroom).
    pub tau_max_nm: f64,
    /// Speed–torque line: τ_stall/ω₀, N·m·s/rad (0: no speed limit).
    pub back_emf_nm_s: f64,
    /// |φ| range, rad.
    pub phi_limit_rad: f64,
    /// Penalty weight outside the φ range, per rad² per s.
    pub phi_weight: f64,
    /// Torque weight r, per (N·m)² per s.
    pub r: f64,
    /// Capture box the plan must end in: |θ − π|, |φ| (rad), |θ̇|, |φ̇| (rad/s).
    pub target_box: [f64; 3],
    /// Horizon search: longest, shortest and step, s.
    pub horizon_max_s: f64,
    /// Shortest horizon tried, s.
    pub horizon_min_s: f64,
    /// Step of the horizon search, s.
    pub horizon_step_s: f64,
    /// iLQR iterations per horizon (per continuation stage).
    pub max_iterations: u32,
    /// Continuation: the terminal weight's box is this many times the target box (1: the
    /// target itself).
    pub box_scale: f64,
    /// Continuation: weight of ½ (E − E_top)² in the terminal cost, 1/J².
    pub energy_weight: f64,
    /// A plan "lands" when it ends within this many times the target box (1: the target
    /// itself; the controller takes 4, well inside its capture region, where the balance
    /// LQR takes over).
    pub accept_scale: f64,
}

impl PlanConfig {
    /// Torque bounds (lo, hi) at state x, N·m.
    pub fn bounds(&self, x: &Vector4<f64>) -> (f64, f64) {
        let t = self.tau_max_nm;
        let e = self.back_emf_nm_s * x[3];
        let lo = (-t).max(-t - e);
        let hi = t.min(t - e);
        if lo <= hi {
            (lo, hi)
        } else {
            let m = 0.5 * (lo + hi);
            (m, m)
        }
    }

    /// Terminal weight: 1 at the edge of the target box in each coordinate.
    fn qf(&self) -> Matrix4<f64> {
        let [th, ph, w] = self.target_box.map(|b| b * self.box_scale);
        Matrix4::from_diagonal(&Vector4::new(
            1.0 / (th * th),
            1.0 / (ph * ph),
            1.0 / (w * w),
            1.0 / (w * w),
        ))
    }

    /// True if x is inside the target box.
    pub fn in_box(&self, x: &Vector4<f64>) -> bool {
        self.in_scaled_box(x, 1.0)
    }

    /// True if x is inside `scale` × the target box.
    pub fn in_scaled_box(&self, x: &Vector4<f64>, scale: f64) -> bool {
        let e = goal_error(x);
        let [th, ph, w] = self.target_box.map(|b| b * scale);
        e[0].abs() <= th && e[1].abs() <= ph && e[2].abs() <= w && e[3].abs() <= w
    }
}

/// e = [wrap(θ − π), φ, θ̇, φ̇]: the error from the handstand.
pub fn goal_error(x: &Vector4<f64>) -> Vector4<f64> {
    Vector4::new(wrap_pi(x[0] - PI), x[1], x[2], x[3])
}

/// x − x_ref with θ's difference wrapped.
pub fn state_error(x: &Vector4<f64>, x_ref: &Vector4<f64>) -> Vector4<f64> {
    let mut e = x - x_ref;
    e[0] = wrap_pi(e[0]);
    e
}

/// One step of dt with torque u held: `substeps` RK4 steps.
pub fn step<D: Dynamics>(d: &D, x: &Vector4<f64>, u: f64, dt: f64, substeps: u32) -> Vector4<f64> {
    let n = substeps.max(1);
    let h = dt / n as f64;
    let mut x = *x;
    for _ in 0..n {
        let k1 = d.xdot(&x, u);
        let k2 = d.xdot(&(x + k1 * (0.5 * h)), u);
        let k3 = d.xdot(&(x + k2 * (0.5 * h)), u);
        let k4 = d.xdot(&(x + k3 * h), u);
        x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    x
}

/// Jacobians (∂x⁺/∂x, ∂x⁺/∂u) of [`step`] by central differences.
pub fn jacobians<D: Dynamics>(
    d: &D,
    x: &Vector4<f64>,
    u: f64,
    dt: f64,
    substeps: u32,
) -> (Matrix4<f64>, Vector4<f64>) {
    let mut fx = Matrix4::zeros();
    for j in 0..4 {
        let h = 1e-6 * (1.0 + x[j].abs());
        let mut xp = *x;
        let mut xm = *x;
        xp[j] += h;
        xm[j] -= h;
        let col = (step(d, &xp, u, dt, substeps) - step(d, &xm, u, dt, substeps)) / (2.0 * h);
        fx.set_column(j, &col);
    }
    let h = 1e-6 * (1.0 + u.abs());
    let fu = (step(d, x, u + h, dt, substeps) - step(d, x, u - h, dt, substeps)) / (2.0 * h);
    (fx, fu)
}

/// A nominal trajectory and its tracking gains.
#[derive(Debug, Clone, Default)]
pub struct Plan {
    /// Board time the plan starts at (x[0] is the state then), s.
    pub t0_s: f64,
    /// Step, s.
    pub dt_s: f64,
    /// States x_0 … x_N (rad, rad/s).
    pub x: Vec<Vector4<f64>>,
    /// Torques u_0 … u_{N−1}, N·m.
    pub u: Vec<f64>,
    /// Tracking gains: τ = u_k − K_k (x − x_k), N·m per state unit, k < N.
    pub k: Vec<RowVector4<f64>>,
    /// The iLQR's final cost.
    pub cost: f64,
    /// Whether the open-loop rollout ends in the target box.
    pub lands: bool,
    /// The planner's request id this plan answers (0: none).
    pub request_id: u64,
    /// CLOCK_MONOTONIC (`rig_bus::now_ns`) when this plan was ready, ns.
    pub ready_ns: u64,
    /// Steps of the lead at the plan's start: the energy law's path predicted from the
    /// request's state (the optimised part starts after them).
    pub lead_steps: usize,
}

impl Plan {
    /// An empty plan with room for `steps` steps (so filling it does not reallocate).
    pub fn with_capacity(steps: usize) -> Plan {
        Plan {
            x: Vec::with_capacity(steps + 1),
            u: Vec::with_capacity(steps),
            k: Vec::with_capacity(steps),
            ..Default::default()
        }
    }

    /// Number of steps N (0: no plan).
    pub fn steps(&self) -> usize {
        self.u.len()
    }

    /// Horizon N dt, s.
    pub fn horizon_s(&self) -> f64 {
        self.steps() as f64 * self.dt_s
    }

    /// Copy of `other` into this plan's buffers (no allocation when they are large enough).
    pub fn copy_from(&mut self, other: &Plan) {
        self.t0_s = other.t0_s;
        self.dt_s = other.dt_s;
        self.cost = other.cost;
        self.lands = other.lands;
        self.request_id = other.request_id;
        self.ready_ns = other.ready_ns;
        self.lead_steps = other.lead_steps;
        self.x.clear();
        self.x.extend_from_slice(&other.x);
        self.u.clear();
        self.u.extend_from_slice(&other.u);
        self.k.clear();
        self.k.extend_from_slice(&other.k);
    }
}

/// Cost of one step (without the terminal part).
fn running_cost(c: &PlanConfig, x: &Vector4<f64>, u: f64) -> f64 {
    let over = (x[1].abs() - c.phi_limit_rad).max(0.0);
    0.5 * c.dt_s * (c.r * u * u + c.phi_weight * over * over)
}

fn terminal_cost<D: Dynamics>(d: &D, c: &PlanConfig, x: &Vector4<f64>) -> f64 {
    let e = goal_error(x);
    let de = d.energy_above_top(x);
    0.5 * (e.transpose() * c.qf() * e)[(0, 0)] + 0.5 * c.energy_weight * de * de
}

/// Gradient and Gauss–Newton Hessian of the terminal cost.
fn terminal_derivatives<D: Dynamics>(
    d: &D,
    c: &PlanConfig,
    x: &Vector4<f64>,
) -> (Vector4<f64>, Matrix4<f64>) {
    let qf = c.qf();
    let e = goal_error(x);
    let mut vx = qf * e;
    let mut vxx = qf;
    if c.energy_weight > 0.0 {
        let de = d.energy_above_top(x);
        let mut g = Vector4::zeros();
        for j in 0..4 {
            let h = 1e-6;
            let mut xp = *x;
            let mut xm = *x;
            xp[j] += h;
            xm[j] -= h;
            g[j] = (d.energy_above_top(&xp) - d.energy_above_top(&xm)) / (2.0 * h);
        }
        vx += g * (c.energy_weight * de);
        vxx += g * g.transpose() * c.energy_weight;
    }
    (vx, vxx)
}

/// Rolls `u` out from `x0` (clamped to the bounds) into `xs`; returns the total cost.
fn rollout<D: Dynamics>(
    d: &D,
    c: &PlanConfig,
    x0: &Vector4<f64>,
    u: &mut [f64],
    xs: &mut Vec<Vector4<f64>>,
) -> f64 {
    xs.clear();
    xs.push(*x0);
    let mut cost = 0.0;
    for uk in u.iter_mut() {
        let x = *xs.last().unwrap_or(x0);
        let (lo, hi) = c.bounds(&x);
        *uk = uk.clamp(lo, hi);
        cost += running_cost(c, &x, *uk);
        xs.push(step(d, &x, *uk, c.dt_s, c.substeps));
    }
    cost + terminal_cost(d, c, xs.last().unwrap_or(x0))
}

/// The result of one iLQR solve.
#[derive(Debug, Clone)]
pub struct Solution {
    /// States x_0 … x_N.
    pub x: Vec<Vector4<f64>>,
    /// Torques, N·m.
    pub u: Vec<f64>,
    /// The planner's own feedback gains (u = u_k + K_k (x − x_k); zero where clamped).
    pub k: Vec<RowVector4<f64>>,
    /// Final cost.
    pub cost: f64,
    /// Iterations run.
    pub iterations: u32,
}

/// iLQR (box-DDP for a scalar input) from x0 with the initial torque sequence `u_init`.
pub fn ilqr<D: Dynamics>(d: &D, c: &PlanConfig, x0: &Vector4<f64>, u_init: &[f64]) -> Solution {
    let n = u_init.len();
    let mut u = u_init.to_vec();
    let mut xs = Vec::with_capacity(n + 1);
    let mut cost = rollout(d, c, x0, &mut u, &mut xs);
    let mut kff = vec![0.0; n];
    let mut kfb = vec![RowVector4::zeros(); n];
    let mut fxs = vec![Matrix4::zeros(); n];
    let mut fus = vec![Vector4::zeros(); n];
    let mut x_new = Vec::with_capacity(n + 1);
    let mut u_new = vec![0.0; n];
    let mut mu = 1e-6;
    let mut iterations = 0;
    for _ in 0..c.max_iterations {
        iterations += 1;
        for k in 0..n {
            let (fx, fu) = jacobians(d, &xs[k], u[k], c.dt_s, c.substeps);
            fxs[k] = fx;
            fus[k] = fu;
        }
        // Backward pass, with Levenberg–Marquardt regularisation on V_xx when Q_uu is not
        // positive.
        let mut ok = false;
        for _ in 0..20 {
            let (mut vx, mut vxx) = terminal_derivatives(d, c, &xs[n]);
            let mut bad = false;
            for k in (0..n).rev() {
                let x = &xs[k];
                let (fx, fu) = (&fxs[k], &fus[k]);
                let over = x[1].abs() - c.phi_limit_rad;
                let mut lx = Vector4::zeros();
                let mut lxx = Matrix4::zeros();
                if over > 0.0 {
                    lx[1] = c.dt_s * c.phi_weight * over * x[1].signum();
                    lxx[(1, 1)] = c.dt_s * c.phi_weight;
                }
                let lu = c.dt_s * c.r * u[k];
                let luu = c.dt_s * c.r;
                let qx = lx + fx.transpose() * vx;
                let qu = lu + fu.dot(&vx);
                let vxx_reg = vxx + Matrix4::identity() * mu;
                let qxx = lxx + fx.transpose() * vxx * fx;
                // Gains from the regularised Q_uu, Q_ux; the value function's update from
                // the plain ones (Tassa et al.), else V_xx turns indefinite as μ grows.
                let quu = luu + (fu.transpose() * vxx_reg * fu)[(0, 0)];
                let qux: RowVector4<f64> = fu.transpose() * vxx_reg * fx;
                let quu0 = luu + (fu.transpose() * vxx * fu)[(0, 0)];
                let qux0: RowVector4<f64> = fu.transpose() * vxx * fx;
                if quu.is_nan() || quu <= 0.0 {
                    bad = true;
                    break;
                }
                let (lo, hi) = c.bounds(x);
                let du = -qu / quu;
                let (du, kk) = if u[k] + du > hi {
                    (hi - u[k], RowVector4::zeros())
                } else if u[k] + du < lo {
                    (lo - u[k], RowVector4::zeros())
                } else {
                    (du, -qux / quu)
                };
                kff[k] = du;
                kfb[k] = kk;
                vx =
                    qx + kk.transpose() * (quu0 * du) + kk.transpose() * qu + qux0.transpose() * du;
                vxx = qxx
                    + kk.transpose() * quu0 * kk
                    + kk.transpose() * qux0
                    + qux0.transpose() * kk;
                vxx = (vxx + vxx.transpose()) * 0.5;
            }
            if bad {
                mu = (mu * 10.0).max(1e-4);
                continue;
            }
            ok = true;
            break;
        }
        if !ok {
            break;
        }
        // Forward pass with a backtracking line search.
        let mut accepted = false;
        let mut alpha = 1.0;
        for _ in 0..12 {
            x_new.clear();
            x_new.push(*x0);
            let mut c_new = 0.0;
            for k in 0..n {
                let x = x_new[k];
                let dx = x - xs[k];
                let (lo, hi) = c.bounds(&x);
                let uk = (u[k] + alpha * kff[k] + (kfb[k] * dx)[(0, 0)]).clamp(lo, hi);
                u_new[k] = uk;
                c_new += running_cost(c, &x, uk);
                x_new.push(step(d, &x, uk, c.dt_s, c.substeps));
            }
            c_new += terminal_cost(d, c, &x_new[n]);
            if c_new.is_finite() && c_new < cost {
                let rel = (cost - c_new) / cost.max(1e-12);
                std::mem::swap(&mut xs, &mut x_new);
                std::mem::swap(&mut u, &mut u_new);
                cost = c_new;
                accepted = true;
                // A step the line search had to shorten says the model of the cost was poor:
                // regularise more instead of calling it converged.
                if alpha < 0.5 {
                    mu = (mu * 4.0).max(1e-6);
                } else {
                    mu = (mu / 3.0).max(1e-9);
                }
                if rel < 1e-5 && alpha >= 0.5 {
                    return Solution {
                        x: xs,
                        u,
                        k: kfb,
                        cost,
                        iterations,
                    };
                }
                break;
            }
            alpha *= 0.5;
        }
        if !accepted {
            mu *= 10.0;
            if mu > 1e6 {
                break;
            }
        }
    }
    Solution {
        x: xs,
        u,
        k: kfb,
        cost,
        iterations,
    }
}

// The trajectory, the model and the three weights are what the recursion is; a struct for
// them would only be unpacked again.
#[allow(clippy::too_many_arguments)]
/// Time-varying LQR gains along (xs, us): τ = u_k − K_k (x − x_k) minimising
/// Σ (δxᵀ Q δx + R δu²) dt + δx_Nᵀ S δx_N on the discrete model's Jacobians.
pub fn tvlqr<D: Dynamics>(
    d: &D,
    dt: f64,
    substeps: u32,
    xs: &[Vector4<f64>],
    us: &[f64],
    q: &Matrix4<f64>,
    r: f64,
    s_final: &Matrix4<f64>,
) -> Vec<RowVector4<f64>> {
    let n = us.len();
    let mut ks = vec![RowVector4::zeros(); n];
    let mut s = *s_final;
    let (qd, rd) = (q * dt, r * dt);
    for k in (0..n).rev() {
        let (a, b) = jacobians(d, &xs[k], us[k], dt, substeps);
        let bs: RowVector4<f64> = b.transpose() * s;
        let den = rd + bs.dot(&b.transpose());
        let kk: RowVector4<f64> = (bs * a) / den;
        let acl = a - b * kk;
        s = qd + kk.transpose() * rd * kk + acl.transpose() * s * acl;
        s = (s + s.transpose()) * 0.5;
        ks[k] = kk;
    }
    ks
}

/// Resample a torque sequence to `n` steps (time scaled to the new horizon).
fn resample(u: &[f64], n: usize) -> Vec<f64> {
    if u.is_empty() {
        return vec![0.0; n];
    }
    (0..n)
        .map(|i| {
            let s = i as f64 * u.len() as f64 / n as f64;
            u[(s as usize).min(u.len() - 1)]
        })
        .collect()
}

/// The horizon search's result.
#[derive(Debug, Clone)]
pub struct Search {
    /// The shortest horizon whose plan lands in the target box (None: none did).
    pub best: Option<Solution>,
    /// Horizons tried, s, with whether each landed.
    pub tried: Vec<(f64, bool)>,
    /// The seed's horizon (the fastest pump), s.
    pub seed_s: f64,
}

/// The pumps tried as seeds (amplitude, band, atan gain, kp, kd): the fastest of a small grid
/// from hanging starts (`explore` in the tests).
pub const PUMPS: [Pump; 8] = [
    Pump::seed(2.5, 1.0, 1.0, 150.0, 10.0),
    Pump::seed(2.5, 1.0, 3.0, 400.0, 25.0),
    Pump::seed(2.5, 3.0, 3.0, 400.0, 10.0),
    Pump::seed(2.5, 1.0, 30.0, 150.0, 10.0),
    Pump::seed(2.5, 1.0, 1.0, 400.0, 10.0),
    Pump::seed(1.5, 1.0, 3.0, 150.0, 10.0),
    Pump::seed(2.0, 1.0, 3.0, 150.0, 10.0),
    Pump::seed(1.5, 1.0, 30.0, 400.0, 25.0),
];

/// Terminal-box scales of the continuation (the last is the target box itself).
const STAGES: [f64; 3] = [4.0, 2.0, 1.0];

/// iLQR through the continuation stages from `u`.
fn solve_staged<D: Dynamics>(d: &D, c: &PlanConfig, x0: &Vector4<f64>, u: Vec<f64>) -> Solution {
    let mut u = u;
    let mut sol = None;
    for s in STAGES {
        let cs = PlanConfig { box_scale: s, ..*c };
        let r = ilqr(d, &cs, x0, &u);
        u = r.u.clone();
        sol = Some(r);
    }
    let mut sol = sol.expect("STAGES is not empty");
    // The reported cost is the target's.
    sol.cost = {
        let mut u = sol.u.clone();
        let mut xs = Vec::new();
        rollout(d, c, x0, &mut u, &mut xs)
    };
    sol
}

/// Horizon search from x0 on the plant: seed with the fastest pump of [`PUMPS`] that reaches
/// 4 × the target box within `horizon_max_s`, polish it with iLQR into the target box, then
/// shorten the horizon by `horizon_step_s` (each solve warm-started from the last, time
/// rescaled) while the plan still lands, down to `horizon_min_s`.
pub fn plan_shortest<P: Plant + Copy>(plant: &P, c: &PlanConfig, x0: &Vector4<f64>) -> Search {
    plan_shortest_with(plant, c, x0, &mut |_| true)
}

/// [`plan_shortest`], handing each plan that lands to `on_land` as it is found (the planner
/// thread publishes the first at once and each shorter one after it); the search stops when
/// it returns false.
pub fn plan_shortest_with<P: Plant + Copy>(
    plant: &P,
    c: &PlanConfig,
    x0: &Vector4<f64>,
    on_land: &mut dyn FnMut(&Solution) -> bool,
) -> Search {
    let d = PlantDynamics(*plant);
    let steps = |t: f64| ((t / c.dt_s).round() as usize).max(1);
    let seed_cfg = PlanConfig {
        box_scale: STAGES[0],
        ..*c
    };
    let mut seeds: Vec<Vec<f64>> = PUMPS
        .iter()
        .flat_map(|p| {
            // Near rest the first swing may go either way: seed both.
            let kicks: &[f64] = if x0[2].abs() + x0[3].abs() < 0.2 {
                &[1.0, -1.0]
            } else {
                &[0.0]
            };
            kicks
                .iter()
                .map(|&kick| {
                    pump_guess(
                        plant,
                        &seed_cfg,
                        x0,
                        c.horizon_max_s,
                        &Pump { kick, ..*p },
                        1.0,
                    )
                })
                .collect::<Vec<_>>()
        })
        .filter(|(_, j)| *j < 1.0)
        .map(|(u, _)| u)
        .collect();
    seeds.sort_by_key(|u| u.len());
    let mut tried = Vec::new();
    let lands = |sol: &Solution| {
        sol.x
            .last()
            .is_some_and(|x| c.in_scaled_box(x, c.accept_scale))
    };
    // The fastest seed whose polished plan lands (landing is sensitive to the seed).
    let mut first = None;
    // Every seed, then the fastest again with three times the iterations.
    let retry = PlanConfig {
        max_iterations: 3 * c.max_iterations,
        ..*c
    };
    let attempts = seeds
        .iter()
        .map(|s| (s, c))
        .chain(seeds.first().map(|s| (s, &retry)));
    for (seed, cfg) in attempts {
        let t = seed.len() as f64 * c.dt_s;
        let sol = solve_staged(&d, cfg, x0, seed.clone());
        let ok = lands(&sol);
        tried.push((t, ok));
        if ok {
            let more = on_land(&sol);
            first = Some((t, sol, more));
            break;
        }
    }
    let Some((seed_s, first, mut more)) = first else {
        return Search {
            best: None,
            tried,
            seed_s: seeds.first().map_or(f64::NAN, |u| u.len() as f64 * c.dt_s),
        };
    };
    let mut guess = first.u.clone();
    let mut best = Some(first);
    let mut t = seed_s - c.horizon_step_s;
    let mut failures = 0;
    while more && t >= c.horizon_min_s - 1e-9 {
        let sol = solve_staged(&d, c, x0, resample(&guess, steps(t)));
        let ok = lands(&sol);
        tried.push((t, ok));
        if ok {
            more = on_land(&sol);
            guess = sol.u.clone();
            best = Some(sol);
            failures = 0;
        } else {
            failures += 1;
            // One more step past the first failure: the search is not monotonic.
            if failures >= 2 {
                break;
            }
        }
        t -= c.horizon_step_s;
    }
    Search {
        best,
        tried,
        seed_s,
    }
}

#[cfg(test)]
mod tests;

/// Parameters of the energy pump that seeds the planner ([`pump_guess`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pump {
    /// Amplitude of φ_d, rad.
    pub amplitude_rad: f64,
    /// Energy band of the shaping, J.
    pub band_j: f64,
    /// Gain k in atan(k w), s.
    pub atan_gain_s: f64,
    /// PD gains of the collocated loop, 1/s² and 1/s.
    pub kp: f64,
    /// Derivative gain, 1/s.
    pub kd: f64,
    /// The first swing's direction from rest (±1; 0: the sign of the rate).
    pub kick: f64,
}

impl Pump {
    /// A seed pump of [`PUMPS`]: (amplitude, band, atan gain, kp, kd), the first swing's
    /// direction from the rate.
    const fn seed(amplitude_rad: f64, band_j: f64, atan_gain_s: f64, kp: f64, kd: f64) -> Self {
        Self {
            amplitude_rad,
            band_j,
            atan_gain_s,
            kp,
            kd,
            kick: 0.0,
        }
    }
}

/// An energy pump as the first guess (iLQR from a guess far from any swing-up stalls in a
/// local minimum of this very non-convex problem): collocated PFL on φ_d = a atan(k w), w the
/// bar's momentum rate, a = amplitude × clamp((E_top − E)/band, −1, 1), torque clamped to the
/// plan's bounds, rolled out on the model for up to `t_max_s`. Returns the torques up to the
/// first state whose terminal cost is below `j_stop` (or the nearest), and that cost.
pub fn pump_guess<P: Plant + Copy>(
    plant: &P,
    c: &PlanConfig,
    x0: &Vector4<f64>,
    t_max_s: f64,
    p: &Pump,
    j_stop: f64,
) -> (Vec<f64>, f64) {
    let d = PlantDynamics(*plant);
    let n = (t_max_s / c.dt_s).round() as usize;
    let mut x = *x0;
    let mut us = Vec::with_capacity(n);
    let (mut best, mut best_n) = (f64::INFINITY, 0);
    let qf = c.qf();
    for k in 0..n {
        let q = nalgebra::Vector2::new(x[0], x[1]);
        let qd = nalgebra::Vector2::new(x[2], x[3]);
        let dm = plant.mass_matrix(&q);
        let w = (dm[(0, 0)] * qd[0] + dm[(0, 1)] * qd[1]) / dm[(0, 0)];
        // From rest the reference would stay at zero: start the first swing either way.
        let w = if w.abs() >= 0.1 {
            w
        } else if p.kick != 0.0 {
            0.1 * p.kick
        } else {
            0.1f64.copysign(w)
        };
        let de = d.energy_above_top(&x);
        let a = p.amplitude_rad.min(c.phi_limit_rad) * (-de / p.band_j).clamp(-1.0, 1.0);
        let phi_d = a * (p.atan_gain_s * w).atan();
        let v2 = p.kp * (phi_d - x[1]) - p.kd * x[3];
        let (lo, hi) = c.bounds(&x);
        let u = crate::gymnast::pfl_torque(plant, &q, &qd, v2).clamp(lo, hi);
        us.push(u);
        x = step(&d, &x, u, c.dt_s, c.substeps);
        let e = goal_error(&x);
        let j = 0.5 * (e.transpose() * qf * e)[(0, 0)];
        if j < best {
            best = j;
            best_n = k + 1;
        }
        if j < j_stop {
            break;
        }
    }
    us.truncate(best_n.max(1));
    (us, best)
}
