//! `[live]`: the live view (`rig-bridge`, Foxglove over WebSocket) and the parameters that may
//! change while the stack runs.
//!
//! ```toml
//! [live]
//! foxglove = "127.0.0.1:8765"   # or "off"
//! remote_arm = false            # a Foxglove client may disarm and e-stop; arm only if true
//! [live.params]                 # absent: every key of the catalogue with its default bounds
//! "controller.balance.lqr_r" = { min = 0.1, max = 10.0, unit = "1/(N m)^2" }
//! ```
//!
//! Only keys of [`CATALOGUE`] can be run-time parameters: each names the process that applies
//! it, its unit and its hard limits (what the process can take at all; the rig file's bounds
//! must lie inside them). The torque limit may only go down: its `max` is the rig file's
//! `safety.torque_limit_nm`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{BalanceMethod, Checker, ControllerConfig, RigFile, RigKind};

/// Default address of the Foxglove WebSocket server.
pub const DEFAULT_FOXGLOVE: &str = "127.0.0.1:8765";

/// `[live]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiveConfig {
    /// `HOST:PORT` of the Foxglove WebSocket server `rig up` starts, or `"off"`.
    #[serde(default = "default_foxglove")]
    pub foxglove: String,
    /// Whether a Foxglove client may arm (it may always disarm and e-stop).
    #[serde(default)]
    pub remote_arm: bool,
    /// Run-time parameters and their bounds (None: the catalogue's defaults).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub params: Option<BTreeMap<String, ParamBounds>>,
}

fn default_foxglove() -> String {
    DEFAULT_FOXGLOVE.into()
}

impl Default for LiveConfig {
    fn default() -> Self {
        LiveConfig {
            foxglove: default_foxglove(),
            remote_arm: false,
            params: None,
        }
    }
}

/// One declared run-time parameter: `{ min = …, max = …, unit = "…" }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamBounds {
    pub min: f64,
    pub max: f64,
    /// Must be the catalogue's unit for the key (it says what the number means).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
}

/// The process that applies a parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamOwner {
    Estimator,
    Controller,
    Supervisor,
}

/// A key that may be declared run-time.
pub struct Tunable {
    pub key: &'static str,
    pub owner: ParamOwner,
    pub unit: &'static str,
    /// Rig kinds it exists for.
    pub kinds: &'static [RigKind],
    /// Hard limits: no declaration may go outside them.
    pub hard: (f64, f64),
    /// The value in force in a rig file (None: the key does not apply to this file, e.g. the
    /// LQR weights with `method = "poles"`).
    pub value: fn(&RigFile) -> Option<f64>,
    /// Default bounds when `[live.params]` is absent.
    pub default: fn(f64) -> (f64, f64),
}

fn gymnast(rig: &RigFile) -> Option<&super::GymnastControllerConfig> {
    match &rig.controller {
        ControllerConfig::Gymnast(c) => Some(c),
        ControllerConfig::Iwip(_) => None,
    }
}

fn lqr(rig: &RigFile) -> Option<&super::BalanceConfig> {
    gymnast(rig)
        .map(|c| &c.balance)
        .filter(|b| b.method == BalanceMethod::Lqr)
}

fn rise(rig: &RigFile) -> Option<&super::RiseConfig> {
    match &rig.controller {
        ControllerConfig::Iwip(c) => Some(&c.rise),
        ControllerConfig::Gymnast(_) => None,
    }
}

/// The estimator's `[estimator.<kind>]` value, when a joint uses that kind.
fn estimator_uses(rig: &RigFile, kind: super::EstimatorKind) -> bool {
    rig.estimator.passive() == kind || rig.estimator.active() == kind
}

fn cutoff(rig: &RigFile) -> Option<f64> {
    estimator_uses(rig, super::EstimatorKind::Backward3)
        .then_some(rig.estimator.backward3.cutoff_hz)
}

fn lipschitz(rig: &RigFile) -> Option<f64> {
    estimator_uses(rig, super::EstimatorKind::Levant).then_some(rig.estimator.levant.lipschitz)
}

/// Half to twice the value: a gain nudged, not redesigned.
fn halve_double(x: f64) -> (f64, f64) {
    (0.5 * x, 2.0 * x)
}

/// A factor of 10 either way: wide enough to explore, narrow enough to stay sane.
fn decade(x: f64) -> (f64, f64) {
    (x / 10.0, x * 10.0)
}

/// Every key that may change while running.
pub const CATALOGUE: &[Tunable] = &[
    // The estimators: the rate filter's cutoff (0 = none; any value is stable, above Nyquist
    // it filters nothing) and Levant's bound on the third derivative; both keep the filter's
    // state when changed.
    Tunable {
        key: "estimator.backward3.cutoff_hz",
        owner: ParamOwner::Estimator,
        unit: "Hz",
        kinds: &[RigKind::Gymnast, RigKind::Iwip],
        hard: (0.0, 1e4),
        value: cutoff,
        default: |x| (0.0, (2.0 * x).max(50.0)),
    },
    Tunable {
        key: "estimator.levant.lipschitz",
        owner: ParamOwner::Estimator,
        unit: "rad/s^3",
        kinds: &[RigKind::Gymnast, RigKind::Iwip],
        hard: (1e-3, 1e6),
        value: lipschitz,
        default: decade,
    },
    // The IWIP's RISE gains (IWIP paper Table 2 as mapped in docs/CONTROL.md).
    Tunable {
        key: "controller.rise.alpha1",
        owner: ParamOwner::Controller,
        unit: "1/s",
        kinds: &[RigKind::Iwip],
        hard: (0.0, 100.0),
        value: |r| rise(r).map(|c| c.alpha1),
        default: halve_double,
    },
    Tunable {
        key: "controller.rise.alpha2",
        owner: ParamOwner::Controller,
        unit: "1/s",
        kinds: &[RigKind::Iwip],
        hard: (0.0, 100.0),
        value: |r| rise(r).map(|c| c.alpha2),
        default: halve_double,
    },
    Tunable {
        key: "controller.rise.ks",
        owner: ParamOwner::Controller,
        unit: "1",
        kinds: &[RigKind::Iwip],
        hard: (0.0, 1e3),
        value: |r| rise(r).map(|c| c.ks),
        default: halve_double,
    },
    Tunable {
        key: "controller.rise.beta",
        owner: ParamOwner::Controller,
        unit: "1",
        kinds: &[RigKind::Iwip],
        hard: (0.0, 1e3),
        value: |r| rise(r).map(|c| c.beta),
        default: halve_double,
    },
    Tunable {
        key: "controller.balance.lqr_r",
        owner: ParamOwner::Controller,
        unit: "1/(N m)^2",
        kinds: &[RigKind::Gymnast],
        hard: (1e-4, 1e4),
        value: |r| lqr(r).map(|b| b.lqr_r),
        default: decade,
    },
    Tunable {
        key: "controller.balance.lqr_q_diag.0",
        owner: ParamOwner::Controller,
        unit: "1/rad^2",
        kinds: &[RigKind::Gymnast],
        hard: (1e-6, 1e6),
        value: |r| lqr(r).map(|b| b.lqr_q_diag[0]),
        default: decade,
    },
    Tunable {
        key: "controller.balance.lqr_q_diag.1",
        owner: ParamOwner::Controller,
        unit: "1/rad^2",
        kinds: &[RigKind::Gymnast],
        hard: (1e-6, 1e6),
        value: |r| lqr(r).map(|b| b.lqr_q_diag[1]),
        default: decade,
    },
    Tunable {
        key: "controller.balance.lqr_q_diag.2",
        owner: ParamOwner::Controller,
        unit: "s^2/rad^2",
        kinds: &[RigKind::Gymnast],
        hard: (1e-6, 1e6),
        value: |r| lqr(r).map(|b| b.lqr_q_diag[2]),
        default: decade,
    },
    Tunable {
        key: "controller.balance.lqr_q_diag.3",
        owner: ParamOwner::Controller,
        unit: "s^2/rad^2",
        kinds: &[RigKind::Gymnast],
        hard: (1e-6, 1e6),
        value: |r| lqr(r).map(|b| b.lqr_q_diag[3]),
        default: decade,
    },
    Tunable {
        key: "controller.balance.dither_nm",
        owner: ParamOwner::Controller,
        unit: "N m",
        kinds: &[RigKind::Gymnast],
        hard: (0.0, 2.0),
        value: |r| gymnast(r).map(|c| c.balance.dither_nm),
        default: |_| (0.0, 1.0),
    },
    Tunable {
        key: "controller.swing_up.energy_offset_j",
        owner: ParamOwner::Controller,
        unit: "J",
        kinds: &[RigKind::Gymnast],
        hard: (-2.0, 2.0),
        value: |r| gymnast(r).map(|c| c.swing_up.energy_offset_j),
        default: |_| (-0.5, 0.5),
    },
    Tunable {
        key: "controller.swing_up.kp",
        owner: ParamOwner::Controller,
        unit: "1/s^2",
        kinds: &[RigKind::Gymnast],
        hard: (0.0, 1e4),
        value: |r| gymnast(r).map(|c| c.swing_up.kp),
        default: |x| (0.5 * x, 2.0 * x),
    },
    Tunable {
        key: "controller.swing_up.kd",
        owner: ParamOwner::Controller,
        unit: "1/s",
        kinds: &[RigKind::Gymnast],
        hard: (0.0, 1e3),
        value: |r| gymnast(r).map(|c| c.swing_up.kd),
        default: |x| (0.5 * x, 2.0 * x),
    },
    Tunable {
        key: "safety.torque_limit_nm",
        owner: ParamOwner::Supervisor,
        unit: "N m",
        kinds: &[RigKind::Gymnast, RigKind::Iwip],
        hard: (0.0, f64::INFINITY),
        value: |r| Some(r.safety.torque_limit_nm),
        // Only down: the file's limit is the ceiling.
        default: |x| (0.0, x),
    },
    Tunable {
        key: "safety.arm_max_rate_rad_s",
        owner: ParamOwner::Supervisor,
        unit: "rad/s",
        kinds: &[RigKind::Gymnast, RigKind::Iwip],
        hard: (0.0, 10.0),
        value: |r| Some(r.safety.arm_max_rate_rad_s),
        default: |x| (0.0, x),
    },
];

/// A run-time parameter of one rig file, with its bounds and start value.
#[derive(Debug, Clone, PartialEq)]
pub struct RuntimeParam {
    pub key: &'static str,
    pub owner: ParamOwner,
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
    /// Value at start (the rig file's).
    pub value: f64,
}

/// The catalogue entry of `key` for `kind`.
pub fn tunable(kind: RigKind, key: &str) -> Option<&'static Tunable> {
    CATALOGUE
        .iter()
        .find(|t| t.kinds.contains(&kind) && t.key == key)
}

impl LiveConfig {
    pub(super) fn check(&self, v: &mut Checker, rig: &RigFile) {
        if self.foxglove != "off" && self.foxglove.parse::<std::net::SocketAddr>().is_err() {
            v.err(
                "live.foxglove",
                format!(
                    "must be HOST:PORT with an IP address (e.g. {DEFAULT_FOXGLOVE}) or \"off\", \
                     got {:?}",
                    self.foxglove
                ),
            );
        }
        let Some(declared) = &self.params else {
            return;
        };
        for (key, b) in declared {
            let name = format!("live.params.\"{key}\"");
            let Some(t) = tunable(rig.kind(), key) else {
                let known: Vec<&str> = CATALOGUE
                    .iter()
                    .filter(|t| t.kinds.contains(&rig.kind()))
                    .map(|t| t.key)
                    .collect();
                v.err(
                    &name,
                    format!(
                        "not a run-time key of this rig (one of {})",
                        known.join(", ")
                    ),
                );
                continue;
            };
            let Some(value) = (t.value)(rig) else {
                v.err(&name, "does not apply to this rig file's settings".into());
                continue;
            };
            if let Some(u) = &b.unit {
                if u != t.unit {
                    v.err(&name, format!("unit must be {:?}, got {u:?}", t.unit));
                }
            }
            if !(b.min.is_finite() && b.max.is_finite() && b.min <= b.max) {
                v.err(
                    &name,
                    format!("needs finite min <= max, got {} .. {}", b.min, b.max),
                );
                continue;
            }
            if b.min < t.hard.0 || b.max > t.hard.1 {
                v.err(
                    &name,
                    format!(
                        "bounds {} .. {} must lie within the hard limits {} .. {}",
                        b.min, b.max, t.hard.0, t.hard.1
                    ),
                );
            }
            if key == "safety.torque_limit_nm" && b.max > value {
                v.err(
                    &name,
                    format!(
                        "max {} is above safety.torque_limit_nm = {value}: the torque limit may \
                         only go down while running",
                        b.max
                    ),
                );
            }
            if value < b.min || value > b.max {
                v.err(
                    &name,
                    format!(
                        "the rig file's value {value} lies outside {} .. {}",
                        b.min, b.max
                    ),
                );
            }
        }
    }
}

impl RigFile {
    /// The run-time parameters of this rig file: those declared in `[live.params]`, or every
    /// catalogue key that applies, with its default bounds.
    pub fn runtime_params(&self) -> Vec<RuntimeParam> {
        let kind = self.kind();
        let one = |t: &'static Tunable, min: f64, max: f64, value: f64| RuntimeParam {
            key: t.key,
            owner: t.owner,
            unit: t.unit,
            min: min.max(t.hard.0),
            max: max.min(t.hard.1),
            value,
        };
        match &self.live.params {
            Some(declared) => declared
                .iter()
                .filter_map(|(k, b)| {
                    let t = tunable(kind, k)?;
                    Some(one(t, b.min, b.max, (t.value)(self)?))
                })
                .collect(),
            None => CATALOGUE
                .iter()
                .filter(|t| t.kinds.contains(&kind))
                .filter_map(|t| {
                    let value = (t.value)(self)?;
                    let (lo, hi) = (t.default)(value);
                    Some(one(t, lo.min(value), hi.max(value), value))
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_cover_the_gymnast_and_only_lower_the_torque_limit() {
        let rig = RigFile::default_gymnast();
        let p = rig.runtime_params();
        let r = p
            .iter()
            .find(|p| p.key == "controller.balance.lqr_r")
            .unwrap();
        assert!(r.min < r.value && r.value < r.max);
        let t = p
            .iter()
            .find(|p| p.key == "safety.torque_limit_nm")
            .unwrap();
        assert_eq!(t.max, rig.safety.torque_limit_nm);
        assert_eq!(rig.live.foxglove, DEFAULT_FOXGLOVE);
        assert!(!rig.live.remote_arm);
    }

    #[test]
    fn a_bad_declaration_names_its_key() {
        let text = format!("{}\n[live]\nforxglove = 1\n", super::super::GYMNAST_TOML);
        let e = RigFile::from_str(&text).unwrap_err().to_string();
        assert!(e.contains("forxglove"), "{e}");
        let text = format!(
            "{}\n[live.params]\n\"safety.torque_limit_nm\" = {{ min = 0.0, max = 5.0 }}\n\
             \"controller.nope\" = {{ min = 0.0, max = 1.0 }}\n",
            super::super::GYMNAST_TOML
        );
        let e = RigFile::from_str(&text).unwrap_err().to_string();
        assert!(e.contains("may only go down"), "{e}");
        assert!(e.contains("controller.nope"), "{e}");
        let text = format!(
            "{}\n[live.params]\n\"controller.balance.lqr_r\" = {{ min = 0.5, max = 2.0, unit = \"N\" }}\n",
            super::super::GYMNAST_TOML
        );
        let e = RigFile::from_str(&text).unwrap_err().to_string();
        assert!(e.contains("unit must be"), "{e}");
    }

    #[test]
    fn declared_params_replace_the_defaults() {
        let text = format!(
            "{}\n[live]\nremote_arm = true\n[live.params]\n\"controller.balance.lqr_r\" = {{ min = 0.5, max = 2.0, unit = \"1/(N m)^2\" }}\n",
            super::super::GYMNAST_TOML
        );
        let rig = RigFile::from_str(&text).unwrap();
        let p = rig.runtime_params();
        assert_eq!(p.len(), 1);
        assert_eq!((p[0].min, p[0].max, p[0].value), (0.5, 2.0, 1.0));
        assert!(rig.live.remote_arm);
        assert_eq!(rig.to_toml().map(|_| ()), Ok(()));
    }
}
