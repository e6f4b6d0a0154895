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
    /// Foxglove live view (rig-bridge) on HOST:PORT, or "off" (default: the rig file's
    /// live.foxglove, shipped 127.0.0.1:8765).
    #[arg(long, value_name = "ADDR|off")]
    foxglove: Option<String>,
    /// Hot standby: two instances each of the estimator, the controller and the supervisor;
    /// either takes over when the other dies or hangs, without a lost frame (the rig file's
    /// `standby.enabled`; docs/STANDBY.md).
    #[arg(long)]
    standby: bool,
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
        if self.only.is_empty()
            && self.foxglove_addr()?.is_some()
            && !without.contains(&ProcessKind::Bridge)
        {
            processes.push(ProcessKind::Bridge);
        }
        Ok(processes)
    }

    /// The live view's address (None: off): `--foxglove`, else the rig file's `live.foxglove`.
    fn foxglove_addr(&self) -> Result<Option<String>, String> {
        let addr = match &self.foxglove {
            Some(a) => a.clone(),
            None => rig_model::RigFile::load(self.rig.as_deref())?.live.foxglove,
        };
        Ok((addr != "off").then_some(addr))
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
            // The bridge is told the address so `--foxglove` wins over the rig file.
            extra_args: match self.foxglove_addr()? {
                Some(a) => vec![(ProcessKind::Bridge, vec!["--foxglove".into(), a])],
                None => vec![],
            },
            env: vec![],
            duration: self.seconds.map(Duration::from_secs_f64),
            verbose: true,
            pm_qos: !self.no_pm_qos,
            standby: self.standby,
        })?;
        Ok(ExitCode::from(launcher.run(&shutdown) as u8))
    }
}
