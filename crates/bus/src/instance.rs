//! Stack instances: two stacks on one machine (two tests side by side, or two rigs) must never
//! see each other's data. Each instance gets its own iceoryx2 root directory and shared-memory
//! prefix, and its own runtime directory for the simulated board's symlink.

use crate::bus::BusError;
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::sync::Once;

/// Environment variable naming the instance when `--instance` is not given.
pub const INSTANCE_ENV: &str = "RIG_INSTANCE";
/// The instance used when neither the flag nor the variable says otherwise.
pub const DEFAULT_INSTANCE: &str = "default";

/// A validated stack instance name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instance {
    name: String,
}

impl Instance {
    /// Validates `name`: 1–32 characters of `[A-Za-z0-9_-]` (it becomes part of file names).
    pub fn new(name: &str) -> Result<Self, BusError> {
        let ok = !name.is_empty()
            && name.len() <= 32
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !ok {
            return Err(BusError(format!(
                "invalid instance name {name:?}: use 1-32 characters from A-Z a-z 0-9 _ -"
            )));
        }
        Ok(Self {
            name: name.to_string(),
        })
    }

    /// From the flag if given, else `RIG_INSTANCE`, else `default`.
    pub fn resolve(flag: Option<&str>) -> Result<Self, BusError> {
        match flag {
            Some(f) => Self::new(f),
            None => match std::env::var(INSTANCE_ENV) {
                Ok(v) if !v.is_empty() => Self::new(&v),
                _ => Self::new(DEFAULT_INSTANCE),
            },
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// `/tmp/rig/<instance>/`: the board symlink and other runtime files.
    pub fn runtime_dir(&self) -> PathBuf {
        PathBuf::from("/tmp/rig").join(&self.name)
    }

    /// Default path of the simulated board's pseudo-terminal symlink.
    pub fn board_link(&self) -> PathBuf {
        self.runtime_dir().join("board")
    }

    /// iceoryx2 configuration isolated to this instance.
    pub fn iceoryx_config(&self) -> Result<Config, BusError> {
        let mut config = Config::global_config().clone();
        let root = format!("/tmp/rig/{}/iox2/", self.name);
        std::fs::create_dir_all(&root)
            .map_err(|e| BusError(format!("cannot create {root}: {e}")))?;
        let root_path = Path::new(root.as_bytes())
            .map_err(|e| BusError(format!("invalid iceoryx2 root {root:?}: {e:?}")))?;
        config.global.set_root_path(&root_path);
        let prefix = format!("rig_{}_", self.name);
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|e| BusError(format!("invalid iceoryx2 prefix {prefix:?}: {e:?}")))?;
        Ok(config)
    }
}

/// iceoryx2 prints its own warnings to the console; keep them to errors unless the user asks
/// (`IOX2_LOG_LEVEL=info`), so our one-line messages stay readable.
pub fn quiet_iceoryx_logs() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}
