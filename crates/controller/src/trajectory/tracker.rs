//! The control-path side of the trajectory swing-up: asks the planner thread for plans, swaps
//! a finished one in whole, tracks it with its time-varying LQR gains, and gives up (back to
//! the energy law, which then asks for a new plan) when the state leaves the tracking bound.
//! Nothing here allocates or waits ([`super::PlanSlot`]).

use super::planner::{Request, Why, MAX_STEPS};
use super::{state_error, Plan, Planner};
use nalgebra::Vector4;

/// What the tracker is doing (`Command::signals[5]` while swinging up: 1, 0, −1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// Tracking a plan.
    Tracking,
    /// Energy law, waiting for a plan.
    Waiting,
    /// Energy law after the tracking error left its bound (or the plan ended outside the
    /// capture region); a new plan has been asked for.
    FellBack,
}

/// One tracking step's output.
#[derive(Debug, Clone, Copy)]
pub struct Tracked {
    /// Torque u_k − K_k (x − x_k), N·m (not yet clamped).
    pub tau: f64,
    /// The plan's state now, [θ, φ, θ̇, φ̇] (rad, rad/s).
    pub x_plan: Vector4<f64>,
    /// The plan's torque now, N·m.
    pub u_plan: f64,
}

/// Bounds and lead of the tracker.
#[derive(Debug, Clone, Copy)]
pub struct TrackerConfig {
    /// |Δθ|, |Δφ| bound, rad.
    pub error_rad: f64,
    /// |Δθ̇|, |Δφ̇| bound, rad/s.
    pub rate_error_rad_s: f64,
    /// Initial lead of a plan over its request, s.
    pub lead_s: f64,
    /// The simulator runs in lock-step (`simulation.lock_step`): board time is paced to the
    /// wall clock while a plan is computed ([`Tracker::step`]).
    pub lock_step: bool,
}

/// The bounds on the active joint's errors (φ, φ̇) are this many times those on the bar's:
/// the motor corrects them directly, and the energy law's φ (a saturated atan of the bar's
/// momentum) is the least predictable part of the path over the lead.
const ACTIVE_ERROR_FACTOR: f64 = 2.0;
/// After this many fallbacks (tracking error, or a plan ending uncaptured) the energy law
/// finishes the swing-up alone until the next disarm or reset: a planner that keeps missing
/// (the plan's end chatters on the board's delay, the capture test refuses its rates) must not
/// keep the energy law from capturing (2 seeds x 20 starts ran 30 s without capture before).
const MAX_FALLBACKS: u32 = 2;
/// Longest lead the tracker asks for, s.
const LEAD_MAX_S: f64 = 4.0;
/// A request with no plan after this much board time past its start is asked again, s.
const REQUEST_TIMEOUT_S: f64 = 10.0;
/// Lock-step pacing: while a plan is computed, board time may run ahead of the wall clock
/// (both counted from the request) by at most this, s. A real board's clock never leads the
/// host's by this much, so on a rig the pacing never waits.
const PACE_SLACK_S: f64 = 0.02;
/// Longest the pacing holds one step, s (far below the lock-step deadlines of 2 s).
const PACE_MAX_WAIT_S: f64 = 0.1;
/// Rates below this are "at rest" (a plan from rest may start at any time), rad/s: above the
/// observer's rate noise with the board's sensors at rest.
const REST_RATE_RAD_S: f64 = 0.1;

/// Angles within this of hanging (both links down) count as the resting place, rad.
const HANGING_RAD: f64 = 0.05;
/// The last part of a tracked plan in which the capture test may take the state with the
/// torque level relaxed ([`Tracker::near_end`]), s.
pub const END_CAPTURE_S: f64 = 0.25;

/// The tracker (owned by the gymnast controller).
#[derive(Debug, Clone)]
pub struct Tracker {
    planner: Planner,
    cfg: TrackerConfig,
    plan: Plan,
    have_plan: bool,
    tracking: bool,
    /// Armed (the motor follows the commands): only then does tracking start.
    armed: bool,
    lead_s: f64,
    next_id: u64,
    /// Board time of the request still waiting for its plan.
    pending_since: Option<f64>,
    /// The last request: board time (s) and CLOCK_MONOTONIC (ns).
    req_t_s: f64,
    req_wall_ns: u64,
    /// Board time from which the plan in hand may be used (lock-step: the request's board
    /// time plus the planner's wall time), s.
    usable_t_s: f64,
    status: TrackStatus,
    fallbacks: u32,
    /// Fallbacks since the last disarm or reset ([`MAX_FALLBACKS`]).
    run_fallbacks: u32,
    plans_taken: u32,
}

impl Tracker {
    /// A tracker over a started planner.
    pub fn new(planner: Planner, cfg: TrackerConfig) -> Tracker {
        Tracker {
            planner,
            cfg,
            plan: Plan::with_capacity(MAX_STEPS),
            have_plan: false,
            tracking: false,
            armed: false,
            lead_s: cfg.lead_s,
            next_id: 1,
            pending_since: None,
            req_t_s: 0.0,
            req_wall_ns: 0,
            usable_t_s: f64::NEG_INFINITY,
            status: TrackStatus::Waiting,
            fallbacks: 0,
            run_fallbacks: 0,
            plans_taken: 0,
        }
    }

    /// Stop tracking (capture, disarm, reset); a plan from rest that was not tracked is kept,
    /// others are dropped.
    pub fn stop(&mut self) {
        // A plan that was tracked is spent, and one from a moving state is stale by the next
        // swing-up. Kept, either read as "late" when the balance let go of the handstand, and
        // the lead grew to 1.5 x the seconds since its request: 4 s, its maximum.
        let rest_plan = self.plan.x.first().is_some_and(Self::hanging_at_rest);
        if self.tracking || !rest_plan {
            self.have_plan = false;
            self.lead_s = self.cfg.lead_s;
        }
        self.tracking = false;
        self.status = TrackStatus::Waiting;
    }

    /// Whether the motor follows the commands.
    pub fn set_armed(&mut self, armed: bool) {
        if !armed {
            self.stop();
            self.run_fallbacks = 0;
        }
        self.armed = armed;
    }

    /// Current status.
    pub fn status(&self) -> TrackStatus {
        self.status
    }

    /// Times tracking gave up since start.
    pub fn fallbacks(&self) -> u32 {
        self.fallbacks
    }

    /// Plans taken from the planner since start.
    pub fn plans_taken(&self) -> u32 {
        self.plans_taken
    }

    /// The plan in hand (empty if none).
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Wall time the planner's last plan took, s.
    pub fn last_compute_s(&self) -> f64 {
        self.planner.slot.last_compute_s()
    }

    fn within(&self, e: &Vector4<f64>, scale: f64) -> bool {
        let (a, r) = (
            self.cfg.error_rad * scale,
            self.cfg.rate_error_rad_s * scale,
        );
        let f = ACTIVE_ERROR_FACTOR;
        e[0].abs() <= a && e[1].abs() <= f * a && e[2].abs() <= r && e[3].abs() <= f * r
    }

    fn at_rest(x: &Vector4<f64>) -> bool {
        x[2].abs() < REST_RATE_RAD_S && x[3].abs() < REST_RATE_RAD_S
    }

    /// At rest where it stays at rest: hanging, both links down (a gymnast let go at rest
    /// from an angle is still for an instant only).
    fn hanging_at_rest(x: &Vector4<f64>) -> bool {
        Self::at_rest(x) && x[0].abs() < HANGING_RAD && x[1].abs() < HANGING_RAD
    }

    /// Whether a tracked plan is in its last [`END_CAPTURE_S`] or past its end (the state
    /// the plan brought near the handstand, where its terminal weight is the balance LQR's).
    pub fn near_end(&self, t: f64) -> bool {
        self.tracking
            && self.plan.steps() > 0
            && t >= self.plan.t0_s + self.plan.horizon_s() - END_CAPTURE_S
    }

    fn request(&mut self, t: f64, x: &Vector4<f64>, why: Why) {
        // Disarmed, the motor does not follow the commands, so the energy law's path the
        // planner predicts over the lead is wrong from its first step (the first 0.2 s of a
        // moving start, before the operator's arm, were always lost to it): a moving gymnast
        // is planned for once armed; a plan from rest waits there until the arm.
        if !self.armed && !Self::hanging_at_rest(x) {
            self.pending_since = None;
            return;
        }
        let (error, into_plan_s) = if self.plan.steps() > 0 {
            let k = self.index(t).clamp(0, self.plan.steps() as i64) as usize;
            (state_error(x, &self.plan.x[k]), t - self.plan.t0_s)
        } else {
            (Vector4::zeros(), 0.0)
        };
        let posted = self.planner.slot.post(Request {
            t_s: t,
            x: *x,
            id: self.next_id,
            lead_s: self.lead_s,
            why,
            error,
            into_plan_s,
        });
        if !posted {
            // Posted again next step (nothing pending).
            self.pending_since = None;
            return;
        }
        self.next_id += 1;
        self.pending_since = Some(t);
        self.req_t_s = t;
        self.req_wall_ns = rig_bus::now_ns();
    }

    /// Lock-step only: while the planner works on the last request (no plan yet, or a
    /// shorter one still searched for), hold this step until the wall clock since the request
    /// has caught up with board time since it (within [`PACE_SLACK_S`], at most
    /// [`PACE_MAX_WAIT_S`] per step), so that each plan reaches the board when it would on a
    /// rig running in real time: the stack, which in lock-step runs many times faster than
    /// real time, is slowed to real time while it waits for the planner. No allocation;
    /// never called on the real-time path (`lock_step` false).
    fn pace(&self, t: f64) {
        let slot = &self.planner.slot;
        let last = self.next_id - 1;
        if self.pending_since.is_none() && slot.searching_id() != last {
            return;
        }
        let t_req = self.req_t_s;
        let start = rig_bus::now_ns();
        loop {
            if slot.fresh() || (last > 0 && slot.failed_id() == last) {
                return;
            }
            if self.pending_since.is_none() && slot.searching_id() != last {
                return;
            }
            let now = rig_bus::now_ns();
            let wall_s = now.saturating_sub(self.req_wall_ns) as f64 * 1e-9;
            let ahead_s = (t - t_req) - wall_s - PACE_SLACK_S;
            if ahead_s <= 0.0 || now.saturating_sub(start) as f64 * 1e-9 > PACE_MAX_WAIT_S {
                return;
            }
            std::thread::sleep(std::time::Duration::from_secs_f64(ahead_s.min(0.001)));
        }
    }

    fn fall_back(&mut self, t: f64, x: &Vector4<f64>, why: Why) {
        self.tracking = false;
        self.have_plan = false;
        self.fallbacks += 1;
        self.run_fallbacks += 1;
        self.status = TrackStatus::FellBack;
        if self.run_fallbacks < MAX_FALLBACKS {
            self.request(t, x, why);
        } else {
            self.pending_since = None;
        }
    }

    /// Index of the plan step at board time t.
    fn index(&self, t: f64) -> i64 {
        ((t - self.plan.t0_s) / self.plan.dt_s).round() as i64
    }

    /// One step at board time t (s) on the state x = [θ, φ, θ̇, φ̇]: the tracking torque, or
    /// None for the energy law.
    pub fn step(&mut self, t: f64, x: &Vector4<f64>) -> Option<Tracked> {
        if self.run_fallbacks >= MAX_FALLBACKS {
            return None;
        }
        if !self.tracking {
            if self.cfg.lock_step {
                self.pace(t);
            }
            if self.planner.slot.take(&mut self.plan) {
                if self.plan.request_id == self.next_id - 1 {
                    self.have_plan = self.plan.steps() > 0;
                    self.pending_since = None;
                    self.plans_taken += 1;
                    // Lock-step: usable from the board time at which a rig running in real
                    // time would have it (the planner's wall time after the request; the
                    // pacing keeps board time from running ahead of it, so this only waits
                    // when the stack lagged behind real time).
                    self.usable_t_s = if self.cfg.lock_step {
                        let wall_s = self.plan.ready_ns.saturating_sub(self.req_wall_ns) as f64;
                        self.req_t_s + wall_s * 1e-9 - PACE_SLACK_S
                    } else {
                        f64::NEG_INFINITY
                    };
                } else {
                    // A plan of an earlier request (its search had not yet seen the newer
                    // one): the newer request's plan follows.
                    self.have_plan = false;
                }
            }
            if self.have_plan && t >= self.usable_t_s {
                // A plan from rest holds for as long as the gymnast stays at rest there: it
                // starts now (armed) or waits (disarmed).
                let x0 = self.plan.x[0];
                let rest_plan = Self::at_rest(x)
                    && Self::at_rest(&x0)
                    && self.within(&state_error(x, &x0), 0.2);
                if rest_plan {
                    // The lead (at rest) is skipped: the optimised part starts now.
                    self.plan.t0_s = t - self.plan.lead_steps as f64 * self.plan.dt_s;
                }
                let k = self.index(t);
                if k >= 0 && (!rest_plan || self.armed) {
                    let ok = (k as usize) < self.plan.steps()
                        && self.within(&state_error(x, &self.plan.x[k as usize]), 1.0);
                    if ok && self.armed {
                        self.tracking = true;
                        self.status = TrackStatus::Tracking;
                    } else {
                        // Too late (the energy law went on past the plan's start) or too far
                        // from the prediction: ask again, with more lead if it was late.
                        // (Not while disarmed: a plan dropped then was not late, and
                        // doubling there ran the lead up to 16 s, over which the predicted
                        // energy law pumped the resting gymnast over the top.)
                        let late = k > self.plan.lead_steps as i64 + 1 && self.armed;
                        if late {
                            // At least 1.5 × the time this plan took to come.
                            let took = t - self.req_t_s;
                            self.lead_s = (1.25 * self.lead_s).max(1.5 * took).min(LEAD_MAX_S);
                        }
                        self.request(t, x, if late { Why::Late } else { Why::Far });
                        self.have_plan = false;
                    }
                }
            }
            // No answer for long, or the planner found no plan from that state: ask again
            // from this one (the chaotic problem may well land from a slightly different
            // state).
            let failed = self.next_id > 1 && self.planner.slot.failed_id() == self.next_id - 1;
            let stale = failed
                || self
                    .pending_since
                    .is_some_and(|t0| t - t0 > self.lead_s + REQUEST_TIMEOUT_S);
            if !self.have_plan && (self.pending_since.is_none() || stale) {
                self.request(t, x, if stale { Why::Failed } else { Why::Start });
            }
            if !self.tracking {
                return None;
            }
        }
        let k = self.index(t).max(0) as usize;
        if k >= self.plan.steps() {
            // The plan is over and the capture test (run before this) did not take it.
            // (Holding the handstand with the last TVLQR gain instead was tried: with the
            // stream's delay that gain chatters, the observer's rates grow to 5-13 rad/s at
            // angle errors of 0.02 rad, and the hold fell back anyway.)
            self.fall_back(t, x, Why::Ended);
            return None;
        }
        let e = state_error(x, &self.plan.x[k]);
        if !self.within(&e, 1.0) {
            self.fall_back(t, x, Why::Error);
            return None;
        }
        let u = self.plan.u[k];
        Some(Tracked {
            tau: u - (self.plan.k[k] * e)[(0, 0)],
            x_plan: self.plan.x[k],
            u_plan: u,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{PlanConfig, TrackWeights};
    use nalgebra::Matrix4;
    use rig_model::{Gymnast, GymnastParams};

    /// A tracker over a real planner thread (it plans whatever is asked; these tests only
    /// look at what the tracker asks for and keeps).
    fn tracker() -> Tracker {
        // One iteration: what the planner finds does not matter here.
        let c = PlanConfig {
            max_iterations: 1,
            ..crate::trajectory::tests::config()
        };
        let w = TrackWeights {
            q: Matrix4::identity(),
            r: 1.0,
            s_final: Matrix4::identity(),
        };
        let plant = Gymnast::new(GymnastParams::default());
        let planner = Planner::start(plant, c, w, |_: &Vector4<f64>| 0.0).unwrap();
        Tracker::new(
            planner,
            TrackerConfig {
                error_rad: 0.3,
                rate_error_rad_s: 3.0,
                lead_s: 0.5,
                lock_step: false,
            },
        )
    }

    #[test]
    fn a_moving_gymnast_is_planned_for_only_once_armed() {
        let mut tr = tracker();
        // Disarmed the motor does nothing, so the energy law's predicted lead would be wrong.
        let moving = Vector4::new(0.0, 0.0, 0.6, 0.0);
        assert!(tr.step(0.0, &moving).is_none());
        assert_eq!(
            tr.next_id, 1,
            "a request was posted while disarmed and moving"
        );
        // Let go at rest from an angle: still for an instant only.
        let tilted = Vector4::new(0.2, 0.0, 0.0, 0.0);
        tr.step(0.004, &tilted);
        assert_eq!(
            tr.next_id, 1,
            "a request was posted for a tilted gymnast while disarmed"
        );
        tr.set_armed(true);
        tr.step(0.008, &moving);
        assert_eq!(tr.next_id, 2, "no request once armed");
    }

    #[test]
    fn hanging_at_rest_is_planned_for_before_the_arm() {
        let mut tr = tracker();
        tr.step(0.0, &Vector4::zeros());
        assert_eq!(tr.next_id, 2);
    }

    #[test]
    fn a_tracked_plan_is_dropped_when_tracking_stops() {
        let mut tr = tracker();
        tr.plan.x = vec![Vector4::zeros(); 3];
        tr.plan.u = vec![0.0; 2];
        tr.have_plan = true;
        tr.lead_s = 4.0;
        // Not tracked, from hanging rest: kept (it starts at the arm).
        tr.stop();
        assert!(tr.have_plan);
        // Tracked (to a capture): spent. Kept, the next swing-up read it as late and raised
        // the lead to its maximum.
        tr.tracking = true;
        tr.stop();
        assert!(!tr.have_plan);
        assert_eq!(tr.lead_s, 0.5);
        // From a moving state: stale.
        tr.plan.x[0] = Vector4::new(0.0, 0.0, 1.0, 0.0);
        tr.have_plan = true;
        tr.stop();
        assert!(!tr.have_plan);
    }
}
