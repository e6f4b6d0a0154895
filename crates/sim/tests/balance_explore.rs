//! Exploration (ignored): balance quality over seeds with `BAL_SETS="key=value;..."`.
mod common;

use common::{balance_start, run, tilt, worst_tilt};
use nalgebra::Vector2;
use rig_model::sim::State;
use rig_sim::closed_loop::Options;
use std::io::Write;

/// The shipped gymnast with the `key=value;...` settings of the environment variable `var`.
fn gymnast_with_sets(var: &str) -> rig_model::config::RigFile {
    let sets: Vec<(String, String)> = std::env::var(var)
        .unwrap_or_default()
        .split(';')
        .filter(|s| !s.trim().is_empty())
        .map(|s| rig_model::config::parse_set(s).unwrap())
        .collect();
    rig_model::config::with_overrides(rig_model::config::GYMNAST_TOML, &sets)
        .unwrap()
        .1
}

/// The number in the environment variable `k`, or `d`.
fn env(k: &str, d: f64) -> f64 {
    std::env::var(k)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(d)
}

/// Writes `samples` to the CSV file `path`, one row a sample, the passive angle as `theta`
/// gives it.
fn dump_csv(
    path: &str,
    samples: &[rig_sim::trace::Sample],
    theta: impl Fn(&rig_sim::trace::Sample) -> f64,
) {
    let mut f = std::fs::File::create(path).unwrap();
    writeln!(f, "t,th,ph,thd,phd,tau,s0,s1,s2,s3,s4,s5,mode").unwrap();
    for x in samples {
        writeln!(
            f,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            x.t,
            theta(x),
            x.truth.q[1],
            x.truth.qd[0],
            x.truth.qd[1],
            x.tau,
            x.signals[0],
            x.signals[1],
            x.signals[2],
            x.signals[3],
            x.signals[4],
            x.signals[5],
            x.mode
        )
        .unwrap();
    }
}

#[test]
#[ignore]
fn explore_balance() {
    let rig = gymnast_with_sets("BAL_SETS");
    let seeds = env("BAL_SEEDS", 8.0) as u64;
    let noise = env("BAL_NOISE", -1.0);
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
    let robust = env("BAL_ROBUST", 0.0);
    for seed in 1..=seeds {
        let mut rig = if robust > 0.0 {
            perturbed(&rig, seed, robust)
        } else {
            rig.clone()
        };
        if noise >= 0.0 {
            rig.sensors.passive_pot.noise_std_counts = noise;
        }
        let mut o = Options::board(&rig, balance_start(), 10.0);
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
        let tr = run(&rig, &o).unwrap();
        let err = tilt;
        let worst = worst_tilt(&tr.samples, 1.0);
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
            dump_csv(d, &tr.samples, err);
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

/// Exploration (ignored): `rig scenario gymnast-robust` in-process. Plants `ROB_FIRST` (1) …
/// (`ROB_PLANTS`, 20) at `ROB_PCT` (15) percent, each from the sweep's start of its seed, 40 s,
/// scored as the scenario scores them (the last capture by 20 s, |θ − π| ≤ 5° from 1 s after,
/// |τ| as commanded ≤ the limit). `ROB_SETS="key=value;..."` changes the rig file;
/// `ROB_DUMP=FILE` writes the first plant's trace.
#[test]
#[ignore]
fn explore_robust_swing_up() {
    let starts = rig_sim::SWEEP_STARTS.to_vec();
    let base = gymnast_with_sets("ROB_SETS");
    let pct = env("ROB_PCT", 15.0);
    let first = env("ROB_FIRST", 1.0) as u64;
    let plants = env("ROB_PLANTS", 20.0) as u64;
    let seconds = env("ROB_SECONDS", 40.0);
    let dump = std::env::var("ROB_DUMP").ok();
    let limit = base.safety.torque_limit_nm + 1e-9;
    let (mut passed, mut caps) = (0, vec![]);
    for seed in first..first + plants {
        let rig = perturbed(&base, seed, pct);
        let motor = rig.simulated_motor().stall_torque_nm / rig.motor.stall_torque_nm;
        let (th0, td0) = starts[((seed - 1) % 20) as usize];
        let start = State::new(Vector2::new(th0, 0.0), Vector2::new(td0, 0.0));
        let mut o = Options::board(&rig, start, seconds);
        o.seed = seed;
        let tr = match run(&rig, &o) {
            Ok(t) => t,
            Err(e) => {
                println!("plant {seed}: {e}");
                continue;
            }
        };
        let bal = rig_bus::msg::ControllerMode::Balance as u8;
        let s = &tr.samples;
        let cap = s
            .iter()
            .rposition(|x| x.mode != bal)
            .map_or(Some(0), |i| (i + 1 < s.len()).then_some(i + 1))
            .map(|i| s[i].t);
        let captures = s
            .windows(2)
            .filter(|w| w[1].mode == bal && w[0].mode != bal)
            .count();
        let max_tau = s.iter().map(|x| (x.tau / motor).abs()).fold(0.0, f64::max);
        let max_de = s
            .iter()
            .filter(|x| x.mode != bal)
            .map(|x| x.signals[0])
            .fold(f64::NEG_INFINITY, f64::max);
        let (ok, line) = match cap {
            Some(tc) => {
                let worst = worst_tilt(s, tc + 1.0).to_degrees();
                caps.push(tc);
                (
                    tc <= 20.0 && worst <= 5.0 && max_tau <= limit,
                    format!("captured at {tc:.2} s, worst {worst:.2} deg"),
                )
            }
            None => (false, "never captured and held".to_string()),
        };
        passed += u32::from(ok);
        println!(
            "plant {seed}: {line}, max |tau| {max_tau:.3}, captures {captures}, max swing-up E-Etop {max_de:.2} J{}",
            if ok { "" } else { "  FAILED" }
        );
        if let (Some(d), true) = (&dump, seed == first) {
            dump_csv(d, s, |x| x.truth.q[0]);
        }
    }
    caps.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "SUMMARY {passed} of {plants} at +-{pct} %; captures {}",
        caps.iter()
            .map(|c| format!("{c:.1}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
}
