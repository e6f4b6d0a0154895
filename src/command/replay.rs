//! `rig replay LOG.mcap [--rig FILE] [--set KEY=VALUE ...] [-o OUT.mcap]`: a recorded run
//! through the estimator, controller and supervisor code again (crates/replay), compared with
//! the recording. Exit 0 and `identical` when every state, command, actuation and safety
//! decision is reproduced; exit 1 naming the first difference otherwise. The loop is open:
//! the plant's motion is the recording's (docs/REPLAY.md).

use std::path::PathBuf;
use std::process::ExitCode;

/// `rig replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The log: an MCAP file of `rig up` or `rig scenario`, or every part of one run.
    #[arg(required = true, value_name = "LOG.mcap")]
    pub logs: Vec<PathBuf>,
    /// Replay with this rig file instead of the one stored in the log.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Change one rig-file key for the replay (repeatable), e.g.
    /// `--set controller.balance.lqr_r=2`; a bad key or value is named as in a rig file.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = rig_model::config::parse_set)]
    pub sets: Vec<(String, String)>,
    /// Write the replay as an MCAP log (same topics; the plant side copied from the recording).
    #[arg(short = 'o', long = "output", value_name = "OUT.mcap")]
    pub out: Option<PathBuf>,
    /// Also score the replay with a scenario's targets (open loop: the plant did not react to
    /// the replayed commands, so only what the commands alone decide can change).
    #[arg(long, value_name = "SCENARIO")]
    pub score: Option<String>,
}

impl ReplayArgs {
    pub fn run(&self) -> Result<ExitCode, String> {
        let report = rig_replay::run(&rig_replay::Options {
            logs: self.logs.clone(),
            rig: self.rig.clone(),
            sets: self.sets.clone(),
            out: self.out.clone(),
        })?;
        print!("{}", report.render());
        let mut ok = report.identical();
        if let Some(name) = &self.score {
            let (passed, text) = rig_harness::scenario::score_replay(name, &report)?;
            print!("{text}");
            // With --score the exit code is the score's: the replay is expected to differ.
            ok = passed;
        }
        Ok(if ok {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        })
    }
}
