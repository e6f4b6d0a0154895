//! Shared helpers of the end-to-end tests that the test kit (`rig_testkit`: binaries, child
//! processes, instance names) does not have.
#![allow(dead_code)]

use std::time::{Duration, Instant};

/// Polls `f` every 5 ms until it returns Some or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}
