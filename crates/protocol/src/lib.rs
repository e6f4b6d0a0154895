//! `rig-protocol`: the board's serial protocol (`docs/PROTOCOL.md`), as pure byte-level code.
//!
//! Both ends of the link use this crate: `rig-io` (the PC side) frames and parses what the
//! board streams and encodes the commands it sends; `rig-simplant` (the simulated board) frames
//! and parses the commands it receives and formats the stream lines it sends. Keeping one
//! implementation on both sides means the simulator and the real link cannot drift apart.
//!
//! Everything here is pure: no I/O, no allocation, and no panic on any input. Lines are framed
//! by [`LineFramer`] into a fixed 64-byte buffer; integers are parsed and formatted by hand
//! from and into bytes.
//!
//! - [`LineFramer`]: arbitrary byte chunks in, complete `$…\r\n` lines out; everything it has
//!   to throw away is counted in [`LinkCounters`].
//! - [`parse_line`]: a board → PC line into a [`BoardLine`] (stream frame, echo, identify).
//! - [`parse_command`]: a PC → board line into a [`Command`] (used by the simulated board).
//! - [`Command::encode`] and [`format_stream_line`]: the two directions' line writers.
//! - [`FrameTracker`]: board-time bookkeeping for stream frames (gaps, wrap-around, dt).

/// Capacity of the framer's line buffer, terminator included. The longest legal line (the
/// identify answer) is 40 bytes; the longest stream line is 35.
pub const MAX_LINE: usize = 64;

/// The text the board sends after `$A,` in answer to a link test.
pub const IDENTIFY_TEXT: &[u8] = b"Feedback Control Of Robotic Gymnast";

/// The complete answer to a link test, as it goes on the wire.
pub const IDENTIFY_LINE: &[u8] = b"$A,Feedback Control Of Robotic Gymnast\r\n";

/// Largest value of the 12-bit ADC channels (`theta_raw`, `tau_raw`).
pub const ADC_MAX: u16 = 4095;

/// Largest duty cycle, in percent.
pub const DUTY_MAX: u8 = 100;

/// Longest encoded command: `$F,100\r\n`.
pub const COMMAND_MAX_LEN: usize = 8;

/// Longest stream line: `$4294967295,4095,-2147483648,4095\r\n`.
pub const STREAM_LINE_MAX_LEN: usize = 35;

// ---------------------------------------------------------------------------------------------
// Counters
// ---------------------------------------------------------------------------------------------

/// What the link had to throw away, and how many good lines it framed.
///
/// The framer fills `lines`, `malformed` (partial lines cut short), `resyncs`, `overlong` and
/// `garbage_bytes`; [`LinkCounters::count_error`] adds the parser's verdicts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Complete lines handed out by the framer (good or bad content).
    pub lines: u64,
    /// Lines that were cut short (`$` inside a line, `\r` not followed by `\n`) or whose
    /// content did not parse (see [`LinkCounters::count_error`]).
    pub malformed: u64,
    /// Of `malformed`: partial lines abandoned because a new `$` started a new line.
    pub resyncs: u64,
    /// Lines longer than [`MAX_LINE`] bytes, skipped up to their end.
    pub overlong: u64,
    /// Bytes outside any line (between a line's end and the next `$`).
    pub garbage_bytes: u64,
    /// Lines that parsed as far as an unknown command letter.
    pub unknown: u64,
    /// Lines with a well-formed number out of its allowed range.
    pub out_of_range: u64,
}

impl LinkCounters {
    /// Counts a parse verdict: unknown command, out-of-range value, or (anything else)
    /// malformed.
    pub fn count_error(&mut self, err: &ParseError) {
        match err {
            ParseError::UnknownCommand(_) => self.unknown += 1,
            ParseError::Field {
                reason: Reason::OutOfRange,
                ..
            } => self.out_of_range += 1,
            _ => self.malformed += 1,
        }
    }

    /// Lines or bytes thrown away for any reason (not counting good lines).
    pub fn rejected(&self) -> u64 {
        self.malformed + self.overlong + self.unknown + self.out_of_range
    }
}

// ---------------------------------------------------------------------------------------------
// Framer
// ---------------------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrameState {
    /// Between lines: waiting for `$`.
    Idle,
    /// Inside a line.
    InLine,
    /// Inside a line, just after `\r`.
    AfterCr,
    /// Throwing away the rest of a broken or overlong line, up to `\n` or the next `$`.
    Discard,
    /// A line was just handed out; the buffer is reset on the next byte.
    Done,
}

/// Turns arbitrary byte chunks into complete lines.
///
/// A line starts at `$` and ends at `\r\n` (a bare `\n` is tolerated). The lines handed out
/// include the `$` and the terminator exactly as received, so the board can echo them back
/// byte for byte; [`parse_line`] and [`parse_command`] accept them with the terminator.
///
/// - bytes between lines are skipped and counted as garbage;
/// - a `$` inside a line starts a new line; the partial one counts as malformed (resync);
/// - a `\r` followed by anything but `\n` makes the line malformed;
/// - a line longer than [`MAX_LINE`] is counted as overlong and skipped to its end.
#[derive(Debug, Clone)]
pub struct LineFramer {
    buf: [u8; MAX_LINE],
    len: usize,
    state: FrameState,
    counters: LinkCounters,
}

impl Default for LineFramer {
    fn default() -> Self {
        Self::new()
    }
}

impl LineFramer {
    /// An empty framer, waiting for `$`.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_LINE],
            len: 0,
            state: FrameState::Idle,
            counters: LinkCounters {
                lines: 0,
                malformed: 0,
                resyncs: 0,
                overlong: 0,
                garbage_bytes: 0,
                unknown: 0,
                out_of_range: 0,
            },
        }
    }

    /// The counters so far (framing ones, plus whatever was added through
    /// [`LineFramer::counters_mut`]).
    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    /// The counters, for adding parse verdicts ([`LinkCounters::count_error`]).
    pub fn counters_mut(&mut self) -> &mut LinkCounters {
        &mut self.counters
    }

    /// Forgets any partial line (counters are kept).
    pub fn reset(&mut self) {
        self.len = 0;
        self.state = FrameState::Idle;
    }

    /// Whether a line is in progress (a `$` was seen and its end was not).
    pub fn in_line(&self) -> bool {
        matches!(self.state, FrameState::InLine | FrameState::AfterCr)
    }

    fn start_line(&mut self) {
        self.buf[0] = b'$';
        self.len = 1;
        self.state = FrameState::InLine;
    }

    /// Appends a byte to the current line; on overflow the line is counted overlong and the
    /// rest of it is discarded.
    fn append(&mut self, byte: u8) -> bool {
        if self.len < MAX_LINE {
            self.buf[self.len] = byte;
            self.len += 1;
            true
        } else {
            self.counters.overlong += 1;
            self.len = 0;
            self.state = FrameState::Discard;
            false
        }
    }

    /// Feeds one byte; returns the line it completed, if any (terminator included).
    pub fn push_byte(&mut self, byte: u8) -> Option<&[u8]> {
        if self.state == FrameState::Done {
            self.len = 0;
            self.state = FrameState::Idle;
        }
        match self.state {
            FrameState::Idle | FrameState::Done => {
                if byte == b'$' {
                    self.start_line();
                } else {
                    self.counters.garbage_bytes += 1;
                }
                None
            }
            FrameState::Discard => {
                if byte == b'$' {
                    self.start_line();
                } else if byte == b'\n' {
                    self.state = FrameState::Idle;
                }
                None
            }
            FrameState::InLine => match byte {
                b'$' => {
                    self.counters.malformed += 1;
                    self.counters.resyncs += 1;
                    self.start_line();
                    None
                }
                b'\n' => self.finish(byte),
                b'\r' => {
                    if self.append(byte) {
                        self.state = FrameState::AfterCr;
                    }
                    None
                }
                _ => {
                    self.append(byte);
                    None
                }
            },
            FrameState::AfterCr => match byte {
                b'\n' => self.finish(byte),
                b'$' => {
                    self.counters.malformed += 1;
                    self.counters.resyncs += 1;
                    self.start_line();
                    None
                }
                _ => {
                    self.counters.malformed += 1;
                    self.len = 0;
                    self.state = FrameState::Discard;
                    None
                }
            },
        }
    }

    fn finish(&mut self, nl: u8) -> Option<&[u8]> {
        if !self.append(nl) {
            // The terminator itself overflowed: the overlong line ends here.
            self.state = FrameState::Idle;
            return None;
        }
        self.state = FrameState::Done;
        self.counters.lines += 1;
        Some(&self.buf[..self.len])
    }

    /// Feeds a chunk of bytes, calling `on_line` for every line it completes.
    pub fn push<F: FnMut(&[u8])>(&mut self, bytes: &[u8], mut on_line: F) {
        for &b in bytes {
            if let Some(line) = self.push_byte(b) {
                on_line(line);
            }
        }
    }
}

/// Removes a trailing `\r\n` or `\n` (if any) from a line.
pub fn strip_terminator(line: &[u8]) -> &[u8] {
    match line {
        [rest @ .., b'\r', b'\n'] => rest,
        [rest @ .., b'\n'] => rest,
        _ => line,
    }
}

// ---------------------------------------------------------------------------------------------
// Parsing
// ---------------------------------------------------------------------------------------------

/// Which part of a line was wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// Stream: board time in ms.
    Time,
    /// Stream: potentiometer counts.
    Theta,
    /// Stream: encoder edges.
    Phi,
    /// Stream: current-sense counts.
    Tau,
    /// Command: the letter (and what must directly follow it).
    Command,
    /// Command: the value after the comma.
    Value,
    /// Identify: the text after `$A,`.
    Text,
}

/// What was wrong with a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// The field is empty or absent.
    Missing,
    /// The field does not start with a digit (or `-` then a digit, for `phi`).
    NotANumber,
    /// Unexpected bytes after the field.
    TrailingJunk,
    /// The number does not fit its type.
    Overflow,
    /// The number fits its type but is outside the allowed range.
    OutOfRange,
    /// The text is not the expected one.
    Mismatch,
}

/// Why a line did not parse.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParseError {
    /// The line does not start with `$`.
    NoStart,
    /// Nothing after `$`.
    Empty,
    /// `$` followed by a byte that starts no known line kind (the byte is given).
    UnknownCommand(u8),
    /// A field was wrong.
    Field {
        /// Which field.
        field: Field,
        /// What was wrong with it.
        reason: Reason,
    },
}

impl ParseError {
    const fn field(field: Field, reason: Reason) -> Self {
        ParseError::Field { field, reason }
    }
}

impl core::fmt::Display for ParseError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ParseError::NoStart => write!(f, "line does not start with '$'"),
            ParseError::Empty => write!(f, "empty line"),
            ParseError::UnknownCommand(b) => write!(f, "unknown command byte 0x{b:02x}"),
            ParseError::Field { field, reason } => write!(f, "{field:?}: {reason:?}"),
        }
    }
}

impl std::error::Error for ParseError {}

/// A PC → board command (`docs/PROTOCOL.md` "PC → board: commands", report table A.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// `$A`: link test; the board answers [`IDENTIFY_LINE`].
    LinkTest,
    /// `$B,0` / `$B,1`: streaming off / on.
    Stream(bool),
    /// `$F,n`: PWM duty cycle in percent, 0..=100. Encoding a larger value produces a line
    /// the board will reject.
    Duty(u8),
    /// `$I,d`: motor direction, `true` (1) = positive torque.
    Direction(bool),
    /// `$X`: stop everything, latched until power-cycle.
    Stop,
}

impl Command {
    /// The command letter.
    pub const fn letter(&self) -> u8 {
        match self {
            Command::LinkTest => b'A',
            Command::Stream(_) => b'B',
            Command::Duty(_) => b'F',
            Command::Direction(_) => b'I',
            Command::Stop => b'X',
        }
    }

    /// A duty command, or `None` above 100 %.
    pub const fn duty(percent: u8) -> Option<Command> {
        if percent <= DUTY_MAX {
            Some(Command::Duty(percent))
        } else {
            None
        }
    }

    /// Writes the command line (`$F,37\r\n`, …) into `out` and returns its length, or 0 when
    /// `out` is too short ([`COMMAND_MAX_LEN`] bytes always suffice).
    pub fn encode(&self, out: &mut [u8]) -> usize {
        let mut w = Writer::new(out);
        w.byte(b'$');
        w.byte(self.letter());
        match *self {
            Command::LinkTest | Command::Stop => {}
            Command::Stream(on) | Command::Direction(on) => {
                w.byte(b',');
                w.byte(if on { b'1' } else { b'0' });
            }
            Command::Duty(d) => {
                w.byte(b',');
                w.u32(u32::from(d));
            }
        }
        w.byte(b'\r');
        w.byte(b'\n');
        w.finish()
    }

    /// The encoded command in a small fixed buffer.
    pub fn encoded(&self) -> Encoded {
        let mut buf = [0u8; COMMAND_MAX_LEN];
        let len = self.encode(&mut buf);
        Encoded {
            buf,
            len: len as u8,
        }
    }
}

/// An encoded command, by value (see [`Command::encoded`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Encoded {
    buf: [u8; COMMAND_MAX_LEN],
    len: u8,
}

impl Encoded {
    /// The bytes to put on the wire.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..usize::from(self.len).min(COMMAND_MAX_LEN)]
    }
}

/// A board → PC line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoardLine {
    /// A stream frame: `$<t>,<theta_raw>,<phi_raw>,<tau_raw>`.
    Stream {
        /// Board milliseconds since power-up (wraps).
        t_ms: u32,
        /// Potentiometer, 0..=4095.
        theta_raw: u16,
        /// Encoder edges since power-up.
        phi_raw: i32,
        /// Current sense, 0..=4095.
        tau_raw: u16,
    },
    /// The echo of a command the board carried out (`$X` for stop).
    Echo(Command),
    /// The answer to a link test: `$A,Feedback Control Of Robotic Gymnast`.
    Identify,
}

/// Result of scanning an unsigned decimal prefix.
struct Digits {
    value: u64,
    len: usize,
    overflow: bool,
}

/// Scans leading ASCII digits; `value` saturates once above `limit` (flagged `overflow`).
fn scan_digits(s: &[u8], limit: u64) -> Digits {
    let mut value: u64 = 0;
    let mut overflow = false;
    let mut len = 0;
    for &b in s {
        if !b.is_ascii_digit() {
            break;
        }
        len += 1;
        if !overflow {
            value = value * 10 + u64::from(b - b'0');
            if value > limit {
                overflow = true;
            }
        }
    }
    Digits {
        value,
        len,
        overflow,
    }
}

/// Parses a whole field as an unsigned number no larger than `limit` (type range).
fn parse_unsigned(s: &[u8], limit: u64, field: Field) -> Result<u64, ParseError> {
    if s.is_empty() {
        return Err(ParseError::field(field, Reason::Missing));
    }
    let d = scan_digits(s, limit);
    if d.len == 0 {
        return Err(ParseError::field(field, Reason::NotANumber));
    }
    if d.len != s.len() {
        return Err(ParseError::field(field, Reason::TrailingJunk));
    }
    if d.overflow {
        return Err(ParseError::field(field, Reason::Overflow));
    }
    Ok(d.value)
}

/// Parses a whole field as an i32 (optional leading `-`).
fn parse_i32(s: &[u8], field: Field) -> Result<i32, ParseError> {
    let (neg, digits) = match s {
        [b'-', rest @ ..] => (true, rest),
        _ => (false, s),
    };
    if s.is_empty() {
        return Err(ParseError::field(field, Reason::Missing));
    }
    let limit = if neg { 1u64 << 31 } else { (1u64 << 31) - 1 };
    let d = scan_digits(digits, limit);
    if d.len == 0 {
        return Err(ParseError::field(field, Reason::NotANumber));
    }
    if d.len != digits.len() {
        return Err(ParseError::field(field, Reason::TrailingJunk));
    }
    if d.overflow {
        return Err(ParseError::field(field, Reason::Overflow));
    }
    let v = d.value as i64;
    Ok(if neg { -v } else { v } as i32)
}

/// Splits at the first `,`: the field before it and, if there was a comma, the rest.
fn split_field(s: &[u8]) -> (&[u8], Option<&[u8]>) {
    match s.iter().position(|&b| b == b',') {
        Some(i) => (&s[..i], Some(&s[i + 1..])),
        None => (s, None),
    }
}

/// Takes the next comma-separated field; a missing field is an error naming `field`.
fn next_field<'a>(rest: &mut Option<&'a [u8]>, field: Field) -> Result<&'a [u8], ParseError> {
    match rest.take() {
        Some(s) => {
            let (f, r) = split_field(s);
            *rest = r;
            Ok(f)
        }
        None => Err(ParseError::field(field, Reason::Missing)),
    }
}

/// A 12-bit ADC field.
fn parse_adc(s: &[u8], field: Field) -> Result<u16, ParseError> {
    let v = parse_unsigned(s, u64::from(u16::MAX), field)?;
    if v > u64::from(ADC_MAX) {
        return Err(ParseError::field(field, Reason::OutOfRange));
    }
    Ok(v as u16)
}

/// The body of a line: after `$`, before the terminator.
fn body(line: &[u8]) -> Result<&[u8], ParseError> {
    match strip_terminator(line) {
        [b'$'] => Err(ParseError::Empty),
        [b'$', rest @ ..] => Ok(rest),
        _ => Err(ParseError::NoStart),
    }
}

fn parse_stream(body: &[u8]) -> Result<BoardLine, ParseError> {
    let mut rest = Some(body);
    let t = parse_unsigned(
        next_field(&mut rest, Field::Time)?,
        u64::from(u32::MAX),
        Field::Time,
    )?;
    let theta = parse_adc(next_field(&mut rest, Field::Theta)?, Field::Theta)?;
    let phi = parse_i32(next_field(&mut rest, Field::Phi)?, Field::Phi)?;
    let tau = parse_adc(next_field(&mut rest, Field::Tau)?, Field::Tau)?;
    if rest.is_some() {
        return Err(ParseError::field(Field::Tau, Reason::TrailingJunk));
    }
    Ok(BoardLine::Stream {
        t_ms: t as u32,
        theta_raw: theta,
        phi_raw: phi,
        tau_raw: tau,
    })
}

/// A 0/1 flag value.
fn parse_flag(s: &[u8]) -> Result<bool, ParseError> {
    match parse_unsigned(s, u64::from(u32::MAX), Field::Value)? {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(ParseError::field(Field::Value, Reason::OutOfRange)),
    }
}

/// Parses a command body (after `$`, before the terminator).
fn parse_command_body(body: &[u8]) -> Result<Command, ParseError> {
    let Some((&letter, after)) = body.split_first() else {
        return Err(ParseError::Empty);
    };
    let no_value = |cmd: Command| {
        if after.is_empty() {
            Ok(cmd)
        } else {
            Err(ParseError::field(Field::Command, Reason::TrailingJunk))
        }
    };
    let value = || match after {
        [] => Err(ParseError::field(Field::Value, Reason::Missing)),
        [b',', v @ ..] => Ok(v),
        _ => Err(ParseError::field(Field::Command, Reason::TrailingJunk)),
    };
    match letter {
        b'A' => no_value(Command::LinkTest),
        b'X' => no_value(Command::Stop),
        b'B' => Ok(Command::Stream(parse_flag(value()?)?)),
        b'I' => Ok(Command::Direction(parse_flag(value()?)?)),
        b'F' => {
            let v = parse_unsigned(value()?, u64::from(u32::MAX), Field::Value)?;
            if v > u64::from(DUTY_MAX) {
                return Err(ParseError::field(Field::Value, Reason::OutOfRange));
            }
            Ok(Command::Duty(v as u8))
        }
        other => Err(ParseError::UnknownCommand(other)),
    }
}

/// Parses a PC → board command line (`$F,37\r\n`; the terminator is optional).
///
/// Unknown letters, a missing or out-of-range value and trailing junk are errors.
pub fn parse_command(line: &[u8]) -> Result<Command, ParseError> {
    parse_command_body(body(line)?)
}

/// Parses a board → PC line (the terminator is optional).
///
/// `$` then a digit is a stream frame; `$A,Feedback Control Of Robotic Gymnast` is the
/// identify answer; `$` then a letter is the echo of a command.
pub fn parse_line(line: &[u8]) -> Result<BoardLine, ParseError> {
    let body = body(line)?;
    match body {
        [d, ..] if d.is_ascii_digit() => parse_stream(body),
        [b'A', b',', text @ ..] => {
            if text == IDENTIFY_TEXT {
                Ok(BoardLine::Identify)
            } else {
                Err(ParseError::field(Field::Text, Reason::Mismatch))
            }
        }
        _ => parse_command_body(body).map(BoardLine::Echo),
    }
}

// ---------------------------------------------------------------------------------------------
// Formatting
// ---------------------------------------------------------------------------------------------

/// A bounded writer into a caller buffer; remembers overflow instead of panicking.
struct Writer<'a> {
    out: &'a mut [u8],
    pos: usize,
    overflow: bool,
}

impl<'a> Writer<'a> {
    fn new(out: &'a mut [u8]) -> Self {
        Self {
            out,
            pos: 0,
            overflow: false,
        }
    }

    fn byte(&mut self, b: u8) {
        match self.out.get_mut(self.pos) {
            Some(slot) => {
                *slot = b;
                self.pos += 1;
            }
            None => self.overflow = true,
        }
    }

    fn u32(&mut self, mut v: u32) {
        let mut digits = [0u8; 10];
        let mut n = 0;
        loop {
            digits[n] = b'0' + (v % 10) as u8;
            n += 1;
            v /= 10;
            if v == 0 {
                break;
            }
        }
        while n > 0 {
            n -= 1;
            self.byte(digits[n]);
        }
    }

    fn i32(&mut self, v: i32) {
        if v < 0 {
            self.byte(b'-');
        }
        self.u32(v.unsigned_abs());
    }

    /// Bytes written, or 0 on overflow.
    fn finish(self) -> usize {
        if self.overflow {
            0
        } else {
            self.pos
        }
    }
}

/// Writes a stream line `$<t>,<theta>,<phi>,<tau>\r\n` into `out` and returns its length, or 0
/// when `out` is too short ([`STREAM_LINE_MAX_LEN`] bytes always suffice). `theta_raw` and
/// `tau_raw` saturate at [`ADC_MAX`], as a 12-bit ADC would.
pub fn format_stream_line(
    out: &mut [u8],
    t_ms: u32,
    theta_raw: u16,
    phi_raw: i32,
    tau_raw: u16,
) -> usize {
    let mut w = Writer::new(out);
    w.byte(b'$');
    w.u32(t_ms);
    w.byte(b',');
    w.u32(u32::from(theta_raw.min(ADC_MAX)));
    w.byte(b',');
    w.i32(phi_raw);
    w.byte(b',');
    w.u32(u32::from(tau_raw.min(ADC_MAX)));
    w.byte(b'\r');
    w.byte(b'\n');
    w.finish()
}

// ---------------------------------------------------------------------------------------------
// Frame tracking
// ---------------------------------------------------------------------------------------------

/// The step from one stream frame to the next, in board time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameStep {
    /// Board milliseconds since the previous frame (wrap-safe).
    pub dt_ms: u32,
    /// The same in seconds.
    pub dt_s: f64,
    /// Frames missing between the previous one and this one (0 when on time).
    pub missing: u32,
}

/// Follows the board time of successive stream frames.
///
/// Board time is a wrapping u32 of milliseconds; differences are taken modulo 2^32, so a wrap
/// at `u32::MAX` is an ordinary step. A step of half the range or more is taken as the board
/// time going backwards (a power-cycle): the tracker re-baselines and counts a reset.
#[derive(Debug, Clone)]
pub struct FrameTracker {
    period_ms: u32,
    last_t: Option<u32>,
    frames: u64,
    missing: u64,
    duplicates: u64,
    early: u64,
    resets: u64,
}

impl FrameTracker {
    /// A tracker for a stream with the given nominal period (0 is taken as 1 ms).
    pub fn new(period_ms: u32) -> Self {
        Self {
            period_ms: period_ms.max(1),
            last_t: None,
            frames: 0,
            missing: 0,
            duplicates: 0,
            early: 0,
            resets: 0,
        }
    }

    /// The nominal period in ms.
    pub fn period_ms(&self) -> u32 {
        self.period_ms
    }

    /// Takes the next frame's board time. Returns the step from the previous frame, or `None`
    /// for the first frame, a repeated time (dt = 0) or a backwards jump (re-baselined).
    pub fn on_frame(&mut self, t_ms: u32) -> Option<FrameStep> {
        self.frames += 1;
        let Some(last) = self.last_t else {
            self.last_t = Some(t_ms);
            return None;
        };
        let dt = t_ms.wrapping_sub(last);
        if dt == 0 {
            self.duplicates += 1;
            return None;
        }
        self.last_t = Some(t_ms);
        if dt >= 1 << 31 {
            self.resets += 1;
            return None;
        }
        // Periods elapsed, rounded to nearest; a frame less than half a period after the
        // previous one is early but still a frame.
        let periods = (u64::from(dt) + u64::from(self.period_ms / 2)) / u64::from(self.period_ms);
        let missing = if periods == 0 {
            self.early += 1;
            0
        } else {
            (periods - 1).min(u64::from(u32::MAX)) as u32
        };
        self.missing += u64::from(missing);
        Some(FrameStep {
            dt_ms: dt,
            dt_s: f64::from(dt) * 1e-3,
            missing,
        })
    }

    /// Forgets the last frame (the next one is a first frame again); counters are kept.
    pub fn reset(&mut self) {
        self.last_t = None;
    }

    /// Frames seen.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Frames missing in total (gaps).
    pub fn missing(&self) -> u64 {
        self.missing
    }

    /// Frames whose time repeated the previous one.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }

    /// Frames less than half a period after the previous one.
    pub fn early(&self) -> u64 {
        self.early
    }

    /// Backwards jumps of board time (power-cycles).
    pub fn resets(&self) -> u64 {
        self.resets
    }
}

// ---------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    fn lines_of(framer: &mut LineFramer, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        framer.push(bytes, |l| out.push(l.to_vec()));
        out
    }

    // --- framer ---

    #[test]
    fn framer_yields_crlf_and_bare_lf_lines() {
        let mut f = LineFramer::new();
        let lines = lines_of(&mut f, b"$1,2,3,4\r\n$B,1\n");
        assert_eq!(lines, vec![b"$1,2,3,4\r\n".to_vec(), b"$B,1\n".to_vec()]);
        assert_eq!(f.counters().lines, 2);
        assert_eq!(f.counters().garbage_bytes, 0);
    }

    #[test]
    fn framer_across_chunks() {
        let mut f = LineFramer::new();
        let mut out = Vec::new();
        for chunk in [&b"$12"[..], b"3,4", b"0,-5,6\r", b"\n$X", b"\r\n"] {
            f.push(chunk, |l| out.push(l.to_vec()));
        }
        assert_eq!(out, vec![b"$123,40,-5,6\r\n".to_vec(), b"$X\r\n".to_vec()]);
    }

    #[test]
    fn framer_counts_garbage_between_lines() {
        let mut f = LineFramer::new();
        let lines = lines_of(&mut f, b"noise\r\n$X\r\nxy$A\r\n");
        assert_eq!(lines.len(), 2);
        assert_eq!(f.counters().garbage_bytes, 7 + 2);
    }

    #[test]
    fn framer_resyncs_on_dollar_inside_line() {
        let mut f = LineFramer::new();
        let lines = lines_of(&mut f, b"$12,3$B,1\r\n");
        assert_eq!(lines, vec![b"$B,1\r\n".to_vec()]);
        assert_eq!(f.counters().malformed, 1);
        assert_eq!(f.counters().resyncs, 1);
        // `$` right after `\r` also resyncs.
        let lines = lines_of(&mut f, b"$F,1\r$F,2\r\n");
        assert_eq!(lines, vec![b"$F,2\r\n".to_vec()]);
        assert_eq!(f.counters().resyncs, 2);
    }

    #[test]
    fn framer_cr_without_lf_is_malformed() {
        let mut f = LineFramer::new();
        let lines = lines_of(&mut f, b"$F,1\rzz\n$F,2\r\n");
        assert_eq!(lines, vec![b"$F,2\r\n".to_vec()]);
        assert_eq!(f.counters().malformed, 1);
        assert_eq!(f.counters().garbage_bytes, 0);
    }

    #[test]
    fn framer_skips_overlong_line() {
        let mut f = LineFramer::new();
        let mut input = vec![b'$'];
        input.extend(std::iter::repeat_n(b'7', 100));
        input.extend_from_slice(b"\r\n$X\r\n");
        let lines = lines_of(&mut f, &input);
        assert_eq!(lines, vec![b"$X\r\n".to_vec()]);
        assert_eq!(f.counters().overlong, 1);
        assert_eq!(f.counters().garbage_bytes, 0);
    }

    #[test]
    fn framer_exactly_max_line_fits_and_one_more_does_not() {
        let mut f = LineFramer::new();
        let mut line = vec![b'$'];
        line.extend(std::iter::repeat_n(b'a', MAX_LINE - 3));
        line.extend_from_slice(b"\r\n");
        assert_eq!(line.len(), MAX_LINE);
        assert_eq!(lines_of(&mut f, &line), vec![line.clone()]);
        let mut long = vec![b'$'];
        long.extend(std::iter::repeat_n(b'a', MAX_LINE - 2));
        long.extend_from_slice(b"\r\n");
        assert!(lines_of(&mut f, &long).is_empty());
        assert_eq!(f.counters().overlong, 1);
        // The overlong line's `\r` overflowed; its `\n` ends it: nothing left over.
        assert_eq!(lines_of(&mut f, b"$X\r\n").len(), 1);
        assert_eq!(f.counters().garbage_bytes, 0);
    }

    #[test]
    fn framer_overlong_then_dollar_resyncs() {
        let mut f = LineFramer::new();
        let mut input = vec![b'$'];
        input.extend(std::iter::repeat_n(b'1', 80));
        input.extend_from_slice(b"$B,0\r\n");
        assert_eq!(lines_of(&mut f, &input), vec![b"$B,0\r\n".to_vec()]);
        assert_eq!(f.counters().overlong, 1);
    }

    #[test]
    fn framer_push_byte_returns_line_once() {
        let mut f = LineFramer::new();
        let mut got = 0;
        for &b in b"$X\r\n" {
            if let Some(l) = f.push_byte(b) {
                assert_eq!(l, b"$X\r\n");
                got += 1;
            }
        }
        assert_eq!(got, 1);
        assert!(!f.in_line());
        assert!(f.push_byte(b'q').is_none());
        assert_eq!(f.counters().garbage_bytes, 1);
    }

    // --- stream lines ---

    #[test]
    fn parses_stream_line() {
        assert_eq!(
            parse_line(b"$1234,2048,-896,17\r\n"),
            Ok(BoardLine::Stream {
                t_ms: 1234,
                theta_raw: 2048,
                phi_raw: -896,
                tau_raw: 17
            })
        );
        assert_eq!(
            parse_line(b"$4294967295,4095,-2147483648,0"),
            Ok(BoardLine::Stream {
                t_ms: u32::MAX,
                theta_raw: 4095,
                phi_raw: i32::MIN,
                tau_raw: 0
            })
        );
        assert_eq!(
            parse_line(b"$0,0,2147483647,4095\n"),
            Ok(BoardLine::Stream {
                t_ms: 0,
                theta_raw: 0,
                phi_raw: i32::MAX,
                tau_raw: 4095
            })
        );
    }

    fn ferr(field: Field, reason: Reason) -> ParseError {
        ParseError::Field { field, reason }
    }

    #[test]
    fn stream_line_errors_name_field_and_reason() {
        use Field::*;
        use Reason::*;
        let cases: &[(&[u8], ParseError)] = &[
            (b"$4294967296,1,1,1", ferr(Time, Overflow)),
            (b"$1x,1,1,1", ferr(Time, TrailingJunk)),
            (b"$1,4096,1,1", ferr(Theta, OutOfRange)),
            (b"$1,99999,1,1", ferr(Theta, Overflow)),
            (b"$1,,1,1", ferr(Theta, Missing)),
            (b"$1,-1,1,1", ferr(Theta, NotANumber)),
            (b"$1,1,2147483648,1", ferr(Phi, Overflow)),
            (b"$1,1,-2147483649,1", ferr(Phi, Overflow)),
            (b"$1,1,-,1", ferr(Phi, NotANumber)),
            (b"$1,1,--1,1", ferr(Phi, NotANumber)),
            (b"$1,1,+1,1", ferr(Phi, NotANumber)),
            (b"$1,1,1,4096", ferr(Tau, OutOfRange)),
            (b"$1,1,1,1,", ferr(Tau, TrailingJunk)),
            (b"$1,1,1,1 ", ferr(Tau, TrailingJunk)),
            (b"$1,1,1", ferr(Tau, Missing)),
            (b"$1,1", ferr(Phi, Missing)),
            (b"$1", ferr(Theta, Missing)),
            (b"$1,1,1,1\r\r\n", ferr(Tau, TrailingJunk)),
        ];
        for (line, want) in cases {
            assert_eq!(
                parse_line(line),
                Err(*want),
                "{:?}",
                String::from_utf8_lossy(line)
            );
        }
        assert_eq!(parse_line(b""), Err(ParseError::NoStart));
        assert_eq!(parse_line(b"X"), Err(ParseError::NoStart));
        assert_eq!(parse_line(b"$\r\n"), Err(ParseError::Empty));
    }

    #[test]
    fn parses_echoes_and_identify() {
        assert_eq!(parse_line(IDENTIFY_LINE), Ok(BoardLine::Identify));
        assert_eq!(
            parse_line(b"$A,Feedback Control Of Robotic Gymnasts\r\n"),
            Err(ferr(Field::Text, Reason::Mismatch))
        );
        assert_eq!(parse_line(b"$X\r\n"), Ok(BoardLine::Echo(Command::Stop)));
        assert_eq!(
            parse_line(b"$F,37\r\n"),
            Ok(BoardLine::Echo(Command::Duty(37)))
        );
        assert_eq!(
            parse_line(b"$B,1\r\n"),
            Ok(BoardLine::Echo(Command::Stream(true)))
        );
        assert_eq!(
            parse_line(b"$I,0\r\n"),
            Ok(BoardLine::Echo(Command::Direction(false)))
        );
        assert_eq!(
            parse_line(b"$A\r\n"),
            Ok(BoardLine::Echo(Command::LinkTest))
        );
        assert_eq!(parse_line(b"$Q,1"), Err(ParseError::UnknownCommand(b'Q')));
    }

    // --- commands ---

    #[test]
    fn parses_every_command() {
        let cases: &[(&[u8], Command)] = &[
            (b"$A\r\n", Command::LinkTest),
            (b"$B,0\r\n", Command::Stream(false)),
            (b"$B,1\r\n", Command::Stream(true)),
            (b"$F,0\r\n", Command::Duty(0)),
            (b"$F,37\r\n", Command::Duty(37)),
            (b"$F,100\r\n", Command::Duty(100)),
            (b"$F,007\r\n", Command::Duty(7)),
            (b"$I,0\n", Command::Direction(false)),
            (b"$I,1", Command::Direction(true)),
            (b"$X\r\n", Command::Stop),
        ];
        for (line, want) in cases {
            assert_eq!(parse_command(line), Ok(*want));
        }
    }

    #[test]
    fn rejects_bad_commands() {
        use Field::*;
        use Reason::*;
        let cases: &[(&[u8], ParseError)] = &[
            (b"$F,101\r\n", ferr(Value, OutOfRange)),
            (b"$F,255\r\n", ferr(Value, OutOfRange)),
            (b"$F,99999999999\r\n", ferr(Value, Overflow)),
            (b"$B,2\r\n", ferr(Value, OutOfRange)),
            (b"$I,3\r\n", ferr(Value, OutOfRange)),
            (b"$F\r\n", ferr(Value, Missing)),
            (b"$F,\r\n", ferr(Value, Missing)),
            (b"$F,-1\r\n", ferr(Value, NotANumber)),
            (b"$F,3x\r\n", ferr(Value, TrailingJunk)),
            (b"$F,3,4\r\n", ferr(Value, TrailingJunk)),
            (b"$F37\r\n", ferr(Command, TrailingJunk)),
            (b"$B 1\r\n", ferr(Command, TrailingJunk)),
            (b"$XX\r\n", ferr(Command, TrailingJunk)),
            (b"$A,\r\n", ferr(Command, TrailingJunk)),
            (b"$X,1\r\n", ferr(Command, TrailingJunk)),
            (b"$Z\r\n", ParseError::UnknownCommand(b'Z')),
            (b"$f,1\r\n", ParseError::UnknownCommand(b'f')),
            (b"$1,2,3,4\r\n", ParseError::UnknownCommand(b'1')),
            (b"$\r\n", ParseError::Empty),
            (b"F,1\r\n", ParseError::NoStart),
        ];
        for (line, want) in cases {
            assert_eq!(
                parse_command(line),
                Err(*want),
                "{:?}",
                String::from_utf8_lossy(line)
            );
        }
    }

    #[test]
    fn encodes_commands() {
        let cases: &[(Command, &[u8])] = &[
            (Command::LinkTest, b"$A\r\n"),
            (Command::Stream(true), b"$B,1\r\n"),
            (Command::Stream(false), b"$B,0\r\n"),
            (Command::Duty(0), b"$F,0\r\n"),
            (Command::Duty(37), b"$F,37\r\n"),
            (Command::Duty(100), b"$F,100\r\n"),
            (Command::Direction(true), b"$I,1\r\n"),
            (Command::Direction(false), b"$I,0\r\n"),
            (Command::Stop, b"$X\r\n"),
        ];
        for (cmd, want) in cases {
            let mut buf = [0u8; COMMAND_MAX_LEN];
            let n = cmd.encode(&mut buf);
            assert_eq!(&buf[..n], *want);
            assert_eq!(cmd.encoded().as_bytes(), *want);
            assert_eq!(parse_command(&buf[..n]), Ok(*cmd));
        }
        // Too short a buffer: nothing, no panic.
        let mut small = [0u8; 4];
        assert_eq!(Command::Duty(100).encode(&mut small), 0);
        assert_eq!(Command::Stop.encode(&mut small), 4);
        assert_eq!(Command::duty(101), None);
        assert_eq!(Command::duty(100), Some(Command::Duty(100)));
    }

    #[test]
    fn every_duty_round_trips() {
        for d in 0..=255u8 {
            let e = Command::Duty(d).encoded();
            let r = parse_command(e.as_bytes());
            if d <= DUTY_MAX {
                assert_eq!(r, Ok(Command::Duty(d)));
            } else {
                assert_eq!(r, Err(ferr(Field::Value, Reason::OutOfRange)));
            }
        }
    }

    #[test]
    fn formats_stream_lines() {
        let mut buf = [0u8; STREAM_LINE_MAX_LEN];
        let n = format_stream_line(&mut buf, u32::MAX, 4095, i32::MIN, 4095);
        assert_eq!(&buf[..n], b"$4294967295,4095,-2147483648,4095\r\n");
        assert_eq!(n, STREAM_LINE_MAX_LEN);
        let n = format_stream_line(&mut buf, 0, 0, 0, 0);
        assert_eq!(&buf[..n], b"$0,0,0,0\r\n");
        let n = format_stream_line(&mut buf, 8, 9000, -5, 5000);
        assert_eq!(&buf[..n], b"$8,4095,-5,4095\r\n", "ADC fields saturate");
        let mut small = [0u8; 9];
        assert_eq!(format_stream_line(&mut small, 0, 0, 0, 0), 0);
    }

    #[test]
    fn count_error_classifies() {
        let mut c = LinkCounters::default();
        c.count_error(&ParseError::UnknownCommand(b'Q'));
        c.count_error(&ferr(Field::Value, Reason::OutOfRange));
        c.count_error(&ferr(Field::Phi, Reason::NotANumber));
        c.count_error(&ParseError::Empty);
        assert_eq!((c.unknown, c.out_of_range, c.malformed), (1, 1, 2));
        assert_eq!(c.rejected(), 4);
    }

    // --- frame tracker ---

    #[test]
    fn frame_tracker_regular_and_gaps() {
        let mut t = FrameTracker::new(4);
        assert_eq!(t.on_frame(100), None);
        let s = t.on_frame(104).unwrap();
        assert_eq!((s.dt_ms, s.missing), (4, 0));
        assert!((s.dt_s - 0.004).abs() < 1e-12);
        let s = t.on_frame(116).unwrap();
        assert_eq!((s.dt_ms, s.missing), (12, 2));
        // Jitter of a millisecond is not a gap.
        let s = t.on_frame(121).unwrap();
        assert_eq!((s.dt_ms, s.missing), (5, 0));
        let s = t.on_frame(124).unwrap();
        assert_eq!((s.dt_ms, s.missing), (3, 0));
        assert_eq!(t.missing(), 2);
        assert_eq!(t.frames(), 5);
    }

    #[test]
    fn frame_tracker_wraps_at_u32_max() {
        let mut t = FrameTracker::new(4);
        t.on_frame(u32::MAX - 1);
        let s = t.on_frame(2).unwrap();
        assert_eq!((s.dt_ms, s.missing), (4, 0));
        let mut t = FrameTracker::new(4);
        t.on_frame(u32::MAX - 3);
        let s = t.on_frame(8).unwrap();
        assert_eq!((s.dt_ms, s.missing), (12, 2));
        let mut t = FrameTracker::new(4);
        t.on_frame(u32::MAX);
        let s = t.on_frame(3).unwrap();
        assert_eq!(s.dt_ms, 4);
        assert_eq!(t.resets(), 0);
    }

    #[test]
    fn frame_tracker_duplicates_early_and_resets() {
        let mut t = FrameTracker::new(4);
        t.on_frame(1000);
        assert_eq!(t.on_frame(1000), None);
        assert_eq!(t.duplicates(), 1);
        let s = t.on_frame(1001).unwrap();
        assert_eq!((s.dt_ms, s.missing), (1, 0));
        assert_eq!(t.early(), 1);
        // Board power-cycled: time went back.
        assert_eq!(t.on_frame(4), None);
        assert_eq!(t.resets(), 1);
        assert_eq!(t.on_frame(8).unwrap().dt_ms, 4);
        // A zero period is taken as 1 ms, no division by zero.
        let mut z = FrameTracker::new(0);
        z.on_frame(0);
        assert_eq!(z.on_frame(3).unwrap().missing, 2);
    }

    // --- fuzzing ---

    /// A small deterministic PRNG (xorshift64*), for the hand-rolled fuzz loop.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n.max(1)
        }
    }

    /// Checks what the framer hands out, and that both parsers accept any line without panic.
    fn check_lines(bytes: &[u8], chunks: &[usize]) -> (Vec<Vec<u8>>, LinkCounters) {
        let mut f = LineFramer::new();
        let mut out = Vec::new();
        let mut rest = bytes;
        let mut i = 0;
        while !rest.is_empty() {
            let n = chunks
                .get(i)
                .copied()
                .unwrap_or(rest.len())
                .clamp(1, rest.len());
            i += 1;
            let (chunk, tail) = rest.split_at(n);
            rest = tail;
            f.push(chunk, |line| {
                assert!(line.len() <= MAX_LINE);
                assert_eq!(line[0], b'$');
                assert_eq!(*line.last().unwrap(), b'\n');
                assert!(!line[1..].contains(&b'$'));
                let _ = parse_line(line);
                let _ = parse_command(line);
                out.push(line.to_vec());
            });
        }
        (out, *f.counters())
    }

    /// Bytes biased towards the protocol's alphabet, so that lines actually form.
    fn random_bytes(rng: &mut Rng, len: usize) -> Vec<u8> {
        const ALPHABET: &[u8] = b"$$,,,\r\n0123456789-ABFIXaz \xff";
        (0..len)
            .map(|_| {
                if rng.below(4) == 0 {
                    rng.next() as u8
                } else {
                    ALPHABET[rng.below(ALPHABET.len() as u64) as usize]
                }
            })
            .collect()
    }

    #[test]
    fn fuzz_loop_100k_inputs_never_panics_and_is_chunking_invariant() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        for _ in 0..100_000 {
            let len = rng.below(160) as usize;
            let bytes = random_bytes(&mut rng, len);
            let chunks: Vec<usize> = (0..8).map(|_| 1 + rng.below(24) as usize).collect();
            let (a, ca) = check_lines(&bytes, &chunks);
            let (b, cb) = check_lines(&bytes, &[usize::MAX]);
            assert_eq!(a, b);
            assert_eq!(ca, cb);
        }
    }

    #[test]
    fn parsers_never_panic_on_short_random_lines() {
        let mut rng = Rng(42);
        for _ in 0..100_000 {
            let len = rng.below(40) as usize;
            let mut line = random_bytes(&mut rng, len);
            if rng.below(2) == 0 {
                line.insert(0, b'$');
            }
            let _ = parse_line(&line);
            let _ = parse_command(&line);
        }
    }

    mod prop {
        use super::super::*;
        use super::check_lines;
        use proptest::prelude::*;

        fn garbage() -> impl Strategy<Value = Vec<u8>> {
            proptest::collection::vec(any::<u8>().prop_filter("no $", |b| *b != b'$'), 0..20)
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(2000))]

            #[test]
            fn arbitrary_bytes_and_chunkings_never_panic(
                bytes in proptest::collection::vec(any::<u8>(), 0..400),
                chunks in proptest::collection::vec(1usize..40, 0..30),
            ) {
                let (a, ca) = check_lines(&bytes, &chunks);
                let (b, cb) = check_lines(&bytes, &[]);
                prop_assert_eq!(a, b);
                prop_assert_eq!(ca, cb);
            }

            #[test]
            fn stream_lines_between_garbage_parse_back(
                frames in proptest::collection::vec(
                    (any::<u32>(), 0u16..=4095, any::<i32>(), 0u16..=4095, garbage(), any::<bool>()),
                    1..20,
                ),
                lead in garbage(),
                chunks in proptest::collection::vec(1usize..50, 0..40),
            ) {
                let mut bytes = lead.clone();
                let mut garbage_len = lead.len() as u64;
                for &(t, th, ph, ta, ref g, bare_lf) in &frames {
                    let mut buf = [0u8; STREAM_LINE_MAX_LEN];
                    let n = format_stream_line(&mut buf, t, th, ph, ta);
                    prop_assert!(n > 0);
                    let mut line = buf[..n].to_vec();
                    if bare_lf {
                        line.remove(n - 2);
                    }
                    bytes.extend_from_slice(&line);
                    bytes.extend_from_slice(g);
                    garbage_len += g.len() as u64;
                }
                let (lines, counters) = check_lines(&bytes, &chunks);
                prop_assert_eq!(lines.len(), frames.len());
                prop_assert_eq!(counters.garbage_bytes, garbage_len);
                prop_assert_eq!(counters.malformed + counters.overlong, 0);
                for (line, &(t, th, ph, ta, _, _)) in lines.iter().zip(&frames) {
                    prop_assert_eq!(
                        parse_line(line),
                        Ok(BoardLine::Stream { t_ms: t, theta_raw: th, phi_raw: ph, tau_raw: ta })
                    );
                }
            }

            #[test]
            fn commands_round_trip(
                cmd in prop_oneof![
                    Just(Command::LinkTest),
                    Just(Command::Stop),
                    any::<bool>().prop_map(Command::Stream),
                    any::<bool>().prop_map(Command::Direction),
                    (0u8..=100).prop_map(Command::Duty),
                ]
            ) {
                let e = cmd.encoded();
                prop_assert_eq!(parse_command(e.as_bytes()), Ok(cmd));
                prop_assert_eq!(parse_line(e.as_bytes()), Ok(BoardLine::Echo(cmd)));
            }
        }
    }
}
