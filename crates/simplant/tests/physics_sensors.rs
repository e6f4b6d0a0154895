//! Tests of the plant physics (`physics.rs`) and the sensor models (`sensors.rs`): energy,
//! held torque, pushes, stops, backlash, calibration round trips and seeded noise, and that
//! the in-process closed loop (`rig_sim::closed_loop`) reads the same raw counts as the
//! simulated board.

use nalgebra::Vector2;
use rig_model::calibration::MotorCommand;
use rig_model::config::Push;
use rig_model::sim::State;
use rig_model::{Plant, RigFile};
use rig_simplant::board_loop::PlantHook;
use rig_simplant::hook::SimHook;
use rig_simplant::physics::SimPlant;
use rig_simplant::sensors::{current_counts, encoder_edges, pot_counts, Sensors};

/// A shipped rig whose simulated plant is the model: no friction, for the energy checks.
fn frictionless(mut rig: RigFile) -> RigFile {
    rig.simulation.plant = None;
    rig
}

#[test]
fn free_plant_conserves_energy_and_lands_on_time() {
    let rig = frictionless(RigFile::default_gymnast());
    let mut p = SimPlant::new(&rig);
    let e0 = p.energy();
    for k in 1..=2500 {
        p.step_to(k as f64 * 0.004);
    }
    assert!((p.time() - 10.0).abs() < 1e-9);
    assert!((p.energy() - e0).abs() < 1e-8, "{} vs {e0}", p.energy());
}

#[test]
fn duty_and_direction_give_held_torque() {
    let rig = frictionless(RigFile::default_gymnast());
    let mut p = SimPlant::new(&rig);
    p.set_direction(false);
    p.set_duty(50);
    assert!((p.motor_torque() + 3.823).abs() < 1e-12);
    p.set_duty(250);
    assert_eq!(p.command().duty_percent, 100);
    p.stop_motor();
    assert_eq!(p.motor_torque(), 0.0);
    // Constant torque from rest: the work done equals the energy gained (to RK4 accuracy).
    p.set_state(State::new(Vector2::new(0.0, 0.0), Vector2::zeros()));
    p.set_command(MotorCommand {
        duty_percent: 5,
        positive: true,
    });
    let tau = p.motor_torque();
    let e0 = p.energy();
    p.step_to(0.5);
    let work = tau * p.state().q[1];
    assert!((p.energy() - e0 - work).abs() < 1e-8);
}

#[test]
fn pushes_act_on_the_passive_joint_at_their_times() {
    let rig = RigFile::default_iwip();
    let mut p = SimPlant::new(&rig);
    assert!(p.is_held());
    p.step_to(7.0);
    // Held: nothing moves, pushes do not count yet.
    assert_eq!(p.state().q, Vector2::new(0.16, 0.0));
    p.set_duty(1);
    p.set_duty(0);
    assert!(!p.is_held());
    let t0 = p.time();
    assert_eq!(p.push_torque_at(t0 + 6.01), 0.3);
    assert_eq!(p.push_torque_at(t0 + 14.02), -0.3);
    assert_eq!(p.push_torque_at(t0 + 5.99), 0.0);
    assert_eq!(p.push_torque_at(t0 + 6.06), 0.0);

    // An impulse J on the passive joint of a frictionless IWIP changes the total angular
    // momentum d11 q̇1 + I2 q̇2 by J (gravity adds ∫ m̄ g sin q1 dt, small near upright).
    let mut q = SimPlant::new(&frictionless(rig));
    q.set_stops(None, 0.0);
    q.release();
    q.set_state(State::new(Vector2::zeros(), Vector2::zeros()));
    q.set_pushes(vec![Push {
        t_s: 0.0,
        torque_nm: 0.5,
        duration_s: 0.01,
    }]);
    q.step_to(0.01);
    let s = q.state();
    let d = q.plant().mass_matrix(&s.q);
    let momentum = (d * s.qd)[0];
    assert!((momentum - 0.005).abs() < 1e-5, "{momentum}");
}

#[test]
fn stops_hold_the_pendulum_and_keep_the_wheel_speed() {
    let rig = RigFile::default_iwip();
    let mut p = SimPlant::new(&rig);
    p.release();
    p.set_state(State::new(Vector2::new(0.19, 0.0), Vector2::new(5.0, 20.0)));
    p.step_to(0.01);
    let s = p.state();
    assert_eq!(s.q[0], 0.2);
    assert_eq!(s.qd[0], 0.0);
    // Absolute wheel speed q̇1 + q̇2 is unchanged by the impact (about 25 rad/s).
    assert!((s.qd[0] + s.qd[1] - 25.0).abs() < 0.05, "{:?}", s.qd);
    p.step_to(2.0);
    assert!(p.state().q[0] <= 0.2 && p.state().q[0] > 0.19);
}

#[test]
fn backlash_delays_torque_after_reversal() {
    let mut rig = RigFile::default_gymnast();
    rig.motor.backlash_rad = 0.02;
    let mut p = SimPlant::new(&rig);
    p.set_state(State::new(Vector2::new(0.0, 0.0), Vector2::zeros()));
    p.set_command(MotorCommand {
        duty_percent: 10,
        positive: true,
    });
    // Gap 0.01 rad to cross at 10 % × 40 rad/s = 4 rad/s → 2.5 ms with no torque.
    p.step_to(0.002);
    assert_eq!(p.transmitted_torque(), 0.0);
    p.step_to(0.004);
    assert!((p.transmitted_torque() - 0.7646).abs() < 1e-12);
    p.set_direction(false);
    p.step_to(0.006);
    assert_eq!(p.transmitted_torque(), 0.0);
    p.step_to(0.012);
    assert!((p.transmitted_torque() + 0.7646).abs() < 1e-12);
}

#[test]
fn sensor_round_trips_through_calibration() {
    let rig = RigFile::default_gymnast();
    let c = &rig.sensors;
    for i in -300..=300 {
        let a = i as f64 * 0.021;
        let n = pot_counts(&c.passive_pot, a, 0.0);
        assert!(n <= 4095);
        let back = c.passive_pot.counts_to_angle(n);
        let err = rig_model::calibration::wrap_pi(back - a).abs();
        assert!(
            err <= c.passive_pot.rad_per_count() * 0.5 + 1e-12,
            "{a} {n} {back}"
        );
        let e = encoder_edges(&c.active_encoder, a);
        let back = c.active_encoder.edges_to_angle(e);
        assert!(a - back >= -1e-12 && a - back < c.active_encoder.rad_per_edge() + 1e-12);
    }
    // Hanging reads 1024, upright 3072, a full turn wraps.
    assert_eq!(pot_counts(&c.passive_pot, 0.0, 0.0), 1024);
    assert_eq!(pot_counts(&c.passive_pot, std::f64::consts::PI, 0.0), 3072);
    assert_eq!(
        pot_counts(&c.passive_pot, -std::f64::consts::FRAC_PI_2 - 1e-9, 0.0),
        0
    );
    assert_eq!(
        pot_counts(&c.passive_pot, -std::f64::consts::FRAC_PI_2 - 0.002, 0.0),
        4095
    );
    assert_eq!(encoder_edges(&c.active_encoder, std::f64::consts::TAU), 896);
    assert_eq!(encoder_edges(&c.active_encoder, f64::NAN), 0);
    assert_eq!(encoder_edges(&c.active_encoder, 1e12), i32::MAX);
    // Current: magnitude with the direction's sign; saturates at 4095 (about 2.2 N·m).
    for &t in &[-2.0, -0.5, 0.0, 0.7, 2.1] {
        let n = current_counts(&c.current, t, 0.0);
        let back = c.current.counts_to_torque(n, t >= 0.0);
        assert!((back - t).abs() <= c.current.nm_per_count * 0.5 + 1e-12);
    }
    assert_eq!(current_counts(&c.current, 3.823, 0.0), 4095);
    assert_eq!(current_counts(&c.current, f64::NAN, 0.0), 0);
    // IWIP: upright is mid-scale.
    let i = RigFile::default_iwip();
    assert_eq!(pot_counts(&i.sensors.passive_pot, 0.0, 0.0), 2048);
}

#[test]
fn noise_is_seeded_and_has_the_configured_spread() {
    let rig = RigFile::default_gymnast();
    let s = State::new(Vector2::new(0.3, 0.0), Vector2::zeros());
    let mut a = Sensors::from_rig(&rig);
    let mut b = Sensors::from_rig(&rig);
    let xa: Vec<_> = (0..1000).map(|_| a.sample(&s, 1.0)).collect();
    let xb: Vec<_> = (0..1000).map(|_| b.sample(&s, 1.0)).collect();
    assert_eq!(xa, xb);
    let ideal = rig.sensors.passive_pot.angle_to_counts(0.3);
    let var: f64 = xa
        .iter()
        .map(|r| (r.theta_raw as f64 - ideal).powi(2))
        .sum::<f64>()
        / xa.len() as f64;
    // 0.5-count Gaussian plus rounding (1/12): about 0.33.
    assert!(var > 0.2 && var < 0.5, "{var}");
    let mut quiet = rig.sensors;
    quiet.passive_pot.noise_std_counts = 0.0;
    quiet.current.noise_std_counts = 0.0;
    let mut q = Sensors::new(&quiet);
    let r = q.sample(&s, 1.0);
    assert_eq!(r.theta_raw as f64, ideal.round());
    assert_eq!(r.phi_raw, 0);
}

/// The in-process harness's measurement (`rig_sim::closed_loop::measure`, with the sensors
/// `closed_loop::run` builds for the rig file's seed) and the simulated board's stream sample
/// (`SimHook::sample`) give the same encoder edges and ADC counts, frame by frame, for the same
/// plant state, motor torque and seed: noise draws included, encoder floored in both. The
/// trajectory swings θ across the pot's wrap and φ through negative, fractional edge counts.
#[test]
fn harness_and_board_read_the_same_raw_counts() {
    for rig in [RigFile::default_gymnast(), RigFile::default_iwip()] {
        let enc = rig.sensors.active_encoder;
        let mut plant = SimPlant::new(&rig);
        plant.release();
        plant.set_stops(None, 0.0);
        plant.set_state(State::new(Vector2::new(0.2, 0.1), Vector2::new(6.0, -3.0)));
        let mut board = SimHook::new(plant, Sensors::from_rig(&rig), 0, false, ());
        let mut harness = rig_sim::closed_loop::board_sensors(&rig, rig.sensors.noise_seed, 0.0);
        let period_ns = u64::from(rig.link.stream_period_us) * 1000;
        let (mut rounding_differs, mut wrapped, mut negative) = (0, false, false);
        for k in 1..=1000u64 {
            let raw = board.sample(k * period_ns);
            let x = board.plant().state();
            let tau = board.plant().motor_torque();
            let t = k as f64 * rig.link.period_s();
            let m = rig_sim::closed_loop::measure(&rig, &mut harness, &x, tau, k, t);
            assert_eq!(
                (m.theta_raw, m.phi_raw, m.tau_raw),
                (raw.theta_raw, raw.phi_raw, raw.tau_raw),
                "{}: frame {k}, state {x:?}, torque {tau} N*m",
                rig.rig.name
            );
            let ideal = enc.angle_to_edges(x.q[1]);
            rounding_differs += u32::from(ideal.round() != ideal.floor());
            negative |= ideal < -1.0;
            wrapped |= raw.theta_raw < 200 || raw.theta_raw > 3900;
            // Torque both ways and off, so the current sense reads (and draws noise) too.
            let duty = [0u8, 30, 70][(k / 50 % 3) as usize];
            board.actuation(k * period_ns, duty, k / 150 % 2 == 0);
        }
        // The comparison would have caught the old harness's rounding of the edges.
        assert!(rounding_differs > 100 && negative, "{}", rig.rig.name);
        if rig.kind() == rig_model::RigKind::Gymnast {
            assert!(wrapped, "the gymnast's pot did not wrap");
        }
    }
}

/// The simulator's friction (rigs/gymnast.toml) brings a gymnast that fell from the handstand
/// back to rest inside the supervisor's arm envelope, so that `rig arm` works again; the
/// controllers' model keeps no friction. (Without friction it swings for ever.)
#[test]
fn a_fallen_gymnast_comes_to_rest_inside_the_arm_envelope() {
    let rig = RigFile::default_gymnast();
    assert_eq!(rig.plant_model().friction().passive_coulomb_nm, 0.0);
    let mut p = SimPlant::new(&rig);
    p.set_state(State::new(Vector2::new(3.1, 0.05), Vector2::zeros()));
    let mut inside_since = None;
    let mut t = 0.0;
    while t < 120.0 {
        t += 0.02;
        p.step_to(t);
        let s = p.state();
        let theta = rig_model::calibration::wrap_pi(s.q[0]);
        let armable = rig.safety.in_arm_envelope(theta, [s.qd[0], s.qd[1]]);
        inside_since = if armable {
            inside_since.or(Some(t))
        } else {
            None
        };
    }
    let since = inside_since.expect("still outside the arm envelope after 120 s");
    println!("inside the arm envelope for good from {since:.1} s after the fall");
    assert!(since < 60.0, "{since} s");
}

/// `rig sim reset` of a plant held until the first command holds it again at its initial
/// state until the next non-zero duty (as `rig chaos --keep-balance` puts a fallen gymnast
/// back up); without the hold it is let go at once, as before.
#[test]
fn a_reset_holds_again_a_plant_that_was_held_at_the_start() {
    let mut rig = RigFile::default_gymnast();
    rig.simulation.hold_until_command = true;
    rig.simulation.initial_q_rad = [3.2, 0.0];
    let mut p = SimPlant::new(&rig);
    assert!(p.is_held());
    p.set_duty(5);
    assert!(!p.is_held());
    p.set_duty(0);
    p.step_to(1.0);
    assert!(
        (p.state().q[0] - 3.2).abs() > 0.1,
        "it fell: {:?}",
        p.state().q
    );
    p.reset_motion();
    assert!(p.is_held(), "held again after the reset");
    p.step_to(2.0);
    assert_eq!(p.state().q[0], 3.2, "held where the reset put it");
    p.set_duty(5);
    assert!(!p.is_held());

    rig.simulation.hold_until_command = false;
    let mut free = SimPlant::new(&rig);
    free.step_to(1.0);
    free.reset_motion();
    assert!(!free.is_held());
}
