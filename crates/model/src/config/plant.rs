//! `[plant]`: body parameters, including `[plant.friction]`.

use serde::Serialize;

use super::Checker;
use crate::gymnast::GymnastParams;
use crate::iwip::IwipParams;
use crate::plant::JointFriction;

/// `[plant]`: body parameters of the rig's kind (see [`GymnastParams`], [`IwipParams`]),
/// including `[plant.friction]` ([`JointFriction`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum PlantConfig {
    /// Gymnast body parameters.
    Gymnast(GymnastParams),
    /// IWIP body parameters.
    Iwip(IwipParams),
}

impl PlantConfig {
    pub(super) fn check(&self, v: &mut Checker) {
        match self {
            PlantConfig::Gymnast(p) => {
                v.range("plant.g_m_s2", p.g_m_s2, 0.0, 100.0);
                v.pos_max("plant.link1_length_m", p.link1_length_m, 10.0);
                v.pos_max("plant.link1_com_m", p.link1_com_m, 10.0);
                v.pos_max("plant.link1_mass_kg", p.link1_mass_kg, 1000.0);
                v.pos_max("plant.link1_inertia_kg_m2", p.link1_inertia_kg_m2, 100.0);
                v.pos_max("plant.link2_length_m", p.link2_length_m, 10.0);
                v.pos_max("plant.link2_com_m", p.link2_com_m, 10.0);
                v.pos_max("plant.link2_mass_kg", p.link2_mass_kg, 1000.0);
                v.pos_max("plant.link2_inertia_kg_m2", p.link2_inertia_kg_m2, 100.0);
                if p.link2_com_m > p.link2_length_m {
                    v.err(
                        "plant.link2_com_m",
                        format!(
                            "must be <= plant.link2_length_m ({}), got {}",
                            p.link2_length_m, p.link2_com_m
                        ),
                    );
                }
                check_friction(v, &p.friction);
            }
            PlantConfig::Iwip(p) => {
                v.range("plant.g_m_s2", p.g_m_s2, 0.0, 100.0);
                v.pos_max("plant.pendulum_mass_kg", p.pendulum_mass_kg, 1000.0);
                v.range("plant.pendulum_com_m", p.pendulum_com_m, 0.0, 10.0);
                v.pos_max(
                    "plant.pendulum_inertia_kg_m2",
                    p.pendulum_inertia_kg_m2,
                    100.0,
                );
                v.pos_max("plant.wheel_mass_kg", p.wheel_mass_kg, 1000.0);
                v.pos_max("plant.wheel_distance_m", p.wheel_distance_m, 10.0);
                v.pos_max("plant.wheel_inertia_kg_m2", p.wheel_inertia_kg_m2, 100.0);
                check_friction(v, &p.friction);
            }
        }
    }
}

fn check_friction(v: &mut Checker, f: &JointFriction) {
    v.range(
        "plant.friction.passive_coulomb_nm",
        f.passive_coulomb_nm,
        0.0,
        100.0,
    );
    v.range(
        "plant.friction.passive_viscous_nm_s",
        f.passive_viscous_nm_s,
        0.0,
        100.0,
    );
    v.range(
        "plant.friction.active_coulomb_nm",
        f.active_coulomb_nm,
        0.0,
        100.0,
    );
    v.range(
        "plant.friction.active_viscous_nm_s",
        f.active_viscous_nm_s,
        0.0,
        100.0,
    );
}
