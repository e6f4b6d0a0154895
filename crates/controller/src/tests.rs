//! Unit tests of the laws against hand-derived cases.

use super::*;
use rig_model::config::BalanceMethod;
use rig_model::Plant;

fn gymnast_rig() -> RigFile {
    RigFile::default_gymnast()
}

#[test]
fn pfl_gives_phi_ddot_equal_v2_on_the_model() {
    let mut p = rig_model::GymnastParams::default();
    p.friction.passive_viscous_nm_s = 0.01;
    p.friction.active_coulomb_nm = 0.05;
    p.friction.active_viscous_nm_s = 0.02;
    let g = Gymnast::new(p);
    let iw = Iwip::new(rig_model::IwipParams::default());
    let cases = [
        ([0.3, -0.4], [1.2, -2.0], 5.0),
        ([2.9, 1.1], [-3.0, 4.0], -40.0),
        ([-1.0, 0.0], [0.0, 0.0], 0.0),
        ([3.3, -1.5], [6.0, 0.5], 120.0),
    ];
    for (q, qd, v2) in cases {
        let q = Vector2::new(q[0], q[1]);
        let qd = Vector2::new(qd[0], qd[1]);
        let tau = gymnast::pfl_torque(&g, &q, &qd, v2);
        let acc = g.dynamics(&q, &qd, tau, 0.0);
        assert!(
            (acc[1] - v2).abs() < 1e-9 * (1.0 + v2.abs()),
            "gymnast {acc:?} vs {v2}"
        );
        let tau = gymnast::pfl_torque(&iw, &q, &qd, v2);
        let acc = iw.dynamics(&q, &qd, tau, 0.0);
        assert!(
            (acc[1] - v2).abs() < 1e-9 * (1.0 + v2.abs()),
            "iwip {acc:?} vs {v2}"
        );
    }
}

#[test]
fn capture_ellipsoid_is_unsaturated() {
    for method in [BalanceMethod::Lqr, BalanceMethod::Poles] {
        let mut rig = gymnast_rig();
        if let rig_model::config::ControllerConfig::Gymnast(c) = &mut rig.controller {
            c.balance.method = method;
        }
        let c = Controller::from_rig(&rig).unwrap();
        let Law::Gymnast(g) = &c.law else { panic!() };
        let d = g.design;
        // The maximiser of |Kx| on xᵀPx = c_sat is x* = sqrt(c_sat) P⁻¹Kᵀ / sqrt(K P⁻¹ Kᵀ).
        let pinv = d.p.try_inverse().unwrap();
        let v = pinv * d.k.transpose();
        let x = v * (d.c_sat / (d.k * v)[(0, 0)]).sqrt();
        assert!(((d.k * x)[(0, 0)].abs() - rig.safety.torque_limit_nm).abs() < 1e-9);
        assert!((g.capture_metric(&x) - 1.0).abs() < 1e-6);
    }
}

#[test]
fn idle_until_valid_and_on_garbage() {
    for rig in [RigFile::default_gymnast(), RigFile::default_iwip()] {
        let mut c = Controller::from_rig(&rig).unwrap();
        let mut s = State {
            theta: 0.1,
            valid: 0,
            ..Default::default()
        };
        let cmd = c.step(&s);
        assert_eq!(
            (cmd.tau_request, cmd.mode),
            (0.0, ControllerMode::Idle as u8)
        );
        s.valid = 1;
        s.theta_dot = f64::NAN;
        let cmd = c.step(&s);
        assert_eq!(
            (cmd.tau_request, cmd.mode),
            (0.0, ControllerMode::Idle as u8)
        );
        s.theta_dot = 1e300;
        s.phi = 1e300;
        let cmd = c.step(&s);
        assert!(cmd.tau_request.is_finite());
        assert!(cmd.tau_request.abs() <= rig.safety.torque_limit_nm);
    }
}

#[test]
fn mismatched_rig_is_an_error() {
    let mut g = RigFile::default_gymnast();
    g.controller = RigFile::default_iwip().controller;
    assert!(Controller::from_rig(&g).is_err());
}

fn gymnast_of(c: &Controller) -> &gymnast::GymnastController {
    match &c.law {
        Law::Gymnast(g) => g,
        Law::Iwip(_) => panic!("not a gymnast"),
    }
}

#[path = "../tests/common/state.rs"]
mod state;
use state::state_at;

#[test]
fn applied_torque_is_quantised_like_rig_io_and_replaces_the_request() {
    let rig = gymnast_rig();
    let mut c = Controller::from_rig(&rig).unwrap();
    let cmd = c.step(&state_at(1, 0.0, [0.2, 0.0], [0.5, 0.0]));
    let own = rig
        .motor
        .command_to_torque(rig.motor.torque_to_command(cmd.tau_request));
    assert_eq!(gymnast_of(&c).applied_torque(), own);
    // The supervisor let 1.234 N·m through: rig-io sends duty 16 % → 1.22336 N·m.
    c.applied(1.234, true);
    let q = rig
        .motor
        .command_to_torque(rig.motor.torque_to_command(1.234));
    assert!((q - 0.16 * rig.motor.stall_torque_nm).abs() < 1e-12);
    assert_eq!(gymnast_of(&c).applied_torque(), q);
    // Beyond the limit (cannot happen after the supervisor, but rig-io clamps too).
    c.applied(100.0, true);
    assert_eq!(
        gymnast_of(&c).applied_torque(),
        rig.motor
            .command_to_torque(rig.motor.torque_to_command(rig.safety.torque_limit_nm))
    );
    c.applied(f64::NAN, true);
    assert_eq!(gymnast_of(&c).applied_torque(), 0.0);
    assert_eq!(c.armed(), Some(true));
}

#[test]
fn disarm_puts_the_gymnast_back_to_swing_up_with_a_fresh_observer() {
    let rig = gymnast_rig();
    let mut c = Controller::from_rig(&rig).unwrap();
    // Near the handstand and still: captured at once.
    let mut t = 0.0;
    let cmd = c.step(&state_at(
        1,
        t,
        [std::f64::consts::PI + 0.005, 0.0],
        [0.0, 0.0],
    ));
    c.applied(cmd.tau_request, true);
    t += 0.004;
    assert_eq!(gymnast_of(&c).mode(), gymnast::GymnastMode::Balance);
    let gymnast::Observer::Ekf(o) = gymnast_of(&c).observer() else {
        panic!("the shipped rig runs the EKF")
    };
    assert!(o.is_active());
    c.applied(0.0, false);
    assert_eq!(gymnast_of(&c).mode(), gymnast::GymnastMode::SwingUp);
    assert_eq!(gymnast_of(&c).applied_torque(), 0.0);
    let gymnast::Observer::Ekf(o) = gymnast_of(&c).observer() else {
        panic!()
    };
    assert!(!o.is_active(), "observer restarted");
    // While disarmed it stays in swing-up (the supervisor zeroes the torque) but the observer
    // runs on τ = 0 from the next state on, and is not restarted again.
    for k in 1..10 {
        c.step(&state_at(k + 1, t, [0.1, 0.0], [0.0, 0.0]));
        c.applied(2.0, false);
        assert_eq!(gymnast_of(&c).applied_torque(), 0.0);
        assert_eq!(gymnast_of(&c).mode(), gymnast::GymnastMode::SwingUp);
        t += 0.004;
    }
    let gymnast::Observer::Ekf(o) = gymnast_of(&c).observer() else {
        panic!()
    };
    assert!(o.is_active());
    assert_eq!(c.armed(), Some(false));
}

#[test]
fn disarm_resets_rise() {
    let rig = RigFile::default_iwip();
    let mut c = Controller::from_rig(&rig).unwrap();
    let mut t = 0.0;
    for k in 0..50 {
        c.step(&state_at(k + 1, t, [0.1, 0.0], [0.2, 0.0]));
        t += 0.004;
    }
    let cmd = c.step(&state_at(51, t, [0.1, 0.0], [0.2, 0.0]));
    assert!(cmd.signals[2] != 0.0, "nu integrated");
    c.applied(0.0, false);
    let cmd = c.step(&state_at(52, t + 0.004, [0.1, 0.0], [0.2, 0.0]));
    // Fresh start: ν = 0 and, with e2(0) = 0, μ = (ks + 1) e2 acts on the error at once.
    let ks = match &rig.controller {
        rig_model::config::ControllerConfig::Iwip(c) => c.rise.ks,
        _ => unreachable!(),
    };
    assert_eq!(cmd.signals[2], 0.0);
    assert!((cmd.signals[3] - (ks + 1.0) * cmd.signals[1]).abs() < 1e-12);
}

#[test]
fn process_feeds_the_actuation_of_the_previous_frame_only() {
    use crate::process::Answers;
    use rig_bus::msg::Actuation;
    let a = |seq, tau, armed| Actuation {
        stamp: rig_bus::msg::Stamp { seq, t_rx_ns: 0 },
        tau,
        armed,
        ..Default::default()
    };
    let read = |answers: &[Actuation], last_seq| {
        let mut seen = Answers::default();
        for x in answers {
            seen.offer(x);
        }
        seen.feed(last_seq)
    };
    assert_eq!(read(&[], 5), None);
    assert_eq!(read(&[a(5, 1.5, 1)], 5), Some((1.5, true)));
    // Older frame: no news while armed; still disarmed otherwise.
    assert_eq!(read(&[a(4, 1.5, 1)], 5), None);
    assert_eq!(read(&[a(4, 0.0, 0)], 5), Some((0.0, false)));
    assert_eq!(read(&[a(5, 0.0, 0)], 5), Some((0.0, false)));
    // A late controller reads the deadline answer for the frame it is about to step with the
    // previous frame's: the previous frame's is what the board applied (the newest alone hid
    // it, and a replay could not tell which the process had read).
    assert_eq!(read(&[a(5, 1.5, 1), a(6, 0.0, 1)], 5), Some((1.5, true)));
    assert_eq!(read(&[a(5, 1.5, 1), a(6, 0.0, 0)], 5), Some((1.5, true)));
    // Two supervisors answering that frame: the safer answer.
    assert_eq!(read(&[a(5, 1.5, 1), a(5, 0.5, 1)], 5), Some((0.5, true)));
    // What was read, not when: the deadline answer for frame 6, read before the law stepped
    // frame 6 (a late controller), is the one fed before the step after it.
    let mut seen = Answers::default();
    seen.offer(&a(5, 1.0, 1));
    seen.offer(&a(6, 0.0, 1));
    assert_eq!(seen.feed(5), Some((1.0, true)));
    assert_eq!(seen.feed(6), Some((0.0, true)));
    assert_eq!(seen.feed(7), None);
    // An answer for an older frame, read late, does not replace a newer one.
    seen.offer(&a(14, 2.0, 1));
    seen.offer(&a(10, 0.0, 0));
    assert_eq!(seen.feed(14), Some((2.0, true)));
}

#[test]
fn model_observer_tracks_the_rates_from_quantised_angles() {
    use crate::observer::ModelObserver;
    use rig_model::sim::{rk4_step, State as SimState};
    let plant = Gymnast::new(rig_model::GymnastParams::default());
    let period = 0.004;
    let delay = 0.0015;
    let mut obs = ModelObserver::new(plant, period, [0.05, 0.05], [0.0009, 0.002], delay, 4);
    let mut x = SimState::new(Vector2::new(1.0, -0.5), Vector2::new(0.0, 2.0));
    let q_th = std::f64::consts::TAU / 4096.0;
    let q_ph = std::f64::consts::TAU / 896.0;
    let (mut u_prev, mut u_older) = (0.0, 0.0);
    let mut worst: [f64; 2] = [0.0, 0.0];
    for k in 0..1000 {
        let t = k as f64 * period;
        let y = Vector2::new(
            (x.q[0] / q_th).round() * q_th,
            (x.q[1] / q_ph).round() * q_ph,
        );
        // Rates seeded badly on purpose.
        let est = obs.update(t, &y, &Vector2::new(0.0, 0.0), u_prev);
        if k > 50 {
            worst[0] = worst[0].max((est[2] - x.qd[0]).abs());
            worst[1] = worst[1].max((est[3] - x.qd[1]).abs());
        }
        // A torque that varies every frame, applied after the delay.
        let u = 1.5 * (3.0 * t).sin() + if k % 2 == 0 { 0.3 } else { -0.3 };
        let h = delay / 4.0;
        for _ in 0..4 {
            x = rk4_step(&plant, &x, u_prev, 0.0, h);
        }
        let h = (period - delay) / 8.0;
        for _ in 0..8 {
            x = rk4_step(&plant, &x, u, 0.0, h);
        }
        u_older = u_prev;
        u_prev = u;
    }
    let _ = u_older;
    assert!(
        worst[0] < 0.05 && worst[1] < 0.2,
        "worst rate errors {worst:?}"
    );
    // A gap restarts it from the measurement.
    let y = Vector2::new(0.3, 0.1);
    let est = obs.update(10.0, &y, &Vector2::new(0.7, -0.2), 0.0);
    assert_eq!([est[0], est[1], est[2], est[3]], [0.3, 0.1, 0.7, -0.2]);
}

#[test]
fn truncated_normal_matches_quadrature() {
    use crate::observer::truncated_normal;
    // (mean, variance, lo, hi): inside, straddling, one-sided, and far into a tail.
    let cases = [
        (0.0, 1.0, -1.0, 1.0),
        (0.3, 0.25, 0.0, 2.0),
        (-2.0, 4.0, 1.0, 1.5),
        (0.0, 1e-6, 0.004, 0.005),
        (1.0, 1.0, -4.5, -4.0),
        (0.0, 1.0, 5.0, 5.5),
    ];
    for (m, v, lo, hi) in cases {
        let (mean, var) = truncated_normal(m, v, lo, hi).unwrap();
        // Simpson's rule on the density over [lo, hi].
        let n = 20_000;
        let h = (hi - lo) / n as f64;
        let (mut z, mut s1, mut s2) = (0.0, 0.0, 0.0);
        for i in 0..=n {
            let x = lo + i as f64 * h;
            let w = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            let p = w * (-(x - m) * (x - m) / (2.0 * v)).exp();
            z += p;
            s1 += p * x;
            s2 += p * x * x;
        }
        let (qm, qv) = (s1 / z, s2 / z - (s1 / z).powi(2));
        let scale = hi - lo;
        assert!(
            (mean - qm).abs() < 1e-6 * scale,
            "{m} {v} {lo} {hi}: mean {mean} vs {qm}"
        );
        assert!(
            (var - qv).abs() < 1e-5 * scale * scale,
            "{m} {v} {lo} {hi}: var {var} vs {qv}"
        );
    }
    // More than 6 standard deviations away: not trusted.
    assert!(truncated_normal(0.0, 1.0, 6.5, 7.0).is_none());
    assert!(truncated_normal(0.0, 0.0, -1.0, 1.0).is_none());
}

/// φ moving slowly inside one encoder edge (a known small hip torque, the gymnast hanging):
/// every reading is the same edge. The point update holds φ̂ near the reading (half an edge
/// low on average); the interval update follows the model inside the edge. (Against a point
/// update on the edge's centre the gain here is small, 1.28 against 1.36 mrad; in the closed
/// balance loop it is RMS θ 0.35° against 0.41°, docs/CONTROL.md "State observer".)
#[test]
fn phi_interval_update_follows_motion_inside_one_edge() {
    use crate::observer::ModelObserver;
    use rig_model::sim::{rk4_step, State as SimState};
    const AMP_NM: f64 = 0.002;
    let plant = Gymnast::new(rig_model::GymnastParams::default());
    let period = 0.004;
    let q_th = std::f64::consts::TAU / 4096.0;
    let e = std::f64::consts::TAU / 896.0;
    let phi0 = 40.5 * e; // the middle of edge 40
                         // Hanging at rest with link 2 at phi0: tan θ = −b sin φ / (a + b cos φ) puts the mass centre
                         // under the bar (a = m1 l1 + m2 L1, b = m2 l2), and the hip holds ψ2.
    let gp = rig_model::GymnastParams::default();
    let (a, b) = (
        gp.link1_mass_kg * gp.link1_com_m + gp.link2_mass_kg * gp.link1_length_m,
        gp.link2_mass_kg * gp.link2_com_m,
    );
    let theta0 = (-b * phi0.sin()).atan2(a + b * phi0.cos());
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    let mut rms_error = |interval: bool| {
        let mut obs = ModelObserver::new(plant, period, [0.05, 0.05], [0.0009, 0.002], 0.0, 4)
            .with_phi_interval(e, 0.5 * e);
        obs.use_phi_interval(interval);
        let u0 = plant.gravity(&Vector2::new(theta0, phi0))[1];
        let mut x = SimState::new(Vector2::new(theta0, phi0), Vector2::zeros());
        let (mut u_prev, mut sum, mut n) = (u0, 0.0, 0.0);
        for k in 0..2000 {
            let t = k as f64 * period;
            let edges = (x.q[1] / e).floor();
            assert_eq!(edges, 40.0, "the test needs phi inside one edge");
            lo = lo.min(x.q[1] / e - 40.0);
            hi = hi.max(x.q[1] / e - 40.0);
            let y = Vector2::new((x.q[0] / q_th).round() * q_th, edges * e);
            let est = obs.update(t, &y, &Vector2::zeros(), u_prev);
            if t > 1.0 {
                sum += (est[1] - x.q[1]).powi(2);
                n += 1.0;
            }
            // Holds phi0 against gravity, plus a slow swing inside the edge.
            let u = u0 + AMP_NM * (std::f64::consts::TAU * 0.2 * t).sin();
            for _ in 0..8 {
                x = rk4_step(&plant, &x, u, 0.0, period / 8.0);
            }
            u_prev = u;
        }
        (sum / n).sqrt()
    };
    let (point, interval) = (rms_error(false), rms_error(true));
    println!(
        "phi within edge 40 from {lo:.2} to {hi:.2} edges; error: point {point:.2e} rad, interval {interval:.2e} rad"
    );
    assert!(
        hi - lo > 0.3,
        "the test needs phi to move inside the edge: {lo} {hi}"
    );
    assert!(interval < 0.6 * point, "point {point}, interval {interval}");
}
