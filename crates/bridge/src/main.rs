use clap::Parser;
use rig_bus::msg::ProcessKind;

fn main() -> std::process::ExitCode {
    let args = rig_bridge::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Bridge, || rig_bridge::run(args))
}
