use clap::Parser;
use rig_bus::msg::ProcessKind;

fn main() -> std::process::ExitCode {
    let args = rig_controller::process::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Controller, || {
        rig_controller::process::run(args)
    })
}
