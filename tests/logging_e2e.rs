//! The logger on a full disk (root only: it needs a small tmpfs mounted for it). A real
//! rig-logger writes into a 256 KiB filesystem while this test publishes measurements fast:
//! when the disk fills it keeps running, says NOT WRITING once on stderr and in its heartbeat
//! (which `rig status` shows), counts what it could not write; when space comes back it writes
//! again by itself; and on SIGTERM it finishes its file cleanly.
//!
//! Fails if the logger exits on the first write error (it used to, and `rig up` gave up on it
//! after 10 restarts even once space was back), if it says nothing, or says it per message.

use rig_bus::msg::{logger_state, Heartbeat, Measurement, ProcessKind, Stamp};
use rig_bus::{now_ns, Bus, Instance};
use rig_testkit::{binary, instance_name, mcap_files, Child};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A tmpfs mounted for the test, unmounted when dropped.
struct Mount(PathBuf);

impl Mount {
    fn tmpfs(kib: u32) -> Mount {
        let dir = std::env::temp_dir().join(format!("rig-full-disk-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(&dir)
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            ok,
            "cannot mount a tmpfs at {} (root is needed)",
            dir.display()
        );
        Mount(dir)
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

#[test]
#[cfg_attr(
    not(rig_root),
    ignore = "needs root (mounts a small tmpfs to fill): run the tests as root"
)]
fn a_full_disk_costs_the_logger_its_messages_not_its_life() {
    let disk = Mount::tmpfs(256);
    let inst = instance_name("full");
    let bus = Bus::open(&Instance::new(&inst).unwrap(), "rig-full-disk-test").unwrap();
    let beats = bus.subscriber::<Heartbeat>(256).unwrap();
    let meas = bus.publisher::<Measurement>().unwrap();
    let mut logger = Child::spawn_capturing(
        Command::new(binary("rig-logger"))
            .args(["--instance", &inst, "--log-dir"])
            .arg(&disk.0)
            .stdin(Stdio::null()),
        "rig-logger",
    )
    .expect("start rig-logger");
    let mut seq = 0u64;
    let mut state = None;
    // Publishes for `d` at about 2 kHz (varied values: they must not compress to nothing),
    // noting the logger's newest heartbeat state.
    let mut run = |d: Duration, until: &dyn Fn(Option<u8>) -> bool| -> Option<u8> {
        let end = Instant::now() + d;
        while Instant::now() < end {
            for _ in 0..4 {
                seq += 1;
                let x = seq as f64;
                let _ = meas.send(&Measurement {
                    stamp: Stamp {
                        seq,
                        t_rx_ns: now_ns(),
                    },
                    theta: (x * 0.37).sin(),
                    phi: x * 1e-3,
                    tau_measured: (x * 0.11).cos(),
                    theta_raw: (seq * 7919 % 4096) as u16,
                    ..Default::default()
                });
            }
            beats.drain(|h| {
                if h.process == ProcessKind::Logger as u8 {
                    state = Some(h.state);
                }
            });
            if until(state) {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        state
    };
    // The logger's heartbeat says `want` within `timeout` of `run`, or the test fails saying
    // `what`.
    fn reaches<R>(run: &mut R, logger: &Child, timeout: Duration, want: u8, what: &str)
    where
        R: FnMut(Duration, &dyn Fn(Option<u8>) -> bool) -> Option<u8>,
    {
        let got = run(timeout, &|s| s == Some(want));
        assert_eq!(got, Some(want), "{what}: {:?}", logger.stderr_lines());
    }
    // Until the disk is full and the logger says so.
    reaches(
        &mut run,
        &logger,
        Duration::from_secs(60),
        logger_state::NOT_WRITING,
        "the logger never reported NOT WRITING",
    );
    // A while longer on the full disk: still alive, still beating, said once.
    run(Duration::from_secs(3), &|_| false);
    assert!(
        logger.alive(),
        "the logger exited on a full disk: {:?}",
        logger.stderr_lines()
    );
    let said = |l: &Child| {
        l.stderr_lines()
            .iter()
            .filter(|s| s.contains("NOT WRITING"))
            .count()
    };
    assert_eq!(said(&logger), 1, "{:?}", logger.stderr_lines());

    // Space comes back: the full files go. The logger writes again by itself.
    for f in mcap_files(&disk.0) {
        std::fs::remove_file(f).unwrap();
    }
    reaches(
        &mut run,
        &logger,
        Duration::from_secs(10),
        logger_state::WRITING,
        "not writing again once space was back",
    );
    assert!(
        logger
            .stderr_lines()
            .iter()
            .any(|l| l.contains("writing again")),
        "{:?}",
        logger.stderr_lines()
    );
    // A little more (some 20 KB at this rate: far from filling the disk again), then a clean
    // stop: the file it writes now is finished with its footer.
    run(Duration::from_millis(100), &|_| false);
    let status = logger
        .terminate(Duration::from_secs(5))
        .expect("rig-logger did not stop");
    let lines = logger.stderr_lines();
    println!("{lines:#?}");
    let files = mcap_files(&disk.0);
    let last = files.last().expect("a file written after space came back");
    let info = rig_record::tools::info(last).expect("read the last file");
    assert!(
        info.scan.complete,
        "{} is not complete: {info}",
        last.display()
    );
    assert!(info.messages > 0, "{} holds no message", last.display());
    assert!(
        lines.iter().any(|l| l.contains("could not be written")),
        "the loss is not counted: {lines:?}"
    );
    // It stopped on request; the exit status says whether everything was kept (it was not).
    println!("rig-logger exit status {status:?}");
}
