//! `rig scenario gymnast-robust` and `rig scenario iwip-robust`: the controllers, with the
//! rig file's nominal model, against seeded plants that are not that model.
//!
//! Each plant `k` (seeds `--first-plant` …, 20 by default) is the rig file's simulated plant
//! with every body parameter (masses, lengths, centres of mass, inertias) and the motor's torque
//! constant (stall torque and torque per ampere together) scaled by `1 + p·u`, `u` uniform in
//! [−1, 1] and `p` the perturbation (`--perturb`, 15 % by default); each friction value of the
//! simulated plant scaled by a factor uniform in [0.5, 2]; and the pot's zero read `u · 3`
//! counts off. The estimators and controllers keep `[plant]` and `[motor]`: nothing tells
//! them. The sensor noise seed is the plant's seed, and a gymnast plant starts from
//! [`SWEEP_STARTS`]`[(k − 1) % 20]`.
//!
//! Targets, per plant, through the whole stack in lock-step:
//! * gymnast: swing-up captured by 20 s and held to the end (40 s), |θ − π| ≤ 5° from 1 s after
//!   the capture, |τ| ≤ 3.823 N·m throughout (as commanded: duty × the nominal stall torque);
//! * IWIP: the `iwip-push` targets (recovered within 3 s of release and of each of the three
//!   pushes, never at the ±0.2 rad stops, |τ| ≤ 3.823 N·m).
//!
//! `--to-failure` raises the perturbation in 5-point steps from `--perturb` until a plant misses
//! a target (at most 60 %), and reports the largest perturbation every plant survived.

use super::{run_stack, score, spec, ScenarioOptions, Spec, SWEEP_STARTS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rig_bus::msg::ControllerMode;
use rig_model::config::PlantConfig;
use rig_model::RigFile;
use rig_sim::Trace;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::time::Instant;

/// The gymnast's robustness scenario.
pub const GYMNAST: &str = "gymnast-robust";
/// The IWIP's robustness scenario.
pub const IWIP: &str = "iwip-robust";

/// Default number of plants.
const PLANTS: u32 = 20;
/// Default perturbation of the body and motor parameters, percent.
const PERTURB_PCT: f64 = 15.0;
/// Largest pot zero error, counts.
const POT_ZERO_COUNTS: f64 = 3.0;
/// Friction factors are drawn from this range.
const FRICTION_FACTOR: (f64, f64) = (0.5, 2.0);
/// The gymnast's run, its capture deadline and the balance tolerance after capture.
const GYMNAST_SECONDS: f64 = 40.0;
const CAPTURE_BY_S: f64 = 20.0;
const BALANCE_TOL_DEG: f64 = 5.0;
/// `--to-failure`'s step and ceiling, percent.
const STEP_PCT: f64 = 5.0;
const MAX_PCT: f64 = 60.0;

/// The robustness scenarios' own flags.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RobustArgs {
    /// gymnast-robust, iwip-robust: number of seeded plants (default 20).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub plants: Option<u32>,
    /// gymnast-robust, iwip-robust: the first plant's seed (default 1).
    #[arg(long, value_name = "SEED")]
    pub first_plant: Option<u64>,
    /// gymnast-robust, iwip-robust: body and motor parameters perturbed by up to this, percent
    /// (default 15).
    #[arg(long, value_name = "PCT", value_parser = percent)]
    pub perturb: Option<f64>,
    /// gymnast-robust, iwip-robust: raise --perturb in 5-point steps until a plant misses a
    /// target, and report the largest perturbation survived.
    #[arg(long)]
    pub to_failure: bool,
    /// gymnast-robust, iwip-robust: write each plant's rig file here (plant-SEED.toml), to rerun
    /// one with `rig scenario gymnast-swingup --rig DIR/plant-SEED.toml`.
    #[arg(long, value_name = "DIR")]
    pub save_rigs: Option<std::path::PathBuf>,
}

fn percent(text: &str) -> Result<f64, String> {
    let v = rig_bus::args::positive(text)?;
    if v >= 90.0 {
        return Err(format!(
            "must be < 90 (a parameter scaled by 1 - {v} % is not a body), got {text}"
        ));
    }
    Ok(v)
}

/// True for the two robustness scenarios' names.
pub fn is_robust(name: &str) -> bool {
    name == GYMNAST || name == IWIP
}

/// How plant `seed` differs from the rig file's simulated plant.
#[derive(Debug, Clone, PartialEq)]
pub struct Perturbation {
    /// The plant's seed.
    pub seed: u64,
    /// Body parameter name and its factor, in the `[plant]` key order.
    pub body: Vec<(&'static str, f64)>,
    /// Factor on the motor's torque constant (and stall torque).
    pub motor: f64,
    /// Factors on passive Coulomb, passive viscous, active Coulomb, active viscous friction.
    pub friction: [f64; 4],
    /// Pot zero error, counts.
    pub pot_zero_counts: f64,
}

impl Perturbation {
    /// The perturbation of plant `seed` at `pct` percent for a rig of `base`'s kind; the same
    /// seed gives the same draws at any `pct` (they are scaled), so `--to-failure` grows the
    /// same plants.
    pub fn draw(base: &RigFile, seed: u64, pct: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5EED);
        let mut u = || rng.random_range(-1.0..=1.0);
        let names: &[&'static str] = match base.plant {
            PlantConfig::Gymnast(_) => &[
                "link1_length",
                "link1_com",
                "link1_mass",
                "link1_inertia",
                "link2_length",
                "link2_com",
                "link2_mass",
                "link2_inertia",
            ],
            PlantConfig::Iwip(_) => &[
                "pendulum_mass",
                "pendulum_com",
                "pendulum_inertia",
                "wheel_mass",
                "wheel_distance",
                "wheel_inertia",
            ],
        };
        let p = pct / 100.0;
        let body = names.iter().map(|n| (*n, 1.0 + p * u())).collect();
        let motor = 1.0 + p * u();
        let (lo, hi) = FRICTION_FACTOR;
        let mut friction = [0.0; 4];
        for f in &mut friction {
            *f = lo + (hi - lo) * 0.5 * (u() + 1.0);
        }
        let pot_zero_counts = POT_ZERO_COUNTS * u();
        Perturbation {
            seed,
            body,
            motor,
            friction,
            pot_zero_counts,
        }
    }

    /// `base` with this plant as its simulated plant, motor and pot, and the plant's noise seed.
    pub fn apply(&self, base: &RigFile) -> Result<RigFile, String> {
        let mut rig = base.clone();
        let f = |name: &str| {
            self.body
                .iter()
                .find(|(n, _)| *n == name)
                .map_or(1.0, |(_, k)| *k)
        };
        let mut plant = base.simulated_plant_config()?;
        let friction = match &mut plant {
            PlantConfig::Gymnast(g) => {
                g.link1_length_m *= f("link1_length");
                g.link1_com_m *= f("link1_com");
                g.link1_mass_kg *= f("link1_mass");
                g.link1_inertia_kg_m2 *= f("link1_inertia");
                g.link2_length_m *= f("link2_length");
                g.link2_com_m = (g.link2_com_m * f("link2_com")).min(g.link2_length_m);
                g.link2_mass_kg *= f("link2_mass");
                g.link2_inertia_kg_m2 *= f("link2_inertia");
                &mut g.friction
            }
            PlantConfig::Iwip(w) => {
                w.pendulum_mass_kg *= f("pendulum_mass");
                w.pendulum_com_m *= f("pendulum_com");
                w.pendulum_inertia_kg_m2 *= f("pendulum_inertia");
                w.wheel_mass_kg *= f("wheel_mass");
                w.wheel_distance_m *= f("wheel_distance");
                w.wheel_inertia_kg_m2 *= f("wheel_inertia");
                &mut w.friction
            }
        };
        friction.passive_coulomb_nm *= self.friction[0];
        friction.passive_viscous_nm_s *= self.friction[1];
        friction.active_coulomb_nm *= self.friction[2];
        friction.active_viscous_nm_s *= self.friction[3];
        rig.set_simulated_plant(&plant)?;
        let mut motor = base.simulated_motor_config()?;
        motor.stall_torque_nm *= self.motor;
        motor.torque_constant_nm_per_a *= self.motor;
        rig.set_simulated_motor(&motor)?;
        rig.simulation.passive_pot_zero_error_counts += self.pot_zero_counts;
        rig.sensors.noise_seed = self.seed;
        rig.validate()
            .map_err(|e| format!("plant {}: perturbed rig file: {e}", self.seed))?;
        Ok(rig)
    }

    /// The largest body or motor change, percent.
    pub fn largest_pct(&self) -> f64 {
        self.body
            .iter()
            .map(|(_, k)| *k)
            .chain([self.motor])
            .map(|k| (k - 1.0).abs() * 100.0)
            .fold(0.0, f64::max)
    }

    /// One line: every factor as a signed percentage.
    pub fn describe(&self) -> String {
        let pct = |k: f64| format!("{:+.1}%", (k - 1.0) * 100.0);
        let mut s = String::new();
        for (n, k) in &self.body {
            let _ = write!(s, "{n} {} ", pct(*k));
        }
        let _ = write!(
            s,
            "motor {}; friction x{:.2}/{:.2}/{:.2}/{:.2}; pot zero {:+.2} counts",
            pct(self.motor),
            self.friction[0],
            self.friction[1],
            self.friction[2],
            self.friction[3],
            self.pot_zero_counts
        );
        s
    }
}

/// One plant's outcome.
struct Outcome {
    passed: bool,
    /// What the line says after the plant.
    summary: String,
    /// The figure the worst case is chosen by (larger is worse): the gymnast's capture time
    /// (∞ if none), the IWIP's max |q1| / stop.
    badness: f64,
}

/// Runs `name` over the plants of `args` and prints one line per plant and the worst case;
/// with `to_failure`, repeats at growing perturbations. Returns whether every plant of the
/// (first) run met its targets.
pub fn run(name: &str, opts: &ScenarioOptions, args: &RobustArgs) -> Result<bool, String> {
    let base_spec = base_spec(name)?;
    let base = super::base_rig(&base_spec, opts)?;
    let plants = args.plants.unwrap_or(PLANTS);
    let first = args.first_plant.unwrap_or(1);
    let mut pct = args.perturb.unwrap_or(PERTURB_PCT);
    let mut survived: Option<f64> = None;
    let wall = Instant::now();
    loop {
        let save = args.save_rigs.as_deref();
        let passed = run_at(name, &base_spec, &base, opts, first, plants, pct, save)?;
        if !args.to_failure {
            return Ok(passed);
        }
        if !passed {
            match survived {
                Some(s) => println!(
                    "to failure: every plant survived {s:.0} %; the first miss at {pct:.0} % ({:.0} s of wall time)",
                    wall.elapsed().as_secs_f64()
                ),
                None => println!(
                    "to failure: a plant missed already at {pct:.0} %, the first perturbation tried"
                ),
            }
            return Ok(survived.is_some_and(|s| s >= args.perturb.unwrap_or(PERTURB_PCT)));
        }
        survived = Some(pct);
        if pct + STEP_PCT > MAX_PCT {
            println!(
                "to failure: every plant survived {pct:.0} %, the largest perturbation tried ({:.0} s of wall time)",
                wall.elapsed().as_secs_f64()
            );
            return Ok(true);
        }
        pct += STEP_PCT;
    }
}

fn base_spec(name: &str) -> Result<Spec, String> {
    let mut s = match name {
        GYMNAST => spec("gymnast-swingup")?,
        IWIP => spec("iwip-push")?,
        other => return Err(format!("{other:?} is not a robustness scenario")),
    };
    if name == GYMNAST {
        s.seconds = GYMNAST_SECONDS;
    }
    Ok(s)
}

#[allow(clippy::too_many_arguments)]
fn run_at(
    name: &str,
    s: &Spec,
    base: &RigFile,
    opts: &ScenarioOptions,
    first: u64,
    plants: u32,
    pct: f64,
    save: Option<&std::path::Path>,
) -> Result<bool, String> {
    println!(
        "{name}: {plants} plants (seeds {first}..={}), body and motor +-{pct:.0} %, friction x{}..{}, pot zero +-{POT_ZERO_COUNTS} counts; the controllers keep the nominal model",
        first + u64::from(plants) - 1,
        FRICTION_FACTOR.0,
        FRICTION_FACTOR.1
    );
    let (mut passed, mut worst): (u32, Option<(f64, String)>) = (0, None);
    let mut failed: Vec<u64> = Vec::new();
    for seed in first..first + u64::from(plants) {
        let p = Perturbation::draw(base, seed, pct);
        let rig = p.apply(base)?;
        if let Some(dir) = save {
            let path = dir.join(format!("plant-{seed}.toml"));
            std::fs::create_dir_all(dir)
                .map_err(|e| e.to_string())
                .and_then(|_| rig.to_toml())
                .and_then(|t| std::fs::write(&path, t).map_err(|e| e.to_string()))
                .map_err(|e| format!("--save-rigs {}: {e}", path.display()))?;
        }
        let mut o = ScenarioOptions {
            rig: Some(rig),
            ..opts.clone()
        };
        if name == GYMNAST && o.initial.is_none() {
            let (theta0, theta_dot0) = SWEEP_STARTS[((seed - 1) % 20) as usize];
            o.initial = Some([theta0, 0.0, theta_dot0, 0.0]);
        }
        let r = run_stack(s, &o, o.estimator, name)?;
        // Torques are scored as the stack commanded them (duty × the nominal stall torque):
        // the truth's is the perturbed motor's, which the supervisor cannot know.
        let mut trace = r.trace;
        for x in &mut trace.samples {
            x.tau /= p.motor;
        }
        let out = if name == GYMNAST {
            score_gymnast(&trace)
        } else {
            score_iwip(s, &trace)
        };
        let line = format!(
            "plant {seed}: {}: {}{}",
            p.describe(),
            out.summary,
            if out.passed { "" } else { "  FAILED" }
        );
        println!("{line}");
        passed += u32::from(out.passed);
        if !out.passed {
            failed.push(seed);
        }
        if worst.as_ref().is_none_or(|(b, _)| out.badness > *b) {
            worst = Some((out.badness, line));
        }
    }
    println!("{name} at +-{pct:.0} %: {passed} of {plants} plants met the targets");
    if !failed.is_empty() {
        println!("  missed: plants {failed:?}");
    }
    if let Some((_, line)) = worst {
        println!("  worst case: {line}");
    }
    Ok(passed == plants)
}

/// The gymnast's targets: captured by [`CAPTURE_BY_S`] and held to the end, within
/// [`BALANCE_TOL_DEG`] from 1 s after the capture, |τ| within the limit.
fn score_gymnast(trace: &Trace) -> Outcome {
    let limit = RigFile::default_gymnast().safety.torque_limit_nm + 1e-9;
    let balance = ControllerMode::Balance as u8;
    let samples = &trace.samples;
    // The last entry into balance: a capture that was lost again does not count.
    let capture = samples
        .iter()
        .rposition(|x| x.mode != balance)
        .map_or(Some(0), |i| (i + 1 < samples.len()).then_some(i + 1))
        .map(|i| samples[i].t);
    let max_tau = trace.max_abs_tau();
    let Some(t_cap) = capture else {
        return Outcome {
            passed: false,
            summary: format!("never captured and held, max |tau| {max_tau:.3} N·m"),
            badness: f64::INFINITY,
        };
    };
    let worst_deg = samples
        .iter()
        .filter(|x| x.t >= t_cap + 1.0)
        .map(|x| {
            rig_model::calibration::wrap_pi(x.truth.q[0] - PI)
                .abs()
                .to_degrees()
        })
        .fold(0.0, f64::max);
    let passed = t_cap <= CAPTURE_BY_S && worst_deg <= BALANCE_TOL_DEG && max_tau <= limit;
    Outcome {
        passed,
        summary: format!(
            "captured at {t_cap:.2} s, worst |theta - pi| {worst_deg:.2} deg from 1 s after, max |tau| {max_tau:.3} N·m"
        ),
        badness: t_cap,
    }
}

/// The IWIP's targets: those of `iwip-push`.
fn score_iwip(s: &Spec, trace: &Trace) -> Outcome {
    let mut text = String::new();
    let passed = score("iwip-push", s, trace, &mut text);
    let max_q1 = trace.max_abs_passive();
    // The slowest recovery the score printed ("after 0.53 s"), for the line.
    let slowest = text
        .lines()
        .filter_map(|l| l.split("after ").nth(1))
        .filter_map(|t| t.trim_end_matches(" s").parse::<f64>().ok())
        .fold(0.0, f64::max);
    // The first missed target names the failure; the count says how many more.
    let misses: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("[FAIL]"))
        .map(|l| l.trim().trim_start_matches("[FAIL] "))
        .collect();
    Outcome {
        passed,
        summary: format!(
            "max |q1| {max_q1:.4} rad, slowest push recovery {slowest:.2} s, max |tau| {:.3} N·m{}",
            trace.max_abs_tau(),
            match misses.as_slice() {
                [] => String::new(),
                [one] => format!(" (missed: {one})"),
                [first, rest @ ..] => format!(" (missed: {first}; and {} more)", rest.len()),
            }
        ),
        badness: max_q1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_repeat_scale_with_the_perturbation_and_stay_in_range() {
        let base = RigFile::default_gymnast();
        let a = Perturbation::draw(&base, 3, 15.0);
        assert_eq!(a, Perturbation::draw(&base, 3, 15.0));
        assert_ne!(a, Perturbation::draw(&base, 4, 15.0));
        let b = Perturbation::draw(&base, 3, 30.0);
        for ((_, ka), (_, kb)) in a.body.iter().zip(&b.body) {
            assert!((ka - 1.0).abs() <= 0.15 + 1e-12);
            assert!(((kb - 1.0) - 2.0 * (ka - 1.0)).abs() < 1e-12);
        }
        assert_eq!(a.friction, b.friction);
        assert!(a.pot_zero_counts.abs() <= 3.0);
        assert!(a.friction.iter().all(|f| (0.5..=2.0).contains(f)));
    }

    #[test]
    fn the_perturbation_reaches_the_simulator_only() {
        use rig_model::Plant;
        for base in [RigFile::default_gymnast(), RigFile::default_iwip()] {
            let p = Perturbation::draw(&base, 7, 15.0);
            let rig = p.apply(&base).unwrap();
            assert_eq!(rig.plant, base.plant, "the model is the nominal one");
            assert_eq!(rig.motor, base.motor);
            assert_ne!(rig.simulated_plant(), base.simulated_plant());
            let k = rig.simulated_motor().stall_torque_nm / base.motor.stall_torque_nm;
            assert!((k - p.motor).abs() < 1e-12);
            let f = rig.simulated_plant().friction().passive_coulomb_nm
                / base.simulated_plant().friction().passive_coulomb_nm;
            assert!((f - p.friction[0]).abs() < 1e-12);
            assert_eq!(
                rig.simulation.passive_pot_zero_error_counts,
                p.pot_zero_counts
            );
            assert_eq!(rig.sensors.noise_seed, 7);
        }
    }
}
