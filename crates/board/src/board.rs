//! The gymnast board's firmware, emulated as a pure state machine (`docs/PROTOCOL.md`).
//!
//! [`Board`] takes PC → board bytes one at a time with their arrival time, carries out and
//! echoes the commands they form, and queues the bytes the board would send (echoes, the
//! identify answer, stream lines) in a fixed 4 KiB ring that the I/O layer drains at the wire's
//! pace. It does no I/O, knows no physics and allocates nothing after construction: the
//! simulator loop (`board_loop`) feeds it bytes, tells it when a stream period elapsed and with
//! which raw readings, and forwards its duty/direction changes to the physics.
//!
//! Framing and parsing are `rig_protocol`'s, the very code the PC side uses.

use rig_protocol::{
    format_stream_line, parse_command, Command, LineFramer, LinkCounters, IDENTIFY_LINE,
    STREAM_LINE_MAX_LEN,
};

/// Capacity of the board's outgoing queue.
pub const TX_CAPACITY: usize = 4096;

/// How many actuation changes [`Board::changes`] remembers.
pub const CHANGE_LOG_CAPACITY: usize = 64;

/// Raw readings for one stream line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamSample {
    /// Board milliseconds since power-up (wraps).
    pub t_ms: u32,
    /// Potentiometer, 0..=4095 (saturated when formatted).
    pub theta_raw: u16,
    /// Encoder edges since power-up.
    pub phi_raw: i32,
    /// Current sense, 0..=4095 (saturated when formatted).
    pub tau_raw: u16,
}

/// A change of what the motor driver is told, with the time it took effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActuationChange {
    /// When the command's last byte arrived (the caller's clock, ns).
    pub t_ns: u64,
    /// Duty cycle now in force, percent.
    pub duty: u8,
    /// Direction now in force (`true` = positive torque).
    pub direction: bool,
}

/// What happened to one complete incoming line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RxOutcome {
    /// The command was carried out and answered.
    Executed(Command),
    /// Malformed, unknown or out of range: ignored.
    Rejected,
    /// Well-formed, but the board is stopped (`X` latched): ignored.
    IgnoredStopped,
}

/// Counters kept by the board, beyond the framer's [`LinkCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BoardCounters {
    /// Commands carried out.
    pub executed: u64,
    /// Complete lines ignored because `X` had latched.
    pub ignored_stopped: u64,
    /// Stream lines queued.
    pub stream_lines: u64,
    /// Outgoing lines dropped because the queue was full.
    pub tx_dropped_lines: u64,
}

/// A fixed-capacity byte ring; lines go in whole or not at all.
#[derive(Debug, Clone)]
struct TxQueue {
    buf: Box<[u8; TX_CAPACITY]>,
    head: usize,
    len: usize,
}

impl TxQueue {
    fn new() -> Self {
        Self {
            buf: Box::new([0; TX_CAPACITY]),
            head: 0,
            len: 0,
        }
    }

    fn push_all(&mut self, bytes: &[u8]) -> bool {
        if bytes.len() > TX_CAPACITY - self.len {
            return false;
        }
        for &b in bytes {
            let i = (self.head + self.len) % TX_CAPACITY;
            self.buf[i] = b;
            self.len += 1;
        }
        true
    }

    fn front(&self) -> &[u8] {
        let end = (self.head + self.len).min(TX_CAPACITY);
        &self.buf[self.head..end]
    }

    fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.head = (self.head + n) % TX_CAPACITY;
        self.len -= n;
        if self.len == 0 {
            self.head = 0;
        }
    }

    fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }
}

/// The last few actuation changes, oldest first.
#[derive(Debug, Clone)]
struct ChangeLog {
    items: [ActuationChange; CHANGE_LOG_CAPACITY],
    next: usize,
    total: u64,
}

impl ChangeLog {
    fn new() -> Self {
        Self {
            items: [ActuationChange {
                t_ns: 0,
                duty: 0,
                direction: true,
            }; CHANGE_LOG_CAPACITY],
            next: 0,
            total: 0,
        }
    }

    fn push(&mut self, c: ActuationChange) {
        self.items[self.next] = c;
        self.next = (self.next + 1) % CHANGE_LOG_CAPACITY;
        self.total += 1;
    }

    fn iter(&self) -> impl Iterator<Item = ActuationChange> + '_ {
        let kept = self.total.min(CHANGE_LOG_CAPACITY as u64) as usize;
        let start = (self.next + CHANGE_LOG_CAPACITY - kept) % CHANGE_LOG_CAPACITY;
        (0..kept).map(move |i| self.items[(start + i) % CHANGE_LOG_CAPACITY])
    }
}

/// The emulated board.
#[derive(Debug, Clone)]
pub struct Board {
    framer: LineFramer,
    duty: u8,
    direction: bool,
    streaming: bool,
    stopped: bool,
    tx: TxQueue,
    changes: ChangeLog,
    counters: BoardCounters,
}

impl Default for Board {
    fn default() -> Self {
        Self::new()
    }
}

impl Board {
    /// A board just powered up: not streaming, duty 0, direction 1, nothing queued.
    pub fn new() -> Self {
        Self {
            framer: LineFramer::new(),
            duty: 0,
            direction: true,
            streaming: false,
            stopped: false,
            tx: TxQueue::new(),
            changes: ChangeLog::new(),
            counters: BoardCounters::default(),
        }
    }

    /// Power-cycles the board: back to the power-up state, the `X` latch released, the
    /// outgoing queue and any partial incoming line lost. Counters and the change log are
    /// kept (they belong to the test bench, not the board).
    pub fn power_cycle(&mut self) {
        self.framer.reset();
        self.duty = 0;
        self.direction = true;
        self.streaming = false;
        self.stopped = false;
        self.tx.clear();
    }

    /// Duty cycle in force, percent.
    pub fn duty(&self) -> u8 {
        self.duty
    }

    /// Direction in force (`true` = positive torque).
    pub fn direction(&self) -> bool {
        self.direction
    }

    /// Whether streaming is on.
    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// Whether `X` has latched.
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// The incoming link's counters (framing and parse verdicts).
    pub fn link_counters(&self) -> &LinkCounters {
        self.framer.counters()
    }

    /// The board's own counters.
    pub fn counters(&self) -> &BoardCounters {
        &self.counters
    }

    /// The last [`CHANGE_LOG_CAPACITY`] actuation changes, oldest first.
    pub fn changes(&self) -> impl Iterator<Item = ActuationChange> + '_ {
        self.changes.iter()
    }

    /// How many actuation changes happened in total.
    pub fn change_count(&self) -> u64 {
        self.changes.total
    }

    /// Takes one PC → board byte that arrived at `now_ns`. When it completes a line, returns
    /// what became of it; a carried-out command has already been applied and its answer queued.
    pub fn on_rx_byte(&mut self, byte: u8, now_ns: u64) -> Option<RxOutcome> {
        let line = self.framer.push_byte(byte)?;
        let cmd = match parse_command(line) {
            Ok(cmd) => cmd,
            Err(e) => {
                self.framer.counters_mut().count_error(&e);
                return Some(RxOutcome::Rejected);
            }
        };
        if self.stopped {
            self.counters.ignored_stopped += 1;
            return Some(RxOutcome::IgnoredStopped);
        }
        let before = (self.duty, self.direction);
        match cmd {
            Command::LinkTest => {}
            Command::Stream(on) => self.streaming = on,
            Command::Duty(d) => self.duty = d,
            Command::Direction(d) => self.direction = d,
            Command::Stop => {
                self.duty = 0;
                self.streaming = false;
                self.stopped = true;
            }
        }
        // Carried out; now answered. `line` is still the framer's buffer, untouched.
        let answer: &[u8] = match cmd {
            Command::LinkTest => IDENTIFY_LINE,
            _ => line,
        };
        if !self.tx.push_all(answer) {
            self.counters.tx_dropped_lines += 1;
        }
        self.counters.executed += 1;
        if (self.duty, self.direction) != before {
            self.changes.push(ActuationChange {
                t_ns: now_ns,
                duty: self.duty,
                direction: self.direction,
            });
        }
        Some(RxOutcome::Executed(cmd))
    }

    /// Takes several bytes that all arrived at `now_ns`; returns how many commands were carried
    /// out.
    pub fn on_rx_bytes(&mut self, bytes: &[u8], now_ns: u64) -> usize {
        bytes
            .iter()
            .filter(|&&b| matches!(self.on_rx_byte(b, now_ns), Some(RxOutcome::Executed(_))))
            .count()
    }

    /// A stream period elapsed: queues a stream line with these readings if streaming is on.
    /// Returns whether a line was queued (false when not streaming or the queue is full).
    pub fn on_stream_period(&mut self, s: &StreamSample) -> bool {
        if !self.streaming || self.stopped {
            return false;
        }
        let mut buf = [0u8; STREAM_LINE_MAX_LEN];
        let n = format_stream_line(&mut buf, s.t_ms, s.theta_raw, s.phi_raw, s.tau_raw);
        if self.tx.push_all(&buf[..n]) {
            self.counters.stream_lines += 1;
            true
        } else {
            self.counters.tx_dropped_lines += 1;
            false
        }
    }

    /// Bytes waiting to go out.
    pub fn tx_len(&self) -> usize {
        self.tx.len
    }

    /// The oldest waiting bytes, as one contiguous slice (possibly not all of them, when the
    /// ring wraps; call again after [`Board::tx_consume`]).
    pub fn tx_front(&self) -> &[u8] {
        self.tx.front()
    }

    /// Marks `n` bytes from the front as sent.
    pub fn tx_consume(&mut self, n: usize) {
        self.tx.consume(n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drain(b: &mut Board) -> Vec<u8> {
        let mut out = Vec::new();
        while b.tx_len() > 0 {
            let f = b.tx_front().to_vec();
            b.tx_consume(f.len());
            out.extend(f);
        }
        out
    }

    fn send(b: &mut Board, bytes: &[u8], t: u64) -> Vec<u8> {
        b.on_rx_bytes(bytes, t);
        drain(b)
    }

    const SAMPLE: StreamSample = StreamSample {
        t_ms: 4,
        theta_raw: 2048,
        phi_raw: -3,
        tau_raw: 100,
    };

    #[test]
    fn power_up_state() {
        let b = Board::new();
        assert_eq!(
            (b.duty(), b.direction(), b.streaming(), b.stopped()),
            (0, true, false, false)
        );
        assert_eq!(b.tx_len(), 0);
    }

    #[test]
    fn link_test_answers_identify() {
        let mut b = Board::new();
        assert_eq!(send(&mut b, b"$A\r\n", 0), IDENTIFY_LINE);
    }

    #[test]
    fn commands_are_applied_and_echoed_as_received() {
        let mut b = Board::new();
        assert_eq!(send(&mut b, b"$F,37\r\n", 10), b"$F,37\r\n");
        assert_eq!(b.duty(), 37);
        assert_eq!(send(&mut b, b"$F,007\n", 20), b"$F,007\n");
        assert_eq!(b.duty(), 7);
        assert_eq!(send(&mut b, b"$I,0\r\n", 30), b"$I,0\r\n");
        assert!(!b.direction());
        assert_eq!(send(&mut b, b"$B,1\r\n", 40), b"$B,1\r\n");
        assert!(b.streaming());
        assert_eq!(send(&mut b, b"$B,0\r\n", 50), b"$B,0\r\n");
        assert!(!b.streaming());
        let changes: Vec<_> = b.changes().collect();
        assert_eq!(
            changes,
            vec![
                ActuationChange {
                    t_ns: 10,
                    duty: 37,
                    direction: true
                },
                ActuationChange {
                    t_ns: 20,
                    duty: 7,
                    direction: true
                },
                ActuationChange {
                    t_ns: 30,
                    duty: 7,
                    direction: false
                },
            ]
        );
    }

    #[test]
    fn echo_waits_for_the_last_byte() {
        let mut b = Board::new();
        for (i, &byte) in b"$F,50\r".iter().enumerate() {
            assert_eq!(b.on_rx_byte(byte, i as u64), None);
        }
        assert_eq!(b.duty(), 0);
        assert_eq!(b.tx_len(), 0);
        assert_eq!(
            b.on_rx_byte(b'\n', 99),
            Some(RxOutcome::Executed(Command::Duty(50)))
        );
        assert_eq!(b.duty(), 50);
        assert_eq!(b.changes().last().unwrap().t_ns, 99);
    }

    #[test]
    fn bad_lines_are_ignored_without_echo() {
        let mut b = Board::new();
        b.on_rx_bytes(b"$F,20\r\n", 0);
        drain(&mut b);
        for &bad in rig_testkit::serial::BAD_COMMANDS {
            assert!(send(&mut b, bad, 1).is_empty(), "{bad:?}");
        }
        assert_eq!((b.duty(), b.direction(), b.streaming()), (20, true, false));
        let c = b.link_counters();
        assert_eq!(c.out_of_range, 3);
        // `$Q`, and `$garbage` (the `$` left open by `$F,1$` swallowed it).
        assert_eq!(c.unknown, 2);
        // `$F`, `$F,5x`, `$X,1`, the `$F,1` cut by a `$`, and `$`.
        assert_eq!(c.malformed, 5);
        assert_eq!(c.resyncs, 1);
        // Bytes outside any line are garbage; a whole line afterwards works.
        assert_eq!(send(&mut b, b"F,9\r\n", 2), b"");
        assert_eq!(send(&mut b, b"$F,9\r\n", 2), b"$F,9\r\n");
    }

    #[test]
    fn nothing_streams_until_b1() {
        let mut b = Board::new();
        assert!(!b.on_stream_period(&SAMPLE));
        assert_eq!(b.tx_len(), 0);
        b.on_rx_bytes(b"$B,1\r\n", 0);
        drain(&mut b);
        assert!(b.on_stream_period(&SAMPLE));
        assert_eq!(drain(&mut b), b"$4,2048,-3,100\r\n");
        assert_eq!(b.counters().stream_lines, 1);
    }

    #[test]
    fn stop_latches_until_power_cycle() {
        let mut b = Board::new();
        send(&mut b, b"$B,1\r\n$F,60\r\n", 0);
        assert_eq!(send(&mut b, b"$X\r\n", 5), b"$X\r\n");
        assert!(b.stopped());
        assert_eq!((b.duty(), b.streaming()), (0, false));
        assert_eq!(
            b.changes().last().unwrap(),
            ActuationChange {
                t_ns: 5,
                duty: 0,
                direction: true
            }
        );
        for later in [
            &b"$A\r\n"[..],
            b"$B,1\r\n",
            b"$F,10\r\n",
            b"$I,0\r\n",
            b"$X\r\n",
        ] {
            assert!(send(&mut b, later, 6).is_empty());
        }
        assert_eq!(b.counters().ignored_stopped, 5);
        assert_eq!((b.duty(), b.direction(), b.streaming()), (0, true, false));
        assert!(!b.on_stream_period(&SAMPLE));
        b.power_cycle();
        assert!(!b.stopped());
        assert_eq!(send(&mut b, b"$F,10\r\n", 7), b"$F,10\r\n");
    }

    #[test]
    fn power_cycle_drops_queue_and_partial_line() {
        let mut b = Board::new();
        b.on_rx_bytes(b"$B,1\r\n$F,30\r\n$I,0\r\n$F,4", 0);
        b.power_cycle();
        assert_eq!(b.tx_len(), 0);
        assert_eq!((b.duty(), b.direction(), b.streaming()), (0, true, false));
        // The partial `$F,4` was forgotten: `0\r\n` alone is garbage.
        assert!(send(&mut b, b"0\r\n", 1).is_empty());
        assert_eq!(b.duty(), 0);
    }

    #[test]
    fn full_queue_drops_whole_lines() {
        let mut b = Board::new();
        b.on_rx_bytes(b"$B,1\r\n", 0);
        let line_len = drain(&mut b).len();
        assert_eq!(line_len, 6);
        let mut queued = 0;
        while b.on_stream_period(&SAMPLE) {
            queued += 1;
        }
        let n = b"$4,2048,-3,100\r\n".len();
        assert_eq!(queued, TX_CAPACITY / n);
        assert_eq!(b.counters().tx_dropped_lines, 1);
        // Draining across the ring's wrap gives whole lines back.
        b.tx_consume(n * 3);
        assert!(b.on_stream_period(&SAMPLE));
        let out = drain(&mut b);
        assert_eq!(out.len(), (queued - 3 + 1) * n);
        assert!(out.chunks(n).all(|c| c == b"$4,2048,-3,100\r\n"));
    }

    #[test]
    fn change_log_keeps_the_last_entries() {
        let mut b = Board::new();
        for i in 0..100u64 {
            let d = (i % 100) as u8 + 1;
            let mut buf = [0u8; 8];
            let n = Command::Duty(d).encode(&mut buf);
            b.on_rx_bytes(&buf[..n], i);
        }
        let log: Vec<_> = b.changes().collect();
        assert_eq!(log.len(), CHANGE_LOG_CAPACITY);
        assert_eq!(log.first().unwrap().t_ns, 100 - CHANGE_LOG_CAPACITY as u64);
        assert_eq!(log.last().unwrap().t_ns, 99);
        assert_eq!(b.change_count(), 100);
    }
}
