//! Closed-loop scenarios in pure simulation (no processes): RK4 plant at 1e-4 s, the estimator
//! and controller at the stream period with a zero-order hold on torque, the board's quantised
//! sensors and integer duty. Run with `--nocapture` to see the scores.
//!
//! The loop is `rig-sim`'s; the estimator and controller are the processes' own, through the
//! two adapters in `common`.

mod common;

use common::{balance_start, run, tilt, worst_tilt};
use nalgebra::Vector2;
use rig_estimator::Estimator;
use rig_model::config::{BalanceMethod, ControllerConfig, EstimatorKind, ObserverKind, RigFile};
use rig_model::sim::State;
use rig_sim::closed_loop::Options;
use std::f64::consts::PI;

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
        // Ideal sensors: the exact state, so no observer, no measurement bias for the balance
        // integral to take out, and no friction for the dither to smooth: the figures are the
        // linear design's own.
        let mut ideal = rig.clone();
        if let ControllerConfig::Gymnast(c) = &mut ideal.controller {
            c.observer.kind = ObserverKind::None;
            c.balance.phi_integral_time_s = 0.0;
            c.balance.dither_nm = 0.0;
            // The capture design's own step: the quiet design blended in after capture
            // (`quiet_lqr_q_diag`) overshoots 14 % and settles in 1.5 s from this start with
            // ideal sensors (its slow pole is at -2.5 1/s); it is for the sensors' noise.
            c.balance.quiet_lqr_q_diag = None;
        }
        // And the model's own plant (no friction): the figures are the design's.
        let mut o = Options::ideal(balance_start(), 3.0);
        o.plant = Some(ideal.plant_model());
        let tr = run(&ideal, &o).unwrap();
        let (os, ts) = tr.step_figures(|s| s.truth.q[0] - PI, 0.02);
        println!(
            "{m:?} ideal sensors: overshoot {:.1} %, 2 % settling {ts:.2} s, max |tau| {:.2} N*m",
            os * 100.0,
            tr.max_abs_tau()
        );
        // Board sensors (quantised, integer duty, 1.5 ms actuation delay) with each observer.
        for kind in [ObserverKind::Ekf, ObserverKind::Linear] {
            let mut rig = rig.clone();
            if let ControllerConfig::Gymnast(c) = &mut rig.controller {
                c.observer.kind = kind;
            }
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
                "{m:?} board sensors, {kind:?} observer: after 1.5 s |theta - pi| <= {:.2} deg, |phi| <= {:.2} deg, max |tau| {:.2} N*m (after 1.5 s {:.2})",
                dev.to_degrees(),
                devp.to_degrees(),
                tb.max_abs_tau(),
                tb.max_abs_tau_after(1.5)
            );
            assert!(dev < 3f64.to_radians(), "{m:?} {kind:?}");
            // The EKF starts from the estimator's first rates (two or three noisy, quantised
            // samples) with a wide prior: depending on the noise draw it asks for up to the
            // limit for a frame or two within the first 50 ms (measured over seeds 1–20 with
            // the board's sensor model: LQR 6 of 20, poles 11 of 20; after 0.1 s at most
            // 1.07 N*m, after 0.5 s at most 0.61 N*m). Past that start, and with the linear observer throughout, the torque
            // stays well inside the limit (`rig scenario gymnast-balance` asks the same of the
            // whole stack after 0.5 s, docs/CONTROL.md).
            let t_start = if kind == ObserverKind::Ekf { 0.1 } else { 0.0 };
            assert!(
                tb.max_abs_tau_after(t_start) < rig.safety.torque_limit_nm - 0.5,
                "{m:?} {kind:?}: max |tau| after {t_start} s {:.2} N*m",
                tb.max_abs_tau_after(t_start)
            );
        }
        match m {
            BalanceMethod::Lqr => assert!(os <= 0.10 && ts <= 1.0, "LQR {os} {ts}"),
            // The report's poles overshoot more than 10 % on this model (docs/CONTROL.md "Balance").
            BalanceMethod::Poles => assert!(os > 0.10 && ts <= 1.0, "poles {os} {ts}"),
        }
    }
}

/// Worst |θ − π| after 1 s (rad) and RMS θ − π from 2 s on (rad) of a 10 s balance from the
/// report's start with the board's sensors, noise seed `seed`, on `plant` (None: the rig file's
/// simulated plant, with its friction).
fn balance_quality(rig: &RigFile, seed: u64, plant: Option<rig_model::AnyPlant>) -> (f64, f64) {
    let mut o = Options::board(rig, balance_start(), 10.0);
    o.seed = seed;
    o.plant = plant;
    let tr = run(rig, &o).unwrap();
    let worst = worst_tilt(&tr.samples, 1.0);
    let late: Vec<f64> = tr.samples.iter().filter(|s| s.t >= 2.0).map(tilt).collect();
    let rms = (late.iter().map(|e| e * e).sum::<f64>() / late.len().max(1) as f64).sqrt();
    (worst, rms)
}

/// The limit cycle of the balance with the board's sensors on the simulated plant, whose
/// friction the controller does not know (rigs/gymnast.toml). Bar Coulomb friction is damping
/// that grows without bound as the motion shrinks, and the balance loop goes unstable with a
/// few hundredths of N·m·s/rad of bar damping: with ideal sensors the simulator's friction
/// alone held a ±1.1° limit cycle. The dither (`dither_nm`) turns it into a small viscous
/// term; the edge-interval update of φ (`balance_phi_interval`) stops the observer locking
/// onto one encoder edge. Measured (seeds 1–4, worst |θ − π| after 1 s, RMS from 2 s): with
/// both 1.17–1.36°, 0.34–0.35°; twice the friction 1.06–1.42°, 0.34–0.44°; with the robust
/// balance observer as shipped (`balance_*_torque_std_nm` = 0.2, 0.35: docs/CONTROL.md
/// "Robustness") 1.30–1.55°, 0.42–0.46°, twice the friction 1.40–1.68°, 0.46–0.53°. Without the dither
/// 1.13–1.54°, RMS 0.50–0.57° (twice the friction 2.4–2.6°); without the interval update up to
/// 1.94°; with neither 1.85–2.13° (twice the friction 2.5–3.05°). The quiet design blended in
/// after capture (`quiet_lqr_q_diag = [100, 10, 1, 3]`, off as shipped: it costs robustness
/// on perturbed plants) takes the simulator's-friction case from 1.17–1.36°, RMS 0.34–0.35° to
/// 0.66–0.77°, RMS 0.22–0.25° (seeds 1–4; its bound 1.0°). What is left is the sensors' noise
/// fed back: a linear-Gaussian analysis of the loop predicts σθ 0.234° for it (0.337° for one
/// design), 0.175° of that the potentiometer's (docs/CONTROL.md "Balance").
#[test]
fn gymnast_balance_limit_cycle_with_friction() {
    let rig = RigFile::default_gymnast();
    let gp = match rig.simulated_plant_config() {
        Ok(rig_model::config::PlantConfig::Gymnast(p)) => p,
        _ => unreachable!(),
    };
    let mut twice = gp;
    twice.friction.passive_coulomb_nm *= 2.0;
    twice.friction.passive_viscous_nm_s *= 2.0;
    twice.friction.active_coulomb_nm *= 2.0;
    let twice = rig_model::AnyPlant::Gymnast(rig_model::Gymnast::new(twice));
    let mut quiet = rig.clone();
    if let ControllerConfig::Gymnast(c) = &mut quiet.controller {
        c.balance.quiet_lqr_q_diag = Some([100.0, 10.0, 1.0, 3.0]);
        // A rig identified well enough for the quiet design also trusts its model in the
        // observer while balancing (the shipped balance observer is the robust one).
        c.observer.balance_passive_torque_std_nm = None;
        c.observer.balance_active_torque_std_nm = None;
    }
    let cases: [(&str, &RigFile, Option<rig_model::AnyPlant>, f64, f64); 3] = [
        ("the simulator's friction", &rig, None, 1.8, 0.55),
        (
            "twice the simulator's friction",
            &rig,
            Some(twice),
            2.0,
            0.62,
        ),
        (
            "the simulator's friction, quiet design",
            &quiet,
            None,
            1.0,
            0.3,
        ),
    ];
    for (name, rig, plant, worst_deg, rms_deg) in cases {
        for seed in 1..=4 {
            let (worst, rms) = balance_quality(rig, seed, plant.clone());
            println!(
                "balance, board sensors, {name}, seed {seed}: worst |theta - pi| after 1 s {:.2} deg, RMS from 2 s {:.2} deg",
                worst.to_degrees(),
                rms.to_degrees()
            );
            assert!(
                worst < worst_deg.to_radians(),
                "{name}, seed {seed}: {worst}"
            );
            assert!(rms < rms_deg.to_radians(), "{name}, seed {seed}: {rms}");
        }
    }
}

#[test]
fn iwip_recovers_and_holds_against_pushes() {
    let rig = RigFile::default_iwip();
    let tr = run(&rig, &common::iwip_push_options(&rig)).unwrap();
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

/// The initial conditions of the swing-up target: 8 pushes θ̇0 = ±{0.3, 0.5, 0.8, 1.0} rad/s
/// from hanging, and 4 small offsets θ0 (with or without a push). (θ0 rad, θ̇0 rad/s).
const SWING_UP_STARTS: [(f64, f64); 12] = [
    (0.0, 0.3),
    (0.0, -0.3),
    (0.0, 0.5),
    (0.0, -0.5),
    (0.0, 0.8),
    (0.0, -0.8),
    (0.0, 1.0),
    (0.0, -1.0),
    (0.1, 0.0),
    (-0.15, 0.0),
    (0.05, 0.2),
    (-0.2, -0.4),
];

/// Time to balance (s, None if never or not held to the end) and max |τ| (N·m) of one swing-up.
fn swing_up(rig: &RigFile, opts: &Options) -> (Option<f64>, f64) {
    let tr = run(rig, opts).unwrap();
    // Balanced: within 0.1 rad of the handstand, |φ| < 0.2 rad, in balance mode, for 20 s and
    // to the end of the run.
    (tr.gymnast_time_to_balance(0.1, 0.2, 20.0), tr.max_abs_tau())
}

fn hanging(theta0: f64, theta_dot0: f64) -> State {
    State::new(Vector2::new(theta0, 0.0), Vector2::new(theta_dot0, 0.0))
}

/// The target: from every start, with the board's quantised sensors, integer duty, 250 Hz and
/// a 1.5 ms actuation delay, balanced well within 30 s (asserted: 15 s) and held for 20 s,
/// |τ| ≤ 3.823 N·m throughout.
#[test]
fn gymnast_swing_up_from_small_pushes() {
    let rig = RigFile::default_gymnast();
    let limit = rig.safety.torque_limit_nm;
    let mut worst: f64 = 0.0;
    for (th, td) in SWING_UP_STARTS {
        let opts = Options::board(&rig, hanging(th, td), 36.0);
        assert!(opts.quantise_duty && opts.actuation_delay_s >= 0.0015);
        let (t, tau) = swing_up(&rig, &opts);
        println!(
            "swing-up, board sensors, theta0 = {th:+.2} rad, theta_dot0 = {td:+.1} rad/s: balanced from {} s, max |tau| {tau:.3} N*m",
            t.map_or("never".into(), |t| format!("{t:.2}"))
        );
        let t = t.unwrap_or_else(|| panic!("theta0 {th}, theta_dot0 {td}: not balanced"));
        assert!(t <= 15.0, "theta0 {th}, theta_dot0 {td}: {t} s");
        assert!(
            tau <= limit + 1e-9,
            "theta0 {th}, theta_dot0 {td}: {tau} N*m"
        );
        worst = worst.max(t);
    }
    println!("  worst {worst:.2} s");
}

/// Wider sweep (≈ 11 s in the dev profile): ideal sensors, other noise seeds, more starts
/// (θ̇0 = 0.1, 2, −3 rad/s, θ0 = 0.3 rad), ±5 % model errors — all asserted within 20 s, on the
/// simulated plant with its friction (rigs/gymnast.toml), and twice that friction — and, printed
/// only, twice the friction with the older turning-point step adaptation of the aim.
#[test]
fn gymnast_swing_up_sweep() {
    let rig = RigFile::default_gymnast();
    let limit = rig.safety.torque_limit_nm;
    let mut adaptive = rig.clone();
    if let ControllerConfig::Gymnast(c) = &mut adaptive.controller {
        c.swing_up.energy_offset_step_j = 0.02;
    }
    let mut ideal_rig = rig.clone();
    if let ControllerConfig::Gymnast(c) = &mut ideal_rig.controller {
        c.observer.kind = ObserverKind::None;
    }
    let mut starts = SWING_UP_STARTS.to_vec();
    starts.extend([(0.0, 0.1), (0.0, 2.0), (0.0, -3.0), (0.3, 0.0)]);
    // Variations of the simulated plant (the model's body, the simulator's friction).
    let gp = match rig.simulated_plant_config() {
        Ok(rig_model::config::PlantConfig::Gymnast(p)) => p,
        _ => unreachable!(),
    };
    let with = |f: &dyn Fn(&mut rig_model::GymnastParams)| {
        let mut p = gp;
        f(&mut p);
        Some(rig_model::AnyPlant::Gymnast(rig_model::Gymnast::new(p)))
    };
    let friction = with(&|p| {
        p.friction.passive_viscous_nm_s *= 2.0;
        p.friction.passive_coulomb_nm *= 2.0;
        p.friction.active_viscous_nm_s *= 2.0;
        p.friction.active_coulomb_nm *= 2.0;
    });
    type Case = (&'static str, bool, u64, Option<rig_model::AnyPlant>, bool);
    let cases: Vec<Case> = vec![
        ("ideal sensors", true, 0, None, true),
        ("board, seed 2", false, 2, None, true),
        ("board, seed 3", false, 3, None, true),
        ("board, seed 4", false, 4, None, true),
        (
            "board, m2 and I_A +5 %",
            false,
            1,
            with(&|p| {
                p.link2_mass_kg *= 1.05;
                p.link1_inertia_kg_m2 *= 1.05;
            }),
            true,
        ),
        (
            "board, m2 and I_A -5 %",
            false,
            1,
            with(&|p| {
                p.link2_mass_kg *= 0.95;
                p.link1_inertia_kg_m2 *= 0.95;
            }),
            true,
        ),
        (
            "board, twice the simulator's friction",
            false,
            1,
            friction.clone(),
            true,
        ),
        (
            "board, twice the simulator's friction, energy_offset_step_j = 0.02",
            false,
            1,
            friction,
            false,
        ),
    ];
    for (name, ideal, seed, plant, must) in cases {
        let mut times = Vec::new();
        for &(th, td) in &starts {
            let mut opts = if ideal {
                Options::ideal(hanging(th, td), 40.0)
            } else {
                Options::board(&rig, hanging(th, td), 40.0)
            };
            opts.seed = seed;
            opts.plant = plant.clone();
            let r = if ideal {
                &ideal_rig
            } else if name.contains("step") {
                &adaptive
            } else {
                &rig
            };
            let (t, tau) = swing_up(r, &opts);
            assert!(tau <= limit + 1e-9);
            if must {
                assert!(t.is_some_and(|t| t <= 20.0), "{name}: {th} {td}: {t:?}");
            }
            times.push(t);
        }
        let fmt: Vec<String> = times
            .iter()
            .map(|t| t.map_or("-".into(), |t| format!("{t:.1}")))
            .collect();
        println!("{name}: {}", fmt.join(" "));
    }
}

/// Rate errors during the swing-up (board sensors): the controller's full-model observer
/// against the estimator's kinematic choices, on the same measurements and applied torques.
#[test]
fn observer_rate_errors_during_swing_up() {
    use rig_controller::observer::ModelObserver;
    use rig_model::config::{EstimatorConfig, KalmanModel};
    let rig = RigFile::default_gymnast();
    let tr = run(&rig, &Options::board(&rig, hanging(0.0, 0.5), 8.0)).unwrap();
    let k = rig.estimator.kalman;
    let c = rig.gymnast_controller().unwrap().observer;
    let mut ekf = ModelObserver::new(
        rig_model::Gymnast::new(match rig.plant {
            rig_model::config::PlantConfig::Gymnast(p) => p,
            _ => unreachable!(),
        }),
        rig.link.period_s(),
        [c.passive_torque_std_nm, c.active_torque_std_nm],
        [k.passive_meas_std_rad, k.active_meas_std_rad],
        c.actuation_delay_s,
        c.substeps,
    );
    let kinds: Vec<(&str, EstimatorConfig)> = {
        let e = rig.estimator;
        let mut kal = e;
        kal.kind = EstimatorKind::Kalman;
        kal.kalman.model = KalmanModel::ConstantAcceleration;
        let mut lev = e;
        lev.kind = EstimatorKind::Levant;
        vec![
            ("backward3 + 20 Hz low-pass", e),
            ("kinematic Kalman (const. accel.)", kal),
            ("Levant", lev),
        ]
    };
    let mut ests: Vec<Estimator> = kinds
        .iter()
        .map(|(_, e)| {
            let mut r = rig.clone();
            r.estimator = *e;
            Estimator::from_rig(&r).unwrap()
        })
        .collect();
    let mut err = vec![[0.0f64; 2]; kinds.len() + 1];
    let mut n = 0.0;
    let mut u_last = 0.0;
    for (i, s) in tr.samples.iter().enumerate() {
        // The measurement the estimator saw (its angles pass through unchanged).
        let m = rig_bus::msg::Measurement {
            stamp: s.est.stamp,
            t_board_s: s.t,
            theta: rig_model::calibration::wrap_pi(s.est.theta),
            phi: s.est.phi,
            flags: if i == 0 {
                rig_bus::msg::measurement_flags::FIRST
            } else {
                0
            },
            ..Default::default()
        };
        let y = Vector2::new(s.est.theta, s.est.phi);
        let x = ekf.update(
            s.t,
            &y,
            &Vector2::new(s.est.theta_dot, s.est.phi_dot),
            u_last,
        );
        u_last = s.tau;
        let mut rates = vec![[x[2], x[3]]];
        for e in ests.iter_mut() {
            let st = e.step(&m);
            rates.push([st.theta_dot, st.phi_dot]);
        }
        if s.t < 0.5 || s.mode != rig_bus::msg::ControllerMode::SwingUp as u8 {
            continue;
        }
        n += 1.0;
        for (j, r) in rates.iter().enumerate() {
            err[j][0] += (r[0] - s.truth.qd[0]).powi(2);
            err[j][1] += (r[1] - s.truth.qd[1]).powi(2);
        }
    }
    let rms: Vec<[f64; 2]> = err
        .iter()
        .map(|e| [(e[0] / n).sqrt(), (e[1] / n).sqrt()])
        .collect();
    println!(
        "swing-up rate errors (RMS, rad/s) [theta-dot, phi-dot]: full-model EKF {:.3} {:.3}",
        rms[0][0], rms[0][1]
    );
    for (j, (name, _)) in kinds.iter().enumerate() {
        println!("  {name}: {:.3} {:.3}", rms[j + 1][0], rms[j + 1][1]);
    }
    for r in &rms[1..] {
        assert!(rms[0][0] < 0.5 * r[0] && rms[0][1] < 0.5 * r[1], "{rms:?}");
    }
}
