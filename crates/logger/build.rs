//! Records `git describe` (when the source is a git checkout and git is installed) as
//! `RIG_GIT_DESCRIBE`, for the software version stored in every log file.

fn main() {
    let out = std::process::Command::new("git")
        .args(["describe", "--always", "--dirty", "--tags"])
        .output();
    if let Ok(o) = out {
        if o.status.success() {
            let s = String::from_utf8_lossy(&o.stdout).trim().to_string();
            println!("cargo:rustc-env=RIG_GIT_DESCRIBE={s}");
        }
    }
    println!("cargo:rerun-if-changed=../../.git/HEAD");
    println!("cargo:rerun-if-changed=../../.git/index");
}
