//! The bus's per-message operations do not allocate: a send (loan, write, send, notify), a
//! receive (`latest`, `drain`), clearing a listener's events and a wait on fds. Every process's
//! loop does each of these once per frame. The one exception is iceoryx2's own: one small
//! allocation per loaned sample, counted apart (`rig_bus::alloc`); this test pins it at one
//! per send, so a change in iceoryx2 either way shows here. Counted with the process-wide counting allocator
//! the processes install (`rig_bus::alloc::Counting`), on real iceoryx2 services; only this
//! test's own thread is counted.

use rig_bus::msg::{Measurement, Stamp};
use rig_bus::poll::wait_readable;
use rig_bus::{Bus, Instance};
use std::time::Duration;

#[global_allocator]
static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;

fn count() -> u64 {
    rig_bus::alloc::allocations().expect("the counting allocator is installed")
}

const N: u64 = 1000;

#[test]
fn sending_receiving_and_waiting_do_not_allocate() {
    rig_bus::alloc::count_this_thread();
    let name = rig_testkit::instance_name("na");
    let bus = Bus::open(&Instance::new(&name).unwrap(), "rig-bus-no-alloc").unwrap();
    let sub = bus.subscriber::<Measurement>(4).unwrap();
    let publ = bus.publisher::<Measurement>().unwrap();
    let m = |seq| Measurement {
        stamp: Stamp { seq, t_rx_ns: seq },
        ..Default::default()
    };
    // Warm-up: connections made, first-use buffers in place.
    for seq in 1..=10 {
        publ.send(&m(seq)).unwrap();
        sub.clear_events();
        sub.latest();
    }
    let mut per_op = Vec::new();
    let mut loans = Vec::new();
    let mut measure = |what: &str, f: &mut dyn FnMut(u64)| {
        let (before, loans_before) = (count(), rig_bus::alloc::loan_allocations());
        for i in 0..N {
            f(i);
        }
        let n = count() - before;
        per_op.push(format!("{what}: {n} in {N}"));
        loans.push(rig_bus::alloc::loan_allocations() - loans_before);
        n
    };
    let mut total = 0;
    total += measure("send", &mut |i| publ.send(&m(100 + i)).unwrap());
    total += measure("clear_events", &mut |_| sub.clear_events());
    total += measure("send + latest", &mut |i| {
        publ.send(&m(5000 + i)).unwrap();
        sub.latest();
    });
    total += measure("send + drain", &mut |i| {
        publ.send(&m(9000 + i)).unwrap();
        sub.drain(|_| ());
    });
    total += measure("wait_readable", &mut |_| {
        wait_readable(&[sub.fd()], Duration::ZERO);
    });
    println!("{per_op:?}; iceoryx2's loans: {loans:?}");
    assert_eq!(total, 0, "allocations: {per_op:?}");
    // send, clear_events, send + latest, send + drain, wait: iceoryx2's one per loan.
    assert_eq!(
        loans,
        [N, 0, N, N, 0],
        "iceoryx2's allocations per loan changed"
    );
}

/// A latency recorder's per-cycle record and its once-a-second snapshot do not allocate, also
/// when a stall brings a value far beyond any before (the serializer's buffer is sized at
/// construction).
#[test]
fn latency_records_and_snapshots_do_not_allocate_after_a_stall() {
    rig_bus::alloc::count_this_thread();
    let mut rec = rig_bus::latency::LatencyRecorder::new("test", 2_500_000);
    let mut snap = Box::<rig_bus::msg::LatencySnapshot>::default();
    for i in 0..100 {
        rec.record(50_000 + i);
    }
    rec.snapshot_into(&mut snap);
    let before = count();
    for i in 0..1000 {
        rec.record(60_000 + i);
    }
    rec.snapshot_into(&mut snap);
    // A 0.3 s stall, then a 5 s one: new maxima.
    rec.record(300_000_000);
    rec.snapshot_into(&mut snap);
    rec.record(5_000_000_000);
    rec.snapshot_into(&mut snap);
    assert_eq!(count() - before, 0, "allocations in record/snapshot");
    assert!(snap.len > 0, "the snapshot holds no histogram");
}
