//! `rig scenario gymnast-fast-swingup [--sweep N]`: the trajectory swing-up (issue 22) through
//! the whole stack, lock-step, with the board's quantised sensors and the simulator's friction.
//!
//! The rig file is the scenario's (or `--rig`) with `controller.swing_up.method =
//! "trajectory"`. Without `--sweep` one start: hanging at rest (or `--initial`); the plant is
//! held there until the first non-zero duty, which is when the stack starts the plan (the
//! energy law does nothing at rest), so the time counts from the motion's start and the
//! planning time is not in it (the report prints it apart). With `--sweep N` the swing-up
//! sweep's 20 starts ([`super::SWEEP_STARTS`]: pushes from hanging, moving from the start)
//! with sensor-noise seeds 1…N; there the planning time is in the time to balance.
//!
//! Per start: "balanced at T s" (the first time from which the true state stays within
//! 0.15 rad of the handstand with |φ| < 0.6 rad in balance mode to the end, held ≥ 5 s), the
//! fallbacks to the energy law seen in `rig/command` (signals[5] = −1) and the largest |τ|.
//! Exit 1 if any start is not balanced or |τ| exceeds the limit; the targets (≤ 2.6 s
//! from rest, worst ≤ 4 s over the sweep) are printed beside.

use super::{base_rig, pace, run_stack, ScenarioOptions, Spec, SWEEP_STARTS};
use rig_model::config::{ControllerConfig, SwingUpMethod};
use rig_model::RigKind;
use std::time::Instant;

/// The scenario's name.
pub const NAME: &str = "gymnast-fast-swingup";

/// Simulated seconds per run.
const SECONDS: f64 = 30.0;
/// Balance must hold this long to count, s.
const HOLD_S: f64 = 5.0;
/// The targets: from hanging rest, and the sweep's worst, s.
const TARGET_REST_S: f64 = 2.6;
const TARGET_WORST_S: f64 = 4.0;

fn spec(initial: [f64; 4], hold: bool) -> Spec {
    Spec {
        kind: RigKind::Gymnast,
        hold,
        initial,
        seconds: SECONDS,
        pushes: vec![],
        passive_noise_counts: None,
    }
}

/// One start's outcome.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// When it was balanced (and held to the end, ≥ 5 s), s after release.
    pub balanced_s: Option<f64>,
    /// Largest |τ| applied, N·m.
    pub max_tau: f64,
    /// Balanced within the torque limit.
    pub passed: bool,
    /// Lock-step speed, simulated s per wall s.
    pub realtime_factor: f64,
}

/// One start [θ, φ, θ̇, φ̇] (rad, rad/s) through the stack with the trajectory swing-up; the
/// plant is held until the first duty when the start is at rest.
pub fn one(opts: &ScenarioOptions, initial: [f64; 4], tag: &str) -> Result<Outcome, String> {
    let rest = initial.iter().all(|x| *x == 0.0);
    let s = spec(initial, rest);
    let mut rig = base_rig(&s, opts)?;
    match &mut rig.controller {
        ControllerConfig::Gymnast(c) => c.swing_up.method = SwingUpMethod::Trajectory,
        ControllerConfig::Iwip(_) => return Err(format!("{NAME} needs a gymnast rig file")),
    }
    let o = ScenarioOptions {
        initial: Some(initial),
        rig: Some(rig.clone()),
        ..opts.clone()
    };
    let r = run_stack(&s, &o, o.estimator, tag)?;
    let limit = rig.safety.torque_limit_nm + 1e-9;
    let balanced_s = r.trace.gymnast_time_to_balance(0.15, 0.6, HOLD_S);
    let max_tau = r.trace.max_abs_tau();
    let mut text = String::new();
    let realtime_factor = pace(&mut text, r.sim_s(), r.wall_s);
    Ok(Outcome {
        balanced_s,
        max_tau,
        passed: balanced_s.is_some() && max_tau <= limit,
        realtime_factor,
    })
}

fn line(label: &str, o: &Outcome) -> String {
    format!(
        "{label}: {} max |tau| {:.3} N·m, {:.1}x real time{}",
        o.balanced_s.map_or("never balanced,".into(), |t| format!(
            "balanced at {t:.2} s,"
        )),
        o.max_tau,
        o.realtime_factor,
        if o.passed { "" } else { "  FAILED" }
    )
}

/// Runs the scenario (one start, or the sweep with `sweep` = Some(N)); prints per start and a
/// summary. Ok(true) if every start balanced within the torque limit.
pub fn run(opts: &ScenarioOptions, sweep: Option<u64>) -> Result<bool, String> {
    let wall = Instant::now();
    let mut runs: Vec<(String, Outcome)> = Vec::new();
    match sweep {
        None => {
            let initial = opts.initial.unwrap_or([0.0; 4]);
            let o = one(opts, initial, "fastsw")?;
            let label = format!(
                "start theta {:+.2} rad phi {:+.2} rad theta_dot {:+.2} rad/s phi_dot {:+.2} rad/s",
                initial[0], initial[1], initial[2], initial[3]
            );
            println!("{}", line(&label, &o));
            runs.push((label, o));
        }
        Some(n) => {
            if opts.initial.is_some() {
                return Err("--sweep sets the initial states itself: drop --initial".into());
            }
            for seed in 1..=n.max(1) {
                for (theta0, theta_dot0) in SWEEP_STARTS {
                    let mut rig = base_rig(&spec([0.0; 4], false), opts)?;
                    rig.sensors.noise_seed = seed;
                    let o = ScenarioOptions {
                        rig: Some(rig),
                        ..opts.clone()
                    };
                    let r = one(&o, [theta0, 0.0, theta_dot0, 0.0], "fastsw")?;
                    let label = format!(
                        "seed {seed} theta0 {theta0:+.2} rad theta_dot0 {theta_dot0:+.2} rad/s"
                    );
                    println!("{}", line(&label, &r));
                    runs.push((label, r));
                }
            }
        }
    }
    let total = runs.len();
    let passed = runs.iter().filter(|r| r.1.passed).count();
    let times: Vec<f64> = runs.iter().filter_map(|r| r.1.balanced_s).collect();
    let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
    let worst = times.iter().copied().fold(0.0, f64::max);
    // The median and the count within the target: the mean and worst of a sweep move by
    // seconds between runs (a plan's timing depends on the wall clock), these much less.
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
    let max_tau = runs.iter().map(|r| r.1.max_tau).fold(0.0, f64::max);
    let target = if sweep.is_some() {
        TARGET_WORST_S
    } else {
        TARGET_REST_S
    };
    let within = times.iter().filter(|t| **t <= target).count();
    println!(
        "{NAME}: {passed} of {total} balanced; time to balance mean {mean:.2} s, median {median:.2} s, worst {worst:.2} s, {within} of {total} within {target} s (target <= {target} s: {}); max |tau| {max_tau:.3} N·m; {:.0} s of wall time",
        if times.len() == total && worst <= target { "met" } else { "missed" },
        wall.elapsed().as_secs_f64()
    );
    Ok(passed == total)
}
