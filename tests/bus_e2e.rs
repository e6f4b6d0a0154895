//! End-to-end tests of the bus between real processes: a real `rig-estimator` process turns
//! measurements published by this test process into states, through real iceoryx2 services.
//! Covers delivery, SIGKILL + restart without manual cleanup, the launcher's respawn, `rig
//! status`, and isolation of two stack instances.

use rig_bus::msg::{Heartbeat, Measurement, ProcessKind, Stamp, State};
use rig_bus::{now_ns, Bus, Instance, Pub, Sub};
use rig_testkit::wait_for;
use rig_testkit::{binary, instance_name, Child};
use std::time::Duration;

/// Publishes measurements of a ramp θ = 0.5 rad/s · t at 250 Hz board time.
struct Feeder {
    publisher: Pub<Measurement>,
    seq: u64,
    theta0: f64,
}

impl Feeder {
    fn new(bus: &Bus, theta0: f64) -> Self {
        Self {
            publisher: bus.publisher::<Measurement>().unwrap(),
            seq: 0,
            theta0,
        }
    }
    fn send(&mut self) -> Measurement {
        self.seq += 1;
        let t = self.seq as f64 * 0.004;
        let m = Measurement {
            stamp: Stamp {
                seq: self.seq,
                t_rx_ns: now_ns(),
            },
            t_board_s: t,
            theta: self.theta0 + 0.5 * t,
            phi: -0.25 * t,
            t_board_ms: (t * 1000.0).round() as u32,
            ..Default::default()
        };
        self.publisher.send(&m).unwrap();
        m
    }
}

/// Sends frames every 4 ms until `n` states came back (or 5 s); returns the states.
fn exchange(feeder: &mut Feeder, states: &Sub<State>, n: usize) -> Vec<State> {
    let mut got = Vec::new();
    let start = std::time::Instant::now();
    while got.len() < n && start.elapsed() < Duration::from_secs(5) {
        feeder.send();
        std::thread::sleep(Duration::from_millis(4));
        states.drain(|s| got.push(*s));
    }
    got
}

fn join(name: &str) -> Bus {
    Bus::open(&Instance::new(name).unwrap(), "rig-test").unwrap()
}

/// A fresh instance for `tag`, joined: its name, the bus, a subscriber of its states and a
/// feeder of its measurements (θ from `theta0`).
fn joined(tag: &str, theta0: f64) -> (String, Bus, Sub<State>, Feeder) {
    let inst = instance_name(tag);
    let bus = join(&inst);
    let states = bus.subscriber::<State>(64).unwrap();
    let feeder = Feeder::new(&bus, theta0);
    (inst, bus, states, feeder)
}

#[test]
fn estimator_process_turns_measurements_into_states() {
    let (inst, _bus, states, mut feeder) = joined("est", 0.1);
    let _est = Child::start("rig-estimator", &["--instance", &inst]);
    let got = exchange(&mut feeder, &states, 100);
    assert!(got.len() >= 100, "only {} states came back", got.len());
    for w in got.windows(2) {
        assert!(w[1].stamp.seq > w[0].stamp.seq, "seq must increase");
    }
    let last = got.last().unwrap();
    assert!(last.stamp.seq <= feeder.seq);
    let t = last.stamp.seq as f64 * 0.004;
    assert!(
        (last.theta - (0.1 + 0.5 * t)).abs() < 1e-9,
        "theta {}",
        last.theta
    );
    assert_eq!(last.valid, 1);
    println!(
        "rate errors after {} frames: theta_dot {:.3e}, phi_dot {:.3e} rad/s",
        got.len(),
        last.theta_dot - 0.5,
        last.phi_dot + 0.25
    );
    // Noise-free and exact in binary fractions: the differentiator's rates are exact to
    // rounding (its unit tests reach 1e-6 and better).
    assert!(
        (last.theta_dot - 0.5).abs() < 1e-6,
        "theta_dot {}",
        last.theta_dot
    );
    assert!(
        (last.phi_dot + 0.25).abs() < 1e-6,
        "phi_dot {}",
        last.phi_dot
    );
}

#[test]
fn killed_publisher_is_restarted_and_subscriber_receives_again() {
    let (inst, _bus, states, mut feeder) = joined("kill", 0.0);
    let mut est = Child::start("rig-estimator", &["--instance", &inst]);
    assert!(exchange(&mut feeder, &states, 20).len() >= 20);
    for round in 0..3 {
        est.kill();
        // Nothing comes while it is dead.
        states.latest();
        for _ in 0..10 {
            feeder.send();
            std::thread::sleep(Duration::from_millis(4));
        }
        assert!(states.latest().is_none(), "states from a dead process");
        // No `rig clean`, no manual step: a plain restart must work (stale node and publisher
        // port of the killed process are cleaned up at start).
        let sent_before = feeder.seq;
        est = Child::start("rig-estimator", &["--instance", &inst]);
        let got = exchange(&mut feeder, &states, 20);
        assert!(
            got.len() >= 20,
            "round {round}: {} states after restart",
            got.len()
        );
        // Only frames sent to the new process, each state the estimate of its own frame.
        for s in &got {
            assert!(
                s.stamp.seq > sent_before,
                "round {round}: a state for frame {} sent before the restart (last {sent_before})",
                s.stamp.seq
            );
            let t = s.stamp.seq as f64 * 0.004;
            assert!(
                (s.theta - 0.5 * t).abs() < 1e-9,
                "round {round}: frame {}: theta {} is not that frame's",
                s.stamp.seq,
                s.theta
            );
        }
    }
}

#[test]
fn launcher_respawns_a_killed_process_and_status_reports_it() {
    let (inst, bus, states, mut feeder) = joined("up", 0.0);
    let heartbeats = bus.subscriber::<Heartbeat>(64).unwrap();
    let mut up = Child::start("rig", &["--instance", &inst, "up", "--only", "estimator"]);
    assert!(
        exchange(&mut feeder, &states, 20).len() >= 20,
        "no states via rig up"
    );
    let first = wait_for(Duration::from_secs(2), || {
        let mut hb = None;
        heartbeats.drain(|h| {
            if h.process == ProcessKind::Estimator as u8 {
                hb = Some(*h)
            }
        });
        hb
    })
    .expect("estimator heartbeat");
    unsafe { libc::kill(first.pid as i32, libc::SIGKILL) };
    let second = wait_for(Duration::from_secs(5), || {
        let mut hb = None;
        heartbeats.drain(|h| {
            if h.process == ProcessKind::Estimator as u8 && h.pid != first.pid {
                hb = Some(*h)
            }
        });
        hb
    })
    .expect("restarted estimator heartbeat");
    assert_eq!(second.restarts, 1);
    assert!(
        exchange(&mut feeder, &states, 20).len() >= 20,
        "no states after respawn"
    );

    // `rig status` sees the estimator alive with one restart, and states flowing.
    let feeding = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let flag = feeding.clone();
    let inst2 = inst.clone();
    let t = std::thread::spawn(move || {
        let bus = join(&inst2);
        let mut f = Feeder::new(&bus, 0.0);
        f.seq = 100_000;
        while flag.load(std::sync::atomic::Ordering::Relaxed) {
            f.send();
            std::thread::sleep(Duration::from_millis(4));
        }
    });
    let out = std::process::Command::new(binary("rig"))
        .args(["--instance", &inst, "status", "--window", "1"])
        .output()
        .unwrap();
    feeding.store(false, std::sync::atomic::Ordering::Relaxed);
    t.join().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "rig status failed: {text}");
    let line = text
        .lines()
        .find(|l| l.starts_with("estimator"))
        .unwrap_or_else(|| panic!("no estimator line in:\n{text}"));
    let cols: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(cols[1], second.pid.to_string(), "{line}");
    assert_eq!(cols[2], "yes", "{line}");
    assert_eq!(cols[3], "1", "{line}");
    let rate_line = text.lines().find(|l| l.starts_with("rig/state")).unwrap();
    let rate: f64 = rate_line
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(rate > 100.0, "state rate {rate} Hz in:\n{text}");
    // Only the estimator runs: status says that nothing is being recorded.
    assert!(
        text.contains("rig-logger is NOT running: nothing is recorded"),
        "{text}"
    );
    assert!(up
        .terminate(Duration::from_secs(5))
        .is_some_and(|s| s.success()));
}

#[test]
fn two_instances_do_not_see_each_other() {
    let (a, _bus_a, states_a, mut feed_a) = joined("isoA", 1.0);
    let (b, _bus_b, states_b, mut feed_b) = joined("isoB", -1.0);
    let _est_a = Child::start("rig-estimator", &["--instance", &a]);
    let _est_b = Child::start("rig-estimator", &["--instance", &b]);
    // Only A is fed: B's estimator must produce nothing.
    assert!(exchange(&mut feed_a, &states_a, 30).len() >= 30);
    assert!(
        states_b.latest().is_none(),
        "instance B saw instance A's data"
    );
    // Both fed with different data: each sees only its own.
    for _ in 0..50 {
        feed_a.send();
        feed_b.send();
        std::thread::sleep(Duration::from_millis(4));
    }
    std::thread::sleep(Duration::from_millis(20));
    let mut na = 0;
    states_a.drain(|s| {
        na += 1;
        assert!(s.theta > 0.5, "A got theta {}", s.theta);
    });
    let mut nb = 0;
    states_b.drain(|s| {
        nb += 1;
        assert!(s.theta < -0.5, "B got theta {}", s.theta);
    });
    assert!(na > 10 && nb > 10, "A {na} B {nb}");
}

/// A hang-up (the terminal `rig up` ran in was closed) stops a process as Ctrl-C does: its
/// loop ends, it cleans up and exits with status 0, instead of dying of the signal mid-write.
#[test]
fn a_hangup_stops_a_process_cleanly() {
    let (inst, _bus, states, mut feeder) = joined("hup", 0.1);
    let mut est = std::process::Command::new(binary("rig-estimator"))
        .args(["--instance", &inst])
        .stdin(std::process::Stdio::null())
        .spawn()
        .expect("spawn rig-estimator");
    let got = exchange(&mut feeder, &states, 10);
    assert!(got.len() >= 10, "the estimator never answered");
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(est.id() as i32, libc::SIGHUP) };
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(s) = est.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > Duration::from_secs(3) {
            let _ = est.kill();
            let _ = est.wait();
            panic!("rig-estimator still running 3 s after SIGHUP");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert!(
        status.success(),
        "rig-estimator did not stop cleanly on SIGHUP: {status:?}"
    );
}

/// `rig up` SIGKILLed: its children do not run on unwatched (no hang detection, no restarts, no
/// duty 0 for a hung rig-io): each gets SIGTERM from the kernel and exits.
#[test]
fn the_stack_stops_when_rig_up_is_killed() {
    let inst = instance_name("orphan");
    let bus = join(&inst);
    let heartbeats = bus.subscriber::<Heartbeat>(128).unwrap();
    let mut up = Child::start("rig", &["--instance", &inst, "up", "--foxglove", "off"]);
    let mut pids = std::collections::BTreeMap::new();
    let all = wait_for(Duration::from_secs(30), || {
        heartbeats.drain(|h| {
            pids.insert(h.process, h.pid);
        });
        ProcessKind::STACK
            .iter()
            .all(|k| pids.contains_key(&(*k as u8)))
            .then_some(())
    });
    assert!(all.is_some(), "not every process started: {pids:?}");
    up.signal(libc::SIGKILL);
    let _ = up.wait_exit(Duration::from_secs(5));
    let alive = |pid: u32| {
        // A zombie (not yet reaped by init) has exited too.
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
            !s.rsplit(')')
                .next()
                .unwrap_or("")
                .trim_start()
                .starts_with('Z')
        })
    };
    let gone = wait_for(Duration::from_secs(10), || {
        pids.values().all(|p| !alive(*p)).then_some(())
    });
    println!("stack pids {pids:?}");
    let left: Vec<_> = pids.iter().filter(|(_, p)| alive(**p)).collect();
    for (_, pid) in &left {
        // Not left running (holding the test's output open) when the test fails.
        // SAFETY: kill(2) on the pids this test's stack reported.
        unsafe { libc::kill(**pid as libc::pid_t, libc::SIGKILL) };
    }
    assert!(
        gone.is_some(),
        "still running after rig up was killed: {left:?}"
    );
}
