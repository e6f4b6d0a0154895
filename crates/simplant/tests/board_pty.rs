//! The simulated board over a real pseudo-terminal, seen from the PC side like a serial port.
//!
//! A [`BoardLoop`] runs in a thread with a fake plant (fixed readings, 4 ms period, 115200
//! baud); the test opens the pty's symlink, puts it in raw mode and checks the protocol
//! (`docs/PROTOCOL.md`) end to end, and the wire pacing of stream lines.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use rig_protocol::{parse_line, BoardLine, FrameTracker, IDENTIFY_LINE};
use rig_simplant::board::StreamSample;
use rig_simplant::board_loop::{BoardLoop, BoardLoopConfig, FnHook};
use rig_simplant::client;
use rig_simplant::pty::{monotonic_ns, Pacer, Pty};

const BAUD: u32 = 115_200;
const THETA: u16 = 2048;
const PHI: i32 = -1234;
const TAU: u16 = 100;

/// The two tests share two cores with the rest of the machine; running them one at a time keeps
/// the timing measurement honest.
static SERIAL: Mutex<()> = Mutex::new(());

type Actuations = Arc<Mutex<Vec<(u64, u8, bool)>>>;
type Hook =
    FnHook<Box<dyn FnMut(u64) -> StreamSample + Send>, Box<dyn FnMut(u64, u8, bool) + Send>>;

struct Sim {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<BoardLoop<Hook>>>,
    actuations: Actuations,
    link: PathBuf,
}

impl Sim {
    fn start(name: &str) -> Sim {
        let dir = test_dir(name);
        let link = dir.join("board");
        let pty = Pty::open(BAUD, Some(&link)).expect("open pty");
        println!(
            "board pty: {} -> {}",
            link.display(),
            pty.slave_path().display()
        );
        let actuations: Actuations = Arc::default();
        let log = actuations.clone();
        let mut t_ms = 0u32;
        let hook: Hook = FnHook(
            Box::new(move |_now| {
                t_ms = t_ms.wrapping_add(4);
                StreamSample {
                    t_ms,
                    theta_raw: THETA,
                    phi_raw: PHI,
                    tau_raw: TAU,
                }
            }),
            Box::new(move |t, duty, dir| log.lock().unwrap().push((t, duty, dir))),
        );
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let handle = std::thread::spawn(move || {
            let mut lp = BoardLoop::new(pty, BoardLoopConfig::default(), hook);
            lp.run(&stop2).expect("board loop");
            lp
        });
        Sim {
            stop,
            handle: Some(handle),
            actuations,
            link,
        }
    }

    fn finish(mut self) -> BoardLoop<Hook> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.take().unwrap().join().expect("loop thread")
    }
}

fn test_dir(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("rig-test-{}-{name}", std::process::id()))
}

/// Removes a test's directory when the test ends (declared first, so dropped last: after the
/// pty has removed its link).
struct Cleanup(PathBuf);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// A line as the PC saw it: bytes, and when its first and last bytes were read.
struct RxLine {
    bytes: Vec<u8>,
    t_first: u64,
    t_last: u64,
}

/// The PC side: the port opened like a serial device ([`client::Port`]).
struct Port(client::Port);

impl Port {
    fn open(path: &Path) -> Port {
        let p = client::Port::open(path, BAUD)
            .unwrap_or_else(|e| panic!("open {}: {e}", path.display()));
        Port(p)
    }

    /// Bytes read so far.
    fn raw_bytes(&self) -> u64 {
        self.0.bytes_read()
    }

    fn send(&self, bytes: &[u8]) -> u64 {
        let t = monotonic_ns();
        self.0.send(bytes).expect("write to the port");
        t
    }

    /// The next line, waiting at most `timeout_ms`.
    fn line(&mut self, timeout_ms: u64) -> Option<RxLine> {
        let line = self
            .0
            .next_line(timeout_ms * 1_000_000)
            .expect("read the port")?;
        let bytes = line.to_vec();
        let (t_first, t_last) = self.0.line_times();
        Some(RxLine {
            bytes,
            t_first,
            t_last,
        })
    }

    fn expect_line(&mut self, want: &[u8]) -> RxLine {
        let got = self
            .line(500)
            .unwrap_or_else(|| panic!("no line, wanted {:?}", String::from_utf8_lossy(want)));
        assert_eq!(
            String::from_utf8_lossy(&got.bytes),
            String::from_utf8_lossy(want)
        );
        got
    }

    /// Collects everything for `ms` and returns the lines.
    fn quiet_for(&mut self, ms: u64) -> Vec<Vec<u8>> {
        let deadline = monotonic_ns() + ms * 1_000_000;
        let mut lines = vec![];
        let wait = || deadline.saturating_sub(monotonic_ns());
        while let Some(line) = self.0.next_line(wait()).expect("read the port") {
            lines.push(line.to_vec());
        }
        lines
    }
}

fn lossy(lines: &[Vec<u8>]) -> Vec<String> {
    lines
        .iter()
        .map(|l| String::from_utf8_lossy(l).into_owned())
        .collect()
}

/// How long a test waits for a line it expects, ms: far beyond the 4 ms stream period, so a
/// host stall (this VM's reach 0.3 s) delays a test instead of failing it. Lost frames are
/// caught by board time (`FrameTracker`), not by this time-out.
const LINE_TIMEOUT_MS: u64 = 2_000;

#[test]
fn protocol_over_pty() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let _cleanup = Cleanup(test_dir("protocol"));
    let sim = Sim::start("protocol");
    let mut port = Port::open(&sim.link);
    let byte_ns = Pacer::new(BAUD, 1).byte_time_ns();

    // Power-up: nothing streamed before B,1.
    assert!(port.quiet_for(60).is_empty());
    assert_eq!(port.raw_bytes(), 0);

    // Link test; the round trip takes at least the wire time both ways.
    let t_sent = port.send(b"$A\r\n");
    let identify = port.expect_line(IDENTIFY_LINE);
    let round_trip = (identify.t_last - t_sent) as f64;
    let wire = (4 + IDENTIFY_LINE.len()) as f64 * byte_ns;
    println!(
        "$A round trip {:.0} us (wire time in + out {:.0} us)",
        round_trip / 1e3,
        wire / 1e3
    );
    assert!(round_trip >= wire - 1_000.0);

    // Commands are carried out and echoed as received.
    for cmd in [&b"$F,37\r\n"[..], b"$I,0\r\n", b"$F,0\r\n", b"$F,007\r\n"] {
        port.send(cmd);
        port.expect_line(cmd);
    }

    // Malformed, unknown and out-of-range lines: no echo, no effect. A following link test
    // proves they were all processed (the board answers in order); it comes after a line
    // left open (`$F,12$`), so it also shows that a `$` starts a line afresh.
    for &bad in rig_testkit::serial::BAD_COMMANDS {
        port.send(bad);
    }
    port.send(b"$F,12$");
    port.send(b"$A\r\n");
    port.expect_line(IDENTIFY_LINE);
    let changes: Vec<(u8, bool)> = sim
        .actuations
        .lock()
        .unwrap()
        .iter()
        .map(|&(_, d, dir)| (d, dir))
        .collect();
    assert_eq!(
        changes,
        vec![(37, true), (37, false), (0, false), (7, false)]
    );

    // Still nothing streamed.
    assert!(port.quiet_for(20).is_empty());

    // The PC side closes and reopens the port (rig-io restarting): the board is still there.
    drop(port);
    let mut port = Port::open(&sim.link);
    port.send(b"$A\r\n");
    port.expect_line(IDENTIFY_LINE);

    // Streaming on: the echo, then stream lines every 4 ms with the plant's values.
    port.send(b"$B,1\r\n");
    port.expect_line(b"$B,1\r\n");
    let mut tracker = FrameTracker::new(4);
    let mut frames = 0;
    while frames < 50 {
        let l = port.line(LINE_TIMEOUT_MS).expect("stream line");
        match parse_line(&l.bytes) {
            Ok(BoardLine::Stream {
                t_ms,
                theta_raw,
                phi_raw,
                tau_raw,
            }) => {
                assert_eq!((theta_raw, phi_raw, tau_raw), (THETA, PHI, TAU));
                if let Some(step) = tracker.on_frame(t_ms) {
                    assert_eq!(step.dt_ms, 4);
                }
                frames += 1;
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(tracker.missing(), 0);

    // A command while streaming: its echo comes between stream lines, whole.
    port.send(b"$F,50\r\n");
    let mut seen_echo = false;
    // The echo may queue behind several stream lines when the machine is loaded.
    for _ in 0..50 {
        let l = port.line(LINE_TIMEOUT_MS).expect("line");
        match parse_line(&l.bytes) {
            Ok(BoardLine::Echo(_)) => {
                assert_eq!(l.bytes, b"$F,50\r\n");
                seen_echo = true;
                break;
            }
            Ok(BoardLine::Stream { .. }) => {}
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(seen_echo);

    // Stop: `$X`, and nothing after it, whatever is sent.
    port.send(b"$X\r\n");
    loop {
        let l = port.line(LINE_TIMEOUT_MS).expect("$X echo");
        if l.bytes == b"$X\r\n" {
            break;
        }
        assert!(matches!(parse_line(&l.bytes), Ok(BoardLine::Stream { .. })));
    }
    for later in [
        &b"$A\r\n"[..],
        b"$B,1\r\n",
        b"$F,10\r\n",
        b"$I,1\r\n",
        b"$X\r\n",
    ] {
        port.send(later);
    }
    let after = port.quiet_for(80);
    assert!(after.is_empty(), "after X: {:?}", lossy(&after));

    let actuations = sim.actuations.clone();
    let lp = sim.finish();
    let board = lp.board();
    assert!(board.stopped());
    assert_eq!(
        (board.duty(), board.direction(), board.streaming()),
        (0, false, false)
    );
    let c = board.link_counters();
    println!("board link counters: {c:?}");
    println!("board counters: {:?}", board.counters());
    println!("loop stats: {:?}", lp.stats());
    // As `BAD_COMMANDS` says.
    assert_eq!(c.out_of_range, 3);
    assert_eq!(c.unknown, 2);
    assert_eq!(board.counters().ignored_stopped, 5);
    // A ×3, F,37, I,0, F,0, F,007, B,1, F,50, X.
    assert_eq!(board.counters().executed, 10);
    assert_eq!(lp.stats().tx_lost_bytes, 0);
    // X zeroed the duty: the hook heard it, and the board logged it.
    let last = board.changes().last().map(|c| (c.duty, c.direction));
    assert_eq!(last, Some((0, false)));
    let hook_last = actuations
        .lock()
        .unwrap()
        .last()
        .map(|&(_, d, dir)| (d, dir));
    assert_eq!(hook_last, Some((0, false)));
}

#[test]
fn stream_lines_take_their_wire_time() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let _cleanup = Cleanup(test_dir("pacing"));
    let sim = Sim::start("pacing");
    let mut port = Port::open(&sim.link);
    let pacer = Pacer::new(BAUD, 1);

    port.send(b"$B,1\r\n");
    port.expect_line(b"$B,1\r\n");
    // Skip the first few lines (the reader's thread settling), then measure.
    for _ in 0..5 {
        port.line(LINE_TIMEOUT_MS).expect("stream line");
    }
    // A stall of the whole VM (tens of ms, measured on these hosts) inside the window can
    // move the upper quartile by more than the bound, so one window is measured again, up to
    // three in all. A broken pacer is wrong in every window: unpaced bytes arrive at once
    // (-100 %), double pacing takes +100 %.
    let mut windows = Vec::new();
    for _ in 0..3 {
        let w = pacing_window(&mut port, &pacer);
        let ok = w.within_bounds();
        windows.push(w);
        if ok {
            break;
        }
    }
    port.send(b"$B,0\r\n");
    let last = windows.last().unwrap();
    assert!(
        last.within_bounds(),
        "every window out of bounds (p75 vs wire, median period): {:?}",
        windows
            .iter()
            .map(|w| (w.p75_ns, w.wire_ns, w.period_median_ns))
            .collect::<Vec<_>>()
    );
    let lp = sim.finish();
    println!("loop stats: {:?}", lp.stats());
    // With bursts of 8 the loop wakes ~4 times per line, not once per byte.
    let stats = lp.stats();
    assert!(stats.wakeups < stats.tx_bytes, "{stats:?}");
}

/// One window of 60 stream lines, as `stream_lines_take_their_wire_time` measures it.
struct PacingWindow {
    /// Upper quartile of first-to-last byte times, ns.
    p75_ns: f64,
    /// The wire time of (len - 1) bytes, ns.
    wire_ns: f64,
    /// Median time between lines' first bytes, ns.
    period_median_ns: f64,
}

impl PacingWindow {
    fn within_bounds(&self) -> bool {
        // 25 %: this shared VM's wake-up jitter alone puts p75 7-11 % over the wire time on
        // some runs (5 % failed 3 of 4 runs here with nothing else running).
        let wire_ok = ((self.p75_ns - self.wire_ns) / self.wire_ns).abs() < 0.25;
        // The board's period is its own clock's; the reader's view of it moves with its
        // wake-ups, and a median over 60 lines is robust to a few stalls: 3 or 5 ms would be
        // a broken pacer.
        let period_ok = (self.period_median_ns - 4e6).abs() < 0.5e6;
        wire_ok && period_ok
    }
}

fn pacing_window(port: &mut Port, pacer: &Pacer) -> PacingWindow {
    let mut spans = Vec::new();
    let mut periods = Vec::new();
    let mut last_first: Option<u64> = None;
    let mut len = 0;
    while spans.len() < 60 {
        let l = port.line(LINE_TIMEOUT_MS).expect("stream line");
        assert!(matches!(parse_line(&l.bytes), Ok(BoardLine::Stream { .. })));
        len = l.bytes.len();
        // First byte to last byte: (len - 1) byte times on the wire.
        let expect = pacer.wire_time_ns(len as u64 - 1) as f64;
        spans.push(((l.t_last - l.t_first) as f64, expect));
        if let Some(prev) = last_first {
            periods.push((l.t_first - prev) as f64);
        }
        last_first = Some(l.t_first);
    }
    let mut durations: Vec<f64> = spans.iter().map(|s| s.0).collect();
    durations.sort_by(|a, b| a.total_cmp(b));
    periods.sort_by(|a, b| a.total_cmp(b));
    // The reader stamps a line's first byte when its read returns: a late wake-up makes a
    // line look shorter than it was, never longer unless the writer stalled (rarer). So the
    // upper quartile, not the median, estimates the wire time robustly on a loaded machine.
    let p75 = durations[durations.len() * 3 / 4];
    let expect = spans[spans.len() / 2].1;
    let period_median = periods[periods.len() / 2];
    println!(
        "stream line of {len} bytes at {BAUD} baud: first->last byte p75 {:.1} us \
         (min {:.1}, max {:.1}, n={}), wire time (len-1 bytes) {:.1} us, full line {:.1} us; \
         error {:+.2} %; median period {:.3} ms",
        p75 / 1e3,
        durations[0] / 1e3,
        durations[durations.len() - 1] / 1e3,
        durations.len(),
        expect / 1e3,
        pacer.wire_time_ns(len as u64) as f64 / 1e3,
        (p75 - expect) / expect * 100.0,
        period_median / 1e6,
    );
    PacingWindow {
        p75_ns: p75,
        wire_ns: expect,
        period_median_ns: period_median,
    }
}
