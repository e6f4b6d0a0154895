//! The board's sensors: true state → raw counts as the real board reports them.
//!
//! One model, used by the simulated board (`rig-simplant`) and by the in-process closed loop
//! ([`crate::closed_loop`]): for the same state, motor torque and seed both produce the same
//! counts (tested in `crates/simplant/tests/physics_sensors.rs`). The counts ⇄ SI calibration is
//! `rig_model::calibration` (shared with `rig-io`); this file adds what only a simulated board
//! needs: quantisation, wrapping, clamping and Gaussian noise.
//!
//! * Potentiometer (`theta_raw`): 12-bit ADC, rounded to the nearest count, wrapping modulo one
//!   revolution (`counts_per_rev`, 4096), optional noise in counts.
//! * Encoder (`phi_raw`): integer edges (floor of the ideal count, as an edge counter: an edge
//!   counts once the shaft has passed it), i32, saturating; no noise. Read back through the
//!   calibration this is on average half an edge below the true angle (for sign +1).
//! * Current sense (`tau_raw`): 12-bit ADC clamped to 0…[`rig_protocol::ADC_MAX`], optional
//!   noise in counts.
//!
//! Noise comes from a ChaCha8 generator seeded by `sensors.noise_seed`, two draws per channel
//! with noise per [`Sensors::sample`] (potentiometer first), so runs repeat exactly.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rig_model::calibration::{CurrentSenseCalibration, EncoderCalibration, PotCalibration};
use rig_model::config::SensorsConfig;
use rig_model::sim::State;
use rig_model::RigFile;
use rig_protocol::ADC_MAX;

/// One stream line's worth of raw values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawSample {
    /// Potentiometer on the passive joint, 0…4095.
    pub theta_raw: u16,
    /// Encoder edges of the actuated joint since power-up.
    pub phi_raw: i32,
    /// Current sense, 0…4095.
    pub tau_raw: u16,
}

/// Quantised, wrapped potentiometer count for `angle` (rad) plus `noise_counts`.
pub fn pot_counts(cal: &PotCalibration, angle: f64, noise_counts: f64) -> u16 {
    let rev = cal.counts_per_rev.max(1) as f64;
    let c = (cal.angle_to_counts(angle) + noise_counts).round();
    if !c.is_finite() {
        return 0;
    }
    (c.rem_euclid(rev) as u64).min(ADC_MAX as u64) as u16
}

/// Integer encoder edges for `angle` (rad), saturating at the i32 range.
pub fn encoder_edges(cal: &EncoderCalibration, angle: f64) -> i32 {
    // `as` saturates and maps NaN to 0.
    cal.angle_to_edges(angle).floor() as i32
}

/// Quantised, clamped current-sense count for output torque `tau` (N·m) plus `noise_counts`.
pub fn current_counts(cal: &CurrentSenseCalibration, tau: f64, noise_counts: f64) -> u16 {
    let c = (cal.torque_to_counts(tau) + noise_counts).round();
    if !c.is_finite() {
        return 0;
    }
    c.clamp(0.0, ADC_MAX as f64) as u16
}

/// The calibration the simulated board really has: `[sensors]`, with the pot's zero moved by
/// `simulation.passive_pot_zero_error_counts`, and the current sense reading the simulated
/// motor's current (a torque constant off by k reads as torque / k through the nominal
/// calibration, since the sense measures current, not torque).
pub fn board_config(rig: &RigFile) -> SensorsConfig {
    let mut cfg = rig.sensors;
    cfg.passive_pot.zero_offset_counts += rig.simulation.passive_pot_zero_error_counts;
    let k = rig.simulated_motor().torque_constant_nm_per_a / rig.motor.torque_constant_nm_per_a;
    if k.is_finite() && k > 0.0 {
        cfg.current.nm_per_count *= k;
    }
    cfg
}

/// The board's three channels with their noise generator.
#[derive(Debug, Clone)]
pub struct Sensors {
    cfg: SensorsConfig,
    rng: ChaCha8Rng,
}

impl Sensors {
    /// Sensors with the calibration and noise of `[sensors]`, seeded by `noise_seed`.
    pub fn new(cfg: &SensorsConfig) -> Self {
        Sensors {
            cfg: *cfg,
            rng: ChaCha8Rng::seed_from_u64(cfg.noise_seed),
        }
    }

    /// Sensors of a rig file's simulated board ([`board_config`]).
    pub fn from_rig(rig: &RigFile) -> Self {
        Self::new(&board_config(rig))
    }

    /// The calibration in use.
    pub fn config(&self) -> &SensorsConfig {
        &self.cfg
    }

    /// Raw counts for the true `state` and the motor torque `motor_torque_nm` (N·m, the torque
    /// the motor current produces; use `SimPlant::motor_torque`).
    pub fn sample(&mut self, state: &State, motor_torque_nm: f64) -> RawSample {
        let np = self.noise(self.cfg.passive_pot.noise_std_counts);
        let nc = self.noise(self.cfg.current.noise_std_counts);
        RawSample {
            theta_raw: pot_counts(&self.cfg.passive_pot, state.q[0], np),
            phi_raw: encoder_edges(&self.cfg.active_encoder, state.q[1]),
            tau_raw: current_counts(&self.cfg.current, motor_torque_nm, nc),
        }
    }

    /// A Gaussian sample with standard deviation `std` (0 → exactly 0, no draw).
    fn noise(&mut self, std: f64) -> f64 {
        if !(std > 0.0 && std.is_finite()) {
            return 0.0;
        }
        // Box–Muller; u1 in (0, 1] so ln is finite.
        let u1: f64 = 1.0 - self.rng.random::<f64>();
        let u2: f64 = self.rng.random::<f64>();
        std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
