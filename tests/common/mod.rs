//! Shared helpers of the end-to-end tests that the test kit (`rig_testkit`: binaries, child
//! processes, instance names) does not have.
#![allow(dead_code)]

use std::time::{Duration, Instant};

/// The deadline (ms) rig-io and the supervisor wait for a frame's answer in a lock-step stack.
pub const LOCKSTEP_DEADLINE_MS: u32 = 2000;

/// Sets `rig` for a lock-step run that the simulator holds at its arming gate, and opens a
/// private instance (`t<pid><tag>`, its logs in its runtime directory) and a bus in it. The
/// caller opens its readers on the bus before [`start_lockstep_armed`].
pub fn lockstep_instance(
    rig: &mut rig_model::RigFile,
    tag: &str,
) -> (rig_launch::clean::PrivateInstance, rig_bus::Bus) {
    rig.simulation.lock_step = true;
    rig.simulation.hold_until_command = false;
    // In lock-step a host stall has no physical consequence: wall-clock limits far beyond it,
    // as `rig scenario` sets them.
    let d = LOCKSTEP_DEADLINE_MS;
    rig.simulation.lock_step_timeout_ms = 3 * d;
    // The simulator stands at its arming gate until armed: the newest measurement may age
    // while a loaded machine gets to the arm request.
    rig.safety.stale_measurement_ms = 10_000;
    rig.safety.stale_state_ms = 10_000;
    rig.timing.heartbeat_timeout_ms = 2 * d;
    rig.safety.max_consecutive_deadline_misses = 50;
    let private =
        rig_launch::clean::PrivateInstance::new(&format!("t{}{tag}", std::process::id()), true)
            .unwrap();
    rig.logging.directory = private.instance.runtime_dir().join("logs");
    let bus = rig_bus::Bus::open(&private.instance, "rig-test").unwrap();
    (private, bus)
}

/// Starts the lock-step stack of [`lockstep_instance`] (the simulator's arming gate at 0.2 s),
/// waits until the simulator stands at the gate with a valid estimate (`beats`, `states`), and
/// arms it there.
pub fn start_lockstep_armed(
    private: &rig_launch::clean::PrivateInstance,
    bus: &rig_bus::Bus,
    rig: &rig_model::RigFile,
    states: &rig_bus::Sub<rig_bus::msg::State>,
    beats: &rig_bus::Sub<rig_bus::msg::Heartbeat>,
) -> rig_launch::stack::StackRun {
    use rig_bus::msg::{operator, simplant_state, ProcessKind};
    let lockstep = vec![
        "--lockstep-deadline-ms".to_string(),
        LOCKSTEP_DEADLINE_MS.to_string(),
    ];
    let args = vec![
        (ProcessKind::Io, lockstep.clone()),
        (ProcessKind::Supervisor, lockstep),
        (
            ProcessKind::Simplant,
            vec!["--arm-gate-s".to_string(), "0.2".to_string()],
        ),
    ];
    let stack = rig_launch::stack::StackRun::start(private.instance.clone(), rig, &[], args, false)
        .expect("stack start");
    let start = Instant::now();
    let (mut at_gate, mut valid) = (false, false);
    while !(at_gate && valid) {
        assert!(start.elapsed() < Duration::from_secs(30), "stack not up");
        beats.drain(|b| {
            at_gate |=
                b.process == ProcessKind::Simplant as u8 && b.state & simplant_state::AT_GATE != 0
        });
        valid |= states.latest().is_some_and(|s| s.valid == 1);
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut armed = Err(String::new());
    for _ in 0..20 {
        armed = rig_launch::operator::request(bus, operator::ARM, Duration::from_millis(500));
        if armed.is_ok() {
            break;
        }
    }
    armed.expect("arm at the arming gate");
    stack
}

/// Runs the built `rig` with `args` (strings and paths alike) to completion, stdin closed.
pub fn rig(args: &[&dyn AsRef<std::ffi::OsStr>]) -> std::process::Output {
    rig_testkit::run_output(env!("CARGO_BIN_EXE_rig"), args)
}

/// Asserts that `rig` `what` succeeded (its stdout and stderr in the failure); its stdout.
#[track_caller]
pub fn succeeded(out: &std::process::Output, what: &str) -> String {
    let stdout = rig_testkit::text(&out.stdout);
    assert!(
        out.status.success(),
        "{what} failed:\n{stdout}\n{}",
        rig_testkit::text(&out.stderr)
    );
    stdout
}

/// Asserts that `rig` refused with an error (exit code 2: nothing ran) whose stderr names
/// `needle`; its stderr.
#[track_caller]
pub fn refused(out: &std::process::Output, needle: &str) -> String {
    let err = rig_testkit::text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "no {needle:?} in: {err}");
    err
}
