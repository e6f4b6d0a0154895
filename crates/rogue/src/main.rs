fn main() -> std::process::ExitCode {
    // Its name is its own; the kind it stands in for (its error lines' prefix) is a flag.
    let args: rig_rogue::Args = rig_bus::process::parse_args("rig-rogue", rig_rogue::ABOUT);
    rig_bus::process::exit_on_error(args.role.kind(), || rig_rogue::run(args))
}
