//! A whole stack started from inside a program (for `rig scenario`, `rig chaos`, `rig bench`,
//! the end-to-end tests): the launcher runs on its own thread in a private instance, with a rig
//! file written for the run.

use crate::up::{Launcher, UpOptions};
use rig_bus::msg::ProcessKind;
use rig_bus::{Instance, Shutdown};
use rig_model::RigFile;
use std::path::PathBuf;
use std::thread::JoinHandle;
use std::time::Duration;

/// A running stack.
pub struct StackRun {
    pub instance: Instance,
    pub rig_path: PathBuf,
    shutdown: Shutdown,
    thread: Option<JoinHandle<i32>>,
}

/// Writes `rig` as TOML into the instance's runtime directory and returns the path.
pub fn write_rig(instance: &Instance, rig: &RigFile) -> Result<PathBuf, String> {
    // Made (0700) and checked as the processes will check it.
    let dir = instance.ensure_runtime_dir().map_err(|e| e.to_string())?;
    let path = dir.join("rig.toml");
    let text = rig.to_toml()?;
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}

impl StackRun {
    /// Starts `processes` (all of the stack if empty) with `rig` in `instance`.
    pub fn start(
        instance: Instance,
        rig: &RigFile,
        processes: &[ProcessKind],
        extra_args: Vec<(ProcessKind, Vec<String>)>,
        verbose: bool,
    ) -> Result<Self, String> {
        let rig_path = write_rig(&instance, rig)?;
        let processes = if processes.is_empty() {
            ProcessKind::STACK.to_vec()
        } else {
            processes.to_vec()
        };
        let opts = UpOptions {
            instance: instance.clone(),
            rig: Some(rig_path.clone()),
            port: None,
            processes,
            restart: true,
            max_restarts: 20,
            extra_args,
            env: vec![],
            duration: None,
            verbose,
            pm_qos: true,
            // The rig file's `standby.enabled` says it.
            standby: false,
        };
        let shutdown = Shutdown::manual();
        let flag = shutdown.clone();
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let thread = std::thread::spawn(move || match Launcher::new(opts) {
            Ok(mut l) => {
                let _ = tx.send(Ok(()));
                l.run(&flag)
            }
            Err(e) => {
                let _ = tx.send(Err(e));
                2
            }
        });
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => return Err("the launcher did not start within 20 s".into()),
        }
        Ok(Self {
            instance,
            rig_path,
            shutdown,
            thread: Some(thread),
        })
    }

    /// Stops every process (SIGTERM, then SIGKILL) and waits for the launcher.
    pub fn stop(mut self) -> i32 {
        self.stop_inner()
    }

    fn stop_inner(&mut self) -> i32 {
        self.shutdown.request();
        self.thread
            .take()
            .map(|t| t.join().unwrap_or(2))
            .unwrap_or(0)
    }
}

impl Drop for StackRun {
    fn drop(&mut self) {
        self.stop_inner();
    }
}
