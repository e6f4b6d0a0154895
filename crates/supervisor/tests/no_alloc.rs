//! The per-cycle path of the state machine does not allocate.
//!
//! The stack's counting global allocator (`rig_bus::alloc`, as the processes install it)
//! counts the allocations this test's thread makes while the machine is driven frame by
//! frame: armed, with commands inside the limit and far past it (limited every frame);
//! through arm → fault → disarm transitions, one per frame pair (a non-finite command, a stall
//! flag, missed commands); and in the situations that re-check or refuse every cycle:
//! disarmed with `auto_rearm` on and a refusal standing (missed commands, a silent controller,
//! the plant outside the arm envelope, stale data), and the IWIP held against its mechanical
//! stop while disarmed. Only the test's own thread is counted, so the harness's threads and
//! the other test cannot disturb the count.

mod common {
    pub use rig_supervisor::machine::Supervisor;
    pub mod feed;
}

use common::feed::{self, MS};
use rig_bus::msg::{arm_state, operator, reason, ProcessKind, SafetyEvent};
use rig_model::RigFile;
use rig_supervisor::machine::{Limits, Supervisor};

#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

/// Runs `f` `N` times and fails if this thread allocated meanwhile.
fn assert_no_allocations(what: &str, mut f: impl FnMut()) {
    rig_bus::alloc::count_this_thread();
    let count = || rig_bus::alloc::allocations().expect("the counting allocator is installed");
    let before = count();
    for _ in 0..N {
        f();
    }
    let n = count() - before;
    assert_eq!(n, 0, "{n} allocations in {N} {what}");
}

/// A hand-driven stack around the machine; nothing in its per-frame methods allocates.
struct Stack {
    sup: Supervisor,
    seq: u64,
    now: u64,
    theta: f64,
    last_event: SafetyEvent,
    last_tau: f64,
}

impl Stack {
    fn new(rig: &RigFile) -> Self {
        let mut limits = Limits::from_rig(rig);
        limits.auto_rearm = true;
        Self {
            sup: Supervisor::new(limits),
            seq: 0,
            now: 1_000 * MS,
            theta: 0.0,
            last_event: SafetyEvent::default(),
            last_tau: 0.0,
        }
    }
    /// On `rig`, after one frame with every process beating, armed by the operator.
    fn armed(rig: &RigFile) -> Self {
        let mut s = Self::new(rig);
        s.frame(&ALL, true, true);
        let a = s.arm(1);
        assert_eq!(a.refused, 0, "arm refused: {}", a.detail.as_str());
        s
    }
    fn beat(&mut self, kind: ProcessKind) {
        feed::beat(&mut self.sup, kind, 100 + kind as u32, self.now);
    }
    fn drain(&mut self) {
        if let Some(a) = self.sup.take_actuation() {
            self.last_tau = a.tau;
        }
        let mut last = self.last_event;
        self.sup.drain_events(|e| last = *e);
        self.last_event = last;
    }
    /// One frame (4 ms): heartbeats of `beating`, measurement, state if `state`, command of
    /// 0 N·m if `command`, tick.
    fn frame(&mut self, beating: &[ProcessKind], state: bool, command: bool) {
        self.frame_with(beating, state, command.then_some(0.0), 0);
    }
    /// One frame whose command (if any) asks for `tau` N·m with `flags`.
    fn frame_with(&mut self, beating: &[ProcessKind], state: bool, tau: Option<f64>, flags: u8) {
        self.now += 4 * MS;
        self.seq += 1;
        for &k in beating {
            self.beat(k);
        }
        let stamp = feed::measurement(&mut self.sup, self.seq, self.now, self.theta, 0, 0);
        let command = tau.map(|tau| (tau, flags));
        feed::rest_of_frame(&mut self.sup, stamp, self.theta, state, command);
        self.drain();
    }
    fn arm(&mut self, id: u64) -> SafetyEvent {
        self.request(operator::ARM, id)
    }
    fn request(&mut self, request: u8, id: u64) -> SafetyEvent {
        feed::request(&mut self.sup, request, id, self.now);
        self.drain();
        self.last_event
    }
}

const ALL: [ProcessKind; 3] = [
    ProcessKind::Io,
    ProcessKind::Estimator,
    ProcessKind::Controller,
];
const NO_CONTROLLER: [ProcessKind; 2] = [ProcessKind::Io, ProcessKind::Estimator];
const N: usize = 500;

#[test]
fn armed_frames_limiting_and_fault_transitions_do_not_allocate() {
    let mut s = Stack::armed(&RigFile::default_gymnast());
    let limit = RigFile::default_gymnast().safety.torque_limit_nm;

    // 1. Armed, commands inside the limit, of both signs.
    let mut k = 0.0f64;
    assert_no_allocations("armed frames", || {
        k += 1.0;
        s.frame_with(&ALL, true, Some(0.5 * limit * k.sin()), 0);
    });
    assert_eq!(s.sup.state(), arm_state::ARMED);

    // 2. Armed, every command far past the limit: limited each frame.
    let mut sign = 1.0;
    assert_no_allocations("limited frames", || {
        sign = -sign;
        s.frame_with(&ALL, true, Some(sign * 10.0 * limit), 0);
    });
    assert_eq!(s.sup.state(), arm_state::ARMED);
    assert_eq!(s.last_tau.abs(), limit, "not limited");

    // 3. Arm, then a fault, again and again: a disarm (and its event) every other frame, each
    // of the kinds an operator may re-arm after.
    let mut id = 10;
    let mut i = 0;
    assert_no_allocations("arm/fault cycles", || {
        i += 1;
        id += 1;
        let a = s.arm(id);
        assert_eq!(a.refused, 0);
        match i % 3 {
            0 => s.frame_with(&ALL, true, Some(f64::NAN), 0),
            1 => s.frame_with(&ALL, true, Some(0.0), rig_bus::msg::output_flags::STALLED),
            _ => {
                // An operator disarm, then the frames that follow it.
                s.request(operator::DISARM, id + 100_000);
                s.frame_with(&ALL, true, Some(0.0), 0);
            }
        }
        assert_ne!(s.sup.state(), arm_state::ARMED);
        s.frame(&ALL, true, true);
    });
}

#[test]
fn per_cycle_path_does_not_allocate() {
    // Arm the gymnast, then let its controller go quiet: it disarms and, with auto_rearm and
    // the operator's intent standing, re-checks arming on every tick from then on.
    let mut s = Stack::armed(&RigFile::default_gymnast());
    for _ in 0..6 {
        s.frame(&ALL, true, false);
    }
    assert_eq!(s.sup.state(), arm_state::DISARMED);
    assert_eq!(s.sup.last_reason(), reason::CONTROLLER_LOST);

    // 1. Commands keep missing: every frame misses, every tick refuses for the misses.
    assert_no_allocations("frames while commands miss", || {
        s.frame(&ALL, true, false);
    });
    assert_eq!(s.sup.state(), arm_state::DISARMED);

    // 2. The controller's heartbeat stops as well (it died): once it is older than the
    // timeout (100 ms, 25 frames), refused for a lost controller.
    for _ in 0..30 {
        s.frame(&NO_CONTROLLER, true, false);
    }
    assert_no_allocations("frames without a controller heartbeat", || {
        s.frame(&NO_CONTROLLER, true, false);
    });
    assert_eq!(s.sup.state(), arm_state::DISARMED);

    // 3. All alive, but the plant is outside the arm envelope.
    s.theta = 1.5;
    assert_no_allocations("frames outside the envelope", || {
        s.frame(&ALL, true, true);
    });
    assert_eq!(s.sup.state(), arm_state::DISARMED);

    // 4. No frames at all: ticks alone, with the measurement going stale.
    assert_no_allocations("ticks with stale data", || {
        s.now += 4 * MS;
        s.sup.tick(s.now);
        s.drain();
    });
    assert_eq!(s.sup.state(), arm_state::DISARMED);

    // Conditions restored: it re-arms by itself (so the ticks above really were refusals).
    s.theta = 0.0;
    s.frame(&ALL, true, true);
    assert_eq!(s.sup.state(), arm_state::ARMED);
    assert_eq!(s.sup.last_reason(), reason::AUTO_REARM);

    // 5. The IWIP held at its mechanical stop while disarmed: every measurement trips.
    let mut s = Stack::new(&RigFile::default_iwip());
    s.theta = 0.19;
    s.frame(&ALL, true, true);
    assert_no_allocations("frames against the mechanical stop", || {
        s.frame(&ALL, true, true);
    });
    assert_eq!(s.sup.state(), arm_state::DISARMED);
}
