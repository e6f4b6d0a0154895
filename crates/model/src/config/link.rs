//! `[link]`: the serial link to the board, and its per-cycle byte budget.

use serde::{Deserialize, Serialize};

use super::{Checker, ANSWER_MAX_BYTES, BITS_PER_BYTE, STREAM_LINE_MAX_BYTES};

/// `[link]`: the serial link to the board.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// Baud rate, bit/s (8N1: 10 bits per byte).
    pub baud: u32,
    /// Board stream period (one measurement frame per period), µs.
    pub stream_period_us: u32,
    /// Default serial device (the command line's `--port` wins), e.g. `/dev/ttyUSB0`.
    #[serde(default)]
    pub port: Option<String>,
    /// How long `rig-io` waits for a command echo before giving up on it, ms.
    pub echo_timeout_ms: u32,
}

impl LinkConfig {
    /// Wire time of one byte, µs.
    pub fn byte_time_us(&self) -> f64 {
        BITS_PER_BYTE as f64 * 1e6 / self.baud as f64
    }
    /// Wire time of the longest stream line, µs.
    pub fn stream_line_time_us(&self) -> f64 {
        STREAM_LINE_MAX_BYTES as f64 * self.byte_time_us()
    }
    /// Wire time of the longest per-cycle answer, µs.
    pub fn answer_time_us(&self) -> f64 {
        ANSWER_MAX_BYTES as f64 * self.byte_time_us()
    }
    /// Stream period, s.
    pub fn period_s(&self) -> f64 {
        self.stream_period_us as f64 * 1e-6
    }
}

impl LinkConfig {
    pub(super) fn check(&self, v: &mut Checker) {
        let l = self;
        v.urange("link.baud", l.baud as u64, 1200, 4_000_000);
        v.urange(
            "link.stream_period_us",
            l.stream_period_us as u64,
            250,
            1_000_000,
        );
        v.urange("link.echo_timeout_ms", l.echo_timeout_ms as u64, 1, 10_000);
        let period_us = l.stream_period_us as f64;
        if l.baud > 0 {
            let need = l.stream_line_time_us() + l.answer_time_us();
            if need > period_us {
                v.err(
                    "link.stream_period_us",
                    format!(
                        "a {STREAM_LINE_MAX_BYTES}-byte stream line plus a {ANSWER_MAX_BYTES}-byte \
                         answer need {need:.0} us at {} baud, more than the period, got {}",
                        l.baud, l.stream_period_us
                    ),
                );
            }
        }
    }
}
