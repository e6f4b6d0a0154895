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

/// `s` as a number that `ok` accepts, else "must be `what`, got `s`" (NaN is never accepted:
/// every comparison with it is false).
fn number_where(s: &str, ok: impl Fn(f64) -> bool, what: &str) -> Result<f64, String> {
    let v = number(s)?;
    if ok(v) {
        Ok(v)
    } else {
        Err(format!("must be {what}, got {s}"))
    }
}

/// A duration in seconds, in [0, [`MAX_SECONDS`]].
pub fn seconds(s: &str) -> Result<f64, String> {
    number_where(
        s,
        |v| (0.0..=MAX_SECONDS).contains(&v),
        &format!("a duration in [0, {MAX_SECONDS}] s"),
    )
}

/// A duration in seconds, in (0, [`MAX_SECONDS`]].
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    number_where(
        s,
        |v| v > 0.0 && v <= MAX_SECONDS,
        &format!("a duration in (0, {MAX_SECONDS}] s"),
    )
}

/// A finite number greater than zero (a weight, a tolerance, a standard deviation).
pub fn positive(s: &str) -> Result<f64, String> {
    number_where(
        s,
        |v| v > 0.0 && v.is_finite(),
        "a finite number greater than 0",
    )
}

/// A serial baud rate, in [300, 12 000 000] bit/s.
pub fn baud(s: &str) -> Result<u32, String> {
    match s.trim().parse::<u32>() {
        Ok(v) if (300..=12_000_000).contains(&v) => Ok(v),
        _ => Err(format!(
            "must be a baud rate in [300, 12000000] bit/s, got {s}"
        )),
    }
}

/// A wall-clock wait in whole milliseconds, in [1, 600 000] (ten minutes).
pub fn millis(s: &str) -> Result<u32, String> {
    match s.trim().parse::<u32>() {
        Ok(v) if (1..=600_000).contains(&v) => Ok(v),
        _ => Err(format!(
            "must be a whole number of ms in [1, 600000], got {s}"
        )),
    }
}

/// A delay in whole microseconds, in [0, 10 000 000] (ten seconds).
pub fn micros(s: &str) -> Result<u64, String> {
    match s.trim().parse::<u64>() {
        Ok(v) if v <= 10_000_000 => Ok(v),
        _ => Err(format!(
            "must be a whole number of µs in [0, 10000000], got {s}"
        )),
    }
}

/// A rate in Hz, in (0, 100 000].
pub fn rate_hz(s: &str) -> Result<f64, String> {
    number_where(s, |v| v > 0.0 && v <= 100_000.0, "a rate in (0, 100000] Hz")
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
        for bad in ["0", "-2", "nan", "inf", "x"] {
            assert!(positive(bad).is_err(), "{bad}");
        }
        assert_eq!(positive("0.1"), Ok(0.1));
        for bad in ["0", "-9600", "299", "1e6", "x", "12000001"] {
            assert!(baud(bad).is_err(), "{bad}");
        }
        assert_eq!(baud("115200"), Ok(115_200));
        for bad in ["0", "-1", "600001", "2.5"] {
            assert!(millis(bad).is_err(), "{bad}");
        }
        assert_eq!(millis("40"), Ok(40));
        for bad in ["-1", "10000001", "18446744073709551615", "1.5"] {
            assert!(micros(bad).is_err(), "{bad}");
        }
        assert_eq!(micros("0"), Ok(0));
    }
}
