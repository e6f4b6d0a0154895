//! `[sensors]`: calibration of the board's three channels.

use serde::{Deserialize, Serialize};

use super::Checker;
use crate::calibration::{CurrentSenseCalibration, EncoderCalibration, PotCalibration};

/// `[sensors]`: calibration of the board's three channels, plus simulation noise seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorsConfig {
    /// `[sensors.passive_pot]`: potentiometer on θ (gymnast) / q1 (IWIP), `theta_raw`.
    pub passive_pot: PotCalibration,
    /// `[sensors.active_encoder]`: encoder on φ (gymnast) / q2 (IWIP), `phi_raw`.
    pub active_encoder: EncoderCalibration,
    /// `[sensors.current]`: motor current sense, `tau_raw`.
    pub current: CurrentSenseCalibration,
    /// Simulation only: seed of the sensor-noise generator.
    #[serde(default)]
    pub noise_seed: u64,
}

impl SensorsConfig {
    pub(super) fn check(&self, v: &mut Checker) {
        let s = self;
        let pc = s.passive_pot.counts_per_rev;
        v.urange("sensors.passive_pot.counts_per_rev", pc as u64, 16, 4096);
        let z = s.passive_pot.zero_offset_counts;
        if !(z.is_finite() && z >= 0.0 && z < pc as f64) {
            v.err(
                "sensors.passive_pot.zero_offset_counts",
                format!("must be >= 0 and < sensors.passive_pot.counts_per_rev ({pc}), got {z}"),
            );
        }
        v.sign("sensors.passive_pot.sign", s.passive_pot.sign);
        v.range(
            "sensors.passive_pot.noise_std_counts",
            s.passive_pot.noise_std_counts,
            0.0,
            100.0,
        );
        v.urange(
            "sensors.active_encoder.edges_per_rev",
            s.active_encoder.edges_per_rev as u64,
            4,
            1 << 24,
        );
        v.sign("sensors.active_encoder.sign", s.active_encoder.sign);
        v.range(
            "sensors.current.offset_counts",
            s.current.offset_counts,
            0.0,
            4095.0,
        );
        v.pos_max("sensors.current.nm_per_count", s.current.nm_per_count, 1.0);
        v.range(
            "sensors.current.noise_std_counts",
            s.current.noise_std_counts,
            0.0,
            100.0,
        );
    }
}
