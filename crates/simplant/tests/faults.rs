//! The real `rig-simplant` (real time) acting out board faults requested on `rig/sim/control`
//! ([`rig_simplant::control::request`]), seen as the PC sees them: over the real pty (opened
//! through the link, like a serial port) and on `rig/truth`.
//!
//! * power cycle: the stream stops, duty 0, board clock and encoder count restart from 0 while
//!   the plant goes on, an `X` latch is released;
//! * unplug: the port vanishes (link gone, the PC's descriptor hangs up) while the board keeps
//!   its duty and the truth says `linked = 0`, then a new port appears at the same link; a
//!   repeated request id is not acted on twice;
//! * the wake-up: a request on the bus ends the board loop's wait at once, plugged or not;
//! * reset: the plant goes back to its initial state while the board goes on;
//! * lock-step refuses requests (a line on stderr) and keeps serving the port.
//!
//! Each run gets its own instance (`t<pid>flt<tag><n>`) and a temporary directory for the link.
//! Time limits are generous (a loaded two-core VM); lower bounds are exact where the fault can
//! only make things later.

use std::sync::Mutex;
use std::time::Duration;

use rig_bus::msg::{sim_action, SimControl, Truth};
use rig_bus::{Bus, Instance, Sub};
use rig_model::RigFile;
use rig_protocol::{parse_line, BoardLine, IDENTIFY_LINE};
use rig_simplant::board::StreamSample;
use rig_simplant::board_loop::{BoardLoop, BoardLoopConfig, FnHook};
use rig_simplant::client::Port;
use rig_simplant::control::request;
use rig_simplant::pty::{monotonic_ns, Pty};
use rig_simplant::sensors::encoder_edges;
use rig_testkit::instance_name;

const BAUD: u32 = 115_200;

/// One simulator at a time: the two tests share two cores with the rest of the machine.
static SERIAL: Mutex<()> = Mutex::new(());

mod common;
use common::Simplant as Sim;

impl Sim {
    /// In real time, stderr shown.
    fn start(tag: &str, args: &[&str]) -> Sim {
        let mut all = vec!["--realtime"];
        all.extend_from_slice(args);
        Sim::spawn(&format!("flt{tag}"), &all, false)
    }

    fn bus(&self) -> Bus {
        let instance = Instance::new(&self.instance).unwrap();
        Bus::open(&instance, "rig-test-faults").expect("bus")
    }
}

/// Every truth received, in order.
struct Truths {
    sub: Sub<Truth>,
    all: Vec<Truth>,
}

impl Truths {
    fn new(bus: &Bus) -> Truths {
        Truths {
            sub: bus.subscriber::<Truth>(256).expect("truth subscriber"),
            all: Vec::new(),
        }
    }

    /// Takes what has arrived.
    fn pump(&mut self) {
        self.sub.clear_events();
        let all = &mut self.all;
        self.sub.drain(|t| all.push(*t));
    }

    /// Waits (on the listener) for a truth at index `from` or later that satisfies `pred`.
    fn wait_for(
        &mut self,
        from: usize,
        timeout_ms: u64,
        what: &str,
        pred: impl Fn(&Truth) -> bool,
    ) -> (usize, Truth) {
        let deadline = monotonic_ns() + timeout_ms * 1_000_000;
        let mut checked = from;
        loop {
            self.pump();
            if let Some(i) = (checked..self.all.len()).find(|&i| pred(&self.all[i])) {
                return (i, self.all[i]);
            }
            checked = checked.max(self.all.len());
            let now = monotonic_ns();
            assert!(
                now < deadline,
                "no truth with {what} within {timeout_ms} ms; last: {:?}",
                self.all.last()
            );
            rig_bus::poll::wait_readable(&[self.sub.fd()], Duration::from_nanos(deadline - now));
        }
    }
}

/// What the PC read, as the tests need it.
#[derive(Debug, Clone, PartialEq)]
enum Line {
    Stream { t_ms: u32, phi_raw: i32 },
    Other(Vec<u8>),
}

/// The next line within `timeout_ms` (`None` on time-out); panics if the port is gone.
fn next(port: &mut Port, truths: &mut Truths, timeout_ms: u64) -> Option<Line> {
    let line = port
        .next_line(timeout_ms * 1_000_000)
        .expect("read the port")?;
    let l = match parse_line(line) {
        Ok(BoardLine::Stream { t_ms, phi_raw, .. }) => Line::Stream { t_ms, phi_raw },
        _ => Line::Other(line.to_vec()),
    };
    truths.pump();
    Some(l)
}

/// Reads until `want` arrives (stream lines before it are returned); panics after 2 s.
fn until_line(port: &mut Port, truths: &mut Truths, want: &[u8]) -> Vec<Line> {
    let deadline = monotonic_ns() + 2_000_000_000;
    let mut before = Vec::new();
    loop {
        let left = deadline.saturating_sub(monotonic_ns()) / 1_000_000;
        match next(port, truths, left.max(1)) {
            Some(Line::Other(l)) if l == want => return before,
            Some(l) => before.push(l),
            None => panic!(
                "no {:?} within 2 s (got {before:?})",
                String::from_utf8_lossy(want)
            ),
        }
    }
}

fn stream_lines(lines: &[Line]) -> Vec<(u32, i32)> {
    lines
        .iter()
        .filter_map(|l| match *l {
            Line::Stream { t_ms, phi_raw } => Some((t_ms, phi_raw)),
            Line::Other(_) => None,
        })
        .collect()
}

/// `rig sim reset`: the swinging plant is put back at its initial state (angles and rates)
/// at once, the board's clock and stream going on as before.
#[test]
fn reset_puts_the_plant_back_at_its_initial_state_and_the_board_goes_on() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (theta0, phi0) = (0.6, 0.3);
    let sim = Sim::start("reset", &["--no-noise", "--initial", "0.6,0.3"]);
    let bus = sim.bus();
    let mut truths = Truths::new(&bus);
    // Released from 0.6 rad, the frictionless pendulum swings: wait until it is well away.
    let (_, away) = truths.wait_for(0, 5000, "the pendulum swinging", |t| {
        (t.theta - theta0).abs() > 0.3 && t.theta_dot.abs() > 1.0
    });
    let mark = truths.all.len();
    request(&bus, sim_action::RESET, 0).expect("reset request");
    // Physics moves θ by about 0.01 rad a frame here; a reset jumps it back at once. (Near
    // the initial state at rest alone would not do: the frictionless swing comes back there.)
    let jumped = |all: &[Truth]| {
        all.windows(2).position(|w| {
            let (a, b) = (&w[0], &w[1]);
            (b.theta - a.theta).abs() > 0.1
                && (b.theta - theta0).abs() < 0.01
                && (b.phi - phi0).abs() < 0.01
                && b.theta_dot.abs() < 0.1
        })
    };
    let deadline = monotonic_ns() + 2_000_000_000;
    let i = loop {
        truths.pump();
        if let Some(k) = jumped(&truths.all[mark.saturating_sub(1)..]) {
            break mark.saturating_sub(1) + k + 1;
        }
        assert!(
            monotonic_ns() < deadline,
            "no jump back to the initial state within 2 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    let back = truths.all[i];
    println!("before the reset {away:?}\nafter it {back:?}");
    // Time went on: the plant's and the board's clocks did not restart.
    assert!(back.t_sim_s > away.t_sim_s && back.t_board_ms > away.t_board_ms);
    assert_eq!(back.linked, 1);
    // And it swings again from there, as released by hand.
    let (_, later) = truths.wait_for(i, 5000, "the swing again", |t| t.theta_dot.abs() > 1.0);
    assert!(later.t_sim_s > back.t_sim_s);
}

#[test]
fn power_cycle_restarts_the_board_not_the_plant() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // The hip starts away from 0, so an encoder count that did not restart is plain to see.
    let sim = Sim::start("pc", &["--no-noise", "--initial", "0.19,0.8"]);
    let bus = sim.bus();
    let mut truths = Truths::new(&bus);
    let enc = RigFile::default_gymnast().sensors.active_encoder;
    let mut port = Port::open(&sim.link, BAUD).expect("open port");

    // Streaming, direction 1, duty 30: seen on the wire and in the truth.
    port.send(b"$B,1\r\n$I,1\r\n$F,30\r\n").unwrap();
    until_line(&mut port, &mut truths, b"$F,30\r\n");
    let (_, t) = truths.wait_for(0, 2000, "duty 30", |t| t.duty == 30);
    assert_eq!((t.direction, t.stopped, t.linked), (1, 0, 1));
    // Let the board's clock run well past anything "near 0".
    let mut before = Vec::new();
    while before.len() < 250 {
        match next(&mut port, &mut truths, 1000).expect("stream line within 1 s") {
            Line::Stream { t_ms, phi_raw } => before.push((t_ms, phi_raw)),
            other => panic!("unexpected {other:?}"),
        }
    }
    let (last_t_ms, last_phi_raw) = *before.last().unwrap();
    assert!(
        last_t_ms >= 1000,
        "board time {last_t_ms} ms after 1 s of stream"
    );
    // Before the power cycle the count is the absolute one (edges since the process started
    // at phi = 0.8 rad, zero offset).
    assert!(last_phi_raw.abs() > 50, "phi_raw {last_phi_raw}");

    // Power cycle.
    let mark = truths.all.len();
    let t_req = monotonic_ns();
    request(&bus, sim_action::POWER_CYCLE, 0).expect("request");
    let (i_cycle, after) =
        truths.wait_for(mark, 1000, "duty 0 after the power cycle", |t| t.duty == 0);
    let last_pre = truths.all[..i_cycle]
        .iter()
        .rev()
        .find(|t| t.duty == 30)
        .copied()
        .expect("a truth with duty 30 before the power cycle");
    assert_eq!((after.direction, after.stopped, after.linked), (1, 0, 1));
    // The board's clock restarted; the plant's did not.
    assert!(
        after.t_board_ms < 100,
        "board time after power-up {after:?}"
    );
    assert!(after.t_sim_s > last_pre.t_sim_s && after.t_sim_s < last_pre.t_sim_s + 1.0);

    // The stream stops: what still arrives was sent before the power cycle (old stamps), and
    // then the line stays quiet.
    let drain_deadline = monotonic_ns() + 3_000_000_000;
    let mut late = Vec::new();
    while let Some(l) = next(&mut port, &mut truths, 400) {
        late.push(l);
        assert!(monotonic_ns() < drain_deadline, "still streaming: {late:?}");
    }
    for (t_ms, _) in stream_lines(&late) {
        assert!(
            t_ms >= last_t_ms,
            "a new stream line {t_ms} ms without $B,1"
        );
    }
    // Duty 0 holds: the board powered up idle.
    let (_, t) = truths.wait_for(truths.all.len(), 1000, "a truth", |_| true);
    assert_eq!((t.duty, t.stopped), (0, 0));

    // `$B,1` again: the stream's clock counts from the power-up, the count from 0 there.
    port.send(b"$B,1\r\n").unwrap();
    let skipped = until_line(&mut port, &mut truths, b"$B,1\r\n");
    assert!(stream_lines(&skipped).is_empty(), "{skipped:?}");
    let (t_ms, phi_raw) = match next(&mut port, &mut truths, 1000).expect("stream after $B,1") {
        Line::Stream { t_ms, phi_raw } => (t_ms, phi_raw),
        other => panic!("unexpected {other:?}"),
    };
    let since_request_ms = (monotonic_ns() - t_req) / 1_000_000;
    println!(
        "power cycle: board time {last_t_ms} ms before, first stream stamp {t_ms} ms after \
         $B,1 ({since_request_ms} ms after the request); phi_raw {last_phi_raw} before, \
         {phi_raw} after"
    );
    assert!(
        u64::from(t_ms) <= since_request_ms + 8,
        "board time {t_ms} ms > {since_request_ms} ms since the power cycle request"
    );
    // The count is the edges moved since the power-up: the truth of this very frame (same
    // board stamp, after the power cycle) against the truth around the power cycle.
    let (_, frame) = truths.wait_for(i_cycle, 1000, "the frame's truth", |t| t.t_board_ms == t_ms);
    let at_cycle = [
        encoder_edges(&enc, last_pre.phi),
        encoder_edges(&enc, after.phi),
    ];
    let offset = encoder_edges(&enc, frame.phi) - phi_raw;
    println!("encoder: edges at the power cycle {at_cycle:?}, offset in the count {offset}");
    assert!(
        offset >= at_cycle[0].min(at_cycle[1]) - 2 && offset <= at_cycle[0].max(at_cycle[1]) + 2,
        "phi_raw {phi_raw} does not count from the power-up (offset {offset}, edges at the \
         power cycle {at_cycle:?})"
    );

    // An `X` latched before a power cycle does not survive it.
    port.send(b"$X\r\n").unwrap();
    until_line(&mut port, &mut truths, b"$X\r\n");
    truths.wait_for(truths.all.len(), 1000, "stopped", |t| t.stopped == 1);
    port.send(b"$A\r\n").unwrap();
    assert_eq!(
        next(&mut port, &mut truths, 200),
        None,
        "answered while X latched"
    );
    let mark = truths.all.len();
    request(&bus, sim_action::POWER_CYCLE, 0).expect("request");
    truths.wait_for(mark, 1000, "X released", |t| t.stopped == 0);
    port.send(b"$A\r\n$F,10\r\n").unwrap();
    until_line(&mut port, &mut truths, IDENTIFY_LINE);
    until_line(&mut port, &mut truths, b"$F,10\r\n");
    let (_, t) = truths.wait_for(truths.all.len(), 1000, "duty 10", |t| t.duty == 10);
    assert_eq!((t.stopped, t.linked), (0, 1));
}

#[test]
fn unplug_removes_the_port_and_brings_it_back() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let sim = Sim::start("unplug", &["--no-noise"]);
    let bus = sim.bus();
    let mut truths = Truths::new(&bus);
    let mut port = Port::open(&sim.link, BAUD).expect("open port");
    let target_before = std::fs::read_link(&sim.link).unwrap();

    port.send(b"$I,0\r\n$F,25\r\n$B,1\r\n").unwrap();
    until_line(&mut port, &mut truths, b"$B,1\r\n");
    truths.wait_for(0, 2000, "duty 25", |t| t.duty == 25 && t.direction == 0);

    // Unplug for 300 ms.
    let mark = truths.all.len();
    let t_req = monotonic_ns();
    let id = request(&bus, sim_action::UNPLUG, 300).expect("request");
    // The PC side's descriptor hangs up (after whatever was already on its way).
    let mut lines_after = 0;
    let hung_up = loop {
        match port.next_line(20_000_000) {
            Ok(Some(_)) => lines_after += 1,
            Ok(None) => {}
            Err(e) => break e,
        }
        truths.pump();
        assert!(
            monotonic_ns() - t_req < 2_000_000_000,
            "port still open 2 s after the unplug request"
        );
    };
    let gone_ms = (monotonic_ns() - t_req) as f64 / 1e6;
    println!(
        "unplug: the PC side read {hung_up:?} {gone_ms:.1} ms after the request \
         ({lines_after} lines before)"
    );
    drop(port);
    // The link goes before the pty closes, so it is gone by now (unless this thread stalled
    // past the unplug's end).
    let link_gone = std::fs::symlink_metadata(&sim.link).is_err();
    let checked_ms = (monotonic_ns() - t_req) / 1_000_000;
    let (i_gone, t) = truths.wait_for(mark, 1000, "linked = 0", |t| t.linked == 0);
    assert_eq!((t.duty, t.direction, t.stopped), (25, 0, 0));

    // The link comes back at the same path, no earlier than 300 ms after the request.
    let back_ms = loop {
        let ms = (monotonic_ns() - t_req) / 1_000_000;
        if std::fs::symlink_metadata(&sim.link).is_ok() {
            break ms;
        }
        assert!(ms < 3000, "link not back {ms} ms after the request");
        truths.pump();
        std::thread::sleep(Duration::from_millis(2));
    };
    println!("unplug: link back {back_ms} ms after the request");
    assert!(
        link_gone || checked_ms >= 300,
        "the link was still there {checked_ms} ms into the unplug"
    );
    assert!(
        back_ms >= 300,
        "link back after {back_ms} ms, unplugged for 300"
    );
    assert!(back_ms < 3000);

    // Meanwhile the board kept running with its duty, and the truth kept coming, unlinked.
    let (i_back, _) = truths.wait_for(i_gone, 1000, "linked = 1 again", |t| t.linked == 1);
    let unplugged = &truths.all[i_gone..i_back];
    assert!(
        unplugged.len() >= 20,
        "{} truths while unplugged",
        unplugged.len()
    );
    assert!(unplugged.iter().all(|t| t.duty == 25 && t.direction == 0));
    let first = unplugged.first().unwrap();
    let last = unplugged.last().unwrap();
    assert!(
        last.t_sim_s - first.t_sim_s > 0.2,
        "simulated time stood still"
    );

    // A fresh open of the link works: the board answers, and is still streaming.
    let mut port = Port::open(&sim.link, BAUD).expect("reopen the port");
    port.send(b"$A\r\n").unwrap();
    let streamed = until_line(&mut port, &mut truths, IDENTIFY_LINE);
    let t_ms = match next(&mut port, &mut truths, 1000).expect("stream line") {
        Line::Stream { t_ms, .. } => t_ms,
        other => panic!("unexpected {other:?}"),
    };
    println!(
        "unplug: after replug {} stream lines before the identify answer, then t = {t_ms} ms",
        stream_lines(&streamed).len()
    );
    let (_, t) = truths.wait_for(i_back, 1000, "linked", |t| t.linked == 1);
    assert_eq!(t.duty, 25);
    // The board was not restarted: its clock went on through the unplug.
    assert!(t_ms >= 300, "board clock {t_ms} ms");

    // The same request id again is not acted on a second time.
    let again = SimControl {
        t_ns: monotonic_ns(),
        id,
        duration_ms: 300,
        action: sim_action::UNPLUG,
        _pad: [0; 3],
    };
    // Kept while watching: a sample whose publisher is gone may never be received.
    let publisher = bus.publisher::<SimControl>().expect("publisher");
    publisher.send(&again).unwrap();
    let target = std::fs::read_link(&sim.link).unwrap();
    let t0 = monotonic_ns();
    while monotonic_ns() - t0 < 500_000_000 {
        match next(&mut port, &mut truths, 50) {
            Some(Line::Stream { .. }) | None => {}
            Some(other) => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(std::fs::read_link(&sim.link).unwrap(), target);
    assert!(truths.all[i_back..].iter().all(|t| t.linked == 1));
    drop(publisher);
    println!(
        "unplug: link {} -> {} before, -> {} after",
        sim.link.display(),
        target_before.display(),
        target.display()
    );
}

type Hook =
    FnHook<Box<dyn FnMut(u64) -> StreamSample + Send>, Box<dyn FnMut(u64, u8, bool) + Send>>;

#[test]
fn a_request_ends_the_board_loops_wait_at_once() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let name = instance_name("fltwake");
    let dir = rig_testkit::fresh_dir("rig-simplant-fltwake");
    let link = dir.join("board");
    let bus = Bus::open(&Instance::new(&name).unwrap(), "rig-test-wake").expect("bus");
    let sub = bus.subscriber::<SimControl>(4).expect("subscriber");
    let publisher = bus.publisher::<SimControl>().expect("publisher");
    let hook: Hook = FnHook(
        Box::new(|_| StreamSample::default()),
        Box::new(|_, _, _| {}),
    );
    let mut lp = BoardLoop::new(
        Pty::open(BAUD, Some(&link)).unwrap(),
        BoardLoopConfig::default(),
        hook,
    );
    lp.set_wake_fd(Some(sub.fd()));

    // A slice of 10 s, and a request 100 ms into it: the loop returns then, not at 10 s.
    // Once plugged in, once unplugged (the pty gone, the listener alone in the ppoll).
    for plugged in [true, false] {
        if !plugged {
            lp.unplug(monotonic_ns()).unwrap();
            assert!(!link.exists(), "link left while unplugged");
        }
        let t0 = monotonic_ns();
        let handle = std::thread::spawn(move || {
            lp.run_until(t0 + 10_000_000_000, || false).unwrap();
            (lp, monotonic_ns())
        });
        std::thread::sleep(Duration::from_millis(100));
        let sent = monotonic_ns();
        publisher
            .send(&SimControl {
                t_ns: sent,
                id: u64::from(plugged) + 1,
                duration_ms: 0,
                action: sim_action::POWER_CYCLE,
                _pad: [0; 3],
            })
            .unwrap();
        let (back, returned) = handle.join().unwrap();
        lp = back;
        let woke_ms = (returned.saturating_sub(sent)) as f64 / 1e6;
        println!("wake: plugged {plugged}: the loop returned {woke_ms:.3} ms after the request");
        assert!(returned >= sent, "returned before the request");
        assert!(
            returned - t0 < 5_000_000_000,
            "the request did not end the wait"
        );
        sub.clear_events();
        let mut got = 0;
        sub.drain(|_| got += 1);
        assert_eq!(got, 1);
    }
    drop(lp);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(rig_bus::instance::runtime_root().join(&name));
}

#[test]
fn lockstep_refuses_faults() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let sim = Sim::spawn("fltlock", &["--lockstep"], true);
    let bus = sim.bus();
    let target = std::fs::read_link(&sim.link).unwrap();
    let id = request(&bus, sim_action::UNPLUG, 300).expect("request");
    let line = loop {
        let line = sim
            .child
            .next_stderr_line(Duration::from_secs(3))
            .expect("a line on stderr within 3 s");
        if line.contains(&id.to_string()) {
            break line;
        }
    };
    assert!(line.contains("refused"), "{line:?}");
    // The port stayed, and the board answers on it.
    assert_eq!(std::fs::read_link(&sim.link).unwrap(), target);
    let mut port = Port::open(&sim.link, BAUD).expect("open port");
    port.send(b"$A\r\n").unwrap();
    let got = port
        .next_line(2_000_000_000)
        .expect("port")
        .map(<[u8]>::to_vec);
    assert_eq!(got.as_deref(), Some(IDENTIFY_LINE));
}
