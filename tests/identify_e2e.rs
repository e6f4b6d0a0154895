//! `rig scenario free-swing` then `rig identify` on the MCAP it wrote, both the real binaries:
//! the passive joint's friction recovered from the logged pot and encoder angles is within
//! 10 % (Coulomb) and 15 % (viscous) of the simulated plant's (`[simulation.plant]` of the rig
//! file stored in the log), and
//! bad logs get a clear error, never a panic.

mod common;

use common::{refused, rig, succeeded};
use rig_model::{Plant, RigFile};
use std::path::Path;

use rig_testkit::text;

/// The value on the line `key = VALUE  # ± STD …` of identify's output.
fn value(out: &str, key: &str) -> (f64, f64) {
    let line = out
        .lines()
        .find(|l| l.starts_with(&format!("{key} = ")))
        .unwrap_or_else(|| panic!("no {key} in:\n{out}"));
    let v = line.split('=').nth(1).unwrap().split('#').next().unwrap();
    let s = line
        .split('±')
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap();
    (v.trim().parse().unwrap(), s.parse().unwrap())
}

/// The rig file the scenario ran with, from the log's metadata.
fn logged_rig(path: &Path) -> RigFile {
    let info = rig_record::tools::info(path).expect("read the log");
    let text = info
        .metadata("rig")
        .and_then(|m| m.get("text"))
        .expect("the log holds its rig file");
    RigFile::from_str(text).expect("the logged rig file parses")
}

#[test]
fn identify_recovers_the_simulated_bar_friction_from_a_free_swing() {
    let dir = rig_testkit::fresh_dir("rig-identify-e2e");
    let log = dir.join("free-swing.mcap");
    let out = rig(&[&"scenario", &"free-swing", &"-o", &log]);
    let stdout = succeeded(&out, "scenario");
    assert!(
        stdout.contains(&format!("MCAP log: {}", log.display())),
        "{stdout}"
    );
    assert!(log.is_file(), "{} not written", log.display());
    // Nothing left beside it (the staging directory is gone).
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);

    let out = rig(&[&"identify", &log]);
    let id = succeeded(&out, "identify");
    eprintln!("{id}");
    let (c, c_std) = value(&id, "passive_coulomb_nm");
    let (b, b_std) = value(&id, "passive_viscous_nm_s");

    let logged = logged_rig(&log);
    let truth = *logged.simulated_plant().friction();
    let nominal = *logged.plant_model().friction();
    // The fit is not reading the answer: the controllers' model has none, the simulator some.
    assert_eq!(nominal.passive_coulomb_nm, 0.0);
    assert_eq!(nominal.passive_viscous_nm_s, 0.0);
    assert!(truth.passive_coulomb_nm > 0.0 && truth.passive_viscous_nm_s > 0.0);
    let (ct, bt) = (truth.passive_coulomb_nm, truth.passive_viscous_nm_s);
    eprintln!("Coulomb {c} ± {c_std} N·m (true {ct}), viscous {b} ± {b_std} N·m·s/rad (true {bt})");
    assert!((c - ct).abs() <= 0.1 * ct, "Coulomb {c} vs {ct}");
    // Viscous: 0-13 % off over the runs seen (the logger joins the swing at a slightly different
    // frame each run), with a stated 1-sigma of 15-23 %: a 10 % bound would fail now and then.
    assert!((b - bt).abs() <= 0.15 * bt, "viscous {b} vs {bt}");
    // The stated uncertainty covers the error.
    assert!((c - ct).abs() <= 3.0 * c_std && (b - bt).abs() <= 3.0 * b_std);
    assert!(id.contains("natural frequency: 0."), "{id}");
    assert!(id.contains("with the hip locked"), "{id}");

    // A log cut off by a crash: read as far as it goes, said so, never a panic.
    let bytes = std::fs::read(&log).unwrap();
    let cut = rig_testkit::write_file(&dir, "cut.mcap", &bytes[..bytes.len() / 3]);
    let out = rig(&[&"identify", &cut]);
    let (o, e) = (text(&out.stdout), text(&out.stderr));
    assert!(!e.contains("panicked"), "{e}");
    assert!(
        (out.status.success() && o.contains("incomplete")) || out.status.code() == Some(2),
        "{o}\n{e}"
    );
    // The first tenth: a swing too short to tell the two frictions apart, or a clear error.
    std::fs::write(&cut, &bytes[..bytes.len() / 30]).unwrap();
    let out = rig(&[&"identify", &cut]);
    assert!(
        !text(&out.stderr).contains("panicked"),
        "{}",
        text(&out.stderr)
    );

    // The IWIP has no free swing: refused with the reason.
    let iwip = Path::new(env!("CARGO_MANIFEST_DIR")).join("rigs/iwip.toml");
    let out = rig(&[&"identify", &log, &"--rig", &iwip]);
    refused(&out, "IWIP");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn logs_without_a_swing_get_a_clear_error() {
    let dir = rig_testkit::fresh_dir("rig-identify-bad");
    let garbage = rig_testkit::write_file(&dir, "garbage.mcap", b"not a log at all");
    let out = rig(&[&"identify", &garbage]);
    refused(&out, "not an MCAP file");

    let missing = dir.join("missing.mcap");
    let out = rig(&[&"identify", &missing]);
    refused(&out, "cannot read");

    // Measurements with no motion and no board time (the logger's sample log).
    let gymnast =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("rigs/gymnast.toml"))
            .unwrap();
    let still = rig_testkit::logs::write_sample_log(&dir, "tident", &gymnast, "test", 500);
    let out = rig(&[&"identify", &still]);
    let e = refused(&out, "rig/measurement");
    assert!(!e.contains("panicked"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
