//! Errors of the rig file, and [`Checker`], which collects the range-check failures of every
//! section.

use std::fmt;
use std::path::{Path, PathBuf};

/// One invalid value: the full dotted key and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// Full dotted key, e.g. `plant.link1_mass_kg` or `simulation.pushes[1].t_s`.
    pub key: String,
    /// What is wrong, e.g. `must be > 0, got -1`.
    pub message: String,
    /// The line of the file the key is on (1-based), when read from a file and found there.
    pub line: Option<usize>,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

/// Why a rig file could not be used.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error text.
        message: String,
    },
    /// TOML syntax error, unknown key, wrong type or missing key.
    Parse {
        /// The file, when read from one.
        path: Option<PathBuf>,
        /// Dotted key the error is at, when it could be located.
        key: Option<String>,
        /// The parser's message (with line and column).
        message: String,
    },
    /// Parsed, but values out of range.
    Invalid {
        /// The file, when read from one.
        path: Option<PathBuf>,
        /// Every problem found.
        errors: Vec<FieldError>,
    },
}

impl ConfigError {
    pub(super) fn with_path(self, p: &Path) -> Self {
        match self {
            ConfigError::Parse { key, message, .. } => ConfigError::Parse {
                path: Some(p.to_path_buf()),
                key,
                message,
            },
            ConfigError::Invalid { errors, .. } => ConfigError::Invalid {
                path: Some(p.to_path_buf()),
                errors,
            },
            e => e,
        }
    }

    /// Each invalid field's line in `text` (the file's contents), where it can be found.
    pub(super) fn with_lines(self, text: &str) -> Self {
        match self {
            ConfigError::Invalid { path, mut errors } => {
                for e in &mut errors {
                    e.line = line_of_key(text, &e.key);
                }
                ConfigError::Invalid { path, errors }
            }
            e => e,
        }
    }

    /// The invalid fields (empty for I/O and parse errors).
    pub fn field_errors(&self) -> &[FieldError] {
        match self {
            ConfigError::Invalid { errors, .. } => errors,
            _ => &[],
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Io { path, message } => write!(f, "{}: {}", path.display(), message),
            ConfigError::Parse { path, key, message } => {
                if let Some(p) = path {
                    write!(f, "{}: ", p.display())?;
                }
                if let Some(k) = key {
                    write!(f, "{k}: ")?;
                }
                write!(f, "{}", message.trim_end())
            }
            ConfigError::Invalid { path, errors } => {
                // From a file: `FILE:LINE: key: message` where the line is known, as compilers
                // say it (editors jump there).
                let parts: Vec<String> = errors
                    .iter()
                    .map(|e| match (path, e.line) {
                        (Some(p), Some(l)) => format!("{}:{l}: {e}", p.display()),
                        (Some(p), None) => format!("{}: {e}", p.display()),
                        (None, _) => e.to_string(),
                    })
                    .collect();
                write!(f, "{}", parts.join("; "))
            }
        }
    }
}

impl std::error::Error for ConfigError {}

/// Collects range-check failures.
#[derive(Default)]
pub(super) struct Checker {
    pub(super) errors: Vec<FieldError>,
}

impl Checker {
    pub(super) fn err(&mut self, key: &str, message: String) {
        self.errors.push(FieldError {
            key: key.to_string(),
            message,
            line: None,
        });
    }

    /// lo <= x <= hi, finite.
    pub(super) fn range(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.err(key, format!("must be in [{lo}, {hi}], got {x}"));
        }
    }

    /// 0 < x <= hi, finite.
    pub(super) fn pos_max(&mut self, key: &str, x: f64, hi: f64) {
        if !(x.is_finite() && x > 0.0) {
            self.err(key, format!("must be > 0, got {x}"));
        } else if x > hi {
            self.err(key, format!("must be <= {hi}, got {x}"));
        }
    }

    pub(super) fn urange(&mut self, key: &str, x: u64, lo: u64, hi: u64) {
        if x < lo || x > hi {
            self.err(key, format!("must be in [{lo}, {hi}], got {x}"));
        }
    }

    pub(super) fn sign(&mut self, key: &str, s: i8) {
        if s != 1 && s != -1 {
            self.err(key, format!("must be 1 or -1, got {s}"));
        }
    }
}

/// The 1-based line where the dotted `key` (`section.sub.name`) is set in TOML `text`: the first
/// `name = …` line under the `[section.sub]` header. None for keys inside arrays of tables
/// (`simulation.pushes[1].t_s`) or written in another form.
pub(super) fn line_of_key(text: &str, key: &str) -> Option<usize> {
    if key.contains('[') {
        return None;
    }
    let (table, name) = key.rsplit_once('.').unwrap_or(("", key));
    let mut current = String::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if let Some(h) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = h.trim().to_string();
            continue;
        }
        if current == table {
            if let Some(rest) = line.strip_prefix(name) {
                if rest.trim_start().starts_with('=') {
                    return Some(i + 1);
                }
            }
        }
    }
    None
}
