//! `rig-controller`: the control laws of both rigs, one [`Controller::step`] per state estimate.
//!
//! Gains are computed once in [`Controller::from_rig`] from the plant model and the rig file's
//! `[controller]` section (nalgebra); [`Controller::step`] does not allocate.
//!
//! * Gymnast ([`gymnast`]): swing-up by collocated partial feedback linearisation with Spong's
//!   arctan reference (energy-shaped), balance by LQR or pole placement (Ackermann), and a capture
//!   condition that hands over only states the balance law holds without saturating.
//! * IWIP ([`iwip`]): RISE on the strict-feedback form, torque through collocated PFL.
//! * [`observer`]: an EKF on the full nonlinear model driven by the applied torque (the gymnast
//!   laws run on it with the board's sensors).
//! * Gain design uses `rig_model::linalg` (Riccati, Lyapunov, Ackermann, discretisation,
//!   Kalman gain). The in-process closed loop with the board's sensors is `rig-sim`'s
//!   (`crates/sim/tests/scenarios.rs` runs this controller in it).
//!
//! The requested torque (N·m) is clamped to `safety.torque_limit_nm` here too (the supervisor
//! limits it again); this keeps the laws' internal states consistent with what is applied.
//! While the state is not `valid`, or contains non-finite values, the command is τ = 0 / Idle.
//! [`Controller::applied`] takes the supervisor's actuation (applied torque, arm state) for the
//! previous frame; the process ([`process`]) calls it before each step.
//!
//! `Command::signals` by mode: see [`gymnast::GymnastController`] (swing-up, balance) and
//! [`iwip`] (RISE).

pub mod gymnast;
pub mod iwip;
pub mod observer;
pub mod params;
pub mod process;
pub mod trajectory;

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
    motor: rig_model::calibration::MotorConfig,
    tau_max: f64,
    /// The last actuation's arm state (None before the first [`Controller::applied`]).
    armed: Option<bool>,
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
        Ok(Controller {
            law,
            motor: rig.motor,
            tau_max,
            armed: None,
        })
    }

    /// Forget all internal state (mode, integrals, observer).
    pub fn reset(&mut self) {
        match &mut self.law {
            Law::Gymnast(g) => g.reset(),
            Law::Iwip(r) => r.reset(),
        }
    }

    /// What the supervisor actually sent for the previous frame (`rig/actuation`): `tau_applied`
    /// (N·m, already limited; 0 when disarmed) and whether it is armed. Call before the next
    /// [`Controller::step`].
    ///
    /// * Armed: the torque, limited and quantised to integer duty as `rig-io` does
    ///   (`MotorConfig::torque_to_command` → `command_to_torque`), replaces the controller's own
    ///   request as the observer's input (they differ when the supervisor limits it or a frame
    ///   missed its deadline).
    /// * Disarmed: the motor is off. On the transition to disarmed the law is reset (gymnast:
    ///   back to swing-up with a fresh observer; IWIP: RISE's e2(0) and ν forgotten); while
    ///   disarmed the gymnast stays in swing-up with its observer running on τ = 0 (exactly what
    ///   is applied, so it is converged when arming), and RISE is held reset so it starts from
    ///   the state at arming.
    pub fn applied(&mut self, tau_applied: f64, armed: bool) {
        let was_armed = self.armed;
        self.armed = Some(armed);
        let tau = if armed && tau_applied.is_finite() {
            let t = tau_applied.clamp(-self.tau_max, self.tau_max);
            self.motor
                .command_to_torque(self.motor.torque_to_command(t))
        } else {
            0.0
        };
        match &mut self.law {
            Law::Gymnast(g) => {
                g.set_armed(armed);
                if !armed {
                    if was_armed != Some(false) {
                        g.reset();
                    } else {
                        g.hold_swing_up();
                    }
                }
                g.set_applied(tau);
            }
            Law::Iwip(r) => {
                if !armed {
                    r.reset();
                }
            }
        }
    }

    /// The arm state of the last [`Controller::applied`] (None if never called).
    pub fn armed(&self) -> Option<bool> {
        self.armed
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
            if let Law::Gymnast(g) = &mut self.law {
                g.set_applied(0.0);
            }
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
