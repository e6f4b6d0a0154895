//! What the closed-loop tests share: `rig-estimator` and `rig-controller` in `rig-sim`'s loop
//! (the two adapters), one run of it, the gymnast's balance start and its distance from the
//! handstand.
#![allow(dead_code)]

use nalgebra::Vector2;
use rig_bus::msg::{Command, Measurement, State as BusState};
use rig_controller::Controller;
use rig_estimator::Estimator;
use rig_model::config::RigFile;
use rig_model::sim::State;
use rig_sim::closed_loop::Options;
use rig_sim::trace::Sample;
use rig_sim::{ControlLaw, StateEstimator, Trace};

/// `rig-estimator` in the loop.
pub struct Est(pub Estimator);

impl StateEstimator for Est {
    fn reset(&mut self) {
        self.0.reset();
    }
    fn step(&mut self, m: &Measurement) -> BusState {
        self.0.step(m)
    }
}

/// `rig-controller` in the loop.
pub struct Law(pub Controller);

impl ControlLaw for Law {
    fn reset(&mut self) {
        self.0.reset();
    }
    fn step(&mut self, s: &BusState) -> Command {
        self.0.step(s)
    }
}

/// One closed loop with the rig file's estimator and controller.
pub fn run(rig: &RigFile, opts: &Options) -> Result<Trace, String> {
    let mut est = Est(Estimator::from_rig(rig)?);
    let mut law = Law(Controller::from_rig(rig)?);
    rig_sim::closed_loop::run(rig, opts, &mut est, &mut law)
}

/// The gymnast 3.6° past the handstand, its elbow bent −9°, at rest: a balance run's start.
pub fn balance_start() -> State {
    State::new(
        Vector2::new(183.6f64.to_radians(), (-9.0f64).to_radians()),
        Vector2::zeros(),
    )
}

/// θ − π, wrapped: how far the gymnast is from the handstand at a sample, rad.
pub fn tilt(s: &Sample) -> f64 {
    rig_model::calibration::wrap_pi(s.truth.q[0] - std::f64::consts::PI)
}

/// The largest |[`tilt`]| from `from_s` seconds on, rad.
pub fn worst_tilt(samples: &[Sample], from_s: f64) -> f64 {
    samples
        .iter()
        .filter(|s| s.t >= from_s)
        .map(|s| tilt(s).abs())
        .fold(0.0, f64::max)
}

/// The `key=value;...` settings in the environment variable `var` (none if unset).
pub fn env_sets(var: &str) -> Vec<(String, String)> {
    std::env::var(var)
        .unwrap_or_default()
        .split(';')
        .filter(|s| !s.trim().is_empty())
        .map(|s| rig_model::config::parse_set(s).unwrap())
        .collect()
}

/// The rig files (`*.toml`) in the directory the environment variable `var` names (else
/// `default`), sorted: the plants `rig scenario gymnast-robust --save-rigs DIR` wrote.
pub fn rig_files(var: &str, default: &str) -> Vec<std::path::PathBuf> {
    let dir = std::env::var(var).unwrap_or_else(|_| default.into());
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{dir}: {e} (write the plants with --save-rigs)"))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    paths
}

/// `iwip-push`'s run: released at rest from q1 = 0.16 rad, 30 s, with the rig file's pushes.
pub fn iwip_push_options(rig: &RigFile) -> Options {
    let x0 = State::new(Vector2::new(0.16, 0.0), Vector2::zeros());
    let mut opts = Options::board(rig, x0, 30.0);
    opts.pushes = rig.simulation.pushes.clone();
    opts
}
