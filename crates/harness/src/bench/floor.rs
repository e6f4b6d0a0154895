//! The floor of `rig bench`, and `rig bench-hop`, its relay: three relay processes and the
//! benchmark itself pass one message round 4 bare iceoryx2 hops (publish on hop0, relayed
//! hop0→1→2→3, received on hop3) with the stack's wake-up mechanism (notify + poll on the
//! listener fd) and no work, at the stack's rate.

use hdrhistogram::Histogram;
use rig_bus::msg::{Measurement, Stamp};
use rig_bus::{now_ns, Bus, Instance};
use rig_model::RigFile;
use std::process::ExitCode;
use std::time::Duration;

/// `rig bench-hop` (internal): one relay of the floor.
#[derive(Debug, Clone, clap::Args)]
pub struct HopArgs {
    #[arg(long)]
    from: String,
    #[arg(long)]
    to: String,
}

impl HopArgs {
    /// Relays until SIGTERM or Ctrl-C.
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        relay(instance, &self.from, &self.to)?;
        Ok(ExitCode::SUCCESS)
    }
}

/// Service names of the floor's hops.
fn hop(i: usize) -> String {
    format!("bench/hop{i}")
}

/// The floor's result: the 4-hop latency, and how many measured periods did not complete their
/// 4 hops within `deadline_ns`.
pub(super) struct Floor {
    pub(super) hist: Histogram<u64>,
    pub(super) periods: u64,
    pub(super) missed: u64,
}

/// Three relay processes and this one: publish on hop0, they relay hop0→1→2→3, we receive
/// hop3; records publish→receive over the 4 hops for `seconds` after `warmup_s`.
pub(super) fn floor(
    instance: &Instance,
    rate_hz: f64,
    seconds: f64,
    warmup_s: f64,
    deadline_ns: u64,
) -> Result<Floor, String> {
    let bus = Bus::open(instance, "rig-bench-floor").map_err(|e| e.to_string())?;
    let out = bus
        .publisher_named::<Measurement>(&hop(0))
        .map_err(|e| e.to_string())?;
    let back = bus
        .subscriber_named::<Measurement>(&hop(3), 4)
        .map_err(|e| e.to_string())?;
    let exe = rig_launch::up::bin_dir().join("rig");
    let mut relays = Vec::new();
    for i in 0..3 {
        relays.push(
            std::process::Command::new(&exe)
                .args([
                    "--instance",
                    instance.name(),
                    "bench-hop",
                    "--from",
                    &hop(i),
                    "--to",
                    &hop(i + 1),
                ])
                .spawn()
                .map_err(|e| format!("cannot start the floor relay: {e}"))?,
        );
    }
    // The sender/receiver runs at rig-io's priority, as the stack's end points do.
    let rt = RigFile::default_gymnast().realtime;
    rig_bus::rt::apply_quiet(&rig_bus::rt::RealtimeRequest::new(
        rt.priority_for(rig_model::config::ProcessName::Io),
        &[],
        false,
    ));
    let mut hist =
        Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).map_err(|e| e.to_string())?;
    let period_ns = (1e9 / rate_hz) as u64;
    let t_start = now_ns();
    let t_measure = t_start + (warmup_s.max(1.0) * 1e9) as u64;
    let t_stop = t_measure + (seconds * 1e9) as u64;
    let mut next = t_start;
    let mut seq = 0;
    let (mut periods, mut missed) = (0u64, 0u64);
    while now_ns() < t_stop {
        next += period_ns;
        rig_bus::clock::sleep_until_ns(next);
        seq += 1;
        let t0 = now_ns();
        let measured = t0 >= t_measure;
        let mut on_time = false;
        let _ = out.send(&Measurement {
            stamp: Stamp { seq, t_rx_ns: t0 },
            ..Default::default()
        });
        // Wait for this seq to come round (or the period to end).
        loop {
            let left = (next + period_ns).saturating_sub(now_ns());
            if left == 0 {
                break;
            }
            if rig_bus::poll::wait_readable(&[back.fd()], Duration::from_nanos(left)) != 0 {
                back.clear_events();
                if let Some(m) = back.latest() {
                    if m.stamp.seq == seq {
                        let d = now_ns() - m.stamp.t_rx_ns;
                        on_time = d <= deadline_ns;
                        if measured {
                            hist.saturating_record(d);
                        }
                        break;
                    }
                }
            }
        }
        if measured {
            periods += 1;
            missed += u64::from(!on_time);
        }
    }
    for mut r in relays {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(r.id() as i32, libc::SIGTERM) };
        let _ = r.wait();
    }
    Ok(Floor {
        hist,
        periods,
        missed,
    })
}

/// The floor's relay: receive on `from`, publish the same message on `to`.
fn relay(instance: &Instance, from: &str, to: &str) -> Result<(), String> {
    let shutdown = rig_bus::Shutdown::install();
    let bus = Bus::open(instance, "rig-bench-hop").map_err(|e| e.to_string())?;
    let rx = bus
        .subscriber_named::<Measurement>(from, 4)
        .map_err(|e| e.to_string())?;
    let tx = bus
        .publisher_named::<Measurement>(to)
        .map_err(|e| e.to_string())?;
    let rt = RigFile::default_gymnast().realtime;
    rig_bus::rt::apply(
        "rig-bench-hop",
        &rig_bus::rt::RealtimeRequest::new(
            rt.priority_for(rig_model::config::ProcessName::Estimator),
            &rt.cpu_affinity,
            rt.mlockall,
        ),
    );
    while !shutdown.requested() {
        if rig_bus::poll::wait_readable(&[rx.fd()], Duration::from_millis(100)) != 0 {
            rx.clear_events();
            if let Some(m) = rx.latest() {
                tx.send(&m).map_err(|e| e.to_string())?;
            }
        }
    }
    Ok(())
}
