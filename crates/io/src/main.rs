use rig_bus::msg::ProcessKind;

/// Counts heap allocations; the heartbeat carries the count (a steady loop allocates nothing).
#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn main() -> std::process::ExitCode {
    rig_bus::process::main(
        ProcessKind::Io,
        "The board link: serial port <-> rig/measurement, rig/actuation",
        rig_io::process::run,
    )
}
