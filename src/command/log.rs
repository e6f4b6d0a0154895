//! `rig log info|recover|csv`: the shape and wording are [`crate::logtools`]'s (which the
//! logger crate's tests compile on their own); this module runs them and prints the text.

use crate::logtools::{run_log, LogCmd};
use std::process::ExitCode;

/// `rig log`.
#[derive(clap::Args)]
pub struct LogArgs {
    #[command(subcommand)]
    cmd: LogCmd,
}

impl LogArgs {
    pub fn run(&self) -> Result<ExitCode, String> {
        print!("{}", run_log(&self.cmd)?);
        Ok(ExitCode::SUCCESS)
    }
}
