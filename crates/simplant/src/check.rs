//! `rig-simplant check`: a rig file's sanity check, all in one process (no pty, no bus).
//!
//! The plant ([`SimPlant`]) and the sensors ([`Sensors`]) of the rig file run against a small
//! built-in balance controller, with everything a real loop suffers: the stream period, the
//! rig file's sensor quantisation (and noise, unless `--no-noise`), angles recovered through
//! the calibration, rates by filtered differences, the torque limit, an integer duty, and the
//! duty taking effect the lock-step answer delay (line + answer wire times + 0.5 ms) after the
//! frame. The controller is a discrete LQR about the upright equilibrium: the analytic
//! linearisation from `rig_model`, discretised with a zero-order hold at the stream period
//! (series for `exp(A·dt)`), and the discrete Riccati equation iterated to convergence.
//!
//! It starts near the top (gymnast θ = π + 0.02 rad (the acrobot is non-minimum-phase: from 0.05 rad at rest
//! the recovery swings past the torque limit), IWIP q1 = 0.05 rad; `--initial`
//! overrides), keeps the rig file's pushes, and prints: the open-loop eigenvalues at the top,
//! the gains, the final deviation, the largest |τ|, and the energy drift of the free plant (zero
//! torque, no pushes, no stops) from the same state over the same time. Exits non-zero if the
//! plant's last second was not within `--tolerance` of upright (or it left ±0.5 rad of it, or
//! hit a stop).

use nalgebra::{DMatrix, Matrix2, Matrix2x4, RowVector4, Vector2, Vector4};
use rig_model::calibration::wrap_pi;
use rig_model::config::Push;
use rig_model::linalg::{dare, discretise, kalman_gain};
use rig_model::plant::Plant;
use rig_model::sim::State;
use rig_model::{RigFile, RigKind};

use crate::cli::CheckArgs;
use crate::physics::SimPlant;
use crate::pty::Pacer;
use crate::sensors::Sensors;

/// Settings of a check run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckOptions {
    /// Simulated seconds.
    pub seconds: f64,
    /// Largest final |deviation| counted as balanced, rad.
    pub tolerance: f64,
    /// LQR input weight (None: the rig file's).
    pub lqr_r: Option<f64>,
    /// Kalman process noise, rad/s² (None: the rig file's).
    pub accel_std: Option<f64>,
}

impl CheckOptions {
    /// `seconds` with the defaults.
    pub fn new(seconds: f64) -> Self {
        Self {
            seconds,
            tolerance: 0.1,
            lqr_r: None,
            accel_std: None,
        }
    }
}

/// What a check run found.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// Open-loop eigenvalues at the top (continuous time), (re, im).
    pub eigenvalues: Vec<(f64, f64)>,
    /// LQR gain on `[q1 − q1*, q2, q̇1, q̇2]`.
    pub gain: [f64; 4],
    /// LQR gain on the torque still acting from the previous period (the answer delay).
    pub delay_gain: f64,
    /// Spectral radius of the linear closed loop (below 1: stable).
    pub spectral_radius: f64,
    /// Initial state.
    pub initial: State,
    /// Final passive angle, rad.
    pub final_passive_rad: f64,
    /// Final deviation of the passive joint from upright, rad.
    pub final_deviation_rad: f64,
    /// Largest |deviation| over the run, rad.
    pub max_deviation_rad: f64,
    /// Largest |deviation| over the last simulated second, rad.
    pub last_second_deviation_rad: f64,
    /// Largest |motor torque| commanded, N·m.
    pub max_torque_nm: f64,
    /// Whether the passive joint reached a mechanical stop.
    pub hit_stop: bool,
    /// |E(T) − E(0)| of the free plant (zero torque, no pushes, no stops), J.
    pub free_energy_drift_j: f64,
    /// Simulated seconds.
    pub seconds: f64,
    /// Whether the balance held.
    pub balanced: bool,
}

/// Runs the check on `rig` (scenario overrides already applied, `initial` from the caller).
pub fn check(rig: &RigFile, initial: State, opts: &CheckOptions) -> rig_bus::Result<CheckReport> {
    let (seconds, tolerance) = (opts.seconds, opts.tolerance);
    let model = rig.plant_model();
    let upright = model.upright();
    let (a, b) = model.linearize();
    let eig = a.complex_eigenvalues();
    let mut eigenvalues: Vec<(f64, f64)> = eig.iter().map(|c| (c.re, c.im)).collect();
    eigenvalues.sort_by(|x, y| y.0.total_cmp(&x.0).then(y.1.total_cmp(&x.1)));

    let period_ns = u64::from(rig.link.stream_period_us) * 1000;
    let dt = period_ns as f64 / 1e9;
    let (ad, _) = discretise(&a, &b, dt);
    let (q, r) = match rig.kind() {
        RigKind::Gymnast => match rig.gymnast_controller() {
            Some(c) => (c.balance.lqr_q_diag, c.balance.lqr_r),
            None => ([100.0, 10.0, 1.0, 1.0], 1.0),
        },
        // The wheel angle itself does not matter; a small weight keeps it from drifting away.
        RigKind::Iwip => ([100.0, 0.01, 1.0, 0.01], 1.0),
    };
    let r = opts.lqr_r.unwrap_or(r);
    // The closed loop as the board runs it.
    let mut plant = SimPlant::new(rig);
    plant.set_state(initial);
    plant.release();
    let mut sensors = Sensors::from_rig(rig);
    let cal = *sensors.config();
    let pacer = Pacer::new(rig.link.baud, 1);
    let motor = rig.motor;
    let limit = rig.safety.torque_limit_nm.min(motor.stall_torque_nm);
    let stop = rig.safety.mechanical_stop_rad;
    // Rates: a steady-state Kalman filter on the quantised angles (constant-acceleration
    // process noise of the rig file's `estimator.kalman`, quantisation + noise on the
    // measurements), with the model's discretisation including the answer delay.
    let c = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
    let sa = opts
        .accel_std
        .unwrap_or(rig.estimator.kalman.process_accel_std_rad_s2)
        .max(1e-3);
    let g = nalgebra::Matrix4x2::new(0.5 * dt * dt, 0.0, 0.0, 0.5 * dt * dt, dt, 0.0, 0.0, dt);
    let w = g * g.transpose() * (sa * sa);
    let pot_q = cal.passive_pot.rad_per_count();
    let enc_q = cal.active_encoder.rad_per_edge();
    let v = Matrix2::new(
        pot_q * pot_q * (1.0 / 12.0 + cal.passive_pot.noise_std_counts.powi(2)),
        0.0,
        0.0,
        enc_q * enc_q / 12.0,
    );
    let m = kalman_gain(&ad, &c, &w, &v)
        .ok_or("the Kalman filter's Riccati iteration did not converge")?;
    // The answer's delay within the period: the old torque acts for `delay`, the new one for
    // the rest, x⁺ = Ad x + b_old u_old + b_new u. The LQR is designed on [x, u_old] so that it
    // knows about the delay.
    let nominal_delay = pacer.wire_time_ns(20 + 7) + 500_000;
    let delay_s = nominal_delay.min(period_ns) as f64 / 1e9;
    let (_, b_delay) = discretise(&a, &b, delay_s);
    let (a_rest, b_new) = discretise(&a, &b, dt - delay_s);
    let b_old = a_rest * b_delay;
    let mut a_aug = DMatrix::zeros(5, 5);
    a_aug.view_mut((0, 0), (4, 4)).copy_from(&ad);
    a_aug.view_mut((0, 4), (4, 1)).copy_from(&b_old);
    let mut b_aug = DMatrix::zeros(5, 1);
    b_aug.view_mut((0, 0), (4, 1)).copy_from(&b_new);
    b_aug[(4, 0)] = 1.0;
    let mut q_aug = DMatrix::zeros(5, 5);
    for (i, qi) in q.iter().enumerate() {
        q_aug[(i, i)] = *qi;
    }
    let r_m = DMatrix::from_element(1, 1, r);
    let p =
        dare(&a_aug, &b_aug, &q_aug, &r_m).ok_or("the LQR's Riccati iteration did not converge")?;
    let s_inv = 1.0 / (r + (b_aug.transpose() * &p * &b_aug)[0]);
    let k_aug = b_aug.transpose() * &p * &a_aug * s_inv;
    let k = RowVector4::new(k_aug[0], k_aug[1], k_aug[2], k_aug[3]);
    let k_u = k_aug[4];
    let closed = &a_aug - &b_aug * &k_aug;
    let spectral_radius = closed
        .complex_eigenvalues()
        .iter()
        .map(|c| c.norm())
        .fold(0.0, f64::max);
    let mut x_prior: Option<Vector4<f64>> = None;
    let mut u_old = 0.0f64;
    let mut max_dev = 0.0f64;
    let mut max_tau = 0.0f64;
    let mut hit_stop = false;
    let frames = (seconds / dt).round() as u64;
    let last_second = (1.0 / dt).round() as u64;
    let mut tail_dev = 0.0f64;
    for n in 1..=frames {
        let t_ns = n * period_ns;
        plant.step_to(t_ns as f64 / 1e9);
        let s = plant.state();
        if !s.is_finite() {
            return Err(format!(
                "the state became non-finite at t = {:.3} s",
                t_ns as f64 / 1e9
            )
            .into());
        }
        let dev = wrap_pi(s.q[0] - upright[0]);
        max_dev = max_dev.max(dev.abs());
        if n + last_second > frames {
            tail_dev = tail_dev.max(dev.abs());
        }
        if let Some(st) = stop {
            hit_stop |= s.q[0].abs() >= st - 1e-12;
        }
        let raw = sensors.sample(&s, plant.motor_torque());
        // Deviations from upright, the passive one wrapped (the pot wraps at ±π).
        let d1 = wrap_pi(cal.passive_pot.counts_to_angle(raw.theta_raw) - upright[0]);
        let d2 = cal.active_encoder.edges_to_angle(raw.phi_raw) - upright[1];
        let y = Vector2::new(d1, d2);
        let x = match x_prior {
            None => Vector4::new(d1, d2, 0.0, 0.0),
            Some(xp) => {
                let innov = Vector2::new(wrap_pi(y[0] - xp[0]), y[1] - xp[1]);
                xp + m * innov
            }
        };
        let tau = (-(k * x)[0] - k_u * u_old).clamp(-limit, limit);
        let cmd = motor.torque_to_command(tau);
        max_tau = max_tau.max(motor.command_to_torque(cmd).abs());
        // `$I,<d>\r\n` (when it changes) and `$F,<duty>\r\n` after the line and 0.5 ms.
        let mut answer = 5 + if cmd.duty_percent >= 100 {
            3
        } else if cmd.duty_percent >= 10 {
            2
        } else {
            1
        };
        if cmd.positive != plant.command().positive {
            answer += 6;
        }
        let line = line_len(
            raw.theta_raw,
            raw.phi_raw,
            raw.tau_raw,
            (t_ns / 1_000_000) as u32,
        );
        let delay = (pacer.wire_time_ns(line + answer) + 500_000).min(period_ns);
        plant.step_to((t_ns + delay) as f64 / 1e9);
        plant.set_command(cmd);
        let u_new = plant.motor_torque();
        x_prior = Some(ad * x + b_old * u_old + b_new * u_new);
        u_old = u_new;
    }
    let s = plant.state();
    let final_dev = wrap_pi(s.q[0] - upright[0]);

    // The free plant from the same state, without friction: energy drift with zero torque.
    let sim = SimPlant::new(rig);
    let mut free = SimPlant::with_parts(
        sim.plant().without_friction(),
        rig.simulated_motor(),
        initial,
        rig.simulation.step_s,
    );
    free.set_state(initial);
    free.release();
    free.set_pushes(Vec::<Push>::new());
    free.set_stops(None, 0.0);
    let e0 = free.energy();
    free.step_to(frames as f64 * dt);
    let drift = (free.energy() - e0).abs();

    let balanced = tail_dev <= tolerance && max_dev <= 0.5 && !hit_stop && s.is_finite();
    Ok(CheckReport {
        eigenvalues,
        gain: [k[0], k[1], k[2], k[3]],
        delay_gain: k_u,
        spectral_radius,
        initial,
        final_passive_rad: s.q[0],
        final_deviation_rad: final_dev,
        max_deviation_rad: max_dev,
        last_second_deviation_rad: tail_dev,
        max_torque_nm: max_tau,
        hit_stop,
        free_energy_drift_j: drift,
        seconds: frames as f64 * dt,
        balanced,
    })
}

/// Length of the stream line for these fields, bytes.
fn line_len(theta: u16, phi: i32, tau: u16, t_ms: u32) -> u64 {
    fn digits(mut v: u64) -> u64 {
        let mut n = 1;
        while v >= 10 {
            v /= 10;
            n += 1;
        }
        n
    }
    // `$` t `,` theta `,` phi `,` tau `\r\n`
    1 + digits(u64::from(t_ms))
        + 1
        + digits(u64::from(theta))
        + 1
        + digits(u64::from(phi.unsigned_abs()))
        + u64::from(phi < 0)
        + 1
        + digits(u64::from(tau))
        + 2
}

/// The default starting state of a check: near the top.
pub fn default_initial(rig: &RigFile) -> State {
    use nalgebra::Vector2;
    match rig.kind() {
        RigKind::Gymnast => State::new(
            Vector2::new(std::f64::consts::PI + 0.02, 0.0),
            Vector2::zeros(),
        ),
        RigKind::Iwip => State::new(Vector2::new(0.05, 0.0), Vector2::zeros()),
    }
}

/// `rig-simplant check`.
pub fn run(a: &CheckArgs) -> rig_bus::Result<()> {
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!("--seconds {}: must be a positive number", a.seconds).into());
    }
    let mut rig = RigFile::load(a.rig.as_deref())?;
    let initial = match a.scenario.initial {
        Some(i) => State::new(i.q.into(), i.qd.into()),
        None => default_initial(&rig),
    };
    a.scenario.apply(&mut rig);
    let opts = CheckOptions {
        seconds: a.seconds,
        tolerance: a.tolerance,
        lqr_r: a.lqr_r,
        accel_std: a.accel_std,
    };
    let r = check(&rig, initial, &opts)?;
    println!(
        "rig {} ({:?}), {:.3} s simulated",
        rig.rig.name,
        rig.kind(),
        r.seconds
    );
    let eig: Vec<String> = r
        .eigenvalues
        .iter()
        .map(|(re, im)| {
            if *im == 0.0 {
                format!("{re:.4}")
            } else {
                format!("{re:.4}{im:+.4}i")
            }
        })
        .collect();
    println!("open-loop eigenvalues at the top: {}", eig.join(", "));
    println!(
        "LQR gain K on [q1 - q1*, q2, q1dot, q2dot, tau_prev]: [{:.4}, {:.4}, {:.4}, {:.4}, \
         {:.4}]; closed-loop spectral radius {:.4}",
        r.gain[0], r.gain[1], r.gain[2], r.gain[3], r.delay_gain, r.spectral_radius
    );
    println!(
        "initial q = [{:.4}, {:.4}] rad, qdot = [{:.4}, {:.4}] rad/s; pushes: {}",
        r.initial.q[0],
        r.initial.q[1],
        r.initial.qd[0],
        r.initial.qd[1],
        rig.simulation.pushes.len()
    );
    println!(
        "final passive angle {:.5} rad (deviation {:+.5} rad; max |deviation| {:.4} rad, over \
         the last second {:.4} rad), max |tau| {:.3} N*m{}",
        r.final_passive_rad,
        r.final_deviation_rad,
        r.max_deviation_rad,
        r.last_second_deviation_rad,
        r.max_torque_nm,
        if r.hit_stop { ", HIT A STOP" } else { "" }
    );
    println!(
        "free plant (zero torque, no pushes, no friction) energy drift over {:.3} s: {:.3e} J",
        r.seconds, r.free_energy_drift_j
    );
    if r.balanced {
        println!("balance: OK");
        Ok(())
    } else {
        println!("balance: FAILED");
        Err(format!(
            "balance failed: max |deviation| over the last second {:.4} rad (tolerance {}), \
             over the run {:.4} rad (limit 0.5){}",
            r.last_second_deviation_rad,
            a.tolerance,
            r.max_deviation_rad,
            if r.hit_stop { ", hit a stop" } else { "" }
        )
        .into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_length_matches_the_formatter() {
        let mut buf = [0u8; rig_protocol::STREAM_LINE_MAX_LEN];
        for &(t, th, ph, ta) in &[
            (0u32, 0u16, 0i32, 0u16),
            (4, 3072, -12, 100),
            (u32::MAX, 4095, i32::MIN, 4095),
        ] {
            let n = rig_protocol::format_stream_line(&mut buf, t, th, ph, ta);
            assert_eq!(line_len(th, ph, ta, t), n as u64);
        }
    }

    #[test]
    fn both_rigs_balance() {
        for rig in [RigFile::default_gymnast(), RigFile::default_iwip()] {
            let init = default_initial(&rig);
            let r = check(&rig, init, &CheckOptions::new(5.0)).unwrap();
            assert!(r.balanced, "{}: {r:?}", rig.rig.name);
            assert!(
                r.eigenvalues.iter().any(|e| e.0 > 0.1),
                "unstable at the top"
            );
            assert!(r.free_energy_drift_j < 1e-6);
        }
    }
}
