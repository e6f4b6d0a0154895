use clap::Parser;
use rig_bus::msg::ProcessKind;

/// Counts heap allocations; the heartbeat carries the count (a steady loop allocates nothing).
#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn main() -> std::process::ExitCode {
    let args = rig_io::process::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Io, || rig_io::process::run(args))
}
