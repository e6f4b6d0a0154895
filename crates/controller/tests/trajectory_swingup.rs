//! The trajectory swing-up in process: the controller (`method = "trajectory"`, its planner
//! thread) on the rig file's model, integrated with RK4 at 0.1 ms, ideal sensors, the torque
//! duty-quantised and delayed by the observer's actuation delay. From hanging rest the plan is
//! tracked to the capture region and balanced; the per-cycle path does not allocate.

#[path = "common/state.rs"]
mod state;

use rig_bus::msg::ControllerMode;
use rig_controller::{Controller, Law};
use rig_model::config::{ControllerConfig, SwingUpMethod};
use rig_model::{AnyPlant, Plant, RigFile};
use state::state_at;

#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn trajectory_rig() -> RigFile {
    let mut rig = RigFile::default_gymnast();
    if let ControllerConfig::Gymnast(c) = &mut rig.controller {
        c.swing_up.method = SwingUpMethod::Trajectory;
    }
    rig
}

/// Runs from x0 for `seconds`; returns (time of the first balance frame, allocations counted in
/// the controller calls, fallbacks).
fn run(x0: [f64; 4], seconds: f64) -> (Option<f64>, u64, u32) {
    let rig = trajectory_rig();
    let plant = AnyPlant::from_rig(&rig);
    let mut ctl = Controller::from_rig(&rig).unwrap();
    let motor = rig.motor;
    let dt = rig.link.period_s();
    let sub = 40;
    let h = dt / sub as f64;
    let (mut q, mut qd) = (
        nalgebra::Vector2::new(x0[0], x0[1]),
        nalgebra::Vector2::new(x0[2], x0[3]),
    );
    let mut tau_applied = 0.0;
    let mut balanced = None;
    let mut allocs = 0;
    rig_bus::alloc::count_this_thread();
    let count = || rig_bus::alloc::allocations().expect("the counting allocator is installed");
    let frames = (seconds / dt) as u64;
    for seq in 1..=frames {
        let t = seq as f64 * dt;
        let s = state_at(seq, t, [q[0], q[1]], [qd[0], qd[1]]);
        let before = count();
        ctl.applied(tau_applied, true);
        let cmd = ctl.step(&s);
        allocs += count() - before;
        if balanced.is_none() && cmd.mode == ControllerMode::Balance as u8 {
            balanced = Some(t);
        }
        // While the plan from rest is computed nothing moves (the energy law does nothing at
        // rest): give the planner thread wall time instead of simulating idle frames.
        if let Law::Gymnast(g) = &ctl.law {
            let waiting = g.tracker().is_some_and(|tr| tr.plans_taken() == 0);
            if waiting && qd.norm() < 1e-9 {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        }
        let tau_new = motor.command_to_torque(motor.torque_to_command(cmd.tau_request));
        // The new torque takes effect after the actuation delay within the frame.
        let delay = (0.0029 / h).round() as usize;
        for i in 0..sub {
            let u = if i < delay { tau_applied } else { tau_new };
            let f = |q: &nalgebra::Vector2<f64>, qd: &nalgebra::Vector2<f64>| {
                (*qd, plant.dynamics(q, qd, u, 0.0))
            };
            let (k1q, k1v) = f(&q, &qd);
            let (k2q, k2v) = f(&(q + k1q * (h / 2.0)), &(qd + k1v * (h / 2.0)));
            let (k3q, k3v) = f(&(q + k2q * (h / 2.0)), &(qd + k2v * (h / 2.0)));
            let (k4q, k4v) = f(&(q + k3q * h), &(qd + k3v * h));
            q += (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (h / 6.0);
            qd += (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (h / 6.0);
        }
        tau_applied = tau_new;
    }
    let fallbacks = match &ctl.law {
        Law::Gymnast(g) => g.tracker().map_or(0, |t| t.fallbacks()),
        _ => 0,
    };
    let start = match &ctl.law {
        Law::Gymnast(g) => g.tracker().map_or(f64::NAN, |t| t.plan().t0_s),
        _ => f64::NAN,
    };
    eprintln!(
        "from {x0:?}: balance at {balanced:?} (plan started {start:.3} s), {fallbacks} fallbacks, final theta {:.3} phi {:.3}",
        q[0], q[1]
    );
    let _ = start;
    (balanced.map(|t| t - start.max(0.0)), allocs, fallbacks)
}

#[test]
fn from_hanging_rest_the_plan_is_tracked_to_balance() {
    let (t, allocs, fallbacks) = run([0.0, 0.0, 0.0, 0.0], 5.0);
    let t = t.expect("balanced");
    assert!(t < 2.6, "balanced {t:.2} s after the plan started");
    assert_eq!(fallbacks, 0);
    assert_eq!(allocs, 0, "{allocs} allocations on the control path");
}
