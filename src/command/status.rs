//! `rig status`: listens for `--window` seconds and prints processes, topic rates and the
//! armed state ([`crate::status::status`]).

use rig_bus::{Bus, Instance};
use std::process::ExitCode;
use std::time::Duration;

/// `rig status`.
#[derive(clap::Args)]
pub struct StatusArgs {
    /// Listening window, s.
    #[arg(long, default_value_t = 1.0, value_parser = rig_bus::args::positive_seconds)]
    window: f64,
}

impl StatusArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        let bus = Bus::open(instance, "rig-status").map_err(|e| e.to_string())?;
        print!(
            "{}",
            crate::status::status(&bus, Duration::from_secs_f64(self.window))?
        );
        Ok(ExitCode::SUCCESS)
    }
}
