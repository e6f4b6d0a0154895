//! `rig replay` on logs the whole stack wrote (real processes, real MCAP files), with the
//! real `rig` binary: a recording replays identically with its own rig file; a changed balance
//! weight changes the commands and the report names the first frame; a log with process
//! restarts replays segment by segment; a damaged or cut-off log gets a clear error and is
//! never written over.

mod common;

use common::{refused, rig, succeeded};
use std::path::{Path, PathBuf};

use rig_testkit::text;

/// The one MCAP log in `dir`.
fn only_log(dir: &Path) -> PathBuf {
    let logs = rig_testkit::mcap_files(dir);
    assert_eq!(
        logs.len(),
        1,
        "expected one log in {}: {logs:?}",
        dir.display()
    );
    logs[0].clone()
}

/// A 6 s `rig scenario gymnast-balance` log (lock-step, the whole stack).
fn balance_log(dir: &Path) -> PathBuf {
    let out = rig(&[
        &"scenario",
        &"gymnast-balance",
        &"--seconds",
        &"6",
        &"--log-dir",
        &dir,
    ]);
    succeeded(&out, "scenario");
    only_log(dir)
}

#[test]
fn a_recorded_balance_replays_identically_and_a_changed_weight_does_not() {
    let dir = rig_testkit::fresh_dir("rig-replay-e2e");
    let log = balance_log(&dir.join("run"));
    let before = std::fs::read(&log).unwrap();

    // Its own rig file, the same build: identical, and the replay is a log like any other.
    let replayed = dir.join("replay.mcap");
    let out = rig(&[&"replay", &log, &"-o", &replayed]);
    let report = succeeded(&out, "replay");
    assert!(report.lines().any(|l| l == "identical"), "{report}");
    for topic in ["state", "command", "actuation", "safety"] {
        let line = report
            .lines()
            .find(|l| l.starts_with(topic))
            .unwrap_or_else(|| panic!("no {topic} line:\n{report}"));
        assert!(line.contains("identical"), "{line}");
    }
    // The log starts with the run (the logger reads before rig-io starts): the arming is in
    // it, so the supervisor's decisions are compared too, and no segment lacks its start.
    assert!(!report.contains("lacks its first"), "{report}");
    let safety = report.lines().find(|l| l.starts_with("safety")).unwrap();
    assert!(!safety.contains("(0 messages)"), "{safety}");
    let info = rig_record::tools::info(&replayed).expect("the replay's MCAP reads back");
    assert!(info.scan.complete);
    for topic in [
        "/rig/state",
        "/rig/command",
        "/rig/actuation",
        "/rig/measurement",
    ] {
        let ch = info.channel(topic).unwrap_or_else(|| panic!("no {topic}"));
        assert!(ch.count > 900, "{topic}: {} messages", ch.count);
    }

    // A changed balance weight: the commands differ, from the first balancing frame.
    let out = rig(&[&"replay", &log, &"--set", &"controller.balance.lqr_r=4"]);
    let report = text(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{report}\n{}",
        text(&out.stderr)
    );
    let command = report.lines().find(|l| l.starts_with("command")).unwrap();
    assert!(
        command.contains("differ") && command.contains("tau_request"),
        "{command}"
    );
    let first = report
        .lines()
        .find(|l| l.starts_with("differs: first at frame "))
        .unwrap_or_else(|| panic!("no first difference named:\n{report}"));
    let frame: u64 = first["differs: first at frame ".len()..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(frame >= 1, "{first}");
    // The estimator is upstream of the change: still identical.
    let state = report.lines().find(|l| l.starts_with("state")).unwrap();
    assert!(state.contains("identical"), "{state}");

    // A bad key or value is named, as in a rig file; nothing runs.
    let out = rig(&[&"replay", &log, &"--set", &"controller.balance.lqr_rr=4"]);
    refused(&out, "lqr_rr");
    let out = rig(&[&"replay", &log, &"--set", &"controller.balance.lqr_r=-1"]);
    refused(&out, "controller.balance.lqr_r");

    // Scored as the scenario (open loop, and said so).
    let out = rig(&[&"replay", &log, &"--score", &"gymnast-balance"]);
    let report = text(&out.stdout);
    assert!(report.contains("open loop"), "{report}");
    assert!(report.contains("|tau| <= 3.823"), "{report}");

    // The recording and its replay, drawn over each other.
    let png = dir.join("cmp.png");
    let out = rig(&[&"plot", &log, &replayed, &"-o", &png]);
    succeeded(&out, "plot");
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);

    // The input was never touched.
    assert_eq!(std::fs::read(&log).unwrap(), before);
}

/// Where the first chunk record of more than 1 kB starts in an MCAP file, and its length:
/// records are an opcode byte (0x06 a chunk), a little-endian u64 length and the content,
/// after the 8-byte magic.
fn first_big_chunk(bytes: &[u8]) -> Option<(usize, usize)> {
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().ok()?) as usize;
        let start = at + 9;
        if start.checked_add(len)? > bytes.len() {
            return None;
        }
        if op == 0x06 && len > 1024 {
            return Some((start, len));
        }
        at = start + len;
    }
    None
}

#[test]
fn a_damaged_or_cut_off_log_is_refused_clearly_and_never_written_over() {
    let dir = rig_testkit::fresh_dir("rig-replay-bad");
    let log = balance_log(&dir.join("run"));
    let bytes = std::fs::read(&log).unwrap();

    // Cut off in the middle (a logger killed mid-chunk, without `rig log recover`).
    let cut = rig_testkit::write_file(&dir, "cut.mcap", &bytes[..bytes.len() / 2]);
    let out = rig(&[&"replay", &cut]);
    let err = refused(&out, "cut.mcap");
    assert!(err.contains("rig log recover"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(std::fs::read(&cut).unwrap(), &bytes[..bytes.len() / 2]);

    // Damaged bytes inside a chunk (its CRC no longer matches). In the middle of the first
    // big chunk's records: a fixed offset in the file fell between chunks now and then (a
    // message index, which no CRC covers), as the log's size varies from run to run.
    let mut damaged = bytes.clone();
    let (start, len) = first_big_chunk(&bytes).expect("a chunk of more than 1 kB in the log");
    let mid = start + len / 2;
    for b in &mut damaged[mid..mid + 64] {
        *b ^= 0x5a;
    }
    let bad = rig_testkit::write_file(&dir, "damaged.mcap", &damaged);
    let out = rig(&[&"replay", &bad]);
    let err = refused(&out, "damaged.mcap");
    assert!(!err.contains("panicked"), "{err}");

    // Not MCAP at all.
    let junk = rig_testkit::write_file(&dir, "junk.mcap", b"not a log");
    let out = rig(&[&"replay", &junk]);
    refused(&out, "not an MCAP file");

    // The output may not be the input, by any name.
    let alias = dir.join("run").join(".").join(log.file_name().unwrap());
    let out = rig(&[&"replay", &log, &"-o", &alias]);
    refused(&out, "the log being replayed");
    assert_eq!(std::fs::read(&log).unwrap(), bytes);
}

/// A `rig chaos` log: the controller, the estimator and the supervisor each killed and
/// restarted by `rig up`. Each restart is a segment; every segment replays identically.
#[test]
fn a_log_with_process_restarts_replays_segment_by_segment() {
    let dir = rig_testkit::fresh_dir("rig-replay-chaos");
    let logs = dir.join("logs");
    let out = rig(&[
        &"chaos",
        &"--faults",
        &"kill",
        &"--processes",
        &"controller,estimator,supervisor",
        &"--rounds",
        &"1",
        &"--seconds",
        &"30",
        &"--log-dir",
        &logs,
    ]);
    succeeded(&out, "chaos");
    let files = rig_testkit::mcap_files(&logs);
    assert!(!files.is_empty());
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"replay"];
    args.extend(files.iter().map(|p| p as &dyn AsRef<std::ffi::OsStr>));
    let out = rig(&args);
    let report = text(&out.stdout);
    for p in ["rig-controller", "rig-estimator", "rig-supervisor"] {
        let n = report
            .lines()
            .filter(|l| l.trim_start().starts_with(p))
            .count();
        assert!(n >= 2, "{p}: {n} segments, expected a restart:\n{report}");
    }
    assert!(out.status.success(), "{report}\n{}", text(&out.stderr));
    assert!(report.lines().any(|l| l == "identical"), "{report}");
}
