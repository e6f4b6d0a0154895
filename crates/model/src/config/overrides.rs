//! `--set KEY=VALUE` on a rig file's text (`rig replay`, `rig scenario`): one key changed,
//! then the whole file parsed and checked again, so a bad key or value is named exactly as in
//! a rig file (`controller.balance.lqr_r: must be > 0, got -1`).

use super::RigFile;

/// Splits `KEY=VALUE` (the form the command lines take), naming what is missing.
pub fn parse_set(text: &str) -> Result<(String, String), String> {
    match text.split_once('=') {
        Some((k, v)) if !k.trim().is_empty() && !v.trim().is_empty() => {
            Ok((k.trim().to_string(), v.trim().to_string()))
        }
        _ => Err(format!(
            "--set {text:?}: expected KEY=VALUE, e.g. controller.balance.lqr_r=2"
        )),
    }
}

/// `text` with each `(key, value)` set, checked as a rig file: the new text and the rig.
///
/// The value is read as TOML (`2`, `2.5`, `true`, `[1.0, 2.0]`, `"kalman"`); a bare word that is
/// not TOML is taken as a string (`estimator.kind=kalman`). A key whose parent is not a table
/// is refused; a key the rig file does not know is refused by the rig file's own check.
pub fn with_overrides(text: &str, sets: &[(String, String)]) -> Result<(String, RigFile), String> {
    let mut table: toml::Table = toml::from_str(text).map_err(|e| format!("rig file: {e}"))?;
    for (key, value) in sets {
        set_key(&mut table, key, parse_value(value))?;
    }
    let out = toml::to_string(&table).map_err(|e| format!("rig file: {e}"))?;
    let rig = RigFile::from_str(&out).map_err(|e| format!("--set: {e}"))?;
    Ok((out, rig))
}

fn parse_value(value: &str) -> toml::Value {
    let doc = format!("v = {value}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.into())),
        Err(_) => toml::Value::String(value.into()),
    }
}

fn set_key(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("--set {key}: empty part in the key"));
    }
    let (last, parents) = parts.split_last().expect("split yields one part at least");
    let mut t = table;
    for (i, p) in parents.iter().enumerate() {
        let entry = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = match entry {
            toml::Value::Table(inner) => inner,
            _ => {
                return Err(format!(
                    "--set {key}: {} is a value, not a section",
                    parts[..=i].join(".")
                ))
            }
        };
    }
    t.insert(last.to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gymnast() -> String {
        RigFile::default_gymnast().to_toml().unwrap()
    }

    #[test]
    fn a_set_key_changes_the_rig_and_only_that_key() {
        let base = RigFile::from_str(&gymnast()).unwrap();
        let sets = [("safety.torque_limit_nm".to_string(), "2.5".to_string())];
        let (_, rig) = with_overrides(&gymnast(), &sets).unwrap();
        assert_eq!(rig.safety.torque_limit_nm, 2.5);
        assert_eq!(
            rig.timing.heartbeat_timeout_ms,
            base.timing.heartbeat_timeout_ms
        );
        assert_ne!(base.safety.torque_limit_nm, 2.5);
    }

    #[test]
    fn a_bad_key_or_value_is_named() {
        let e = with_overrides(&gymnast(), &[("safety.torque_limt_nm".into(), "2".into())])
            .unwrap_err();
        assert!(e.contains("torque_limt_nm"), "{e}");
        let e = with_overrides(
            &gymnast(),
            &[("safety.torque_limit_nm".into(), "-1".into())],
        )
        .unwrap_err();
        assert!(e.contains("safety.torque_limit_nm"), "{e}");
        let e = with_overrides(&gymnast(), &[("rig.kind.x".into(), "1".into())]).unwrap_err();
        assert!(e.contains("rig.kind is a value"), "{e}");
        assert!(parse_set("lqr_r").unwrap_err().contains("KEY=VALUE"));
        assert_eq!(
            parse_set("a.b = 2").unwrap(),
            ("a.b".to_string(), "2".to_string())
        );
    }
}
