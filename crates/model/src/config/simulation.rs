//! `[simulation]`: `rig-simplant` settings.

use serde::{Deserialize, Serialize};

use super::{Checker, LinkConfig, SafetyConfig};

/// One push: an external torque pulse on the passive joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Push {
    /// Start time, s of simulated time since the plant was released (see
    /// `simulation.hold_until_command`; otherwise since start).
    pub t_s: f64,
    /// Torque on the passive joint, N·m.
    pub torque_nm: f64,
    /// Duration, s.
    pub duration_s: f64,
}

/// `[simulation]`: `rig-simplant` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    /// Internal RK4 step, s (default 1e-4).
    #[serde(default = "default_step")]
    pub step_s: f64,
    /// Initial angles `[passive, active]`, rad.
    pub initial_q_rad: [f64; 2],
    /// Initial rates `[passive, active]`, rad/s.
    #[serde(default)]
    pub initial_qd_rad_s: [f64; 2],
    /// `[[simulation.pushes]]`: torque pulses on the passive joint.
    #[serde(default)]
    pub pushes: Vec<Push>,
    /// Lock-step: simulated time advances one stream period per answered frame instead of with
    /// the wall clock.
    #[serde(default)]
    pub lock_step: bool,
    /// In lock-step, advance anyway after waiting this long (wall clock) for an answer, ms.
    pub lock_step_timeout_ms: u32,
    /// Hold the plant at its initial state (as by hand) until the first non-zero duty command;
    /// push times then count from that release.
    #[serde(default)]
    pub hold_until_command: bool,
    /// The simulated board's potentiometer reads this many counts more than
    /// `sensors.passive_pot.zero_offset_counts` says (a drifted or misread pot zero), counts.
    #[serde(default)]
    pub passive_pot_zero_error_counts: f64,
    /// `[simulation.plant]`: the simulated (true) plant where it differs from the model in
    /// `[plant]`, which the estimators and controllers use. Any `[plant]` key may appear
    /// (typically `[simulation.plant.friction]`); keys left out are `[plant]`'s. See
    /// [`crate::RigFile::simulated_plant`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant: Option<toml::Table>,
    /// `[simulation.motor]`: the simulated motor where it differs from `[motor]` (e.g. a torque
    /// constant off by some percent: `stall_torque_nm` and `torque_constant_nm_per_a` both).
    /// See [`crate::RigFile::simulated_motor`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motor: Option<toml::Table>,
}

fn default_step() -> f64 {
    1e-4
}

impl SimulationConfig {
    /// The step is checked against `[link]`'s period, the initial angle against `[safety]`'s
    /// mechanical stops.
    pub(super) fn check(&self, v: &mut Checker, link: &LinkConfig, safety: &SafetyConfig) {
        let sim = self;
        let l = link;
        let sf = safety;
        v.range("simulation.step_s", sim.step_s, 1e-6, 1e-3);
        if sim.step_s > l.period_s() {
            v.err(
                "simulation.step_s",
                format!(
                    "must be <= the stream period ({} s), got {}",
                    l.period_s(),
                    sim.step_s
                ),
            );
        }
        for i in 0..2 {
            v.range(
                &format!("simulation.initial_q_rad[{i}]"),
                sim.initial_q_rad[i],
                -100.0,
                100.0,
            );
            v.range(
                &format!("simulation.initial_qd_rad_s[{i}]"),
                sim.initial_qd_rad_s[i],
                -1000.0,
                1000.0,
            );
        }
        if let Some(stop) = sf.mechanical_stop_rad {
            if sim.initial_q_rad[0].abs() > stop {
                v.err(
                    "simulation.initial_q_rad[0]",
                    format!(
                        "must lie inside the mechanical stops ±{stop}, got {}",
                        sim.initial_q_rad[0]
                    ),
                );
            }
        }
        for (i, p) in sim.pushes.iter().enumerate() {
            v.range(&format!("simulation.pushes[{i}].t_s"), p.t_s, 0.0, 1e6);
            v.range(
                &format!("simulation.pushes[{i}].torque_nm"),
                p.torque_nm,
                -100.0,
                100.0,
            );
            v.pos_max(
                &format!("simulation.pushes[{i}].duration_s"),
                p.duration_s,
                100.0,
            );
        }
        v.range(
            "simulation.passive_pot_zero_error_counts",
            sim.passive_pot_zero_error_counts,
            -4096.0,
            4096.0,
        );
        v.urange(
            "simulation.lock_step_timeout_ms",
            sim.lock_step_timeout_ms as u64,
            1,
            60_000,
        );
    }
}
