//! The `rig` subcommands, one module each (the shape of dora's `binaries/cli/src/command/`):
//! every module owns its clap arguments and a `run` that does the command, prints its output
//! and returns the exit code. The evaluation harness (bench, chaos, scenario) lives in
//! `rig-harness` (`crates/harness`) and is dispatched from here like the rest.
//!
//! Promise of [`Command::run`]: `Ok(code)` after the command printed its output (exit 0, or 1
//! where the command's help says so); `Err(text)` when it could not be done, which `main`
//! prints as `rig: error: text` with exit 2.

pub mod arm;
pub mod clean;
pub mod estop;
pub mod identify;
pub mod latency;
pub mod log;
pub mod param;
pub mod plot;
pub mod ports;
pub mod replay;
pub mod sim;
pub mod status;
pub mod top;
pub mod up;

use rig_bus::Instance;
use rig_harness::{bench, chaos, scenario};
use std::process::ExitCode;

/// Every subcommand. The doc comments are the one-line help of `rig --help`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Start the stack (against the simulated gymnast unless --port is given).
    Up(up::UpArgs),
    /// Processes, topic rates, armed state.
    Status(status::StatusArgs),
    /// Per-process latency percentiles from the published histograms.
    Latency(latency::LatencyArgs),
    /// Live terminal view: processes, safety, plant, link counters, latency; keys arm,
    /// disarm and e-stop.
    Top(top::TopArgs),
    /// Ask the supervisor to arm.
    Arm(arm::ArmArgs),
    /// Ask the supervisor to disarm (torque 0).
    Disarm(arm::DisarmArgs),
    /// Run-time parameters of a running stack: list, get KEY, set KEY VALUE.
    Param(param::ParamArgs),
    /// Emergency stop: `X` to the board, latched until it is power-cycled; recorded in the
    /// instance, so every process that restarts stays stopped. Exit 1 if the board was not
    /// reached (rig-io sends X as soon as the link is back).
    Estop(estop::EstopArgs),
    /// Remove resources left by killed processes; --force wipes the instance (stack stopped).
    Clean(clean::CleanArgs),
    /// List serial ports.
    Ports(ports::PortsArgs),
    /// Faults at random moments in a simulated stack — processes killed or stopped, the
    /// board power-cycled or unplugged — checking that the motor goes to zero torque in time,
    /// nothing re-arms without a request and the stack comes back (exit 1 if not).
    Chaos(chaos::ChaosArgs),
    /// Latency of the whole stack against rig-simplant in real time, per stage, against a
    /// bare-transport floor measured in the same run.
    Bench(bench::BenchArgs),
    /// (internal) one relay of the benchmark's bare-transport floor.
    #[command(hide = true)]
    BenchHop(bench::floor::HopArgs),
    /// Faults of the simulated board: power-cycle, unplug (simulator only).
    Sim(sim::SimArgs),
    /// Inspect, repair or export MCAP logs.
    Log(log::LogArgs),
    /// θ, φ (q1, q2), rates and τ against time with armed spans shaded, as a PNG.
    Plot(plot::PlotCommand),
    /// The bar joint's Coulomb and viscous friction and the natural frequency from a
    /// free-swing log, as rig-file values with their uncertainty (gymnast).
    Identify(identify::IdentifyArgs),
    /// A recorded run through the estimator, controller and supervisor again (with its own
    /// rig file, or a changed one), compared with the recording: exit 0 and `identical`, or
    /// exit 1 naming the first frame that differs.
    Replay(replay::ReplayArgs),
    /// Run the whole stack in lock-step through a named scenario and score it (exit 1 if a
    /// target is missed). Names: gymnast-swingup, gymnast-balance, iwip-recover, iwip-push,
    /// iwip-chatter, free-swing (disarmed, for `rig identify`; -o FILE or --log-dir DIR).
    Scenario(scenario::ScenarioArgs),
}

impl Command {
    /// Whether the command runs or watches a stack it must stop cleanly (motor at zero, logs
    /// finished) whatever happens to its standard output.
    pub fn owns_a_stack(&self) -> bool {
        matches!(
            self,
            Command::Up(_)
                | Command::Top(_)
                | Command::Chaos(_)
                | Command::Bench(_)
                | Command::BenchHop(_)
                | Command::Scenario(_)
        )
    }

    /// Runs the subcommand in `instance` (the global `--instance`; the harness's commands make
    /// private instances of their own and ignore it).
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        match self {
            Command::Up(a) => a.run(instance),
            Command::Status(a) => a.run(instance),
            Command::Latency(a) => a.run(instance),
            Command::Top(a) => a.run(instance),
            Command::Arm(a) => a.run(instance),
            Command::Disarm(a) => a.run(instance),
            Command::Param(a) => a.run(instance),
            Command::Estop(a) => a.run(instance),
            Command::Clean(a) => a.run(instance),
            Command::Ports(a) => a.run(),
            Command::Chaos(a) => a.run(),
            Command::Bench(a) => a.run(),
            Command::BenchHop(a) => a.run(instance),
            Command::Sim(a) => a.run(instance),
            Command::Log(a) => a.run(),
            Command::Plot(a) => a.run(),
            Command::Identify(a) => a.run(),
            Command::Replay(a) => a.run(),
            Command::Scenario(a) => a.run(),
        }
    }
}
