//! Value parsers for command-line numbers that become durations or rates: a negative, NaN or
//! infinite value is refused by clap with a message naming the argument and the range, instead
//! of a panic in `Duration::from_secs_f64` later.

/// The longest duration any command takes, s (about 11.6 days).
pub const MAX_SECONDS: f64 = 1e6;

fn number(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| format!("{s:?} is not a number"))
}

/// A duration in seconds, in [0, [`MAX_SECONDS`]].
pub fn seconds(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if (0.0..=MAX_SECONDS).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "must be a duration in [0, {MAX_SECONDS}] s, got {s}"
        ))
    }
}

/// A duration in seconds, in (0, [`MAX_SECONDS`]].
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v > 0.0 && v <= MAX_SECONDS {
        Ok(v)
    } else {
        Err(format!(
            "must be a duration in (0, {MAX_SECONDS}] s, got {s}"
        ))
    }
}

/// A rate in Hz, in (0, 100 000].
pub fn rate_hz(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v > 0.0 && v <= 100_000.0 {
        Ok(v)
    } else {
        Err(format!("must be a rate in (0, 100000] Hz, got {s}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_durations_and_rates_are_refused_with_the_range() {
        for bad in ["-1", "nan", "NaN", "inf", "-inf", "1e7", "x", ""] {
            assert!(seconds(bad).is_err(), "{bad}");
            assert!(positive_seconds(bad).is_err(), "{bad}");
            assert!(rate_hz(bad).is_err(), "{bad}");
        }
        assert_eq!(seconds("0"), Ok(0.0));
        assert!(positive_seconds("0").is_err());
        assert_eq!(positive_seconds("2.5"), Ok(2.5));
        assert_eq!(rate_hz("250"), Ok(250.0));
        assert!(seconds("-1").unwrap_err().contains("[0, 1000000] s"));
    }
}
