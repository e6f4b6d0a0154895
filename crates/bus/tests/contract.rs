//! The contract every process depends on, on real iceoryx2 services (shared memory, events):
//! what a subscriber gets — in order, the newest kept when it falls behind, nothing from
//! another instance —, when its fd is readable, what a late subscriber is handed, and that a
//! publisher never blocks. The processes' loops are written against exactly these promises
//! (`crates/bus/src/bus.rs`).

use rig_bus::msg::{Measurement, SafetyEvent, Stamp};
use rig_bus::poll::wait_readable;
use rig_bus::{Bus, Instance};
use std::time::Duration;

fn bus(tag: &str) -> Bus {
    let name = rig_testkit::instance_name(&format!("c{tag}"));
    Bus::open(&Instance::new(&name).unwrap(), "rig-bus-contract").unwrap()
}

fn m(seq: u64) -> Measurement {
    Measurement {
        stamp: Stamp { seq, t_rx_ns: seq },
        theta: seq as f64,
        ..Default::default()
    }
}

const NO_WAIT: Duration = Duration::ZERO;

#[test]
fn a_subscriber_gets_every_sample_in_order_and_the_newest_when_behind() {
    let b = bus("order");
    let sub = b.subscriber::<Measurement>(8).unwrap();
    let publ = b.publisher::<Measurement>().unwrap();
    // Within its buffer: all, oldest first.
    for seq in 1..=5 {
        publ.send(&m(seq)).unwrap();
    }
    let mut got = Vec::new();
    assert_eq!(sub.drain(|x| got.push(x.stamp.seq)), 5);
    assert_eq!(got, [1, 2, 3, 4, 5]);
    assert_eq!(sub.drain(|_| ()), 0, "a sample handed out twice");
    // Behind by more than its buffer: the publisher does not block, and the subscriber keeps
    // the newest 8 (safe overflow drops the oldest), still in order.
    for seq in 6..=105 {
        publ.send(&m(seq)).unwrap();
    }
    let mut got = Vec::new();
    sub.drain(|x| got.push(x.stamp.seq));
    assert_eq!(got, (98..=105).collect::<Vec<_>>());
    // latest: the newest, every unread one consumed; latest_counted says how many.
    for seq in 106..=110 {
        publ.send(&m(seq)).unwrap();
    }
    assert_eq!(
        sub.latest_counted().map(|(x, n)| (x.stamp.seq, n)),
        Some((110, 5))
    );
    assert_eq!(sub.latest().map(|x| x.stamp.seq), None);
    publ.send(&m(111)).unwrap();
    let x = sub.latest().unwrap();
    assert_eq!((x.stamp.seq, x.theta), (111, 111.0), "payload copied whole");
}

#[test]
fn the_fd_is_readable_after_a_send_until_the_events_are_cleared() {
    let b = bus("fd");
    let sub = b.subscriber::<Measurement>(4).unwrap();
    let publ = b.publisher::<Measurement>().unwrap();
    sub.clear_events();
    assert_eq!(
        wait_readable(&[sub.fd()], NO_WAIT),
        0,
        "readable before any send"
    );
    publ.send(&m(1)).unwrap();
    assert_eq!(
        wait_readable(&[sub.fd()], Duration::from_secs(1)),
        1,
        "a send does not wake the subscriber"
    );
    // Readable until cleared, whether or not the sample was taken.
    assert_eq!(sub.latest().map(|x| x.stamp.seq), Some(1));
    assert_eq!(wait_readable(&[sub.fd()], NO_WAIT), 1);
    sub.clear_events();
    assert_eq!(
        wait_readable(&[sub.fd()], NO_WAIT),
        0,
        "still readable after clear"
    );
    // Several sends, one clear: one wake-up's worth, and every sample there.
    for seq in 2..=4 {
        publ.send(&m(seq)).unwrap();
    }
    assert_eq!(wait_readable(&[sub.fd()], NO_WAIT), 1);
    sub.clear_events();
    assert_eq!(sub.drain(|_| ()), 3);
    // The bit of the fd that is ready, among several.
    let other = b.subscriber::<SafetyEvent>(4).unwrap();
    other.clear_events();
    publ.send(&m(5)).unwrap();
    assert_eq!(
        wait_readable(&[other.fd(), sub.fd()], Duration::from_secs(1)),
        0b10
    );
}

#[test]
fn a_late_subscriber_gets_the_history_and_nothing_crosses_instances() {
    let b = bus("hist");
    // rig/safety keeps a history of 4: a supervisor's recent transitions reach a `rig status`
    // that starts later.
    let publ = b.publisher::<SafetyEvent>().unwrap();
    for id in 1..=6u64 {
        publ.send(&SafetyEvent {
            request_id: id,
            ..Default::default()
        })
        .unwrap();
    }
    let late = b.subscriber::<SafetyEvent>(16).unwrap();
    publ.update_connections();
    let mut got = Vec::new();
    late.drain(|e| got.push(e.request_id));
    assert_eq!(got, [3, 4, 5, 6], "history of a late subscriber");
    // rig/measurement keeps none: a late subscriber starts from the next sample.
    let mp = b.publisher::<Measurement>().unwrap();
    mp.send(&m(1)).unwrap();
    let ms = b.subscriber::<Measurement>(4).unwrap();
    mp.update_connections();
    assert_eq!(ms.latest().map(|x| x.stamp.seq), None);
    mp.send(&m(2)).unwrap();
    assert_eq!(ms.latest().map(|x| x.stamp.seq), Some(2));
    // Another instance, same topic: nothing from here.
    let other = bus("hist2");
    let os = other.subscriber::<Measurement>(4).unwrap();
    mp.send(&m(3)).unwrap();
    assert_eq!(os.latest().map(|x| x.stamp.seq), None, "crossed instances");
}
