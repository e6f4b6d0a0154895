//! Golden byte transcripts of the board link (`tests/golden/*.txt`), read for the tests that
//! check `rig-simplant` (`crates/simplant/tests/golden.rs`) and `rig-io`
//! (`crates/io/tests/golden.rs`) against them.
//!
//! The transcripts are written by hand from `docs/PROTOCOL.md`; this reader shares no code with
//! `rig-protocol` on purpose: the point is to check that code against something it did not
//! produce. Format, one step a line:
//!
//! - `# …` and blank lines: comments.
//! - `> BYTES`: PC → board. `< BYTES`: board → PC. BYTES is the rest of the line after the one
//!   space, taken literally, with the escapes `\r`, `\n`, `\\` and `\xHH`. In a board → PC line,
//!   `{t}` stands for a stream line's board time: 1 to 10 decimal digits without leading zeros,
//!   at most 4294967295, and one `! period` after the previous `{t}`.
//! - `! WORD [ARG]`: an action or a check of the test; see [`Step::Do`]. `! quiet MS` checks that
//!   the side under test sends nothing for MS milliseconds; `! period MS` sets the step of `{t}`.
//!
//! Included by `#[path]` from each test (it is not a crate of its own).

#![allow(dead_code)] // each test uses its own half of the steps

use std::path::PathBuf;

/// One step of a transcript.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Bytes the PC sends to the board.
    Pc(Pattern),
    /// Bytes the board sends to the PC.
    Board(Pattern),
    /// `! quiet MS`: the side under test sends nothing for this long.
    Quiet {
        /// How long, ms.
        ms: u64,
        /// Line number in the file, from 1.
        line: usize,
    },
    /// `! period MS`: consecutive `{t}` differ by this much, ms.
    Period(u32),
    /// Any other `! WORD [ARG]`, with its line number for messages.
    Do {
        /// The word.
        word: String,
        /// The rest of the line, trimmed (may be empty).
        arg: String,
        /// Line number in the file, from 1.
        line: usize,
    },
}

/// Bytes, possibly with `{t}` holes.
#[derive(Debug, Clone, PartialEq)]
pub struct Pattern {
    /// Literal parts; a `{t}` sits between each two.
    pub parts: Vec<Vec<u8>>,
    /// Line number in the file, from 1.
    pub line: usize,
}

impl Pattern {
    /// The bytes of a pattern without holes (what a test writes).
    pub fn literal(&self) -> &[u8] {
        assert!(
            self.parts.len() == 1,
            "line {}: {{t}} in bytes to be written",
            self.line
        );
        &self.parts[0]
    }

    /// Matches the start of `buf`. `Ok(None)`: not enough bytes yet (so far they agree);
    /// `Ok(Some((n, times)))`: the first `n` bytes match, `{t}` read as `times`; `Err`: they
    /// differ, with a message naming the line and both byte strings.
    pub fn match_start(&self, buf: &[u8]) -> Result<Option<(usize, Vec<u32>)>, String> {
        let mut pos = 0;
        let mut times = Vec::new();
        for (i, part) in self.parts.iter().enumerate() {
            if i > 0 {
                let digits = buf[pos..].iter().take_while(|b| b.is_ascii_digit()).count();
                if pos + digits == buf.len() {
                    return if digits > 10 {
                        Err(self.mismatch(buf, "a board time of more than 10 digits"))
                    } else {
                        Ok(None)
                    };
                }
                let text = &buf[pos..pos + digits];
                let t = std::str::from_utf8(text)
                    .ok()
                    .filter(|s| !s.is_empty() && (s.len() == 1 || !s.starts_with('0')))
                    .and_then(|s| s.parse::<u32>().ok())
                    .ok_or_else(|| self.mismatch(buf, "a board time (u32, no leading zero)"))?;
                times.push(t);
                pos += digits;
            }
            let have = (buf.len() - pos).min(part.len());
            if buf[pos..pos + have] != part[..have] {
                return Err(self.mismatch(buf, "these bytes"));
            }
            if have < part.len() {
                return Ok(None);
            }
            pos += part.len();
        }
        Ok(Some((pos, times)))
    }

    fn mismatch(&self, buf: &[u8], what: &str) -> String {
        format!(
            "transcript line {}: expected {}, got {} (wanted {what})",
            self.line,
            show(&self.parts.join(&b"{t}"[..])),
            show(buf)
        )
    }
}

/// Bytes as a transcript would write them (printable ASCII as is, the rest escaped).
pub fn show(bytes: &[u8]) -> String {
    let mut s = String::from("\"");
    for &b in bytes {
        match b {
            b'\r' => s.push_str("\\r"),
            b'\n' => s.push_str("\\n"),
            b'\\' => s.push_str("\\\\"),
            0x20..=0x7e => s.push(b as char),
            _ => s.push_str(&format!("\\x{b:02x}")),
        }
    }
    s.push('"');
    s
}

/// The transcript file `name` under `tests/golden/` of the workspace.
pub fn path(name: &str) -> PathBuf {
    // Every crate of the workspace sits at crates/<name>/.
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(name)
}

/// Reads and parses `tests/golden/<name>`; panics with the line on a malformed transcript.
pub fn load(name: &str) -> Vec<Step> {
    let p = path(name);
    let text = std::fs::read_to_string(&p)
        .unwrap_or_else(|e| panic!("cannot read transcript {}: {e}", p.display()));
    parse(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Parses a transcript's text.
pub fn parse(text: &str) -> Result<Vec<Step>, String> {
    let mut steps = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        if raw.trim().is_empty() || raw.starts_with('#') {
            continue;
        }
        let (kind, rest) = raw.split_at(1);
        let body = rest
            .strip_prefix(' ')
            .ok_or_else(|| format!("line {line}: expected one space after {kind:?}"))?;
        match kind {
            ">" | "<" => {
                let parts = unescape(body, kind == "<").map_err(|e| format!("line {line}: {e}"))?;
                let pat = Pattern { parts, line };
                steps.push(if kind == ">" {
                    Step::Pc(pat)
                } else {
                    Step::Board(pat)
                });
            }
            "!" => {
                let body = body.trim();
                let (word, arg) = body.split_once(' ').unwrap_or((body, ""));
                let num = || {
                    arg.trim()
                        .parse::<u64>()
                        .map_err(|_| format!("line {line}: `! {word}` wants a number of ms"))
                };
                steps.push(match word {
                    "quiet" => Step::Quiet { ms: num()?, line },
                    "period" => Step::Period(num()? as u32),
                    _ => Step::Do {
                        word: word.to_string(),
                        arg: arg.trim().to_string(),
                        line,
                    },
                });
            }
            _ => return Err(format!("line {line}: a step starts with >, <, ! or #")),
        }
    }
    Ok(steps)
}

/// Undoes the escapes; splits at `{t}` when `holes`.
fn unescape(s: &str, holes: bool) -> Result<Vec<Vec<u8>>, String> {
    let b = s.as_bytes();
    let mut parts = vec![Vec::new()];
    let mut i = 0;
    while i < b.len() {
        if holes && b[i..].starts_with(b"{t}") {
            parts.push(Vec::new());
            i += 3;
            continue;
        }
        let out = parts.last_mut().expect("never empty");
        if b[i] != b'\\' {
            out.push(b[i]);
            i += 1;
            continue;
        }
        match b.get(i + 1) {
            Some(b'r') => out.push(b'\r'),
            Some(b'n') => out.push(b'\n'),
            Some(b'\\') => out.push(b'\\'),
            Some(b'x') => {
                let hex = s.get(i + 2..i + 4).ok_or("\\x wants two hex digits")?;
                out.push(u8::from_str_radix(hex, 16).map_err(|_| "\\x wants two hex digits")?);
                i += 2;
            }
            _ => return Err(format!("unknown escape at byte {i}")),
        }
        i += 2;
    }
    Ok(parts)
}

/// Checks each `{t}` against the one before: `period` ms later (modulo 2³², as board time
/// wraps). `last` is the previous `{t}` seen, updated.
pub fn check_times(
    times: &[u32],
    last: &mut Option<u32>,
    period: Option<u32>,
    line: usize,
) -> Result<(), String> {
    for &t in times {
        if let (Some(prev), Some(p)) = (*last, period) {
            if t.wrapping_sub(prev) != p {
                return Err(format!(
                    "transcript line {line}: board time {t} ms, expected {prev} + {p}"
                ));
            }
        }
        *last = Some(t);
    }
    Ok(())
}

/// Which side of the link the test checks; the test plays the other one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Under {
    /// The board (`rig-simplant`): the test writes the `>` steps and expects the `<` ones.
    Board,
    /// The PC (`rig-io`): the test writes the `<` steps and expects the `>` ones.
    Pc,
}

/// The test's end of the link.
pub trait Wire {
    /// Writes bytes to the side under test.
    fn send(&mut self, bytes: &[u8]);
    /// Bytes the side under test sent, waiting at most `timeout_ms` for the first; empty when
    /// none came.
    fn receive(&mut self, timeout_ms: u64) -> Vec<u8>;
    /// A `! WORD ARG` step other than `quiet` and `period` (transcript line `line`).
    fn act(&mut self, word: &str, arg: &str, line: usize);
}

/// Longest wait for an expected line, ms: a process starting on a loaded machine (rig-io's first
/// bytes), or rig-io's watchdog answer in `pc_*.txt` (after its 400 ms deadline).
pub const EXPECT_TIMEOUT_MS: u64 = 10_000;

/// Plays `steps` against the side `under` test through `wire`; panics at the first byte that
/// differs, a line that does not come, or bytes where the transcript wants none. What comes
/// after the last step is not looked at (end a transcript with `! quiet` to check it).
pub fn play(steps: &[Step], under: Under, wire: &mut impl Wire) {
    let mut buf: Vec<u8> = Vec::new();
    let mut period = None;
    let mut last_t = None;
    for step in steps {
        let (mine, theirs) = match (step, under) {
            (Step::Pc(p), Under::Board) | (Step::Board(p), Under::Pc) => (Some(p), None),
            (Step::Pc(p), Under::Pc) | (Step::Board(p), Under::Board) => (None, Some(p)),
            _ => (None, None),
        };
        if let Some(p) = mine {
            wire.send(p.literal());
        }
        if let Some(p) = theirs {
            let end = now_ms() + EXPECT_TIMEOUT_MS;
            loop {
                match p.match_start(&buf) {
                    Ok(Some((n, times))) => {
                        check_times(&times, &mut last_t, period, p.line)
                            .unwrap_or_else(|e| panic!("{e}"));
                        buf.drain(..n);
                        break;
                    }
                    Ok(None) => {
                        let left = end.saturating_sub(now_ms());
                        let more = wire.receive(left);
                        if more.is_empty() && left == 0 {
                            panic!("{}", p.mismatch(&buf, "them within the time-out"));
                        }
                        buf.extend_from_slice(&more);
                    }
                    Err(e) => panic!("{e}"),
                }
            }
        }
        match step {
            Step::Quiet { ms, line } => {
                let end = now_ms() + ms;
                while now_ms() < end {
                    buf.extend(wire.receive(end.saturating_sub(now_ms())));
                }
                assert!(
                    buf.is_empty(),
                    "transcript line {line}: expected nothing for {ms} ms, got {}",
                    show(&buf)
                );
            }
            Step::Period(ms) => {
                period = Some(*ms);
                last_t = None;
            }
            Step::Do { word, arg, line } => wire.act(word, arg, *line),
            Step::Pc(_) | Step::Board(_) => {}
        }
    }
}

fn now_ms() -> u64 {
    use std::sync::OnceLock;
    static T0: OnceLock<std::time::Instant> = OnceLock::new();
    T0.get_or_init(std::time::Instant::now)
        .elapsed()
        .as_millis() as u64
}

/// Waits up to `timeout_ms` for `fd` to be readable, then reads what is there (non-blocking
/// `fd`). Empty on time-out, and on end of file or an error (the other side closed).
pub fn read_fd(fd: i32, timeout_ms: u64) -> Vec<u8> {
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd.
    let n = unsafe { libc::poll(&mut p, 1, timeout_ms.min(i32::MAX as u64) as i32) };
    if n <= 0 {
        return Vec::new();
    }
    let mut buf = [0u8; 4096];
    // SAFETY: valid buffer of that length.
    let got = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
    if got <= 0 {
        // A hung-up pty polls readable for ever: do not spin on it.
        std::thread::sleep(std::time::Duration::from_millis(timeout_ms.min(10)));
        return Vec::new();
    }
    buf[..got as usize].to_vec()
}

/// Writes all of `bytes` to `fd` (waiting while a non-blocking `fd` is full).
pub fn write_fd(fd: i32, mut bytes: &[u8]) {
    while !bytes.is_empty() {
        // SAFETY: valid buffer of that length.
        let n = unsafe { libc::write(fd, bytes.as_ptr().cast(), bytes.len()) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            assert!(
                e.kind() == std::io::ErrorKind::WouldBlock,
                "write to the link: {e}"
            );
            std::thread::sleep(std::time::Duration::from_millis(1));
            continue;
        }
        bytes = &bytes[n as usize..];
    }
}

#[test]
fn the_reader_reads_what_it_says() {
    let steps =
        parse("# c\n\n> $F,7\\r\\n\n< ${t},1\\x2c0\\r\\n\n! quiet 5\n! power-cycle\n").unwrap();
    assert_eq!(steps.len(), 4);
    let Step::Pc(p) = &steps[0] else { panic!() };
    assert_eq!(p.literal(), b"$F,7\r\n");
    let Step::Board(p) = &steps[1] else { panic!() };
    assert_eq!(p.match_start(b"$12,1,0\r\nX").unwrap(), Some((9, vec![12])));
    assert_eq!(p.match_start(b"$12,1").unwrap(), None);
    assert_eq!(p.match_start(b"$12").unwrap(), None);
    assert!(p.match_start(b"$012,1,0\r\n").is_err());
    assert!(p.match_start(b"$12,2,0\r\n").is_err());
    assert!(p.match_start(b"$99999999999,1,0\r\n").is_err());
    assert_eq!(steps[2], Step::Quiet { ms: 5, line: 5 });
    assert!(matches!(&steps[3], Step::Do { word, .. } if word == "power-cycle"));
    let mut last = None;
    assert!(check_times(&[4, 8], &mut last, Some(4), 1).is_ok());
    assert!(check_times(&[13], &mut last, Some(4), 1).is_err());
    assert!(parse(">$A").is_err());
}
