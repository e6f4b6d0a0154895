//! Marks, at build time, whether the tests run as root: `cfg(rig_root)`. Tests that need what
//! only root has (SCHED_FIFO and mlockall granted, tracefs) carry
//! `#[cfg_attr(not(rig_root), ignore = "…")]`, so a run as another user lists them as ignored
//! instead of passing them by skipping their checks. Rebuilt when the user changes (`sudo`
//! sets USER), since a build cached by one user would otherwise be run by another.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(rig_root)");
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=USER");
    println!("cargo::rerun-if-env-changed=SUDO_USER");
    // The effective uid is the second field of the `Uid:` line.
    let root = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Uid:"))
                .and_then(|ids| ids.split_whitespace().nth(1).map(|e| e == "0"))
        })
        .unwrap_or(false);
    if root {
        println!("cargo::rustc-cfg=rig_root");
    }
}
