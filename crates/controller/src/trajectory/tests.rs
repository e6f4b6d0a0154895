//! The planner where the answer is known (the linearised plant: LQ problems, DARE gains) and
//! on the full model (the RK4-integrated open-loop plan lands near the handstand).

use super::*;
use rig_model::{Gymnast, GymnastParams, RigFile};

/// The planner as the shipped rig file sets it up, with a coarse horizon search (debug-build
/// test time). Also the tracker's tests'.
pub(super) fn config() -> PlanConfig {
    let rig = RigFile::default_gymnast();
    PlanConfig {
        dt_s: 0.004,
        substeps: 1,
        tau_max_nm: rig.safety.torque_limit_nm,
        back_emf_nm_s: rig.motor.stall_torque_nm / rig.motor.no_load_speed_rad_s,
        phi_limit_rad: 2.5,
        phi_weight: 2000.0,
        r: 1e-3,
        target_box: [0.05, 0.05, 0.5],
        horizon_max_s: 3.0,
        horizon_min_s: 0.8,
        horizon_step_s: 0.2,
        max_iterations: 30,
        box_scale: 1.0,
        energy_weight: 0.0,
        accept_scale: 1.0,
    }
}

fn linear_upright() -> (LinearDynamics, Matrix4<f64>, Vector4<f64>) {
    let g = Gymnast::new(GymnastParams::default());
    let (a, b) = g.linearize();
    let d = LinearDynamics {
        a,
        b,
        x0: Vector4::new(PI, 0.0, 0.0, 0.0),
    };
    (d, a, b)
}

/// Along the upright equilibrium at a long horizon the time-varying gain at the start is the
/// stationary one: the DARE's of the zero-order-hold discretisation with Q dt, R dt.
#[test]
fn tvlqr_gains_match_the_dare_at_a_long_horizon() {
    let (d, a, b) = linear_upright();
    let dt = 0.004;
    let n = 1000;
    let xs = vec![d.x0; n + 1];
    let us = vec![0.0; n];
    let q = Matrix4::from_diagonal(&Vector4::new(100.0, 10.0, 0.1, 0.1));
    let r = 1.0;
    let ks = tvlqr(&d, dt, 1, &xs, &us, &q, r, &Matrix4::zeros());
    let (ad, bd) = rig_model::linalg::discretise(&a, &b, dt);
    let dm = |m: &[f64], r, c| nalgebra::DMatrix::from_column_slice(r, c, m);
    let p = rig_model::linalg::dare(
        &dm(ad.as_slice(), 4, 4),
        &dm(bd.as_slice(), 4, 1),
        &dm((q * dt).as_slice(), 4, 4),
        &dm(&[r * dt], 1, 1),
    )
    .expect("DARE converges");
    let p = Matrix4::from_iterator(p.iter().copied());
    let k_dare: RowVector4<f64> =
        (bd.transpose() * p * ad) / (r * dt + (bd.transpose() * p * bd)[(0, 0)]);
    let rel = (ks[0] - k_dare).norm() / k_dare.norm();
    assert!(rel < 1e-3, "TVLQR {} vs DARE {k_dare}: {rel:e}", ks[0]);
    // And the continuous LQR gain, to first order in dt.
    let pc = rig_model::linalg::care_hamiltonian(&a, &b, &q, r).unwrap();
    let k_c: RowVector4<f64> = b.transpose() * pc / r;
    assert!(
        (ks[0] - k_c).norm() / k_c.norm() < 0.2,
        "{} vs {k_c}",
        ks[0]
    );
    // Near the end the gain falls away to zero (no terminal weight).
    assert!(ks[n - 1].norm() < 0.2 * k_dare.norm());
}

/// On a linear plant with a quadratic cost and no active bounds one iLQR step is the exact
/// optimum: the second iteration finds nothing to improve, and the torque sequence is the
/// one the planner's own feedback gain gives in closed loop.
#[test]
fn ilqr_solves_an_lq_problem_in_one_step() {
    let (d, _, _) = linear_upright();
    let c = PlanConfig {
        tau_max_nm: 1e6,
        back_emf_nm_s: 0.0,
        phi_limit_rad: 10.0,
        r: 1.0,
        ..config()
    };
    let x0 = Vector4::new(PI + 0.001, 0.0, 0.0, 0.0);
    let s = ilqr(&d, &c, &x0, &[0.0; 100]);
    assert!(s.iterations <= 2, "{} iterations", s.iterations);
    let e = goal_error(s.x.last().unwrap());
    // Open loop the state grows ~16-fold over 0.4 s; optimised it ends near the handstand.
    assert!(e.norm() < 0.01, "{e}");
    // One more solve from the optimum changes nothing.
    let again = ilqr(&d, &c, &x0, &s.u);
    let du =
        s.u.iter()
            .zip(&again.u)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
    assert!(
        du < 1e-6 && (again.cost - s.cost).abs() < 1e-9 * s.cost,
        "{du}"
    );
}

/// RK4 at 0.1 ms of the plan's torques, held over each 4 ms step, from x0.
fn integrate_open_loop(g: &Gymnast, x0: &Vector4<f64>, u: &[f64], dt: f64) -> (Vector4<f64>, f64) {
    let d = PlantDynamics(*g);
    let mut x = *x0;
    let mut max_phi: f64 = 0.0;
    for &uk in u {
        x = step(&d, &x, uk, dt, 40);
        max_phi = max_phi.max(x[1].abs());
    }
    (x, max_phi)
}

/// The full model from hanging rest: the plan lands in the capture box, and the torque
/// sequence alone, integrated with RK4 at 0.1 ms, ends near it too, within |τ| ≤ 3.823 N·m,
/// the speed–torque line and the φ range.
#[test]
fn plan_from_hanging_rest_lands_open_loop() {
    let g = Gymnast::new(GymnastParams::default());
    let c = config();
    let x0 = Vector4::zeros();
    let t = std::time::Instant::now();
    let s = plan_shortest(&g, &c, &x0);
    let elapsed = t.elapsed();
    let best = s.best.expect("a plan lands");
    let horizon = best.u.len() as f64 * c.dt_s;
    eprintln!(
        "horizon {horizon:.3} s (seed {:.3} s) in {elapsed:?}: {:?}",
        s.seed_s, s.tried
    );
    assert!(horizon < 2.6, "{horizon} s");
    assert!(c.in_box(best.x.last().unwrap()));
    let (xe, max_phi) = integrate_open_loop(&g, &x0, &best.u, c.dt_s);
    let e = goal_error(&xe);
    assert!(
        e[0].abs() < 0.1 && e[1].abs() < 0.1 && e[2].abs() < 1.0 && e[3].abs() < 1.0,
        "open loop ends {e}"
    );
    assert!(max_phi < c.phi_limit_rad + 0.05, "|phi| {max_phi}");
    for (x, u) in best.x.iter().zip(&best.u) {
        assert!(u.abs() <= c.tau_max_nm + 1e-9);
        assert!(
            (u + c.back_emf_nm_s * x[3]).abs() <= c.tau_max_nm + 1e-9,
            "{u} at {x}"
        );
    }
}

/// A moving start of the swing-up sweep plans as well.
#[test]
fn plan_from_a_push_lands() {
    let g = Gymnast::new(GymnastParams::default());
    let c = config();
    let x0 = Vector4::new(0.0, 0.0, 0.3, 0.0);
    let s = plan_shortest(&g, &c, &x0);
    let best = s.best.expect("a plan lands");
    let (xe, _) = integrate_open_loop(&g, &x0, &best.u, c.dt_s);
    assert!(goal_error(&xe).norm() < 1.0, "{}", goal_error(&xe));
}

/// The motor's speed–torque line: at φ̇ = +20 rad/s the motor can no longer push φ faster.
#[test]
fn speed_torque_line() {
    let c = config();
    let (lo, hi) = c.bounds(&Vector4::new(0.0, 0.0, 0.0, 20.0));
    assert!(
        (lo + c.tau_max_nm).abs() < 1e-12 && hi.abs() < 1e-9,
        "{lo} {hi}"
    );
    let (lo, hi) = c.bounds(&Vector4::zeros());
    assert_eq!((lo, hi), (-c.tau_max_nm, c.tau_max_nm));
}

/// Minimum-time search with the release build (`cargo test --release -p rig-controller
/// --lib min_time -- --ignored --nocapture`): the shortest horizon and the time it takes.
#[test]
#[ignore]
fn min_time_from_hanging_rest() {
    let g = Gymnast::new(GymnastParams::default());
    let c = PlanConfig {
        horizon_step_s: 0.02,
        max_iterations: 200,
        substeps: 2,
        ..config()
    };
    let t = std::time::Instant::now();
    let s = plan_shortest(&g, &c, &Vector4::zeros());
    let best = s.best.expect("a plan lands");
    let (xe, max_phi) = integrate_open_loop(&g, &Vector4::zeros(), &best.u, c.dt_s);
    println!(
        "minimum time {:.3} s in {:?} (seed {:.3} s); RK4 0.1 ms open loop ends {:.3?}, max |phi| {max_phi:.3} rad",
        best.u.len() as f64 * c.dt_s,
        t.elapsed(),
        s.seed_s,
        goal_error(&xe).as_slice()
    );
}

/// Hanging "rest" as the board's sensors and the observer report it: small offsets and
/// rates. The search must land from each (it failed from some before every seed was tried).
#[test]
#[ignore]
fn plans_from_noisy_rest() {
    let g = Gymnast::new(GymnastParams::default());
    let c = PlanConfig {
        tau_max_nm: 0.9 * 3.823,
        accept_scale: 4.0,
        ..config()
    };
    let mut failed = vec![];
    for i in 0..12 {
        let f = i as f64;
        let x0 = Vector4::new(
            0.0015 * (f * 1.3).sin(),
            0.007 * (f * 0.7).cos(),
            0.01 * (f * 2.1).sin(),
            0.01 * (f * 1.7).cos(),
        );
        let t = std::time::Instant::now();
        let mut first = None;
        let s = plan_shortest_with(&g, &c, &x0, &mut |_| {
            first.get_or_insert(t.elapsed());
            true
        });
        println!(
            "{x0:?}: first {first:?}, all {:?}, {:?}",
            t.elapsed(),
            s.tried
        );
        if s.best.is_none() {
            failed.push(x0);
        }
    }
    assert!(failed.is_empty(), "{failed:?}");
}

/// The rig file's trajectory keys are checked like the others: the error names the key.
#[test]
fn trajectory_keys_are_checked() {
    let text =
        rig_model::config::GYMNAST_TOML.replace("phi_limit_rad = 2.5", "phi_limit_rad = 0.0");
    let err = RigFile::from_str(&text)
        .expect_err("phi_limit_rad = 0 is refused")
        .to_string();
    assert!(
        err.contains("controller.swing_up.trajectory.phi_limit_rad: must be > 0"),
        "{err}"
    );
    let text =
        rig_model::config::GYMNAST_TOML.replace("method = \"energy\"", "method = \"trajectory\"");
    let rig = RigFile::from_str(&text).expect("trajectory is a method");
    assert_eq!(
        rig.gymnast_controller().unwrap().swing_up.method,
        rig_model::config::SwingUpMethod::Trajectory
    );
}
