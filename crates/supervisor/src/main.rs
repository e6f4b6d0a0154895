use clap::Parser;
use rig_bus::msg::ProcessKind;

/// Counts heap allocations; the heartbeat carries the count (a steady loop allocates nothing).
#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn main() -> std::process::ExitCode {
    let args = rig_supervisor::process::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Supervisor, || {
        rig_supervisor::process::run(args)
    })
}
