//! Run-time parameters through the whole stack: a simulated gymnast balancing at the handstand
//! (lock-step), `rig param set controller.balance.lqr_r` changes its balance gains from the
//! frame the answer names on (the LQR redesign ran off the control path), and an
//! out-of-bounds value is refused, naming the bound, and changes nothing.

mod common;

use rig_bus::msg::{operator, Command, Heartbeat, ProcessKind, State};
use rig_bus::Bus;
use rig_model::calibration::wrap_pi;
use rig_model::RigFile;
use std::time::{Duration, Instant};

/// Median of term₀ / wrap(θ − π) over balance frames from `from_seq` on: the balance law's
/// gain on θ − π, as the controller applied it (its signals carry the four terms −K_i x_i).
fn theta_gain(pairs: &[(State, Command)], from_seq: u64, until_seq: u64) -> (f64, usize) {
    let mut g: Vec<f64> = pairs
        .iter()
        .filter(|(s, c)| c.mode == 2 && s.stamp.seq >= from_seq && s.stamp.seq < until_seq)
        .filter_map(|(s, c)| {
            let x = wrap_pi(s.theta - std::f64::consts::PI);
            (x.abs() > 3e-3).then(|| c.signals[2] / x)
        })
        .collect();
    g.sort_by(f64::total_cmp);
    let n = g.len();
    (if n == 0 { f64::NAN } else { g[n / 2] }, n)
}

/// The frame a `rig param set` answer says the change is in force from.
fn applied_frame(out: &str) -> u64 {
    out.split("applied from frame ")
        .nth(1)
        .and_then(|r| r.split(',').next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no frame in {out:?}"))
}

/// Mean |θ̇ₖ − θ̇ₖ₋₁| over consecutive frames in [from, until): how rough the published rate is.
fn rate_roughness(pairs: &[(State, Command)], from: u64, until: u64) -> (f64, usize) {
    let d: Vec<f64> = pairs
        .windows(2)
        .filter(|w| w[0].0.stamp.seq >= from && w[1].0.stamp.seq < until)
        .filter(|w| w[1].0.stamp.seq == w[0].0.stamp.seq + 1)
        .map(|w| (w[1].0.theta_dot - w[0].0.theta_dot).abs())
        .collect();
    (d.iter().sum::<f64>() / d.len().max(1) as f64, d.len())
}

/// A lock-step stack of `rig` in a private instance (`tag`), armed once the simulator waits at
/// its arm gate and the estimate is valid, with readers of its states, commands and heartbeats.
struct Armed {
    private: rig_launch::clean::PrivateInstance,
    bus: Bus,
    stack: rig_launch::stack::StackRun,
    states: rig_bus::Sub<State>,
    commands: rig_bus::Sub<Command>,
    beats: rig_bus::Sub<Heartbeat>,
}

/// One lock-step stack at a time: two at once outrun the logger on two cores, and the replay
/// check needs complete logs.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static ONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ONE.lock().unwrap_or_else(|e| e.into_inner())
}

fn start_armed(mut rig: RigFile, tag: &str) -> (Armed, RigFile) {
    let (private, bus) = common::lockstep_instance(&mut rig, tag);
    let states = bus.reader::<State>(256).unwrap();
    let commands = bus.reader::<Command>(256).unwrap();
    let beats = bus.reader::<Heartbeat>(64).unwrap();
    let stack = common::start_lockstep_armed(&private, &bus, &rig, &states, &beats);
    let run = Armed {
        private,
        bus,
        stack,
        states,
        commands,
        beats,
    };
    (run, rig)
}

/// (state, command) pairs of the same frame, collected for `for_s` from the readers.
fn collect_pairs(run: &Armed, pairs: &mut Vec<(State, Command)>, for_s: Duration) {
    let mut pending: Vec<State> = Vec::new();
    let until = Instant::now() + for_s;
    while Instant::now() < until {
        run.states.drain(|s| pending.push(*s));
        run.commands.drain(|c| {
            if let Some(s) = pending.iter().find(|s| s.stamp.seq == c.stamp.seq) {
                pairs.push((*s, *c));
            }
        });
        pending.retain(|s| pairs.last().is_none_or(|(p, _)| s.stamp.seq > p.stamp.seq));
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A RISE gain set while the IWIP balances is in force from the frame the answer names: the
/// law's μ − ν = (ks + 1) e2 (its signals) takes the new ks + 1.
#[test]
fn a_rise_gain_set_while_the_iwip_balances_changes_its_law() {
    let _one = serial();
    let mut rig = RigFile::default_iwip();
    rig.simulation.initial_q_rad = [0.02, 0.0];
    let ks0 = match &rig.controller {
        rig_model::config::ControllerConfig::Iwip(c) => c.rise.ks,
        _ => unreachable!("the IWIP's rig file"),
    };
    let (run, _rig) = start_armed(rig, "rise");
    let mut pairs = Vec::new();
    collect_pairs(&run, &mut pairs, Duration::from_secs(2));
    let inst = run.private.instance.name().to_string();
    let ks1 = (ks0 * 1.5 * 100.0).round() / 100.0;
    let (ok, out) = rig_testkit::rig_param(&inst, &["set", "controller.rise.ks", &ks1.to_string()]);
    assert!(ok, "set refused: {out}");
    let from = applied_frame(&out);
    collect_pairs(&run, &mut pairs, Duration::from_secs(2));
    run.stack.stop();
    // (μ − ν) / e2 per frame, where e2 is not tiny.
    let gain = |lo: u64, hi: u64| {
        let mut g: Vec<f64> = pairs
            .iter()
            .filter(|(s, _)| s.stamp.seq >= lo && s.stamp.seq < hi)
            .filter(|(_, c)| c.signals[1].abs() > 1e-4)
            .map(|(_, c)| (c.signals[3] - c.signals[2]) / c.signals[1])
            .collect();
        g.sort_by(f64::total_cmp);
        (g.get(g.len() / 2).copied().unwrap_or(f64::NAN), g.len())
    };
    let (before, n0) = gain(0, from);
    let (after, n1) = gain(from, u64::MAX);
    println!(
        "(mu - nu) / e2: {before:.3} before ({n0} frames), {after:.3} from frame {from} ({n1})"
    );
    assert!(n0 >= 20 && n1 >= 20, "too few frames: {n0}, {n1}");
    assert!(
        (before - (ks0 + 1.0)).abs() < 1e-6,
        "before: {before}, ks + 1 = {}",
        ks0 + 1.0
    );
    assert!(
        (after - (ks1 + 1.0)).abs() < 1e-6,
        "after: {after}, ks + 1 = {}",
        ks1 + 1.0
    );
}

#[test]
fn a_balance_weight_set_while_balancing_changes_the_commands_and_a_bad_one_nothing() {
    let _one = serial();
    let mut rig = RigFile::default_gymnast();
    rig.simulation.initial_q_rad = [std::f64::consts::PI - 0.02, 0.0];
    let (run, rig) = start_armed(rig, "par");
    let instance = run.private.instance.clone();
    let (bus, beats) = (&run.bus, &run.beats);

    // Pairs of (state, command) of one frame, as they go by.
    let mut pairs: Vec<(State, Command)> = Vec::new();
    collect_pairs(&run, &mut pairs, Duration::from_secs(3));
    let inst = instance.name().to_string();
    let (ok, out) = rig_testkit::rig_param(&inst, &["set", "controller.balance.lqr_r", "10"]);
    assert!(ok, "set refused: {out}");
    let from = applied_frame(&out);
    collect_pairs(&run, &mut pairs, Duration::from_secs(3));
    // Out of bounds: refused with the bound, nothing changes.
    let (ok, out) = rig_testkit::rig_param(&inst, &["set", "controller.balance.lqr_r", "1000"]);
    assert!(!ok, "1000 accepted: {out}");
    assert!(out.contains("max = 10"), "{out}");
    let (ok, got) = rig_testkit::rig_param(&inst, &["get", "controller.balance.lqr_r"]);
    assert!(ok && got.contains("lqr_r = 10 "), "{got}");
    let refused_at = pairs.last().map_or(0, |(s, _)| s.stamp.seq);
    collect_pairs(&run, &mut pairs, Duration::from_secs(2));

    // An estimator setting: the rate filter off (cutoff 0). The published rates get rougher
    // from the frame the answer names (the raw 3-point difference of quantised angles).
    let (ok, out) = rig_testkit::rig_param(&inst, &["set", "estimator.backward3.cutoff_hz", "0"]);
    assert!(ok, "cutoff set refused: {out}");
    let unfiltered_from = applied_frame(&out);
    println!("cutoff set: {out}");
    collect_pairs(&run, &mut pairs, Duration::from_secs(2));

    // A controller killed and restarted by `rig up` starts from the weights in force, not the
    // rig file's: its successor redesigns with r = 10 before its first step.
    let controller_pid = |beats: &rig_bus::Sub<Heartbeat>| {
        let mut pid = None;
        beats.drain(|b| {
            if b.process == ProcessKind::Controller as u8 {
                pid = Some(b.pid);
            }
        });
        pid
    };
    let old_pid = controller_pid(beats).expect("no controller heartbeat");
    // SAFETY: kill(2) has no memory effects; the pid is the stack's controller.
    unsafe { libc::kill(old_pid as libc::pid_t, libc::SIGKILL) };
    let t_kill = Instant::now();
    loop {
        assert!(
            t_kill.elapsed() < Duration::from_secs(20),
            "no new controller"
        );
        if controller_pid(beats).is_some_and(|p| p != old_pid) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let restarted_at = pairs.last().map_or(0, |(s, _)| s.stamp.seq) + 1;
    for _ in 0..40 {
        if rig_launch::operator::request(bus, operator::ARM, Duration::from_millis(500)).is_ok() {
            break;
        }
    }
    collect_pairs(&run, &mut pairs, Duration::from_secs(3));
    run.stack.stop();

    // `rig replay` applies the recorded changes where they were in force (the set, and the
    // value the restarted controller restored): the replayed commands are the recorded ones.
    let logs = rig_testkit::mcap_files(&rig.logging.directory);
    assert!(
        !logs.is_empty(),
        "no log in {}",
        rig.logging.directory.display()
    );
    rig_testkit::assert_replays_identically(&logs);

    let (before, n0) = theta_gain(&pairs, 0, from);
    let (after, n1) = theta_gain(&pairs, from, refused_at);
    let (later, n2) = theta_gain(&pairs, refused_at + 1, unfiltered_from);
    let (filtered, nf) = rate_roughness(&pairs, from, unfiltered_from);
    let (raw, nr) = rate_roughness(&pairs, unfiltered_from, restarted_at);
    println!(
        "rate roughness: {filtered:.4} rad/s per frame with the 20 Hz filter ({nf} frames), \
         {raw:.4} without ({nr})"
    );
    assert!(nf >= 100 && nr >= 100, "too few frames: {nf}, {nr}");
    assert!(
        raw > 1.5 * filtered,
        "the estimator's cutoff 20 -> 0 Hz did not make its rates rougher: {filtered} -> {raw}"
    );
    let (restarted, n3) = theta_gain(&pairs, restarted_at, u64::MAX);
    println!(
        "gain on theta - pi: {before:.2} N m/rad before ({n0} frames), {after:.2} after r = 10 \
         ({n1}), {later:.2} after the refused set ({n2}), {restarted:.2} after a controller \
         restart ({n3})"
    );
    assert!(
        n3 >= 20,
        "too few balance frames after the controller restart: {n3}"
    );
    assert!(
        (restarted - after).abs() < 0.25 * after.abs(),
        "the restarted controller did not keep r = 10: gain {after} -> {restarted} (the rig \
         file's gave {before})"
    );
    assert!(n0 >= 20 && n1 >= 20, "too few balance frames: {n0}, {n1}");
    assert!(
        after.abs() < 0.8 * before.abs(),
        "r 1 -> 10 should lower the balance gain: {before} -> {after}"
    );
    if n2 >= 20 {
        assert!(
            (later - after).abs() < 0.25 * after.abs(),
            "the refused set changed the gain: {after} -> {later}"
        );
    }
}
