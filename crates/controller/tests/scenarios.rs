//! Closed-loop scenarios in pure simulation (no processes): RK4 plant at 1e-4 s, the estimator
//! and controller at the stream period with a zero-order hold on torque, the board's quantised
//! sensors and integer duty. Run with `--nocapture` to see the scores.

use nalgebra::Vector2;
use rig_controller::closed_loop::{run, Options};
use rig_model::config::{BalanceMethod, ControllerConfig, EstimatorKind, ObserverKind, RigFile};
use rig_model::sim::State;
use std::f64::consts::PI;

fn balance_start() -> State {
    State::new(
        Vector2::new(183.6f64.to_radians(), (-9.0f64).to_radians()),
        Vector2::zeros(),
    )
}

fn with_method(m: BalanceMethod) -> RigFile {
    let mut rig = RigFile::default_gymnast();
    if let ControllerConfig::Gymnast(c) = &mut rig.controller {
        c.balance.method = m;
    }
    rig
}

#[test]
fn gymnast_balance_from_the_capture_box() {
    for m in [BalanceMethod::Lqr, BalanceMethod::Poles] {
        let rig = with_method(m);
        // Ideal sensors: the exact state, so no observer.
        let mut ideal = rig.clone();
        if let ControllerConfig::Gymnast(c) = &mut ideal.controller {
            c.observer.kind = ObserverKind::None;
        }
        let tr = run(&ideal, &Options::ideal(balance_start(), 3.0)).unwrap();
        let (os, ts) = tr.step_figures(|s| s.truth.q[0] - PI, 0.02);
        println!(
            "{m:?} ideal sensors: overshoot {:.1} %, 2 % settling {ts:.2} s, max |tau| {:.2} N*m",
            os * 100.0,
            tr.max_abs_tau()
        );
        let tb = run(&rig, &Options::board(&rig, balance_start(), 10.0)).unwrap();
        let dev = tb
            .samples
            .iter()
            .filter(|s| s.t > 1.5)
            .map(|s| (s.truth.q[0] - PI).abs())
            .fold(0.0, f64::max);
        let devp = tb
            .samples
            .iter()
            .filter(|s| s.t > 1.5)
            .map(|s| s.truth.q[1].abs())
            .fold(0.0, f64::max);
        println!(
            "{m:?} board sensors: after 1.5 s |theta - pi| <= {:.2} deg, |phi| <= {:.2} deg, max |tau| {:.2} N*m",
            dev.to_degrees(),
            devp.to_degrees(),
            tb.max_abs_tau_after(1.5)
        );
        assert!(dev < 3f64.to_radians(), "{m:?}");
        assert!(tb.max_abs_tau() < rig.safety.torque_limit_nm - 0.5, "{m:?}");
        match m {
            BalanceMethod::Lqr => assert!(os <= 0.10 && ts <= 1.0, "LQR {os} {ts}"),
            // The report's poles overshoot more than 10 % on this model (CONTROL.md).
            BalanceMethod::Poles => assert!(os > 0.10 && ts <= 1.0, "poles {os} {ts}"),
        }
    }
}

#[test]
fn iwip_recovers_and_holds_against_pushes() {
    let rig = RigFile::default_iwip();
    let x0 = State::new(Vector2::new(0.16, 0.0), Vector2::zeros());
    let mut opts = Options::board(&rig, x0, 30.0);
    opts.pushes = rig.simulation.pushes.clone();
    let tr = run(&rig, &opts).unwrap();
    let t_in = tr
        .samples
        .iter()
        .rposition(|s| s.t < 5.5 && s.truth.q[0].abs() >= 0.01)
        .map(|i| tr.samples[i].t + tr.period_s)
        .unwrap_or(0.0);
    println!("IWIP from 0.16 rad: |q1| < 0.01 rad from t = {t_in:.2} s");
    assert!(t_in < 3.0);
    for p in &rig.simulation.pushes {
        let win: Vec<_> = tr
            .samples
            .iter()
            .filter(|s| s.t >= p.t_s && s.t < p.t_s + 5.0)
            .collect();
        let peak = win.iter().map(|s| s.truth.q[0].abs()).fold(0.0, f64::max);
        let back = win
            .iter()
            .rposition(|s| s.truth.q[0].abs() >= 0.01)
            .map(|i| win[i].t - p.t_s)
            .unwrap_or(0.0);
        println!(
            "  push {:+.2} N*m at {:.0} s: peak |q1| {peak:.3} rad, back inside 0.01 rad after {back:.2} s",
            p.torque_nm, p.t_s
        );
        assert!(peak < 0.15);
        assert!(back < 4.0);
    }
    assert!(tr.max_abs_tau() <= rig.safety.torque_limit_nm);
}

#[test]
fn iwip_levant_chatters_much_less_than_numerical_differentiation() {
    let x0 = State::new(Vector2::new(0.16, 0.0), Vector2::zeros());
    let mut tv = Vec::new();
    for kind in [EstimatorKind::Levant, EstimatorKind::Backward3] {
        let mut rig = RigFile::default_iwip();
        rig.estimator.passive_kind = Some(kind);
        rig.estimator.backward3.cutoff_hz = 0.0;
        let mut opts = Options::board(&rig, x0, 20.0);
        opts.extra_passive_noise_rad = 0.002;
        let tr = run(&rig, &opts).unwrap();
        let v = tr.torque_tv_per_s(3.0);
        println!("IWIP, q1 noise 2 mrad: {kind:?} torque total variation {v:.1} N*m/s");
        tv.push(v);
    }
    println!("  ratio {:.0}x", tv[1] / tv[0]);
    assert!(tv[1] >= 5.0 * tv[0]);
}

#[test]
fn closed_loop_is_deterministic() {
    let rig = RigFile::default_iwip();
    let x0 = State::new(Vector2::new(0.16, 0.0), Vector2::zeros());
    let a = run(&rig, &Options::board(&rig, x0, 2.0)).unwrap();
    let b = run(&rig, &Options::board(&rig, x0, 2.0)).unwrap();
    assert!(a
        .samples
        .iter()
        .zip(&b.samples)
        .all(|(x, y)| x.tau == y.tau && x.truth == y.truth));
}

/// The swing-up does not yet meet the target for every push (see the report); this prints the
/// time to balance for each. `cargo test -- --ignored --nocapture`.
#[test]
#[ignore]
fn gymnast_swing_up_from_small_pushes() {
    let rig = RigFile::default_gymnast();
    for board in [false, true] {
        for td in [0.3, -0.3, 0.5, -0.5, 0.8, -0.8, 1.0, -1.0] {
            let x0 = State::new(Vector2::zeros(), Vector2::new(td, 0.0));
            let opts = if board {
                Options::board(&rig, x0, 55.0)
            } else {
                Options::ideal(x0, 55.0)
            };
            let tr = run(&rig, &opts).unwrap();
            let t = tr.gymnast_time_to_balance(0.1, 0.2, 20.0);
            println!(
                "swing-up board={board} theta_dot0 = {td:+.1} rad/s: balanced from {t:?} s, max |tau| {:.2} N*m",
                tr.max_abs_tau()
            );
        }
    }
}
