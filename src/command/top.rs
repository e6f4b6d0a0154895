//! `rig top`: the live terminal view ([`crate::top::run`]) until `q` or Ctrl-C.

use rig_bus::Instance;
use std::process::ExitCode;

/// `rig top` (no options).
#[derive(clap::Args)]
pub struct TopArgs {}

impl TopArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        crate::top::run(instance)?;
        Ok(ExitCode::SUCCESS)
    }
}
