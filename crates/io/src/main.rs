use rig_bus::msg::ProcessKind;
use rig_io::process::{run, ABOUT};

/// Counts heap allocations; the heartbeat carries the count (a steady loop allocates nothing).
#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn main() -> std::process::ExitCode {
    rig_bus::process::main(ProcessKind::Io, ABOUT, run)
}
