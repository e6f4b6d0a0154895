//! The durable e-stop: a latched e-stop is recorded in the instance's runtime directory
//! (`<runtime dir>/estop`), so it outlives every process. `rig estop` writes it before it
//! asks anyone to stop; a supervisor or `rig-io` that (re)starts reads it and stays stopped;
//! only `rig estop --clear` removes it (docs/FAULTS.md "E-stop").
//!
//! The file holds one line of text: when and by whom it was latched. It is written to a
//! temporary name and renamed, so a reader never sees half of it.

use crate::instance::Instance;
use std::io;
use std::path::PathBuf;

/// Path of the instance's e-stop record.
pub fn path(instance: &Instance) -> PathBuf {
    instance.runtime_dir().join("estop")
}

/// Records a latched e-stop (`by`: who, for people). Idempotent: an existing record is kept,
/// so the first latch's time and origin survive.
pub fn latch(instance: &Instance, by: &str) -> io::Result<()> {
    let p = path(instance);
    if p.exists() {
        return Ok(());
    }
    let dir = instance.runtime_dir();
    std::fs::create_dir_all(&dir)?;
    let tmp = dir.join(format!(".estop.{}", std::process::id()));
    let line = format!(
        "e-stop latched by {by} at CLOCK_MONOTONIC {} ns (unix time {} s)\n",
        crate::clock::now_ns(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs())
    );
    std::fs::write(&tmp, line)?;
    std::fs::rename(&tmp, &p)
}

/// The record's text if an e-stop is latched. An unreadable record counts as latched: when
/// in doubt, stay stopped.
pub fn latched(instance: &Instance) -> Option<String> {
    match std::fs::read_to_string(path(instance)) {
        Ok(text) => Some(text.trim().to_string()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => None,
        Err(e) => Some(format!(
            "e-stop record unreadable ({e}): treated as latched"
        )),
    }
}

/// Removes the record; true if there was one.
pub fn clear(instance: &Instance) -> io::Result<bool> {
    match std::fs::remove_file(path(instance)) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(e),
    }
}

/// Looks at the record without allocating, for a loop that checks it once a second: the
/// path is built once.
pub struct Watch {
    path: PathBuf,
}

impl Watch {
    pub fn new(instance: &Instance) -> Self {
        Self {
            path: path(instance),
        }
    }

    /// Whether a record is there (one that cannot be looked at counts as latched, as in
    /// [`latched`]). Read its text with [`latched`] when this changes.
    pub fn latched_now(&self) -> bool {
        match std::fs::symlink_metadata(&self.path) {
            Ok(_) => true,
            Err(e) => e.kind() != io::ErrorKind::NotFound,
        }
    }
}
