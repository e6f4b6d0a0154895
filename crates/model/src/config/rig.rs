//! `[rig]`: which rig a file describes.

use serde::{Deserialize, Serialize};

use super::Checker;

/// Which rig a file describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RigKind {
    /// Two-link robotic gymnast (acrobot).
    Gymnast,
    /// Inertia-wheel inverted pendulum.
    Iwip,
}

/// `[rig]`: identity of the rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigSection {
    /// Human-readable name, shown by `rig status` and written into logs.
    pub name: String,
    /// `"gymnast"` or `"iwip"`; selects the `[plant]` and `[controller]` schemas.
    pub kind: RigKind,
    /// Free text.
    #[serde(default)]
    pub description: Option<String>,
}

impl RigSection {
    pub(super) fn check(&self, v: &mut Checker) {
        if self.name.trim().is_empty() {
            v.err("rig.name", "must not be empty".into());
        }
    }
}
