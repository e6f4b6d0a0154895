//! Per-cycle latency recording on hdrhistogram, and once-a-second snapshots on
//! `rig/latency/<process>`.
//!
//! The histogram is created with fixed bounds (1 ns … 60 s, 3 significant digits), so recording
//! never resizes and never allocates; values beyond the bound saturate. Snapshots are cumulative
//! since process start: a reader wanting an interval subtracts two of them.

use crate::bus::{Bus, BusError, Pub};
use crate::clock::now_ns;
use crate::msg::{LatencySnapshot, ProcessKind, Text, LATENCY_SNAPSHOT_BYTES};
use crate::topic::latency_service;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use hdrhistogram::Histogram;

/// Highest value a histogram tracks, ns.
pub const LATENCY_MAX_NS: u64 = 60_000_000_000;

/// Snapshot period.
pub const SNAPSHOT_PERIOD_NS: u64 = 1_000_000_000;

/// A histogram for one stage of one process.
pub struct LatencyRecorder {
    stage: Text<32>,
    hist: Histogram<u64>,
    deadline_ns: u64,
    misses: u64,
    t_start_ns: u64,
    serializer: V2Serializer,
    buf: Vec<u8>,
}

impl LatencyRecorder {
    /// `deadline_ns`: values above it count as deadline misses (0 = no deadline).
    pub fn new(stage: &str, deadline_ns: u64) -> Self {
        let hist = Histogram::new_with_bounds(1, LATENCY_MAX_NS, 3)
            .expect("constant histogram bounds are valid");
        // The serializer's scratch buffer grows with the largest value recorded so far: sized
        // here for the largest there can be, not in the loop after the first long stall.
        let mut serializer = V2Serializer::new();
        let mut widest = hist.clone();
        widest.saturating_record(LATENCY_MAX_NS);
        let _ = serializer.serialize(&widest, &mut Vec::new());
        Self {
            stage: Text::new(stage),
            hist,
            deadline_ns,
            misses: 0,
            t_start_ns: now_ns(),
            serializer,
            buf: Vec::with_capacity(LATENCY_SNAPSHOT_BYTES),
        }
    }

    /// Records one cycle's latency. Never allocates.
    #[inline]
    pub fn record(&mut self, latency_ns: u64) {
        self.hist.saturating_record(latency_ns.max(1));
        if self.deadline_ns > 0 && latency_ns > self.deadline_ns {
            self.misses += 1;
        }
    }

    /// Records the time from `t_from_ns` (CLOCK_MONOTONIC) until now; returns it.
    #[inline]
    pub fn record_since(&mut self, t_from_ns: u64) -> u64 {
        let dt = now_ns().saturating_sub(t_from_ns);
        self.record(dt);
        dt
    }

    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    pub fn deadline_misses(&self) -> u64 {
        self.misses
    }

    pub fn stage(&self) -> &str {
        self.stage.as_str()
    }

    /// Fills `out` with a V2 serialisation of the cumulative histogram. If it does not fit (a
    /// very wide spread of values), falls back to a 2-digit copy and says so in the stage name.
    pub fn snapshot_into(&mut self, out: &mut LatencySnapshot) {
        out.t_ns = now_ns();
        out.t_start_ns = self.t_start_ns;
        out.count = self.hist.len();
        out.deadline_misses = self.misses;
        out.pid = std::process::id();
        out.stage = self.stage;
        self.buf.clear();
        let mut ok = self.serializer.serialize(&self.hist, &mut self.buf).is_ok()
            && self.buf.len() <= LATENCY_SNAPSHOT_BYTES;
        if !ok {
            if let Ok(mut coarse) = Histogram::<u64>::new_with_bounds(1, LATENCY_MAX_NS, 2) {
                let _ = coarse.add(&self.hist);
                self.buf.clear();
                ok = self.serializer.serialize(&coarse, &mut self.buf).is_ok()
                    && self.buf.len() <= LATENCY_SNAPSHOT_BYTES;
            }
        }
        if ok {
            out.data[..self.buf.len()].copy_from_slice(&self.buf);
            out.len = self.buf.len() as u32;
        } else {
            out.len = 0;
        }
    }
}

/// Decodes a snapshot's histogram.
pub fn decode_snapshot(s: &LatencySnapshot) -> Result<Histogram<u64>, String> {
    let len = (s.len as usize).min(LATENCY_SNAPSHOT_BYTES);
    if len == 0 {
        return Err(format!(
            "snapshot of {} carries no histogram",
            s.stage.as_str()
        ));
    }
    let mut reader = &s.data[..len];
    Deserializer::new()
        .deserialize(&mut reader)
        .map_err(|e| format!("snapshot of {}: {e:?}", s.stage.as_str()))
}

/// Publishes a process's recorders once a second.
pub struct LatencyReporter {
    publisher: Pub<LatencySnapshot>,
    next_ns: u64,
}

impl LatencyReporter {
    pub fn new(bus: &Bus, process: ProcessKind) -> Result<Self, BusError> {
        Ok(Self {
            publisher: bus.publisher_named::<LatencySnapshot>(&latency_service(process))?,
            next_ns: now_ns() + SNAPSHOT_PERIOD_NS,
        })
    }

    /// Nanoseconds until the next snapshot is due (for a poll timeout).
    pub fn due_in_ns(&self, now: u64) -> u64 {
        self.next_ns.saturating_sub(now)
    }

    /// Publishes every recorder if a second has passed. Cheap when not due.
    pub fn tick(&mut self, now: u64, recorders: &mut [&mut LatencyRecorder]) {
        if now < self.next_ns {
            return;
        }
        self.next_ns = now + SNAPSHOT_PERIOD_NS;
        self.publish(recorders);
    }

    /// Publishes every recorder now.
    pub fn publish(&mut self, recorders: &mut [&mut LatencyRecorder]) {
        for rec in recorders.iter_mut() {
            let _ = self.publisher.send_with(|out| rec.snapshot_into(out));
        }
    }
}

impl Default for LatencySnapshot {
    fn default() -> Self {
        Self {
            t_ns: 0,
            t_start_ns: 0,
            count: 0,
            deadline_misses: 0,
            pid: 0,
            len: 0,
            stage: Text::default(),
            _pad: [0; 6],
            data: [0; LATENCY_SNAPSHOT_BYTES],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshot_round_trip_keeps_percentiles() {
        let mut rec = LatencyRecorder::new("test", 1_000_000);
        for i in 1..=10_000u64 {
            rec.record(i * 1_000);
        }
        rec.record(5_000_000);
        let mut snap = LatencySnapshot::default();
        rec.snapshot_into(&mut snap);
        assert!(snap.len > 0);
        assert_eq!(snap.count, 10_001);
        assert_eq!(snap.deadline_misses, 9_001);
        let h = decode_snapshot(&snap).unwrap();
        assert_eq!(h.len(), 10_001);
        let p50 = h.value_at_quantile(0.5);
        assert!((4_990_000..=5_010_000).contains(&p50), "p50 {p50}");
        assert!(h.max() >= 4_990_000);
    }

    #[test]
    fn wide_spread_still_fits() {
        let mut rec = LatencyRecorder::new("wide", 0);
        let mut v = 1u64;
        while v < LATENCY_MAX_NS {
            rec.record(v);
            v = v * 101 / 100 + 1;
        }
        let mut snap = LatencySnapshot::default();
        rec.snapshot_into(&mut snap);
        assert!(snap.len > 0);
        assert_eq!(decode_snapshot(&snap).unwrap().len(), rec.histogram().len());
    }
}
