//! `rig-model`: the physics and the configuration shared by every process of the `rig` stack.
//!
//! * [`plant`] — the [`Plant`] trait (mass matrix, bias, gravity, friction, forward dynamics,
//!   energy, linearisation) that simulator, estimators and controllers are generic over, and
//!   [`AnyPlant`], the enum built from a rig file.
//! * [`gymnast`] — the two-link robotic gymnast (acrobot) of the gymnast report, chapter 2.
//! * [`iwip`] — the inertia-wheel inverted pendulum of the IWIP paper, eq. 33–36.
//! * [`sim`] — a fixed-step RK4 integrator with held input torque.
//! * [`calibration`] — raw counts ⇄ SI units for the potentiometer, encoder, current sense and
//!   PWM duty, used by both `rig-io` (real board) and `rig-simplant` (emulated board).
//! * [`config`] — the TOML rig file (`rigs/*.toml`), parsed strictly and range-checked.
//! * [`linalg`] — gain and filter design on a linearisation: CARE, Lyapunov, Ackermann,
//!   zero-order-hold discretisation, DARE, steady-state Kalman gain.
//!
//! Units are SI everywhere (m, kg, s, rad, N·m).

pub mod calibration;
pub mod config;
pub mod gymnast;
pub mod iwip;
pub mod linalg;
pub mod plant;
pub mod sim;

pub use config::{ConfigError, RigFile, RigKind};
pub use gymnast::{Gymnast, GymnastParams};
pub use iwip::{Iwip, IwipParams};
pub use plant::{AnyPlant, JointFriction, Plant};
pub use sim::State;

#[cfg(test)]
mod model_tests;
