//! `rig clean --stale` against real processes: an instance whose process was SIGKILLed loses
//! its iceoryx2 state and shared memory, and so does shared memory whose instance directory is
//! gone; an instance in use keeps everything and keeps working.
//! Its own test binary: `--stale` looks at every instance on the machine, and cargo runs test
//! binaries one after another, so no other test's instance is half set up meanwhile.

use rig_bus::msg::Heartbeat;
use rig_bus::{Bus, Instance};
use rig_testkit::{binary, instance_name, wait_for, Child};
use std::time::Duration;

fn shm_files(instance: &str) -> usize {
    let prefix = format!("rig_{instance}_");
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .count()
        })
        .unwrap_or(0)
}

/// [`shm_files`] once it has been the same for three reads 200 ms apart (at most 10 s).
fn settled_shm_files(instance: &str) -> usize {
    let mut last = (shm_files(instance), 0);
    for _ in 0..50 {
        std::thread::sleep(Duration::from_millis(200));
        let n = shm_files(instance);
        last = if n == last.0 { (n, last.1 + 1) } else { (n, 0) };
        if last.1 >= 2 {
            break;
        }
    }
    last.0
}

#[test]
fn clean_stale_removes_killed_instances_and_spares_live_ones() {
    let dead = instance_name("stale");
    let live = instance_name("live");
    let mut killed = Child::start("rig-estimator", &["--instance", &dead]);
    let running = Child::start("rig-estimator", &["--instance", &live]);
    let bus = Bus::open(&Instance::new(&live).unwrap(), "rig-test").unwrap();
    let beats = bus.subscriber::<Heartbeat>(64).unwrap();
    let up = |name: &str| {
        wait_for(Duration::from_secs(10), || {
            (shm_files(name) > 0).then_some(())
        })
    };
    assert!(
        up(&dead).is_some() && up(&live).is_some(),
        "estimators did not come up"
    );
    // Let the estimator finish creating its services before it is killed (a process killed
    // while creating a service can wedge it; that is not what this test is about).
    std::thread::sleep(Duration::from_millis(500));
    killed.kill();
    // The live one's count once it has stopped growing: on a loaded machine it may still be
    // opening services 500 ms in, and those are not files `clean` took away.
    let live_before = settled_shm_files(&live);
    // Shared memory of an instance whose directory is already gone (as after `rm -rf` of the runtime root).
    let orphan = instance_name("orphan");
    let orphan_file = std::path::Path::new("/dev/shm").join(format!(
        "rig_{orphan}_9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt"
    ));
    std::fs::write(&orphan_file, [0u8; 16]).unwrap();

    let out = std::process::Command::new(binary("rig"))
        .args(["clean", "--stale"])
        .output()
        .expect("rig clean --stale");
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "rig clean --stale failed");
    assert!(
        text.contains("in use, left alone:") && text.contains(&live),
        "{text}"
    );

    assert_eq!(
        shm_files(&dead),
        0,
        "shared memory of the killed instance left"
    );
    assert!(!orphan_file.exists(), "orphaned shared memory left");
    assert!(text.contains("whose directory is gone"), "{text}");
    let dir = Instance::new(&dead).unwrap().runtime_dir();
    assert!(!dir.exists(), "{} left behind", dir.display());
    assert_eq!(
        shm_files(&live),
        live_before,
        "the live instance lost shared memory"
    );
    // And the live one still works: a heartbeat from its estimator after the clean.
    beats.drain(|_| {});
    let pid = running.pid();
    let beat = wait_for(Duration::from_secs(5), || {
        let mut seen = false;
        beats.drain(|h| seen |= h.pid == pid);
        seen.then_some(())
    });
    assert!(
        beat.is_some(),
        "no heartbeat from the live instance after the clean"
    );

    // A symbolic link under the runtime root, to a directory with `logs/` in it (as another
    // user, or a mistake, could leave): `--stale --logs` must not follow it.
    let target = rig_testkit::fresh_dir("rig-clean-target");
    std::fs::create_dir_all(target.join("logs")).unwrap();
    std::fs::write(target.join("logs").join("keep.mcap"), b"precious").unwrap();
    let link = rig_bus::instance::runtime_root().join(instance_name("lnk"));
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let out = std::process::Command::new(binary("rig"))
        .args(["clean", "--stale", "--logs"])
        .output()
        .expect("rig clean --stale --logs");
    println!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let kept = target.join("logs").join("keep.mcap").exists();
    let _ = std::fs::remove_file(&link);
    let _ = std::fs::remove_dir_all(&target);
    assert!(out.status.success(), "rig clean --stale --logs failed");
    assert!(
        kept,
        "rig clean followed a symbolic link and removed what it points to"
    );
}
