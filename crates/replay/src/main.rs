//! `rig-replay LOG.mcap… [--rig FILE] [--set KEY=VALUE …] [-o OUT.mcap]`, run by `rig replay`:
//! the recorded run through the estimator, controller and supervisor code again, compared with
//! the recording. Exit 0 when identical, 1 when it differs (the report names the first
//! difference), 2 on an error (a bad log, rig file or key).

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "rig-replay",
    version,
    about = "Replays a recorded rig run through the stack's laws and compares"
)]
struct Args {
    /// The log: an MCAP file of `rig up` or `rig scenario`, or every part of one run.
    #[arg(required = true, value_name = "LOG.mcap")]
    logs: Vec<PathBuf>,
    /// Replay with this rig file instead of the one stored in the log.
    #[arg(long, value_name = "FILE")]
    rig: Option<PathBuf>,
    /// Change one rig-file key for the replay (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = rig_model::config::parse_set)]
    sets: Vec<(String, String)>,
    /// Write the replay as an MCAP log (same topics; the plant side copied from the recording).
    #[arg(short = 'o', long = "output", value_name = "OUT.mcap")]
    out: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let opts = rig_replay::Options {
        logs: args.logs,
        rig: args.rig,
        sets: args.sets,
        out: args.out,
    };
    match rig_replay::run(&opts) {
        Ok(report) => {
            print!("{}", report.render());
            ExitCode::from(if report.identical() { 0 } else { 1 })
        }
        Err(e) => {
            eprintln!("rig-replay: error: {e}");
            ExitCode::from(2)
        }
    }
}
