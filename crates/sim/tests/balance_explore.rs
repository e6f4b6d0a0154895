//! Exploration (ignored): balance quality over seeds with `BAL_SETS="key=value;..."`.
use nalgebra::Vector2;
use rig_bus::msg::{Command, Measurement, State as BusState};
use rig_controller::Controller;
use rig_estimator::Estimator;
use rig_model::sim::State;
use rig_sim::closed_loop::Options;
use rig_sim::{ControlLaw, StateEstimator};
use std::f64::consts::PI;
use std::io::Write;

struct Est(Estimator);
impl StateEstimator for Est {
    fn reset(&mut self) {
        self.0.reset();
    }
    fn step(&mut self, m: &Measurement) -> BusState {
        self.0.step(m)
    }
}
struct Law(Controller);
impl ControlLaw for Law {
    fn reset(&mut self) {
        self.0.reset();
    }
    fn step(&mut self, s: &BusState) -> Command {
        self.0.step(s)
    }
}

#[test]
#[ignore]
fn explore_balance() {
    let sets: Vec<(String, String)> = std::env::var("BAL_SETS")
        .unwrap_or_default()
        .split(';')
        .filter(|s| !s.trim().is_empty())
        .map(|s| rig_model::config::parse_set(s).unwrap())
        .collect();
    let (_, rig) =
        rig_model::config::with_overrides(rig_model::config::GYMNAST_TOML, &sets).unwrap();
    let seeds: u64 = std::env::var("BAL_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(8);
    let noise: f64 = std::env::var("BAL_NOISE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(-1.0);
    let dump = std::env::var("BAL_DUMP").ok();
    let mut worsts = vec![];
    if let (
        rig_model::config::PlantConfig::Gymnast(p),
        rig_model::config::ControllerConfig::Gymnast(c),
    ) = (&rig.plant, &rig.controller)
    {
        let d = rig_controller::gymnast::BalanceDesign::new(
            &rig_model::Gymnast::new(*p),
            &c.balance,
            rig.safety.torque_limit_nm,
        )
        .unwrap();
        println!(
            "K {} {} {} {} phi_per_nm {}",
            d.k[0], d.k[1], d.k[2], d.k[3], d.phi_per_nm
        );
    }
    let robust: f64 = std::env::var("BAL_ROBUST")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.0);
    for seed in 1..=seeds {
        let mut rig = if robust > 0.0 {
            perturbed(&rig, seed, robust)
        } else {
            rig.clone()
        };
        if noise >= 0.0 {
            rig.sensors.passive_pot.noise_std_counts = noise;
        }
        let start = State::new(
            Vector2::new(183.6f64.to_radians(), (-9.0f64).to_radians()),
            Vector2::zeros(),
        );
        let mut o = Options::board(&rig, start, 10.0);
        o.seed = seed;
        if std::env::var("BAL_NODUTYQ").is_ok() {
            o.quantise_duty = false;
        }
        if std::env::var("BAL_NOFRIC").is_ok() {
            o.plant = Some(rig.plant_model());
        }
        if std::env::var("BAL_IDEAL").is_ok() {
            o.feedback = rig_sim::closed_loop::Feedback::Ideal;
        }
        let mut est = Est(Estimator::from_rig(&rig).unwrap());
        let mut law = Law(Controller::from_rig(&rig).unwrap());
        let tr = rig_sim::closed_loop::run(&rig, &o, &mut est, &mut law).unwrap();
        let err = |s: &rig_sim::trace::Sample| rig_model::calibration::wrap_pi(s.truth.q[0] - PI);
        let worst = tr
            .samples
            .iter()
            .filter(|s| s.t >= 1.0)
            .map(|s| err(s).abs())
            .fold(0.0, f64::max);
        let tw = tr
            .samples
            .iter()
            .filter(|s| s.t >= 1.0)
            .fold((0.0, 0.0), |a, s| {
                if err(s).abs() > a.0 {
                    (err(s).abs(), s.t)
                } else {
                    a
                }
            })
            .1;
        let late: Vec<&rig_sim::trace::Sample> = tr.samples.iter().filter(|s| s.t >= 2.0).collect();
        let n = late.len() as f64;
        let rms = (late.iter().map(|s| err(s).powi(2)).sum::<f64>() / n).sqrt();
        let mp = late.iter().map(|s| s.truth.q[1]).sum::<f64>() / n;
        let sp = (late
            .iter()
            .map(|s| (s.truth.q[1] - mp).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let tmax = tr.max_abs_tau_after(0.5);
        println!(
            "seed {seed}: worst {:.3} deg, rms {:.3} deg, sigma phi {:.4} rad, max tau after 0.5 s {:.2}, at {tw:.2} s",
            worst.to_degrees(),
            rms.to_degrees(),
            sp,
            tmax
        );
        worsts.push(worst.to_degrees());
        if let (Some(d), 1) = (&dump, seed) {
            let mut f = std::fs::File::create(d).unwrap();
            writeln!(f, "t,th,ph,thd,phd,tau,s0,s1,s2,s3,s4,s5,mode").unwrap();
            for s in &tr.samples {
                writeln!(
                    f,
                    "{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    s.t,
                    err(s),
                    s.truth.q[1],
                    s.truth.qd[0],
                    s.truth.qd[1],
                    s.tau,
                    s.signals[0],
                    s.signals[1],
                    s.signals[2],
                    s.signals[3],
                    s.signals[4],
                    s.signals[5],
                    s.mode
                )
                .unwrap();
            }
        }
    }
    worsts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "SUMMARY worst {:.3} median {:.3} deg",
        worsts[worsts.len() - 1],
        0.5 * (worsts[(worsts.len() - 1) / 2] + worsts[worsts.len() / 2])
    );
}

/// `rig scenario gymnast-robust`'s plant `seed` at `pct` percent (crates/harness/src/robust.rs).
fn perturbed(base: &rig_model::config::RigFile, seed: u64, pct: f64) -> rig_model::config::RigFile {
    use rand::{Rng, SeedableRng};
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5EED);
    let mut u = || rng.random_range(-1.0..=1.0);
    let p = pct / 100.0;
    let body: Vec<f64> = (0..8).map(|_| 1.0 + p * u()).collect();
    let motor = 1.0 + p * u();
    let mut fr = [0.0; 4];
    for f in &mut fr {
        *f = 0.5 + 1.5 * 0.5 * (u() + 1.0);
    }
    let pot = 3.0 * u();
    let mut rig = base.clone();
    let mut plant = base.simulated_plant_config().unwrap();
    if let rig_model::config::PlantConfig::Gymnast(g) = &mut plant {
        g.link1_length_m *= body[0];
        g.link1_com_m *= body[1];
        g.link1_mass_kg *= body[2];
        g.link1_inertia_kg_m2 *= body[3];
        g.link2_length_m *= body[4];
        g.link2_com_m = (g.link2_com_m * body[5]).min(g.link2_length_m);
        g.link2_mass_kg *= body[6];
        g.link2_inertia_kg_m2 *= body[7];
        g.friction.passive_coulomb_nm *= fr[0];
        g.friction.passive_viscous_nm_s *= fr[1];
        g.friction.active_coulomb_nm *= fr[2];
        g.friction.active_viscous_nm_s *= fr[3];
    }
    rig.set_simulated_plant(&plant).unwrap();
    let mut m = base.simulated_motor_config().unwrap();
    m.stall_torque_nm *= motor;
    m.torque_constant_nm_per_a *= motor;
    rig.set_simulated_motor(&m).unwrap();
    rig.simulation.passive_pot_zero_error_counts += pot;
    rig
}
