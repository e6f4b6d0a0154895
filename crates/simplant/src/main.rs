//! `rig-simplant`: thin entry point; everything is in the library ([`rig_simplant::process`]).

use clap::Parser;
use rig_bus::msg::ProcessKind;

/// Counts heap allocations; the heartbeat carries the count (a steady loop allocates nothing).
#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn main() -> std::process::ExitCode {
    let args = rig_simplant::cli::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Simplant, || rig_simplant::process::run(args))
}
