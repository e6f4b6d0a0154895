//! The plumbing the workspace's tests share, in one place: where the built binaries are
//! ([`binary`]), child processes that cannot outlive a failing test ([`Child`]), stack instance
//! names no other test or concurrent test run uses ([`instance_name`]), a fresh directory
//! ([`fresh_dir`]), polling until something happens ([`wait_for`]), the logs a test finds ([`mcap_files`]) or writes as a sample ([`logs`], feature `logs`), and mutation fuzzing
//! ([`fuzz`]).
//!
//! A dev-dependency only (`rig-testkit.workspace = true` under `[dev-dependencies]`); nothing
//! the stack ships depends on it. Without the feature `logs` it knows nothing of the bus or the
//! rig: tests start the processes with their own arguments and talk to them with `rig_bus`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{ChildStdout, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The path of the workspace binary `name` (`rig`, `rig-io`, `rig-simplant`, …), as built by
/// `cargo build --workspace --bins`.
///
/// Looked for where cargo put this test's build: `target/<profile>/`, the parent of the test
/// executable's `deps/` (so the profile and any `--target` triple are the test's own); else in
/// `$CARGO_TARGET_DIR/<profile>/` or the workspace's `target/<profile>/`. Fails the test, with
/// the command to run, if it is not built.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test executable is in target/<profile>/deps/");
    let beside = profile_dir.join(name);
    if beside.exists() {
        return beside;
    }
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target"));
    let profile = profile_dir
        .file_name()
        .expect("the profile directory's name");
    let elsewhere = target.join(profile).join(name);
    assert!(
        elsewhere.exists(),
        "{} is not built (nor {}); run `cargo build --workspace --bins` before the tests",
        beside.display(),
        elsewhere.display()
    );
    elsewhere
}

/// Runs the built binary `bin` (e.g. `env!("CARGO_BIN_EXE_rig")`) with `args` to completion,
/// stdin closed, and returns its output.
pub fn run_output<S: AsRef<std::ffi::OsStr>>(bin: &str, args: &[S]) -> std::process::Output {
    Command::new(bin)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {bin}: {e}"))
}

/// `rig --instance INSTANCE param ARGS…`, the real tool: whether it succeeded, and its stdout
/// and stderr.
pub fn rig_param(instance: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(binary("rig"))
        .args(["--instance", instance, "param"])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("rig param");
    (out.status.success(), text(&out.stdout) + &text(&out.stderr))
}

/// Runs `rig replay` on `logs` (the parts of one run) and returns its report. Panics unless
/// the replay is identical, or differs only from a frame the logger lost on: a lock-step run
/// on a loaded machine can outrun the logger, and the replay then says where its inputs end
/// ("the log lacks N measurements … (the first: frame K)"); a difference before that is real.
pub fn assert_replays_identically(logs: &[PathBuf]) -> String {
    assert!(!logs.is_empty(), "no log to replay");
    let mut args: Vec<&std::ffi::OsStr> = vec!["replay".as_ref()];
    args.extend(logs.iter().map(|p| p.as_os_str()));
    let rig = binary("rig");
    let out = run_output(rig.to_str().expect("a UTF-8 path"), &args);
    let report = text(&out.stdout) + &text(&out.stderr);
    println!("{report}");
    if out.status.success() && report.lines().any(|l| l.trim() == "identical") {
        return report;
    }
    let frame_after = |text: &str, marker: &str| -> Option<u64> {
        let rest = &text[text.find(marker)? + marker.len()..];
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        digits.parse().ok()
    };
    let lost = frame_after(&report, "(the first: frame ");
    let first_diff = frame_after(&report, "differs: first at frame ");
    match (lost, first_diff) {
        (Some(k), Some(f)) if f >= k.saturating_sub(1) => {
            println!("(differs from frame {f}, after the logger lost frame {k}: accepted)");
            report
        }
        _ => {
            // The stack's directory goes with the test: keep the evidence.
            let kept =
                std::env::temp_dir().join(format!("rig-replay-differs-{}", std::process::id()));
            let _ = std::fs::create_dir_all(&kept);
            for l in logs {
                if let Some(name) = l.file_name() {
                    let _ = std::fs::copy(l, kept.join(name));
                }
            }
            panic!(
                "the replay differs where the log is complete (logs kept in {}):\n{report}",
                kept.display()
            )
        }
    }
}

/// Polls `f` every 5 ms until it returns Some, or `timeout` passes (None).
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// Captured output as text (lossy UTF-8).
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// A stack instance name unique to this process and call: `t<pid><tag><n>`, `n` counting the
/// calls of this process.
///
/// CI clears stale iceoryx2 state of names starting with `t<digits>` before a run
/// (`rm -rf <runtime root>/t[0-9]* /dev/shm/rig_t[0-9]*` in `.ci/run`): every test instance must
/// keep that prefix, so that nothing a killed test left behind leaks into the next run.
/// Instance names have at most 32 characters: keep `tag` short.
pub fn instance_name(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}{}{}",
        std::process::id(),
        tag,
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// An empty directory of this test process: `<temp dir>/<name>-<pid>`, emptied if it is there
/// from before (pid reuse). Removing it is the test's.
pub fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)
        .unwrap_or_else(|e| panic!("cannot create {}: {e}", dir.display()));
    dir
}

/// Writes `contents` to the file `name` in `dir`; its path.
pub fn write_file(dir: &Path, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, contents)
        .unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    path
}

/// The `.mcap` files directly in `dir`, sorted by name (none if `dir` cannot be read).
pub fn mcap_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// A child process killed (SIGKILL) and reaped when dropped, so a failing test leaves nothing
/// running behind it. Optionally its stderr is captured line by line (and still shown).
pub struct Child {
    inner: std::process::Child,
    /// Its exit status, once reaped.
    status: Option<ExitStatus>,
    /// Its stderr lines, when captured.
    stderr: Option<Arc<Mutex<Vec<String>>>>,
    /// How many of them [`Child::next_stderr_line`] has handed out.
    read: AtomicUsize,
}

impl Child {
    /// Starts the workspace binary `name` ([`binary`]) with `args`, stdin from `/dev/null`,
    /// stdout and stderr the test's own; fails the test if it cannot start.
    pub fn start(name: &str, args: &[&str]) -> Child {
        let mut cmd = Command::new(binary(name));
        cmd.args(args).stdin(Stdio::null());
        Child::spawn(&mut cmd).unwrap_or_else(|e| panic!("cannot start {name}: {e}"))
    }

    /// Spawns `cmd` as it is set up.
    pub fn spawn(cmd: &mut Command) -> std::io::Result<Child> {
        Ok(Child {
            inner: cmd.spawn()?,
            status: None,
            stderr: None,
            read: AtomicUsize::new(0),
        })
    }

    /// Spawns `cmd` with its stderr piped: each line is echoed on the test's stderr after
    /// `prefix`, and kept ([`Child::stderr_lines`], [`Child::next_stderr_line`]).
    pub fn spawn_capturing(cmd: &mut Command, prefix: &str) -> std::io::Result<Child> {
        let mut child = Child::spawn(cmd.stderr(Stdio::piped()))?;
        let lines = Arc::new(Mutex::new(Vec::new()));
        let sink = lines.clone();
        let pipe = child.inner.stderr.take().expect("piped stderr");
        let prefix = prefix.to_string();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                eprintln!("{prefix}{line}");
                sink.lock().unwrap().push(line);
            }
        });
        child.stderr = Some(lines);
        Ok(child)
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.inner.id()
    }

    /// Its stdout, if piped and not taken yet.
    pub fn take_stdout(&mut self) -> Option<ChildStdout> {
        self.inner.stdout.take()
    }

    /// Sends signal `sig` (`libc::SIGTERM`, …), unless it has been reaped.
    pub fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: kill(2) on our own child's pid, not reaped yet (so not reused).
            unsafe { libc::kill(self.inner.id() as libc::pid_t, sig) };
        }
    }

    /// Still running (not exited).
    pub fn alive(&mut self) -> bool {
        self.try_status().is_none()
    }

    /// Waits up to `timeout` for it to exit; its status, or None if it is still running.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let start = Instant::now();
        loop {
            if let Some(s) = self.try_status() {
                return Some(s);
            }
            if start.elapsed() >= timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGTERM, then waits up to `timeout` for the exit status; killed if it did not exit.
    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        self.signal(libc::SIGTERM);
        let status = self.wait_exit(timeout);
        if status.is_none() {
            self.kill();
        }
        status
    }

    /// SIGKILL, and reaped; nothing if it already was.
    pub fn kill(&mut self) {
        if self.status.is_none() {
            let _ = self.inner.kill();
            self.status = self.inner.wait().ok();
        }
    }

    /// The stderr lines so far (the process started with [`Child::spawn_capturing`]).
    pub fn stderr_lines(&self) -> Vec<String> {
        self.captured().lock().unwrap().clone()
    }

    /// The next stderr line not handed out by this call before, waiting up to `timeout` for it
    /// (the process started with [`Child::spawn_capturing`]).
    pub fn next_stderr_line(&self, timeout: Duration) -> Option<String> {
        let start = Instant::now();
        loop {
            let i = self.read.load(Ordering::Relaxed);
            if let Some(line) = self.captured().lock().unwrap().get(i) {
                self.read.store(i + 1, Ordering::Relaxed);
                return Some(line.clone());
            }
            if start.elapsed() >= timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn captured(&self) -> &Mutex<Vec<String>> {
        self.stderr
            .as_deref()
            .expect("stderr not captured: start it with Child::spawn_capturing")
    }

    /// The exit status if it has exited (reaping it), else None.
    fn try_status(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.inner.try_wait().expect("waitpid on the child");
        }
        self.status
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_names_keep_the_prefix_ci_clears_and_never_repeat() {
        let (a, b) = (instance_name("x"), instance_name("x"));
        let prefix = format!("t{}x", std::process::id());
        assert!(a.starts_with(&prefix) && b.starts_with(&prefix), "{a} {b}");
        assert_ne!(a, b);
    }

    #[test]
    fn a_child_is_signalled_reaped_and_its_stderr_kept() {
        let mut sleeper = Child::spawn(Command::new("sleep").arg("30")).expect("sleep");
        assert!(sleeper.alive());
        assert!(sleeper.wait_exit(Duration::from_millis(50)).is_none());
        let st = sleeper.terminate(Duration::from_secs(5)).expect("exited");
        assert!(!st.success() && !sleeper.alive());

        let mut talker = Child::spawn_capturing(
            Command::new("sh").args(["-c", "echo one >&2; echo two >&2"]),
            "    [sh] ",
        )
        .expect("sh");
        let second = Duration::from_secs(5);
        assert_eq!(talker.next_stderr_line(second).as_deref(), Some("one"));
        assert_eq!(talker.next_stderr_line(second).as_deref(), Some("two"));
        assert!(talker.wait_exit(second).expect("exited").success());
        assert_eq!(talker.stderr_lines(), ["one", "two"]);
    }
}

/// Lines of the serial protocol for the tests of both its ends.
pub mod serial {
    /// PC command lines a board must ignore, with no echo and no effect, in this order: 3 out
    /// of range (`$F,101`, `$B,2`, `$I,3`), 5 malformed (`$F`, `$F,5x`, `$X,1`, `$F,1` cut by
    /// the next `$`, and `$`), 2 unknown (`$Q`, and `$garbage`: the `$` left open by `$F,1$`
    /// takes it in), and 1 resync (at that `$`).
    pub const BAD_COMMANDS: &[&[u8]] = &[
        b"$F,101\r\n",
        b"$B,2\r\n",
        b"$I,3\r\n",
        b"$Q\r\n",
        b"$F\r\n",
        b"$F,5x\r\n",
        b"$X,1\r\n",
        b"$F,1$",
        b"garbage\r\n",
        b"$\r\n",
    ];
}

/// Mutation fuzzing on stable Rust, for the parsers that read input from outside (the serial
/// line, the board's commands, the rig file, MCAP logs): valid samples mutated at random,
/// fed to the parser, which must not panic. Deterministic for a seed, no dependencies.
pub mod fuzz {
    /// Valid lines of the serial protocol, both directions, as samples to mutate: every PC
    /// command (and a duty out of range), stream lines at the limits of their fields, and the
    /// board's banner. The fuzz harnesses of the protocol's parsers and of the board emulator
    /// start from these.
    pub const SERIAL_LINES: &[&[u8]] = &[
        b"$F,50\r\n",
        b"$F,0\r\n",
        b"$F,100\r\n",
        b"$F,101\r\n",
        b"$I,1\r\n",
        b"$I,0\r\n",
        b"$A\r\n",
        b"$B,1\r\n",
        b"$B,0\r\n",
        b"$X\r\n",
        b"$1234,2048,-448,1000\r\n",
        b"$4294967295,4095,9999999,4095\r\n",
        b"$0,0,-9999999,0\r\n",
        b"$STM32 gymnast board\r\n",
    ];

    /// How many inputs a long run feeds: `RIG_FUZZ_INPUTS`, else `default`.
    pub fn inputs(default: u64) -> u64 {
        std::env::var("RIG_FUZZ_INPUTS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    }

    /// The long run of a fuzz harness: `run(inputs, seed)` with [`inputs`] (10 million unless
    /// `RIG_FUZZ_INPUTS` says otherwise), timed and reported.
    pub fn long_run(run: impl FnOnce(u64, u64)) {
        let t = std::time::Instant::now();
        let n = inputs(10_000_000);
        run(n, 0x5eed);
        println!("{n} inputs in {:.1} s", t.elapsed().as_secs_f64());
    }

    /// The two tests of a fuzz harness `run(inputs, seed)`: `fuzz_quick`, `quick` inputs from
    /// seed 1 in every test run, and `fuzz_long` ([`long_run`], ignored: `cargo test --release
    /// -p <crate> --test fuzz -- --ignored`).
    #[macro_export]
    macro_rules! fuzz_tests {
        ($run:path, $quick:expr) => {
            #[test]
            fn fuzz_quick() {
                $run($quick, 1);
            }

            #[test]
            #[ignore = "long: 10 million inputs (RIG_FUZZ_INPUTS); run with --release -- --ignored"]
            fn fuzz_long() {
                $crate::fuzz::long_run($run);
            }
        };
    }

    /// xorshift64*: fast and good enough to choose mutations.
    pub struct Mutator {
        state: u64,
        buf: Vec<u8>,
    }

    impl Mutator {
        pub fn new(seed: u64) -> Self {
            Self {
                state: seed.max(1),
                buf: Vec::new(),
            }
        }

        pub fn next_u64(&mut self) -> u64 {
            let mut x = self.state;
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            self.state = x;
            x.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }

        fn below(&mut self, n: usize) -> usize {
            if n == 0 {
                0
            } else {
                (self.next_u64() % n as u64) as usize
            }
        }

        /// One input: a sample (or two spliced) with 1–8 random edits — bytes flipped, set to
        /// interesting values, inserted, deleted, duplicated; or cut short; now and then pure
        /// noise. `interesting` bytes (e.g. `$`, `,`, `\r`, `\n`) are favoured.
        pub fn mutate(&mut self, samples: &[&[u8]], interesting: &[u8]) -> &[u8] {
            self.buf.clear();
            let a = samples[self.below(samples.len())];
            self.buf.extend_from_slice(a);
            if self.below(8) == 0 {
                // Splice another sample's tail at a random point.
                let b = samples[self.below(samples.len())];
                let cut = self.below(self.buf.len() + 1);
                self.buf.truncate(cut);
                let from = self.below(b.len() + 1);
                self.buf.extend_from_slice(&b[from..]);
            }
            if self.below(50) == 0 {
                let n = self.below(64);
                self.buf.clear();
                for _ in 0..n {
                    let v = self.next_u64() as u8;
                    self.buf.push(v);
                }
                return &self.buf;
            }
            let edits = 1 + self.below(8);
            for _ in 0..edits {
                let len = self.buf.len();
                let byte = if !interesting.is_empty() && self.below(2) == 0 {
                    interesting[self.below(interesting.len())]
                } else {
                    self.next_u64() as u8
                };
                match self.below(6) {
                    0 if len > 0 => {
                        let i = self.below(len);
                        self.buf[i] ^= 1 << self.below(8);
                    }
                    1 if len > 0 => {
                        let i = self.below(len);
                        self.buf[i] = byte;
                    }
                    2 => {
                        let i = self.below(len + 1);
                        self.buf.insert(i, byte);
                    }
                    3 if len > 0 => {
                        let i = self.below(len);
                        self.buf.remove(i);
                    }
                    4 if len > 0 => {
                        // Duplicate a run (repeated fields, doubled terminators).
                        let i = self.below(len);
                        let n = 1 + self.below((len - i).min(16));
                        let run: Vec<u8> = self.buf[i..i + n].to_vec();
                        let at = self.below(self.buf.len() + 1);
                        for (k, b) in run.into_iter().enumerate() {
                            self.buf.insert(at + k, b);
                        }
                    }
                    _ => {
                        let cut = self.below(len + 1);
                        self.buf.truncate(cut);
                    }
                }
            }
            &self.buf
        }
    }
}

/// Sample MCAP logs for the tests of the log tools and their readers (feature `logs`).
#[cfg(feature = "logs")]
pub mod logs {
    use rig_bus::msg::{Measurement, Stamp, State};
    use rig_record::queue::{Item, Queued};
    use rig_record::sink::{McapSink, SinkConfig};
    use std::path::{Path, PathBuf};

    /// Writes a log of `frames` frames into `dir` with the logger's own sink, as one file of
    /// instance `instance` with the rig file `rig_text` (from `rig_source`): per frame a
    /// measurement and a state (default values but their stamps: seq 1, 2, …, received 4 ms
    /// apart from 1 s on). Returns the file's path.
    pub fn write_sample_log(
        dir: &Path,
        instance: &str,
        rig_text: &str,
        rig_source: &str,
        frames: u64,
    ) -> PathBuf {
        let cfg = SinkConfig::single_file(dir, instance, rig_text, rig_source);
        let mut sink = McapSink::open(&cfg, 1, None).unwrap();
        for seq in 1..=frames {
            let stamp = Stamp {
                seq,
                t_rx_ns: 1_000_000_000 + seq * 4_000_000,
            };
            for item in [
                Item::Measurement(Measurement {
                    stamp,
                    ..Default::default()
                }),
                Item::State(State {
                    stamp,
                    ..Default::default()
                }),
            ] {
                sink.write(&Queued {
                    rx_ns: stamp.t_rx_ns,
                    item,
                })
                .unwrap();
            }
        }
        sink.finish("test", 0).unwrap()
    }
}
