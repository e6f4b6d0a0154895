//! `rig`: run, watch and operate a pendulum-rig stack. See README.md.
//!
//! Parses the command line and dispatches to the subcommand's module (`rig::command`); an
//! error is printed as `rig: error: …` with exit code 2.

use clap::Parser;
use rig::command::Command;
use rig_bus::Instance;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "rig",
    version,
    about = "Multi-process real-time control stack for pendulum rigs"
)]
struct Cli {
    /// Stack instance (isolates stacks on one machine); default: $RIG_INSTANCE or "default".
    #[arg(long, global = true)]
    instance: Option<String>,
    #[command(subcommand)]
    cmd: Command,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !cli.cmd.owns_a_stack() {
        // A report piped into `head` ends as any Unix tool does when its reader goes: quietly,
        // by SIGPIPE, instead of a panic in `print!` on EPIPE. Commands that run a stack keep
        // Rust's default (ignored, writes fail) so that they still stop it cleanly.
        // SAFETY: restoring the default disposition of one signal, before any thread starts.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    let run = Instance::resolve(cli.instance.as_deref())
        .map_err(|e| e.to_string())
        .and_then(|instance| cli.cmd.run(&instance));
    match run {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rig: error: {e}");
            ExitCode::from(2)
        }
    }
}
