//! `rig-controller`: the control laws of both rigs, one [`Controller::step`] per state estimate.
//!
//! Gains are computed once in [`Controller::from_rig`] from the plant model and the rig file's
//! `[controller]` section (nalgebra); [`Controller::step`] does not allocate.
//!
//! * Gymnast ([`gymnast`]): swing-up by collocated partial feedback linearisation with Spong's
//!   arctan reference (energy-shaped), balance by LQR or pole placement (Ackermann), and a capture
//!   condition that hands over only states the balance law holds without saturating.
//! * IWIP ([`iwip`]): RISE on the strict-feedback form, torque through collocated PFL.
//! * [`linalg`]: Riccati (Hamiltonian sign function and Newton–Kleinman), Lyapunov, Ackermann.
//! * [`closed_loop`]: a deterministic in-process simulation of plant + board sensors + estimator
//!   + controller, used by the tests and by `rig` for sanity-check scenarios.
//!
//! The requested torque (N·m) is clamped to `safety.torque_limit_nm` here too (the supervisor
//! limits it again); this keeps the laws' internal states consistent with what is applied.
//! While the state is not `valid`, or contains non-finite values, the command is τ = 0 / Idle.
//!
//! `Command::signals` by mode: see [`gymnast::GymnastController`] (swing-up, balance) and
//! [`iwip`] (RISE).

pub mod closed_loop;
pub mod gymnast;
pub mod iwip;
pub mod linalg;
pub mod observer;
pub mod process;

use nalgebra::Vector2;
use rig_bus::msg::{Command, ControllerMode, State};
use rig_model::config::{ControllerConfig, PlantConfig, RigFile};
use rig_model::{Gymnast, Iwip};

/// The law of the rig's kind.
#[derive(Debug, Clone)]
pub enum Law {
    /// Gymnast swing-up + balance.
    Gymnast(Box<gymnast::GymnastController>),
    /// IWIP RISE.
    Iwip(iwip::RiseController),
}

/// The controller process's logic.
#[derive(Debug, Clone)]
pub struct Controller {
    /// The control law.
    pub law: Law,
}

impl Controller {
    /// The controller the rig file describes (gains computed here).
    pub fn from_rig(rig: &RigFile) -> Result<Controller, String> {
        let tau_max = rig.safety.torque_limit_nm;
        if !(tau_max.is_finite() && tau_max > 0.0) {
            return Err(format!(
                "safety.torque_limit_nm: must be > 0, got {tau_max}"
            ));
        }
        let law = match (&rig.plant, &rig.controller) {
            (PlantConfig::Gymnast(p), ControllerConfig::Gymnast(c)) => Law::Gymnast(Box::new(
                gymnast::GymnastController::new(Gymnast::new(*p), rig, c, tau_max)?,
            )),
            (PlantConfig::Iwip(p), ControllerConfig::Iwip(c)) => {
                Law::Iwip(iwip::RiseController::new(Iwip::new(*p), c.rise, tau_max))
            }
            _ => {
                return Err("rig file: [plant] and [controller] are of different rig kinds".into())
            }
        };
        Ok(Controller { law })
    }

    /// Forget all internal state (mode, integrals).
    pub fn reset(&mut self) {
        match &mut self.law {
            Law::Gymnast(g) => g.reset(),
            Law::Iwip(r) => r.reset(),
        }
    }

    /// One command for one state estimate (same stamp).
    pub fn step(&mut self, s: &State) -> Command {
        let mut cmd = Command {
            stamp: s.stamp,
            ..Default::default()
        };
        let finite = [s.theta, s.phi, s.theta_dot, s.phi_dot, s.t_board_s]
            .iter()
            .all(|x| x.is_finite());
        if s.valid == 0 || !finite {
            cmd.mode = ControllerMode::Idle as u8;
            return cmd;
        }
        let q = Vector2::new(s.theta, s.phi);
        let qd = Vector2::new(s.theta_dot, s.phi_dot);
        let (tau, mode, signals) = match &mut self.law {
            Law::Gymnast(g) => {
                let o = g.step(s.t_board_s, &q, &qd);
                (o.tau, o.mode, o.signals)
            }
            Law::Iwip(r) => {
                let (tau, sig) = r.step(s.t_board_s, &q, &qd);
                (tau, ControllerMode::Rise, sig)
            }
        };
        if !tau.is_finite() {
            cmd.mode = ControllerMode::Idle as u8;
            return cmd;
        }
        cmd.tau_request = tau;
        cmd.mode = mode as u8;
        cmd.signals = signals.map(|x| if x.is_finite() { x } else { 0.0 });
        cmd
    }
}

#[cfg(test)]
mod tests;
