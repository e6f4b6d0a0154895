//! `[motor]`: the schema is [`MotorConfig`] in [`crate::calibration`]; its checks are here.

use super::Checker;
use crate::calibration::MotorConfig;

/// Range-check `[motor]`.
pub(super) fn check(m: &MotorConfig, v: &mut Checker) {
    v.pos_max("motor.stall_torque_nm", m.stall_torque_nm, 1000.0);
    v.range("motor.gear_ratio", m.gear_ratio, 1.0, 10000.0);
    v.pos_max(
        "motor.torque_constant_nm_per_a",
        m.torque_constant_nm_per_a,
        100.0,
    );
    v.range("motor.backlash_rad", m.backlash_rad, 0.0, 0.5);
    v.pos_max("motor.no_load_speed_rad_s", m.no_load_speed_rad_s, 10000.0);
}
