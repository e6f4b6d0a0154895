//! What the tests of the `rig-simplant` process share: the real binary started on a private
//! instance, its pty linked in a fresh directory.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use rig_testkit::{binary, instance_name, Child};

/// A running `rig-simplant`, stopped (SIGTERM, killed after 5 s) on drop; its directory and
/// its instance's runtime directory removed.
pub struct Simplant {
    /// The process, its stderr shown or captured.
    pub child: Child,
    /// Its working directory.
    pub dir: PathBuf,
    /// The link to its pty, `<dir>/board`.
    pub link: PathBuf,
    /// Its stack instance.
    pub instance: String,
}

impl Simplant {
    /// Starts `rig-simplant ARGS` on a new instance (`t<pid><tag><n>`) with its link in a
    /// fresh directory, and waits for its first line, which names the pty and the link: by
    /// then the pty and its bus ports are there. The rest of its stdout is drained.
    pub fn spawn(tag: &str, args: &[&str], capture_stderr: bool) -> Simplant {
        let dir = rig_testkit::fresh_dir(&format!("rig-simplant-{tag}"));
        let link = dir.join("board");
        let instance = instance_name(tag);
        let mut cmd = Command::new(binary("rig-simplant"));
        cmd.args(["--instance", &instance, "--link"])
            .arg(&link)
            .args(args)
            .current_dir(&dir)
            .stdout(Stdio::piped());
        let mut child = if capture_stderr {
            Child::spawn_capturing(&mut cmd, "")
        } else {
            Child::spawn(cmd.stderr(Stdio::inherit()))
        }
        .expect("spawn rig-simplant");
        let mut out = BufReader::new(child.take_stdout().expect("stdout"));
        let mut first = String::new();
        out.read_line(&mut first)
            .expect("rig-simplant's first line");
        assert!(
            first.contains("/dev/pts/") && first.contains(link.to_str().unwrap()),
            "first line: {first:?}"
        );
        assert!(link.exists(), "no symlink at {}", link.display());
        std::thread::spawn(move || out.lines().map_while(Result::ok).for_each(drop));
        Simplant {
            child,
            dir,
            link,
            instance,
        }
    }

    /// SIGTERM; killed if it has not exited within 5 s.
    pub fn terminate(&mut self) {
        self.child.terminate(Duration::from_secs(5));
    }
}

impl Drop for Simplant {
    fn drop(&mut self) {
        self.terminate();
        let _ = std::fs::remove_dir_all(&self.dir);
        let _ = std::fs::remove_dir_all(rig_bus::instance::runtime_root().join(&self.instance));
    }
}
