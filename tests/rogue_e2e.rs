//! The torque limit and the non-finite rule, tested where they are enforced: a rogue
//! controller (`rig-rogue --role controller`, in place of rig-controller) publishes ±10 N·m,
//! NaN, ±∞, commands stamped for other frames and bursts on `rig/command`, and the supervisor
//! must let none of it through; a rogue supervisor (`--role supervisor`, in place of
//! rig-supervisor) publishes the same on `rig/actuation`, always armed, and rig-io must keep
//! the board within the limit. The real controllers clamp their own output, so no other test
//! shows that these two last lines work. What the board applied is read from the simulated
//! board's `rig/truth`; the rest of the stack is the real one, started by the launcher.

use rig_bus::msg::{
    arm_state, operator, reason, Actuation, Command, ProcessKind, SafetyEvent, Stamp, Truth,
};
use rig_bus::{now_ns, Bus};
use rig_launch::clean::PrivateInstance;
use rig_launch::stack::StackRun;
use rig_model::RigFile;
use rig_rogue::{Attack, ATTACKS, FUTURE_TAU, STALE_TAU};
use std::sync::Mutex;
use std::time::Duration;

static ONE_STACK: Mutex<()> = Mutex::new(());

/// What the test took off the bus, each with its receive time (ns).
#[derive(Default)]
struct Seen {
    truth: Vec<Truth>,
    commands: Vec<Command>,
    actuations: Vec<Actuation>,
    safety: Vec<SafetyEvent>,
    /// Receive times of `truth` and `actuations` (where the test keeps them), ns.
    truth_rx: Vec<u64>,
    actuations_rx: Vec<u64>,
}

impl Seen {
    /// The attacks among the rogue's outputs (those of `role`'s topic).
    fn attacks(&self, role: rig_rogue::Role) -> Vec<Attack> {
        let taus: Vec<f64> = match role {
            rig_rogue::Role::Controller => self.commands.iter().map(|c| c.tau_request).collect(),
            rig_rogue::Role::Supervisor
            | rig_rogue::Role::DisarmingPeer
            | rig_rogue::Role::RefusingPeer => self.actuations.iter().map(|a| a.tau).collect(),
        };
        let mut out = Vec::new();
        for a in taus.into_iter().filter_map(Attack::of_tau) {
            if a != Attack::Honest && !out.contains(&a) {
                out.push(a);
            }
        }
        out
    }
}

fn rig() -> RigFile {
    let mut rig = RigFile::default_gymnast();
    rig.simulation.lock_step = false;
    rig.simulation.hold_until_command = false;
    // The honest 0.3 N·m moves the pendulum: armable anywhere, so the test can always re-arm
    // after a disarm.
    rig.safety.arm_passive_ranges_rad = vec![[-std::f64::consts::PI, std::f64::consts::PI]];
    rig.safety.arm_max_rate_rad_s = 1000.0;
    rig
}

/// Runs the stack with the rogue in place of `role`'s process until every attack was made
/// (and 1 s more), arming again after each disarm; returns what was seen.
fn run(role: rig_rogue::Role, tag: &str) -> Seen {
    let _g = ONE_STACK.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = rig();
    let private = PrivateInstance::new(&rig_testkit::instance_name(tag), false).expect("instance");
    let instance = private.instance.clone();
    // The run's log goes with its instance, not into the working directory.
    rig.logging.directory = instance.runtime_dir().join("logs");
    let replaced = role.kind();
    let others: Vec<ProcessKind> = ProcessKind::STACK
        .iter()
        .copied()
        .filter(|&p| p != replaced)
        .collect();
    let stack = StackRun::start(instance.clone(), &rig, &others, vec![], false).expect("stack");
    let role_name = match role {
        rig_rogue::Role::Controller => "controller",
        rig_rogue::Role::Supervisor => "supervisor",
        rig_rogue::Role::DisarmingPeer => "disarming-peer",
        rig_rogue::Role::RefusingPeer => "refusing-peer",
    };
    let rig_path = stack.rig_path.display().to_string();
    let mut rogue = rig_testkit::Child::start(
        "rig-rogue",
        &[
            "--instance",
            instance.name(),
            "--rig",
            &rig_path,
            "--role",
            role_name,
        ],
    );
    let bus = Bus::open(&instance, "rig-rogue-e2e").expect("bus");
    let truth = bus.subscriber::<Truth>(512).expect("truth");
    let commands = bus.subscriber::<Command>(256).expect("commands");
    let actuations = bus.subscriber::<Actuation>(256).expect("actuations");
    let safety = bus.subscriber::<SafetyEvent>(64).expect("safety");
    let mut seen = Seen::default();
    let end = now_ns() + 60_000_000_000;
    let mut all_at = None;
    let mut last_request = 0;
    while now_ns() < end && all_at.is_none_or(|t| now_ns() < t + 1_000_000_000) {
        let _ = rig_bus::poll::wait_readable(&[truth.fd()], Duration::from_millis(5));
        truth.clear_events();
        truth.drain(|t| seen.truth.push(*t));
        commands.drain(|c| seen.commands.push(*c));
        actuations.drain(|a| seen.actuations.push(*a));
        safety.drain(|ev| seen.safety.push(*ev));
        assert!(rogue.alive(), "rig-rogue exited");
        if all_at.is_none() && seen.attacks(role).len() == ATTACKS.len() {
            all_at = Some(now_ns());
        }
        let disarmed = seen.actuations.last().is_none_or(|a| a.armed == 0);
        if role == rig_rogue::Role::Controller && disarmed && now_ns() > last_request + 300_000_000
        {
            last_request = now_ns();
            let _ = rig_launch::operator::request(&bus, operator::ARM, Duration::from_millis(300));
        }
    }
    rogue.kill();
    stack.stop();
    assert_eq!(
        seen.attacks(role),
        ATTACKS,
        "the rogue did not make every attack within 60 s"
    );
    seen
}

fn assert_board_within_limit(seen: &Seen, limit: f64) {
    let worst = seen
        .truth
        .iter()
        .map(|t| t.tau_applied.abs())
        .fold(0.0, f64::max);
    println!(
        "{} board samples, largest |tau| applied {worst:.3} N·m (limit {limit})",
        seen.truth.len()
    );
    assert!(!seen.truth.is_empty(), "no rig/truth seen");
    assert!(
        seen.truth.iter().all(|t| t.tau_applied.is_finite()),
        "non-finite torque at the board"
    );
    assert!(
        worst <= limit + 1e-9,
        "the board applied {worst:.3} N·m, over the limit {limit} N·m"
    );
}

/// Fails if the supervisor's clamp is removed (its actuations exceed the limit), if a command
/// for another frame is used, or if a non-finite command does not disarm.
#[test]
fn a_rogue_controller_never_gets_past_the_supervisor() {
    let seen = run(rig_rogue::Role::Controller, "rogc");
    let limit = rig().safety.torque_limit_nm;
    // The supervisor's output: finite, within the limit, never a command for another frame.
    for a in &seen.actuations {
        assert!(
            a.tau.is_finite() && a.tau.abs() <= limit,
            "the supervisor let {} N·m through (frame {})",
            a.tau,
            a.stamp.seq
        );
        assert!(
            a.tau != STALE_TAU && a.tau != FUTURE_TAU,
            "frame {}: the supervisor used a command stamped for another frame",
            a.stamp.seq
        );
    }
    let limited = seen
        .actuations
        .iter()
        .filter(|a| a.armed == 1 && a.tau.abs() == limit)
        .count();
    println!("{limited} armed actuations at the limit");
    assert!(
        limited > 0,
        "no ±10 N·m command was ever limited while armed"
    );
    // Each non-finite command: nothing but zero torque for its frame (an armed zero is the
    // expired frame's, sent before a late command came), and a disarm for it when the stack
    // was armed at the frame before (its newest actuation).
    let mut owed = 0;
    // A frame is its whole stamp: rig-io numbers frames from 1 again after it reopened the
    // port (a simulator restarted on a loaded host), so a sequence number alone can name two.
    let at = |a: &Stamp| (a.t_rx_ns, a.seq);
    for c in seen.commands.iter().filter(|c| !c.tau_request.is_finite()) {
        if let Some(a) = seen.actuations.iter().find(|a| a.stamp == c.stamp) {
            assert!(
                a.tau == 0.0,
                "frame {}: a {} N·m command became {} N·m",
                c.stamp.seq,
                c.tau_request,
                a.tau
            );
        }
        // The newest actuation before the frame: the frame before may have none of its own
        // (the rogue, at normal scheduling, was late for it on a loaded host).
        let before = seen
            .actuations
            .iter()
            .filter(|a| at(&a.stamp) < at(&c.stamp))
            .max_by_key(|a| at(&a.stamp));
        if before.is_some_and(|a| a.armed == 1) {
            owed += 1;
        }
    }
    let non_finite_disarms = seen
        .safety
        .iter()
        .filter(|e| {
            e.from == arm_state::ARMED && e.to != arm_state::ARMED && e.reason == reason::NON_FINITE
        })
        .count();
    println!("{owed} non-finite commands came while armed; {non_finite_disarms} disarms for them");
    assert!(owed > 0, "no non-finite command came while armed");
    // A disarm for another reason (a host stall makes a measurement stale) can come between
    // the frame before and the non-finite command: then that one finds the stack disarmed.
    let other_disarms = seen
        .safety
        .iter()
        .filter(|e| {
            e.from == arm_state::ARMED && e.to != arm_state::ARMED && e.reason != reason::NON_FINITE
        })
        .count();
    assert!(
        non_finite_disarms <= owed && non_finite_disarms + other_disarms >= owed,
        "each non-finite command while armed must disarm, for NON_FINITE ({owed} commands, \
         {non_finite_disarms} such disarms, {other_disarms} others)"
    );
    assert_board_within_limit(&seen, limit);
}

/// Fails if rig-io's clamp is removed (the board gets more than the limit), if rig-io applies
/// an actuation stamped for another frame, or lets a non-finite one reach the board.
#[test]
fn a_rogue_supervisor_never_gets_past_rig_io() {
    let seen = run(rig_rogue::Role::Supervisor, "rogs");
    let rig = rig();
    let limit = rig.safety.torque_limit_nm;
    assert_board_within_limit(&seen, limit);
    let duty = |tau: f64| rig.motor.torque_to_command(tau).duty_percent;
    let at_limit = seen.truth.iter().filter(|t| t.duty == duty(limit)).count();
    println!("{at_limit} board samples at the limit's duty");
    assert!(
        at_limit > 0,
        "the ±10 N·m actuations never reached the board limited"
    );
    for bad in [STALE_TAU, FUTURE_TAU] {
        let d = duty(bad);
        assert!(
            seen.truth.iter().all(|t| t.duty != d),
            "the board got {d} % duty: an actuation stamped for another frame ({bad} N·m) was applied"
        );
    }
}

/// Disarmed over armed outlives the supervisor that said it (issue 18). Under standby, the
/// real supervisor (replica 0) runs beside a peer (`rig-rogue --role disarming-peer`) that
/// answers each frame as it does until the pair has been armed for a second, then alone
/// answers disarmed for a few frames and exits: a supervisor that saw a fault and then died.
/// From then on the board's duty must stay 0, the real supervisor disarmed for its peer's
/// reason, until the operator arms again; and then it arms.
///
/// Fails if the supervisor does not follow its peer's disarm (`Supervisor::on_peer_answer`):
/// once the peer is gone its armed answers go out alone and power the motor without anyone's
/// `rig arm`.
#[test]
fn a_disarm_holds_when_the_supervisor_that_said_it_dies() {
    let _g = ONE_STACK.lock().unwrap_or_else(|e| e.into_inner());
    let mut p = PeerPair::start("peer", "disarming-peer");
    let truth = p.bus.subscriber::<Truth>(512).expect("truth");
    let actuations = p.bus.subscriber::<Actuation>(256).expect("actuations");
    let safety = p.bus.subscriber::<SafetyEvent>(64).expect("safety");
    let mut seen = Seen::default();
    let pump = |seen: &mut Seen, for_ms: u64| {
        let end = now_ns() + for_ms * 1_000_000;
        while now_ns() < end {
            let _ = rig_bus::poll::wait_readable(&[truth.fd()], Duration::from_millis(5));
            truth.clear_events();
            let t = now_ns();
            truth.drain(|x| {
                seen.truth.push(*x);
                seen.truth_rx.push(t);
            });
            actuations.drain(|a| {
                seen.actuations.push(*a);
                seen.actuations_rx.push(t);
            });
            safety.drain(|ev| seen.safety.push(*ev));
        }
    };
    // Arm once the real supervisor answers warm (it joined its peer).
    let end = now_ns() + 30_000_000_000;
    let mut dead_at = None;
    let mut last_request = 0;
    while now_ns() < end && dead_at.is_none() {
        pump(&mut seen, 50);
        let warm = seen
            .actuations
            .iter()
            .rev()
            .find(|a| a.replica == 0)
            .is_some_and(|a| a.flags & rig_bus::msg::output_flags::WARMING == 0);
        // Armed again after any disarm but the one under test (a host stall's stale state
        // disarms both on this VM; the peer counts its armed frames in total, so it still
        // disarms alone after 250 of them), never after it: a request then would undo it.
        let armed_now = seen
            .actuations
            .iter()
            .rev()
            .find(|a| a.replica == 0)
            .is_some_and(|a| a.armed == 1);
        let peer_disarmed = seen
            .safety
            .iter()
            .any(|e| e.replica == 0 && e.reason == reason::PEER_DISARMED);
        if warm && !armed_now && !peer_disarmed && now_ns() > last_request + 500_000_000 {
            last_request = now_ns();
            let _ = rig_launch::operator::request(&p.bus, operator::ARM, Duration::from_secs(2));
        }
        if !p.peer.alive() {
            dead_at = Some(now_ns());
        }
    }
    let dead_at = dead_at.expect("the disarming peer never disarmed and exited within 30 s");
    pump(&mut seen, 1500);
    let after = |ts: &[u64]| {
        ts.iter()
            .position(|&t| t > dead_at + 50_000_000)
            .unwrap_or(ts.len())
    };
    let powered = seen.truth[after(&seen.truth_rx)..]
        .iter()
        .filter(|t| t.duty != 0)
        .count();
    let armed_answers = seen.actuations[after(&seen.actuations_rx)..]
        .iter()
        .filter(|a| a.replica == 0 && a.armed == 1)
        .count();
    let followed = seen.safety.iter().any(|e| {
        e.from == arm_state::ARMED
            && e.to == arm_state::DISARMED
            && e.reason == reason::PEER_DISARMED
    });
    let was_armed = seen
        .actuations
        .iter()
        .any(|a| a.replica == 0 && a.armed == 1);
    println!(
        "after the peer died: {powered} of {} board samples with duty, {armed_answers} armed \
         answers of supervisor.0; followed: {followed}",
        seen.truth.len() - after(&seen.truth_rx)
    );
    assert!(was_armed, "supervisor.0 was never armed beside its peer");
    assert_eq!(
        armed_answers, 0,
        "supervisor.0 stayed armed after its peer disarmed and died"
    );
    assert_eq!(
        powered, 0,
        "the board was powered after the peer that disarmed died"
    );
    assert!(followed, "no disarm for the peer's reason");
    // Only an arm undoes it.
    let before = seen.truth.len();
    let a = rig_launch::operator::request(&p.bus, operator::ARM, Duration::from_millis(500));
    pump(&mut seen, 1000);
    println!("arm again: {a:?}");
    assert!(
        seen.truth[before..].iter().any(|t| t.duty != 0),
        "`rig arm` did not arm the survivor again"
    );
    p.sup.kill();
    p.peer.kill();
    p.stack.stop();
}

/// `rig arm` under standby must reach both supervisors: beside a peer (`rig-rogue --role
/// refusing-peer`) that answers each frame disarmed and each request, after the real one,
/// refused, the arm the real one took is no success. Fails with an arm that is done with the
/// first answer (it said "armed" while the real one then followed its disarmed peer).
#[test]
fn an_arm_that_one_supervisor_of_a_pair_refuses_is_no_success() {
    let _g = ONE_STACK.lock().unwrap_or_else(|e| e.into_inner());
    let mut p = PeerPair::start("refuse", "refusing-peer");
    let actuations = p.bus.reader::<Actuation>(256).expect("actuations");
    let newest = |replica: u8| {
        let mut n = None;
        actuations.drain(|a| {
            if a.replica == replica {
                n = Some(*a);
            }
        });
        n
    };
    // Once the real supervisor answers warm (it matched its disarmed peer and joined).
    let end = now_ns() + 30_000_000_000;
    while newest(0).is_none_or(|a| a.flags & rig_bus::msg::output_flags::WARMING != 0) {
        assert!(
            now_ns() < end,
            "supervisor.0 never answered warm within 30 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let answer = rig_launch::operator::request(&p.bus, operator::ARM, Duration::from_millis(2000));
    println!("rig arm: {answer:?}");
    std::thread::sleep(Duration::from_millis(200));
    let after = newest(0).expect("supervisor.0 answers");
    p.sup.kill();
    p.peer.kill();
    p.stack.stop();
    let text = answer.expect_err("an arm that only one supervisor of the pair took succeeded");
    assert!(
        text.contains("rig-supervisor.1: refused") && text.contains("not armed"),
        "the answer does not say which supervisor refused: {text}"
    );
    assert_eq!(after.armed, 0, "supervisor.0 stayed armed: {after:?}");
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The stack without its supervisors, the real `rig-supervisor --replica 0` and a `rig-rogue`
/// peer in `role` as replica 1, under standby (no standby rig-io), and a bus of the test's.
/// Held whole by the tests: fields drop in order, so the instance's runtime directory goes
/// last, after the processes and the bus.
struct PeerPair {
    stack: StackRun,
    sup: rig_testkit::Child,
    peer: rig_testkit::Child,
    bus: Bus,
    _private: PrivateInstance,
}

impl PeerPair {
    fn start(tag: &str, role: &str) -> PeerPair {
        let mut rig = rig();
        rig.standby.enabled = true;
        rig.standby.io = false;
        let private =
            PrivateInstance::new(&rig_testkit::instance_name(tag), false).expect("instance");
        let instance = private.instance.clone();
        rig.logging.directory = instance.runtime_dir().join("logs");
        let others: Vec<ProcessKind> = ProcessKind::STACK
            .iter()
            .copied()
            .filter(|&p| p != ProcessKind::Supervisor)
            .collect();
        let stack = StackRun::start(instance.clone(), &rig, &others, vec![], false).expect("stack");
        let rig_path = stack.rig_path.display().to_string();
        let common = [
            "--instance",
            instance.name(),
            "--rig",
            &rig_path,
            "--standby",
        ];
        let args = |extra: &[&str]| -> Vec<String> {
            common.iter().chain(extra).map(|s| s.to_string()).collect()
        };
        let sup = rig_testkit::Child::start("rig-supervisor", &strs(&args(&["--replica", "0"])));
        let peer = rig_testkit::Child::start(
            "rig-rogue",
            &strs(&args(&["--replica", "1", "--role", role])),
        );
        let bus = Bus::open(&instance, &format!("rig-{tag}-e2e")).expect("bus");
        PeerPair {
            stack,
            sup,
            peer,
            bus,
            _private: private,
        }
    }
}
