//! `rig clean [--force | --stale [--logs]]`: what killed processes left behind, removed
//! ([`rig_launch::clean`]); one line per thing removed.

use rig_bus::Instance;
use std::process::ExitCode;

/// `rig clean`.
#[derive(clap::Args)]
pub struct CleanArgs {
    /// Also remove the instance's iceoryx2 state and shared memory (nothing may run in it).
    #[arg(long)]
    force: bool,
    /// Every stopped instance under the runtime root (runs of bench, scenario, chaos, tests):
    /// remove its iceoryx2 state and shared memory; instances in use are left alone.
    #[arg(long, conflicts_with = "force")]
    stale: bool,
    /// With --stale: their logs too.
    #[arg(long, requires = "stale")]
    logs: bool,
}

impl CleanArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        if self.stale {
            print!("{}", rig_launch::clean::clean_stale(self.logs)?);
        } else {
            print!("{}", rig_launch::clean::clean(instance, self.force)?);
        }
        Ok(ExitCode::SUCCESS)
    }
}
