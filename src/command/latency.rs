//! `rig latency`: the per-process latency percentiles published during `--window` seconds
//! ([`crate::status::collect_latency`]).

use rig_bus::{Bus, Instance};
use std::process::ExitCode;
use std::time::Duration;

/// `rig latency`.
#[derive(clap::Args)]
pub struct LatencyArgs {
    /// Listening window, s (snapshots come once a second).
    #[arg(long, default_value_t = 1.5, value_parser = rig_bus::args::positive_seconds)]
    window: f64,
}

impl LatencyArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        let bus = Bus::open(instance, "rig-latency").map_err(|e| e.to_string())?;
        let rows = crate::status::collect_latency(&bus, Duration::from_secs_f64(self.window))?;
        print!("{}", crate::status::format_latency(&rows));
        Ok(ExitCode::SUCCESS)
    }
}
