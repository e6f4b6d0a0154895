use clap::Parser;
use rig_bus::msg::ProcessKind;

fn main() -> std::process::ExitCode {
    let args = rig_io::process::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Io, || rig_io::process::run(args))
}
