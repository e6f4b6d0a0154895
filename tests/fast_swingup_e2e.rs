//! The trajectory swing-up (issue 22) through the whole stack, lock-step, board sensors and
//! the simulator's friction (`rig scenario gymnast-fast-swingup` on a few starts). From
//! hanging rest the energy law does nothing at all (no swing to pump), so a balance from
//! there is the planner's and the tracker's; the pushes may balance on the energy law after
//! a fallback, which the test allows (captured is the requirement), but every start must be
//! balanced within the torque limit.

use rig_harness::scenario::fast_swingup;
use rig_harness::scenario::ScenarioOptions;
use std::sync::Mutex;

static ONE_STACK: Mutex<()> = Mutex::new(());

#[test]
fn trajectory_swingup_balances_from_rest_and_from_pushes() {
    let _g = ONE_STACK.lock().unwrap_or_else(|e| e.into_inner());
    let opts = ScenarioOptions::default();
    let rest = fast_swingup::one(&opts, [0.0; 4], "fastrest").expect("run");
    println!("hanging rest: {rest:?}");
    let t = rest.balanced_s.expect("balanced from hanging rest");
    // The target is 2.6 s; 2.49 s measured (docs/CONTROL.md): a little margin.
    assert!(t <= 3.0, "balanced at {t:.2} s");
    assert!(rest.passed, "{rest:?}");
    for start in [[0.0, 0.0, 0.5, 0.0], [-0.2, 0.0, 0.0, 0.0]] {
        let o = fast_swingup::one(&opts, start, "fastpush").expect("run");
        println!("{start:?}: {o:?}");
        assert!(o.passed, "{start:?}: {o:?}");
    }
}
