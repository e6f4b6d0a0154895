use clap::Parser;
use rig_bus::msg::ProcessKind;

fn main() -> std::process::ExitCode {
    let args = rig_supervisor::process::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Supervisor, || {
        rig_supervisor::process::run(args)
    })
}
