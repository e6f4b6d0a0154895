//! The fitter on synthetic swings from `rig_model::sim` with known friction, sampled and
//! quantised as the board does (12-bit pot with noise, 896-edge encoder, 250 Hz).

use super::*;
use rig_model::sim::{Sim, State};
use rig_model::{Gymnast, GymnastParams, JointFriction};

/// Sensor resolution of the default gymnast rig: pot counts and encoder edges per revolution.
const POT_COUNTS: f64 = 4096.0;
const ENCODER_EDGES: f64 = 896.0;
const PERIOD_S: f64 = 0.004;

fn gymnast(friction: JointFriction) -> Gymnast {
    Gymnast::new(GymnastParams {
        friction,
        ..GymnastParams::default()
    })
}

fn friction(pc: f64, pv: f64, ac: f64, av: f64) -> JointFriction {
    JointFriction {
        passive_coulomb_nm: pc,
        passive_viscous_nm_s: pv,
        active_coulomb_nm: ac,
        active_viscous_nm_s: av,
    }
}

/// Gaussian noise from a xorshift generator (Box–Muller), repeatable.
struct Noise(u64);
impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn gauss(&mut self, std: f64) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A free swing: released at rest from `theta0`, `seconds` long, sampled every 4 ms. Returns
/// (t, measured theta, measured phi, true theta, true phi).
struct Data {
    t: Vec<f64>,
    theta: Vec<f64>,
    phi: Vec<f64>,
    true_theta: Vec<f64>,
    true_phi: Vec<f64>,
}

impl Data {
    fn measured(&self) -> Swing<'_> {
        Swing {
            t_s: &self.t,
            theta_rad: &self.theta,
            phi_rad: &self.phi,
        }
    }
    fn truth(&self) -> Swing<'_> {
        Swing {
            t_s: &self.t,
            theta_rad: &self.true_theta,
            phi_rad: &self.true_phi,
        }
    }
}

fn free_swing(plant: Gymnast, theta0: f64, seconds: f64, pot_noise_counts: f64) -> Data {
    free_swing_seeded(
        plant,
        theta0,
        seconds,
        pot_noise_counts,
        0x2545_f491_4f6c_dd1d,
    )
}

fn free_swing_seeded(
    plant: Gymnast,
    theta0: f64,
    seconds: f64,
    pot_noise_counts: f64,
    seed: u64,
) -> Data {
    let mut sim = Sim::new(
        plant,
        State::new(Vector2::new(theta0, 0.0), Vector2::zeros()),
        1e-4,
    );
    let mut noise = Noise(seed);
    let pot = std::f64::consts::TAU / POT_COUNTS;
    let enc = std::f64::consts::TAU / ENCODER_EDGES;
    let mut d = Data {
        t: vec![],
        theta: vec![],
        phi: vec![],
        true_theta: vec![],
        true_phi: vec![],
    };
    let n = (seconds / PERIOD_S).round() as usize;
    for k in 0..=n {
        let t = k as f64 * PERIOD_S;
        sim.advance_to(t, 0.0, 0.0);
        let q = sim.state.q;
        d.t.push(t);
        d.true_theta.push(q[0]);
        d.true_phi.push(q[1]);
        d.theta
            .push((q[0] / pot + noise.gauss(pot_noise_counts)).round() * pot);
        d.phi.push((q[1] / enc).floor() * enc);
    }
    d
}

fn within(est: &Estimate, truth: f64, rel: f64) -> bool {
    (est.value - truth).abs() <= rel * truth.abs()
}

#[test]
fn the_momentum_balance_is_the_passive_row_of_the_equation_of_motion() {
    // d/dt (D11 θ̇ + D12 φ̇) = D11 θ̈ + D12 φ̈ + h1 where ∂T/∂θ = 0: checked by a central
    // difference along a trajectory.
    let g = gymnast(JointFriction::default());
    let mut sim = Sim::new(
        g,
        State::new(Vector2::new(0.7, -0.4), Vector2::new(1.5, 3.0)),
        1e-5,
    );
    sim.advance_to(0.3, 0.4, 0.0);
    let p1 = |s: &State| (g.mass_matrix(&s.q) * s.qd)[0];
    let h = 1e-5;
    let mut a = sim.clone();
    a.advance_to(sim.t + h, 0.4, 0.0);
    let mut b = sim.clone();
    b.advance_to(sim.t + 2.0 * h, 0.4, 0.0);
    let s = sim.state;
    let dp1 = (-3.0 * p1(&s) + 4.0 * p1(&a.state) - p1(&b.state)) / (2.0 * h);
    let qdd = g.dynamics(&s.q, &s.qd, 0.4, 0.0);
    let row = (g.mass_matrix(&s.q) * qdd)[0] + g.bias(&s.q, &s.qd)[0];
    assert!(
        (dp1 - row).abs() < 1e-6 * row.abs().max(1.0),
        "{dp1} vs {row}"
    );
}

#[test]
fn smoothing_is_exact_for_a_cubic_and_survives_a_gap() {
    let mut t: Vec<f64> = (0..200).map(|k| k as f64 * PERIOD_S).collect();
    t.drain(100..110); // ten missed frames
    let f = |x: f64| 0.3 + 2.0 * x - 1.5 * x * x + 0.7 * x * x * x;
    let df = |x: f64| 2.0 - 3.0 * x + 2.1 * x * x;
    let theta: Vec<f64> = t.iter().map(|&x| f(x)).collect();
    let phi: Vec<f64> = t.iter().map(|&x| -f(x)).collect();
    let sm = smooth(
        &Swing {
            t_s: &t,
            theta_rad: &theta,
            phi_rad: &phi,
        },
        0.06,
    )
    .unwrap();
    let mut valid = 0;
    for (k, &x) in t.iter().enumerate() {
        if sm.theta_dot[k].is_finite() {
            valid += 1;
            assert!((sm.theta[k] - f(x)).abs() < 1e-9);
            assert!((sm.theta_dot[k] - df(x)).abs() < 1e-8);
            assert!((sm.phi_dot[k] + df(x)).abs() < 1e-8);
        }
    }
    // The ends have too thin a neighbourhood; the fit spans the 40 ms gap.
    assert!(valid > 150 && valid < 190, "{valid}");
    assert!(sm.theta_dot[0].is_nan() && sm.theta_dot[189].is_nan());
}

#[test]
fn recovers_known_friction_from_quantised_noisy_angles() {
    // The simulator's bar and hip friction (rigs/gymnast.toml), a stickier hip, and mostly
    // viscous or mostly Coulomb bars. `tight`: both within 10 % (from 1 rad, where the
    // viscous part is not a small share of the loss), with an uncertainty under 15 %.
    for ((pc, pv, ac, av), theta0, tight) in [
        ((0.005, 0.001, 0.015, 0.0005), 1.0, true),
        ((0.005, 0.001, 0.015, 0.0005), 0.5, false),
        ((0.01, 0.002, 0.03, 0.001), 1.0, true),
        ((0.01, 0.002, 0.1, 0.01), 1.0, false),
        ((0.003, 0.004, 0.03, 0.001), 1.0, false),
        ((0.02, 0.0005, 0.03, 0.001), 1.0, false),
    ] {
        let plant = gymnast(friction(pc, pv, ac, av));
        let data = free_swing(plant, theta0, 150.0, 0.5);
        // The fit uses the nominal model, which has no friction (as the rig file's [plant]).
        let nominal = gymnast(JointFriction::default());
        let fit = fit_passive_friction(&nominal, &data.measured(), &Options::default()).unwrap();
        let (c, b) = (fit.coulomb_nm, fit.viscous_nm_s);
        eprintln!(
            "theta0 {theta0}, true c {pc} b {pv} (hip {ac} {av}): c {:.5} ± {:.5} (ols {:.5}), \
             b {:.6} ± {:.6} (ols {:.6}), offset {:.5} ± {:.5}, {} windows of {:.2} s \
             ({} still), rms {:.4} N·m",
            c.value,
            c.std,
            fit.ols_std.0,
            b.value,
            b.std,
            fit.ols_std.1,
            fit.offset_nm.value,
            fit.offset_nm.std,
            fit.windows,
            fit.window_s,
            fit.windows_left_out,
            fit.residual_rms_nm
        );
        // The uncertainty is honest: the error within 3σ.
        assert!((c.value - pc).abs() < 3.0 * c.std, "{c:?} vs {pc}");
        assert!((b.value - pv).abs() < 3.0 * b.std, "{b:?} vs {pv}");
        if tight {
            assert!(
                within(&c, pc, 0.1) && c.std < 0.15 * pc,
                "Coulomb {c:?} vs {pc}"
            );
            assert!(
                within(&b, pv, 0.1) && b.std < 0.15 * pv,
                "viscous {b:?} vs {pv}"
            );
        }
    }
}

#[test]
fn frequency_matches_the_true_swing_and_the_linearised_model() {
    let plant = gymnast(friction(0.01, 0.002, 0.03, 0.001));
    let data = free_swing(plant, 1.0, 40.0, 0.5);
    let opts = Options::default();
    let measured = natural_frequency(&data.measured(), &opts).unwrap();
    let truth = natural_frequency(&data.truth(), &opts).unwrap();
    let model = model_frequencies(&gymnast(JointFriction::default()), &Vector2::zeros()).unwrap();
    eprintln!(
        "measured {:.4} ± {:.4} Hz ({} half swings up to {:.3} rad), truth {:.4} Hz; \
         model locked {:.4} Hz, free {:.4} / {:.4} Hz",
        measured.hz.value,
        measured.hz.std,
        measured.half_swings,
        measured.amplitude_rad,
        truth.hz.value,
        model.locked_hz,
        model.free_hz[0],
        model.free_hz[1]
    );
    assert!(measured.small_amplitude);
    let (f, sd) = (measured.hz.value, measured.hz.std);
    assert!(sd > 0.0 && sd < 0.01 * f, "{sd}");
    assert!(
        (f - truth.hz.value).abs() < 2.0 * sd,
        "{f} vs {}",
        truth.hz.value
    );
    // The hip's Coulomb friction holds it part of the time: between the double pendulum's slow
    // mode and the rigid pendulum.
    assert!(
        f > model.free_hz[0] - 2.0 * sd && f < model.locked_hz + 2.0 * sd,
        "{f}"
    );
}

#[test]
fn a_frictionless_swing_gives_zero_within_its_uncertainty() {
    let data = free_swing(gymnast(JointFriction::default()), 0.5, 30.0, 0.5);
    let fit = fit_passive_friction(
        &gymnast(JointFriction::default()),
        &data.measured(),
        &Options::default(),
    );
    // Without friction the amplitude never changes: Coulomb and viscous cannot be told apart.
    // Either the fit says so, or both come out near zero.
    match fit {
        Err(e) => assert!(e.contains("Coulomb"), "{e}"),
        Ok(f) => {
            assert!(
                f.coulomb_nm.value.abs() < 3.0 * f.coulomb_nm.std + 1e-3,
                "{f:?}"
            );
            assert!(
                f.viscous_nm_s.value.abs() < 3.0 * f.viscous_nm_s.std + 1e-4,
                "{f:?}"
            );
        }
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let opts = Options::default();
    let nominal = gymnast(JointFriction::default());
    let empty = Swing {
        t_s: &[],
        theta_rad: &[],
        phi_rad: &[],
    };
    assert!(fit_passive_friction(&nominal, &empty, &opts).is_err());
    assert!(natural_frequency(&empty, &opts).is_err());
    let t = [0.0, 0.004, 0.004];
    let x = [0.0; 3];
    let e = fit_passive_friction(
        &nominal,
        &Swing {
            t_s: &t,
            theta_rad: &x,
            phi_rad: &x,
        },
        &opts,
    )
    .unwrap_err();
    assert!(e.contains("increase"), "{e}");
    let nan = [0.0, f64::NAN, 0.0];
    let t = [0.0, 0.004, 0.008];
    assert!(fit_passive_friction(
        &nominal,
        &Swing {
            t_s: &t,
            theta_rad: &nan,
            phi_rad: &x,
        },
        &opts,
    )
    .unwrap_err()
    .contains("not finite"));
    let short = [0.0; 2];
    assert!(fit_passive_friction(
        &nominal,
        &Swing {
            t_s: &t,
            theta_rad: &short,
            phi_rad: &x,
        },
        &opts,
    )
    .unwrap_err()
    .contains("lengths"));
    // A pendulum at rest: too little motion, said so.
    let data = free_swing(gymnast(friction(0.01, 0.002, 0.05, 0.01)), 0.0, 10.0, 0.5);
    let e = fit_passive_friction(&nominal, &data.measured(), &opts).unwrap_err();
    assert!(e.contains("too little motion"), "{e}");
    let e = natural_frequency(&data.measured(), &opts).unwrap_err();
    assert!(e.contains("too little free motion"), "{e}");
}

#[test]
fn the_upright_is_no_rest_for_a_frequency() {
    let g = gymnast(JointFriction::default());
    assert!(model_frequencies(&g, &g.upright()).is_none());
}

#[test]
fn releases_again_after_a_jump_add_up() {
    // Two releases in one log, the plant put back at 1 rad in one frame between them (as `rig
    // sim reset` does): no window or rate spans the jump, and the second release adds to the
    // first.
    let plant = gymnast(friction(0.005, 0.001, 0.015, 0.0005));
    let one = free_swing(plant, 1.0, 120.0, 0.5);
    let two = free_swing_seeded(plant, 1.0, 120.0, 0.5, 99);
    let t_end = one.t.last().copied().unwrap();
    let t: Vec<f64> = one
        .t
        .iter()
        .copied()
        .chain(two.t.iter().map(|x| x + t_end + PERIOD_S))
        .collect();
    let theta: Vec<f64> = one.theta.iter().chain(&two.theta).copied().collect();
    let phi: Vec<f64> = one.phi.iter().chain(&two.phi).copied().collect();
    let both = Swing {
        t_s: &t,
        theta_rad: &theta,
        phi_rad: &phi,
    };
    let nominal = gymnast(JointFriction::default());
    let opts = Options::default();
    let f1 = fit_passive_friction(&nominal, &one.measured(), &opts).unwrap();
    let f2 = fit_passive_friction(&nominal, &both, &opts).unwrap();
    eprintln!(
        "one: {:?} {:?}\nboth: {:?} {:?}",
        f1.coulomb_nm, f1.viscous_nm_s, f2.coulomb_nm, f2.viscous_nm_s
    );
    assert!(f2.windows > f1.windows + f1.windows / 2);
    assert!((f2.coulomb_nm.value - 0.005).abs() < 3.0 * f2.coulomb_nm.std);
    assert!((f2.viscous_nm_s.value - 0.001).abs() < 3.0 * f2.viscous_nm_s.std);
    assert!(f2.viscous_nm_s.std < f1.viscous_nm_s.std);
}
