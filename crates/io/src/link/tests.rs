//! Unit and property tests of [`Link`]: the per-frame logic without a port or a bus.

use super::*;
use crate::protocol::{format_stream_line, parse_command, LineFramer, STREAM_LINE_MAX_LEN};
use std::f64::consts::PI;

const MS: u64 = 1_000_000;

fn params() -> LinkParams {
    LinkParams::from_rig(&RigFile::default_gymnast()).unwrap()
}

fn line(t: u32, th: u16, ph: i32, ta: u16) -> Vec<u8> {
    let mut b = [0u8; STREAM_LINE_MAX_LEN];
    let n = format_stream_line(&mut b, t, th, ph, ta);
    b[..n].to_vec()
}

fn feed(link: &mut Link, bytes: &[u8], t: u64) -> Vec<Measurement> {
    let mut v = Vec::new();
    link.on_bytes(bytes, t, |m| v.push(*m));
    v
}

fn act(seq: u64, tau: f64) -> Actuation {
    Actuation {
        stamp: Stamp { seq, t_rx_ns: 0 },
        tau,
        armed: 1,
        ..Default::default()
    }
}

fn cmds(out: &Outgoing) -> Vec<Command> {
    out.commands().to_vec()
}

/// A link that was opened at t = 0 and whose start-up commands were written.
fn opened() -> Link {
    let mut l = Link::new(params());
    let mut out = Outgoing::new();
    l.on_open(0, &mut out);
    l.written(&out, 0, true);
    l
}

#[test]
fn open_sends_duty_zero_first_then_link_test_then_streaming() {
    let mut l = Link::new(params());
    let mut out = Outgoing::new();
    l.on_open(5, &mut out);
    assert_eq!(
        cmds(&out),
        [Command::Duty(0), Command::LinkTest, Command::Stream(true)]
    );
    assert_eq!(out.bytes(), b"$F,0\r\n$A\r\n$B,1\r\n");
}

#[test]
fn frames_become_si_measurements_numbered_from_one() {
    let mut l = opened();
    let s = params().sensors;
    let mut bytes = line(100, 2048, -448, 1000);
    bytes.extend(line(104, 1024, 896, 0));
    let ms = feed(&mut l, &bytes, 7 * MS);
    assert_eq!(ms.len(), 2);
    let m = ms[0];
    assert_eq!(
        m.stamp,
        Stamp {
            seq: 1,
            t_rx_ns: 7 * MS
        }
    );
    assert!((m.theta - PI / 2.0).abs() < 1e-12, "{}", m.theta);
    assert!((m.phi + PI).abs() < 1e-12);
    assert!((m.tau_measured - 1000.0 * s.current.nm_per_count).abs() < 1e-12);
    assert_eq!(
        (m.t_board_ms, m.theta_raw, m.phi_raw, m.tau_raw),
        (100, 2048, -448, 1000)
    );
    assert!((m.t_board_s - 0.1).abs() < 1e-12);
    assert_eq!(m.flags, measurement_flags::FIRST);
    assert_eq!(ms[1].stamp.seq, 2);
    assert_eq!(ms[1].flags, 0);
    assert!(ms[1].theta.abs() < 1e-12);
    assert!((ms[1].phi - 2.0 * PI).abs() < 1e-12);
}

#[test]
fn gaps_wraps_and_unwrapped_board_time() {
    let mut l = opened();
    feed(&mut l, &line(u32::MAX - 3, 1024, 0, 0), MS);
    let m = feed(&mut l, &line(0, 1024, 0, 0), 2 * MS)[0];
    assert_eq!(m.flags, measurement_flags::TIME_WRAP);
    assert!((m.t_board_s - (1u64 << 32) as f64 * 1e-3).abs() < 1e-6);
    let m = feed(&mut l, &line(12, 1024, 0, 0), 3 * MS)[0];
    assert_eq!(m.flags, measurement_flags::GAP);
    assert_eq!(m.missed_frames, 2);
    assert_eq!(l.counters().time_wraps, 1);
    // The board restarted: its time goes back, the estimator is told to start afresh.
    let m = feed(&mut l, &line(4, 1024, 0, 0), 4 * MS)[0];
    assert_eq!(m.flags & measurement_flags::FIRST, measurement_flags::FIRST);
    assert!((m.t_board_s - 0.004).abs() < 1e-12);
}

#[test]
fn theta_is_unwrapped_across_the_pot_wrap() {
    let mut l = opened();
    // Count 0 is θ = −π/2 for the gymnast; 4095 is just below it, seen from the other side.
    let a = feed(&mut l, &line(4, 1, 0, 0), MS)[0].theta;
    let b = feed(&mut l, &line(8, 4095, 0, 0), 2 * MS)[0].theta;
    let c = feed(&mut l, &line(12, 4090, 0, 0), 3 * MS)[0].theta;
    let step = 2.0 * PI / 4096.0;
    assert!((b - (a - 2.0 * step)).abs() < 1e-9, "{a} {b}");
    assert!((c - (b - 5.0 * step)).abs() < 1e-9);
    // Across the ±π branch cut (upright, count 3072) too.
    let mut l = opened();
    let a = feed(&mut l, &line(4, 3071, 0, 0), MS)[0].theta;
    let b = feed(&mut l, &line(8, 3073, 0, 0), 2 * MS)[0].theta;
    assert!((b - a - 2.0 * step).abs() < 1e-9, "{a} {b}");
}

#[test]
fn actuation_becomes_direction_on_change_and_duty_every_frame() {
    let mut l = opened();
    let mut out = Outgoing::new();
    let m = feed(&mut l, &line(4, 1024, 0, 0), MS)[0];
    let r = l.on_actuation(&act(m.stamp.seq, 2.0), MS + 100_000, &mut out);
    assert_eq!(
        r,
        Answer::Commanded {
            seq: 1,
            t_rx_ns: MS
        }
    );
    // 2 / 7.646 = 26.2 % → 26; direction unknown after opening → sent.
    assert_eq!(cmds(&out), [Command::Direction(true), Command::Duty(26)]);
    l.written(&out, MS, true);
    out.clear();
    let m = feed(&mut l, &line(8, 1024, 0, 0), 5 * MS)[0];
    l.on_actuation(&act(m.stamp.seq, 2.0), 5 * MS, &mut out);
    assert_eq!(cmds(&out), [Command::Duty(26)], "same direction: $F only");
    l.written(&out, 5 * MS, true);
    out.clear();
    let m = feed(&mut l, &line(12, 1024, 0, 0), 9 * MS)[0];
    l.on_actuation(&act(m.stamp.seq, -1.0), 9 * MS, &mut out);
    assert_eq!(cmds(&out), [Command::Direction(false), Command::Duty(13)]);
    l.written(&out, 9 * MS, true);
    out.clear();
    // Beyond the limit: limited to 3.823 N·m = 50 %.
    let m = feed(&mut l, &line(16, 1024, 0, 0), 13 * MS)[0];
    l.on_actuation(&act(m.stamp.seq, -100.0), 13 * MS, &mut out);
    assert_eq!(cmds(&out), [Command::Duty(50)]);
    assert_eq!(l.counters().limited, 1);
    l.written(&out, 13 * MS, true);
    out.clear();
    // Disarmed: duty 0 whatever the torque, and no direction change for it.
    let m = feed(&mut l, &line(20, 1024, 0, 0), 17 * MS)[0];
    let a = Actuation {
        armed: 0,
        ..act(m.stamp.seq, 3.0)
    };
    l.on_actuation(&a, 17 * MS, &mut out);
    assert_eq!(cmds(&out), [Command::Duty(0)]);
    out.clear();
    // NaN torque: duty 0.
    let m = feed(&mut l, &line(24, 1024, 0, 0), 21 * MS)[0];
    l.on_actuation(&act(m.stamp.seq, f64::NAN), 21 * MS, &mut out);
    assert_eq!(cmds(&out), [Command::Duty(0)]);
}

#[test]
fn the_current_sense_sign_follows_the_commanded_direction() {
    let mut l = opened();
    let mut out = Outgoing::new();
    let m = feed(&mut l, &line(4, 1024, 0, 100), MS)[0];
    assert!(m.tau_measured > 0.0);
    l.on_actuation(&act(1, -1.0), MS, &mut out);
    l.written(&out, MS, true);
    let m = feed(&mut l, &line(8, 1024, 0, 100), 5 * MS)[0];
    assert!(m.tau_measured < 0.0);
}

#[test]
fn only_the_pending_frames_actuation_counts_and_only_before_its_deadline() {
    let mut l = opened();
    let mut out = Outgoing::new();
    feed(&mut l, &line(4, 1024, 0, 0), MS);
    feed(&mut l, &line(8, 1024, 0, 0), 5 * MS);
    assert_eq!(
        l.on_actuation(&act(1, 1.0), 5 * MS, &mut out),
        Answer::Ignored
    );
    assert_eq!(
        l.on_actuation(&act(3, 1.0), 5 * MS, &mut out),
        Answer::Ignored
    );
    assert!(out.is_empty());
    // Frame 1 was superseded unanswered: a miss.
    assert_eq!(l.counters().deadline_misses, 1);
    let late = 5 * MS + params().deadline_ns + 1;
    assert_eq!(
        l.on_actuation(&act(2, 1.0), late, &mut out),
        Answer::Ignored
    );
    assert_eq!(l.counters().stale_actuations, 3);
    // The watchdog answers it.
    let ev = l.poll_timers(late, &mut out);
    assert_eq!(ev.deadline_missed, Some(2));
    assert_eq!(cmds(&out), [Command::Duty(0)]);
    // Misses split by cause; the answers to frames 1 and 2 came, but late.
    let c = l.counters();
    assert_eq!(
        (c.deadline_misses, c.superseded, c.answer_timeouts),
        (2, 1, 1)
    );
    assert_eq!(c.late_actuations, 2);
    // Once more for frame 2 after the watchdog: still late, counted again.
    l.on_actuation(&act(2, 1.0), late + MS, &mut out);
    assert_eq!(l.counters().late_actuations, 3);
}

#[test]
fn watchdog_sends_duty_zero_at_the_deadline() {
    let mut l = opened();
    let mut out = Outgoing::new();
    let d = params().deadline_ns;
    feed(&mut l, &line(4, 1024, 0, 0), MS);
    l.on_actuation(&act(1, 2.0), MS, &mut out);
    l.written(&out, MS, true);
    out.clear();
    feed(&mut l, &line(8, 1024, 0, 0), 5 * MS);
    assert_eq!(l.next_deadline_ns(), Some(5 * MS + d));
    let ev = l.poll_timers(5 * MS + d - 1, &mut out);
    assert_eq!(ev, TimerEvents::default());
    assert!(out.is_empty());
    let ev = l.poll_timers(5 * MS + d, &mut out);
    assert_eq!(ev.deadline_missed, Some(2));
    assert!(ev.cut);
    assert_eq!(cmds(&out), [Command::Duty(0)]);
    l.written(&out, 5 * MS + d, true);
    assert_eq!(l.last_duty(), Some(0));
    assert_eq!(l.counters().watchdog_zero, 1);
    assert_eq!(l.counters().watchdog_cuts, 1);
    // Nothing more owed until the next frame.
    out.clear();
    l.poll_timers(5 * MS + d + 1, &mut out);
    assert!(out.is_empty());
}

#[test]
fn silent_board_gets_duty_zero_and_streaming_again() {
    let mut l = opened();
    let mut out = Outgoing::new();
    let p = params();
    feed(&mut l, &line(4, 1024, 0, 0), MS);
    l.on_actuation(&act(1, 2.0), MS, &mut out);
    // The write failed partway: the duty the board holds is unknown.
    l.written(&out, MS, false);
    out.clear();
    assert_eq!(l.last_duty(), None);
    // The frame was answered, so no deadline watchdog for it.
    l.poll_timers(MS + p.deadline_ns, &mut out);
    assert!(out.is_empty());
    assert!(l.link_up());
    let t = MS + p.silent_ns;
    assert!(l.next_deadline_ns().unwrap() <= t);
    let ev = l.poll_timers(t, &mut out);
    assert!(ev.went_silent && ev.cut);
    // Duty 0, and streaming asked for at once (a reset board streams nothing until told).
    assert_eq!(cmds(&out), [Command::Duty(0), Command::Stream(true)]);
    l.written(&out, t, true);
    assert!(!l.link_up());
    out.clear();
    // Then again every second.
    assert_eq!(l.next_deadline_ns(), Some(t + STREAM_RETRY_NS));
    l.poll_timers(t + STREAM_RETRY_NS, &mut out);
    assert_eq!(cmds(&out), [Command::Stream(true)]);
    l.written(&out, t + STREAM_RETRY_NS, true);
    out.clear();
    assert_eq!(l.next_deadline_ns(), Some(t + 2 * STREAM_RETRY_NS));
    // Frames again: link up, and the first is flagged.
    let m = feed(&mut l, &line(3000, 1024, 0, 0), t + 2 * STREAM_RETRY_NS)[0];
    assert!(l.link_up());
    assert_ne!(m.flags & measurement_flags::FIRST, 0);
}

#[test]
fn estop_sends_x_once_then_nothing() {
    let mut l = opened();
    let mut out = Outgoing::new();
    feed(&mut l, &line(4, 1024, 0, 0), MS);
    let a = Actuation {
        estop: 1,
        ..act(1, 2.0)
    };
    assert_eq!(l.on_actuation(&a, MS, &mut out), Answer::EStop);
    assert_eq!(cmds(&out), [Command::Stop]);
    l.written(&out, MS, true);
    assert!(l.estop_sent());
    out.clear();
    feed(&mut l, &line(8, 1024, 0, 0), 5 * MS);
    assert_eq!(
        l.on_actuation(&act(2, 2.0), 5 * MS, &mut out),
        Answer::Ignored
    );
    l.poll_timers(10 * STREAM_RETRY_NS, &mut out);
    l.on_shutdown(&mut out);
    assert!(out.is_empty(), "{:?}", cmds(&out));
    // A reopened port gets `$X` again (the board may have been power-cycled), and only that.
    l.on_close();
    l.on_open(20 * STREAM_RETRY_NS, &mut out);
    assert_eq!(cmds(&out), [Command::Stop]);
}

#[test]
fn a_board_reset_is_flagged_and_the_direction_is_sent_again() {
    let mut l = opened();
    let mut out = Outgoing::new();
    let mut answer = |l: &mut Link, t_board: u32, t: u64| {
        let m = feed(l, &line(t_board, 1024, 0, 0), t)[0];
        out.clear();
        l.on_actuation(&act(m.stamp.seq, 2.0), t, &mut out);
        l.written(&out, t, true);
        (m, cmds(&out))
    };
    let (_, c) = answer(&mut l, 5000, MS);
    assert_eq!(c, [Command::Direction(true), Command::Duty(26)]);
    let (m, c) = answer(&mut l, 5004, 5 * MS);
    assert_eq!((m.flags, c), (0, vec![Command::Duty(26)]));
    // Power-cycled: its clock restarts, and it holds its power-up direction.
    let (m, c) = answer(&mut l, 3, 9 * MS);
    assert_eq!(
        m.flags & measurement_flags::BOARD_RESET,
        measurement_flags::BOARD_RESET
    );
    assert_eq!(c, [Command::Direction(true), Command::Duty(26)]);
    assert_eq!(l.counters().board_resets, 1);
    let (m, c) = answer(&mut l, 7, 13 * MS);
    assert_eq!((m.flags, c), (0, vec![Command::Duty(26)]));
}

#[test]
fn silence_forgets_the_direction() {
    let mut l = opened();
    let mut out = Outgoing::new();
    let p = params();
    let m = feed(&mut l, &line(4, 1024, 0, 0), MS)[0];
    l.on_actuation(&act(m.stamp.seq, -1.0), MS, &mut out);
    assert_eq!(cmds(&out), [Command::Direction(false), Command::Duty(13)]);
    l.written(&out, MS, true);
    out.clear();
    let t = MS + p.silent_ns;
    assert!(l.poll_timers(t, &mut out).went_silent);
    l.written(&out, t, true);
    assert_eq!(l.last_direction(), None);
    out.clear();
    // Back, with a clock that did not go back (no reset seen): the direction goes out anyway.
    let m = feed(&mut l, &line(100, 1024, 0, 0), t + MS)[0];
    l.on_actuation(&act(m.stamp.seq, -1.0), t + MS, &mut out);
    assert_eq!(cmds(&out), [Command::Direction(false), Command::Duty(13)]);
}

#[test]
fn an_estop_from_outside_latches_goes_out_at_open_and_clears() {
    use rig_bus::msg::io_estop;
    let mut l = Link::new(params());
    let mut out = Outgoing::new();
    // Latched before the port is open (the instance's record at start): nothing to send yet.
    assert!(!l.latch_estop(&mut out));
    assert!(out.is_empty());
    assert_eq!(l.estop_code(), io_estop::PENDING);
    l.on_open(0, &mut out);
    assert_eq!(cmds(&out), [Command::Stop], "only X at open");
    l.written(&out, 0, true);
    assert_eq!(l.estop_code(), io_estop::SENT);
    out.clear();
    feed(&mut l, b"$X\r\n", MS);
    assert_eq!(l.estop_code(), io_estop::CONFIRMED);
    // Frames (a power-cycled board told to stream by someone) get no answer but silence.
    let m = feed(&mut l, &line(4, 1024, 0, 0), 2 * MS)[0];
    assert_eq!(
        l.on_actuation(&act(m.stamp.seq, 2.0), 2 * MS, &mut out),
        Answer::Ignored
    );
    l.poll_timers(2 * MS + params().deadline_ns, &mut out);
    assert!(out.is_empty(), "{:?}", cmds(&out));
    // Latched while open: X at once.
    let mut l2 = opened();
    assert!(l2.latch_estop(&mut out));
    assert_eq!(cmds(&out), [Command::Stop]);
    out.clear();
    // Cleared: what an open sends, then actuations count again.
    assert!(l.clear_estop(3 * MS, &mut out));
    assert_eq!(
        cmds(&out),
        [Command::Duty(0), Command::LinkTest, Command::Stream(true)]
    );
    assert_eq!(l.estop_code(), io_estop::NONE);
    l.written(&out, 3 * MS, true);
    out.clear();
    let m = feed(&mut l, &line(8, 1024, 0, 0), 4 * MS)[0];
    l.on_actuation(&act(m.stamp.seq, 2.0), 4 * MS, &mut out);
    assert_eq!(cmds(&out), [Command::Direction(true), Command::Duty(26)]);
}

#[test]
fn the_launchers_zero_duty_bytes_are_the_protocols() {
    let mut b = [0u8; crate::protocol::COMMAND_MAX_LEN];
    let n = Command::Duty(0).encode(&mut b);
    assert_eq!(&b[..n], rig_port::ZERO_DUTY);
}

#[test]
fn shutdown_sends_duty_zero_then_streaming_off() {
    let mut l = opened();
    let mut out = Outgoing::new();
    l.on_shutdown(&mut out);
    assert_eq!(out.bytes(), b"$F,0\r\n$B,0\r\n");
}

#[test]
fn echoes_are_counted_and_checked() {
    let mut l = opened();
    // Start-up sent F,0 A B,1: echoes for F,0 and B,1, the identify line for A.
    feed(
        &mut l,
        b"$F,0\r\n$A,Feedback Control Of Robotic Gymnast\r\n$B,1\r\n",
        MS,
    );
    assert_eq!(l.counters().echoes, 2);
    assert_eq!(l.counters().identified, 1);
    assert_eq!(l.counters().echo_mismatches, 0);
    feed(&mut l, b"$F,37\r\n", MS);
    assert_eq!(l.counters().echo_mismatches, 1);
    let mut out = Outgoing::new();
    out.push(Command::Duty(5));
    out.push(Command::Duty(6));
    l.written(&out, 2 * MS, true);
    // The echo of F,5 never came; F,6's did.
    feed(&mut l, b"$F,6\r\n", 3 * MS);
    assert_eq!(l.counters().echo_missing, 1);
    out.clear();
    out.push(Command::Duty(7));
    l.written(&out, 3 * MS, true);
    l.poll_timers(3 * MS + params().echo_timeout_ns + 1, &mut out);
    assert_eq!(l.counters().echo_missing, 2);
}

#[test]
fn garbage_is_counted_not_fatal() {
    let mut l = opened();
    let ms = feed(
        &mut l,
        b"\xff\x00junk$1,99999,0,0\r\n$$$\r\n$4,1024,0,0\r\n",
        MS,
    );
    assert_eq!(ms.len(), 1);
    let lc = l.link_counters();
    assert!(lc.garbage_bytes >= 6);
    assert!(lc.malformed >= 2);
}

// ---------------------------------------------------------------------------------------------
// Property test: arbitrary bytes, actuations and timing
// ---------------------------------------------------------------------------------------------

mod prop {
    use super::*;
    use proptest::prelude::*;

    #[derive(Debug, Clone)]
    enum Ev {
        /// Raw bytes from the port.
        Bytes(Vec<u8>),
        /// A well-formed stream line.
        Frame(u32, u16, i32, u16),
        /// An actuation for (newest seq − back).
        Act {
            back: u8,
            tau: f64,
            armed: bool,
            estop: bool,
        },
        /// Time passes (µs).
        Wait(u32),
        /// The last write failed.
        WriteFails,
        /// Port lost and reopened.
        Reopen,
    }

    fn ev() -> impl Strategy<Value = Ev> {
        prop_oneof![
            proptest::collection::vec(any::<u8>(), 0..64).prop_map(Ev::Bytes),
            (any::<u32>(), 0u16..=4095, any::<i32>(), 0u16..=4095)
                .prop_map(|(a, b, c, d)| Ev::Frame(a, b, c, d)),
            (
                0u8..3,
                prop_oneof![
                    -20.0f64..20.0,
                    Just(f64::NAN),
                    Just(f64::INFINITY),
                    Just(-f64::INFINITY),
                    Just(f64::MAX),
                ],
                any::<bool>(),
                proptest::bool::weighted(0.02),
            )
                .prop_map(|(back, tau, armed, estop)| Ev::Act {
                    back,
                    tau,
                    armed,
                    estop,
                }),
            (0u32..30_000).prop_map(Ev::Wait),
            Just(Ev::WriteFails),
            Just(Ev::Reopen),
        ]
    }

    /// What the board would receive: every written byte, parsed back.
    struct Wire {
        framer: LineFramer,
        got: Vec<Command>,
    }

    impl Wire {
        fn take(&mut self, bytes: &[u8]) {
            for &b in bytes {
                if let Some(line) = self.framer.push_byte(b) {
                    self.got
                        .push(parse_command(line).expect("every command is well-formed"));
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1500))]

        #[test]
        fn link_never_misbehaves(events in proptest::collection::vec(ev(), 1..120)) {
            let p = params();
            let max_duty = p.max_duty();
            let mut l = Link::new(p);
            let mut out = Outgoing::new();
            let mut wire = Wire { framer: LineFramer::new(), got: Vec::new() };
            let mut now = 1_000 * MS;
            let mut fail_next = false;
            let mut last_seq = 0u64;
            let mut pending_since: Option<u64> = None;
            let write = |l: &mut Link, out: &mut Outgoing, now: u64, fail: &mut bool,
                             wire: &mut Wire| {
                let ok = !*fail;
                if ok {
                    wire.take(out.bytes());
                }
                l.written(out, now, ok);
                out.clear();
                *fail = false;
            };
            l.on_open(now, &mut out);
            prop_assert_eq!(out.commands().first(), Some(&Command::Duty(0)));
            write(&mut l, &mut out, now, &mut fail_next, &mut wire);
            for e in events {
                let estop_before = l.estop_sent();
                let sent_before = wire.got.len();
                match e {
                    Ev::Bytes(b) => {
                        l.on_bytes(&b, now, |m| {
                            last_seq = m.stamp.seq;
                        });
                    }
                    Ev::Frame(t, a, b, c) => {
                        let mut seen = Vec::new();
                        l.on_bytes(&line(t, a, b, c), now, |m| seen.push(*m));
                        prop_assert_eq!(seen.len(), 1);
                        let m = seen[0];
                        prop_assert_eq!(m.stamp.seq, last_seq + 1, "seq +1 per frame");
                        prop_assert!(m.theta.is_finite() && m.phi.is_finite());
                        prop_assert!(m.tau_measured.is_finite() && m.t_board_s.is_finite());
                        last_seq = m.stamp.seq;
                        pending_since = Some(now);
                    }
                    Ev::Act { back, tau, armed, estop } => {
                        let a = Actuation {
                            stamp: Stamp { seq: last_seq.saturating_sub(u64::from(back)), t_rx_ns: 0 },
                            tau,
                            armed: u8::from(armed),
                            estop: u8::from(estop),
                            ..Default::default()
                        };
                        if let Answer::Commanded { .. } = l.on_actuation(&a, now, &mut out) {
                            pending_since = None;
                            let n = out.commands().len();
                            prop_assert!(n == 1 || n == 2);
                            prop_assert!(matches!(out.commands()[n - 1], Command::Duty(_)));
                        }
                        write(&mut l, &mut out, now, &mut fail_next, &mut wire);
                    }
                    Ev::Wait(us) => {
                        now += u64::from(us) * 1000;
                        l.poll_timers(now, &mut out);
                        let failed = fail_next;
                        write(&mut l, &mut out, now, &mut fail_next, &mut wire);
                        if let Some(t) = pending_since {
                            if now >= t + p.deadline_ns && !l.estopped() && !failed {
                                // The deadline passed unanswered: duty 0 is what the board got last.
                                let last_duty = wire.got.iter().rev().find_map(|c| match c {
                                    Command::Duty(d) => Some(*d),
                                    Command::Stop => Some(0),
                                    _ => None,
                                });
                                prop_assert_eq!(last_duty, Some(0));
                                pending_since = None;
                            }
                        }
                    }
                    Ev::WriteFails => fail_next = true,
                    Ev::Reopen => {
                        l.on_close();
                        now += 50 * MS;
                        l.on_open(now, &mut out);
                        if !l.estopped() {
                            prop_assert_eq!(out.commands().first(), Some(&Command::Duty(0)));
                        }
                        write(&mut l, &mut out, now, &mut fail_next, &mut wire);
                        pending_since = None;
                    }
                }
                if estop_before {
                    // Nothing but X again (at a reopen) once X went out.
                    prop_assert!(wire.got[sent_before..].iter().all(|c| *c == Command::Stop),
                        "after X: {:?}", &wire.got[sent_before..]);
                }
                // The board is never told more than the torque limit allows.
                for c in &wire.got[sent_before..] {
                    if let Command::Duty(d) = c {
                        prop_assert!(*d <= max_duty, "duty {} > {}", d, max_duty);
                    }
                }
                // Once the timers ran and their commands were written, the next wake-up is in
                // the future: the loop cannot spin.
                l.poll_timers(now, &mut out);
                let failed = fail_next;
                write(&mut l, &mut out, now, &mut fail_next, &mut wire);
                if let (Some(t), false) = (l.next_deadline_ns(), failed) {
                    prop_assert!(t > now, "timers would spin: next {} <= now {}", t, now);
                }
            }
        }
    }
}

#[test]
fn a_pile_of_frames_in_one_read_is_flagged_as_a_stall() {
    let mut l = opened();
    let limit = params().stall_frames;
    let mut bytes = Vec::new();
    for i in 0..=limit {
        bytes.extend(line(4 * (i + 1), 1024, 0, 0));
    }
    let ms = feed(&mut l, &bytes, MS);
    assert_eq!(ms.len() as u32, limit + 1);
    assert!(ms[..limit as usize]
        .iter()
        .all(|m| m.flags & measurement_flags::STALLED == 0));
    assert_ne!(ms[limit as usize].flags & measurement_flags::STALLED, 0);
    // The same frames one read at a time: no stall.
    let mut l = opened();
    for i in 0..=limit {
        let m = feed(
            &mut l,
            &line(4 * (i + 1), 1024, 0, 0),
            u64::from(i) * 4 * MS,
        )[0];
        assert_eq!(m.flags & measurement_flags::STALLED, 0);
    }
}

#[test]
fn a_board_that_reset_soon_after_power_up_is_seen_by_its_clock_against_the_wall() {
    let mut l = opened();
    let mut out = Outgoing::new();
    let p = params();
    feed(&mut l, &line(548, 1024, 0, 0), 100 * MS);
    // Silent (reset: streaming off) and told to stream again at once.
    let t = 100 * MS + p.silent_ns;
    let ev = l.poll_timers(t, &mut out);
    assert!(ev.went_silent);
    assert!(
        out.commands().contains(&Command::Stream(true)),
        "streaming asked for at the first silence: {:?}",
        cmds(&out)
    );
    l.written(&out, t, true);
    // 600 ms later the fresh board's clock reads 596: ahead of 548, yet it went back.
    let m = feed(&mut l, &line(596, 1024, 0, 0), 700 * MS)[0];
    assert_ne!(
        m.flags & measurement_flags::BOARD_RESET,
        0,
        "{:#x}",
        m.flags
    );
    // A late reader (no silence declared) with queued frames is no reset.
    let mut l = opened();
    feed(&mut l, &line(548, 1024, 0, 0), 100 * MS);
    let m = feed(&mut l, &line(552, 1024, 0, 0), 700 * MS)[0];
    assert_eq!(m.flags & measurement_flags::BOARD_RESET, 0);
    // Nor is the very next frame after a declared silence: the same board, delivered late
    // (the board or the tty's worker held off by the host).
    let mut l = opened();
    feed(&mut l, &line(548, 1024, 0, 0), 100 * MS);
    let t = 100 * MS + p.silent_ns;
    assert!(l.poll_timers(t, &mut out).went_silent);
    let m = feed(&mut l, &line(548 + p.period_ms, 1024, 0, 0), t + 5 * MS)[0];
    assert_eq!(
        m.flags & measurement_flags::BOARD_RESET,
        0,
        "{:#x}",
        m.flags
    );
}

/// A torque limit that is not a whole duty step (3.80 N·m, between 49 % = 3.747 and 50 % =
/// 3.823 N·m) is never exceeded at the board: at the limit and beyond it the duty is 49 %, not
/// the nearest 50 %.
#[test]
fn a_limit_between_duty_steps_rounds_toward_zero() {
    let mut p = params();
    p.torque_limit_nm = 3.80;
    assert_eq!(p.max_duty(), 49);
    let mut l = Link::new(p);
    let mut out = Outgoing::new();
    l.on_open(0, &mut out);
    out.clear();
    for (i, tau) in [3.80, 3.79, 10.0, -3.80, -50.0].into_iter().enumerate() {
        let t = 4 * (i as u32 + 1);
        let m = feed(&mut l, &line(t, 1024, 0, 0), u64::from(t) * MS)[0];
        l.on_actuation(&act(m.stamp.seq, tau), u64::from(t) * MS, &mut out);
        let duty = cmds(&out)
            .into_iter()
            .find_map(|c| match c {
                Command::Duty(d) => Some(d),
                _ => None,
            })
            .expect("a duty");
        assert_eq!(duty, 49, "{tau} N·m under a 3.80 N·m limit");
        l.written(&out, u64::from(t) * MS, true);
        out.clear();
    }
}

/// A standby's takeover continues the link the other `rig-io` ran: fed the same next frames,
/// the taking-over link publishes exactly what the old one would have (frame numbers, θ in
/// the same revolution after turns over the pot's wrap, board time past a u32 wrap, no
/// `FIRST`), queues nothing at the takeover (no duty 0: that would be the gap), and sends the
/// direction again before its first non-zero duty.
#[test]
fn a_takeover_continues_the_old_links_frames_angles_and_board_time() {
    let mut old = opened();
    // Two and a bit turns backwards through the pot's wrap, across a board-time wrap.
    let mut t = u32::MAX - 40;
    let mut counts = 2000i32;
    let mut last = None;
    for k in 0..40u64 {
        last = Some(
            feed(
                &mut old,
                &line(t, counts.rem_euclid(4096) as u16, 7, 0),
                k * MS,
            )[0],
        );
        t = t.wrapping_add(4);
        counts -= 230;
    }
    let last = last.unwrap();
    assert!(last.theta < -3.0 * PI, "{}", last.theta);
    let mut new = Link::new(params());
    let mut out = Outgoing::new();
    new.on_takeover(41 * MS, &last, &mut out);
    assert!(out.is_empty(), "queued at takeover: {:?}", cmds(&out));
    assert!(new.link_up());
    // The frame the old rig-io never read, and one more.
    for k in 0..2u64 {
        let bytes = line(t, counts.rem_euclid(4096) as u16, 9, 0);
        let (a, b) = (
            feed(&mut old, &bytes, (42 + k) * MS),
            feed(&mut new, &bytes, (42 + k) * MS),
        );
        assert_eq!(a, b);
        assert_eq!(b[0].flags & measurement_flags::FIRST, 0);
        t = t.wrapping_add(4);
        counts -= 230;
    }
    let m = feed(&mut new, &line(t, 100, 0, 0), 50 * MS)[0];
    assert_eq!(m.stamp.seq, last.stamp.seq + 3);
    let r = new.on_actuation(&act(m.stamp.seq, 2.0), 50 * MS, &mut out);
    assert!(matches!(r, Answer::Commanded { .. }));
    assert_eq!(cmds(&out), [Command::Direction(true), Command::Duty(26)]);
}

/// A takeover while the e-stop is latched sends `$X` again and nothing else.
#[test]
fn a_takeover_while_estopped_sends_x() {
    let mut old = opened();
    let last = feed(&mut old, &line(4, 1024, 0, 0), MS)[0];
    let mut new = Link::new(params());
    let mut out = Outgoing::new();
    new.latch_estop(&mut out);
    new.on_takeover(2 * MS, &last, &mut out);
    assert_eq!(cmds(&out), [Command::Stop]);
}
