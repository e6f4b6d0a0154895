//! What travels from the wake-up thread to the writer thread.
//!
//! The queue is a `std::sync::mpsc::sync_channel` with a fixed capacity: its slots are
//! allocated once when it is made, `try_send` never blocks and never allocates, and a full
//! queue hands the item back, so the wake-up thread counts it as dropped and moves on.
//! Latency snapshots (12 KiB each) travel boxed; the boxes come from a fixed pool that the
//! writer hands back after use, so the wake-up thread allocates nothing there either.

use rig_bus::msg::*;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};

/// Default queue capacity: ~30 s of every control topic at 250 Hz.
pub const QUEUE_CAPACITY: usize = 32 * 1024;

/// Boxes for latency snapshots in flight.
pub const LATENCY_POOL: usize = 48;

/// Processes whose `rig/latency/<process>` the logger records, in channel order.
pub const LATENCY_PROCESSES: [ProcessKind; 6] = ProcessKind::STACK;

/// One message taken off the bus.
pub enum Item {
    Measurement(Measurement),
    State(State),
    Command(Command),
    Actuation(Actuation),
    Safety(SafetyEvent),
    Operator(OperatorRequest),
    Truth(Truth),
    Heartbeat(Heartbeat),
    IoStatus(IoStatus),
    Lifecycle(Lifecycle),
    /// Run-time parameter answers and changes (`rig/params`).
    Params(ParamEvent),
    /// Index into [`LATENCY_PROCESSES`], and the snapshot.
    Latency(u8, Box<LatencySnapshot>),
}

impl Item {
    /// `t_rx_ns` of the measurement it descends from, for stamped messages.
    pub fn t_rx_ns(&self) -> Option<u64> {
        match self {
            Item::Measurement(m) => Some(m.stamp.t_rx_ns),
            Item::State(m) => Some(m.stamp.t_rx_ns),
            Item::Command(m) => Some(m.stamp.t_rx_ns),
            Item::Actuation(m) => Some(m.stamp.t_rx_ns),
            _ => None,
        }
    }
}

/// An item with the CLOCK_MONOTONIC time (ns) the wake-up thread took it.
pub struct Queued {
    pub rx_ns: u64,
    pub item: Item,
}

/// The wake-up thread's end.
pub struct Producer {
    tx: SyncSender<Queued>,
    pool_rx: Receiver<Box<LatencySnapshot>>,
    pool_tx: SyncSender<Box<LatencySnapshot>>,
    /// Items not queued because the queue was full (or no snapshot box was free).
    pub dropped: u64,
    /// Items queued.
    pub queued: u64,
}

/// The writer thread's end.
pub struct Consumer {
    pub rx: Receiver<Queued>,
    pool_tx: SyncSender<Box<LatencySnapshot>>,
}

/// Makes a queue of `capacity` items, and the pool of snapshot boxes (allocated here, once).
pub fn queue(capacity: usize) -> (Producer, Consumer) {
    let (tx, rx) = sync_channel(capacity.max(1));
    let (pool_tx, pool_rx) = sync_channel(LATENCY_POOL);
    for _ in 0..LATENCY_POOL {
        let _ = pool_tx.try_send(Box::new(LatencySnapshot::default()));
    }
    (
        Producer {
            tx,
            pool_rx,
            pool_tx: pool_tx.clone(),
            dropped: 0,
            queued: 0,
        },
        Consumer { rx, pool_tx },
    )
}

impl Producer {
    /// Queues `item` without blocking; counts it as dropped if the queue is full.
    #[inline]
    pub fn push(&mut self, rx_ns: u64, item: Item) -> bool {
        match self.tx.try_send(Queued { rx_ns, item }) {
            Ok(()) => {
                self.queued += 1;
                true
            }
            Err(TrySendError::Full(q)) | Err(TrySendError::Disconnected(q)) => {
                self.dropped += 1;
                if let Item::Latency(_, b) = q.item {
                    let _ = self.pool_tx.try_send(b);
                }
                false
            }
        }
    }

    /// Queues a copy of a latency snapshot in a pooled box.
    pub fn push_latency(&mut self, rx_ns: u64, process: u8, s: &LatencySnapshot) -> bool {
        match self.pool_rx.try_recv() {
            Ok(mut b) => {
                *b = *s;
                self.push(rx_ns, Item::Latency(process, b))
            }
            Err(_) => {
                self.dropped += 1;
                false
            }
        }
    }
}

impl Consumer {
    /// Hands a snapshot box back to the pool after writing.
    pub fn recycle(&self, q: Queued) {
        if let Item::Latency(_, b) = q.item {
            let _ = self.pool_tx.try_send(b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_queue_drops_and_counts_without_blocking() {
        let (mut p, c) = queue(4);
        for i in 0..10u64 {
            p.push(i, Item::Measurement(Measurement::default()));
        }
        assert_eq!(p.queued, 4);
        assert_eq!(p.dropped, 6);
        assert_eq!(c.rx.try_iter().count(), 4);
    }

    #[test]
    fn latency_boxes_are_recycled() {
        let (mut p, c) = queue(LATENCY_POOL * 4);
        let s = LatencySnapshot::default();
        for round in 0..3 {
            for _ in 0..LATENCY_POOL {
                assert!(p.push_latency(1, 0, &s), "round {round}");
            }
            assert!(!p.push_latency(1, 0, &s), "pool exhausted");
            for q in c.rx.try_iter() {
                c.recycle(q);
            }
        }
    }
}
