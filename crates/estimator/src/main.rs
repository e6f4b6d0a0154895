use clap::Parser;
use rig_bus::msg::ProcessKind;

fn main() -> std::process::ExitCode {
    let args = rig_estimator::process::Args::parse();
    rig_bus::process::exit_on_error(ProcessKind::Estimator, || rig_estimator::process::run(args))
}
