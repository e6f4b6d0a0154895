use rig_bus::msg::ProcessKind;

fn main() -> std::process::ExitCode {
    rig_bus::process::main(
        ProcessKind::Bridge,
        "Foxglove WebSocket live view: every topic, run-time parameters, remote disarm / e-stop",
        rig_bridge::run,
    )
}
