//! Checks of the plant models: hand-computed mass matrix, symmetry and positive definiteness,
//! energy conservation under RK4, analytic linearisation against finite differences, and the
//! open-loop eigenvalues at the top (printed with `cargo test -- --nocapture`).

use nalgebra::{Matrix4, Vector2, Vector4};
use std::f64::consts::PI;

use crate::plant::{JointFriction, Plant};
use crate::sim::{Sim, State};
use crate::{Gymnast, GymnastParams, Iwip, IwipParams};

fn gymnast() -> Gymnast {
    Gymnast::new(GymnastParams::default())
}

fn iwip() -> Iwip {
    Iwip::new(IwipParams::default())
}

#[test]
fn gymnast_mass_matrix_by_hand() {
    // φ = 0: d11 = I_A + I_B + m1 l1² + m2 (L1 + l2)², d12 = I_B + m2 l2 (l2 + L1), d22 = I_B + m2 l2²
    // 0.0022 + 0.0054 + 0.576·0.042025 + 0.492·0.473² = 0.0076 + 0.0242064 + 0.110074668
    let d = gymnast().mass_matrix(&Vector2::new(0.3, 0.0));
    assert!((d[(0, 0)] - 0.141_881_068).abs() < 1e-12, "{}", d[(0, 0)]);
    // 0.0054 + 0.492·0.238·0.473
    assert!((d[(0, 1)] - 0.060_786_408).abs() < 1e-12, "{}", d[(0, 1)]);
    // 0.0054 + 0.492·0.238²
    assert!((d[(1, 1)] - 0.033_268_848).abs() < 1e-12, "{}", d[(1, 1)]);
    // φ = π (folded): d11 = 0.0076 + 0.0242064 + 0.492·(0.235 − 0.238)²
    let d = gymnast().mass_matrix(&Vector2::new(0.0, PI));
    assert!((d[(0, 0)] - 0.031_810_828).abs() < 1e-12, "{}", d[(0, 0)]);
}

#[test]
fn iwip_mass_matrix_by_hand() {
    let p = iwip();
    let d = p.mass_matrix(&Vector2::new(0.1, 2.0));
    assert!((d[(0, 0)] - 0.0468).abs() < 1e-12);
    assert_eq!(d[(0, 1)], 0.013);
    assert_eq!(d[(1, 0)], 0.013);
    assert_eq!(d[(1, 1)], 0.013);
    assert!((p.m_bar() - 0.213).abs() < 1e-12);
}

fn check_spd(p: &dyn Plant) {
    for i in 0..=72 {
        for j in 0..=12 {
            let q = Vector2::new(j as f64 * 0.5 - 3.0, i as f64 * PI / 36.0 - PI);
            let d = p.mass_matrix(&q);
            assert_eq!(d[(0, 1)], d[(1, 0)], "symmetric at {q:?}");
            let det = d[(0, 0)] * d[(1, 1)] - d[(0, 1)] * d[(1, 0)];
            assert!(d[(0, 0)] > 0.0 && det > 0.0, "positive definite at {q:?}");
            assert!(d.cholesky().is_some());
        }
    }
}

#[test]
fn mass_matrix_symmetric_positive_definite() {
    check_spd(&gymnast());
    check_spd(&iwip());
}

#[test]
fn gravity_is_gradient_of_potential() {
    let h = 1e-6;
    for p in [&gymnast() as &dyn Plant, &iwip()] {
        for &(a, b) in &[(0.3, -1.2), (2.5, 0.7), (-3.0, 2.9)] {
            let q = Vector2::new(a, b);
            let g = p.gravity(&q);
            let dv0 = (p.potential_energy(&Vector2::new(a + h, b))
                - p.potential_energy(&Vector2::new(a - h, b)))
                / (2.0 * h);
            let dv1 = (p.potential_energy(&Vector2::new(a, b + h))
                - p.potential_energy(&Vector2::new(a, b - h)))
                / (2.0 * h);
            assert!((g[0] - dv0).abs() < 1e-7 && (g[1] - dv1).abs() < 1e-7);
        }
    }
}

/// Max |E(t) − E(0)| over a zero-torque run.
fn drift<P: Plant + Clone>(p: &P, s0: State, t_end: f64, dt: f64) -> f64 {
    let mut sim = Sim::new(p.clone(), s0, dt);
    let e0 = sim.energy();
    let mut worst: f64 = 0.0;
    let mut k = 0;
    while sim.t < t_end - 1e-9 {
        k += 1;
        sim.advance_to(k as f64 * 0.01, 0.0, 0.0);
        worst = worst.max((sim.energy() - e0).abs());
    }
    assert!(sim.state.is_finite());
    worst
}

const DRIFT_LIMIT_J: f64 = 1e-5;

#[test]
fn gymnast_energy_drift_20s_at_10khz() {
    let p = gymnast();
    let states = [
        ([0.19, 0.0], [0.0, 0.0]),
        ([PI / 2.0, 0.5], [0.0, 0.0]),
        ([3.0, -1.0], [1.0, -2.0]),
        ([PI - 0.01, 0.0], [0.0, 0.0]),
        ([0.0, 0.0], [8.0, -12.0]),
        ([1.0, 2.5], [-6.0, 10.0]),
    ];
    assert_energy_kept("gymnast", &p, &states);
}

#[test]
fn iwip_energy_drift_20s_at_10khz() {
    let p = iwip();
    let states = [
        ([0.16, 0.0], [0.0, 0.0]),
        ([1.0, 0.0], [0.0, 50.0]),
        ([3.0, 1.0], [-2.0, -100.0]),
        ([0.001, 0.0], [5.0, 0.0]),
    ];
    assert_energy_kept("iwip", &p, &states);
}

/// Energy drifts less than [`DRIFT_LIMIT_J`] over 20 s at 10 kHz from each of `states` (q, q̇)
/// of the frictionless plant `p` (`name` in the output).
fn assert_energy_kept<P: Plant + Clone>(name: &str, p: &P, states: &[([f64; 2], [f64; 2])]) {
    for &(q, qd) in states {
        let s = State::new(Vector2::from(q), Vector2::from(qd));
        let d = drift(p, s, 20.0, 1e-4);
        println!(
            "{name} energy drift q={q:?} qd={qd:?} E0={:.4} J: {d:.3e} J",
            p.energy(&s.q, &s.qd)
        );
        assert!(d < DRIFT_LIMIT_J, "drift {d} J from {q:?} {qd:?}");
    }
}

#[test]
fn friction_dissipates() {
    let par = GymnastParams {
        friction: JointFriction {
            passive_coulomb_nm: 0.01,
            passive_viscous_nm_s: 0.002,
            active_coulomb_nm: 0.02,
            active_viscous_nm_s: 0.005,
        },
        ..GymnastParams::default()
    };
    let p = Gymnast::new(par);
    let mut sim = Sim::new(
        p,
        State::new(Vector2::new(1.0, 0.5), Vector2::zeros()),
        1e-4,
    );
    let mut last = sim.energy();
    for k in 1..=200 {
        sim.advance_to(k as f64 * 0.05, 0.0, 0.0);
        let e = sim.energy();
        assert!(e <= last + 1e-9, "energy rose {last} -> {e}");
        last = e;
    }
}

/// Central finite differences of the nonlinear dynamics at (q0, 0) with the holding torque.
fn fd_linearisation(p: &dyn Plant, q0: Vector2<f64>) -> (Matrix4<f64>, Vector4<f64>) {
    let u0 = p.gravity(&q0)[1];
    let f = |x: &Vector4<f64>, u: f64| -> Vector4<f64> {
        let q = Vector2::new(x[0], x[1]) + q0;
        let qd = Vector2::new(x[2], x[3]);
        let qdd = p.dynamics(&q, &qd, u0 + u, 0.0);
        Vector4::new(qd[0], qd[1], qdd[0], qdd[1])
    };
    let h = 1e-6;
    let mut a = Matrix4::zeros();
    for j in 0..4 {
        let mut e = Vector4::zeros();
        e[j] = h;
        let col = (f(&e, 0.0) - f(&-e, 0.0)) / (2.0 * h);
        a.set_column(j, &col);
    }
    let b = (f(&Vector4::zeros(), h) - f(&Vector4::zeros(), -h)) / (2.0 * h);
    (a, b)
}

fn assert_close(a: &Matrix4<f64>, b: &Matrix4<f64>, what: &str) {
    let scale = a.amax().max(1.0);
    let err = (a - b).amax();
    assert!(err < 1e-6 * scale, "{what}: max error {err}\n{a}\n{b}");
}

#[test]
fn linearisation_matches_finite_differences() {
    let viscous = JointFriction {
        passive_viscous_nm_s: 0.003,
        active_viscous_nm_s: 0.01,
        ..JointFriction::default()
    };
    let g0 = gymnast();
    let g1 = Gymnast::new(GymnastParams {
        friction: viscous,
        ..GymnastParams::default()
    });
    let i0 = iwip();
    let i1 = Iwip::new(IwipParams {
        friction: viscous,
        ..IwipParams::default()
    });
    for (name, p) in [
        ("gymnast", &g0 as &dyn Plant),
        ("gymnast+viscous", &g1),
        ("iwip", &i0),
        ("iwip+viscous", &i1),
    ] {
        let (a, b) = p.linearize();
        let (fa, fb) = fd_linearisation(p, p.upright());
        assert_close(&a, &fa, name);
        assert!(
            (b - fb).amax() < 1e-6 * b.amax().max(1.0),
            "{name}: B {b} vs {fb}"
        );
    }
    // Other equilibria: the gymnast hanging down, and a held bent configuration.
    let down = Vector2::new(0.0, 0.0);
    let (a, _) = g1.linearize_about(&down);
    assert_close(&a, &fd_linearisation(&g1, down).0, "gymnast hanging");
    // θ + φ = π with ψ1 = 0: sin θ (m1 l1 + m2 L1) g = 0 → θ = 0, φ = π (link 2 up, held).
    let bent = Vector2::new(0.0, PI);
    let (a, b) = g1.linearize_about(&bent);
    let (fa, fb) = fd_linearisation(&g1, bent);
    assert_close(&a, &fa, "gymnast bent");
    assert!((b - fb).amax() < 1e-6 * b.amax().max(1.0));
}

#[test]
fn iwip_linearisation_by_hand() {
    let p = iwip();
    let (a, b) = p.linearize();
    let w2 = p.m_bar() * 9.8 / (p.d11() - p.i2());
    assert!((a[(2, 0)] - w2).abs() < 1e-9);
    assert!((a[(3, 0)] + w2).abs() < 1e-9);
    assert!((b[2] + 1.0 / (p.d11() - p.i2())).abs() < 1e-9);
    assert!((b[3] - p.d11() / (p.i2() * (p.d11() - p.i2()))).abs() < 1e-6);
}

fn eigen_report(name: &str, p: &dyn Plant) -> Vec<(f64, f64)> {
    let (a, b) = p.linearize();
    let ev = a.complex_eigenvalues();
    let mut v: Vec<(f64, f64)> = ev.iter().map(|c| (c.re, c.im)).collect();
    v.sort_by(|x, y| x.0.total_cmp(&y.0));
    println!("{name}: A at the top =\n{a}B = {b}open-loop eigenvalues: {v:?}");
    v
}

#[test]
fn open_loop_eigenvalues_at_the_top() {
    let g = eigen_report("gymnast", &gymnast());
    // Both links up with the hip free: two real ± pairs (the report lists −12.06, −5.05, 10.64,
    // 5.01; this model gives ±10.55, ±4.80 — docs/CONTROL.md: the report used other inertias).
    assert_eq!(g.iter().filter(|e| e.0 > 1e-9).count(), 2);
    assert!(g.iter().all(|e| e.1.abs() < 1e-9));
    assert!((g[3].0 - 10.5526).abs() < 1e-3 && (g[2].0 - 4.8028).abs() < 1e-3);
    let i = eigen_report("iwip", &iwip());
    let w = (0.213 * 9.8 / (0.0468 - 0.013_f64)).sqrt();
    assert!((i[3].0 - w).abs() < 1e-6 && (i[0].0 + w).abs() < 1e-6);
}
