//! The `rig` binary on bad command lines and closed pipes: a clear error naming the argument
//! and its range, exit status 2, and never a panic message.

use rig_testkit::logs::write_sample_log;
use std::path::PathBuf;
use std::process::{Command, Stdio};

fn rig() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_rig"))
}

/// Runs `rig ARGS` (no stack is started: every one is refused at parsing): status and stderr.
fn refused(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(rig())
        .args(args)
        .args(["--instance", &format!("t{}cli", std::process::id())])
        .stdin(Stdio::null())
        .output()
        .expect("run rig");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn negative_nan_and_infinite_durations_are_refused_by_name() {
    for (args, name) in [
        (vec!["up", "--seconds=-1"], "--seconds"),
        (vec!["up", "--seconds", "inf"], "--seconds"),
        (vec!["status", "--window", "nan"], "--window"),
        (vec!["latency", "--window=-0.5"], "--window"),
        (
            vec!["scenario", "gymnast-balance", "--seconds=-20"],
            "--seconds",
        ),
        (vec!["chaos", "--seconds", "NaN"], "--seconds"),
        (
            vec!["scenario", "gymnast-robust", "--perturb", "95"],
            "--perturb",
        ),
        (vec!["scenario", "iwip-robust", "--plants", "0"], "--plants"),
        (vec!["bench", "--rate", "0"], "--rate"),
    ] {
        let (code, err) = refused(&args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(
            err.contains(name),
            "{args:?}: the error does not name {name}: {err}"
        );
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// `rig log info FILE | head -1` and `rig log csv FILE state | head -c 1`: the reader is gone
/// when rig writes (here it closes before rig has read the log); rig ends without a panic
/// message (by SIGPIPE, as any Unix tool does).
#[test]
fn a_closed_pipe_ends_a_report_quietly() {
    let dir = rig_testkit::fresh_dir("rig-cli-e2e");
    let log = write_sample_log(
        &dir,
        "cli",
        rig_model::config::GYMNAST_TOML,
        "gymnast",
        20_000,
    );
    let l = log.to_str().unwrap();
    for args in [vec!["log", "info", l], vec!["log", "csv", l, "state"]] {
        let mut child = Command::new(rig())
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("run rig");
        // The read end goes at once: rig's first write finds the pipe closed.
        drop(child.stdout.take());
        let out = child.wait_with_output().expect("wait");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !err.contains("panicked"),
            "{args:?}: a panic on a closed pipe: {err}"
        );
        assert_ne!(
            out.status.code(),
            Some(101),
            "{args:?}: exit status of a panic: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A runtime root open to other users (here `$XDG_RUNTIME_DIR/rig` with mode 0777, as a
/// world-writable `/tmp/rig` made by someone else would be) is refused by every process before
/// it joins the bus, naming the path and the mode; `rig status` likewise.
#[test]
fn a_runtime_root_open_to_others_is_refused() {
    use std::os::unix::fs::PermissionsExt;
    let xdg = rig_testkit::fresh_dir("rig-cli-xdg");
    std::fs::create_dir_all(xdg.join("rig")).unwrap();
    std::fs::set_permissions(xdg.join("rig"), std::fs::Permissions::from_mode(0o777)).unwrap();
    for (bin, args) in [
        (
            rig_testkit::binary("rig-estimator"),
            vec!["--instance", "t1xdg"],
        ),
        (rig(), vec!["status", "--instance", "t1xdg"]),
    ] {
        let out = Command::new(&bin)
            .args(&args)
            .env("XDG_RUNTIME_DIR", &xdg)
            .stdin(Stdio::null())
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "{bin:?} accepted a root open to others: {err}"
        );
        assert!(
            err.contains(&xdg.join("rig").display().to_string()) && err.contains("0777"),
            "{bin:?}: the refusal does not name the path and mode: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    let _ = std::fs::remove_dir_all(&xdg);
}

/// Every process, and `rig up`, on bad input from outside: a rig file that is not there, one
/// with a value out of range, one that is not TOML, an instance name that cannot be a file name,
/// a negative duration. Each exits non-zero with one clear line naming what is wrong, and none
/// prints a panic message.
#[test]
fn every_process_refuses_bad_input_without_panicking() {
    let dir = rig_testkit::fresh_dir("rig-cli-bad");
    let range = rig_testkit::write_file(
        &dir,
        "range.toml",
        rig_model::config::GYMNAST_TOML.replace("link1_mass_kg = 0.576", "link1_mass_kg = -1"),
    );
    let garbage = rig_testkit::write_file(&dir, "garbage.toml", b"[rig\nkind = \"gymnast\x00\"\n");
    let (r, g) = (range.to_str().unwrap(), garbage.to_str().unwrap());
    let inst = format!("t{}bad", std::process::id());
    let cases: Vec<(&str, Vec<&str>, &str)> = [
        "rig-io",
        "rig-estimator",
        "rig-controller",
        "rig-supervisor",
        "rig-logger",
        "rig-simplant",
    ]
    .into_iter()
    .flat_map(|p| {
        [
            (
                p,
                vec!["--rig", "/nonexistent/rig.toml"],
                "/nonexistent/rig.toml",
            ),
            (p, vec!["--rig", r], "plant.link1_mass_kg"),
            (p, vec!["--rig", g], "garbage.toml"),
            (p, vec!["--instance", "no/such name"], "instance"),
        ]
    })
    .chain([
        ("rig", vec!["up", "--rig", r], "plant.link1_mass_kg"),
        ("rig", vec!["up", "--rig", g], "garbage.toml"),
        ("rig", vec!["up", "--instance", "no/such name"], "instance"),
        // A simulator's fault on an instance without one (a real board cannot be reset).
        ("rig", vec!["sim", "reset"], "no simulated board"),
        // Each process's own numeric flags.
        ("rig-io", vec!["--baud", "0"], "--baud"),
        (
            "rig-io",
            vec!["--lockstep-deadline-ms=-1"],
            "--lockstep-deadline-ms",
        ),
        (
            "rig-supervisor",
            vec!["--lockstep-deadline-ms", "0"],
            "--lockstep-deadline-ms",
        ),
        ("rig-simplant", vec!["--duration=-1"], "--duration"),
        ("rig-simplant", vec!["--duration", "nan"], "--duration"),
        ("rig-simplant", vec!["--arm-gate-s", "inf"], "--arm-gate-s"),
        (
            "rig-simplant",
            vec!["--lock-step-timeout-ms", "0"],
            "--lock-step-timeout-ms",
        ),
        (
            "rig-simplant",
            vec!["--answer-delay-us", "18446744073709551615"],
            "--answer-delay-us",
        ),
        (
            "rig-simplant",
            vec!["--pc-latency-us=-5"],
            "--pc-latency-us",
        ),
        ("rig-simplant", vec!["check", "--seconds=-20"], "--seconds"),
        (
            "rig-simplant",
            vec!["check", "--tolerance", "nan"],
            "--tolerance",
        ),
        ("rig-simplant", vec!["check", "--lqr-r", "0"], "--lqr-r"),
        (
            "rig-simplant",
            vec!["check", "--accel-std=-1"],
            "--accel-std",
        ),
        (
            "rig-simplant",
            vec!["bench-lockstep", "--seconds", "inf"],
            "--seconds",
        ),
    ])
    .collect();
    for (bin, args, names) in cases {
        let mut cmd = Command::new(rig_testkit::binary(bin));
        cmd.args(&args).stdin(Stdio::null());
        // A subcommand of a process (`rig-simplant check`) takes no --instance.
        let takes_instance = bin == "rig" || args[0].starts_with('-');
        if takes_instance && !args.contains(&"--instance") {
            cmd.args(["--instance", &inst]);
        }
        let out = cmd.output().expect("run");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{bin} {args:?} was accepted: {err}");
        assert!(
            err.contains(names),
            "{bin} {args:?}: the error does not name {names}: {err}"
        );
        assert!(!err.contains("panicked"), "{bin} {args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
