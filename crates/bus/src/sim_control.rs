//! Sending a fault request to the simulated board (`rig/sim/control`, [`SimControl`]): used by
//! `rig chaos`, `rig sim` and the simulator's tests. `rig-simplant` acts on it (its `control`
//! module says what each action does).

use std::sync::atomic::{AtomicU64, Ordering};

use crate::msg::{sim_action, SimControl};
use crate::{now_ns, Bus};

/// How long [`request`] keeps its publisher after the first send, ms.
pub const REQUEST_LINGER_MS: u64 = 200;
/// How often [`request`] sends the request again meanwhile, ms.
pub const REQUEST_RESEND_MS: u64 = 50;

/// Asks the simulated board of `bus`'s instance to act out `action` ([`sim_action`];
/// `duration_ms` is for [`sim_action::UNPLUG`], clamped by the simulator to 10..=10000 ms, and ignored otherwise). Returns the request's id.
///
/// Nothing answers. The call returns after [`REQUEST_LINGER_MS`]: its publisher must outlive
/// the simulator's receipt (see the body), so it stays that long, sending the same request
/// again every [`REQUEST_RESEND_MS`]; the simulator acts on the first copy, within a few ms
/// of the call, and ignores the others (it acts once per id). A request sent while no
/// `rig-simplant` is subscribed is lost (the service keeps no history), and one sent to a
/// lock-step simulator is refused there. Ids are unique (this process's pid mixed into a
/// strictly increasing CLOCK_MONOTONIC stamp).
pub fn request(bus: &Bus, action: u8, duration_ms: u32) -> crate::Result<u64> {
    if !matches!(
        action,
        sim_action::POWER_CYCLE | sim_action::UNPLUG | sim_action::RESET
    ) {
        return Err(crate::Error::new(format!("unknown sim action {action}")));
    }
    let publisher = bus.publisher::<SimControl>()?;
    let t_ns = now_ns();
    let req = SimControl {
        t_ns,
        id: next_id(t_ns),
        duration_ms,
        action,
        _pad: [0; 3],
    };
    // iceoryx2 loses a sample whose publisher is gone before the subscriber has connected to
    // it (the subscriber maps a new publisher's connection when it next receives). So the
    // publisher stays a while, sending the same request again now and then (the simulator acts
    // once per id): long enough for a simulator stalled by a loaded host.
    let end = t_ns + REQUEST_LINGER_MS * 1_000_000;
    loop {
        publisher.send(&req)?;
        let now = now_ns();
        if now >= end {
            return Ok(req.id);
        }
        std::thread::sleep(std::time::Duration::from_nanos(
            (end - now).min(REQUEST_RESEND_MS * 1_000_000),
        ));
    }
}

/// A fresh request id: unique in this process (strictly increasing stamps), and across
/// processes unless two of them send within the same nanosecond with colliding pid bits.
fn next_id(t_ns: u64) -> u64 {
    static LAST: AtomicU64 = AtomicU64::new(0);
    let mut prev = LAST.load(Ordering::Relaxed);
    let stamp = loop {
        let stamp = t_ns.max(prev + 1);
        match LAST.compare_exchange_weak(prev, stamp, Ordering::Relaxed, Ordering::Relaxed) {
            Ok(_) => break stamp,
            Err(now) => prev = now,
        }
    };
    (stamp ^ (u64::from(std::process::id()) << 40)).max(1)
}

#[cfg(test)]
mod tests {
    #[test]
    fn ids_are_unique() {
        let a = super::next_id(5);
        let b = super::next_id(5);
        let c = super::next_id(3);
        assert!(a != b && b != c && a != c);
    }
}
