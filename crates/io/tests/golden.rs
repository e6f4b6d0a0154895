//! The real `rig-io` binary against golden byte transcripts of the board's protocol
//! (`tests/golden/pc_*.txt`, written by hand from `docs/PROTOCOL.md`): the test opens a
//! pseudo-terminal pair, starts `rig-io` on its slave side, plays the board on the master side
//! (writes the transcript's board → PC bytes) and compares what `rig-io` writes with the
//! transcript's PC → board bytes, byte for byte. It stands in for the rest of the stack on the
//! bus: it publishes the transcript's actuations for the frames `rig-io` measured, and reads
//! `rig/io/status`.
//!
//! Nothing here frames or parses with `rig-protocol` (the code under test); the expected bytes
//! are the transcript's, read by `tests/golden/transcript.rs`.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rig_bus::msg::{Actuation, IoStatus, Measurement};
use rig_bus::{now_ns, Bus, Instance, Pub, Sub};
use rig_testkit::{binary, instance_name, Child};

#[path = "../../../tests/golden/transcript.rs"]
mod transcript;

use transcript::{play, read_fd, write_fd, Under, Wire};

/// The gymnast rig file with the timing slowed down (the protocol's bytes do not depend on
/// it): a 1 s stream period, a 400 ms actuation deadline and a 1 s silence watchdog, so a host
/// stall of a few hundred ms neither misses a deadline nor makes the board look silent.
fn slow_gymnast_rig() -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../rigs/gymnast.toml");
    let text = std::fs::read_to_string(&path).expect("rigs/gymnast.toml");
    let mut out = text.clone();
    for (from, to) in [
        ("stream_period_us = 4000", "stream_period_us = 1000000"),
        (
            "actuation_deadline_us = 2500",
            "actuation_deadline_us = 400000",
        ),
        ("io_watchdog_ms = 20", "io_watchdog_ms = 1000"),
        // Below the Nyquist rate of a 1 s period (the estimator's, checked at load).
        ("cutoff_hz = 20.0", "cutoff_hz = 0.2"),
    ] {
        assert!(
            out.contains(from),
            "rigs/gymnast.toml no longer has {from:?}"
        );
        out = out.replacen(from, to, 1);
    }
    out
}

/// A pseudo-terminal pair: the master (the board's end, the test's) and the slave's path
/// (the port `rig-io` opens). The slave stays open here too, so the master never sees a
/// hang-up while `rig-io` is not holding the port.
struct PtyPair {
    master: OwnedFd,
    _slave: OwnedFd,
    slave_path: PathBuf,
}

fn open_pty_pair() -> PtyPair {
    let (mut m, mut s) = (-1, -1);
    // SAFETY: out-pointers to two ints; no name buffer, default termios and window size.
    let rc = unsafe {
        libc::openpty(
            &mut m,
            &mut s,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: two fresh descriptors we own.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s)) };
    // SAFETY: a valid descriptor and termios; raw mode so nothing is echoed or translated
    // before rig-io configures the port itself.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(s, &mut t), 0);
        libc::cfmakeraw(&mut t);
        assert_eq!(libc::tcsetattr(s, libc::TCSANOW, &t), 0);
        let fl = libc::fcntl(m, libc::F_GETFL);
        assert_eq!(libc::fcntl(m, libc::F_SETFL, fl | libc::O_NONBLOCK), 0);
    }
    let slave_path = std::fs::read_link(format!("/proc/self/fd/{s}")).expect("slave's path");
    PtyPair {
        master,
        _slave: slave,
        slave_path,
    }
}

/// `rig-io` on the slave of a pty, in its own instance, and the test's end of the bus.
struct Pc {
    child: Child,
    pty: PtyPair,
    dir: PathBuf,
    meas: Sub<Measurement>,
    act: Pub<Actuation>,
    status: Sub<IoStatus>,
    _bus: Bus,
    instance: Instance,
    /// Board time of the last stream line the test wrote, ms.
    last_t_ms: Option<u32>,
    /// The measurements rig-io published so far.
    seen: Vec<Measurement>,
}

impl Pc {
    fn start(tag: &str) -> Pc {
        let pid = std::process::id();
        let dir = std::env::temp_dir().join(format!("rig-io-golden-{pid}-{tag}"));
        std::fs::create_dir_all(&dir).expect("test directory");
        let rig = dir.join("gymnast-slow.toml");
        std::fs::write(&rig, slow_gymnast_rig()).expect("write the rig file");
        let name = instance_name(&format!("iogold{tag}"));
        let inst = Instance::new(&name).expect("instance");
        // On the bus before rig-io, so nothing it publishes is missed.
        let bus = Bus::open(&inst, "rig-io-golden-test").expect("bus");
        let meas = bus.subscriber::<Measurement>(64).expect("measurements");
        let act = bus.publisher::<Actuation>().expect("actuations");
        let status = bus.subscriber::<IoStatus>(16).expect("status");
        let pty = open_pty_pair();
        let child = Child::spawn(
            Command::new(binary("rig-io"))
                .arg("--port")
                .arg(&pty.slave_path)
                .args(["--instance", &name, "--rig"])
                .arg(&rig)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit()),
        )
        .expect("spawn rig-io");
        Pc {
            child,
            pty,
            dir,
            meas,
            act,
            status,
            _bus: bus,
            instance: inst,
            last_t_ms: None,
            seen: Vec::new(),
        }
    }

    /// The measurement of the last stream line written (waits up to 2 s for rig-io to publish
    /// it).
    fn last_frame(&mut self, line: usize) -> Measurement {
        let t = self
            .last_t_ms
            .unwrap_or_else(|| panic!("transcript line {line}: no stream line written yet"));
        let end = Instant::now() + Duration::from_secs(2);
        loop {
            let seen = &mut self.seen;
            self.meas.drain(|m| seen.push(*m));
            if let Some(m) = self.seen.iter().rev().find(|m| m.t_board_ms == t) {
                return *m;
            }
            assert!(
                Instant::now() < end,
                "transcript line {line}: rig-io published no measurement for board time {t} ms"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn publish(&mut self, line: usize, fill: impl FnOnce(&mut Actuation)) {
        let m = self.last_frame(line);
        let mut a = Actuation {
            stamp: m.stamp,
            ..Default::default()
        };
        fill(&mut a);
        self.act.send(&a).expect("publish the actuation");
    }

    /// Checks `KEY=N …` against the first `rig/io/status` published from now on.
    fn check_status(&mut self, arg: &str, line: usize) {
        let since = now_ns();
        let status = rig_testkit::wait_for(Duration::from_secs(3), || {
            let mut got = None;
            self.status.drain(|s| {
                if s.t_ns > since && got.is_none() {
                    got = Some(*s);
                }
            });
            got
        })
        .unwrap_or_else(|| panic!("transcript line {line}: no rig/io/status within 3 s"));
        for kv in arg.split_whitespace() {
            let (key, want) = kv
                .split_once('=')
                .unwrap_or_else(|| panic!("transcript line {line}: {kv:?} is not KEY=N"));
            let want: u64 = want
                .parse()
                .unwrap_or_else(|_| panic!("transcript line {line}: {kv:?} is not KEY=N"));
            let got = match key {
                "frames" => status.frames,
                "garbage_bytes" => status.garbage_bytes,
                "overlong" => status.overlong,
                // Lines that did not parse: docs/PROTOCOL.md counts them as malformed, unknown
                // or out_of_range (rig/io/status folds unknown into malformed).
                "rejected" => status.malformed + status.out_of_range,
                _ => panic!("transcript line {line}: no status key {key:?}"),
            };
            assert_eq!(got, want, "transcript line {line}: rig/io/status {key}");
        }
    }

    fn wait_exit(&mut self, line: usize) {
        let st = self
            .child
            .wait_exit(Duration::from_secs(5))
            .unwrap_or_else(|| panic!("transcript line {line}: rig-io did not exit"));
        assert!(
            st.success(),
            "transcript line {line}: rig-io exited with {st}"
        );
    }
}

impl Drop for Pc {
    fn drop(&mut self) {
        self.child.kill();
        let _ = rig_bus::estop::clear(&self.instance);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The board time of a stream line (`$` and digits up to the first `,`), if `bytes` is one.
fn stream_time(bytes: &[u8]) -> Option<u32> {
    let rest = bytes.strip_prefix(b"$")?;
    let digits = rest.iter().take_while(|b| b.is_ascii_digit()).count();
    if digits == 0 || rest.get(digits) != Some(&b',') {
        return None;
    }
    std::str::from_utf8(&rest[..digits]).ok()?.parse().ok()
}

impl Wire for Pc {
    fn send(&mut self, bytes: &[u8]) {
        if let Some(t) = stream_time(bytes) {
            self.last_t_ms = Some(t);
        }
        write_fd(self.pty.master.as_raw_fd(), bytes);
    }

    fn receive(&mut self, timeout_ms: u64) -> Vec<u8> {
        read_fd(self.pty.master.as_raw_fd(), timeout_ms)
    }

    fn act(&mut self, word: &str, arg: &str, line: usize) {
        let tau = || {
            arg.parse::<f64>()
                .unwrap_or_else(|_| panic!("transcript line {line}: `! {word}` wants N*m"))
        };
        match word {
            "actuation" => {
                let tau = tau();
                self.publish(line, |a| {
                    a.tau = tau;
                    a.armed = 1;
                });
            }
            "disarmed" => {
                let tau = tau();
                self.publish(line, |a| a.tau = tau);
            }
            "estop" => {
                // As the supervisor does: the record first (docs/FAULTS.md "E-stop"; without
                // it rig-io takes the e-stop for cleared at its next once-a-second check).
                rig_bus::estop::latch(&self.instance, "rig-io golden test").expect("record");
                self.publish(line, |a| a.estop = 1);
            }
            "status" => self.check_status(arg, line),
            "sigterm" => self.child.signal(libc::SIGTERM),
            "exit" => self.wait_exit(line),
            _ => panic!("transcript line {line}: unknown step `! {word} {arg}`"),
        }
    }
}

/// Opening, the watchdog's `$F,0`, duty and direction for given torques, the limit, bad
/// input counted and unanswered, a silent board, shutdown (`tests/golden/pc_link.txt`).
#[test]
fn rig_io_writes_what_the_transcript_says() {
    let steps = transcript::load("pc_link.txt");
    let mut pc = Pc::start("link");
    play(&steps, Under::Pc, &mut pc);
}

/// The e-stop: `$X`, then nothing (`tests/golden/pc_estop.txt`).
#[test]
fn after_the_estop_rig_io_writes_nothing_but_x() {
    let steps = transcript::load("pc_estop.txt");
    let mut pc = Pc::start("estop");
    play(&steps, Under::Pc, &mut pc);
}
