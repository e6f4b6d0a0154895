//! `rig up`: the stack's processes under [`rig_launch::up::Launcher`] until Ctrl-C, `--seconds`
//! or every process given up on; exits with the launcher's code.

use rig_bus::msg::ProcessKind;
use rig_bus::{Instance, Shutdown};
use rig_launch::up::{parse_processes, Launcher, UpOptions};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// `rig up`.
#[derive(clap::Args)]
pub struct UpArgs {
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
    #[arg(long, value_parser = rig_bus::args::positive_seconds)]
    seconds: Option<f64>,
    /// Do not hold /dev/cpu_dma_latency (the rig file's `[realtime] pm_qos`) while running.
    #[arg(long)]
    no_pm_qos: bool,
}

impl UpArgs {
    /// The processes to run: `--only` (default: the whole stack) less `--without`, and no
    /// simulator when a real board's `--port` is given.
    fn processes(&self) -> Result<Vec<ProcessKind>, String> {
        let mut processes: Vec<ProcessKind> = if self.only.is_empty() {
            ProcessKind::STACK.to_vec()
        } else {
            parse_processes(&self.only)?
        };
        let without = parse_processes(&self.without)?;
        processes.retain(|p| !without.contains(p));
        if self.port.is_some() {
            processes.retain(|p| *p != ProcessKind::Simplant);
        }
        Ok(processes)
    }

    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        let processes = self.processes()?;
        let shutdown = Shutdown::install();
        let mut launcher = Launcher::new(UpOptions {
            instance: instance.clone(),
            rig: self.rig.clone(),
            port: self.port.clone(),
            processes,
            restart: !self.no_restart,
            max_restarts: self.max_restarts,
            extra_args: vec![],
            env: vec![],
            duration: self.seconds.map(Duration::from_secs_f64),
            verbose: true,
            pm_qos: !self.no_pm_qos,
        })?;
        Ok(ExitCode::from(launcher.run(&shutdown) as u8))
    }
}
