//! The planner thread and its hand-over slots: the control loop posts its state into a
//! request slot and picks up finished plans from a plan slot, each with `try_lock` only (it
//! never waits for the planner) and by swapping whole pre-allocated [`Plan`]s (it never
//! allocates). The planner runs at normal scheduling: it must not hold off the real-time
//! threads of the stack.

use super::{plan_shortest, plan_shortest_with, tvlqr, Plan, PlanConfig, PlantDynamics};
use nalgebra::{Matrix4, Vector4};
use rig_model::Plant;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most steps a plan may have, its lead included (8 s at 4 ms): the slots' buffers are this
/// large.
pub const MAX_STEPS: usize = 2000;

/// A state to plan from: board time (s) and x = [θ, φ, θ̇, φ̇].
#[derive(Debug, Clone, Copy, Default)]
pub struct Request {
    /// Board time, s.
    pub t_s: f64,
    /// State, rad and rad/s.
    pub x: Vector4<f64>,
    /// Increasing id (0: none).
    pub id: u64,
    /// The plan starts this long after `t_s` (board time), from the state the energy law is
    /// predicted to reach by then, s.
    pub lead_s: f64,
    /// Why the control loop asked (for the planner's log line): [`Why`].
    pub why: Why,
    /// The state then minus the plan's, [θ, φ, θ̇, φ̇] (late, far, error, ended).
    pub error: Vector4<f64>,
    /// Time into the plan at the request, s (late, error, ended).
    pub into_plan_s: f64,
}

/// Why a plan was asked for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Why {
    /// The swing-up's first request, or no plan in hand.
    #[default]
    Start,
    /// The plan came after its start.
    Late,
    /// The state was too far from the plan's start (the prediction over the lead).
    Far,
    /// The tracking error left its bound.
    Error,
    /// The plan ended outside the capture region.
    Ended,
    /// The last request got no plan (none landed, or none came in time).
    Failed,
}

/// What the planner and the control loop share.
#[derive(Debug)]
pub struct PlanSlot {
    request: Mutex<Request>,
    plan: Mutex<Plan>,
    /// A plan newer than the control loop's is waiting in `plan`.
    fresh: AtomicBool,
    /// Planner wall time of the last plan, µs (for the report).
    last_compute_us: AtomicU64,
    /// Id of the last request no plan landed for.
    failed_id: AtomicU64,
    /// Id of the request being searched (0: idle).
    searching_id: AtomicU64,
}

impl PlanSlot {
    fn new() -> Self {
        PlanSlot {
            request: Mutex::new(Request::default()),
            plan: Mutex::new(Plan::with_capacity(MAX_STEPS)),
            fresh: AtomicBool::new(false),
            last_compute_us: AtomicU64::new(0),
            failed_id: AtomicU64::new(0),
            searching_id: AtomicU64::new(0),
        }
    }

    /// Control loop: post a state to plan from; false if the planner holds the slot this
    /// instant (the next cycle posts again). No allocation, no wait.
    pub fn post(&self, req: Request) -> bool {
        match self.request.try_lock() {
            Ok(mut r) => {
                *r = req;
                true
            }
            Err(_) => false,
        }
    }

    /// Control loop: swap a waiting plan into `mine` (the old one goes back to the planner as
    /// a buffer). True if a new plan was taken. No allocation, no wait.
    pub fn take(&self, mine: &mut Plan) -> bool {
        if !self.fresh.load(Ordering::Acquire) {
            return false;
        }
        match self.plan.try_lock() {
            Ok(mut p) => {
                std::mem::swap(&mut *p, mine);
                self.fresh.store(false, Ordering::Release);
                true
            }
            Err(_) => false,
        }
    }

    /// Whether a plan is waiting to be taken.
    pub fn fresh(&self) -> bool {
        self.fresh.load(Ordering::Acquire)
    }

    /// Id of the request the planner is searching (0: idle).
    pub fn searching_id(&self) -> u64 {
        self.searching_id.load(Ordering::Acquire)
    }

    /// Id of the last request no plan landed for (0: none).
    pub fn failed_id(&self) -> u64 {
        self.failed_id.load(Ordering::Acquire)
    }

    /// Wall time the last plan took, s.
    pub fn last_compute_s(&self) -> f64 {
        self.last_compute_us.load(Ordering::Relaxed) as f64 * 1e-6
    }
}

/// The planner: a thread that plans from the newest posted state whenever there is one it
/// has not served, and publishes each plan into the slot.
#[derive(Debug, Clone)]
pub struct Planner {
    /// The slot shared with the thread.
    pub slot: Arc<PlanSlot>,
}

/// Tracking weights of the TVLQR: Q (per state unit² per s), R (per (N·m)² per s) and the
/// terminal weight.
#[derive(Debug, Clone, Copy)]
pub struct TrackWeights {
    /// State weight.
    pub q: Matrix4<f64>,
    /// Torque weight.
    pub r: f64,
    /// Terminal weight (the balance LQR's Riccati solution).
    pub s_final: Matrix4<f64>,
}

/// Fills `out` with the plan `sol` from t0 and its tracking gains.
pub fn fill_plan<P: Plant + Copy>(
    plant: &P,
    c: &PlanConfig,
    w: &TrackWeights,
    t0: f64,
    sol: &super::Solution,
    out: &mut Plan,
) {
    let d = PlantDynamics(*plant);
    let n = sol.u.len().min(MAX_STEPS);
    let k = tvlqr(
        &d,
        c.dt_s,
        c.substeps,
        &sol.x[..=n],
        &sol.u[..n],
        &w.q,
        w.r,
        &w.s_final,
    );
    out.t0_s = t0;
    out.dt_s = c.dt_s;
    out.cost = sol.cost;
    out.lands = true;
    out.x.clear();
    out.x.extend_from_slice(&sol.x[..=n]);
    out.u.clear();
    out.u.extend_from_slice(&sol.u[..n]);
    out.k.clear();
    out.k.extend_from_slice(&k);
}

/// One plan from x0 at t0 (the shortest the search finds). Err if none lands.
pub fn make_plan<P: Plant + Copy>(
    plant: &P,
    c: &PlanConfig,
    w: &TrackWeights,
    t0: f64,
    x0: &Vector4<f64>,
    out: &mut Plan,
) -> Result<(), String> {
    let best = plan_shortest(plant, c, x0).best.ok_or_else(|| no_plan(c))?;
    fill_plan(plant, c, w, t0, &best, out);
    Ok(())
}

fn no_plan(c: &PlanConfig) -> String {
    format!(
        "no horizon up to {:.2} s lands in the target box",
        c.horizon_max_s
    )
}

impl Planner {
    /// Starts the planner thread. It stops when every [`Planner`] handle is dropped.
    /// `energy_law` is the torque (N·m) the energy swing-up applies at a state: the planner
    /// predicts its path over each request's lead.
    pub fn start<P, F>(
        plant: P,
        c: PlanConfig,
        w: TrackWeights,
        energy_law: F,
    ) -> Result<Planner, String>
    where
        P: Plant + Copy + Send + 'static,
        F: FnMut(&Vector4<f64>) -> f64 + Send + 'static,
    {
        let slot = Arc::new(PlanSlot::new());
        let shared = Arc::clone(&slot);
        std::thread::Builder::new()
            .name("planner".into())
            .spawn(move || {
                rig_bus::rt::with_normal_scheduling(|| run(&shared, &plant, &c, &w, energy_law));
            })
            .map_err(|e| format!("controller.swing_up.trajectory: planner thread: {e}"))?;
        Ok(Planner { slot })
    }
}

fn run<P: Plant + Copy, F: FnMut(&Vector4<f64>) -> f64>(
    slot: &Arc<PlanSlot>,
    plant: &P,
    c: &PlanConfig,
    w: &TrackWeights,
    mut energy_law: F,
) {
    let d = PlantDynamics(*plant);
    let mut served = 0u64;
    let mut buf = Plan::with_capacity(MAX_STEPS);
    let mut failed_msg = false;
    // The control loop holds the other handle; when it is gone, so is the need for plans.
    while Arc::strong_count(slot) > 1 {
        let req = slot.request.lock().map(|r| *r).unwrap_or_default();
        if req.id == served || slot.fresh.load(Ordering::Acquire) {
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        served = req.id;
        slot.searching_id.store(served, Ordering::Release);
        if req.why != Why::Start {
            let e = req.error;
            eprintln!(
                "rig-controller: trajectory planner: request {served} at t = {:.3} s: {:?} \
                 ({:.2} s into the plan, error [{:.3}, {:.3}, {:.3}, {:.3}])",
                req.t_s, req.why, req.into_plan_s, e[0], e[1], e[2], e[3]
            );
        }
        let start = Instant::now();
        // The energy law's path over the lead, on the model, torque held per step: the plan's
        // first part, tracked with the same gains (the plan arrives within it, and the
        // tracker then keeps the state near the path the optimised part starts from).
        let mut x = req.x;
        let n_lead = (req.lead_s / c.dt_s).round().max(0.0) as usize;
        let mut whole = super::Solution {
            x: Vec::with_capacity(MAX_STEPS + 1),
            u: Vec::with_capacity(MAX_STEPS),
            k: Vec::new(),
            cost: 0.0,
            iterations: 0,
        };
        for _ in 0..n_lead {
            let u = energy_law(&x);
            whole.x.push(x);
            whole.u.push(u);
            x = super::step(&d, &x, u, c.dt_s, c.substeps);
        }
        let t0 = req.t_s;
        // Each plan that lands goes out at once (a shorter one replaces it if the control
        // loop has not taken it yet): the first is ready long before the search ends.
        let mut landed = false;
        let search = plan_shortest_with(plant, c, &x, &mut |sol| {
            whole.x.truncate(n_lead);
            whole.u.truncate(n_lead);
            whole.x.extend_from_slice(&sol.x);
            whole.u.extend_from_slice(&sol.u);
            whole.cost = sol.cost;
            fill_plan(plant, c, w, t0, &whole, &mut buf);
            buf.lead_steps = n_lead;
            buf.request_id = served;
            buf.ready_ns = rig_bus::now_ns();
            eprintln!(
                "rig-controller: trajectory planner: request {served}: {:.2} s plan after {:.3} s \
                 (lead {:.2} s)",
                buf.horizon_s() - req.lead_s,
                start.elapsed().as_secs_f64(),
                req.lead_s
            );
            if let Ok(mut p) = slot.plan.lock() {
                std::mem::swap(&mut *p, &mut buf);
                slot.fresh.store(true, Ordering::Release);
            }
            if !landed {
                slot.last_compute_us
                    .store(start.elapsed().as_micros() as u64, Ordering::Relaxed);
            }
            landed = true;
            // A newer request (this plan came too late, or the swing-up restarted) makes the
            // rest of this search worthless.
            slot.request.lock().map_or(true, |r| r.id == served)
        });
        slot.searching_id.store(0, Ordering::Release);
        if search.best.is_some() {
            failed_msg = false;
        } else {
            // The control loop asks again at once, from its newest state.
            slot.failed_id.store(served, Ordering::Release);
        }
        if search.best.is_none() && !failed_msg {
            // Once per run of failures: the energy law carries on meanwhile.
            eprintln!(
                "rig-controller: trajectory planner: {} from x = [{:.4}, {:.4}, {:.4}, {:.4}]; \
                 the energy swing-up continues",
                no_plan(c),
                x[0],
                x[1],
                x[2],
                x[3]
            );
            failed_msg = true;
        }
    }
}
