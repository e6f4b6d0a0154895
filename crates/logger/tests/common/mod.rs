//! Helpers for the process tests: start the real `rig-logger` binary ([`rig_testkit`]) in a
//! private stack instance and log directory, publish known samples through `rig_bus`, read files back
//! with the `mcap` crate's own reader, and clean everything up afterwards.

#![allow(dead_code)]

use rig_bus::msg::*;
use rig_bus::{Bus, Instance, Pub, Sub};
use rig_testkit::{binary, instance_name, mcap_files, Child};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A private instance and log directory, removed on drop.
pub struct Env {
    pub instance: Instance,
    pub dir: PathBuf,
}

impl Env {
    pub fn new(tag: &str) -> Self {
        let name = instance_name(tag);
        let dir = rig_testkit::fresh_dir(&format!("rig-logger-test-{name}"));
        Self {
            instance: Instance::new(&name).unwrap(),
            dir,
        }
    }

    pub fn logs(&self) -> PathBuf {
        self.dir.join("logs")
    }

    /// The `.mcap` files in the log directory, sorted by name.
    pub fn files(&self) -> Vec<PathBuf> {
        mcap_files(&self.logs())
    }

    /// The instance's bus, publishers of the four control topics on it, and the logger started
    /// with `extra` arguments ([`Env::start_logger`]).
    pub fn start_logging(&self, extra: &[&str]) -> (Bus, Publishers, Logger) {
        let bus = Bus::open(&self.instance, "logger-test").unwrap();
        let pubs = Publishers::new(&bus);
        let logger = self.start_logger(&bus, extra);
        (bus, pubs, logger)
    }

    /// Starts the logger with `extra` arguments and waits for its first heartbeat.
    pub fn start_logger(&self, bus: &Bus, extra: &[&str]) -> Logger {
        let hb: Sub<Heartbeat> = bus.subscriber(64).unwrap();
        let child = Child::spawn(
            std::process::Command::new(binary("rig-logger"))
                .arg("--instance")
                .arg(self.instance.name())
                .arg("--log-dir")
                .arg(self.logs())
                .args(extra),
        )
        .expect("start rig-logger");
        let pid = child.pid();
        let up = rig_testkit::wait_for(Duration::from_secs(20), || {
            let mut up = false;
            hb.drain(|h| up |= h.process == ProcessKind::Logger as u8 && h.pid == pid);
            up.then_some(())
        });
        assert!(up.is_some(), "rig-logger sent no heartbeat within 20 s");
        Logger { child }
    }
}

impl Drop for Env {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
        let _ = std::fs::remove_dir_all(self.instance.runtime_dir());
        let prefix = format!("rig_{}_", self.instance.name());
        if let Ok(d) = std::fs::read_dir("/dev/shm") {
            for e in d.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

/// A running logger process; killed if still running on drop.
pub struct Logger {
    pub child: Child,
}

impl Logger {
    pub fn signal(&self, sig: i32) {
        self.child.signal(sig);
    }

    /// Sends SIGTERM and waits; returns the exit code.
    pub fn stop(mut self) -> i32 {
        self.signal(libc::SIGTERM);
        self.wait(Duration::from_secs(20))
    }

    pub fn kill(mut self) {
        self.signal(libc::SIGKILL);
        self.wait(Duration::from_secs(20));
    }

    fn wait(&mut self, timeout: Duration) -> i32 {
        let st = self
            .child
            .wait_exit(timeout)
            .expect("rig-logger did not exit");
        st.code().unwrap_or(-1)
    }
}

/// Publishers of the four control topics.
pub struct Publishers {
    pub m: Pub<Measurement>,
    pub s: Pub<State>,
    pub c: Pub<Command>,
    pub a: Pub<Actuation>,
}

impl Publishers {
    pub fn new(bus: &Bus) -> Self {
        Self {
            m: bus.publisher().unwrap(),
            s: bus.publisher().unwrap(),
            c: bus.publisher().unwrap(),
            a: bus.publisher().unwrap(),
        }
    }

    /// Publishes the four samples of `seq`.
    pub fn send(&self, seq: u64, t_rx_ns: u64, armed: bool) {
        let (m, s, c, a) = samples(seq, t_rx_ns, armed);
        self.m.send(&m).unwrap();
        self.s.send(&s).unwrap();
        self.c.send(&c).unwrap();
        self.a.send(&a).unwrap();
    }

    /// Publishes seqs `from..=to` every `period`, with `armed(seq)`. Returns, per seq, the
    /// CLOCK_MONOTONIC time it was sent.
    pub fn run(
        &self,
        from: u64,
        to: u64,
        period: Duration,
        armed: impl Fn(u64) -> bool,
    ) -> Vec<u64> {
        let mut next = rig_bus::now_ns();
        let mut sent = Vec::new();
        for seq in from..=to {
            rig_bus::clock::sleep_until_ns(next);
            let now = rig_bus::now_ns();
            self.send(seq, now, armed(seq));
            sent.push(now);
            next += period.as_nanos() as u64;
        }
        sent
    }
}

/// The known values published for `seq`.
pub fn samples(seq: u64, t_rx_ns: u64, armed: bool) -> (Measurement, State, Command, Actuation) {
    let stamp = Stamp { seq, t_rx_ns };
    let x = seq as f64 * 0.004;
    let theta = 1.3 * (2.0 * x).sin() + 1.0 / 3.0;
    let phi = 0.7 * (3.1 * x).cos();
    let m = Measurement {
        stamp,
        t_board_s: x,
        theta,
        phi,
        tau_measured: 0.1 * (5.0 * x).sin(),
        t_board_ms: (seq * 4) as u32,
        theta_raw: (seq % 4096) as u16,
        tau_raw: 2048,
        phi_raw: -(seq as i32),
        missed_frames: 0,
        flags: if seq == 1 {
            measurement_flags::FIRST
        } else {
            0
        },
        _pad: 0,
    };
    let s = State {
        stamp,
        t_board_s: x,
        theta,
        phi,
        theta_dot: 2.6 * (2.0 * x).cos(),
        phi_dot: -2.17 * (3.1 * x).sin(),
        theta_ddot: f64::NAN,
        phi_ddot: if seq.is_multiple_of(2) {
            1e-300
        } else {
            -6.02e23
        },
        estimator: 1,
        valid: 1,
        flags: 0,
        replica: 0,
        _pad: [0; 4],
    };
    let c = Command {
        stamp,
        tau_request: if armed { 2.5 * (7.0 * x).sin() } else { 0.0 },
        t_answers_ns: 0,
        signals: [x, -x, 1e-9 * seq as f64, 0.0, f64::NAN, 42.0],
        mode: ControllerMode::SwingUp as u8,
        flags: 0,
        replica: 0,
        _pad: [0; 5],
    };
    let a = Actuation {
        stamp,
        tau: if armed {
            (2.5 * (7.0 * x).sin()).clamp(-2.0, 2.0)
        } else {
            0.0
        },
        tau_limit: 2.0,
        armed: armed as u8,
        estop: 0,
        reason: if armed {
            reason::OPERATOR_ARM
        } else {
            reason::NONE
        },
        t_ns: 0,
        flags: 0,
        replica: 0,
        _pad: [0; 3],
    };
    (m, s, c, a)
}

/// JSON number or null as f64 (null → NaN).
pub fn num(v: &serde_json::Value) -> f64 {
    if v.is_null() {
        f64::NAN
    } else {
        v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
    }
}

/// Same f64, NaN equal to NaN.
pub fn same(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

/// Reads every message of a complete file with the mcap crate's `MessageStream` (which
/// validates the file's structure): (topic, log_time, JSON).
pub fn read_messages(path: &Path) -> Vec<(String, u64, serde_json::Value)> {
    let bytes = std::fs::read(path).unwrap();
    assert!(
        mcap::Summary::read(&bytes).unwrap().is_some(),
        "{} has no summary",
        path.display()
    );
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            (m.channel.topic.clone(), m.log_time, v)
        })
        .collect()
}

/// Checks that the JSON of `topic` for `seq` equals what [`samples`] published.
pub fn check_values(topic: &str, v: &serde_json::Value) {
    let seq = v["stamp"]["seq"].as_u64().unwrap();
    let t_rx = v["stamp"]["t_rx_ns"].as_u64().unwrap();
    let armed = match topic {
        "/rig/actuation" => v["armed"].as_u64().unwrap() == 1,
        _ => false,
    };
    let (m, s, c, a) = samples(seq, t_rx, armed);
    let fields: Vec<(&str, f64)> = match topic {
        "/rig/measurement" => vec![
            ("t_board_s", m.t_board_s),
            ("theta", m.theta),
            ("phi", m.phi),
            ("tau_measured", m.tau_measured),
            ("t_board_ms", m.t_board_ms as f64),
            ("theta_raw", m.theta_raw as f64),
            ("phi_raw", m.phi_raw as f64),
            ("flags", m.flags as f64),
        ],
        "/rig/state" => vec![
            ("theta", s.theta),
            ("phi", s.phi),
            ("theta_dot", s.theta_dot),
            ("phi_dot", s.phi_dot),
            ("theta_ddot", s.theta_ddot),
            ("phi_ddot", s.phi_ddot),
            ("estimator", s.estimator as f64),
        ],
        "/rig/command" => {
            // tau_request depends on armed, which the command does not carry: check both.
            let (_, _, c2, _) = samples(seq, t_rx, true);
            let got = num(&v["tau_request"]);
            assert!(
                same(got, c.tau_request) || same(got, c2.tau_request),
                "seq {seq}"
            );
            let sig = v["signals"].as_array().unwrap();
            for (i, want) in c.signals.iter().enumerate() {
                assert!(same(num(&sig[i]), *want), "signals[{i}] of seq {seq}");
            }
            vec![("mode", c.mode as f64)]
        }
        "/rig/actuation" => vec![("tau", a.tau), ("reason", a.reason as f64)],
        _ => vec![],
    };
    for (k, want) in fields {
        let got = num(&v[k]);
        assert!(
            same(got, want),
            "{topic} seq {seq} {k}: got {got:?}, published {want:?}"
        );
    }
}
