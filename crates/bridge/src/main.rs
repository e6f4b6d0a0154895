use rig_bridge::{run, ABOUT};
use rig_bus::msg::ProcessKind;

fn main() -> std::process::ExitCode {
    rig_bus::process::main(ProcessKind::Bridge, ABOUT, run)
}
