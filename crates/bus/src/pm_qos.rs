//! CPU idle-state latency (PM QoS): hold `/dev/cpu_dma_latency` at a bound while the stack runs.
//!
//! Every wake-up of the stack (the frame's bytes at rig-io, then each process down the chain)
//! lands on a CPU that may be in a deep idle state; leaving it costs tens to hundreds of
//! microseconds, on every hop. The kernel's PM QoS interface keeps the CPUs out of idle states
//! whose exit latency exceeds the bound for as long as a file descriptor of
//! `/dev/cpu_dma_latency` that had the bound written to it stays open (Linux
//! `Documentation/power/pm_qos_interface.rst`). cyclictest does the same by default.
//!
//! - [`PmQos::hold`] opens the device and writes the bound (a native-endian `i32`, µs); the
//!   request lasts until the [`PmQos`] is dropped or the process dies, so a killed launcher
//!   leaves nothing behind.
//! - [`current_us`] reads the bound in force (the smallest of every holder's), for reports and
//!   tests.
//! - [`refusal`] words a refusal with the way to grant it.
//!
//! Writing the device needs root (or a udev rule granting it, see [`refusal`]); where it is
//! refused the stack runs as before, only slower per wake-up.

use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

/// The kernel's PM QoS device for the CPU wake-up latency bound.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// An active request: the bound holds while this lives.
#[derive(Debug)]
pub struct PmQos {
    _file: File,
    /// The bound requested, µs.
    pub bound_us: u32,
}

impl PmQos {
    /// Asks that no CPU enter an idle state slower than `bound_us` to leave, until drop.
    pub fn hold(bound_us: u32) -> std::io::Result<PmQos> {
        Self::hold_at(Path::new(DEVICE), bound_us)
    }

    /// [`PmQos::hold`] on another path (tests).
    pub fn hold_at(path: &Path, bound_us: u32) -> std::io::Result<PmQos> {
        let mut file = std::fs::OpenOptions::new().write(true).open(path)?;
        // The kernel takes the value as a binary s32 (or as hex text); the binary form is what
        // cyclictest writes.
        let value = i32::try_from(bound_us).unwrap_or(i32::MAX);
        file.write_all(&value.to_ne_bytes())?;
        Ok(PmQos {
            _file: file,
            bound_us,
        })
    }
}

/// The bound in force now, µs (`PM_QOS_DEFAULT_VALUE`, 2 000 000 000, when nobody holds one);
/// None where the device cannot be read.
pub fn current_us() -> Option<i64> {
    let mut f = File::open(DEVICE).ok()?;
    let mut b = [0u8; 4];
    f.read_exact(&mut b).ok()?;
    Some(i64::from(i32::from_ne_bytes(b)))
}

/// The CPU idle states PM QoS chooses among, as one phrase: the cpuidle driver and each
/// state's exit latency (`/sys/devices/system/cpu`). Without a driver ("none", as on many
/// VMs) the kernel idles with HLT whatever the bound, and holding it changes nothing.
pub fn idle_states() -> String {
    let cpu = Path::new("/sys/devices/system/cpu");
    let read = |p: &Path| {
        std::fs::read_to_string(p)
            .ok()
            .map(|s| s.trim().to_string())
    };
    let driver = read(&cpu.join("cpuidle/current_driver")).unwrap_or_else(|| "unknown".into());
    let mut states = Vec::new();
    for i in 0..16 {
        let dir = cpu.join(format!("cpu0/cpuidle/state{i}"));
        let (Some(name), Some(lat)) = (read(&dir.join("name")), read(&dir.join("latency"))) else {
            break;
        };
        states.push(format!("{name} {lat} µs"));
    }
    if states.is_empty() {
        format!("cpuidle driver {driver}, no idle states to choose from")
    } else {
        format!("cpuidle driver {driver}: {}", states.join(", "))
    }
}

/// One line for a refused request: what failed and how to grant it.
pub fn refusal(err: &std::io::Error) -> String {
    format!(
        "cannot hold {DEVICE} ({err}): every wake-up pays the CPU's idle-state exit. Run as \
         root, or grant your group write access with a udev rule: \
         KERNEL==\"cpu_dma_latency\", GROUP=\"<group>\", MODE=\"0660\" (or set \
         [realtime] pm_qos = false to silence this)"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bound_is_written_as_a_native_s32_and_a_refusal_names_the_device() {
        let dir = std::env::temp_dir().join(format!("rig-pmqos-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cpu_dma_latency");
        std::fs::write(&path, b"").unwrap();
        let held = PmQos::hold_at(&path, 17).unwrap();
        assert_eq!(held.bound_us, 17);
        assert_eq!(std::fs::read(&path).unwrap(), 17i32.to_ne_bytes());
        drop(held);
        let err = PmQos::hold_at(&dir.join("missing/x"), 0).unwrap_err();
        let line = refusal(&err);
        assert!(line.contains(DEVICE) && line.contains("udev"), "{line}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
