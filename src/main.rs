//! `rig`: run, watch and operate a pendulum-rig stack. See README.md.

use clap::{Args, Parser, Subcommand};
use rig::up::{Launcher, UpOptions};
use rig_bus::msg::{operator, ProcessKind};
use rig_bus::{Bus, Instance, Shutdown};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "rig",
    version,
    about = "Multi-process real-time control stack for pendulum rigs"
)]
struct Cli {
    /// Stack instance (isolates stacks on one machine); default: $RIG_INSTANCE or "default".
    #[arg(long, global = true)]
    instance: Option<String>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Args)]
struct UpArgs {
    /// Rig file (default: the compiled-in rigs/gymnast.toml).
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Serial port of a real board; without it rig-simplant impersonates the board.
    #[arg(long)]
    port: Option<String>,
    /// Run only these processes (io, estimator, controller, supervisor, logger, simplant).
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    only: Vec<String>,
    /// Run all but these processes.
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    without: Vec<String>,
    /// Do not restart processes that die.
    #[arg(long)]
    no_restart: bool,
    /// Restarts of one process within 60 s before giving up on it.
    #[arg(long, default_value_t = 10)]
    max_restarts: usize,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start the stack (against the simulated gymnast unless --port is given).
    Up(UpArgs),
    /// Processes, topic rates, armed state.
    Status {
        /// Listening window, s.
        #[arg(long, default_value_t = 1.0)]
        window: f64,
    },
    /// Per-process latency percentiles from the published histograms.
    Latency {
        /// Listening window, s (snapshots come once a second).
        #[arg(long, default_value_t = 1.5)]
        window: f64,
    },
    /// Live terminal view: processes, safety, plant, link counters, latency; keys arm,
    /// disarm and e-stop.
    Top,
    /// Ask the supervisor to arm.
    Arm,
    /// Ask the supervisor to disarm (torque 0).
    Disarm,
    /// Emergency stop: `X` to the board, latched until it is power-cycled; recorded in the
    /// instance, so every process that restarts stays stopped. Exit 1 if the board was not
    /// reached (rig-io sends X as soon as the link is back).
    Estop {
        /// End the e-stop, after the board was power-cycled: supervisor disarmed, rig-io
        /// streaming again. Arming still needs `rig arm`.
        #[arg(long)]
        clear: bool,
    },
    /// Remove resources left by killed processes; --force wipes the instance (stack stopped).
    Clean {
        /// Also remove the instance's iceoryx2 state and shared memory (nothing may run in it).
        #[arg(long)]
        force: bool,
        /// Every stopped instance under /tmp/rig (runs of bench, scenario, chaos, tests):
        /// remove its iceoryx2 state and shared memory; instances in use are left alone.
        #[arg(long, conflicts_with = "force")]
        stale: bool,
        /// With --stale: their logs too.
        #[arg(long, requires = "stale")]
        logs: bool,
    },
    /// List serial ports.
    Ports,
    /// Faults at random moments in a simulated stack — processes killed or stopped, the
    /// board power-cycled or unplugged — checking that the motor goes to zero torque in time,
    /// nothing re-arms without a request and the stack comes back (exit 1 if not).
    Chaos(rig::chaos::ChaosArgs),
    /// Latency of the whole stack against rig-simplant in real time, per stage, against a
    /// bare-transport floor measured in the same run.
    Bench {
        /// Measuring window after the warm-up, s.
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Warm-up excluded from the figures, s.
        #[arg(long, default_value_t = 3.0)]
        warmup: f64,
        /// Frame rate, Hz (250 = the board's default link; faster uses 921600 baud).
        #[arg(long, default_value_t = 250.0)]
        rate: f64,
        /// Run a CPU hog on every core meanwhile.
        #[arg(long)]
        hog: bool,
        /// Write the full percentile distributions here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Also record the kernel's scheduler, timer and tty events (tracefs, needs root) and
        /// say which deadline misses had a CPU taken away or the tty worker waiting.
        #[arg(long)]
        trace: bool,
        #[arg(long, short)]
        verbose: bool,
    },
    /// (internal) one relay of the benchmark's bare-transport floor.
    #[command(hide = true)]
    BenchHop {
        #[arg(long)]
        from: String,
        #[arg(long)]
        to: String,
    },
    /// Faults of the simulated board: power-cycle, unplug (simulator only).
    Sim {
        #[command(subcommand)]
        cmd: rig::sim::SimCmd,
    },
    /// Inspect, repair or export MCAP logs.
    Log {
        #[command(subcommand)]
        cmd: rig::logtools::LogCmd,
    },
    /// θ, φ (q1, q2), rates and τ against time with armed spans shaded, as a PNG.
    Plot(rig::logtools::PlotArgs),
    /// Run the whole stack in lock-step through a named scenario and score it (exit 1 if a
    /// target is missed). Names: gymnast-swingup, gymnast-balance, iwip-recover, iwip-push,
    /// iwip-chatter.
    Scenario {
        name: String,
        /// Estimator for both joints: backward3, levant or kalman (default: the rig file's).
        #[arg(long)]
        estimator: Option<String>,
        /// Initial state THETA,PHI[,THETA_DOT,PHI_DOT] in rad (rad/s).
        #[arg(long, allow_hyphen_values = true)]
        initial: Option<String>,
        /// --initial is in degrees (deg/s).
        #[arg(long)]
        deg: bool,
        /// Simulated seconds after release (default per scenario).
        #[arg(long)]
        seconds: Option<f64>,
        /// Base rig file (default: the compiled-in one of the scenario's kind).
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Print the stack's lifecycle lines.
        #[arg(long, short)]
        verbose: bool,
        /// gymnast-swingup only: run 20 small pushes from hanging with sensor-noise seeds
        /// 1..=N and print one line per run and a summary (exit 1 if any run fails).
        #[arg(long, value_name = "N", conflicts_with = "initial")]
        sweep: Option<u64>,
    },
}

fn run() -> Result<ExitCode, String> {
    let cli = Cli::parse();
    let instance = Instance::resolve(cli.instance.as_deref()).map_err(|e| e.to_string())?;
    match cli.cmd {
        Cmd::Up(a) => {
            let mut processes: Vec<ProcessKind> = if a.only.is_empty() {
                ProcessKind::STACK.to_vec()
            } else {
                rig::up::parse_processes(&a.only)?
            };
            let without = rig::up::parse_processes(&a.without)?;
            processes.retain(|p| !without.contains(p));
            if a.port.is_some() {
                processes.retain(|p| *p != ProcessKind::Simplant);
            }
            let shutdown = Shutdown::install();
            let mut launcher = Launcher::new(UpOptions {
                instance,
                rig: a.rig,
                port: a.port,
                processes,
                restart: !a.no_restart,
                max_restarts: a.max_restarts,
                extra_args: vec![],
                env: vec![],
                duration: a.seconds.map(Duration::from_secs_f64),
                verbose: true,
            })?;
            Ok(ExitCode::from(launcher.run(&shutdown) as u8))
        }
        Cmd::Status { window } => {
            let bus = Bus::open(&instance, "rig-status").map_err(|e| e.to_string())?;
            print!(
                "{}",
                rig::status::status(&bus, Duration::from_secs_f64(window))?
            );
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Latency { window } => {
            let bus = Bus::open(&instance, "rig-latency").map_err(|e| e.to_string())?;
            let rows = rig::status::collect_latency(&bus, Duration::from_secs_f64(window))?;
            print!("{}", rig::status::format_latency(&rows));
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Top => {
            rig::top::run(&instance)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Estop { clear } => {
            let bus = Bus::open(&instance, "rig-operator").map_err(|e| e.to_string())?;
            let (lines, ok) = if clear {
                match rig::operator::estop_clear(&bus, Duration::from_secs(2)) {
                    Ok(lines) => (lines, true),
                    Err(lines) => (lines, false),
                }
            } else {
                let o = rig::operator::estop(&bus, Duration::from_secs(1));
                (o.lines, o.board_reached)
            };
            for l in lines {
                println!("{l}");
            }
            Ok(if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Cmd::Arm | Cmd::Disarm => {
            let code = match cli.cmd {
                Cmd::Arm => operator::ARM,
                _ => operator::DISARM,
            };
            let bus = Bus::open(&instance, "rig-operator").map_err(|e| e.to_string())?;
            let answer = rig::operator::request(&bus, code, Duration::from_secs(2))?;
            println!("{answer}");
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Clean { force, stale, logs } => {
            if stale {
                print!("{}", rig::clean::clean_stale(logs)?);
                return Ok(ExitCode::SUCCESS);
            }
            print!("{}", rig::clean::clean(&instance, force)?);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Scenario {
            name,
            estimator,
            initial,
            deg,
            seconds,
            rig,
            verbose,
            sweep,
        } => {
            let estimator = match estimator.as_deref() {
                None => None,
                Some("backward3") => Some(rig_model::config::EstimatorKind::Backward3),
                Some("levant") => Some(rig_model::config::EstimatorKind::Levant),
                Some("kalman") => Some(rig_model::config::EstimatorKind::Kalman),
                Some(other) => {
                    return Err(format!(
                        "--estimator {other:?}: expected backward3, levant or kalman"
                    ))
                }
            };
            let initial = initial
                .map(|t| rig::scenario::parse_initial(&t, deg))
                .transpose()?;
            let rig = rig
                .map(|p| rig_model::RigFile::from_path(&p).map_err(|e| e.to_string()))
                .transpose()?;
            let opts = rig::scenario::ScenarioOptions {
                estimator,
                initial,
                seconds,
                rig,
                verbose,
            };
            if let Some(n) = sweep {
                let ok = rig::scenario::sweep(&name, &opts, n)?;
                return Ok(if ok {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(1)
                });
            }
            let report = rig::scenario::run(&name, &opts)?;
            print!("{}", report.text);
            println!("{}", if report.passed { "PASSED" } else { "FAILED" });
            Ok(if report.passed {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Cmd::Chaos(a) => Ok(if a.run()? {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        }),
        Cmd::Bench {
            seconds,
            warmup,
            rate,
            hog,
            json,
            trace,
            verbose,
        } => {
            let report = rig::bench::run(&rig::bench::BenchOptions {
                seconds,
                warmup_s: warmup,
                rate_hz: rate,
                hog,
                json,
                trace,
                verbose,
            })?;
            print!("{}", report.text);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::BenchHop { from, to } => {
            rig::bench::relay(&instance, &from, &to)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Sim { cmd } => {
            let bus = Bus::open(&instance, "rig-sim").map_err(|e| e.to_string())?;
            println!("{}", rig::sim::run(&bus, &cmd)?);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Log { cmd } => {
            print!("{}", rig::logtools::run_log(&cmd)?);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Plot(a) => {
            print!("{}", rig::logtools::plot(&a)?);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Ports => {
            let ports = serialport::available_ports().map_err(|e| e.to_string())?;
            if ports.is_empty() {
                println!("no serial ports found");
            }
            for p in ports {
                println!("{}  {:?}", p.port_name, p.port_type);
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rig: error: {e}");
            ExitCode::from(2)
        }
    }
}
