//! `rig-logger [--instance NAME] [--rig FILE] [--log-dir DIR]`: writes every topic of the stack
//! instance to MCAP until SIGINT/SIGTERM, then finishes the file. See the library docs.

use rig_bus::msg::ProcessKind;
use std::path::PathBuf;

const ABOUT: &str = "Writes every topic of a rig stack to MCAP";

/// Its own flags, not [`rig_bus::process::CommonArgs`]: a logger is never one of a standby
/// pair.
#[derive(clap::Args, Debug)]
struct Args {
    /// Stack instance (default: $RIG_INSTANCE, else "default").
    #[arg(long)]
    instance: Option<String>,
    /// Rig file (default: the compiled-in rigs/gymnast.toml).
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Output directory (default: the rig file's logging.directory, "logs").
    #[arg(long)]
    log_dir: Option<PathBuf>,
}

/// Counts heap allocations; the heartbeat carries the count (a steady loop allocates nothing).
#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn main() -> std::process::ExitCode {
    rig_bus::process::main(ProcessKind::Logger, ABOUT, |args: Args| {
        let shutdown = rig_bus::Shutdown::install();
        let instance = rig_bus::Instance::resolve(args.instance.as_deref())?;
        let mut opts = rig_logger::LoggerOptions::new(instance);
        opts.rig = args.rig;
        opts.log_dir = args.log_dir;
        rig_logger::run(&opts, &shutdown).map(|_files| ())
    })
}
