//! Unit tests of the estimators against hand-derived cases.

use super::*;
use rig_bus::msg::Stamp;
use rig_model::calibration::wrap_pi;

fn meas(seq: u64, t: f64, theta: f64, phi: f64) -> Measurement {
    Measurement {
        stamp: Stamp {
            seq,
            t_rx_ns: seq * 4_000_000,
        },
        t_board_s: t,
        theta,
        phi,
        ..Default::default()
    }
}

#[test]
fn backward3_is_exact_on_a_quadratic_even_across_a_gap() {
    // f = 1 + 2t − 3t², ḟ = 2 − 6t, f̈ = −6.
    let f = |t: f64| 1.0 + 2.0 * t - 3.0 * t * t;
    let mut b = Backward3::new(0.0);
    let ts = [0.0, 0.004, 0.008, 0.012, 0.024, 0.028];
    for (i, &t) in ts.iter().enumerate() {
        let (v, a) = b.update(t, f(t));
        if i >= 2 {
            assert!((v - (2.0 - 6.0 * t)).abs() < 1e-9, "t={t} v={v}");
            assert!((a + 6.0).abs() < 1e-6, "t={t} a={a}");
        }
    }
    // Equal spacing reduces to (3 f_k − 4 f_{k−1} + f_{k−2}) / 2Δt, positive for a rising signal.
    let mut b = Backward3::new(0.0);
    let dt = 0.004;
    let vals = [0.0, 0.1, 0.3];
    let mut v = 0.0;
    for (i, &x) in vals.iter().enumerate() {
        v = b.update(i as f64 * dt, x).0;
    }
    assert!((v - (3.0 * 0.3 - 4.0 * 0.1 + 0.0) / (2.0 * dt)).abs() < 1e-9);
    assert!(v > 0.0);
}

#[test]
fn backward3_lowpass_passes_a_ramp_rate() {
    let mut b = Backward3::new(20.0);
    let mut v = 0.0;
    for k in 0..200 {
        let t = k as f64 * 0.004;
        v = b.update(t, 0.7 * t).0;
    }
    assert!((v - 0.7).abs() < 1e-6, "{v}");
}

#[test]
fn levant_converges_on_a_known_signal() {
    // f = sin(2t): f⃛ = −8 cos 2t, |f⃛| ≤ 8 → L = 10 with Levant's usual gains.
    let c = LevantConfig {
        lambda0: 3.0,
        lambda1: 1.5,
        lambda2: 1.1,
        lipschitz: 10.0,
        substeps: 10,
    };
    let mut lv = Levant::new(&c);
    let dt = 0.001;
    let mut worst_v: f64 = 0.0;
    let mut worst_a: f64 = 0.0;
    for k in 0..5000 {
        let t = k as f64 * dt;
        let (v, a) = lv.update(dt, (2.0 * t).sin());
        if t > 2.0 {
            worst_v = worst_v.max((v - 2.0 * (2.0 * t).cos()).abs());
            worst_a = worst_a.max((a + 4.0 * (2.0 * t).sin()).abs());
        }
    }
    assert!(worst_v < 0.02, "rate error {worst_v}");
    assert!(worst_a < 0.5, "acceleration error {worst_a}");
}

#[test]
fn kalman_tracks_a_parabola() {
    let c = KalmanConfig::default();
    let mut kf = KinematicKalman::new(&c, 0.001);
    let dt = 0.004;
    let mut v = 0.0;
    let mut a = 0.0;
    for k in 0..500 {
        let t = k as f64 * dt;
        (v, a) = kf.update(dt, 0.5 * 3.0 * t * t);
    }
    let t = 499.0 * dt;
    assert!((v - 3.0 * t).abs() < 1e-3, "{v}");
    assert!((a - 3.0).abs() < 1e-2, "{a}");
    let cv = KalmanConfig {
        model: KalmanModel::ConstantVelocity,
        ..c
    };
    let mut kf = KinematicKalman::new(&cv, 0.001);
    for k in 0..500 {
        v = kf.update(dt, 0.3 * k as f64 * dt).0;
    }
    assert!((v - 0.3).abs() < 1e-6, "{v}");
}

fn every_kind() -> Vec<RigFile> {
    let mut out = Vec::new();
    for kind in [
        EstimatorKind::Backward3,
        EstimatorKind::Levant,
        EstimatorKind::Kalman,
    ] {
        let mut r = RigFile::default_gymnast();
        r.estimator.kind = kind;
        r.estimator.backward3.cutoff_hz = 0.0;
        r.estimator.levant.lipschitz = 50.0;
        out.push(r);
    }
    out
}

#[test]
fn theta_is_unwrapped_across_the_pot_wrap() {
    for rig in every_kind() {
        let mut e = Estimator::from_rig(&rig).unwrap();
        // θ rising through π at 2 rad/s; the measurement wraps to [−π, π).
        let mut last = State::default();
        for k in 0..400u64 {
            let t = k as f64 * 0.004;
            let theta = 2.5 + 2.0 * t;
            last = e.step(&meas(k + 1, t, wrap_pi(theta), 0.0));
            assert!(
                (last.theta - theta).abs() < 1e-9,
                "{:?}",
                rig.estimator.kind
            );
        }
        assert_eq!(last.valid, 1);
        assert!(
            (last.theta_dot - 2.0).abs() < 0.05,
            "{:?} {}",
            rig.estimator.kind,
            last.theta_dot
        );
    }
}

#[test]
fn missed_frames_use_board_time_and_restarts_start_cleanly() {
    for rig in every_kind() {
        let mut e = Estimator::from_rig(&rig).unwrap();
        let mut seq = 0;
        let mut t = 0.0;
        let mut s = State::default();
        // φ ramp at 1.5 rad/s with every third frame missing.
        for k in 0..600 {
            t = k as f64 * 0.004;
            if k % 3 == 2 {
                continue;
            }
            seq += 1;
            let mut m = meas(seq, t, 0.1, 1.5 * t);
            m.missed_frames = u32::from(k % 3 == 0 && k > 0);
            s = e.step(&m);
        }
        assert!(
            (s.phi_dot - 1.5).abs() < 0.01,
            "{:?} {}",
            rig.estimator.kind,
            s.phi_dot
        );
        assert_eq!(s.stamp.seq, seq);
        // Restart: FIRST flag, different position; no memory of the old ramp.
        let mut m = meas(seq + 1, t + 0.004, -0.2, 5.0);
        m.flags = measurement_flags::FIRST;
        let s = e.step(&m);
        assert_eq!(s.valid, 0);
        assert_eq!(s.phi, 5.0);
        assert_eq!(s.phi_dot, 0.0);
        let s2 = e.step(&meas(seq + 2, t + 0.008, -0.2, 5.0));
        let s3 = e.step(&meas(seq + 3, t + 0.012, -0.2, 5.0));
        assert_eq!(s2.valid, 0);
        assert_eq!(s3.valid, 1);
        assert!(s3.phi_dot.abs() < 1e-9 && s3.theta_dot.abs() < 1e-9);
    }
}

#[test]
fn bad_input_never_panics() {
    for rig in every_kind() {
        let mut e = Estimator::from_rig(&rig).unwrap();
        let s = e.step(&meas(1, 0.0, f64::NAN, 0.0));
        assert_eq!(s.valid, 0);
        for k in 0..5 {
            e.step(&meas(k + 2, k as f64 * 0.004, 0.1, 0.2));
        }
        // Duplicate and backwards time stamps, infinities.
        let s = e.step(&meas(10, 0.016, 0.1, 0.2));
        assert_eq!(s.valid, 0);
        let s = e.step(&meas(11, 0.001, 0.1, 0.2));
        assert_eq!(s.valid, 0); // restarted
        let s = e.step(&meas(12, f64::INFINITY, 0.1, 0.2));
        assert_eq!(s.valid, 0);
        let s = e.step(&meas(13, 1e6, 0.1, 0.2));
        assert!(s.theta.is_finite() && s.theta_dot.is_finite());
    }
}

/// A run-time parameter changes the gains from the next sample on and keeps the state: the
/// estimator changed mid-run gives what one built with the new value and carried the same state
/// gives, and a key no joint takes is refused.
#[test]
fn a_runtime_parameter_changes_the_gains_and_keeps_the_state() {
    let mut rig = RigFile::default_gymnast();
    rig.estimator.kind = EstimatorKind::Levant;
    rig.estimator.levant.lipschitz = 100.0;
    let mut a = Estimator::from_rig(&rig).unwrap();
    let mut b = a.clone();
    for k in 0..50 {
        let t = k as f64 * 0.004;
        a.step(&meas(k + 1, t, (2.0 * t).sin(), 0.0));
    }
    b.clone_from(&a);
    assert!(a.set_param("estimator.levant.lipschitz", 400.0));
    // The same state, then the gains of L = 400.
    let lv = LevantConfig {
        lipschitz: 400.0,
        ..rig.estimator.levant
    };
    let fresh = JointEstimator::Levant(Levant::new(&lv));
    if let (JointEstimator::Levant(now), JointEstimator::Levant(want)) = (&a.passive, &fresh) {
        assert_eq!((now.k0, now.k1, now.k2), (want.k0, want.k1, want.k2));
    } else {
        panic!("not Levant");
    }
    let (sa, sb) = (
        a.step(&meas(51, 0.2, 0.4f64.sin(), 0.0)),
        b.step(&meas(51, 0.2, 0.4f64.sin(), 0.0)),
    );
    // Both continue from the same state (no restart: the rate is not reset to 0) ...
    assert!(
        sa.theta_dot.abs() > 0.5 && sb.theta_dot.abs() > 0.5,
        "{sa:?} {sb:?}"
    );
    // ... with different gains.
    assert_ne!(sa.theta_dot.to_bits(), sb.theta_dot.to_bits());
    assert!(!a.set_param("estimator.backward3.cutoff_hz", 10.0));
    assert!(!a.set_param("controller.balance.lqr_r", 1.0));
}
