//! `[logging]`: MCAP output of `rig-logger`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::Checker;

/// `[logging]`: MCAP output of `rig-logger`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoggingConfig {
    /// Output directory (relative to the working directory).
    pub directory: PathBuf,
    /// Start a new file after this many MiB.
    pub rotate_mb: u32,
    /// … or after this many seconds.
    pub rotate_s: u32,
    /// Flush to disk at least this often, ms (≤ 1000).
    pub flush_ms: u32,
}

impl LoggingConfig {
    pub(super) fn check(&self, v: &mut Checker) {
        let lg = self;
        if lg.directory.as_os_str().is_empty() {
            v.err("logging.directory", "must not be empty".into());
        }
        v.urange("logging.rotate_mb", lg.rotate_mb as u64, 1, 1 << 20);
        v.urange("logging.rotate_s", lg.rotate_s as u64, 1, 7 * 86_400);
        v.urange("logging.flush_ms", lg.flush_ms as u64, 1, 1000);
    }
}
