//! `rig plot FILE -o out.png`: the options and wording are [`crate::logtools`]'s (which the
//! logger crate's tests compile on their own); this module draws the figure and prints the line
//! saying so.

use std::process::ExitCode;

/// `rig plot` (named apart from the `PlotArgs` it flattens: clap names an argument group after
/// its struct, and two groups of one name are refused).
#[derive(clap::Args)]
pub struct PlotCommand {
    #[command(flatten)]
    args: crate::logtools::PlotArgs,
}

impl PlotCommand {
    pub fn run(&self) -> Result<ExitCode, String> {
        print!("{}", crate::logtools::plot(&self.args)?);
        Ok(ExitCode::SUCCESS)
    }
}
