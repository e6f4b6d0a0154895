//! The physics behind the emulated board: [`SimHook`] joins the plant ([`SimPlant`]) and the
//! sensor models ([`Sensors`]) into the [`PlantHook`] that both board loops (real-time
//! [`crate::board_loop::BoardLoop`], lock-step [`crate::lockstep::LockStepLoop`]) drive.
//!
//! Time: the loops hand the hook nanosecond times in their own clock (CLOCK_MONOTONIC in real
//! time, a virtual clock in lock-step); the hook subtracts its origin and turns the integer
//! nanoseconds into simulated seconds by one exact division, so the physics sees the same
//! `f64` times whenever the integer times are the same. The board's millisecond stamp is the
//! integer simulated time in ms since the board's last power-up (wrapping at 2³²), and its
//! encoder count (`phi_raw`) counts edges since that power-up: both start at 0 when the process
//! starts, and again after [`PlantHook::power_cycle`] (a real board keeps them in RAM), while
//! the plant's simulated time, its true angles and the truth's `t_sim_s` go on unchanged.
//! [`Truth::linked`] follows [`PlantHook::link_state`].
//!
//! Every stream period the hook advances the plant to the period's time, samples the sensors
//! from the true state, and hands the frame's truth ([`Truth`], plus the raw counts) to a
//! [`TruthSink`] (bus publisher, CSV file, test collector). A duty/direction change advances the
//! plant to the change's time first and then changes the held torque (zero-order hold).

use std::io::{self, Write};

use rig_bus::msg::Truth;

use crate::board::StreamSample;
use crate::board_loop::PlantHook;
use crate::physics::SimPlant;
use crate::pty::monotonic_ns;
use crate::sensors::{encoder_edges, Sensors};

/// Where the hook sends each frame's truth.
pub trait TruthSink {
    /// One stream period: the true state at the frame's time and the raw counts the board
    /// reported (or would have, when not streaming).
    fn frame(&mut self, truth: &Truth, raw: &StreamSample);

    /// Real time only: how late the period's tick was processed, ns (wall clock; statistics).
    fn tick_late(&mut self, _late_ns: u64) {}

    /// Lock-step only: wall time the PC took to answer a frame, or a time-out.
    fn answered(&mut self, _wait_ns: u64, _timed_out: bool) {}
}

/// A sink that keeps nothing.
impl TruthSink for () {
    fn frame(&mut self, _truth: &Truth, _raw: &StreamSample) {}
}

/// Sinks can be combined: both get every call.
impl<A: TruthSink, B: TruthSink> TruthSink for (A, B) {
    fn frame(&mut self, truth: &Truth, raw: &StreamSample) {
        self.0.frame(truth, raw);
        self.1.frame(truth, raw);
    }
    fn tick_late(&mut self, late_ns: u64) {
        self.0.tick_late(late_ns);
        self.1.tick_late(late_ns);
    }
    fn answered(&mut self, wait_ns: u64, timed_out: bool) {
        self.0.answered(wait_ns, timed_out);
        self.1.answered(wait_ns, timed_out);
    }
}

/// A sink from a closure over the truth and the raw counts.
pub struct FnSink<F>(pub F);

impl<F: FnMut(&Truth, &StreamSample)> TruthSink for FnSink<F> {
    fn frame(&mut self, truth: &Truth, raw: &StreamSample) {
        (self.0)(truth, raw)
    }
}

/// Header of the `--truth-out` CSV file.
pub const CSV_HEADER: &str = "t_sim_s,t_board_ms,theta,phi,theta_dot,phi_dot,tau_applied,\
tau_push,energy,duty,direction,stopped,theta_raw,phi_raw,tau_raw\n";

/// Writes one CSV row per frame. Floats are printed in Rust's shortest round-trip form, so two
/// files are byte-identical exactly when the values are bit-identical. Buffered; no allocation
/// per row. A write error is remembered (and reported by [`CsvTruth::finish`]) and stops output.
pub struct CsvTruth<W: Write> {
    out: io::BufWriter<W>,
    error: Option<io::Error>,
}

impl<W: Write> CsvTruth<W> {
    /// Writes the header.
    pub fn new(out: W) -> Self {
        let mut out = io::BufWriter::with_capacity(1 << 16, out);
        let error = out.write_all(CSV_HEADER.as_bytes()).err();
        Self { out, error }
    }

    /// Flushes; the first write error if any.
    pub fn finish(&mut self) -> io::Result<()> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.out.flush()
    }
}

impl<W: Write> TruthSink for CsvTruth<W> {
    fn frame(&mut self, t: &Truth, raw: &StreamSample) {
        if self.error.is_some() {
            return;
        }
        let r = writeln!(
            self.out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            t.t_sim_s,
            t.t_board_ms,
            t.theta,
            t.phi,
            t.theta_dot,
            t.phi_dot,
            t.tau_applied,
            t.tau_push,
            t.energy,
            t.duty,
            t.direction,
            t.stopped,
            raw.theta_raw,
            raw.phi_raw,
            raw.tau_raw
        );
        if let Err(e) = r {
            self.error = Some(e);
        }
    }
}

/// Simulated seconds of an integer number of nanoseconds (one correctly rounded division).
#[inline]
pub fn ns_to_s(ns: u64) -> f64 {
    ns as f64 / 1e9
}

/// The plant and its sensors, as the board loops see them.
pub struct SimHook<S> {
    plant: SimPlant,
    sensors: Sensors,
    origin_ns: u64,
    measure_lateness: bool,
    streaming: bool,
    stopped: bool,
    linked: bool,
    /// Simulated ns at the board's last power-up: its millisecond clock counts from here.
    board_epoch_ns: u64,
    /// Encoder edges of the true angle at the board's last power-up.
    phi_raw_offset: i32,
    frames: u64,
    /// `$F` commands executed, for [`Truth::duty_commands`].
    duty_commands: u32,
    truth: Truth,
    raw: StreamSample,
    sink: S,
}

impl<S: TruthSink> SimHook<S> {
    /// A hook whose simulated time 0 is the loop's time `origin_ns`. With `measure_lateness`
    /// (real time), each period's processing delay against CLOCK_MONOTONIC goes to
    /// [`TruthSink::tick_late`]; lock-step must leave it off (the loop's clock is virtual).
    pub fn new(
        plant: SimPlant,
        sensors: Sensors,
        origin_ns: u64,
        measure_lateness: bool,
        sink: S,
    ) -> Self {
        Self {
            plant,
            sensors,
            origin_ns,
            measure_lateness,
            streaming: false,
            stopped: false,
            linked: true,
            board_epoch_ns: 0,
            phi_raw_offset: 0,
            frames: 0,
            duty_commands: 0,
            truth: Truth::default(),
            raw: StreamSample::default(),
            sink,
        }
    }

    /// Moves the origin (real time: the loop's start).
    pub fn set_origin(&mut self, origin_ns: u64) {
        self.origin_ns = origin_ns;
    }

    /// The plant.
    pub fn plant(&self) -> &SimPlant {
        &self.plant
    }

    /// The plant, mutably.
    pub fn plant_mut(&mut self) -> &mut SimPlant {
        &mut self.plant
    }

    /// The sink.
    pub fn sink(&self) -> &S {
        &self.sink
    }

    /// The sink, mutably.
    pub fn sink_mut(&mut self) -> &mut S {
        &mut self.sink
    }

    /// The last frame's truth.
    pub fn last_truth(&self) -> &Truth {
        &self.truth
    }

    /// The last frame's raw counts.
    pub fn last_raw(&self) -> &StreamSample {
        &self.raw
    }

    /// Periods sampled so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Simulated time reached, s.
    pub fn sim_time_s(&self) -> f64 {
        self.plant.time()
    }

    fn sim_ns(&self, t_ns: u64) -> u64 {
        t_ns.saturating_sub(self.origin_ns)
    }
}

impl<S: TruthSink> PlantHook for SimHook<S> {
    fn sample(&mut self, now_ns: u64) -> StreamSample {
        if self.measure_lateness {
            self.sink.tick_late(monotonic_ns().saturating_sub(now_ns));
        }
        let sim_ns = self.sim_ns(now_ns);
        let t = ns_to_s(sim_ns);
        self.plant.step_to(t);
        let state = self.plant.state();
        let tau = self.plant.motor_torque();
        let raw = self.sensors.sample(&state, tau);
        let cmd = self.plant.command();
        // `as u32` keeps the low 32 bits: the board's millisecond counter wraps.
        let t_ms = (sim_ns.saturating_sub(self.board_epoch_ns) / 1_000_000) as u32;
        self.raw = StreamSample {
            t_ms,
            theta_raw: raw.theta_raw,
            // An edge counter since power-up (a real board's i32 wraps).
            phi_raw: raw.phi_raw.wrapping_sub(self.phi_raw_offset),
            tau_raw: raw.tau_raw,
        };
        self.truth = Truth {
            t_sim_s: t,
            t_board_ms: t_ms,
            duty: cmd.duty_percent,
            direction: u8::from(cmd.positive),
            stopped: u8::from(self.stopped),
            linked: u8::from(self.linked),
            theta: state.q[0],
            phi: state.q[1],
            theta_dot: state.qd[0],
            phi_dot: state.qd[1],
            tau_applied: tau,
            tau_push: self.plant.push_torque_at(t),
            energy: self.plant.energy(),
            duty_commands: self.duty_commands,
            _pad: [0; 4],
        };
        self.frames += 1;
        self.sink.frame(&self.truth, &self.raw);
        self.raw
    }

    fn actuation(&mut self, t_ns: u64, duty: u8, direction: bool) {
        let t = ns_to_s(self.sim_ns(t_ns));
        self.plant.step_to(t);
        self.plant.set_direction(direction);
        self.plant.set_duty(duty);
    }

    fn duty_command(&mut self, _t_ns: u64) {
        self.duty_commands = self.duty_commands.wrapping_add(1);
    }

    fn board_state(&mut self, streaming: bool, stopped: bool) {
        self.streaming = streaming;
        self.stopped = stopped;
    }

    fn answered(&mut self, wait_ns: u64, timed_out: bool) {
        self.sink.answered(wait_ns, timed_out);
    }

    fn power_cycle(&mut self, t_ns: u64) {
        let sim_ns = self.sim_ns(t_ns);
        self.plant.step_to(ns_to_s(sim_ns));
        self.board_epoch_ns = sim_ns;
        let cal = &self.sensors.config().active_encoder;
        self.phi_raw_offset = encoder_edges(cal, self.plant.state().q[1]);
    }

    fn link_state(&mut self, linked: bool) {
        self.linked = linked;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::RigFile;

    #[test]
    fn power_cycle_restarts_the_board_clock_and_encoder_count_only() {
        let mut rig = RigFile::default_gymnast();
        rig.simulation.initial_q_rad = [0.3, 0.5];
        rig.simulation.hold_until_command = false;
        let origin = 1_000;
        let plant = SimPlant::new(&rig);
        let sensors = Sensors::from_rig(&rig);
        let mut h = SimHook::new(plant, sensors, origin, false, ());
        let enc = rig.sensors.active_encoder;

        let before = h.sample(origin + 2_000_000_000);
        assert_eq!(before.t_ms, 2000);
        assert_eq!(before.phi_raw, encoder_edges(&enc, h.last_truth().phi));
        assert_eq!(h.last_truth().linked, 1);

        h.power_cycle(origin + 2_000_500_000);
        let phi_at_cycle = h.plant().state().q[1];
        let after = h.sample(origin + 2_004_500_000);
        let truth = *h.last_truth();
        // The board's clock and count restarted; the plant's time and angles did not.
        assert_eq!(after.t_ms, 4);
        assert_eq!(truth.t_board_ms, 4);
        assert_eq!(truth.t_sim_s, 2.0045);
        assert_eq!(
            after.phi_raw,
            encoder_edges(&enc, truth.phi) - encoder_edges(&enc, phi_at_cycle)
        );
        assert!(after.phi_raw.abs() < before.phi_raw.abs().max(1));
        assert_eq!(truth.phi, h.plant().state().q[1]);

        h.link_state(false);
        h.sample(origin + 2_008_500_000);
        assert_eq!(h.last_truth().linked, 0);
        h.link_state(true);
        h.sample(origin + 2_012_500_000);
        assert_eq!(h.last_truth().linked, 1);
    }
}
