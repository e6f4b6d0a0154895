//! `rig-io` end to end, as real processes: the simulated board ([`BoardLoop`] over a real
//! pseudo-terminal, byte-paced at 115200 baud) in a thread of this test, the real `rig-io`
//! binary on its port in its own stack instance, and this test on the bus in place of the rest of
//! the stack (subscribing to `rig/measurement`, publishing `rig/actuation`).
//!
//! Between the board's pty and the port `rig-io` opens sits a tap: a second pty whose master
//! this test holds, copying bytes both ways and logging every command the PC sends, with its
//! time. The board's own hook only sees duty/direction *changes*; the tap shows the order of
//! commands (duty 0 first, `$I` only on change, `$F` then `$B,0` at shutdown).
//!
//! The tests run one at a time (they share two cores with everything else on the machine, and
//! measure timing).

use std::os::fd::{AsRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::process::{Command as ProcCommand, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rig_board::board::StreamSample;
use rig_board::board_loop::{BoardLoop, BoardLoopConfig, FnHook, LoopStats};
use rig_board::client;
use rig_board::pty::Pty;
use rig_bus::latency::decode_snapshot;
use rig_bus::msg::{measurement_flags, Actuation, IoStatus, LatencySnapshot, Measurement, Stamp};
use rig_bus::poll::wait_readable;
use rig_bus::{now_ns, Bus, Instance, Pub, Sub};
use rig_io::protocol::{parse_command, Command, LineFramer};
use rig_model::RigFile;
use rig_testkit::{binary, instance_name, Child};

const BAUD: u32 = 115_200;
const PERIOD_NS: u64 = 4_000_000;
/// Known raw readings: θ = (2048 − 1024) · 2π/4096 = π/2; φ = −448 · 2π/896 = −π;
/// τ = 1000 · 5.386e-4 N·m (sign: the commanded direction).
const THETA_RAW: u16 = 2048;
const PHI_RAW: i32 = -448;
const TAU_RAW: u16 = 1000;

static SERIAL: Mutex<()> = Mutex::new(());

/// SCHED_FIFO priorities of the rig file's `[realtime]` section for the parts this test plays:
/// the simulated board (simplant) and the stack answering measurements (supervisor).
const PRIO_BOARD: i32 = 80;
const PRIO_ANSWER: i32 = 88;

/// Runs the calling thread at SCHED_FIFO `prio`, as the stack's processes do, or else at
/// nice −10 (best effort, silently). The tests measure timing on a machine shared with
/// compilers; without this, host stalls of tens of ms in the board thread drown what they
/// measure (the properties checked do not depend on it).
fn realtime(prio: i32) {
    let p = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: plain calls on the calling thread with a valid sched_param.
    unsafe {
        if libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &p) != 0 {
            libc::setpriority(libc::PRIO_PROCESS, 0, -10);
        }
    }
}

/// One test at a time; the test thread answers at the supervisor's priority.
fn serial() -> MutexGuard<'static, ()> {
    let g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    realtime(PRIO_ANSWER);
    g
}

fn rig() -> RigFile {
    RigFile::default_gymnast()
}

// ---------------------------------------------------------------------------------------------
// The simulated board with a tap
// ---------------------------------------------------------------------------------------------

type Hook =
    FnHook<Box<dyn FnMut(u64) -> StreamSample + Send>, Box<dyn FnMut(u64, u8, bool) + Send>>;

#[derive(Default)]
struct Logs {
    /// (t_ns, duty, direction) each time the board's duty or direction changed.
    changes: Vec<(u64, u8, bool)>,
    /// (t_ns, command) for every command the PC sent, as the tap saw it.
    commands: Vec<(u64, Command)>,
}

type Shared = Arc<Mutex<Logs>>;

struct Board {
    stop: Arc<AtomicBool>,
    board: Option<JoinHandle<LoopStats>>,
    tap: Option<JoinHandle<()>>,
}

fn test_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-io-e2e-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).expect("test dir");
    d
}

impl Board {
    /// A powered-up board whose port is reachable at `link`, streaming `t_ms` from `t0_ms`.
    fn start(link: &Path, t0_ms: u32, logs: Shared) -> Board {
        let board_pty = Pty::open(BAUD, None).expect("board pty");
        let port_pty = Pty::open(BAUD, Some(link)).expect("port pty");
        let stop = Arc::new(AtomicBool::new(false));
        let mut t_ms = t0_ms;
        let log = logs.clone();
        let hook: Hook = FnHook(
            Box::new(move |_now| {
                t_ms = t_ms.wrapping_add(4);
                StreamSample {
                    t_ms,
                    theta_raw: THETA_RAW,
                    phi_raw: PHI_RAW,
                    tau_raw: TAU_RAW,
                }
            }),
            Box::new(move |t, duty, dir| log.lock().unwrap().changes.push((t, duty, dir))),
        );
        // The tap's end of the board's line: the board pty's slave, raw.
        let slave = open_raw(board_pty.slave_path());
        let s1 = stop.clone();
        let board = std::thread::spawn(move || {
            realtime(PRIO_BOARD);
            let mut lp = BoardLoop::new(board_pty, BoardLoopConfig::default(), hook);
            lp.run(&s1).expect("board loop");
            *lp.stats()
        });
        let s2 = stop.clone();
        let log = logs.clone();
        let tap = std::thread::spawn(move || tap(port_pty, slave, &s2, &log));
        Board {
            stop,
            board: Some(board),
            tap: Some(tap),
        }
    }

    /// Powers the board off and takes its port away (both ptys closed, the link removed).
    fn kill(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.board.take() {
            let st = t.join().expect("board thread");
            println!(
                "board loop: {} periods, {} overruns, latest tick {:.3} ms late, {} bytes lost",
                st.periods,
                st.overruns,
                st.max_tick_late_ns as f64 * 1e-6,
                st.tx_lost_bytes
            );
        }
        if let Some(t) = self.tap.take() {
            t.join().expect("tap thread");
        }
    }
}

impl Drop for Board {
    fn drop(&mut self) {
        self.stop();
    }
}

/// `path` opened raw and non-blocking (the tap must never wait on a side nobody reads).
fn open_raw(path: &Path) -> OwnedFd {
    client::open_raw(path, BAUD, true).unwrap_or_else(|e| panic!("open {}: {e}", path.display()))
}

fn raw_read(fd: i32, buf: &mut [u8]) -> usize {
    // SAFETY: valid buffer.
    let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
    n.max(0) as usize
}

fn raw_write(fd: i32, buf: &[u8]) {
    // SAFETY: valid buffer. What does not fit is lost, as on a wire nobody listens to.
    unsafe { libc::write(fd, buf.as_ptr().cast(), buf.len()) };
}

/// Copies bytes between `rig-io`'s port (the master of `port`) and the board's line (`slave`),
/// logging the commands going to the board.
fn tap(port: Pty, slave: OwnedFd, stop: &AtomicBool, logs: &Shared) {
    realtime(PRIO_BOARD);
    let (pm, bs) = (port.master_fd(), slave.as_raw_fd());
    let mut framer = LineFramer::new();
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        let mask = wait_readable(&[pm, bs], Duration::from_millis(5));
        if mask & 1 != 0 {
            let n = raw_read(pm, &mut buf);
            let t = now_ns();
            raw_write(bs, &buf[..n]);
            for &b in &buf[..n] {
                if let Some(line) = framer.push_byte(b) {
                    if let Ok(cmd) = parse_command(line) {
                        logs.lock().unwrap().commands.push((t, cmd));
                    }
                }
            }
        }
        if mask & 2 != 0 {
            let n = raw_read(bs, &mut buf);
            raw_write(pm, &buf[..n]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// rig-io and the bus
// ---------------------------------------------------------------------------------------------

/// `rig-io` on `port` in `instance`; its stderr shown (prefixed) and kept.
fn start_rig_io(instance: &str, port: &Path) -> Child {
    Child::spawn_capturing(
        ProcCommand::new(binary("rig-io"))
            .arg("--port")
            .arg(port)
            .arg("--instance")
            .arg(instance)
            .stdin(Stdio::null())
            .stdout(Stdio::null()),
        "    [rig-io] ",
    )
    .expect("spawn rig-io")
}

struct Stack {
    _bus: Bus,
    meas: Sub<Measurement>,
    act: Pub<Actuation>,
    status: Sub<IoStatus>,
    latency: Sub<LatencySnapshot>,
    name: String,
}

impl Stack {
    fn join(tag: &str) -> Stack {
        let name = instance_name(&format!("io{tag}"));
        let inst = Instance::new(&name).expect("instance");
        let bus = Bus::open(&inst, "rig-io-test").expect("bus");
        Stack {
            meas: bus.subscriber::<Measurement>(32).expect("sub"),
            act: bus.publisher::<Actuation>().expect("pub"),
            status: bus.subscriber::<IoStatus>(16).expect("status"),
            latency: bus
                .subscriber_named::<LatencySnapshot>("rig/latency/io", 8)
                .expect("latency"),
            _bus: bus,
            name,
        }
    }

    /// Waits up to `timeout` for measurements; returns those that came.
    fn wait_measurements(&self, timeout: Duration) -> Vec<Measurement> {
        let end = Instant::now() + timeout;
        let mut v = Vec::new();
        loop {
            self.meas.drain(|m| v.push(*m));
            let now = Instant::now();
            if !v.is_empty() || now >= end {
                return v;
            }
            if wait_readable(&[self.meas.fd()], end - now) != 0 {
                self.meas.clear_events();
            }
        }
    }

    /// For `dur`, answers the newest measurement each time with `answer(m)` (None: no answer).
    /// Returns every measurement seen.
    fn run_for(
        &self,
        dur: Duration,
        mut answer: impl FnMut(&Measurement) -> Option<Actuation>,
    ) -> Vec<Measurement> {
        let end = Instant::now() + dur;
        let mut all = Vec::new();
        while Instant::now() < end {
            let got = self.wait_measurements(Duration::from_millis(20));
            if let Some(m) = got.last() {
                if let Some(a) = answer(m) {
                    self.act.send(&a).expect("publish actuation");
                }
            }
            all.extend(got);
        }
        all
    }

    fn latest_status(&self) -> Option<IoStatus> {
        self.status.latest()
    }

    /// Waits until a status satisfying `ok` arrives.
    fn wait_status(&self, timeout: Duration, ok: impl Fn(&IoStatus) -> bool) -> Option<IoStatus> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            let _ = wait_readable(&[self.status.fd()], Duration::from_millis(20));
            self.status.clear_events();
            let mut hit = None;
            self.status.drain(|s| {
                if ok(s) {
                    hit = Some(*s);
                }
            });
            if hit.is_some() {
                return hit;
            }
            // Keep the measurement buffer from filling with stale frames.
            self.meas.drain(|_| {});
        }
        None
    }
}

fn torque(m: &Measurement, tau: f64) -> Actuation {
    Actuation {
        stamp: Stamp {
            seq: m.stamp.seq,
            t_rx_ns: m.stamp.t_rx_ns,
        },
        tau,
        armed: 1,
        ..Default::default()
    }
}

fn expected_duty(tau: f64) -> u8 {
    let r = rig();
    r.motor
        .torque_to_command(tau.clamp(-r.safety.torque_limit_nm, r.safety.torque_limit_nm))
        .duty_percent
}

/// Commands logged at or after `t`.
fn commands_since(logs: &Shared, t: u64) -> Vec<(u64, Command)> {
    logs.lock()
        .unwrap()
        .commands
        .iter()
        .copied()
        .filter(|(tc, _)| *tc >= t)
        .collect()
}

fn changes_since(logs: &Shared, t: u64) -> Vec<(u64, u8, bool)> {
    logs.lock()
        .unwrap()
        .changes
        .iter()
        .copied()
        .filter(|(tc, _, _)| *tc >= t)
        .collect()
}

/// The fraction of [t0, t1] during which the board held `duty` (and, for a non-zero duty,
/// `dir`), from its change log.
fn fraction_at(logs: &Shared, t0: u64, t1: u64, duty: u8, dir: bool) -> f64 {
    let ch = logs.lock().unwrap().changes.clone();
    let mut state = ch
        .iter()
        .rev()
        .find(|c| c.0 <= t0)
        .map_or((0, true), |c| (c.1, c.2));
    let matches = |s: (u8, bool)| s.0 == duty && (duty == 0 || s.1 == dir);
    let (mut t, mut held) = (t0, 0u64);
    for c in ch.iter().filter(|c| c.0 > t0 && c.0 < t1) {
        if matches(state) {
            held += c.0 - t;
        }
        t = c.0;
        state = (c.1, c.2);
    }
    if matches(state) {
        held += t1 - t;
    }
    held as f64 / (t1 - t0) as f64
}

/// Waits until `rig-io` has sent its first commands to a board (started after `t`).
fn wait_first_command(logs: &Shared, t: u64, timeout: Duration) -> Vec<(u64, Command)> {
    let end = Instant::now() + timeout;
    loop {
        let c = commands_since(logs, t);
        if c.len() >= 3 || Instant::now() >= end {
            return c;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn setup(tag: &str) -> (Stack, PathBuf, Shared, Board) {
    let stack = Stack::join(tag);
    let link = test_dir(tag).join("board");
    let logs: Shared = Arc::default();
    let board = Board::start(&link, 1000, logs.clone());
    (stack, link, logs, board)
}

/// [`setup`], with `rig-io` started on the port and streaming (measurements on the bus).
fn streaming(tag: &str) -> (Stack, PathBuf, Shared, Board, Child) {
    let (stack, link, logs, board) = setup(tag);
    let io = start_rig_io(&stack.name, &link);
    assert!(!stack.wait_measurements(Duration::from_secs(5)).is_empty());
    (stack, link, logs, board, io)
}

// ---------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------

#[test]
fn measurements_arrive_at_the_stream_rate_with_si_values() {
    let _g = serial();
    let (stack, link, logs, _board) = setup("rate");
    let t_start = now_ns();
    let _io = start_rig_io(&stack.name, &link);

    // The first thing the board hears is duty 0, then streaming on.
    let first = wait_first_command(&logs, t_start, Duration::from_secs(5));
    assert_eq!(
        first.first().map(|c| c.1),
        Some(Command::Duty(0)),
        "{first:?}"
    );
    assert!(
        first.iter().any(|c| c.1 == Command::Stream(true)),
        "{first:?}"
    );

    let got = stack.wait_measurements(Duration::from_secs(5));
    assert!(!got.is_empty(), "no measurement within 5 s");
    let t0 = Instant::now();
    let mut all = got;
    all.extend(stack.run_for(Duration::from_secs(2), |_| None));
    let secs = t0.elapsed().as_secs_f64();

    let rig = rig();
    let s = rig.sensors;
    let mut stalls = 0;
    for (i, m) in all.iter().enumerate() {
        assert!(
            (m.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
            "theta {}",
            m.theta
        );
        assert!((m.phi + std::f64::consts::PI).abs() < 1e-9, "phi {}", m.phi);
        let tau = f64::from(TAU_RAW) * s.current.nm_per_count;
        assert!(
            (m.tau_measured - tau).abs() < 1e-9,
            "tau {}",
            m.tau_measured
        );
        assert_eq!(
            (m.theta_raw, m.phi_raw, m.tau_raw),
            (THETA_RAW, PHI_RAW, TAU_RAW)
        );
        assert!((m.t_board_s - f64::from(m.t_board_ms) * 1e-3).abs() < 1e-9);
        if i > 0 {
            let p = &all[i - 1];
            assert_eq!(m.stamp.seq, p.stamp.seq + 1, "consecutive seq");
            // Equal when one read brought two lines (rig-io was late to read).
            assert!(m.stamp.t_rx_ns >= p.stamp.t_rx_ns);
            assert_eq!(m.t_board_ms, p.t_board_ms + 4);
            // FIRST again only after the board was silent for io_watchdog_ms (a stalled host).
            let gap = m.stamp.t_rx_ns - p.stamp.t_rx_ns;
            let silent = gap >= u64::from(rig.timing.io_watchdog_ms) * 1_000_000;
            // STALLED: a host stall queued more frames than the stall limit for one read.
            let f = m.flags & !measurement_flags::STALLED;
            assert!(f == 0 || (silent && f == measurement_flags::FIRST), "{m:?}");
            stalls += u32::from(silent);
        }
    }
    assert_eq!(all[0].stamp.seq, 1, "numbered from 1");
    assert_eq!(
        all[0].flags & measurement_flags::FIRST,
        measurement_flags::FIRST
    );
    // 2 s after the first one, at 250 Hz.
    let rate = (all.len() - 1) as f64 / secs;
    println!(
        "{} measurements in {secs:.3} s: {rate:.1} Hz ({stalls} gaps over the silence limit)",
        all.len()
    );
    // The rate is the board's: every line it sent arrived, in order, once (seq and board time
    // step by one frame above). The wall-clock rate and spacing are printed, not asserted: a
    // host stall (this VM's reach 0.3 s) moves them, and says nothing about rig-io.
    let mut dts: Vec<u64> = all
        .windows(2)
        .map(|w| w[1].stamp.t_rx_ns - w[0].stamp.t_rx_ns)
        .collect();
    dts.sort_unstable();
    println!(
        "frame spacing: median {:.3} ms, max {:.3} ms",
        dts[dts.len() / 2] as f64 * 1e-6,
        dts[dts.len() - 1] as f64 * 1e-6
    );
    assert!(
        all.len() > 250,
        "only {} measurements in 2 s of streaming",
        all.len()
    );

    // Nobody answered: the board stayed at duty 0 all along, and the misses are counted.
    assert!(changes_since(&logs, t_start).iter().all(|c| c.1 == 0));
    let st = stack
        .wait_status(Duration::from_secs(3), |s| s.frames > 200 && s.link_up == 1)
        .expect("io status");
    println!("{st:?}");
    assert!(st.deadline_misses > 100 && st.watchdog_zero > 100);
    assert_eq!(st.malformed + st.overlong + st.out_of_range, 0);
    assert_eq!(st.port.as_str(), link.to_str().unwrap());
}

#[test]
fn actuations_turn_into_duty_and_direction_at_the_board() {
    let _g = serial();
    let (stack, _, logs, _board, _io) = streaming("act");

    let phases: [(f64, u8); 4] = [(2.0, 1), (-1.0, 1), (10.0, 1), (2.0, 0)];
    let mut frames = 0;
    let t_begin = now_ns();
    let mut prev = 0u8;
    for (tau, armed) in phases {
        let t_phase = now_ns();
        let ms = stack.run_for(Duration::from_millis(800), |m| {
            Some(Actuation {
                armed,
                ..torque(m, tau)
            })
        });
        let t_end = now_ns();
        frames += ms.len();
        let want = if armed == 1 { expected_duty(tau) } else { 0 };
        // After the first few frames the board holds the commanded duty and direction; a
        // frame answered too late by this (loaded) test process shows as a brief zero.
        let held = fraction_at(&logs, t_phase + 50_000_000, t_end, want, tau > 0.0);
        let ch = changes_since(&logs, t_phase);
        println!(
            "tau {tau} armed {armed}: duty {want} held {:.1} % of the phase, {} changes",
            held * 100.0,
            ch.len()
        );
        assert!(
            held > 0.8,
            "duty {want} for {tau} N·m held only {held:.3}: {ch:?}"
        );
        // No other duty ever reached the board (the direction may switch just before the
        // duty, so the previous duty can show once with the new direction).
        assert!(
            ch.iter().all(|c| c.1 == want || c.1 == 0 || c.1 == prev),
            "{ch:?}"
        );
        prev = want;
    }
    assert_eq!(expected_duty(2.0), 26);
    assert_eq!(expected_duty(10.0), 50, "limited to 3.823 N·m");

    // `$I` only on a direction change: +, −, + → three (the first because rig-io cannot know
    // the board's direction after opening).
    let cmds = commands_since(&logs, t_begin);
    let dirs: Vec<bool> = cmds
        .iter()
        .filter_map(|c| match c.1 {
            Command::Direction(d) => Some(d),
            _ => None,
        })
        .collect();
    assert_eq!(dirs, [true, false, true]);
    // `$F` every frame (answered or by the watchdog).
    let duties = cmds
        .iter()
        .filter(|c| matches!(c.1, Command::Duty(_)))
        .count();
    println!("{frames} frames, {duties} $F commands");
    // One per frame, but for frames read together with the next one (rig-io late).
    assert!(duties as f64 >= frames as f64 * 0.8);

    // Latency, from rig-io's own histogram (published once a second).
    std::thread::sleep(Duration::from_millis(1100));
    let mut found = 0;
    stack.latency.drain(|snap| {
        if let Ok(h) = decode_snapshot(snap) {
            if snap.count > 0 {
                found += 1;
                println!(
                    "{}: n={} p50={:.1} us p99={:.1} us max={:.1} us, over deadline {}",
                    snap.stage.as_str(),
                    h.len(),
                    h.value_at_quantile(0.5) as f64 / 1e3,
                    h.value_at_quantile(0.99) as f64 / 1e3,
                    h.max() as f64 / 1e3,
                    snap.deadline_misses
                );
            }
        }
    });
    assert!(found > 0, "no latency snapshot from rig-io");
    let st = stack.latest_status().expect("status");
    println!(
        "deadline misses {} of {} frames, watchdog zero {}",
        st.deadline_misses, st.frames, st.watchdog_zero
    );
    assert!(st.echoes > 0);
}

#[test]
fn without_actuation_the_board_gets_duty_zero_within_the_deadline() {
    let _g = serial();
    let (stack, _, logs, _board, _io) = streaming("wd");
    let deadline = u64::from(rig().timing.actuation_deadline_us) * 1000;
    let misses0 = stack
        .wait_status(Duration::from_secs(2), |_| true)
        .map_or(0, |s| s.deadline_misses);
    // Several times: answer with 2 N·m, then stop answering, as if the supervisor died. Nine
    // cycles, so that the median stands even if four of them met a host stall (seen: 4 ms).
    let mut delays = Vec::new();
    for _ in 0..9 {
        stack.run_for(Duration::from_millis(300), |m| Some(torque(m, 2.0)));
        let t_stop = now_ns();
        let unanswered = stack.run_for(Duration::from_millis(150), |_| None);
        let Some(first) = unanswered.iter().find(|m| m.stamp.t_rx_ns > t_stop) else {
            continue;
        };
        let t_frame = first.stamp.t_rx_ns;
        // Only measurable if the board was driving the motor when that frame came (a late
        // answer from this test may already have let the watchdog zero it).
        if fraction_at(&logs, t_frame - 1, t_frame, 26, true) < 1.0 {
            continue;
        }
        let zero = changes_since(&logs, t_frame)
            .into_iter()
            .find(|c| c.1 == 0)
            .expect("duty went to 0");
        let delay = zero.0.saturating_sub(t_frame);
        // It stays 0 while nobody answers.
        assert!(
            fraction_at(&logs, zero.0, now_ns(), 0, true) == 1.0,
            "duty came back without an actuation"
        );
        delays.push(delay);
    }
    delays.sort_unstable();
    println!(
        "duty 0 at the board after the first unanswered frame: {:?} ms (deadline {:.1} ms, \
         period {:.1} ms)",
        delays.iter().map(|d| *d as f64 * 1e-6).collect::<Vec<_>>(),
        deadline as f64 * 1e-6,
        PERIOD_NS as f64 * 1e-6
    );
    assert!(delays.len() >= 5, "too few measurable cycles: {delays:?}");
    // Deadline + `$F,0` on the wire (0.5 ms) + scheduling: within one period. Single cycles
    // are not asserted: when this loaded test process answers a frame late, the watchdog's
    // zero for *that* frame can reach a momentarily stalled board loop after the next frame
    // was read. "Never before the deadline" is checked exactly in `link`'s unit tests.
    let median = delays[delays.len() / 2];
    assert!(median >= deadline, "median {median} ns before the deadline");
    assert!(median <= PERIOD_NS, "median over one period");
    let st = stack
        .wait_status(Duration::from_secs(2), |s| s.deadline_misses > misses0 + 50)
        .expect("misses counted");
    assert!(st.watchdog_zero > 50);
}

#[test]
fn restarted_rig_io_sends_duty_zero_first_and_sigterm_stops_cleanly() {
    let _g = serial();
    let (stack, link, logs, _board, mut io) = streaming("restart");
    stack.run_for(Duration::from_millis(500), |m| Some(torque(m, 2.0)));
    // Killed without a chance to clean up: the board is left driving the motor.
    io.signal(libc::SIGKILL);
    io.wait_exit(Duration::from_secs(2))
        .expect("rig-io did not exit");
    std::thread::sleep(Duration::from_millis(100));
    let left = changes_since(&logs, 0).last().copied().unwrap();
    // (Unless this test's last answer was late and the watchdog got there first.)
    println!("board left at {left:?} by the killed rig-io");

    let t_restart = now_ns();
    let mut io = start_rig_io(&stack.name, &link);
    let first = wait_first_command(&logs, t_restart, Duration::from_secs(5));
    assert_eq!(
        first.first().map(|c| c.1),
        Some(Command::Duty(0)),
        "{first:?}"
    );
    if left.1 != 0 {
        // The board takes the `$F,0` half a millisecond after the tap saw it.
        let end = Instant::now() + Duration::from_secs(1);
        while changes_since(&logs, t_restart).is_empty() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(5));
        }
        let zero = changes_since(&logs, t_restart);
        assert_eq!(zero.first().map(|c| c.1), Some(0), "{zero:?}");
    }
    // Frames from the new rig-io start again at 1.
    let got = stack.wait_measurements(Duration::from_secs(5));
    assert_eq!(got.first().map(|m| m.stamp.seq), Some(1));

    let t_ans = now_ns();
    stack.run_for(Duration::from_millis(500), |m| Some(torque(m, 2.0)));
    let held = fraction_at(&logs, t_ans + 50_000_000, now_ns(), 26, true);
    assert!(held > 0.8, "duty 26 held {held:.3}");
    let t_term = now_ns();
    io.signal(libc::SIGTERM);
    let status = io
        .wait_exit(Duration::from_secs(3))
        .expect("rig-io did not exit");
    assert!(status.success(), "exit status {status:?}");
    std::thread::sleep(Duration::from_millis(50));
    let after: Vec<Command> = commands_since(&logs, t_term)
        .into_iter()
        .map(|c| c.1)
        .collect();
    let tail = &after[after.len().saturating_sub(2)..];
    assert_eq!(
        tail,
        [Command::Duty(0), Command::Stream(false)],
        "{after:?}"
    );
    assert_eq!(changes_since(&logs, t_term).last().map(|c| c.1), Some(0));
    assert!(io
        .stderr_lines()
        .iter()
        .any(|l| l.contains("stopped after")));
}

#[test]
fn streaming_resumes_when_the_port_comes_back() {
    let _g = serial();
    let (stack, link, logs, board, mut io) = streaming("loss");
    let before = stack.run_for(Duration::from_millis(500), |m| Some(torque(m, 2.0)));
    let last_seq = before.last().unwrap().stamp.seq;

    // The simulator goes away: both ptys closed, the link removed.
    board.kill();
    // (A stalled host can make the board silent, link_up 0, before: wait for the loss itself.)
    let down = stack
        .wait_status(Duration::from_secs(2), |s| {
            s.link_up == 0 && s.link_losses > 0
        })
        .expect("link down reported");
    assert_eq!(down.link_losses, 1);
    // What was published before the loss may still be queued for this test: taken now, so that
    // only a measurement made after it would count below.
    let _ = stack.wait_measurements(Duration::ZERO);
    std::thread::sleep(Duration::from_millis(500));
    assert!(io.alive(), "rig-io must survive the port going away");
    assert!(stack
        .wait_measurements(Duration::from_millis(50))
        .is_empty());

    // A new simulator, a new pty, the same path.
    let logs2: Shared = Arc::default();
    let t_back = now_ns();
    let _board2 = Board::start(&link, 0, logs2.clone());
    let first = wait_first_command(&logs2, 0, Duration::from_secs(5));
    assert_eq!(
        first.first().map(|c| c.1),
        Some(Command::Duty(0)),
        "{first:?}"
    );
    let got = stack.wait_measurements(Duration::from_secs(5));
    let m = got.first().expect("streaming resumed");
    println!(
        "streaming resumed {:.0} ms after the new port appeared",
        (m.stamp.t_rx_ns - t_back) as f64 * 1e-6
    );
    assert!(m.stamp.seq > last_seq, "numbering goes on");
    assert_ne!(m.flags & measurement_flags::FIRST, 0);
    let t_ans = now_ns();
    stack.run_for(Duration::from_millis(500), |m| Some(torque(m, 2.0)));
    let held = fraction_at(&logs2, t_ans + 50_000_000, now_ns(), 26, true);
    assert!(held > 0.8, "duty 26 held {held:.3} on the new board");
    let up = stack
        .wait_status(Duration::from_secs(2), |s| s.link_up == 1)
        .expect("link up again");
    assert_eq!(up.link_losses, 1);
    assert!(io.alive());
    drop(logs);
}

/// `--lockstep-deadline-ms` makes rig-io wait up to that long for each frame's actuation: for
/// the simulator only. On a port that is not a pseudo-terminal (here `/dev/null`, a character
/// device of major 1, as a USB adapter's ttyUSB is of major 188) rig-io refuses, naming the
/// option and the port, and exits non-zero. The same rig-io started on a pty with the option is
/// what `rig scenario` does (crates/harness, tests/stack_e2e.rs), so this cannot pass by
/// refusing everything.
#[test]
fn lockstep_deadlines_are_refused_on_a_port_that_is_not_a_pseudo_terminal() {
    let _g = serial();
    let stack = Stack::join("lockref");
    let mut child = ProcCommand::new(binary("rig-io"))
        .args(["--port", "/dev/null", "--lockstep-deadline-ms", "500"])
        .arg("--instance")
        .arg(&stack.name)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn rig-io");
    // A rig-io that accepts the port keeps retrying it: stopped after 5 s.
    let end = Instant::now() + Duration::from_secs(5);
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break Some(st);
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    if let Some(mut pipe) = child.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut pipe, &mut err);
    }
    let status = status.unwrap_or_else(|| panic!("rig-io still running after 5 s: {err}"));
    assert!(!status.success(), "rig-io accepted /dev/null: {err}");
    assert!(
        err.contains("--lockstep-deadline-ms") && err.contains("/dev/null"),
        "the refusal does not name the option and the port: {err}"
    );
}
