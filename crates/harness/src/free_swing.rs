//! `rig scenario free-swing`: the log `rig identify` needs, on the simulator — the whole stack
//! in lock-step, never armed (zero duty throughout), the gymnast released at rest from θ0
//! (1 rad by default; `--initial`) and recorded until it has come to rest. Prints where the
//! MCAP log is; `-o FILE` or `--log-dir DIR` choose where it goes.
//!
//! A child module of [`super`] (the scenario runner), whose stack start it shares.

use super::{run_stack_with, Run, ScenarioOptions, ScenarioReport, Spec, StackSetup};
use rig_model::RigKind;
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The scenario's name.
pub const NAME: &str = "free-swing";

/// Where the scenario's MCAP log goes (`rig scenario` options; for free-swing only).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LogArgs {
    /// free-swing: write the MCAP log to FILE (not overwritten if it exists).
    #[arg(short, long, value_name = "FILE", conflicts_with = "log_dir")]
    pub output: Option<PathBuf>,
    /// Write the run's MCAP log into DIR (default: the private instance's logs directory
    /// under the runtime root), for `rig replay` or `rig identify`.
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
}

/// The outcome, with the log's path.
pub struct FreeSwing {
    pub report: ScenarioReport,
    /// The MCAP log written.
    pub log: PathBuf,
}

/// Default release angle, rad: from 1 rad the simulated swing gives both friction terms within
/// a few percent; from 0.5 rad the viscous term is known only to about 20 % (crates/identify).
const THETA0_RAD: f64 = 1.0;

/// Default length, s: from 1 rad the default rig's swing has come to rest by then (its small
/// swings are what separate Coulomb from viscous friction: cut off at 45 s, the viscous term
/// was known to 27 %, at rest to 11 %).
const SECONDS: f64 = 120.0;

fn mcap_files(dir: &Path) -> BTreeSet<PathBuf> {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect()
        })
        .unwrap_or_default()
}

/// Runs the free swing; Ok whether or not its checks passed (see `report.passed`).
pub fn run(opts: &ScenarioOptions, log: &LogArgs) -> Result<FreeSwing, String> {
    if let Some(out) = &log.output {
        if out.exists() {
            return Err(format!("-o {}: exists; not overwritten", out.display()));
        }
    }
    let s = Spec {
        kind: RigKind::Gymnast,
        hold: false,
        initial: [THETA0_RAD, 0.0, 0.0, 0.0],
        seconds: SECONDS,
        pushes: vec![],
        passive_noise_counts: None,
    };
    // With -o the log is written into a fresh directory beside FILE and moved there after the
    // run, so the file is whole when it appears and the same filesystem makes the move a rename.
    let staging = match &log.output {
        Some(out) => {
            let parent = out
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            let dir = parent.join(format!(".rig-free-swing-{}", std::process::id()));
            std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            Some(dir)
        }
        None => None,
    };
    let log_dir = staging.clone().or_else(|| log.log_dir.clone());
    if let Some(d) = &log_dir {
        std::fs::create_dir_all(d).map_err(|e| format!("--log-dir {}: {e}", d.display()))?;
    }
    let before = log_dir.as_deref().map(mcap_files).unwrap_or_default();
    let setup = StackSetup {
        arm: false,
        log_dir: log_dir.clone(),
    };
    let result = run_stack_with(&s, opts, opts.estimator, "freeswing", &setup);
    let found = |r: &Run| {
        let new: Vec<PathBuf> = mcap_files(&r.log_dir)
            .difference(&before)
            .cloned()
            .collect();
        match new.as_slice() {
            [one] => Ok(one.clone()),
            [] => Err(format!(
                "the logger wrote no MCAP file in {}",
                r.log_dir.display()
            )),
            more => Err(format!(
                "the logger wrote {} files in {} (rotated?): {}",
                more.len(),
                r.log_dir.display(),
                more.iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )),
        }
    };
    let outcome = result.and_then(|r| {
        let mut file = found(&r)?;
        if let Some(out) = &log.output {
            std::fs::rename(&file, out)
                .map_err(|e| format!("cannot move {} to {}: {e}", file.display(), out.display()))?;
            file = out.clone();
        }
        Ok((r, file))
    });
    if let (Some(dir), Ok(_)) = (&staging, &outcome) {
        // Our own directory, holding only the logger's start count now; after a failed run
        // or move it stays, and the error names what is in it.
        let _ = std::fs::remove_dir_all(dir);
    }
    let (r, file) = outcome?;
    let mut text = String::new();
    let theta0 = opts.initial.map_or(THETA0_RAD, |x| x[0]);
    let passed = score(&r, theta0, &file, &mut text);
    let realtime_factor = super::pace(&mut text, r.sim_s(), r.wall_s);
    let _ = writeln!(text, "  MCAP log: {}", file.display());
    let _ = writeln!(text, "  next: rig identify {}", file.display());
    Ok(FreeSwing {
        report: ScenarioReport {
            name: NAME.into(),
            passed,
            text,
            trace: r.trace,
            realtime_factor,
        },
        log: file,
    })
}

/// The checks: the motor never drove, the pendulum swung and came to rest, the log has frames.
fn score(r: &Run, theta0: f64, file: &Path, out: &mut String) -> bool {
    let samples = &r.trace.samples;
    let _ = writeln!(
        out,
        "scenario {NAME}: {:.1} s simulated, released at rest from theta {:.3} rad, disarmed",
        samples.last().map_or(0.0, |x| x.t),
        theta0,
    );
    let max_tau = r.trace.max_abs_tau();
    let mut ok = super::check(
        out,
        max_tau == 0.0,
        &format!("motor at zero torque throughout: max |tau| {max_tau} N·m"),
    );
    let peak = samples
        .iter()
        .map(|x| x.truth.q[0].abs())
        .fold(0.0, f64::max);
    ok &= super::check(
        out,
        peak > 0.1,
        &format!("the pendulum swung: max |theta| {peak:.3} rad"),
    );
    // At rest by the end: the last second's true rate (a swing cut off mid-way wastes the
    // small swings that separate Coulomb from viscous friction).
    let t_end = samples.last().map_or(0.0, |x| x.t);
    let late = samples
        .iter()
        .filter(|x| x.t >= t_end - 1.0)
        .map(|x| x.truth.qd[0].abs())
        .fold(0.0, f64::max);
    ok &= super::check(
        out,
        late < 0.05,
        &format!("at rest by the end: max |theta_dot| in the last second {late:.3} rad/s"),
    );
    let size = std::fs::metadata(file).map_or(0, |m| m.len());
    ok &= super::check(out, size > 0, &format!("MCAP log written: {size} bytes"));
    ok
}
