use super::*;

fn err_of(text: &str) -> String {
    match RigFile::from_str(text) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

/// `text` is refused with an error that names `key`; the error.
#[track_caller]
fn assert_names(text: &str, key: &str) -> String {
    let e = err_of(text);
    assert!(e.contains(key), "{e}");
    e
}

/// `text` is refused with an error that starts with `prefix` (the key, and the bound it
/// breaks); the error.
#[track_caller]
fn assert_starts(text: &str, prefix: &str) -> String {
    let e = err_of(text);
    assert!(e.starts_with(prefix), "{e}");
    e
}

#[test]
fn shipped_files_parse_and_validate() {
    let g = RigFile::from_str(GYMNAST_TOML).unwrap();
    assert_eq!(g.kind(), RigKind::Gymnast);
    assert_eq!(g.safety.torque_limit_nm, 3.823);
    let gc = g.gymnast_controller().unwrap();
    assert!(gc.observer.balance_phi_interval && gc.balance.dither_nm > 0.0);
    // Without the keys: no dither, a point update of φ.
    let bare = GYMNAST_TOML
        .replace("balance_phi_interval = true", "")
        .replace("dither_nm = 0.45 ", "")
        .replace("dither_period_frames = 8 ", "");
    let bc = RigFile::from_str(&bare)
        .unwrap()
        .gymnast_controller()
        .unwrap()
        .clone();
    assert!(!bc.observer.balance_phi_interval && bc.balance.dither_nm == 0.0);
    assert_eq!(bc.balance.dither_period_frames, 8);
    let i = RigFile::from_str(IWIP_TOML).unwrap();
    assert_eq!(i.kind(), RigKind::Iwip);
    assert_eq!(i.simulation.pushes.len(), 3);
    assert_eq!(i.safety.stop_trip_rad(), Some(0.2 - 0.02));
    assert_eq!(RigFile::default_gymnast(), g);
    assert_eq!(RigFile::default_iwip(), i);
    let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rigs");
    assert_eq!(RigFile::from_path(here.join("gymnast.toml")).unwrap(), g);
    assert_eq!(RigFile::from_path(here.join("iwip.toml")).unwrap(), i);
    // The models built from the files are the documented defaults.
    match (g.plant, i.plant) {
        (PlantConfig::Gymnast(gp), PlantConfig::Iwip(ip)) => {
            assert_eq!(gp, GymnastParams::default());
            assert_eq!(ip, IwipParams::default());
        }
        _ => panic!("wrong plant kinds"),
    }
}

#[test]
fn unknown_key_is_named() {
    let t = GYMNAST_TOML.replace(
        "link1_mass_kg = 0.576",
        "link1_mass_kg = 0.576\nlink1_mas = 1.0",
    );
    let e = assert_names(&t, "plant.link1_mas");
    assert!(e.contains("unknown field"), "{e}");
    // Nested table.
    let t = GYMNAST_TOML.replace("cutoff_hz = 20.0", "cutoff_hz = 20.0\ncutof = 3");
    assert_names(&t, "estimator.backward3.cutof");
    // Unknown section.
    assert_names(&format!("{GYMNAST_TOML}\n[extra]\nx = 1\n"), "extra");
    // A gymnast key in an IWIP file.
    let t = IWIP_TOML.replace(
        "wheel_mass_kg = 1.0",
        "wheel_mass_kg = 1.0\nlink1_mass_kg = 1.0",
    );
    assert_names(&t, "plant.link1_mass_kg");
}

#[test]
fn wrong_type_is_named() {
    for (from, to, key) in [
        ("baud = 115200", "baud = \"fast\"", "link.baud"),
        ("auto_rearm = false", "auto_rearm = 1", "safety.auto_rearm"),
        ("kind = \"gymnast\"", "kind = \"cartpole\"", "rig.kind"),
        ("io = 90", "io = 300", "realtime.priority.io"),
        (
            "[\"io\", \"estimator\"",
            "[\"io\", \"estimatr\"",
            "safety.required_processes",
        ),
    ] {
        assert_names(&GYMNAST_TOML.replace(from, to), key);
    }
}

#[test]
fn out_of_range_is_named() {
    // The key, the bound and the value, to the letter.
    for (from, to, error) in [
        (
            "link1_mass_kg = 0.576",
            "link1_mass_kg = -1",
            "plant.link1_mass_kg: must be > 0, got -1",
        ),
        (
            "phi_integral_time_s = 1.5 ",
            "phi_integral_time_s = 0.01 ",
            "controller.balance.phi_integral_time_s: must be in [0.05, 1000], got 0.01",
        ),
        (
            "dither_period_frames = 8 ",
            "dither_period_frames = 7 ",
            "controller.balance.dither_period_frames: must be even (half the period at each sign), got 7",
        ),
        (
            "flush_ms = 500",
            "flush_ms = 5000",
            "logging.flush_ms: must be in [1, 1000], got 5000",
        ),
    ] {
        assert_eq!(err_of(&GYMNAST_TOML.replace(from, to)), error);
    }
    // The key and the bound.
    for (from, to, prefix) in [
        (
            "torque_limit_nm = 3.823",
            "torque_limit_nm = 8.0",
            "safety.torque_limit_nm: must be > 0 and <= motor.stall_torque_nm",
        ),
        (
            "phi_integral_limit_nm = 1.0",
            "phi_integral_limit_nm = 5",
            "controller.balance.phi_integral_limit_nm: must be in [0, 3.823]",
        ),
        (
            "dither_nm = 0.45 ",
            "dither_nm = 1.0 ",
            "controller.balance.dither_nm: must be in [0, 0.955",
        ),
        (
            "dither_period_frames = 8 ",
            "dither_period_frames = 0 ",
            "controller.balance.dither_period_frames: must be in [2, 1000], got 0",
        ),
        ("g_m_s2 = 9.81", "g_m_s2 = nan", "plant.g_m_s2:"),
    ] {
        assert_starts(&GYMNAST_TOML.replace(from, to), prefix);
    }
    // Above half of stall: only when asked for by name.
    let t = GYMNAST_TOML.replace("torque_limit_nm = 3.823", "torque_limit_nm = 4.0");
    let e = assert_starts(
        &t,
        "safety.torque_limit_nm: 4 N·m is more than half of motor.stall_torque_nm",
    );
    assert!(
        e.contains("safety.torque_limit_above_half_stall = true"),
        "{e}"
    );
    let t = t.replace(
        "torque_limit_nm = 4.0",
        "torque_limit_nm = 4.0\ntorque_limit_above_half_stall = true",
    );
    let rig = RigFile::from_str(&t).expect("allowed by name");
    assert_eq!(rig.safety.torque_limit_nm, 4.0);
    let t = IWIP_TOML.replace("t_s = 14.0", "t_s = -14.0");
    assert_starts(&t, "simulation.pushes[1].t_s:");
    let t = GYMNAST_TOML.replace("[-23.0, 0.0], [-23.0, 0.0]", "[-23.0, 1.0], [23.0, 0.0]");
    let e = err_of(&t);
    assert!(
        e.contains("controller.balance.poles[2]") && e.contains("controller.balance.poles[3][0]"),
        "{e}"
    );
    // Link budget: 4 ms is too short at 57600 baud.
    let t = GYMNAST_TOML.replace("baud = 115200", "baud = 57600");
    assert!(err_of(&t).contains("link.stream_period_us"));
    // Several problems at once are all reported.
    let t = GYMNAST_TOML
        .replace("link2_mass_kg = 0.492", "link2_mass_kg = 0")
        .replace("sign = 1\nnoise", "sign = 2\nnoise");
    let e = RigFile::from_str(&t).unwrap_err();
    let keys: Vec<&str> = e.field_errors().iter().map(|f| f.key.as_str()).collect();
    assert_eq!(keys, ["plant.link2_mass_kg", "sensors.passive_pot.sign"]);
}

#[test]
fn errors_from_files_name_the_path_and_never_panic() {
    let dir = rig_testkit::fresh_dir("rig-model-test");
    let f = rig_testkit::write_file(
        &dir,
        "bad.toml",
        GYMNAST_TOML.replace("rotate_mb = 256", "rotate_mbb = 256"),
    );
    let e = RigFile::from_path(&f).unwrap_err().to_string();
    assert!(e.starts_with(&f.display().to_string()), "{e}");
    assert!(e.contains("logging.rotate_mbb"), "{e}");
    std::fs::write(&f, GYMNAST_TOML.replace("rotate_s = 600", "rotate_s = 0")).unwrap();
    let e = RigFile::from_path(&f).unwrap_err().to_string();
    // The line of the key, as a compiler says it.
    let line = GYMNAST_TOML
        .lines()
        .position(|l| l.starts_with("rotate_s = "))
        .expect("rotate_s in the shipped file")
        + 1;
    assert_eq!(
        e,
        format!(
            "{}:{line}: logging.rotate_s: must be in [1, 86400 * 7], got 0",
            f.display()
        )
        .replace("86400 * 7", "604800")
    );
    let e = RigFile::from_path(dir.join("missing.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Io { .. }));
    std::fs::remove_dir_all(&dir).ok();
    // Garbage, truncations and empty input give errors, not panics.
    for t in ["", "[[[", "rig = 3", "[rig]\nkind = 5", "\u{0}\u{1}"] {
        assert!(RigFile::from_str(t).is_err());
    }
    for n in (0..GYMNAST_TOML.len()).step_by(97) {
        if let Some(t) = GYMNAST_TOML.get(..n) {
            let _ = RigFile::from_str(t);
        }
    }
}

#[test]
fn serialises_back_to_an_equal_rig() {
    for r in [RigFile::default_gymnast(), RigFile::default_iwip()] {
        let text = toml::to_string(&r).unwrap();
        assert_eq!(RigFile::from_str(&text).unwrap(), r, "{text}");
    }
}

#[test]
fn arm_envelope_wraps() {
    let g = RigFile::default_gymnast();
    assert!(g.safety.in_arm_envelope(0.1, [0.0, 0.0]));
    assert!(g.safety.in_arm_envelope(3.1, [0.0, 0.0]));
    assert!(g.safety.in_arm_envelope(-3.1, [0.0, 0.0]));
    assert!(g
        .safety
        .in_arm_envelope(0.1 + 4.0 * std::f64::consts::PI, [0.0, 0.0]));
    assert!(!g.safety.in_arm_envelope(1.5, [0.0, 0.0]));
    assert!(!g.safety.in_arm_envelope(0.1, [5.0, 0.0]));
    assert!(!g.safety.in_arm_envelope(f64::NAN, [0.0, 0.0]));
    let i = RigFile::default_iwip();
    assert!(i.safety.in_arm_envelope(0.16, [0.0, 0.0]));
    assert!(!i.safety.in_arm_envelope(0.19, [0.0, 0.0]));
    assert_eq!(i.realtime.priority_for(ProcessName::Logger), None);
    assert_eq!(i.realtime.priority_for(ProcessName::Io), Some(90));
}

/// Replace `from` (which must occur exactly once) by `to`.
fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "{from}");
    text.replacen(from, to, 1)
}

#[test]
fn every_section_reports_in_order_with_its_full_key() {
    let mut t = GYMNAST_TOML.to_string();
    for (from, to) in [
        ("name = \"gymnast\"", "name = \" \""),
        ("link1_mass_kg = 0.576", "link1_mass_kg = -1"),
        ("passive_coulomb_nm = 0.0 ", "passive_coulomb_nm = -1.0 "),
        ("gear_ratio = 14.0", "gear_ratio = 0.5"),
        ("edges_per_rev = 896", "edges_per_rev = 2"),
        ("echo_timeout_ms = 20", "echo_timeout_ms = 0"),
        ("heartbeat_timeout_ms = 100", "heartbeat_timeout_ms = 10"),
        ("lipschitz = 400.0", "lipschitz = 0"),
        ("kp = 58.0", "kp = -1"),
        ("lqr_r = 1.0 ", "lqr_r = 0.0 "),
        ("substeps = 4 ", "substeps = 0 "),
        ("capture_level = 0.7", "capture_level = 2"),
        ("atan_gain_s = 3.0", "atan_gain_s = 0"),
        ("release_theta_rad = 0.8", "release_theta_rad = 0.1"),
        ("stale_state_ms = 12", "stale_state_ms = 0"),
        ("rotate_mb = 256", "rotate_mb = 0"),
        ("base_priority = 80", "base_priority = 0"),
        ("lock_step_timeout_ms = 100", "lock_step_timeout_ms = 0"),
        ("active_coulomb_nm = 0.015", "active_coulomb_nm = -0.015"),
    ] {
        t = replace_once(&t, from, to);
    }
    assert_eq!(
        err_of(&t),
        [
            "rig.name: must not be empty",
            "plant.link1_mass_kg: must be > 0, got -1",
            "plant.friction.passive_coulomb_nm: must be in [0, 100], got -1",
            "motor.gear_ratio: must be in [1, 10000], got 0.5",
            "sensors.active_encoder.edges_per_rev: must be in [4, 16777216], got 2",
            "link.echo_timeout_ms: must be in [1, 10000], got 0",
            "timing.heartbeat_timeout_ms: must be > timing.heartbeat_period_ms (20) and <= 60000, got 10",
            "estimator.levant.lipschitz: must be > 0, got 0",
            "controller.swing_up.kp: must be in [0, 10000], got -1",
            "controller.balance.lqr_r: must be > 0, got 0",
            "controller.observer.substeps: must be in [1, 100], got 0",
            "controller.switching.capture_level: must be in [0, 1], got 2",
            "controller.swing_up.atan_gain_s: must be > 0, got 0",
            "controller.switching.release_theta_rad: must be > controller.switching.capture_theta_rad (0.4) and <= pi, got 0.1",
            "safety.stale_state_ms: must be in [1, 10000], got 0",
            "logging.rotate_mb: must be in [1, 1048576], got 0",
            "realtime.base_priority: must be in [1, 99], got 0",
            "simulation.lock_step_timeout_ms: must be in [1, 60000], got 0",
            "simulation.plant.friction.active_coulomb_nm: must be in [0, 100], got -0.015",
        ]
        .join("; ")
    );
    let t = replace_once(IWIP_TOML, "alpha2 = 5.0", "alpha2 = 0");
    let t = replace_once(&t, "beta = 23.5", "beta = -1");
    assert_eq!(
        err_of(&t),
        "controller.rise.alpha2: must be > 0, got 0; controller.rise.beta: must be in [0, 10000], got -1"
    );
}

#[test]
fn the_simulated_plant_is_the_model_with_the_overrides_over_it() {
    use crate::plant::Plant;
    let rig = RigFile::default_gymnast();
    // The shipped files give the simulator friction and the controllers' model none.
    assert_eq!(rig.plant_model().friction().passive_coulomb_nm, 0.0);
    let sim = rig.simulated_plant();
    assert_eq!(sim.friction().passive_coulomb_nm, 0.005);
    assert_eq!(sim.friction().active_viscous_nm_s, 0.0005);
    // Keys not overridden are the model's.
    let (PlantConfig::Gymnast(model), Ok(PlantConfig::Gymnast(true_p))) =
        (rig.plant, rig.simulated_plant_config())
    else {
        panic!("gymnast rig")
    };
    assert_eq!(model.link1_mass_kg, true_p.link1_mass_kg);
    // A body parameter and the motor, overridden.
    let t = replace_once(
        GYMNAST_TOML,
        "[simulation.plant.friction]",
        "[simulation.motor]\nstall_torque_nm = 8.0\n\n[simulation.plant]\nlink2_mass_kg = 0.55\n\n[simulation.plant.friction]",
    );
    let r = RigFile::from_str(&t).unwrap();
    let Ok(PlantConfig::Gymnast(p)) = r.simulated_plant_config() else {
        panic!("gymnast rig")
    };
    assert_eq!(p.link2_mass_kg, 0.55);
    assert_eq!(p.friction.passive_coulomb_nm, 0.005);
    assert_eq!(r.simulated_motor().stall_torque_nm, 8.0);
    assert_eq!(r.simulated_motor().gear_ratio, 14.0);
    assert_eq!(r.motor.stall_torque_nm, 7.646);
    // It survives the trip through TOML (the logger stores the rig file in each MCAP).
    let back = RigFile::from_str(&toml::to_string(&r).unwrap()).unwrap();
    assert_eq!(back, r);
    assert_eq!(back.simulated_plant(), r.simulated_plant());
}

#[test]
fn a_simulated_plant_set_whole_is_the_one_simulated() {
    let mut rig = RigFile::default_gymnast();
    let Ok(PlantConfig::Gymnast(mut p)) = rig.simulated_plant_config() else {
        panic!("gymnast rig")
    };
    p.link1_mass_kg *= 1.1;
    rig.set_simulated_plant(&PlantConfig::Gymnast(p)).unwrap();
    let mut m = rig.motor;
    m.stall_torque_nm *= 0.9;
    rig.set_simulated_motor(&m).unwrap();
    rig.validate().unwrap();
    assert_eq!(rig.simulated_plant_config(), Ok(PlantConfig::Gymnast(p)));
    assert_eq!(rig.simulated_motor(), m);
    assert_ne!(rig.plant, PlantConfig::Gymnast(p));
    let iwip = RigFile::default_iwip().plant;
    assert!(rig.set_simulated_plant(&iwip).is_err());
}

#[test]
fn bad_simulated_plant_keys_are_named() {
    let t = replace_once(
        GYMNAST_TOML,
        "[simulation.plant.friction]",
        "[simulation.plant]\nlink1_mas_kg = 0.5\n\n[simulation.plant.friction]",
    );
    assert_names(&t, "simulation.plant: unknown field `link1_mas_kg`");
    let t = replace_once(
        GYMNAST_TOML,
        "[simulation.plant.friction]",
        "[simulation.plant]\nlink1_mass_kg = -0.5\n\n[simulation.motor]\ngear_ratio = \"x\"\n\n[simulation.plant.friction]",
    );
    let e = assert_names(&t, "simulation.plant.link1_mass_kg: must be > 0, got -0.5");
    assert!(e.contains("simulation.motor: invalid type"), "{e}");
    // A bad [plant] value is reported once, under its own key.
    let t = replace_once(GYMNAST_TOML, "link1_mass_kg = 0.576", "link1_mass_kg = -1");
    let e = err_of(&t);
    assert_eq!(e.matches("link1_mass_kg").count(), 1, "{e}");
}
