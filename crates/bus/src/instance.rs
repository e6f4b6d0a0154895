//! Stack instances: two stacks on one machine (two tests side by side, or two rigs) must never
//! see each other's data. Each instance gets its own iceoryx2 root directory and shared-memory
//! prefix, and its own runtime directory for the simulated board's symlink.
//!
//! The runtime directories live under [`runtime_root`], a directory only the user can reach:
//! `$XDG_RUNTIME_DIR/rig` where the session has one, else `/tmp/rig-<uid>`. It is checked
//! before use ([`ensure_private_dir`]): another local user who made it first, or opened it to
//! others, or put a symbolic link there, could otherwise swap the board link or reach the
//! stack's state, so such a directory is refused with its path, owner and mode named.

use crate::bus::BusError;
use iceoryx2::prelude::*;
use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::PathBuf;
use std::sync::Once;

/// Where every instance's runtime directory lives: `$XDG_RUNTIME_DIR/rig` when that variable
/// names an absolute directory (per the XDG spec, the user's own, mode 0700), else
/// `/tmp/rig-<uid>` (the effective uid, so users never share one).
pub fn runtime_root() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) if std::path::Path::new(&d).is_absolute() => PathBuf::from(d).join("rig"),
        // SAFETY: geteuid has no failure mode and no memory effects.
        _ => PathBuf::from(format!("/tmp/rig-{}", unsafe { libc::geteuid() })),
    }
}

/// Creates `dir` with mode 0700 if it is not there, and accepts it only if it is a directory
/// (not a symbolic link to one) owned by this user and open to nobody else. The error names
/// the path, the owner's uid and the mode.
pub fn ensure_private_dir(dir: &std::path::Path) -> Result<(), BusError> {
    ensure_own_dir(dir, true)
}

/// [`ensure_private_dir`], with the mode checked only if `closed` (a directory inside a
/// private one is out of others' reach whatever its own mode).
fn ensure_own_dir(dir: &std::path::Path, closed: bool) -> Result<(), BusError> {
    if let Err(e) = std::fs::DirBuilder::new().mode(0o700).create(dir) {
        if e.kind() != std::io::ErrorKind::AlreadyExists {
            return Err(BusError(format!("cannot create {}: {e}", dir.display())));
        }
    }
    let m = std::fs::symlink_metadata(dir)
        .map_err(|e| BusError(format!("cannot look at {}: {e}", dir.display())))?;
    // SAFETY: geteuid has no failure mode and no memory effects.
    let me = unsafe { libc::geteuid() };
    let mode = m.mode() & 0o7777;
    let why = if m.file_type().is_symlink() {
        Some("it is a symbolic link")
    } else if !m.is_dir() {
        Some("it is not a directory")
    } else if m.uid() != me {
        Some("it belongs to another user")
    } else if closed && mode & 0o077 != 0 {
        Some("others can reach it")
    } else {
        None
    };
    match why {
        None => Ok(()),
        Some(why) => Err(BusError(format!(
            "refusing {}: {why} (owner uid {}, mode {mode:04o}; expected uid {me}, mode 0700): \
             the stack's state must be reachable by this user only; remove it or fix it",
            dir.display(),
            m.uid()
        ))),
    }
}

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

    /// `<runtime root>/<instance>/` ([`runtime_root`]): the board symlink and other runtime
    /// files.
    pub fn runtime_dir(&self) -> PathBuf {
        runtime_root().join(&self.name)
    }

    /// Creates (mode 0700) or checks the runtime root and this instance's directory: see
    /// [`ensure_private_dir`] (which the root must pass; the instance's directory, inside it,
    /// must be this user's own directory, not a link).
    pub fn ensure_runtime_dir(&self) -> Result<PathBuf, BusError> {
        ensure_private_dir(&runtime_root())?;
        let dir = self.runtime_dir();
        // Inside the private root nobody else can reach it whatever its mode (a tool may have
        // made it with the umask's); a link or someone else's directory is still refused.
        ensure_own_dir(&dir, false)?;
        Ok(dir)
    }

    /// Default path of the simulated board's pseudo-terminal symlink.
    pub fn board_link(&self) -> PathBuf {
        self.runtime_dir().join("board")
    }

    /// iceoryx2 configuration isolated to this instance.
    pub fn iceoryx_config(&self) -> Result<Config, BusError> {
        let mut config = Config::global_config().clone();
        let root = format!("{}/iox2/", self.ensure_runtime_dir()?.display());
        std::fs::DirBuilder::new()
            .mode(0o700)
            .recursive(true)
            .create(&root)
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rig-private-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let _ = std::fs::remove_file(&d);
        d
    }

    #[test]
    fn a_private_dir_is_made_0700_and_others_are_refused_by_name() {
        let fresh = scratch("fresh");
        ensure_private_dir(&fresh).expect("a new directory");
        let mode = std::fs::metadata(&fresh).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        ensure_private_dir(&fresh).expect("again, as it is");

        std::fs::set_permissions(&fresh, std::fs::Permissions::from_mode(0o755)).unwrap();
        let e = ensure_private_dir(&fresh).unwrap_err().to_string();
        assert!(
            e.contains(&fresh.display().to_string()) && e.contains("0755") && e.contains("others"),
            "{e}"
        );

        let link = scratch("link");
        std::os::unix::fs::symlink(&fresh, &link).unwrap();
        std::fs::set_permissions(&fresh, std::fs::Permissions::from_mode(0o700)).unwrap();
        let e = ensure_private_dir(&link).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");

        // Another user's: only root can make one to try.
        // SAFETY: geteuid has no failure mode.
        if unsafe { libc::geteuid() } == 0 {
            let theirs = scratch("theirs");
            ensure_private_dir(&theirs).unwrap();
            std::os::unix::fs::chown(&theirs, Some(65534), Some(65534)).unwrap();
            let e = ensure_private_dir(&theirs).unwrap_err().to_string();
            assert!(e.contains("another user") && e.contains("uid 65534"), "{e}");
            std::fs::remove_dir(&theirs).unwrap();
        }
        std::fs::remove_file(&link).unwrap();
        std::fs::remove_dir(&fresh).unwrap();
    }
}
