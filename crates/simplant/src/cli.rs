//! The `rig-simplant` command line, and how its flags change the rig file's scenario.
//!
//! The rig file (`--rig`, default the compiled-in gymnast) describes the plant, the sensors,
//! the link and the `[simulation]` scenario; the flags here override the scenario for one run
//! (initial state, extra pushes, noise and its seed, mode, pacing). Flags are checked here and
//! errors name the flag; the rig file was already range-checked by `rig_model`.

use std::path::PathBuf;

use rig_bus::process::CommonArgs;
use rig_model::config::Push;
use rig_model::RigFile;

/// `rig-simplant`: the simulated board and plant.
#[derive(Debug, clap::Parser)]
#[command(
    name = "rig-simplant",
    version,
    about = "Simulated rig: plant physics, sensors and the board protocol on a pseudo-terminal",
    after_help = "Board faults, on request on rig/sim/control (rig_simplant::control::request), \
real time only\n(lock-step refuses them):\n  \
power cycle  the board restarts: duty 0, streaming off, X released, its ms clock and encoder\n               \
count from 0; the pty stays, the plant goes on\n  \
unplug MS    10..=10000 ms: the pty closes and --link vanishes, then a new pty appears at\n               \
--link; meanwhile the board keeps its duty, its output is lost, rig/truth\n               \
says linked = 0",
    args_conflicts_with_subcommands = true
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub board: BoardArgs,
    #[command(subcommand)]
    pub cmd: Option<Cmd>,
}

/// Subcommands (without one, `rig-simplant` serves the board).
#[derive(Debug, clap::Subcommand)]
pub enum Cmd {
    /// Runs the plant in-process against a built-in LQR balance controller (rig file's sensor
    /// quantisation and integer duty) and prints a summary; exits non-zero if balance fails.
    Check(CheckArgs),
    /// Lock-step over a real pty against an in-process answering client; prints simulated
    /// seconds per wall second.
    BenchLockstep(BenchArgs),
}

/// Scenario overrides shared by every mode.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ScenarioArgs {
    /// Extra push on the passive joint, `T:TORQUE:DURATION` (s, N·m, s; T from the release).
    /// Repeatable; added to the rig file's pushes.
    #[arg(long = "push", value_name = "T:TORQUE:DURATION", value_parser = parse_push)]
    pub pushes: Vec<Push>,
    /// Initial state `THETA,PHI[,THETADOT,PHIDOT]` (rad, rad/s); IWIP: q1,q2[,q1dot,q2dot].
    #[arg(long, value_name = "THETA,PHI[,THETADOT,PHIDOT]", value_parser = parse_initial)]
    pub initial: Option<Initial>,
    /// Sensor noise seed (overrides `sensors.noise_seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Sensor noise on (the rig file's levels; 0.5 pot and 2 current counts if it has none).
    #[arg(long, overrides_with = "no_noise")]
    pub noise: bool,
    /// Sensor noise off (quantisation only).
    #[arg(long, overrides_with = "noise")]
    pub no_noise: bool,
}

/// Flags of the board server (the default mode).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BoardArgs {
    /// Stable symlink to the pty's slave (default `<runtime root>/<instance>/board`). An unplug
    /// request removes it and points it at a new pty afterwards.
    #[arg(long, value_name = "PATH")]
    pub link: Option<PathBuf>,
    /// Lock-step: simulated time advances a period only once the PC answered the last frame.
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Real time: simulated time follows CLOCK_MONOTONIC (default unless the rig file says
    /// `lock_step = true`).
    #[arg(long)]
    pub realtime: bool,
    /// Pace the bytes at the baud rate (always in real time unless --no-pace; optional in
    /// lock-step).
    #[arg(long, overrides_with = "no_pace")]
    pub pace: bool,
    /// Do not pace the bytes (default in lock-step).
    #[arg(long, overrides_with = "pace")]
    pub no_pace: bool,
    /// Paced bytes: most written to the pty at once (each burst when its last byte is due; a
    /// burst still ends after every `$` and `\n`, so a line's first and last bytes keep their
    /// wire times). The default holds a whole line: `rig-io` reads whole lines only
    /// (`rig_port` line mode), so smaller bursts only cost wake-ups of the simulator and the
    /// tty layer (8 gave 4-5 writes per stream line).
    #[arg(long, value_name = "BYTES", default_value_t = crate::process::LINE_BURST,
          value_parser = clap::value_parser!(u16).range(1..))]
    pub max_burst: u16,
    /// Write one CSV row of truth per stream period to this file.
    #[arg(long, value_name = "FILE.csv")]
    pub truth_out: Option<PathBuf>,
    /// Stop after this many simulated seconds (lock-step: exactly after the frame at that time).
    #[arg(long, value_name = "S", value_parser = rig_bus::args::positive_seconds)]
    pub duration: Option<f64>,
    /// Lock-step: a fixed delay from each frame to the effect of its answer, µs (default: the
    /// line's and the answer's wire times plus --pc-latency-us).
    #[arg(long, value_name = "US", value_parser = rig_bus::args::micros)]
    pub answer_delay_us: Option<u64>,
    /// Lock-step: the PC's think time in the default answer-delay model, µs.
    #[arg(long, value_name = "US", default_value_t = 500, value_parser = rig_bus::args::micros)]
    pub pc_latency_us: u64,
    /// Lock-step: wall-clock wait for an answer, ms (overrides `lock_step_timeout_ms`).
    #[arg(long, value_name = "MS", value_parser = rig_bus::args::millis)]
    pub lock_step_timeout_ms: Option<u32>,
    /// Lock-step: stop simulated time at S seconds until the supervisor reports the stack armed
    /// on `rig/safety`, so a scripted run is armed at the same frame every time.
    #[arg(long, value_name = "S", value_parser = rig_bus::args::seconds)]
    pub arm_gate_s: Option<f64>,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// `rig-simplant check`.
#[derive(Debug, Clone, clap::Args)]
pub struct CheckArgs {
    /// Rig file (default: the compiled-in gymnast).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Simulated seconds to run.
    #[arg(long, default_value_t = 10.0, value_parser = rig_bus::args::positive_seconds)]
    pub seconds: f64,
    /// Largest |deviation from upright| over the last second counted as balanced, rad.
    #[arg(long, default_value_t = 0.1, value_parser = rig_bus::args::positive)]
    pub tolerance: f64,
    /// LQR input weight R (default: the rig file's `controller.balance.lqr_r`, IWIP 1).
    #[arg(long, value_parser = rig_bus::args::positive)]
    pub lqr_r: Option<f64>,
    /// Kalman process noise, rad/s² (default: the rig file's `estimator.kalman`).
    #[arg(long, value_parser = rig_bus::args::positive)]
    pub accel_std: Option<f64>,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// `rig-simplant bench-lockstep`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Rig file (default: the compiled-in gymnast).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Simulated seconds to run.
    #[arg(long, default_value_t = 20.0, value_parser = rig_bus::args::positive_seconds)]
    pub seconds: f64,
    /// Pace the bytes at the baud rate.
    #[arg(long)]
    pub pace: bool,
}

/// An initial state from `--initial`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Initial {
    /// Angles, rad.
    pub q: [f64; 2],
    /// Rates, rad/s.
    pub qd: [f64; 2],
}

/// Parses `T:TORQUE:DURATION`.
pub fn parse_push(s: &str) -> Result<Push, String> {
    let v: Vec<&str> = s.split(':').collect();
    if v.len() != 3 {
        return Err(format!("push {s:?}: expected T:TORQUE:DURATION"));
    }
    let num = |x: &str, what: &str| {
        x.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("push {s:?}: {what} {x:?} is not a finite number"))
    };
    let p = Push {
        t_s: num(v[0], "time")?,
        torque_nm: num(v[1], "torque")?,
        duration_s: num(v[2], "duration")?,
    };
    if p.t_s < 0.0 {
        return Err(format!("push {s:?}: time must be >= 0"));
    }
    if p.duration_s <= 0.0 {
        return Err(format!("push {s:?}: duration must be > 0"));
    }
    Ok(p)
}

/// Parses `THETA,PHI[,THETADOT,PHIDOT]`.
pub fn parse_initial(s: &str) -> Result<Initial, String> {
    let v: Result<Vec<f64>, _> = s.split(',').map(|x| x.trim().parse::<f64>()).collect();
    let v = v.map_err(|_| format!("initial {s:?}: expected THETA,PHI[,THETADOT,PHIDOT]"))?;
    if !(v.len() == 2 || v.len() == 4) || v.iter().any(|x| !x.is_finite()) {
        return Err(format!(
            "initial {s:?}: expected 2 or 4 finite numbers THETA,PHI[,THETADOT,PHIDOT]"
        ));
    }
    Ok(Initial {
        q: [v[0], v[1]],
        qd: if v.len() == 4 { [v[2], v[3]] } else { [0.0; 2] },
    })
}

impl ScenarioArgs {
    /// Applies the overrides to `rig`'s scenario and sensors.
    pub fn apply(&self, rig: &mut RigFile) {
        rig.simulation.pushes.extend(self.pushes.iter().copied());
        if let Some(i) = self.initial {
            rig.simulation.initial_q_rad = i.q;
            rig.simulation.initial_qd_rad_s = i.qd;
        }
        if let Some(seed) = self.seed {
            rig.sensors.noise_seed = seed;
        }
        let s = &mut rig.sensors;
        if self.no_noise {
            s.passive_pot.noise_std_counts = 0.0;
            s.current.noise_std_counts = 0.0;
        } else if self.noise
            && s.passive_pot.noise_std_counts <= 0.0
            && s.current.noise_std_counts <= 0.0
        {
            s.passive_pot.noise_std_counts = 0.5;
            s.current.noise_std_counts = 2.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_and_initial_parse_and_reject() {
        let p = parse_push("6:0.2:0.05").unwrap();
        assert_eq!((p.t_s, p.torque_nm, p.duration_s), (6.0, 0.2, 0.05));
        assert!(parse_push("6:0.2").is_err());
        assert!(parse_push("6:x:0.05").is_err());
        assert!(parse_push("-1:0.2:0.05").is_err());
        assert!(parse_push("1:0.2:0").is_err());
        assert!(parse_push("1:inf:1").is_err());
        let i = parse_initial("3.1,0.2").unwrap();
        assert_eq!((i.q, i.qd), ([3.1, 0.2], [0.0, 0.0]));
        let i = parse_initial("0.1, 0, 1.5, -2").unwrap();
        assert_eq!((i.q, i.qd), ([0.1, 0.0], [1.5, -2.0]));
        assert!(parse_initial("1,2,3").is_err());
        assert!(parse_initial("1,nan").is_err());
    }

    #[test]
    fn overrides_change_the_scenario() {
        let mut rig = RigFile::default_gymnast();
        let n = rig.simulation.pushes.len();
        ScenarioArgs {
            pushes: vec![parse_push("1:0.1:0.02").unwrap()],
            initial: Some(parse_initial("3.0,0.1").unwrap()),
            seed: Some(9),
            no_noise: true,
            ..Default::default()
        }
        .apply(&mut rig);
        assert_eq!(rig.simulation.pushes.len(), n + 1);
        assert_eq!(rig.simulation.initial_q_rad, [3.0, 0.1]);
        assert_eq!(rig.sensors.noise_seed, 9);
        assert_eq!(rig.sensors.passive_pot.noise_std_counts, 0.0);
        assert_eq!(rig.sensors.current.noise_std_counts, 0.0);
    }
}
