//! Every transition and every refusal reason of the state machine, on a hand-driven clock.

use super::*;
use rig_bus::msg::{operator, ProcessKind};

#[path = "../../tests/common/feed.rs"]
mod feed;
use feed::MS;

fn gymnast() -> Supervisor {
    Supervisor::new(Limits::from_rig(&RigFile::default_gymnast()))
}

fn iwip() -> Supervisor {
    Supervisor::new(Limits::from_rig(&RigFile::default_iwip()))
}

struct Rig {
    sup: Supervisor,
    seq: u64,
    now: u64,
    theta: f64,
    events: Vec<SafetyEvent>,
    actuations: Vec<Actuation>,
}

impl Rig {
    fn new(sup: Supervisor, theta: f64) -> Self {
        Self {
            sup,
            seq: 0,
            now: 1_000 * MS,
            theta,
            events: vec![],
            actuations: vec![],
        }
    }
    fn collect(&mut self) {
        if let Some(a) = self.sup.take_actuation() {
            self.actuations.push(a);
        }
        let mut evs = vec![];
        self.sup.drain_events(|e| evs.push(*e));
        self.events.extend(evs);
    }
    fn beat(&mut self, kind: ProcessKind, pid: u32) {
        feed::beat(&mut self.sup, kind, pid, self.now);
    }
    fn beats(&mut self) {
        for k in [
            ProcessKind::Io,
            ProcessKind::Estimator,
            ProcessKind::Controller,
        ] {
            self.beat(k, 100 + k as u32);
        }
    }
    /// The next frame's measurement only (4 ms later); its stamp.
    fn measurement(&mut self) -> Stamp {
        self.measurement_flagged(0, 0)
    }
    /// The next frame's measurement only (4 ms later), the board's clock at `t_board_ms`,
    /// with `flags` (`measurement_flags`); its stamp.
    fn measurement_flagged(&mut self, t_board_ms: u32, flags: u32) -> Stamp {
        self.now += 4 * MS;
        self.seq += 1;
        feed::measurement(
            &mut self.sup,
            self.seq,
            self.now,
            self.theta,
            t_board_ms,
            flags,
        )
    }
    /// One full frame: measurement, state, command (if `tau` is Some), tick. 4 ms per frame.
    fn frame(&mut self, tau: Option<f64>) {
        let stamp = self.measurement();
        feed::rest_of_frame(&mut self.sup, stamp, self.theta, true, tau.map(|t| (t, 0)));
        self.collect();
    }
    /// The detail of the newest event.
    fn last_detail(&self) -> &str {
        self.events.last().map_or("", |e| e.detail.as_str())
    }
    fn request(&mut self, code: u8, id: u64) -> SafetyEvent {
        feed::request(&mut self.sup, code, id, self.now);
        self.collect();
        *self
            .events
            .iter()
            .rev()
            .find(|e| e.request_id == id)
            .expect("every request is answered")
    }
    /// `sup` with every process beating and one frame in, armed by the operator.
    fn armed(sup: Supervisor) -> Rig {
        let mut r = Rig::new(sup, 0.0);
        r.beats();
        r.frame(Some(0.0));
        let a = r.request(operator::ARM, 1);
        assert_eq!(a.refused, 0, "arm refused: {}", a.detail.as_str());
        assert_eq!(r.sup.state(), arm_state::ARMED);
        r
    }
    /// The gymnast, armed.
    fn armed_rig() -> Rig {
        Rig::armed(gymnast())
    }
    /// Request `code` (`id`), which must be refused for `why`: the answer.
    #[track_caller]
    fn refused(&mut self, code: u8, id: u64, why: u8) -> SafetyEvent {
        let a = self.request(code, id);
        assert_eq!((a.refused, a.reason), (1, why), "{}", a.detail.as_str());
        a
    }
    /// Disarmed for `why`, the newest event saying `detail`.
    #[track_caller]
    fn assert_disarmed(&self, why: u8, detail: &str) {
        assert_eq!(
            self.sup.state(),
            arm_state::DISARMED,
            "not disarmed (for {why}: {detail})"
        );
        assert_eq!(self.sup.last_reason(), why, "{}", self.last_detail());
        assert_eq!(self.last_detail(), detail);
    }
}

#[test]
fn starts_disarmed_and_sends_zero() {
    let mut r = Rig::new(gymnast(), 0.0);
    r.beats();
    r.frame(Some(2.0));
    assert_eq!(r.sup.state(), arm_state::DISARMED);
    let a = r.actuations.last().unwrap();
    assert_eq!((a.tau, a.armed), (0.0, 0));
}

#[test]
fn arms_on_request_and_passes_limited_torque() {
    let mut r = Rig::armed_rig();
    r.frame(Some(1.5));
    assert_eq!(r.actuations.last().unwrap().tau, 1.5);
    r.frame(Some(10.0));
    let a = *r.actuations.last().unwrap();
    assert!((a.tau - 3.823).abs() < 1e-12);
    assert_eq!(a.reason, reason::TORQUE_LIMITED);
    r.frame(Some(-10.0));
    assert!((r.actuations.last().unwrap().tau + 3.823).abs() < 1e-12);
    assert_eq!(r.sup.counters().limited, 2);
}

#[test]
fn refuses_without_processes() {
    let mut r = Rig::new(gymnast(), 0.0);
    r.frame(Some(0.0));
    let a = r.request(operator::ARM, 7);
    assert_eq!(a.refused, 1);
    assert_eq!(a.reason, reason::PROCESS_MISSING, "{}", a.detail.as_str());
    assert_eq!(r.sup.state(), arm_state::DISARMED);
}

#[test]
fn refuses_without_fresh_data() {
    let mut r = Rig::new(gymnast(), 0.0);
    r.beats();
    r.refused(operator::ARM, 3, reason::STALE_MEASUREMENT);
    r.frame(Some(0.0));
    r.now += 50 * MS;
    r.beats();
    r.refused(operator::ARM, 4, reason::STALE_MEASUREMENT);
}

#[test]
fn refuses_outside_envelope() {
    let mut r = Rig::new(gymnast(), 1.5);
    r.beats();
    r.frame(Some(0.0));
    r.refused(operator::ARM, 5, reason::OUTSIDE_ENVELOPE);
}

#[test]
fn refuses_unsettled_estimator() {
    let mut r = Rig::new(gymnast(), 0.0);
    r.beats();
    r.now += 4 * MS;
    let stamp = Stamp {
        seq: 1,
        t_rx_ns: r.now,
    };
    r.sup.on_measurement(
        &Measurement {
            stamp,
            ..Default::default()
        },
        r.now,
    );
    r.sup.on_state(
        &State {
            stamp,
            valid: 0,
            ..Default::default()
        },
        r.now,
    );
    r.refused(operator::ARM, 9, reason::STALE_STATE);
}

#[test]
fn repeated_request_is_answered_once_acted_once() {
    let mut r = Rig::armed_rig();
    let arms = r.sup.counters().arms;
    let again = r.request(operator::ARM, 1);
    assert_eq!(again.refused, 0);
    assert_eq!(r.sup.counters().arms, arms);
    let other = r.request(operator::ARM, 2);
    assert_eq!(other.reason, reason::ALREADY);
}

#[test]
fn disarms_on_operator_request() {
    let mut r = Rig::armed_rig();
    let a = r.request(operator::DISARM, 2);
    assert_eq!(
        (a.from, a.to, a.reason),
        (
            arm_state::ARMED,
            arm_state::DISARMED,
            reason::OPERATOR_DISARM
        )
    );
    r.frame(Some(2.0));
    assert_eq!(r.actuations.last().unwrap().tau, 0.0);
}

#[test]
fn disarms_on_missing_commands_and_blames_controller() {
    let mut r = Rig::armed_rig();
    for _ in 0..4 {
        r.frame(None);
        assert_eq!(r.actuations.last().unwrap().reason, reason::NO_COMMAND);
        assert_eq!(r.actuations.last().unwrap().tau, 0.0);
    }
    assert_eq!(r.sup.state(), arm_state::ARMED);
    r.frame(None);
    r.assert_disarmed(
        reason::CONTROLLER_LOST,
        "5 consecutive frames without a command (no controller output)",
    );
}

#[test]
fn blames_estimator_when_states_stop() {
    let mut r = Rig::armed_rig();
    for _ in 0..6 {
        r.measurement();
        r.sup.tick(r.now + 3 * MS);
        r.collect();
    }
    assert_eq!(r.sup.state(), arm_state::DISARMED);
    assert!(matches!(
        r.sup.last_reason(),
        reason::ESTIMATOR_LOST | reason::STALE_STATE
    ));
}

#[test]
fn disarms_on_stale_measurement() {
    let mut r = Rig::armed_rig();
    r.now += 13 * MS;
    r.beats();
    r.sup.tick(r.now);
    r.collect();
    r.assert_disarmed(reason::STALE_MEASUREMENT, "newest measurement 13.0 ms old");
}

#[test]
fn disarms_on_lost_heartbeat() {
    let mut r = Rig::armed_rig();
    for _ in 0..30 {
        r.beat(ProcessKind::Io, 101);
        r.beat(ProcessKind::Estimator, 102);
        r.frame(Some(0.1));
    }
    r.assert_disarmed(reason::CONTROLLER_LOST, "controller heartbeat 103 ms old");
}

#[test]
fn disarms_when_required_process_restarts() {
    let mut r = Rig::armed_rig();
    r.beat(ProcessKind::Estimator, 999);
    r.collect();
    r.assert_disarmed(
        reason::PROCESS_MISSING,
        "estimator restarted (pid 102 -> 999)",
    );
}

#[test]
fn disarms_on_non_finite_values() {
    for which in 0..3 {
        let mut r = Rig::armed_rig();
        match which {
            0 => {
                r.theta = f64::NAN;
                r.frame(Some(0.0));
            }
            1 => {
                r.frame(Some(f64::INFINITY));
                assert_eq!(r.actuations.last().unwrap().tau, 0.0);
            }
            _ => {
                let s = State {
                    theta_dot: f64::NAN,
                    valid: 1,
                    ..Default::default()
                };
                r.sup.on_state(&s, r.now);
                r.collect();
            }
        }
        assert_eq!(r.sup.state(), arm_state::DISARMED, "case {which}");
        assert_eq!(r.sup.last_reason(), reason::NON_FINITE, "case {which}");
        let what = ["measurement", "commanded torque", "state estimate"][which];
        assert_eq!(r.last_detail(), format!("{what} not finite"));
    }
}

/// A controller that computes NaN is broken whatever frame its command is for: one that
/// comes after its frame expired, or stamped for another frame, disarms as well.
#[test]
fn a_late_or_misstamped_non_finite_command_disarms_too() {
    for late in [true, false] {
        let mut r = Rig::armed_rig();
        let stamp = r.measurement();
        let seq = if late {
            // Its frame expires first (the next frame arrives).
            r.measurement();
            stamp.seq
        } else {
            stamp.seq + 3
        };
        let c = Command {
            stamp: Stamp { seq, ..stamp },
            tau_request: f64::NAN,
            ..Default::default()
        };
        r.sup.on_command(&c, r.now + 200_000);
        r.collect();
        assert_eq!(r.sup.state(), arm_state::DISARMED, "late {late}");
        assert_eq!(r.sup.last_reason(), reason::NON_FINITE, "late {late}");
    }
}

#[test]
fn iwip_disarms_at_mechanical_stop_margin() {
    let mut r = Rig::armed(iwip());
    r.theta = 0.17;
    r.frame(Some(0.0));
    assert_eq!(r.sup.state(), arm_state::ARMED);
    r.theta = -0.1856;
    r.frame(Some(0.0));
    r.assert_disarmed(reason::MECHANICAL_STOP, "|theta| = 0.186 rad >= 0.180 rad");
}

#[test]
fn estop_latches() {
    let mut r = Rig::armed_rig();
    let a = r.request(operator::ESTOP, 2);
    assert_eq!(a.to, arm_state::ESTOPPED);
    assert_eq!(
        a.detail.as_str(),
        "",
        "the answer is the transition: no detail"
    );
    r.frame(Some(1.0));
    let act = *r.actuations.last().unwrap();
    assert_eq!((act.tau, act.estop, act.armed), (0.0, 1, 0));
    let a = r.refused(operator::ARM, 3, reason::ESTOP);
    assert_eq!(
        a.detail.as_str(),
        "e-stop is latched: power-cycle the board"
    );
    r.request(operator::DISARM, 4);
    assert_eq!(r.sup.state(), arm_state::ESTOPPED);
}

#[test]
fn no_auto_rearm_by_default() {
    let mut r = Rig::armed_rig();
    for _ in 0..6 {
        r.frame(None);
    }
    assert_eq!(r.sup.state(), arm_state::DISARMED);
    for _ in 0..10 {
        r.beats();
        r.frame(Some(0.0));
    }
    assert_eq!(r.sup.state(), arm_state::DISARMED);
}

#[test]
fn auto_rearm_when_allowed() {
    let mut r = armed_auto_rearm(RigFile::default_gymnast());
    for _ in 0..6 {
        r.frame(None);
    }
    assert_eq!(r.sup.state(), arm_state::DISARMED);
    r.beats();
    r.frame(Some(0.0));
    assert_eq!(r.sup.state(), arm_state::ARMED);
    assert_eq!(r.sup.last_reason(), reason::AUTO_REARM);
    assert_eq!(r.last_detail(), "conditions restored");
    // ...but never after an operator disarm.
    r.request(operator::DISARM, 2);
    r.frame(Some(0.0));
    assert_eq!(r.sup.state(), arm_state::DISARMED);
}

#[test]
fn late_command_for_expired_frame_is_ignored() {
    let mut r = Rig::armed_rig();
    let stamp = r.measurement();
    r.sup.tick(r.now + 3 * MS);
    r.collect();
    assert_eq!(r.actuations.last().unwrap().reason, reason::NO_COMMAND);
    let n = r.actuations.len();
    let c = Command {
        stamp,
        tau_request: 2.0,
        ..Default::default()
    };
    r.sup.on_command(&c, r.now + 3 * MS + 1);
    r.collect();
    assert_eq!(
        r.actuations.len(),
        n,
        "no second actuation for the same frame"
    );
}

/// The text of every refusal's detail, to the letter (operators read them; the disarm texts
/// are checked by the tests above).
#[test]
fn refusal_texts() {
    let mut texts: Vec<String> = vec![];
    let mut note = |e: &SafetyEvent| texts.push(format!("{}|{}", e.reason, e.detail.as_str()));
    let mut r = Rig::new(gymnast(), 0.0);
    note(&r.request(operator::ARM, 1));
    r.measurement();
    note(&r.request(operator::ARM, 2));
    r.now += 20 * MS;
    note(&r.request(operator::ARM, 3));
    r.frame(Some(0.0));
    for _ in 0..4 {
        r.measurement();
    }
    note(&r.request(operator::ARM, 4));
    r.frame(Some(0.0));
    note(&r.request(operator::ARM, 5));
    r.beat(ProcessKind::Io, 101);
    r.beat(ProcessKind::Estimator, 102);
    note(&r.request(operator::ARM, 6));
    r.beats();
    r.now += 110 * MS;
    r.beat(ProcessKind::Io, 101);
    r.beat(ProcessKind::Estimator, 102);
    r.frame(Some(0.0));
    note(&r.request(operator::ARM, 7));
    r.beats();
    r.frame(None);
    r.frame(None);
    note(&r.request(operator::ARM, 8));
    r.frame(Some(0.0));
    r.theta = 1.234_567;
    r.frame(Some(0.0));
    note(&r.request(operator::ARM, 9));
    r.theta = 0.0;
    r.frame(Some(0.0));
    let s = State {
        stamp: Stamp {
            seq: r.seq,
            t_rx_ns: r.now,
        },
        theta_dot: f64::NAN,
        valid: 1,
        ..Default::default()
    };
    r.sup.on_state(&s, r.now);
    note(&r.request(operator::ARM, 10));
    r.sup.on_state(&State { valid: 0, ..s }, r.now);
    note(&r.request(operator::ARM, 11));
    note(&r.request(77, 12));
    let want = [
        "4|no measurement yet",
        "5|no state yet",
        "4|newest measurement 20.0 ms old",
        "5|newest state 16.0 ms old",
        "12|no heartbeat from io",
        "6|no heartbeat from controller",
        "6|controller heartbeat 114 ms old",
        "6|no command for the last 2 frame(s)",
        "11|theta 1.235 rad, rates 0.00/0.00 rad/s",
        "8|state estimate not finite",
        "5|estimator not settled yet",
        "0|unknown request code 77",
    ];
    assert_eq!(texts, want);
}

/// A detail written through the stack buffer ends up in the event exactly as the whole text
/// would, long or short, cut inside a multi-byte character or not.
#[test]
fn long_detail_is_cut_like_the_whole_text() {
    let long: &'static str = Box::leak(("é".repeat(40) + "x" + &"→".repeat(40)).into_boxed_str());
    for start in 0..8 {
        for detail in [
            Detail::Fixed(&long[..0]),
            Detail::Fixed(&long[2 * start..]),
            Detail::ConsecutiveMisses {
                frames: 7,
                who: &long[2 * start..],
            },
        ] {
            let whole = detail.to_string();
            let ev: Text<96> = Text::new(detail_text(detail).as_str());
            assert_eq!(ev.as_str(), Text::<96>::new(&whole).as_str(), "{whole}");
        }
    }
}

/// A supervisor on `rig` with auto re-arm allowed, armed by the operator.
fn armed_auto_rearm(rig: RigFile) -> Rig {
    let mut limits = Limits::from_rig(&rig);
    limits.auto_rearm = true;
    Rig::armed(Supervisor::new(limits))
}

/// Frames with everything in order, long enough for auto re-arm to have happened if allowed.
fn calm_frames(r: &mut Rig, n: usize) {
    for _ in 0..n {
        r.beats();
        r.frame(Some(0.0));
    }
}

#[test]
fn disarms_when_too_many_frames_of_the_window_miss() {
    // Two frames of every three without a command: never 5 in a row, but 21 of the last 50
    // after 31 frames.
    let mut r = Rig::armed_rig();
    let mut frames = 0;
    while r.sup.state() == arm_state::ARMED && frames < 60 {
        r.beats();
        r.frame(if frames % 3 == 2 { Some(0.1) } else { None });
        frames += 1;
    }
    r.assert_disarmed(
        reason::DEADLINE_MISSES,
        "21 of the last 50 frames without a fresh command",
    );
    assert_eq!(frames, 31);
}

#[test]
fn misses_up_to_the_window_limit_are_tolerated() {
    // Two frames in five miss: 20 of every 50, the limit itself.
    let mut r = Rig::armed_rig();
    for i in 0..200 {
        r.beats();
        r.frame(if i % 5 < 2 { None } else { Some(0.1) });
    }
    assert_eq!(r.sup.state(), arm_state::ARMED);
}

#[test]
fn a_jump_in_measurements_is_a_stall() {
    let mut r = Rig::armed_rig();
    r.frame(Some(0.1));
    // Six frames never seen (more than max_consecutive_deadline_misses = 5), then one.
    r.seq += 6;
    r.beats();
    r.frame(Some(0.1));
    r.assert_disarmed(reason::STALL, "supervisor stood still: woke 6 frames later");
    // Five is within the limit.
    let mut r = Rig::armed_rig();
    r.seq += 5;
    r.beats();
    r.frame(Some(0.1));
    assert_eq!(r.sup.state(), arm_state::ARMED);
}

/// Armed, with the freshness limits out of the way (only the loop gap is judged, if
/// `judge_gap`; not, as in lock-step).
fn armed_without_freshness(judge_gap: bool) -> Rig {
    let mut limits = Limits::from_rig(&RigFile::default_gymnast());
    if !judge_gap {
        limits.stall_gap_ns = None;
    }
    limits.stale_measurement_ns = u64::MAX / 4;
    limits.stale_state_ns = u64::MAX / 4;
    limits.heartbeat_timeout_ns = u64::MAX / 4;
    Rig::armed(Supervisor::new(limits))
}

#[test]
fn a_gap_in_its_own_loop_is_a_stall() {
    let mut r = armed_without_freshness(true);
    // Last tick at now + 3 ms; 5 periods of 4 ms is the limit.
    r.sup.tick(r.now + 3 * MS + 20 * MS);
    r.collect();
    assert_eq!(r.sup.state(), arm_state::ARMED, "20 ms is the limit itself");
    r.sup.tick(r.now + 3 * MS + 40 * MS + 1);
    r.collect();
    r.assert_disarmed(reason::STALL, "supervisor stood still for 20.0 ms");
}

#[test]
fn no_loop_gap_stall_when_not_judged_by_the_wall_clock() {
    let mut r = armed_without_freshness(false);
    r.sup.tick(r.now + 3 * MS + 500 * MS);
    r.collect();
    assert_eq!(r.sup.state(), arm_state::ARMED);
}

#[test]
fn a_stalled_estimator_or_controller_disarms() {
    for who in ["estimator", "controller"] {
        let mut r = Rig::armed_rig();
        let stamp = r.measurement();
        let s = State {
            stamp,
            valid: 1,
            flags: if who == "estimator" {
                output_flags::STALLED
            } else {
                0
            },
            ..Default::default()
        };
        r.sup.on_state(&s, r.now);
        let c = Command {
            stamp,
            flags: if who == "controller" {
                output_flags::STALLED
            } else {
                0
            },
            ..Default::default()
        };
        r.sup.on_command(&c, r.now);
        r.collect();
        assert_eq!(r.sup.state(), arm_state::DISARMED, "{who}");
        assert_eq!(r.sup.last_reason(), reason::STALL, "{who}");
        assert_eq!(
            r.last_detail(),
            format!("{who} woke to a jump in its input: it stood still")
        );
    }
}

#[test]
fn a_board_reset_disarms() {
    let mut r = Rig::armed_rig();
    r.measurement_flagged(3, measurement_flags::BOARD_RESET | measurement_flags::FIRST);
    r.collect();
    r.assert_disarmed(
        reason::BOARD_RESET,
        &format!(
            "board clock went back to 3 ms at frame {}: the board was reset",
            r.seq
        ),
    );
}

/// Auto re-arm follows a restart, and never one of the faults that need a person.
#[test]
fn auto_rearm_never_follows_a_fault_that_needs_a_person() {
    // The control case: a restarted controller is re-armed by itself.
    let mut r = armed_auto_rearm(RigFile::default_gymnast());
    r.beat(ProcessKind::Controller, 999);
    r.collect();
    assert_eq!(r.sup.state(), arm_state::DISARMED);
    calm_frames(&mut r, 1);
    assert_eq!(r.sup.state(), arm_state::ARMED, "restart: auto re-arm");

    type Fault = fn(&mut Rig);
    let faults: [(&str, u8, Fault); 4] = [
        ("non-finite command", reason::NON_FINITE, |r| {
            r.frame(Some(f64::NAN))
        }),
        ("stall", reason::STALL, |r| {
            r.seq += 50;
            r.frame(Some(0.0))
        }),
        ("board reset", reason::BOARD_RESET, |r| {
            r.measurement_flagged(0, measurement_flags::BOARD_RESET);
            r.collect();
        }),
        ("loop gap", reason::STALL, |r| {
            r.sup.tick(r.now + 100 * MS);
            r.now += 100 * MS;
            r.collect();
        }),
    ];
    for (name, why, fault) in faults {
        let mut r = armed_auto_rearm(RigFile::default_gymnast());
        fault(&mut r);
        assert_eq!(r.sup.state(), arm_state::DISARMED, "{name}");
        assert_eq!(r.sup.last_reason(), why, "{name}");
        calm_frames(&mut r, 20);
        assert_eq!(
            r.sup.state(),
            arm_state::DISARMED,
            "{name}: re-armed by itself"
        );
        assert_eq!(r.sup.rearm_block(), Some(why), "{name}");
        // The operator may arm again, and that clears the block.
        assert_eq!(r.request(operator::ARM, 77).refused, 0, "{name}");
        assert_eq!(r.sup.rearm_block(), None, "{name}");
    }

    // The IWIP on its stops.
    let mut r = armed_auto_rearm(RigFile::default_iwip());
    r.theta = 0.19;
    r.frame(Some(0.0));
    assert_eq!(r.sup.last_reason(), reason::MECHANICAL_STOP);
    r.theta = 0.0;
    calm_frames(&mut r, 20);
    assert_eq!(
        r.sup.state(),
        arm_state::DISARMED,
        "re-armed after the stops"
    );

    // An e-stop, cleared: disarmed, not re-armed.
    let mut r = armed_auto_rearm(RigFile::default_gymnast());
    r.request(operator::ESTOP, 5);
    assert_eq!(r.request(operator::ESTOP_CLEAR, 6).refused, 0);
    assert_eq!(r.sup.state(), arm_state::DISARMED);
    calm_frames(&mut r, 20);
    assert_eq!(
        r.sup.state(),
        arm_state::DISARMED,
        "re-armed after an e-stop"
    );
}

#[test]
fn an_estop_record_latches_and_must_go_before_the_clear() {
    let mut r = Rig::armed_rig();
    r.sup.set_estop_recorded(true, r.now);
    r.collect();
    assert_eq!(r.sup.state(), arm_state::ESTOPPED);
    assert_eq!(r.last_detail(), "e-stop recorded in the instance");
    r.frame(Some(1.0));
    assert_eq!(r.actuations.last().unwrap().estop, 1);
    let a = r.refused(operator::ESTOP_CLEAR, 2, reason::ESTOP);
    assert_eq!(
        a.detail.as_str(),
        "the e-stop is still recorded: rig estop --clear"
    );
    assert_eq!(r.request(operator::ARM, 3).refused, 1);
    r.sup.set_estop_recorded(false, r.now);
    let a = r.request(operator::ESTOP_CLEAR, 4);
    assert_eq!(
        (a.refused, a.from, a.to),
        (0, arm_state::ESTOPPED, arm_state::DISARMED)
    );
    assert_eq!(a.reason, reason::ESTOP_CLEARED);
    r.beats();
    r.frame(Some(0.0));
    assert_eq!(r.request(operator::ARM, 5).refused, 0);
}

#[test]
fn a_process_killed_as_hung_is_a_stall() {
    let mut r = armed_auto_rearm(RigFile::default_gymnast());
    let ev = Lifecycle {
        process: ProcessKind::Controller as u8,
        event: lifecycle_event::HUNG,
        ..Default::default()
    };
    r.sup.on_lifecycle(&ev, r.now);
    r.collect();
    r.assert_disarmed(reason::STALL, "controller hung: rig up killed it");
    r.beat(ProcessKind::Controller, 555);
    calm_frames(&mut r, 20);
    assert_eq!(r.sup.state(), arm_state::DISARMED, "re-armed after a hang");
    // The logger is not on the control path: its hang changes nothing.
    let mut r = Rig::armed_rig();
    let ev = Lifecycle {
        process: ProcessKind::Logger as u8,
        event: lifecycle_event::HUNG,
        ..Default::default()
    };
    r.sup.on_lifecycle(&ev, r.now);
    assert_eq!(r.sup.state(), arm_state::ARMED);
}

/// The standby peer's warm answer for the current frame.
fn peer_answer(r: &Rig, armed: bool, why: u8) -> Actuation {
    Actuation {
        stamp: Stamp {
            seq: r.seq,
            ..Stamp::default()
        },
        armed: u8::from(armed),
        reason: why,
        replica: 1,
        ..Actuation::default()
    }
}

#[test]
fn a_peer_that_disarms_is_followed_and_only_an_arm_undoes_it() {
    // Auto re-arm allowed, so the follow must block it by itself.
    let mut r = armed_auto_rearm(RigFile::default_gymnast());
    for _ in 0..3 {
        r.frame(Some(0.5));
        let a = peer_answer(&r, true, reason::OPERATOR_ARM);
        r.sup.on_peer_answer(&a, r.now);
    }
    assert_eq!(r.sup.state(), arm_state::ARMED);
    // The peer disarms alone (it saw a stale measurement we did not): we follow at once, so
    // its death a frame later leaves nobody armed.
    let a = peer_answer(&r, false, reason::STALE_MEASUREMENT);
    r.sup.on_peer_answer(&a, r.now);
    r.collect();
    r.assert_disarmed(reason::PEER_DISARMED, "its answer: stale measurement");
    calm_frames(&mut r, 20);
    assert_eq!(r.sup.state(), arm_state::DISARMED, "re-armed by itself");
    assert!(r
        .actuations
        .iter()
        .rev()
        .take(20)
        .all(|a| a.armed == 0 && a.tau == 0.0));
    let a = r.request(operator::ARM, 7);
    assert_eq!(a.refused, 0, "{}", a.detail.as_str());
    assert_eq!(r.sup.state(), arm_state::ARMED);
}

#[test]
fn an_arm_the_peer_took_a_frame_later_holds_and_one_it_refused_does_not() {
    let mut r = Rig::armed_rig();
    // The peer's answers of the frames before its own arm still say disarmed.
    for _ in 1..PEER_DISAGREE_FRAMES {
        r.frame(Some(0.5));
        let a = peer_answer(&r, false, reason::STARTUP);
        r.sup.on_peer_answer(&a, r.now);
    }
    r.frame(Some(0.5));
    r.sup
        .on_peer_answer(&peer_answer(&r, true, reason::OPERATOR_ARM), r.now);
    assert_eq!(r.sup.state(), arm_state::ARMED, "{}", r.last_detail());
    // A peer that refused the arm keeps answering disarmed.
    let mut r = Rig::armed_rig();
    for _ in 0..PEER_DISAGREE_FRAMES {
        r.frame(Some(0.5));
        let a = peer_answer(&r, false, reason::OUTSIDE_ENVELOPE);
        r.sup.on_peer_answer(&a, r.now);
    }
    r.collect();
    r.assert_disarmed(
        reason::PEER_DISARMED,
        "its answer: plant outside arm envelope",
    );
    // An e-stopped peer is a disarmed one.
    let mut r = Rig::armed_rig();
    r.sup
        .on_peer_answer(&peer_answer(&r, true, reason::OPERATOR_ARM), r.now);
    let mut a = peer_answer(&r, false, reason::ESTOP);
    a.estop = 1;
    r.sup.on_peer_answer(&a, r.now);
    r.collect();
    r.assert_disarmed(reason::PEER_DISARMED, "its answer: e-stop");
}
