//! Measures what the logger's encoding costs per message: JSON size, JSON encoding time, and
//! the whole writer path (JSON + MCAP record + zstd chunk) in time and bytes on disk, for the
//! two busiest topics, against the raw struct size (what CDR or protobuf would roughly need).
//!
//! `cargo run -p rig-record --example encoding_cost [N]` (add `--release` for release numbers).

use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions};
use rig_bus::msg::*;
use rig_record::schema::{JsonWriter, Logged, SchemaBuilder};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

/// Times `n` messages of frames 1, 2, … made by `make(stamp, x)`: the frame's stamp (received
/// 4 ms apart, from 1000 s on) and its time `x` (s, from the start), to vary the values with.
fn bench<T: Logged + Default>(name: &str, n: usize, make: impl Fn(Stamp, f64) -> T) {
    let msgs: Vec<T> = (1..=n as u64)
        .map(|seq| {
            let stamp = Stamp {
                seq,
                t_rx_ns: 1_000_000_000_000 + seq * 4_000_123,
            };
            make(stamp, seq as f64 * 0.004)
        })
        .collect();
    let mut buf = Vec::with_capacity(4096);
    // JSON alone.
    let t = Instant::now();
    let mut json_bytes = 0usize;
    for m in &msgs {
        JsonWriter::write(m, &mut buf);
        json_bytes += buf.len();
        black_box(&buf);
    }
    let json_ns = t.elapsed().as_nanos() as f64 / n as f64;
    // The writer path, into memory (no disk time).
    let mut w = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .create(std::io::Cursor::new(Vec::with_capacity(n * 128)))
        .unwrap();
    let schema = w
        .add_schema(T::SCHEMA, "jsonschema", &SchemaBuilder::schema_of::<T>())
        .unwrap();
    let ch = w
        .add_channel(schema, "/x", "json", &BTreeMap::new())
        .unwrap();
    let t = Instant::now();
    for (i, m) in msgs.iter().enumerate() {
        JsonWriter::write(m, &mut buf);
        let header = MessageHeader {
            channel_id: ch,
            sequence: i as u32,
            log_time: i as u64 * 4_000_000,
            publish_time: i as u64 * 4_000_000,
        };
        w.write_to_known_channel(&header, &buf).unwrap();
        if i % 250 == 249 {
            w.flush().unwrap(); // a chunk per second at 250 Hz, like flush_ms = 1000
        }
    }
    w.finish().unwrap();
    let path_ns = t.elapsed().as_nanos() as f64 / n as f64;
    let file = w.into_inner().into_inner();
    println!(
        "{name:<12} struct {:>4} B | JSON {:>5.0} B, {:>6.0} ns | JSON+MCAP+zstd {:>6.0} ns, {:>5.1} B/msg on disk",
        std::mem::size_of::<T>(),
        json_bytes as f64 / n as f64,
        json_ns,
        path_ns,
        file.len() as f64 / n as f64
    );
}

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(100_000);
    println!("{n} messages each, chunks closed every 250 messages");
    bench("measurement", n, |stamp, x| Measurement {
        stamp,
        t_board_s: x,
        theta: 1.3 * (2.0 * x).sin() + 0.0001 * ((stamp.seq * 7919) % 13) as f64,
        phi: 0.7 * (3.1 * x).cos(),
        tau_measured: 0.1 * (5.0 * x).sin(),
        t_board_ms: (stamp.seq * 4) as u32,
        theta_raw: (2048.0 + 1000.0 * (2.0 * x).sin()) as u16,
        tau_raw: 2048,
        phi_raw: (1000.0 * (3.1 * x).cos()) as i32,
        ..Default::default()
    });
    bench("state", n, |stamp, x| State {
        stamp,
        t_board_s: x,
        theta: 1.3 * (2.0 * x).sin(),
        phi: 0.7 * (3.1 * x).cos(),
        theta_dot: 2.6 * (2.0 * x).cos(),
        phi_dot: -2.17 * (3.1 * x).sin(),
        theta_ddot: f64::NAN,
        phi_ddot: f64::NAN,
        estimator: 1,
        valid: 1,
        ..Default::default()
    });
    bench("command", n, |stamp, x| Command {
        stamp,
        tau_request: 2.5 * (7.0 * x).sin(),
        signals: [x.sin(), x.cos(), 0.0, 0.0, 0.0, 0.0],
        mode: 1,
        ..Default::default()
    });
    bench("actuation", n, |stamp, _| Actuation {
        stamp,
        tau: 2.0 * (stamp.seq as f64 * 0.028).sin(),
        armed: 1,
        ..Default::default()
    });
}
