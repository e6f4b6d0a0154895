//! `rig clean`: removes what killed processes left behind in an instance.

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
    let me = std::process::id();
    let live: Vec<_> = bus
        .live_nodes()
        .into_iter()
        .filter(|(_, pid)| *pid != me)
        .collect();
    if !live.is_empty() {
        let names: Vec<String> = live.iter().map(|(n, p)| format!("{n} (pid {p})")).collect();
        return Err(format!(
            "refusing --force: live processes still use instance {}: {}; stop them first",
            instance.name(),
            names.join(", ")
        ));
    }
    drop(bus);
    let root = instance.runtime_dir().join("iox2");
    let _ = std::fs::remove_dir_all(&root);
    let prefix = format!("rig_{}_", instance.name());
    let mut removed = 0;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for entry in dir.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix)
                && std::fs::remove_file(entry.path()).is_ok()
            {
                removed += 1;
            }
        }
    }
    out.push_str(&format!(
        "removed {} and {removed} shared-memory file(s) with prefix {prefix}\n",
        root.display()
    ));
    Ok(out)
}
