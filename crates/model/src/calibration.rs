//! Raw board counts ⇄ SI units, and torque ⇄ PWM duty.
//!
//! One implementation shared by `rig-io` (decoding the real board's stream, encoding `$F`/`$I`
//! commands) and `rig-simplant` (producing counts from the true state, turning commands into
//! torque), so the two sides of the emulated link can never disagree. The numbers come from the
//! `[sensors]` and `[motor]` sections of the rig file; the structs here *are* those sections.
//!
//! * Potentiometer (passive joint, 12-bit ADC over one revolution, report §4.2.4):
//!   `counts = zero_offset + sign · angle · counts_per_rev / 2π`, wrapping modulo one revolution.
//! * Encoder (actuated joint, 896 edges per output revolution, report §4.2.5):
//!   `edges = zero_offset + sign · angle · edges_per_rev / 2π`.
//! * Current sense (report eq. 4.8, Table 4.5): `τ = V/R · GR · FR · α_t` with `V` the ADC
//!   voltage; linear in counts, `τ = (counts − offset) · nm_per_count`. The MC33887 senses the
//!   high-side current, so by default the reading is a magnitude and the sign is the commanded
//!   direction (`bipolar = false`).
//! * PWM (docs/PROTOCOL.md "Duty and torque", report fig. 4.14): torque linear in duty,
//!   100 % = stall torque, sign by the direction bit.

use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Calibration of the passive-joint potentiometer (`theta_raw`, 0…4095).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PotCalibration {
    /// ADC counts per full revolution of the joint (12-bit over 360°: 4096), counts/rev.
    pub counts_per_rev: u32,
    /// Count read at angle 0 (gymnast: θ = 0 hanging; IWIP: q1 = 0 upright), counts.
    pub zero_offset_counts: f64,
    /// +1 if counts increase with the angle, −1 otherwise.
    pub sign: i8,
    /// Simulation only: standard deviation of additive Gaussian ADC noise, counts.
    #[serde(default)]
    pub noise_std_counts: f64,
}

impl PotCalibration {
    /// Radians per count, rad.
    pub fn rad_per_count(&self) -> f64 {
        TAU / self.counts_per_rev as f64
    }

    /// Ideal (unquantised, unwrapped) count for `angle` (rad).
    pub fn angle_to_counts(&self, angle: f64) -> f64 {
        self.zero_offset_counts + self.sign as f64 * angle / self.rad_per_count()
    }

    /// Angle (rad) for a raw count, wrapped into [−π, π).
    pub fn counts_to_angle(&self, counts: u16) -> f64 {
        wrap_pi(self.sign as f64 * (counts as f64 - self.zero_offset_counts) * self.rad_per_count())
    }
}

/// Calibration of the actuated-joint encoder (`phi_raw`, edges since power-up, i32).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderCalibration {
    /// Edges per output-shaft revolution (64 per motor turn × 14:1 = 896), edges/rev.
    pub edges_per_rev: u32,
    /// Edge count at angle 0 (0: the joint is at zero when the board powers up), edges.
    #[serde(default)]
    pub zero_offset_edges: i32,
    /// +1 if edges increase with the angle, −1 otherwise.
    pub sign: i8,
}

impl EncoderCalibration {
    /// Radians per edge, rad.
    pub fn rad_per_edge(&self) -> f64 {
        TAU / self.edges_per_rev as f64
    }

    /// Ideal (unquantised) edge count for `angle` (rad).
    pub fn angle_to_edges(&self, angle: f64) -> f64 {
        self.zero_offset_edges as f64 + self.sign as f64 * angle / self.rad_per_edge()
    }

    /// Angle (rad) for an edge count (not wrapped: the encoder is multi-turn).
    pub fn edges_to_angle(&self, edges: i32) -> f64 {
        self.sign as f64 * (edges as f64 - self.zero_offset_edges as f64) * self.rad_per_edge()
    }
}

/// Calibration of the motor current sense (`tau_raw`, 0…4095).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurrentSenseCalibration {
    /// Count read at zero torque, counts.
    pub offset_counts: f64,
    /// Output torque per count above the offset, N·m/count. Report eq. 4.8 with a 3.3 V, 12-bit
    /// ADC: 3.3/4096 V / 150 Ω · 14 · 375 · 0.0191 N·m/A ≈ 5.386e-4.
    pub nm_per_count: f64,
    /// false: the sense gives |τ| and the sign is the commanded direction (MC33887 high-side
    /// sense); true: signed around `offset_counts`.
    #[serde(default)]
    pub bipolar: bool,
    /// Simulation only: standard deviation of additive Gaussian ADC noise, counts.
    #[serde(default)]
    pub noise_std_counts: f64,
}

impl CurrentSenseCalibration {
    /// Ideal (unquantised, unclamped) count for output torque `tau` (N·m).
    pub fn torque_to_counts(&self, tau: f64) -> f64 {
        let t = if self.bipolar { tau } else { tau.abs() };
        self.offset_counts + t / self.nm_per_count
    }

    /// Output torque (N·m) for a count; `positive_direction` is the commanded direction, used
    /// for the sign when the sense is not bipolar.
    pub fn counts_to_torque(&self, counts: u16, positive_direction: bool) -> f64 {
        let t = (counts as f64 - self.offset_counts) * self.nm_per_count;
        if self.bipolar {
            t
        } else {
            let m = t.max(0.0);
            if positive_direction {
                m
            } else {
                -m
            }
        }
    }
}

/// What the board is told for a torque: `$F,<duty_percent>` and `$I,<1|0>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotorCommand {
    /// PWM duty, 0…100 %.
    pub duty_percent: u8,
    /// Motor direction: true = positive torque (`$I,1`).
    pub positive: bool,
}

/// The `[motor]` section: the hip (gymnast) or wheel (IWIP) motor and gearbox.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorConfig {
    /// Stall torque at the output shaft = torque at 100 % duty, N·m (gymnast: 7.646).
    pub stall_torque_nm: f64,
    /// Gearbox reduction ratio (motor turns per output turn), dimensionless (14).
    pub gear_ratio: f64,
    /// Motor torque constant α_t (motor side), N·m/A (Faulhaber 3257 012 CR: 0.0191).
    pub torque_constant_nm_per_a: f64,
    /// Gearbox backlash at the output shaft, rad (0: none). Simulation only.
    #[serde(default)]
    pub backlash_rad: f64,
    /// Output-shaft no-load speed at 100 % duty, rad/s; the simulator crosses the backlash gap
    /// at this speed × duty. Simulation only.
    #[serde(default = "default_no_load_speed")]
    pub no_load_speed_rad_s: f64,
}

fn default_no_load_speed() -> f64 {
    40.0
}

impl MotorConfig {
    /// The command closest to output torque `tau` (N·m): duty = round(|τ| / stall · 100) clamped
    /// to 0…100, direction = sign. Non-finite input gives duty 0.
    pub fn torque_to_command(&self, tau: f64) -> MotorCommand {
        if !tau.is_finite() || self.stall_torque_nm.is_nan() || self.stall_torque_nm <= 0.0 {
            return MotorCommand {
                duty_percent: 0,
                positive: true,
            };
        }
        let duty = (tau.abs() / self.stall_torque_nm * 100.0)
            .round()
            .clamp(0.0, 100.0) as u8;
        MotorCommand {
            duty_percent: duty,
            positive: tau >= 0.0,
        }
    }

    /// The largest duty whose torque does not exceed `limit_nm` (N·m, ≥ 0), percent: the limit
    /// rounded toward zero to a whole duty step. (A limit of exactly a step, as the rigs'
    /// 50 % of stall, is that step: the tolerance is far below a step's 0.076 N·m.)
    pub fn max_duty_within(&self, limit_nm: f64) -> u8 {
        if !(limit_nm.is_finite() && self.stall_torque_nm > 0.0) || limit_nm <= 0.0 {
            return 0;
        }
        (limit_nm / self.stall_torque_nm * 100.0 + 1e-9)
            .floor()
            .clamp(0.0, 100.0) as u8
    }

    /// [`MotorConfig::torque_to_command`], never beyond `limit_nm`: the nearest duty, but at
    /// most [`MotorConfig::max_duty_within`] — rounding to the nearest step at the limit would
    /// exceed a limit that is not a whole step (3.80 N·m would give 50 % = 3.823 N·m).
    pub fn torque_to_command_within(&self, tau: f64, limit_nm: f64) -> MotorCommand {
        let mut cmd = self.torque_to_command(tau);
        cmd.duty_percent = cmd.duty_percent.min(self.max_duty_within(limit_nm));
        cmd
    }

    /// Output torque (N·m) produced by a duty (clamped to 100 %) and direction.
    pub fn command_to_torque(&self, cmd: MotorCommand) -> f64 {
        let t = self.stall_torque_nm * cmd.duty_percent.min(100) as f64 / 100.0;
        if cmd.positive {
            t
        } else {
            -t
        }
    }

    /// Torque resolution of one duty percent, N·m.
    pub fn torque_per_duty_percent(&self) -> f64 {
        self.stall_torque_nm / 100.0
    }
}

/// Wrap an angle into [−π, π).
pub fn wrap_pi(a: f64) -> f64 {
    (a + PI).rem_euclid(TAU) - PI
}

/// Turns a wrapped angle stream (e.g. [`PotCalibration::counts_to_angle`]) into a continuous
/// one, assuming less than half a revolution between samples.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AngleUnwrapper {
    last: Option<f64>,
    offset: f64,
}

impl AngleUnwrapper {
    /// A fresh unwrapper; the first sample passes through unchanged.
    pub fn new() -> Self {
        Self::default()
    }

    /// The continuous angle (rad) for the next wrapped sample (rad).
    pub fn unwrap(&mut self, wrapped: f64) -> f64 {
        if let Some(last) = self.last {
            let d = wrapped - last;
            if d > PI {
                self.offset -= TAU;
            } else if d < -PI {
                self.offset += TAU;
            }
        }
        self.last = Some(wrapped);
        wrapped + self.offset
    }

    /// Forget history (e.g. after a link loss).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Adds `turns` whole revolutions to every angle from now on (a standby estimator
    /// counting the same revolution as its peer).
    pub fn shift_turns(&mut self, turns: i64) {
        self.offset += TAU * turns as f64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pot() -> PotCalibration {
        PotCalibration {
            counts_per_rev: 4096,
            zero_offset_counts: 1024.0,
            sign: 1,
            noise_std_counts: 0.0,
        }
    }

    #[test]
    fn pot_round_trip() {
        let p = pot();
        for i in -40..=40 {
            let a = i as f64 * 0.1;
            let c = p.angle_to_counts(a).round().rem_euclid(4096.0) as u16;
            let back = p.counts_to_angle(c);
            assert!(
                wrap_pi(back - a).abs() <= p.rad_per_count() / 2.0 + 1e-12,
                "{a} {back}"
            );
        }
        let neg = PotCalibration { sign: -1, ..p };
        let c = neg.angle_to_counts(0.5).round() as u16;
        assert!((neg.counts_to_angle(c) - 0.5).abs() < neg.rad_per_count());
    }

    #[test]
    fn encoder_round_trip() {
        let e = EncoderCalibration {
            edges_per_rev: 896,
            zero_offset_edges: 10,
            sign: -1,
        };
        for i in -100..=100 {
            let a = i as f64 * 0.37;
            let n = e.angle_to_edges(a).round() as i32;
            assert!((e.edges_to_angle(n) - a).abs() <= e.rad_per_edge() / 2.0 + 1e-12);
        }
    }

    #[test]
    fn current_round_trip() {
        let c = CurrentSenseCalibration {
            offset_counts: 20.0,
            nm_per_count: 5.386e-4,
            bipolar: false,
            noise_std_counts: 0.0,
        };
        for &t in &[-1.5, -0.2, 0.0, 0.3, 2.0] {
            let n = c.torque_to_counts(t).round() as u16;
            let back = c.counts_to_torque(n, t >= 0.0);
            assert!((back - t).abs() <= c.nm_per_count, "{t} {back}");
        }
        let b = CurrentSenseCalibration {
            bipolar: true,
            offset_counts: 2048.0,
            ..c
        };
        let n = b.torque_to_counts(-0.5).round() as u16;
        assert!((b.counts_to_torque(n, true) + 0.5).abs() <= b.nm_per_count);
    }

    /// A motor like the shipped rigs' (7.646 N·m at stall, gear 14:1), without backlash.
    fn shipped_motor() -> MotorConfig {
        MotorConfig {
            stall_torque_nm: 7.646,
            gear_ratio: 14.0,
            torque_constant_nm_per_a: 0.0191,
            backlash_rad: 0.0,
            no_load_speed_rad_s: 40.0,
        }
    }

    #[test]
    fn motor_round_trip() {
        let m = shipped_motor();
        for &t in &[-3.823, -1.0, 0.0, 0.5, 3.823, 100.0] {
            let c = m.torque_to_command(t);
            let back = m.command_to_torque(c);
            let expect = t.clamp(-7.646, 7.646);
            assert!((back - expect).abs() <= m.torque_per_duty_percent() / 2.0 + 1e-12);
        }
        assert_eq!(m.torque_to_command(f64::NAN).duty_percent, 0);
        assert_eq!(m.torque_to_command(3.823).duty_percent, 50);
    }

    #[test]
    fn unwrapper_continuous() {
        let mut u = AngleUnwrapper::new();
        let mut a = 2.5;
        while a < 12.0 {
            let got = u.unwrap(wrap_pi(a));
            assert!((got - a).abs() < 1e-9);
            a += 0.3;
        }
    }

    /// Every limit from 0 to stall in steps of 0.1 mN·m, and torques at, just under, past and
    /// far past it in both directions: the commanded torque never exceeds the limit, and is
    /// within one duty step of it when the torque asked for is beyond it.
    #[test]
    fn a_command_within_a_limit_never_exceeds_it() {
        let m = shipped_motor();
        let step = m.torque_per_duty_percent();
        let mut checked = 0;
        for i in 0..=76_460 {
            let limit = f64::from(i) * 1e-4;
            for tau in [limit, limit - 1e-6, limit + 0.03, 2.0 * limit, 100.0] {
                for sign in [1.0, -1.0] {
                    let t = (sign * tau).clamp(-limit, limit);
                    let cmd = m.torque_to_command_within(t, limit);
                    let applied = m.command_to_torque(cmd).abs();
                    assert!(
                        applied <= limit + 1e-9,
                        "limit {limit} N·m, asked {t}: applied {applied} ({} %)",
                        cmd.duty_percent
                    );
                    if tau >= limit {
                        assert!(
                            limit - applied < step + 1e-9,
                            "limit {limit}: only {applied}"
                        );
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked > 700_000);
        // The rigs' limit, exactly half of stall, is 50 %, and 3.80 N·m is 49 %.
        assert_eq!(m.max_duty_within(3.823), 50);
        assert_eq!(m.max_duty_within(3.80), 49);
        assert_eq!(m.max_duty_within(f64::NAN), 0);
    }
}
