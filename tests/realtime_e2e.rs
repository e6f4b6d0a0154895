//! As root, the real-time setup the rig file asks for is what each running process got: its
//! scheduling policy and priority (sched_getscheduler / sched_getparam), its CPU affinity and
//! locked memory (`/proc/<pid>/status`), read back from the kernel for every process of a
//! stack started by the launcher. Not as root: listed as ignored (see build.rs).

use rig_bus::msg::{Heartbeat, ProcessKind};
use rig_bus::Bus;
use rig_launch::clean::PrivateInstance;
use rig_launch::stack::StackRun;
use rig_model::RigFile;
use std::collections::BTreeMap;
use std::time::Duration;

/// A field of `/proc/<pid>/status`, trimmed.
fn status_field(pid: u32, field: &str) -> Option<String> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .map(|v| v.trim().to_string())
}

#[test]
#[cfg_attr(
    not(rig_root),
    ignore = "needs root (SCHED_FIFO, mlockall): run the tests as root"
)]
fn every_process_runs_with_the_real_time_setup_its_rig_file_asks_for() {
    let mut rig = RigFile::default_gymnast();
    // Pinned to the last CPU, so that the affinity read back is not simply "all of them".
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    rig.realtime.cpu_affinity = vec![cpus - 1];
    let private = PrivateInstance::new(&rig_testkit::instance_name("rt"), false).expect("instance");
    let instance = private.instance.clone();
    // The run's log goes with its instance, not into the working directory.
    rig.logging.directory = instance.runtime_dir().join("logs");
    let stack = StackRun::start(instance.clone(), &rig, &[], vec![], false).expect("stack");
    let bus = Bus::open(&instance, "rig-realtime-e2e").expect("bus");
    let beats = bus.subscriber::<Heartbeat>(128).expect("heartbeats");
    let mut pids: BTreeMap<u8, u32> = BTreeMap::new();
    let all = rig_testkit::wait_for(Duration::from_secs(20), || {
        beats.drain(|h| {
            pids.insert(h.process, h.pid);
        });
        (pids.len() >= ProcessKind::STACK.len()).then_some(())
    });
    assert!(all.is_some(), "heartbeats of {} processes only", pids.len());
    // Locked pages appear as they are touched (MCL_ONFAULT): give the loops a moment.
    std::thread::sleep(Duration::from_millis(500));
    let mut checked = 0;
    for kind in ProcessKind::STACK {
        let pid = pids[&(kind as u8)];
        let name = rig_bus::process::rig_name(kind).expect("a stack process");
        let want = rig.realtime.priority_for(name);
        // SAFETY: plain syscalls on a pid; a vanished pid gives -1.
        let policy = unsafe { libc::sched_getscheduler(pid as i32) };
        let mut param = libc::sched_param { sched_priority: 0 };
        let rc = unsafe { libc::sched_getparam(pid as i32, &mut param) };
        assert_eq!(rc, 0, "{}: sched_getparam failed", kind.name());
        let cpus_allowed = status_field(pid, "Cpus_allowed_list").unwrap_or_default();
        let locked_kb: u64 = status_field(pid, "VmLck")
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap_or(0);
        println!(
            "{:<10} pid {pid:<7} policy {policy} priority {} cpus {cpus_allowed} locked {locked_kb} kB (asked: {want:?})",
            kind.name(),
            param.sched_priority
        );
        match want {
            Some(p) => {
                assert_eq!(policy, libc::SCHED_FIFO, "{}: not SCHED_FIFO", kind.name());
                assert_eq!(
                    param.sched_priority,
                    i32::from(p),
                    "{}: priority",
                    kind.name()
                );
                assert_eq!(
                    cpus_allowed,
                    (cpus - 1).to_string(),
                    "{}: CPU affinity",
                    kind.name()
                );
                if rig.realtime.mlockall {
                    assert!(locked_kb > 0, "{}: no memory locked", kind.name());
                }
                checked += 1;
            }
            None => assert_eq!(
                policy,
                libc::SCHED_OTHER,
                "{}: asked for normal scheduling",
                kind.name()
            ),
        }
    }
    stack.stop();
    assert!(checked >= 5, "only {checked} real-time processes checked");
}

/// Whether process `pid` has a descriptor open on `path`.
fn holds_open(pid: u32, path: &str) -> bool {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .into_iter()
        .flatten()
        .flatten()
        .any(|e| std::fs::read_link(e.path()).is_ok_and(|l| l == std::path::Path::new(path)))
}

/// `rig up` holds the rig file's PM QoS bound on `/dev/cpu_dma_latency` for as long as it
/// runs (the descriptor is what keeps the request), the bound in force is no larger than it,
/// and `--no-pm-qos` holds nothing. The descriptor, not the value, tells ours from another
/// holder's (another test's stack may hold 0 meanwhile).
#[test]
#[cfg_attr(
    not(rig_root),
    ignore = "needs root (/dev/cpu_dma_latency): run the tests as root"
)]
fn rig_up_holds_the_cpu_wakeup_latency_bound_while_it_runs() {
    let dir = rig_testkit::fresh_dir("rig-pmqos-e2e");
    let rig_path = rig_testkit::write_file(
        &dir,
        "rig.toml",
        rig_model::config::GYMNAST_TOML.replace("cpu_dma_latency_us = 0", "cpu_dma_latency_us = 3"),
    );
    let rig = rig_path.to_str().unwrap();
    for (extra, held) in [(None, true), (Some("--no-pm-qos"), false)] {
        let inst = rig_testkit::instance_name("pmqos");
        let mut args = vec![
            "up",
            "--instance",
            &inst,
            "--rig",
            rig,
            "--only",
            "estimator",
        ];
        args.extend(extra);
        let mut cmd = std::process::Command::new(rig_testkit::binary("rig"));
        cmd.args(&args).stdin(std::process::Stdio::null());
        let mut up = rig_testkit::Child::spawn(&mut cmd).expect("rig up");
        // The estimator's heartbeat says the launcher is past its start-up.
        let bus = Bus::open(&rig_bus::Instance::new(&inst).unwrap(), "rig-pmqos-e2e").unwrap();
        let beats = bus.subscriber::<Heartbeat>(16).expect("heartbeats");
        let started = rig_testkit::wait_for(Duration::from_secs(20), || {
            let mut any = false;
            beats.drain(|_| any = true);
            any.then_some(())
        });
        assert!(started.is_some(), "{args:?}: no heartbeat");
        assert_eq!(
            holds_open(up.pid(), rig_bus::pm_qos::DEVICE),
            held,
            "{args:?}: rig up's descriptors"
        );
        if held {
            let now = rig_bus::pm_qos::current_us().expect("read the bound");
            assert!(now <= 3, "bound in force {now} µs with rig up holding 3");
        }
        assert!(up.terminate(Duration::from_secs(10)).is_some());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
