//! `rig top` against a whole simulated stack (real processes, real iceoryx2, the simulated
//! gymnast over a pty): the model is fed from the bus, drawn into ratatui's `TestBackend`, and
//! the keys go through `on_key`, the same path as in the terminal. `a` asks "arm? y/n"; `e`
//! e-stops at once, recorded in the instance and checked against the real supervisor.

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use rig::top::{self, Flow, Model};
use rig_bus::msg::{arm_state, operator, Heartbeat, ProcessKind};
use rig_bus::{now_ns, Bus, Instance};
use rig_launch::clean::PrivateInstance;
use rig_launch::stack::StackRun;
use rig_model::RigFile;
use std::time::{Duration, Instant};

fn screen(model: &Model) -> String {
    top::render_text(model, 120, 40)
}

/// Updates the model every 100 ms (as the UI loop does) for `d`.
fn run_for(model: &mut Model, d: Duration) {
    let t0 = Instant::now();
    while t0.elapsed() < d {
        model.update(now_ns());
        std::thread::sleep(Duration::from_millis(100));
    }
    model.update(now_ns());
}

/// Updates until `done` holds for the drawn screen, or fails after `limit` with the screen.
fn until(model: &mut Model, limit: Duration, what: &str, done: impl Fn(&str) -> bool) -> String {
    let t0 = Instant::now();
    loop {
        model.update(now_ns());
        let s = screen(model);
        if done(&s) {
            return s;
        }
        assert!(
            t0.elapsed() < limit,
            "{what} not shown within {limit:?}:\n{s}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The drawn screen `s` shows `text`; else the test fails saying `why`, with the screen.
#[track_caller]
fn assert_shows(s: &str, text: &str, why: &str) {
    assert!(s.contains(text), "{why}:\n{s}");
}

fn key(model: &mut Model, c: char) -> Flow {
    top::on_key(model, KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE))
}

/// The row of process `name` in the processes table says `alive` (name, pid, alive).
fn shown_alive(screen: &str, name: &str) -> bool {
    screen.lines().any(|l| {
        top::words(l)
            .windows(3)
            .any(|w| w[0] == name && w[1].parse::<u32>().is_ok() && w[2] == "alive")
    })
}

/// Removes the instance's e-stop record when dropped, on every path out of the test (the
/// instance's own clean-up leaves it, and with it the runtime directory).
struct ClearEstop(Instance);

impl Drop for ClearEstop {
    fn drop(&mut self) {
        let _ = rig_bus::estop::clear(&self.0);
    }
}

fn measurement_rate_hz(screen: &str) -> f64 {
    let line = screen
        .lines()
        .find(|l| l.contains("rig/measurement"))
        .unwrap_or_else(|| panic!("no rig/measurement row:\n{screen}"));
    let after = line.split("rig/measurement").nth(1).unwrap();
    let mut t = after.split_whitespace();
    let (n, unit) = (t.next().unwrap_or(""), t.next().unwrap_or(""));
    assert_eq!(unit, "Hz", "rate without its unit: {line}");
    n.parse()
        .unwrap_or_else(|_| panic!("no rate number in: {line}"))
}

#[test]
fn top_shows_the_running_stack_and_its_keys_arm_disarm_and_estop() {
    // Locals drop in reverse: the stack stops first, then the bus, then the instance's state.
    let private =
        PrivateInstance::new(&rig_testkit::instance_name("top"), true).expect("private instance");
    let instance = private.instance.clone();
    // The shipped freshness limits are 3 stream periods; this shared VM stalls processes for
    // tens of ms now and then, and a stale-measurement disarm a second after arming would
    // say nothing about the view. Wider limits, as in stack_e2e's tolerant().
    let mut rig = RigFile::default_gymnast();
    rig.safety.stale_measurement_ms = 1000;
    rig.safety.stale_state_ms = 1000;
    rig.timing.heartbeat_timeout_ms = 2000;
    rig.safety.max_consecutive_deadline_misses = 250;
    rig.logging.directory = instance.runtime_dir().join("logs");
    let bus = Bus::open(&instance, "rig-top-test").expect("bus");
    let mut model = Model::new(&bus).expect("model");
    let beats = bus.subscriber::<Heartbeat>(128).expect("heartbeats");
    // Declared before the stack, so it drops after it: the record goes once the stack has
    // stopped, also when an assertion fails.
    let _clear = ClearEstop(instance.clone());
    let stack = StackRun::start(instance.clone(), &rig, &[], vec![], false).expect("stack");

    // Every process alive, then 2.5 s more so the 1 s rate window is full and steady.
    let names: Vec<&str> = ProcessKind::STACK.iter().map(|k| k.binary()).collect();
    until(
        &mut model,
        Duration::from_secs(30),
        "all six processes alive",
        |s| names.iter().all(|n| shown_alive(s, n)),
    );
    run_for(&mut model, Duration::from_millis(2500));
    let s = screen(&model);
    println!("{s}");
    for n in &names {
        assert!(shown_alive(&s, n), "{n} not shown alive:\n{s}");
    }
    assert_shows(&s, "safety state: disarmed", "not disarmed");
    let hz = measurement_rate_hz(&s);
    assert!(
        (200.0..=300.0).contains(&hz),
        "measurement rate {hz} Hz, expected ~250 Hz:\n{s}"
    );
    let meas = s.lines().find(|l| l.contains("rig/measurement")).unwrap();
    assert!(
        meas.contains("θ ") && meas.contains(" rad"),
        "θ not shown in rad: {meas}"
    );
    assert!(s.contains("θ̇ ") && s.contains("rad/s"), "θ̇ not shown:\n{s}");
    assert_shows(&s, "link up", "rig-io's link not up");
    assert_shows(&s, "io/io.loop", "no rig-io latency row");

    assert_shows(&s, "e-stop record: none", "a record before any e-stop");
    assert_shows(&s, "e-stop at rig-io: none", "rig-io's e-stop state");
    // Every process was started once, and rig/lifecycle says so in the table.
    for n in &names {
        let row = s
            .lines()
            .find(|l| l.contains(&format!("│{n} ")))
            .unwrap_or_else(|| panic!("no row for {n}:\n{s}"));
        assert!(
            row.contains(" started ") || row.contains(" restarted "),
            "no lifecycle event for {n}: {row}"
        );
    }

    // a asks first; any key but y cancels, and nothing is sent.
    assert_eq!(key(&mut model, 'a'), Flow::Continue);
    let s = screen(&model);
    assert_shows(&s, "arm? y/n", "no arm question");
    assert!(!model.request_pending());
    assert_eq!(key(&mut model, 'n'), Flow::Continue);
    assert!(!model.request_pending());
    run_for(&mut model, Duration::from_millis(300));
    let s = screen(&model);
    assert!(
        !s.contains("arm? y/n") && s.contains("arm cancelled"),
        "{s}"
    );
    assert_shows(&s, "safety state: disarmed", "armed without y");

    // a, y: the default gymnast starts at θ = 0.19 rad and swings freely, well inside its arm
    // envelope (|θ| ≤ 0.35 rad, rates ≤ 2 rad/s), so the supervisor arms.
    key(&mut model, 'a');
    key(&mut model, 'y');
    assert!(model.request_pending());
    let s = until(&mut model, Duration::from_secs(5), "the arm answer", |s| {
        s.contains("arm: disarmed -> armed")
    });
    println!("{s}");
    assert_shows(&s, "safety state: armed", "not armed");
    run_for(&mut model, Duration::from_secs(1));
    let s = screen(&model);
    println!("{s}");
    assert_shows(&s, "safety state: armed", "not armed");
    assert_shows(&s, "disarmed → armed: operator arm", "no arm transition");
    assert_shows(&s, "armed yes", "actuation not armed");

    key(&mut model, 'd');
    until(&mut model, Duration::from_secs(5), "disarmed", |s| {
        s.contains("disarm: armed -> disarmed") && s.contains("safety state: disarmed")
    });

    // e, at once: the e-stop is recorded and latched (the simulated board in this private
    // instance only).
    assert!(rig_bus::estop::latched(&instance).is_none());
    key(&mut model, 'e');
    assert!(model.estop_pending(), "e did not start the e-stop at once");
    // operator::estop waits up to 1 s for the supervisor, then up to 1 s for rig-io.
    let t0 = Instant::now();
    while model.estop_pending() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the e-stop thread did not finish:\n{}",
            screen(&model)
        );
        std::thread::sleep(Duration::from_millis(50));
        model.update(now_ns());
    }
    let s = screen(&model);
    println!("{s}");
    let outcome = model.note().expect("the e-stop's outcome in the footer");
    let text = outcome.unwrap_or_else(|e| panic!("e-stop did not reach the board: {e}\n{s}"));
    assert!(text.starts_with("e-stop: e-stop recorded in "), "{text}");
    assert!(
        text.contains("supervisor: disarmed -> e-stopped: e-stop"),
        "supervisor's answer: {text}"
    );
    assert!(
        text.contains("board: X "),
        "the board was not reached: {text}"
    );
    let s = until(&mut model, Duration::from_secs(3), "e-stopped", |s| {
        s.contains("safety state: e-stopped")
    });
    // The real supervisor: its heartbeat and its answer to a query say e-stopped.
    let t0 = Instant::now();
    let mut state = None;
    loop {
        beats.drain(|b| {
            if b.process == ProcessKind::Supervisor as u8 {
                state = Some(b.state);
            }
        });
        if state == Some(arm_state::ESTOPPED) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "supervisor heartbeat state {state:?}, not e-stopped"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let answer = rig_launch::operator::request(&bus, operator::QUERY, Duration::from_secs(2))
        .expect("supervisor answers a query");
    assert!(answer.starts_with("e-stopped -> e-stopped"), "{answer}");
    // The durable record, and the safety panel showing it with rig-io's state.
    let record = rig_bus::estop::latched(&instance).expect("the e-stop record");
    assert!(record.contains("rig estop"), "{record}");
    assert!(rig_bus::estop::path(&instance).exists());
    assert!(s.contains("safety state: e-stopped"));
    let s = until(
        &mut model,
        Duration::from_secs(3),
        "the e-stop panel",
        |s| s.contains("e-stop record: LATCHED") && s.contains("e-stop at rig-io: X "),
    );
    println!("{s}");
    assert!(s.contains("E-STOP RECORDED"), "{s}");
    // While e-stopped, a and y are refused by the supervisor, not sent around it.
    key(&mut model, 'a');
    key(&mut model, 'y');
    let s = until(&mut model, Duration::from_secs(5), "the refused arm", |s| {
        s.contains("arm: refused")
    });
    assert!(s.contains("safety state: e-stopped"), "{s}");
    assert_eq!(key(&mut model, 'q'), Flow::Quit);
    drop(stack);
    assert!(rig_bus::estop::clear(&instance).expect("clear the record"));
}
