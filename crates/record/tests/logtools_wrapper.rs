//! Compiles the root package's `src/logtools.rs` (the `rig log` / `rig plot` wrappers) against
//! this crate and drives it through its clap definitions, on a file written by the sink itself
//! (no processes needed), and on garbage (an error that names the problem, no panic).

#[path = "../../../src/logtools.rs"]
mod logtools;

use clap::{Parser, Subcommand};
use rig_bus::msg::*;
use rig_record::queue::{Item, Queued};
use rig_record::sink::{McapSink, SinkConfig};

#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    Log {
        #[command(subcommand)]
        cmd: logtools::LogCmd,
    },
    Plot(logtools::PlotArgs),
}

fn write_file(dir: &std::path::Path) -> std::path::PathBuf {
    let cfg = SinkConfig::single_file(dir, "wrap", rig_model::config::IWIP_TOML, "iwip");
    let mut sink = McapSink::open(&cfg, 1, None).unwrap();
    for seq in 1..=300u64 {
        let t = 1_000_000_000 + seq * 2_000_000;
        let stamp = Stamp { seq, t_rx_ns: t };
        let x = seq as f64 * 0.002;
        let items = [
            Item::Measurement(Measurement {
                stamp,
                theta: x.sin() * 0.1,
                phi: 3.0 * x,
                ..Default::default()
            }),
            Item::State(State {
                stamp,
                theta: x.sin() * 0.1,
                phi: 3.0 * x,
                theta_dot: x.cos() * 0.1,
                phi_dot: 3.0,
                ..Default::default()
            }),
            Item::Actuation(Actuation {
                stamp,
                tau: 0.05 * x.cos(),
                tau_limit: 3.8,
                armed: (seq > 100) as u8,
                ..Default::default()
            }),
        ];
        for item in items {
            sink.write(&Queued {
                rx_ns: t + 1000,
                item,
            })
            .unwrap();
        }
        if seq == 150 {
            sink.write(&Queued {
                rx_ns: t,
                item: Item::Safety(SafetyEvent {
                    t_ns: t,
                    to: arm_state::ARMED,
                    reason: reason::OPERATOR_ARM,
                    ..Default::default()
                }),
            })
            .unwrap();
        }
    }
    sink.finish("test", 0).unwrap()
}

fn run(args: &[&str]) -> Result<String, String> {
    let cli = Cli::try_parse_from(std::iter::once("rig").chain(args.iter().copied()))
        .map_err(|e| e.to_string())?;
    match cli.cmd {
        Cmd::Log { cmd } => logtools::run_log(&cmd),
        Cmd::Plot(a) => logtools::plot(&a),
    }
}

/// The message count in `rig log recover`'s report ("wrote F: N messages on …").
fn recovered_messages(report: &str) -> u64 {
    report
        .split(": ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no message count in {report:?}"))
}

#[test]
fn wrappers_work_on_a_file_and_fail_cleanly_on_garbage() {
    let dir = rig_testkit::fresh_dir("rig-logtools");
    let file = write_file(&dir);
    let f = file.to_str().unwrap();

    let info = run(&["log", "info", f]).unwrap();
    assert!(info.contains("complete"), "{info}");
    assert!(info.contains("/rig/state"), "{info}");
    assert!(info.contains("1..300, no gaps"), "{info}");

    let csv_path = dir.join("a.csv");
    let out = run(&[
        "log",
        "csv",
        f,
        "actuation",
        "-o",
        csv_path.to_str().unwrap(),
    ])
    .unwrap();
    assert!(out.contains("300 rows"), "{out}");
    let text = std::fs::read_to_string(&csv_path).unwrap();
    assert!(
        text.starts_with(
            "log_time_ns,stamp.seq,stamp.t_rx_ns,tau,tau_limit,t_ns,armed,estop,reason,reason_name,flags,replica\n"
        ),
        "{text}"
    );
    let log_csv = dir.join("log.csv");
    run(&["log", "csv", f, "/log", "-o", log_csv.to_str().unwrap()]).unwrap();
    assert!(std::fs::read_to_string(&log_csv)
        .unwrap()
        .contains("disarmed -> armed"));
    let e = run(&["log", "csv", f, "nosuch"]).unwrap_err();
    assert!(
        e.contains("no topic /rig/nosuch") && e.contains("/rig/state"),
        "{e}"
    );

    let rec = dir.join("r.mcap");
    let out = run(&["log", "recover", f, "-o", rec.to_str().unwrap()]).unwrap();
    // 300 × 3 control messages, 1 safety event, its /log line and the logger's start line.
    assert!(out.contains("903 messages"), "{out}");

    let png = dir.join("p.png");
    let out = run(&[
        "plot",
        f,
        "-o",
        png.to_str().unwrap(),
        "--width",
        "900",
        "--height",
        "1000",
    ])
    .unwrap();
    assert!(out.contains("1 armed span"), "{out}");
    assert_eq!(&std::fs::read(&png).unwrap()[..4], b"\x89PNG");
    if let Ok(keep) = std::env::var("RIG_KEEP_PLOT_IWIP") {
        std::fs::copy(&png, keep).unwrap();
    }

    // Garbage and truncation: errors or truncated reports, never panics.
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file at all").unwrap();
    let e = run(&["log", "info", junk.to_str().unwrap()]).unwrap_err();
    assert!(e.contains("not an MCAP file"), "{e}");
    assert!(run(&["plot", junk.to_str().unwrap(), "-o", png.to_str().unwrap()]).is_err());
    let bytes = std::fs::read(&file).unwrap();
    let total = recovered_messages(
        &run(&[
            "log",
            "recover",
            f,
            "-o",
            dir.join("whole.rec.mcap").to_str().unwrap(),
        ])
        .unwrap(),
    );
    let mut counts = Vec::new();
    for cut in [9, 100, bytes.len() / 3, bytes.len() / 2, bytes.len() - 30] {
        let t = dir.join(format!("cut{cut}.mcap"));
        std::fs::write(&t, &bytes[..cut]).unwrap();
        let info = run(&["log", "info", t.to_str().unwrap()]).unwrap();
        assert!(info.contains("TRUNCATED"), "cut at {cut}: {info}");
        let r = dir.join(format!("cut{cut}.rec.mcap"));
        let report = run(&[
            "log",
            "recover",
            t.to_str().unwrap(),
            "-o",
            r.to_str().unwrap(),
        ])
        .unwrap();
        assert!(run(&["log", "info", r.to_str().unwrap()])
            .unwrap()
            .contains("complete"));
        counts.push(recovered_messages(&report));
    }
    println!("messages recovered from cuts: {counts:?} of {total}");
    // A complete file: every message; a longer prefix never gives fewer; only the summary cut
    // off (the last 30 bytes): everything; the first half of the file: something.
    // 3 per frame and one safety event written here, and the sink's own records.
    assert!(total > 3 * 300, "{total} messages in the whole file");
    assert!(counts.windows(2).all(|w| w[0] <= w[1]), "{counts:?}");
    assert_eq!(counts[4], total, "summary cut off: {counts:?}");
    assert!(
        counts[3] > 0,
        "nothing recovered from half of the file: {counts:?}"
    );
    let e = run(&["log", "info", dir.join("missing.mcap").to_str().unwrap()]).unwrap_err();
    assert!(e.contains("cannot read"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The log tools never destroy a log: an output that is the input (by another name too, a
/// hard link) is refused before anything is written, an existing MCAP file is overwritten only
/// with `--force`, and a figure too large to draw is refused by the argument parser, naming the
/// range. The log reads the same afterwards.
#[test]
fn the_tools_refuse_to_write_over_a_log() {
    let dir = rig_testkit::fresh_dir("rig-logtools-guard");
    let file = write_file(&dir);
    let f = file.to_str().unwrap();
    let before = std::fs::read(&file).unwrap();
    let link = dir.join("same.mcap");
    std::fs::hard_link(&file, &link).unwrap();
    let l = link.to_str().unwrap();

    for args in [
        vec!["log", "csv", f, "state", "-o", f],
        vec!["log", "csv", f, "state", "-o", l],
        vec!["plot", f, "-o", f],
        vec!["plot", f, "-o", l, "--force"],
    ] {
        let e = run(&args).expect_err(&format!("{args:?} was accepted"));
        assert!(e.contains("is the input"), "{args:?}: {e}");
    }
    // Another MCAP file: only with --force.
    let other = dir.join("other.mcap");
    std::fs::copy(&file, &other).unwrap();
    let o = other.to_str().unwrap();
    let e = run(&["log", "csv", f, "state", "-o", o]).expect_err("overwrote an MCAP file");
    assert!(e.contains("without --force"), "{e}");
    let e = run(&["plot", f, "-o", o]).expect_err("overwrote an MCAP file");
    assert!(e.contains("without --force"), "{e}");
    run(&["log", "csv", f, "state", "-o", o, "--force"]).expect("--force");
    // Too large a figure: the parser names the argument and the range.
    let png = dir.join("big.png");
    let e = run(&["plot", f, "-o", png.to_str().unwrap(), "--width", "60000"])
        .expect_err("a 60000-pixel figure was accepted");
    assert!(e.contains("--width") && e.contains("200..=4000"), "{e}");
    assert!(!png.exists());

    assert_eq!(std::fs::read(&file).unwrap(), before, "the log changed");
    let _ = std::fs::remove_dir_all(&dir);
}
