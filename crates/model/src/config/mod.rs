//! The rig file: one TOML document describing a rig (plant, motor, sensors, link, timing,
//! estimator, controller, safety, logging, real-time settings, simulation).
//!
//! Parsing is strict — every struct has `deny_unknown_fields` — and never panics. After
//! parsing, [`RigFile::validate`] range-checks every number; each problem is reported with its
//! full dotted key (`plant.link1_mass_kg: must be > 0, got -1`). Parse errors from `toml` name
//! the key and line; errors from [`RigFile::from_path`] are prefixed with the file path.
//!
//! `[plant]` and `[controller]` depend on `rig.kind`: the kind is read first, then the whole
//! document is deserialised against that kind's schema, so a gymnast key in an IWIP file is an
//! unknown-key error. `rigs/gymnast.toml` is compiled in as [`RigFile::default_gymnast`].
//!
//! Each section's schema and checks live in its own file (`rig.rs`, `plant.rs`, …);
//! [`RigFile::validate`] runs them in file order. Checks that compare keys of two sections sit
//! with the section whose key they name.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calibration::MotorConfig;
use crate::gymnast::GymnastParams;
use crate::iwip::IwipParams;
use crate::plant::AnyPlant;

mod controller;
mod error;
mod estimator;
mod link;
mod logging;
mod motor;
mod overrides;
mod params;
mod plant;
mod realtime;
mod rig;
mod safety;
mod sensors;
mod simulation;
mod standby;
mod timing;

#[cfg(test)]
mod tests;

pub use controller::{
    BalanceConfig, BalanceMethod, ControllerConfig, GymnastControllerConfig, IwipControllerConfig,
    ObserverConfig, ObserverKind, ReferenceRate, RiseConfig, RiseOutputScale, SwingUpConfig,
    SwingUpMethod, SwitchConfig, TrajectoryConfig,
};
use error::Checker;
pub use error::{ConfigError, FieldError};
pub use estimator::{
    Backward3Config, EstimatorConfig, EstimatorKind, KalmanConfig, KalmanModel, LevantConfig,
};
pub use link::LinkConfig;
pub use logging::LoggingConfig;
pub use overrides::{parse_set, with_overrides};
pub use params::{
    tunable, LiveConfig, ParamBounds, ParamOwner, RuntimeParam, Tunable, CATALOGUE,
    DEFAULT_FOXGLOVE,
};
pub use plant::PlantConfig;
pub use realtime::{ProcessPriorities, RealtimeConfig};
pub use rig::{RigKind, RigSection};
pub use safety::{ProcessName, SafetyConfig, MAX_MISS_WINDOW_FRAMES};
pub use sensors::SensorsConfig;
pub use simulation::{Push, SimulationConfig};
pub use standby::StandbyConfig;
pub use timing::TimingConfig;

/// The gymnast rig file shipped in `rigs/gymnast.toml`, compiled in.
pub const GYMNAST_TOML: &str = include_str!("../../../../rigs/gymnast.toml");
/// The IWIP rig file shipped in `rigs/iwip.toml`, compiled in.
pub const IWIP_TOML: &str = include_str!("../../../../rigs/iwip.toml");

/// Longest stream line budgeted per cycle, bytes: `$` + t (10 digits, u32) + `,` + theta (4) +
/// `,` + phi (7 chars, ±9 999 999 edges) + `,` + tau (4) + `\r\n`.
pub const STREAM_LINE_MAX_BYTES: u32 = 31;
/// Longest PC answer per cycle, bytes: `$I,1\r\n` (direction change) + `$F,100\r\n`.
pub const ANSWER_MAX_BYTES: u32 = 14;
/// Bits on the wire per byte (8N1: start + 8 data + stop).
pub const BITS_PER_BYTE: u32 = 10;

// ---------------------------------------------------------------------------------------------
// The file

/// A parsed and validated rig file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RigFile {
    /// `[rig]`.
    pub rig: RigSection,
    /// `[plant]`.
    pub plant: PlantConfig,
    /// `[motor]`.
    pub motor: MotorConfig,
    /// `[sensors]`.
    pub sensors: SensorsConfig,
    /// `[link]`.
    pub link: LinkConfig,
    /// `[timing]`.
    pub timing: TimingConfig,
    /// `[estimator]`.
    pub estimator: EstimatorConfig,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[safety]`.
    pub safety: SafetyConfig,
    /// `[logging]`.
    pub logging: LoggingConfig,
    /// `[realtime]`.
    pub realtime: RealtimeConfig,
    /// `[simulation]`.
    pub simulation: SimulationConfig,
    /// `[live]` (optional): the live view and the run-time parameters (`params.rs`).
    pub live: LiveConfig,
    /// `[standby]` (optional): hot standby instances.
    pub standby: StandbyConfig,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Repr<P, C> {
    rig: RigSection,
    plant: P,
    motor: MotorConfig,
    sensors: SensorsConfig,
    link: LinkConfig,
    timing: TimingConfig,
    estimator: EstimatorConfig,
    controller: C,
    safety: SafetyConfig,
    logging: LoggingConfig,
    realtime: RealtimeConfig,
    simulation: SimulationConfig,
    #[serde(default)]
    live: LiveConfig,
    #[serde(default)]
    standby: StandbyConfig,
}

impl<P, C> Repr<P, C> {
    fn into_rig(self, plant: fn(P) -> PlantConfig, ctl: fn(C) -> ControllerConfig) -> RigFile {
        RigFile {
            rig: self.rig,
            plant: plant(self.plant),
            motor: self.motor,
            sensors: self.sensors,
            link: self.link,
            timing: self.timing,
            estimator: self.estimator,
            controller: ctl(self.controller),
            safety: self.safety,
            logging: self.logging,
            realtime: self.realtime,
            simulation: self.simulation,
            live: self.live,
            standby: self.standby,
        }
    }
}

/// Best-effort dotted key at a byte offset of the TOML text: the nearest `[table]` header above
/// and the key at the start of the line.
fn key_at(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let before = text.get(..offset)?;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = text.get(line_start..)?.lines().next().unwrap_or("");
    let trimmed = line.trim();
    let key = if trimmed.starts_with('[') {
        None
    } else {
        trimmed
            .split('=')
            .next()
            .map(|k| k.trim().to_string())
            .filter(|k| !k.is_empty() && !k.starts_with('#'))
    };
    // The name of a `[table]` header line (trimmed), None for any other line.
    let table = |l: &str| {
        l.starts_with('[').then(|| {
            l.trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string()
        })
    };
    let header = table(trimmed).or_else(|| {
        before
            .get(..line_start)?
            .lines()
            .rev()
            .find_map(|l| table(l.trim()))
    });
    match (header, key) {
        (Some(h), Some(k)) if !h.is_empty() => Some(format!("{h}.{k}")),
        (_, Some(k)) => Some(k),
        (Some(h), None) if !h.is_empty() => Some(h),
        _ => None,
    }
}

fn parse_error(text: &str, e: toml::de::Error) -> ConfigError {
    let key = e.span().and_then(|s| key_at(text, s.start));
    ConfigError::Parse {
        path: None,
        key,
        message: e.to_string(),
    }
}

impl RigFile {
    /// Read, parse and validate a rig file; errors are prefixed with the path.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_str(&text).map_err(|e| e.with_path(path).with_lines(&text))
    }

    /// Parse and validate rig-file text.
    #[allow(clippy::should_implement_trait)]
    pub fn from_str(text: &str) -> Result<Self, ConfigError> {
        let rig = Self::parse_unvalidated(text)?;
        rig.validate()?;
        Ok(rig)
    }

    /// Parse without range checks (for tools that want to show every problem themselves).
    pub fn parse_unvalidated(text: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| parse_error(text, e))?;
        let kind = table
            .get("rig")
            .and_then(|r| r.as_table())
            .and_then(|r| r.get("kind"));
        let kind = match kind.and_then(|k| k.as_str()) {
            Some("gymnast") => RigKind::Gymnast,
            Some("iwip") => RigKind::Iwip,
            _ => {
                let got = kind.map_or("nothing".to_string(), |k| k.to_string());
                return Err(ConfigError::Parse {
                    path: None,
                    key: Some("rig.kind".into()),
                    message: format!("must be \"gymnast\" or \"iwip\", got {got}"),
                });
            }
        };
        match kind {
            RigKind::Gymnast => {
                toml::from_str::<Repr<GymnastParams, GymnastControllerConfig>>(text)
                    .map(|r| r.into_rig(PlantConfig::Gymnast, ControllerConfig::Gymnast))
            }
            RigKind::Iwip => toml::from_str::<Repr<IwipParams, IwipControllerConfig>>(text)
                .map(|r| r.into_rig(PlantConfig::Iwip, ControllerConfig::Iwip)),
        }
        .map_err(|e| parse_error(text, e))
    }

    /// The rig file at `path`, or the compiled-in gymnast when none is given — what every
    /// process does with its `--rig` flag. The error names the file and the key.
    pub fn load(path: Option<&Path>) -> Result<Self, String> {
        match path {
            Some(p) => Self::from_path(p).map_err(|e| e.to_string()),
            None => Ok(Self::default_gymnast()),
        }
    }

    /// The compiled-in `rigs/gymnast.toml`.
    pub fn default_gymnast() -> Self {
        // The shipped file is fixed at compile time and checked by the unit tests, so this
        // cannot fail at run time on any input.
        match Self::from_str(GYMNAST_TOML) {
            Ok(r) => r,
            Err(e) => unreachable!("compiled-in rigs/gymnast.toml is invalid: {e}"),
        }
    }

    /// The compiled-in `rigs/iwip.toml`.
    pub fn default_iwip() -> Self {
        match Self::from_str(IWIP_TOML) {
            Ok(r) => r,
            Err(e) => unreachable!("compiled-in rigs/iwip.toml is invalid: {e}"),
        }
    }

    /// The rig's kind.
    pub fn kind(&self) -> RigKind {
        self.rig.kind
    }

    /// The plant model built from `[plant]`.
    pub fn plant_model(&self) -> AnyPlant {
        AnyPlant::from_rig(self)
    }

    /// The simulated (true) plant's parameters: `[plant]` with `[simulation.plant]`'s keys over
    /// it. The error names the bad key (`simulation.plant: unknown field ...`).
    pub fn simulated_plant_config(&self) -> Result<PlantConfig, String> {
        let Some(over) = &self.simulation.plant else {
            return Ok(self.plant);
        };
        let merged = overlay(&self.plant, over).map_err(|e| format!("simulation.plant: {e}"))?;
        match self.plant {
            PlantConfig::Gymnast(_) => merged.try_into().map(PlantConfig::Gymnast),
            PlantConfig::Iwip(_) => merged.try_into().map(PlantConfig::Iwip),
        }
        .map_err(|e| format!("simulation.plant: {}", e.message()))
    }

    /// The plant the simulator integrates: [`RigFile::simulated_plant_config`] (the model in
    /// `[plant]` where the rig file has no `[simulation.plant]`).
    pub fn simulated_plant(&self) -> AnyPlant {
        match self.simulated_plant_config() {
            Ok(p) => AnyPlant::from_config(&p),
            // Validation refuses such a file; an unvalidated one simulates the model.
            Err(_) => self.plant_model(),
        }
    }

    /// The simulated motor: `[motor]` with `[simulation.motor]`'s keys over it.
    pub fn simulated_motor_config(&self) -> Result<MotorConfig, String> {
        let Some(over) = &self.simulation.motor else {
            return Ok(self.motor);
        };
        overlay(&self.motor, over)
            .map_err(|e| format!("simulation.motor: {e}"))?
            .try_into()
            .map_err(|e: toml::de::Error| format!("simulation.motor: {}", e.message()))
    }

    /// The motor the simulator drives: [`RigFile::simulated_motor_config`], or `[motor]`.
    pub fn simulated_motor(&self) -> MotorConfig {
        self.simulated_motor_config().unwrap_or(self.motor)
    }

    /// The rig file as TOML text, checked to read back as this rig (so a process started on
    /// it runs what was meant).
    pub fn to_toml(&self) -> Result<String, String> {
        let text = toml::to_string(self).map_err(|e| format!("cannot write the rig file: {e}"))?;
        let back = Self::from_str(&text).map_err(|e| format!("generated rig file invalid: {e}"))?;
        if back != *self {
            return Err("generated rig file does not read back identically".into());
        }
        Ok(text)
    }

    /// Makes `plant` the simulated plant (all of `[simulation.plant]`); the model in `[plant]`
    /// stays. Refused, with the reason, when `plant` is of another kind than the rig.
    pub fn set_simulated_plant(&mut self, plant: &PlantConfig) -> Result<(), String> {
        if std::mem::discriminant(plant) != std::mem::discriminant(&self.plant) {
            return Err(format!("the simulated plant must be a {:?}", self.kind()));
        }
        self.simulation.plant =
            Some(toml::Table::try_from(plant).map_err(|e| format!("simulation.plant: {e}"))?);
        Ok(())
    }

    /// Makes `motor` the simulated motor (all of `[simulation.motor]`); `[motor]` stays.
    pub fn set_simulated_motor(&mut self, motor: &MotorConfig) -> Result<(), String> {
        self.simulation.motor =
            Some(toml::Table::try_from(motor).map_err(|e| format!("simulation.motor: {e}"))?);
        Ok(())
    }

    /// Gymnast controller gains, if this is a gymnast rig.
    pub fn gymnast_controller(&self) -> Option<&GymnastControllerConfig> {
        match &self.controller {
            ControllerConfig::Gymnast(c) => Some(c),
            ControllerConfig::Iwip(_) => None,
        }
    }

    /// IWIP controller gains, if this is an IWIP rig.
    pub fn iwip_controller(&self) -> Option<&IwipControllerConfig> {
        match &self.controller {
            ControllerConfig::Iwip(c) => Some(c),
            ControllerConfig::Gymnast(_) => None,
        }
    }

    /// Range-check every value; all problems are returned at once.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut v = Checker::default();
        self.rig.check(&mut v);
        self.plant.check(&mut v);
        motor::check(&self.motor, &mut v);
        self.sensors.check(&mut v);
        self.link.check(&mut v);
        self.timing.check(&mut v, &self.link);
        self.estimator.check(&mut v, &self.link);
        self.controller.check(&mut v, &self.link, &self.safety);
        self.safety.check(&mut v, &self.motor);
        self.logging.check(&mut v);
        self.realtime.check(&mut v);
        self.simulation.check(&mut v, &self.link, &self.safety);
        self.live.check(&mut v, self);
        self.standby
            .check(&mut v, self.timing.actuation_deadline_us);
        // The simulated plant and motor pass the same checks as the model's, under their keys.
        let mut sim = Checker::default();
        match self.simulated_plant_config() {
            Ok(p) => p.check(&mut sim),
            Err(e) => sim.err("plant", e.trim_start_matches("simulation.plant: ").into()),
        }
        match self.simulated_motor_config() {
            Ok(m) => motor::check(&m, &mut sim),
            Err(e) => sim.err("motor", e.trim_start_matches("simulation.motor: ").into()),
        }
        // Only what the overrides made wrong: a bad `[plant]` value is reported once, as its own.
        let own = |e: &FieldError| {
            let section = if e.key.starts_with("plant") {
                &self.simulation.plant
            } else {
                &self.simulation.motor
            };
            section.is_some()
                && !v
                    .errors
                    .iter()
                    .any(|b| b.key == e.key && b.message == e.message)
        };
        let sim: Vec<FieldError> = sim.errors.into_iter().filter(own).collect();
        for e in sim {
            v.err(&format!("simulation.{}", e.key), e.message);
        }
        if v.errors.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                path: None,
                errors: v.errors,
            })
        }
    }
}

/// `base` as a TOML table with `over`'s keys put over it, sub-tables merged key by key.
fn overlay<T: Serialize>(base: &T, over: &toml::Table) -> Result<toml::Table, String> {
    fn merge(into: &mut toml::Table, over: &toml::Table) {
        for (k, v) in over {
            match (into.get_mut(k), v) {
                (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
                _ => {
                    into.insert(k.clone(), v.clone());
                }
            }
        }
    }
    let mut t = toml::Table::try_from(base).map_err(|e| e.to_string())?;
    merge(&mut t, over);
    Ok(t)
}

impl std::str::FromStr for RigFile {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RigFile::from_str(s)
    }
}
