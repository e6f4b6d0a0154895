//! The simulated plant behind the emulated board: a [`rig_model`] plant integrated by RK4 at a
//! fine internal step, driven the way the real board drives the motor.
//!
//! * Zero-order hold: the torque set by the last `$F` duty and `$I` direction is held until the
//!   next command, like the PWM output (torque is linear in duty, 100 % = stall torque, report
//!   fig. 4.14).
//! * Optional gearbox backlash (`motor.backlash_rad`), kept simple: a gap of width b between the
//!   motor side and the output shaft. When the torque's sign changes, no torque is transmitted
//!   while the motor side crosses the gap at `no_load_speed × duty`; while unpowered the motor
//!   side stands still and the output shaft moves freely inside the gap (pushing the motor side
//!   along at its ends).
//! * Pushes (`[[simulation.pushes]]`): torque pulses on the passive joint at given times.
//! * Mechanical stops on the passive joint (`safety.mechanical_stop_rad`, IWIP ±0.2 rad): a
//!   plastic impact (restitution 0 by default) whose impulse acts on the passive joint only, so
//!   the wheel keeps its absolute speed.
//! * `simulation.hold_until_command`: the plant is held at its initial state (as by hand) until
//!   the first non-zero duty; push times count from that release.
//!
//! Only this file and the sensor model (`rig_sim::sensors`) know about the board; the model is
//! `rig_model`'s.

use nalgebra::Vector2;
use rig_model::calibration::{MotorCommand, MotorConfig};
use rig_model::config::Push;
use rig_model::plant::{inverse2, sgn0, AnyPlant, Plant};
use rig_model::sim::{rk4_step, valid_step_s, State};
use rig_model::RigFile;

/// A plant, its motor and its clock.
#[derive(Debug, Clone)]
pub struct SimPlant {
    plant: AnyPlant,
    motor: MotorConfig,
    state: State,
    /// The state it was made with, for [`SimPlant::reset_motion`].
    initial: State,
    t: f64,
    step_s: f64,
    command: MotorCommand,
    /// Backlash gap: motor-side angle minus output angle (output-referred), rad, in [−b/2, b/2].
    gap_rad: f64,
    transmitted_nm: f64,
    pushes: Vec<Push>,
    stop_rad: Option<f64>,
    restitution: f64,
    held: bool,
    /// `simulation.hold_until_command`: a reset holds the plant again too.
    hold_at_start: bool,
    t_release: f64,
}

impl SimPlant {
    /// The simulated plant and motor (`[simulation.plant]`, `[simulation.motor]` over the model),
    /// initial state, internal step, pushes, stops and hold of a rig file.
    pub fn new(rig: &RigFile) -> Self {
        let s = &rig.simulation;
        let mut p = SimPlant::with_parts(
            rig.simulated_plant(),
            rig.simulated_motor(),
            State::new(
                Vector2::from(s.initial_q_rad),
                Vector2::from(s.initial_qd_rad_s),
            ),
            s.step_s,
        );
        p.pushes = s.pushes.clone();
        p.stop_rad = rig.safety.mechanical_stop_rad;
        p.held = s.hold_until_command;
        p.hold_at_start = s.hold_until_command;
        p
    }

    /// A plant without pushes, stops or hold. A non-positive or non-finite `step_s` (s) falls
    /// back to 1e-4.
    pub fn with_parts(plant: AnyPlant, motor: MotorConfig, initial: State, step_s: f64) -> Self {
        let step_s = valid_step_s(step_s);
        SimPlant {
            plant,
            motor,
            state: initial,
            initial,
            t: 0.0,
            step_s,
            command: MotorCommand::default(),
            gap_rad: 0.0,
            transmitted_nm: 0.0,
            pushes: Vec::new(),
            stop_rad: None,
            restitution: 0.0,
            held: false,
            hold_at_start: false,
            t_release: 0.0,
        }
    }

    /// Replace the pushes (times relative to the release, s).
    pub fn set_pushes(&mut self, pushes: Vec<Push>) {
        self.pushes = pushes;
    }

    /// Set or clear the passive-joint stops (±rad) and the restitution coefficient (0…1).
    pub fn set_stops(&mut self, stop_rad: Option<f64>, restitution: f64) {
        self.stop_rad = stop_rad.filter(|s| *s > 0.0 && s.is_finite());
        self.restitution = if restitution.is_finite() {
            restitution.clamp(0.0, 1.0)
        } else {
            0.0
        };
    }

    /// Hold the plant at its current state until the next non-zero duty.
    pub fn hold(&mut self) {
        self.held = true;
        self.state.qd = Vector2::zeros();
    }

    /// Let go of a held plant now.
    pub fn release(&mut self) {
        if self.held {
            self.held = false;
            self.t_release = self.t;
        }
    }

    /// True while held.
    pub fn is_held(&self) -> bool {
        self.held
    }

    /// `$F,<duty>`: PWM duty in percent (values above 100 are clamped; the protocol layer
    /// rejects them before this).
    pub fn set_duty(&mut self, duty_percent: u8) {
        self.command.duty_percent = duty_percent.min(100);
        if self.command.duty_percent > 0 {
            self.release();
        }
    }

    /// `$I,<dir>`: motor direction, true = positive torque.
    pub fn set_direction(&mut self, positive: bool) {
        self.command.positive = positive;
    }

    /// Duty and direction at once.
    pub fn set_command(&mut self, cmd: MotorCommand) {
        self.set_direction(cmd.positive);
        self.set_duty(cmd.duty_percent);
    }

    /// `X`: duty 0 (the direction is kept).
    pub fn stop_motor(&mut self) {
        self.command.duty_percent = 0;
    }

    /// The held command.
    pub fn command(&self) -> MotorCommand {
        self.command
    }

    /// Motor torque (output-referred) produced by the held command, N·m — what the current
    /// sense sees.
    pub fn motor_torque(&self) -> f64 {
        self.motor.command_to_torque(self.command)
    }

    /// Torque that reached the actuated joint over the last internal step, N·m (differs from
    /// [`SimPlant::motor_torque`] only while crossing the backlash gap).
    pub fn transmitted_torque(&self) -> f64 {
        self.transmitted_nm
    }

    /// External torque on the passive joint at simulated time `t` (s), from the pushes.
    pub fn push_torque_at(&self, t: f64) -> f64 {
        if self.held {
            return 0.0;
        }
        let tr = t - self.t_release;
        self.pushes
            .iter()
            .filter(|p| tr >= p.t_s && tr < p.t_s + p.duration_s)
            .map(|p| p.torque_nm)
            .sum()
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// True state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Puts the plant back at the state it was made with, at rest in its gearbox (backlash gap
    /// and transmitted torque zero), as a hand would: `rig sim reset`. Time, pushes, hold and
    /// motor command stay. A plant that was held until the first command
    /// (`simulation.hold_until_command`) is held again until the next non-zero duty, as at the
    /// start: `rig chaos --keep-balance` puts a fallen pendulum back up and re-arms it.
    pub fn reset_motion(&mut self) {
        self.state = self.initial;
        self.gap_rad = 0.0;
        self.transmitted_nm = 0.0;
        if self.hold_at_start {
            self.hold();
        }
    }

    /// Overwrite the true state (tests, scenario resets).
    pub fn set_state(&mut self, s: State) {
        self.state = s;
    }

    /// Total mechanical energy, J.
    pub fn energy(&self) -> f64 {
        self.plant.energy(&self.state.q, &self.state.qd)
    }

    /// The plant model.
    pub fn plant(&self) -> &AnyPlant {
        &self.plant
    }

    /// Advance to simulated time `t` (s) at the internal step (the last step shortened to land on
    /// `t`), holding the motor command. Earlier times and non-finite `t` do nothing. A state that
    /// became non-finite is left as is; check it with [`State::is_finite`].
    pub fn step_to(&mut self, t: f64) {
        if !t.is_finite() {
            return;
        }
        while self.t < t {
            let h = (t - self.t).min(self.step_s);
            if h < 1e-12 {
                self.t = t;
                break;
            }
            self.step(h);
            self.t += h;
        }
    }

    fn step(&mut self, h: f64) {
        let tau = self.backlash(h);
        self.transmitted_nm = tau;
        if self.held {
            self.state.qd = Vector2::zeros();
            return;
        }
        let ext = self.push_torque_at(self.t);
        self.state = rk4_step(&self.plant, &self.state, tau, ext, h);
        self.apply_stops();
    }

    /// Update the backlash gap over `h` s and return the torque transmitted, N·m.
    fn backlash(&mut self, h: f64) -> f64 {
        let tau = self.motor_torque();
        let b = self.motor.backlash_rad;
        if b.is_nan() || b <= 0.0 {
            return tau;
        }
        let half = 0.5 * b;
        let s = sgn0(tau);
        if s == 0.0 {
            // Motor side at rest: the output moves inside the gap, pushing the motor at the ends.
            self.gap_rad = (self.gap_rad - self.state.qd[1] * h).clamp(-half, half);
            return 0.0;
        }
        let target = s * half;
        if (self.gap_rad - target).abs() <= 1e-12 {
            return tau;
        }
        let speed = self.motor.no_load_speed_rad_s * self.command.duty_percent as f64 / 100.0;
        let next = self.gap_rad + s * speed * h;
        if (s > 0.0 && next >= target) || (s < 0.0 && next <= target) {
            self.gap_rad = target;
        } else {
            self.gap_rad = next.clamp(-half, half);
        }
        0.0
    }

    fn apply_stops(&mut self) {
        let Some(stop) = self.stop_rad else { return };
        let q1 = self.state.q[0];
        if q1.abs() <= stop {
            return;
        }
        let side = q1.signum();
        self.state.q[0] = side * stop;
        let v1 = self.state.qd[0];
        if v1 * side > 0.0 {
            // Impulse P on the passive joint only: Δq̇ = D⁻¹ [P, 0]ᵀ with q̇1⁺ = −e q̇1⁻.
            let dinv = inverse2(&self.plant.mass_matrix(&self.state.q));
            let dv1 = -(1.0 + self.restitution) * v1;
            let p = dv1 / dinv[(0, 0)];
            self.state.qd[0] += dv1;
            self.state.qd[1] += dinv[(1, 0)] * p;
        }
    }
}
