//! `rig clean`: removes what killed processes left behind in an instance ([`clean`], and with
//! `--stale` in every stopped one, [`clean_stale`]); and the end of a harness's private instance
//! ([`PrivateInstance`], [`finish_private_instance`]).

use rig_bus::{Bus, Instance};

pub fn clean(instance: &Instance, force: bool) -> Result<String, String> {
    let bus = Bus::open(instance, "rig-clean").map_err(|e| e.to_string())?;
    let cleaned = bus.cleanup_dead_nodes();
    let mut out = format!(
        "instance {}: removed the resources of {cleaned} dead node(s)\n",
        instance.name()
    );
    if !force {
        return Ok(out);
    }
    let live = other_live_nodes(&bus);
    if !live.is_empty() {
        let names: Vec<String> = live.iter().map(|(n, p)| format!("{n} (pid {p})")).collect();
        return Err(format!(
            "refusing --force: live processes still use instance {}: {}; stop them first",
            instance.name(),
            names.join(", ")
        ));
    }
    drop(bus);
    let (root, removed, prefix) = remove_state(instance);
    out.push_str(&format!(
        "removed {} and {removed} shared-memory file(s) with prefix {prefix}\n",
        root.display()
    ));
    Ok(out)
}

/// The instance's live nodes (name, pid) other than this process's own.
fn other_live_nodes(bus: &Bus) -> Vec<(String, u32)> {
    let me = std::process::id();
    bus.live_nodes()
        .into_iter()
        .filter(|(_, pid)| *pid != me)
        .collect()
}

/// Removes an instance's iceoryx2 state and shared memory (no process may use it any more):
/// (the state directory, shared-memory files removed, their prefix).
fn remove_state(instance: &Instance) -> (std::path::PathBuf, usize, String) {
    let root = instance.runtime_dir().join("iox2");
    let _ = std::fs::remove_dir_all(&root);
    let prefix = format!("rig_{}_", instance.name());
    let mut removed = 0;
    for path in shm_files_of(instance.name()) {
        if std::fs::remove_file(path).is_ok() {
            removed += 1;
        }
    }
    (root, removed, prefix)
}

/// The instance's shared-memory files (exactly its own: `rig_a_` also begins `rig_a_b_…`).
fn shm_files_of(instance: &str) -> Vec<std::path::PathBuf> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| shm_instance(&e.file_name().to_string_lossy()) == Some(instance))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// After a harness run (`rig bench`, `rig scenario`, `rig chaos`) has stopped its stack and
/// dropped its own bus: its private instance's iceoryx2 state and shared memory go (they
/// would otherwise pile up, one set per run); its logs stay unless `logs`, and the directory
/// goes when nothing is left in it.
pub fn finish_private_instance(instance: &Instance, logs: bool) -> usize {
    let (_, removed, _) = remove_state(instance);
    let dir = instance.runtime_dir();
    // A private run's e-stop record ends with the run.
    for f in ["rig.toml", "board", "estop"] {
        let _ = std::fs::remove_file(dir.join(f));
    }
    if logs {
        let _ = std::fs::remove_dir_all(dir.join("logs"));
    }
    // Fails, as meant, while logs (or anything else) remain.
    let _ = std::fs::remove_dir(&dir);
    removed
}

/// `rig clean --stale`: every instance under the runtime root (`rig_bus::instance::runtime_root`)
/// that no live process uses loses its
/// iceoryx2 state and shared memory (and with `logs`, its logs). Instances in use are listed
/// and left alone.
pub fn clean_stale(logs: bool) -> Result<String, String> {
    let mut out = String::new();
    let (mut cleaned, mut busy, mut shm) = (0usize, Vec::new(), 0usize);
    let root = rig_bus::instance::runtime_root();
    // The root must be this user's own before anything under it is removed.
    rig_bus::instance::ensure_private_dir(&root).map_err(|e| e.to_string())?;
    let mut names: Vec<String> = std::fs::read_dir(&root)
        .map_err(|e| format!("{}: {e}", root.display()))?
        .flatten()
        // The entry's own type: a symbolic link is never followed (a link to a home directory
        // must not lose its `logs/`), only real directories are instances.
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for name in names {
        let Ok(instance) = Instance::new(&name) else {
            continue;
        };
        // Nothing to clean (a finished run's logs only): don't open a bus, which would create
        // state just to remove it.
        let has_state =
            instance.runtime_dir().join("iox2").exists() || !shm_files_of(&name).is_empty();
        if !has_state {
            if logs && instance.runtime_dir().join("logs").exists() {
                finish_private_instance(&instance, true);
                cleaned += 1;
            }
            continue;
        }
        let live = {
            let Ok(bus) = Bus::open(&instance, "rig-clean") else {
                continue;
            };
            bus.cleanup_dead_nodes();
            !other_live_nodes(&bus).is_empty()
        };
        if live {
            busy.push(name);
            continue;
        }
        shm += finish_private_instance(&instance, logs);
        cleaned += 1;
    }
    // Shared memory whose instance directory is gone: nothing can use it any more.
    let mut orphans = 0usize;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for entry in dir.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(inst) = shm_instance(&name) {
                if !root.join(inst).exists() && std::fs::remove_file(entry.path()).is_ok() {
                    orphans += 1;
                }
            }
        }
    }
    out.push_str(&format!(
        "cleaned {cleaned} stopped instance(s) under {} ({shm} shared-memory file(s)){}\n",
        root.display(),
        if logs {
            ", logs included"
        } else {
            "; their logs stay (--logs removes them)"
        }
    ));
    if orphans > 0 {
        out.push_str(&format!(
            "removed {orphans} shared-memory file(s) of instances whose directory is gone\n"
        ));
    }
    if !busy.is_empty() {
        out.push_str(&format!("in use, left alone: {}\n", busy.join(", ")));
    }
    Ok(out)
}

/// A harness's private instance, finished ([`finish_private_instance`]) when dropped — on
/// every path out of the run. Declare it before the run's bus and stack: locals drop in
/// reverse order, so it goes after them.
pub struct PrivateInstance {
    pub instance: Instance,
    remove_logs: bool,
}

impl PrivateInstance {
    pub fn new(name: &str, remove_logs: bool) -> Result<Self, String> {
        Ok(PrivateInstance {
            instance: Instance::new(name).map_err(|e| e.to_string())?,
            remove_logs,
        })
    }
}

impl Drop for PrivateInstance {
    fn drop(&mut self) {
        finish_private_instance(&self.instance, self.remove_logs);
    }
}

/// The instance a shared-memory file belongs to: iceoryx2 names them
/// `rig_<instance>_<40 hex digits>_…` (our prefix, then its own hash), and an instance name may
/// itself contain `_`, so the hash marks the end of the name.
fn shm_instance(file: &str) -> Option<&str> {
    let rest = file.strip_prefix("rig_")?;
    rest.char_indices()
        .filter(|(_, c)| *c == '_')
        .map(|(i, _)| i)
        .find(|&i| {
            let hash = rest.get(i + 1..i + 41);
            hash.is_some_and(|h| h.bytes().all(|b| b.is_ascii_hexdigit()))
                && rest.as_bytes().get(i + 41) == Some(&b'_')
        })
        .map(|i| &rest[..i])
        .filter(|name| !name.is_empty())
}

#[cfg(test)]
mod tests {
    use super::shm_instance;

    #[test]
    fn instance_of_a_shared_memory_file() {
        let h = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        assert_eq!(
            shm_instance(&format!("rig_bench10676_{h}_node.0_10_0.global_mgmt")),
            Some("bench10676")
        );
        assert_eq!(
            shm_instance(&format!("rig_my_rig_{h}_7130537216")),
            Some("my_rig")
        );
        assert_eq!(shm_instance("rig_default_short_hash_x"), None);
        assert_eq!(shm_instance(&format!("other_{h}_x")), None);
        assert_eq!(shm_instance(&format!("rig__{h}_x")), None);
    }
}
