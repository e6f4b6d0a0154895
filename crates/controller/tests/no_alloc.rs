//! The gymnast controller's per-cycle path does not allocate: swing-up, the capture, and the
//! balance with its dither and the observer's edge-interval update of φ (both on in the
//! shipped rig file), through the process's own entry points (`Controller::applied`, `step`).
//! The stack's counting global allocator counts this test thread's allocations only.

#[path = "common/state.rs"]
mod state;

use rig_bus::msg::State;
use rig_controller::Controller;
use rig_model::RigFile;
use state::state_at;

#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

/// Frame `seq`'s state (4 ms frames) at rest at θ, φ.
fn state(seq: u64, theta: f64, phi: f64) -> State {
    state_at(seq, seq as f64 * 0.004, [theta, phi], [0.0, 0.0])
}

#[test]
fn gymnast_steps_do_not_allocate() {
    let rig = RigFile::default_gymnast();
    let c = rig.gymnast_controller().unwrap();
    assert!(c.observer.balance_phi_interval && c.balance.dither_nm > 0.0);
    let mut ctl = Controller::from_rig(&rig).unwrap();
    let e = std::f64::consts::TAU / 896.0;
    // Warm up once (first-call paths), then count.
    ctl.applied(0.0, true);
    let _ = ctl.step(&state(1, 0.3, 0.0));
    rig_bus::alloc::count_this_thread();
    let count = || rig_bus::alloc::allocations().expect("the counting allocator is installed");
    let before = count();
    let mut seq = 1;
    let mut balancing = 0u32;
    // Swing-up from hanging, then the handstand (captured at once), balancing with φ moving
    // across edges, then released by a fall and back.
    for (theta0, n) in [(0.3, 100), (std::f64::consts::PI, 500), (2.0, 20)] {
        for k in 0..n {
            seq += 1;
            let phi = ((k as f64 * 0.05).sin() * 3.0).floor() * e;
            let cmd = ctl.step(&state(seq, theta0 + 0.001 * (k % 3) as f64, phi));
            ctl.applied(cmd.tau_request, true);
            balancing += u32::from(cmd.mode == rig_bus::msg::ControllerMode::Balance as u8);
        }
    }
    let n = count() - before;
    assert_eq!(n, 0, "{n} allocations in {seq} controller steps");
    assert!(balancing > 400, "only {balancing} balance steps");
}
