//! The evaluation harness: whole stacks (every process, the simulated board) started in
//! private instances and measured, faulted or scored. The `rig` command dispatches to it:
//! `rig bench` ([`bench`], with the host [`probe`], the kernel trace [`ktrace`] and a
//! [`foxglove_client`] for its live-view A/B),
//! `rig chaos` ([`chaos`]) and `rig scenario` ([`scenario`]); each module owns its command-line
//! arguments and a `run` that prints the report and returns the exit code.

pub mod bench;
pub mod chaos;
pub mod foxglove_client;
pub mod keep_balance;
pub mod ktrace;
pub mod probe;
pub mod scenario;

use rig_bus::{Bus, Instance};
use rig_launch::clean::PrivateInstance;
use rig_model::RigFile;
use std::path::Path;

/// A run's own stack instance `name` (cleaned up when the first is dropped, its logs too if
/// `remove_logs`: [`PrivateInstance`]), `rig`'s MCAP logs in `log_dir` or else the instance's
/// `logs`, and the harness's bus node `node` on it.
pub(crate) fn private_instance(
    name: &str,
    remove_logs: bool,
    rig: &mut RigFile,
    log_dir: Option<&Path>,
    node: &str,
) -> Result<(PrivateInstance, Instance, Bus), String> {
    let private = PrivateInstance::new(name, remove_logs)?;
    let instance = private.instance.clone();
    rig.logging.directory =
        log_dir.map_or_else(|| instance.runtime_dir().join("logs"), Path::to_path_buf);
    let bus = Bus::open(&instance, node).map_err(|e| e.to_string())?;
    Ok((private, instance, bus))
}
