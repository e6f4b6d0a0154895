//! The one error type of the stack's processes: [`Error`], and [`Result`].
//!
//! Why one type: every process ends an error the same way, as one line on stderr and exit
//! status 1 ([`crate::process::exit_on_error`]), and nothing on the way branches on what kind
//! of error it was. What the operator needs is a line that names what was wrong (the rig
//! file's key, the port, the service) and what the process was doing. So an [`Error`] is that
//! line, nothing more: the bus's, the rig file's, the operating system's and a library's own
//! `String` errors all become one through `?` (the `From` impls), and the code that calls
//! them says what it was doing with [`Context`]:
//!
//! ```
//! use rig_bus::error::{Context, Error, Result};
//!
//! fn open(path: &str) -> Result<String> {
//!     std::fs::read_to_string(path).with_context(|| format!("cannot read rig file {path}"))
//! }
//!
//! let e: Error = open("/nonexistent/rig.toml").unwrap_err();
//! assert!(e.to_string().starts_with("cannot read rig file /nonexistent/rig.toml: "));
//! ```
//!
//! A context is put in front, `what: error`, so the line reads from the outermost thing that
//! was being done to the innermost cause. An error converted without context keeps its
//! message byte for byte (tests and scripts look for those).
//!
//! Libraries that still return `Result<_, String>` are called with `?` from code returning
//! [`Result`] (`From<String>`), and code returning `Result<_, String>` may call a function
//! returning [`Result`] with `?` too (`From<Error> for String`), so a crate can be converted on
//! its own.

use crate::bus::BusError;
use std::fmt;

/// What went wrong, as the one line the operator reads (see the [module docs](self)).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Error {
    message: String,
}

/// `Result` with [`Error`] as its default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An error saying `message`.
    pub fn new(message: impl Into<String>) -> Error {
        Error {
            message: message.into(),
        }
    }

    /// This error, as the cause of `what`: "`what`: `self`".
    pub fn context(self, what: impl fmt::Display) -> Error {
        Error {
            message: format!("{what}: {}", self.message),
        }
    }

    /// The line (as [`Display`](fmt::Display) writes it).
    pub fn message(&self) -> &str {
        &self.message
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Error {}

impl From<BusError> for Error {
    fn from(e: BusError) -> Error {
        Error::new(e.0)
    }
}

/// A rig file that cannot be read or is not valid; its message names the file and the key.
impl From<rig_model::ConfigError> for Error {
    fn from(e: rig_model::ConfigError) -> Error {
        Error::new(e.to_string())
    }
}

/// The operating system's message ("No such file or directory (os error 2)"): give it the
/// path or the device with [`Context`].
impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Error {
        Error::new(e.to_string())
    }
}

impl From<String> for Error {
    fn from(message: String) -> Error {
        Error::new(message)
    }
}

impl From<&str> for Error {
    fn from(message: &str) -> Error {
        Error::new(message)
    }
}

/// For code that still returns `Result<_, String>`: `?` on a [`Result`] there.
impl From<Error> for String {
    fn from(e: Error) -> String {
        e.message
    }
}

/// Says what was being done when an error came: `open().context("opening rig/measurement")?`.
pub trait Context<T> {
    /// The error, if any, as the cause of `what` ([`Error::context`]).
    fn context(self, what: impl fmt::Display) -> Result<T>;

    /// As [`Context::context`], with `what` made only on an error.
    fn with_context<D: fmt::Display>(self, what: impl FnOnce() -> D) -> Result<T>;
}

impl<T, E: Into<Error>> Context<T> for std::result::Result<T, E> {
    fn context(self, what: impl fmt::Display) -> Result<T> {
        self.map_err(|e| e.into().context(what))
    }

    fn with_context<D: fmt::Display>(self, what: impl FnOnce() -> D) -> Result<T> {
        self.map_err(|e| e.into().context(what()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_converted_message_is_kept_byte_for_byte() {
        let bus: Error = BusError("rig/state: send failed: X".into()).into();
        assert_eq!(bus.to_string(), "rig/state: send failed: X");
        assert_eq!(
            Error::from("--baud: must be > 0").message(),
            "--baud: must be > 0"
        );
        let s: String = Error::from(String::from("plant.link1_mass_kg: must be > 0")).into();
        assert_eq!(s, "plant.link1_mass_kg: must be > 0");
    }

    #[test]
    fn context_goes_in_front() {
        let r: std::result::Result<(), String> = Err("no such service".into());
        let e = r.context("opening rig/measurement").unwrap_err();
        assert_eq!(e.to_string(), "opening rig/measurement: no such service");
        let e = e.context("rig-estimator");
        assert_eq!(
            e.to_string(),
            "rig-estimator: opening rig/measurement: no such service"
        );
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let r: std::result::Result<(), _> = Err(io);
        assert_eq!(
            r.with_context(|| format!("pseudo-terminal at {}", "/tmp/x"))
                .unwrap_err()
                .to_string(),
            "pseudo-terminal at /tmp/x: gone"
        );
    }

    #[test]
    fn a_rig_file_error_names_the_key() {
        let text =
            rig_model::config::GYMNAST_TOML.replace("link1_mass_kg = 0.576", "link1_mass_kg = -1");
        let e: Error = rig_model::RigFile::from_str(&text).unwrap_err().into();
        assert!(e.to_string().contains("plant.link1_mass_kg"), "{e}");
    }
}
