use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = rig_rogue::Args::parse();
    rig_bus::process::exit_on_error(args.role.kind(), || rig_rogue::run(args))
}
