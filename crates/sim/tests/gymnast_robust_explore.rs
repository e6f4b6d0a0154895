//! Exploration (ignored): the gymnast's swing-up and balance in-process on perturbed plants,
//! with the settings of `GYM_SETS="controller.balance.lqr_r=2;..."`. The plants are rig files
//! written by `rig scenario gymnast-robust --save-rigs DIR` (`GYM_RIGS=DIR`); the controllers
//! keep each file's nominal model, as in that scenario, and plant k starts from the sweep's
//! start (k − 1) mod 20. One line per plant: the capture (the last entry into balance), the
//! worst |θ − π| from 1 s after it, and whether the gymnast-robust targets hold (captured by
//! 20 s and held to 40 s, within 5°, |τ| ≤ 3.823 N·m).
mod common;

use common::{env_sets, rig_files, run, worst_tilt};
use nalgebra::Vector2;
use rig_bus::msg::ControllerMode;
use rig_model::sim::State;
use rig_sim::closed_loop::Options;
use rig_sim::SWEEP_STARTS;

#[test]
#[ignore]
fn gymnast_robust_explore() {
    let sets = env_sets("GYM_SETS");
    let paths = rig_files("GYM_RIGS", "/tmp/grigs");
    let (mut ok, mut failed) = (0, Vec::new());
    for path in &paths {
        let stem = path.file_stem().unwrap().to_string_lossy().to_string();
        let k: usize = stem.trim_start_matches("plant-").parse().unwrap_or(1);
        let (th0, thd0) = SWEEP_STARTS[(k.max(1) - 1) % 20];
        let text = std::fs::read_to_string(path).unwrap();
        let mut rig = rig_model::config::with_overrides(&text, &sets).unwrap().1;
        if std::env::var("GYM_TRUE_MODEL").is_ok() {
            // The controllers told the simulated plant (what identification would give).
            rig.plant = rig.simulated_plant_config().unwrap();
            rig.motor = rig.simulated_motor_config().unwrap();
        }
        // GYM_START=balance: the balance alone, from `gymnast-balance`'s start.
        let balance_only = std::env::var("GYM_START").is_ok_and(|v| v == "balance");
        let (x0, seconds) = if balance_only {
            (common::balance_start(), 10.0)
        } else {
            (
                State::new(Vector2::new(th0, 0.0), Vector2::new(thd0, 0.0)),
                40.0,
            )
        };
        // GYM_IDEAL=1: the exact state and continuous torque (is it the law or the sensing?).
        let opts = if std::env::var("GYM_IDEAL").is_ok() {
            Options::ideal(x0, seconds)
        } else {
            Options::board(&rig, x0, seconds)
        };
        let tr = run(&rig, &opts).unwrap();
        let balance = ControllerMode::Balance as u8;
        let s = &tr.samples;
        let capture = s
            .iter()
            .rposition(|x| x.mode != balance)
            .map_or(Some(0), |i| (i + 1 < s.len()).then_some(i + 1))
            .map(|i| s[i].t);
        let worst = capture.map_or(f64::INFINITY, |tc| worst_tilt(s, tc + 1.0).to_degrees());
        let max_tau = tr.max_abs_tau();
        // The trace's torque is the one applied by the perturbed motor, not the commanded one
        // the scenario bounds: printed, not judged.
        let pass = capture.is_some_and(|t| t <= 20.0) && worst <= 5.0;
        ok += usize::from(pass);
        if !pass {
            failed.push(stem.clone());
        }
        println!(
            "{stem}: captured at {}, worst {worst:.2} deg after, max |tau| {max_tau:.2}{}",
            capture.map_or("never".into(), |t| format!("{t:.2} s")),
            if pass { "" } else { "  FAILED" }
        );
    }
    println!(
        "{sets:?}: {ok} of {} plants, failed {failed:?}",
        paths.len()
    );
}
