//! Exploration (ignored): the IWIP's push scenario in-process on perturbed plants, with the
//! RISE gains of `RISE_SETS="controller.rise.alpha1=5;..."`. The plants are rig files written
//! by `rig scenario iwip-robust --save-rigs DIR` (`IWIP_RIGS=DIR`); the controllers keep each
//! file's nominal model, as in that scenario. One line per plant: the largest |q1| and the
//! slowest recovery (release and each push back inside 0.01 rad), and whether the iwip-push
//! targets hold (never at the stops, each recovered within 3 s).
mod common;

use common::{env_sets, iwip_push_options, rig_files, run};

#[test]
#[ignore]
fn iwip_robust_explore() {
    let sets = env_sets("RISE_SETS");
    let paths = rig_files("IWIP_RIGS", "/tmp/irigs");
    let (mut ok, mut worst_back, mut failed) = (0, 0.0f64, Vec::new());
    for path in &paths {
        let text = std::fs::read_to_string(path).unwrap();
        let rig = rig_model::config::with_overrides(&text, &sets).unwrap().1;
        let tr = run(&rig, &iwip_push_options(&rig)).unwrap();
        let max_q1 = tr
            .samples
            .iter()
            .map(|s| s.truth.q[0].abs())
            .fold(0.0, f64::max);
        let starts: Vec<f64> = std::iter::once(0.0)
            .chain(rig.simulation.pushes.iter().map(|p| p.t_s))
            .collect();
        let mut slowest = 0.0f64;
        for (i, &t0) in starts.iter().enumerate() {
            let t1 = starts.get(i + 1).copied().unwrap_or(30.0);
            // The scenario's measure: from the window's start to the first sample back
            // inside 0.01 rad after its peak.
            let win: Vec<_> = tr
                .samples
                .iter()
                .filter(|s| s.t >= t0 && s.t < t1)
                .collect();
            let peak = win
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.truth.q[0].abs().total_cmp(&b.1.truth.q[0].abs()))
                .map_or(0, |(k, _)| k);
            let back = win[peak..]
                .iter()
                .find(|s| s.truth.q[0].abs() < 0.01)
                .map_or(t1 - t0, |s| s.t - t0);
            slowest = slowest.max(back);
        }
        let pass = max_q1 < 0.18 && slowest < 3.0;
        ok += usize::from(pass);
        if !pass {
            failed.push(path.file_stem().unwrap().to_string_lossy().to_string());
        }
        worst_back = worst_back.max(slowest);
        println!(
            "{}: max |q1| {max_q1:.3} rad, slowest recovery {slowest:.2} s, max |tau| {:.2}{}",
            path.file_name().unwrap().to_string_lossy(),
            tr.max_abs_tau(),
            if pass { "" } else { "  FAILED" }
        );
    }
    println!(
        "{sets:?}: {ok} of {} plants, slowest recovery {worst_back:.2} s, failed {failed:?}",
        paths.len()
    );
}
