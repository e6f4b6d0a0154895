//! `rig replay LOG.mcap [--rig FILE] [--set KEY=VALUE ...] [-o OUT.mcap]`: a recorded run
//! through the estimator, controller and supervisor code again, compared with the recording.
//! The replay is the `rig-replay` binary's (crates/replay), so the launcher links none of the
//! laws; `--score` reads the replay's log back and scores it here. Exit 0 and `identical` when every state, command, actuation and safety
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
    /// Runs `rig-replay` (its report on stdout, its errors on stderr) and, with `--score`,
    /// scores the replay's log.
    pub fn run(&self) -> Result<ExitCode, String> {
        let binary = rig_launch::up::tool("rig-replay")?;
        // --score reads the replay back from its log: the user's -o, else a file of our own.
        let scratch = match (&self.score, &self.out) {
            (Some(_), None) => Some(
                std::env::temp_dir().join(format!("rig-replay-score-{}.mcap", std::process::id())),
            ),
            _ => None,
        };
        let out = self.out.as_ref().or(scratch.as_ref());
        let mut cmd = std::process::Command::new(&binary);
        cmd.args(&self.logs);
        if let Some(rig) = &self.rig {
            cmd.arg("--rig").arg(rig);
        }
        for (key, value) in &self.sets {
            cmd.arg("--set").arg(format!("{key}={value}"));
        }
        if let Some(out) = out {
            cmd.arg("-o").arg(out);
        }
        let status = cmd.status();
        // Our scratch log goes whatever happened (an error may leave part of one).
        let drop_scratch = || {
            if let Some(p) = &scratch {
                let _ = std::fs::remove_file(p);
            }
        };
        let status = match status {
            Ok(s) => s,
            Err(e) => return Err(format!("cannot run {}: {e}", binary.display())),
        };
        if !matches!(status.code(), Some(0 | 1)) {
            drop_scratch();
        }
        let code = match status.code() {
            // 0 identical, 1 differs: the replay ran.
            Some(c @ (0 | 1)) => c as u8,
            // rig-replay named the error on stderr.
            Some(c) => return Ok(ExitCode::from(c.clamp(1, 255) as u8)),
            None => return Err(format!("{} was killed ({status})", binary.display())),
        };
        let Some(name) = &self.score else {
            return Ok(ExitCode::from(code));
        };
        let out = out.expect("--score always writes a log");
        let scored = rig_record::Recording::load(std::slice::from_ref(out))
            .and_then(|replay| rig_harness::scenario::score_replay(name, &replay));
        drop_scratch();
        let (passed, text) = scored?;
        print!("{text}");
        // With --score the exit code is the score's: the replay is expected to differ.
        Ok(if passed {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        })
    }
}
