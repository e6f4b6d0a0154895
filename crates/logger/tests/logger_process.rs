//! The real `rig-logger` binary against real iceoryx2 and real files: round trip of known
//! values, SIGKILL mid-run then `recover`, a restart writing a new file, rotation, and `plot`
//! on a real file. Build the binary first: `cargo build -p rig-logger`.

mod common;

use common::*;
use std::collections::BTreeMap;
use std::time::Duration;

const PERIOD: Duration = Duration::from_millis(4);
const CONTROL: [&str; 4] = [
    "/rig/measurement",
    "/rig/state",
    "/rig/command",
    "/rig/actuation",
];

/// seqs per control topic, and every value checked against what was published.
fn check_file(path: &std::path::Path) -> BTreeMap<String, Vec<u64>> {
    let mut seqs: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (topic, _, v) in read_messages(path) {
        if CONTROL.contains(&topic.as_str()) {
            check_values(&topic, &v);
            seqs.entry(topic)
                .or_default()
                .push(v["stamp"]["seq"].as_u64().unwrap());
        }
    }
    seqs
}

/// utime + stime of a process, in clock ticks (10 ms).
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    f.get(11).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0)
        + f.get(12).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0)
}

/// The logger's CPU time while `f` runs, in clock ticks.
fn cpu_ticks_during(logger: &Logger, f: impl FnOnce()) -> u64 {
    let before = cpu_ticks(logger.child.pid());
    f();
    cpu_ticks(logger.child.pid()) - before
}

#[test]
fn round_trip_every_seq_and_value() {
    let env = Env::new("rt");
    let (_bus, pubs, logger) = env.start_logging(&[]);
    let n = 600;
    let cpu = cpu_ticks_during(&logger, || {
        pubs.run(1, n, PERIOD, |seq| (200..400).contains(&seq));
    });
    eprintln!(
        "rig-logger CPU while logging {n} cycles of 4 topics at 250 Hz: {} ms ({:.1} us per cycle)",
        cpu * 10,
        cpu as f64 * 10_000.0 / n as f64
    );
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(logger.stop(), 0, "rig-logger exit code after SIGTERM");

    let files = env.files();
    assert_eq!(files.len(), 1, "{files:?}");
    let seqs = check_file(&files[0]);
    for topic in CONTROL {
        let got = seqs.get(topic).cloned().unwrap_or_default();
        assert_eq!(
            got,
            (1..=n).collect::<Vec<_>>(),
            "{topic}: every seq, in order"
        );
    }
    let size = std::fs::metadata(&files[0]).unwrap().len();
    eprintln!(
        "{}: {size} bytes, {:.1} bytes per control message",
        files[0].display(),
        size as f64 / (4 * n) as f64
    );

    // The tools agree: complete, no gaps, metadata present.
    let info = rig_record::tools::info(&files[0]).unwrap();
    assert!(info.scan.complete, "{info}");
    for topic in CONTROL {
        let c = info.channel(topic).unwrap();
        assert_eq!(c.count, n);
        assert_eq!(c.seq.as_ref().unwrap().gaps, 0);
    }
    let rig = info.metadata("rig").unwrap();
    assert!(rig["text"].contains("[logging]"));
    assert!(info.metadata("software").unwrap()["rig-logger"].starts_with(env!("CARGO_PKG_VERSION")));
    assert_eq!(info.metadata("logger").unwrap()["start"], "1");
    assert_eq!(
        info.metadata("logger_stats").unwrap()["dropped_queue_full_total"],
        "0"
    );
    // Channels for every topic exist even when nothing was published on them.
    for t in [
        "/rig/safety",
        "/rig/truth",
        "/rig/lifecycle",
        "/rig/latency/io",
        "/log",
        "/rig/heartbeat",
    ] {
        assert!(info.channel(t).is_some(), "{t} missing:\n{info}");
    }
    assert!(
        info.channel("/rig/heartbeat").unwrap().count > 0,
        "the logger's own heartbeats"
    );

    // CSV of one topic: header row and one row per message.
    let mut out = Vec::new();
    let rows = rig_record::tools::csv(&files[0], "state", &mut out).unwrap();
    assert_eq!(rows, n);
    let text = String::from_utf8(out).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        header.starts_with("log_time_ns,stamp.seq,stamp.t_rx_ns,t_board_s,theta,phi,theta_dot"),
        "{header}"
    );
    assert_eq!(text.lines().count() as u64, n + 1);
}

#[test]
fn sigkill_then_recover_then_restart_writes_a_new_file() {
    let env = Env::new("kill");
    let (bus, pubs, logger) = env.start_logging(&[]);
    // 2.5 s at 250 Hz: several flushes (flush_ms = 500 in rigs/gymnast.toml).
    let n = 625;
    let sent = pubs.run(1, n, PERIOD, |_| false);
    logger.kill();
    let killed_at = rig_bus::now_ns();

    let files = env.files();
    assert_eq!(files.len(), 1, "{files:?}");
    let crashed = files[0].clone();
    let info = rig_record::tools::info(&crashed).unwrap();
    assert!(
        !info.scan.complete,
        "a SIGKILLed file cannot be complete:\n{info}"
    );
    assert!(info.to_string().contains("TRUNCATED"));

    let out = env.dir.join("recovered.mcap");
    let report = rig_record::tools::recover(&crashed, &out).unwrap();
    assert!(report.messages > 0, "{report}");
    // Everything published more than one flush period (plus slack) before the kill is there.
    let flushed_before = killed_at - 500_000_000 - 400_000_000;
    let must = sent.iter().filter(|t| **t < flushed_before).count() as u64;
    assert!(
        must > 250,
        "test published too little before the last flush ({must})"
    );
    let seqs = check_file(&out);
    eprintln!("{report}; {must} of {n} samples were published before the last flush");
    for topic in CONTROL {
        let got = seqs.get(topic).cloned().unwrap_or_default();
        assert!(
            got.len() as u64 >= must,
            "{topic}: {} recovered, {must} were published before the last flush",
            got.len()
        );
        assert_eq!(
            got,
            (1..=got.len() as u64).collect::<Vec<_>>(),
            "{topic}: no holes"
        );
    }
    let rinfo = rig_record::tools::info(&out).unwrap();
    assert!(rinfo.scan.complete, "{rinfo}");
    assert!(
        rinfo.metadata("rig").is_some(),
        "metadata survives recovery"
    );
    assert!(
        rig_record::tools::recover(&crashed, &out).is_err(),
        "no overwrite"
    );

    // A restarted logger writes a new file, and says it is the second start.
    let logger = env.start_logger(&bus, &[]);
    pubs.run(1, 50, PERIOD, |_| false);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(logger.stop(), 0);
    let files = env.files();
    assert_eq!(files.len(), 2, "{files:?}");
    let second = files.iter().find(|f| **f != crashed).unwrap();
    let info2 = rig_record::tools::info(second).unwrap();
    assert!(info2.scan.complete);
    assert_eq!(info2.metadata("logger").unwrap()["start"], "2");
    assert_eq!(info2.channel("/rig/measurement").unwrap().count, 50);
}

#[test]
fn rotation_by_time_splits_into_complete_files() {
    let env = Env::new("rot");
    let rig = rig_testkit::write_file(
        &env.dir,
        "rig.toml",
        rig_model::config::GYMNAST_TOML.replace("rotate_s = 600", "rotate_s = 1"),
    );
    let (_bus, pubs, logger) = env.start_logging(&["--rig", rig.to_str().unwrap()]);
    let n = 700; // 2.8 s
    pubs.run(1, n, PERIOD, |_| false);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(logger.stop(), 0);
    let files = env.files();
    assert!(
        files.len() >= 3,
        "expected >= 3 files for 2.8 s at rotate_s = 1: {files:?}"
    );
    let mut all: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (i, f) in files.iter().enumerate() {
        let info = rig_record::tools::info(f).unwrap();
        assert!(info.scan.complete, "{info}");
        assert_eq!(
            info.metadata("logger").unwrap()["part"],
            (i + 1).to_string(),
            "{}",
            f.display()
        );
        for (t, s) in check_file(f) {
            all.entry(t).or_default().extend(s);
        }
    }
    for topic in CONTROL {
        assert_eq!(
            all[topic],
            (1..=n).collect::<Vec<_>>(),
            "{topic} across files"
        );
    }
}

#[test]
fn plot_draws_a_png_from_a_real_file() {
    let env = Env::new("plot");
    let (_bus, pubs, logger) = env.start_logging(&[]);
    pubs.run(1, 500, PERIOD, |seq| (150..350).contains(&seq));
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(logger.stop(), 0);
    let files = env.files();
    let png = env.dir.join("out.png");
    let report = rig_record::tools::plot(&files[0], &png, &Default::default()).unwrap();
    assert_eq!(report.armed.len(), 1, "one armed span: {:?}", report.armed);
    let (a, b) = report.armed[0];
    assert!(
        (a - 0.596).abs() < 0.1 && (b - 1.396).abs() < 0.1,
        "armed {a}..{b}"
    );
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.len() > 10_000, "PNG of {} bytes", bytes.len());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    if let Ok(keep) = std::env::var("RIG_KEEP_PLOT") {
        std::fs::copy(&png, keep).unwrap();
    }
}

/// A run faster than real time (as in lock-step): the plot follows the board's clock, not the
/// wall clock the messages were published on.
#[test]
fn plot_uses_board_time() {
    let env = Env::new("plotfast");
    let (_bus, pubs, logger) = env.start_logging(&[]);
    // 500 frames of 4 ms board time published every 0.5 ms of wall time.
    pubs.run(1, 500, Duration::from_micros(500), |seq| {
        (150..350).contains(&seq)
    });
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(logger.stop(), 0);
    let files = env.files();
    let png = env.dir.join("out.png");
    let report = rig_record::tools::plot(&files[0], &png, &Default::default()).unwrap();
    assert_eq!(report.time_base, rig_record::tools::TimeBase::Board);
    assert!(
        (report.duration_s - 1.996).abs() < 0.01,
        "duration {} s (the wall clock took about 0.25 s)",
        report.duration_s
    );
    assert_eq!(report.armed.len(), 1, "{:?}", report.armed);
    let (a, b) = report.armed[0];
    assert!(
        (a - 0.596).abs() < 0.005 && (b - 1.396).abs() < 0.005,
        "armed {a}..{b}"
    );
}

/// CPU of the logger over 10 s of the four control topics at 250 Hz (run by hand:
/// `cargo test -p rig-logger --test logger_process -- --ignored --nocapture cpu`).
#[test]
#[ignore]
fn cpu_cost_at_250_hz() {
    let env = Env::new("cpu");
    let (_bus, pubs, logger) = env.start_logging(&[]);
    let n = 2500;
    let cpu = cpu_ticks_during(&logger, || {
        pubs.run(1, n, PERIOD, |_| false);
    });
    eprintln!(
        "rig-logger CPU over {n} cycles at 250 Hz: {} ms = {:.2} % of a core, {:.1} us per cycle",
        cpu * 10,
        cpu as f64 * 10.0 / (n as f64 * 4e-3 * 1000.0) * 100.0,
        cpu as f64 * 10_000.0 / n as f64
    );
    assert_eq!(logger.stop(), 0);
}
