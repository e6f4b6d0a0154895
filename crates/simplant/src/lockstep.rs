//! Lock-step mode: the simulated board on its pty, with simulated time driven by the PC's
//! answers instead of the wall clock, so that a run is bit-identical whatever the machine's load.
//!
//! The protocol on the wire is the real-time loop's, byte for byte (the same [`Board`]); only
//! *when* things happen differs:
//!
//! * Simulated time is a virtual nanosecond clock. Frame *k* is taken at `k · period` exactly.
//! * After frame *k* has been queued, simulated time stands still until the PC's answer to it
//!   is complete — an executed `$F` (or `$X`, or `$B,0`) line — or until a wall-clock time-out
//!   (`simulation.lock_step_timeout_ms`; time-outs are counted, and a run with time-outs is no
//!   longer guaranteed to repeat). Then frame *k + 1* is taken at once.
//! * A command of the answer takes effect at a *virtual* time fixed by the bytes alone, never by
//!   when they physically arrived. By default that is when its last byte would have arrived on a
//!   real link with a PC that answers `pc_latency` after receiving the frame:
//!
//!   `t = t_frame + wire(stream line) + pc_latency + wire(answer bytes so far)`
//!
//!   (default `pc_latency` 0.5 ms; at 115200 baud a 20-byte line and `$F,37\r\n` put the new
//!   duty about 2.8 ms after the frame). [`LockStepConfig::answer_delay_ns`] replaces this with a
//!   fixed delay after the frame for every command of the answer. Either way the time is capped
//!   at the next frame's time (the command then applies just before that frame is sampled).
//! * While the board is not streaming (before `$B,1`, after `$B,0` or `$X`) simulated time is
//!   frozen; commands then take effect at the frozen time. Streaming restarts on the next period
//!   boundary.
//! * Optional arming gate ([`LockStepConfig::gate_ns`]): no frame after that simulated time is
//!   taken until [`LockStepLoop::open_gate`]. A scripted run (`rig scenario`) arms the stack
//!   while time stands at the gate, so the stack is armed at the same frame in every run, however
//!   long the operator's request took on the wall clock.
//! * Bytes go to the PC as fast as the pty takes them, unless pacing is asked for
//!   ([`LockStepConfig::pace`]): then both directions are paced at the baud rate on the wall
//!   clock, as in real time (the virtual times above do not change). Outgoing bytes are never
//!   dropped here: when the pty is full the loop waits for it to drain.
//!
//! Nothing here reads the wall clock for the physics: the hook only ever sees virtual times
//! computed from frame numbers and byte counts. The loop sleeps in `ppoll` (no busy polling)
//! and allocates nothing after [`LockStepLoop::new`].

use std::io;

use rig_protocol::Command;

use crate::board::Board;
use crate::board_loop::{execute_rx_byte, write_some, PlantHook, RxStage, RX_STAGE_CAPACITY};
use crate::pty::{monotonic_ns, Pacer, Pty, DEFAULT_MAX_BURST};

/// Longest the loop sleeps before re-checking its stop condition, ns.
const MAX_WAIT_NS: u64 = 20_000_000;

/// Default allowance for the PC between receiving a frame and starting its answer, ns.
pub const DEFAULT_PC_LATENCY_NS: u64 = 500_000;

/// Lock-step settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LockStepConfig {
    /// Baud rate (10 bits per byte): the virtual wire times, and the pacing if on.
    pub baud: u32,
    /// Stream period, ns.
    pub period_ns: u64,
    /// Wall-clock wait for an answer before simulated time moves on anyway, ns.
    pub timeout_ns: u64,
    /// Fixed delay from a frame to its answer's effect, ns; `None`: the wire-time model above.
    pub answer_delay_ns: Option<u64>,
    /// The PC's think time in the wire-time model, ns.
    pub pc_latency_ns: u64,
    /// Pace the bytes at the baud rate on the wall clock (protocol timing as in real time).
    pub pace: bool,
    /// Last frame time, ns of simulated time: no frame is taken after it, and the loop is
    /// [`LockStepLoop::finished`] once that frame's answer is in.
    pub end_ns: Option<u64>,
    /// Most bytes written at once when pacing (see [`Pacer`]).
    pub max_burst: usize,
    /// Arming gate, ns of simulated time: frames after it wait for [`LockStepLoop::open_gate`].
    pub gate_ns: Option<u64>,
}

impl Default for LockStepConfig {
    fn default() -> Self {
        Self {
            baud: 115_200,
            period_ns: 4_000_000,
            timeout_ns: 100_000_000,
            answer_delay_ns: None,
            pc_latency_ns: DEFAULT_PC_LATENCY_NS,
            pace: false,
            end_ns: None,
            max_burst: DEFAULT_MAX_BURST,
            gate_ns: None,
        }
    }
}

/// What the lock-step loop has done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LockStepStats {
    /// Frames taken (stream periods simulated).
    pub frames: u64,
    /// Frames whose answer completed.
    pub answers: u64,
    /// Frames that timed out waiting for an answer.
    pub timeouts: u64,
    /// Longest wall-clock wait for an answer, ns.
    pub max_answer_wait_ns: u64,
    /// Times the loop woke up.
    pub wakeups: u64,
    /// Bytes read from the PC.
    pub rx_bytes: u64,
    /// Bytes written to the PC.
    pub tx_bytes: u64,
}

/// The frame waiting for its answer.
#[derive(Debug, Clone, Copy)]
struct Window {
    tick_ns: u64,
    line_bytes: u64,
    answer_bytes: u64,
    opened_wall_ns: u64,
    complete: bool,
}

/// The simulated board in lock-step.
pub struct LockStepLoop<H> {
    pty: Pty,
    board: Board,
    pacer: Pacer,
    rx: RxStage,
    hook: H,
    cfg: LockStepConfig,
    /// Virtual time the physics has been told about (frozen here while idle).
    vnow_ns: u64,
    last_tick_ns: Option<u64>,
    window: Option<Window>,
    tx_blocked: bool,
    finished: bool,
    gate_open: bool,
    stats: LockStepStats,
}

impl<H: PlantHook> LockStepLoop<H> {
    /// A powered-up board on `pty`, fed by `hook`, at simulated time 0.
    pub fn new(pty: Pty, cfg: LockStepConfig, hook: H) -> Self {
        let cfg = LockStepConfig {
            period_ns: cfg.period_ns.max(1),
            ..cfg
        };
        Self {
            pty,
            board: Board::new(),
            pacer: Pacer::new(cfg.baud, cfg.max_burst),
            rx: RxStage::new(),
            hook,
            cfg,
            vnow_ns: 0,
            last_tick_ns: None,
            window: None,
            tx_blocked: false,
            finished: false,
            gate_open: cfg.gate_ns.is_none(),
            stats: LockStepStats::default(),
        }
    }

    /// The board.
    pub fn board(&self) -> &Board {
        &self.board
    }

    /// The physics hook.
    pub fn hook(&self) -> &H {
        &self.hook
    }

    /// The physics hook, mutably.
    pub fn hook_mut(&mut self) -> &mut H {
        &mut self.hook
    }

    /// The pty.
    pub fn pty(&self) -> &Pty {
        &self.pty
    }

    /// The settings.
    pub fn config(&self) -> &LockStepConfig {
        &self.cfg
    }

    /// What the loop has done so far.
    pub fn stats(&self) -> &LockStepStats {
        &self.stats
    }

    /// Simulated time reached, ns.
    pub fn virtual_now_ns(&self) -> u64 {
        self.vnow_ns
    }

    /// Lets frames after [`LockStepConfig::gate_ns`] be taken (the next pass takes one).
    pub fn open_gate(&mut self) {
        self.gate_open = true;
    }

    /// True while simulated time stands at the arming gate, waiting for [`Self::open_gate`].
    pub fn at_gate(&self) -> bool {
        !self.gate_open
            && self.window.is_none()
            && self
                .last_tick_ns
                .is_some_and(|t| self.cfg.gate_ns.is_some_and(|g| t + self.cfg.period_ns > g))
    }

    /// True once the frame at [`LockStepConfig::end_ns`] has been answered (or timed out).
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// Serves the pty until CLOCK_MONOTONIC reaches `until_ns`, `stop()` says so, or the run is
    /// [`LockStepLoop::finished`] and its last bytes are out. Returns early only on an
    /// unexpected pty error.
    pub fn run_until(&mut self, until_ns: u64, stop: impl Fn() -> bool) -> io::Result<()> {
        loop {
            let now = monotonic_ns();
            if now >= until_ns || stop() {
                return Ok(());
            }
            let deadline = self.poll_once(now)?.min(until_ns);
            if self.finished && self.board.tx_len() == 0 {
                return Ok(());
            }
            let want_read = self.rx.len() < RX_STAGE_CAPACITY;
            self.pty.wait(want_read, self.tx_blocked, deadline)?;
        }
    }

    /// One pass at wall time `now_ns`: read what the PC sent, hand it to the board (closing the
    /// frame's window when its answer completes and taking the next frame at once), write what
    /// may go out. Returns when the loop should next wake up (absent input).
    pub fn poll_once(&mut self, now_ns: u64) -> io::Result<u64> {
        self.stats.wakeups += 1;
        self.rx
            .read_from(&self.pty, &mut self.pacer, now_ns, &mut self.stats.rx_bytes)?;
        self.advance(now_ns);
        while !self.rx.is_empty() && (!self.cfg.pace || self.pacer.rx_arrival_ns(1) <= now_ns) {
            self.deliver_byte(now_ns);
            self.advance(now_ns);
        }
        self.write_due(now_ns)?;
        Ok(self.next_deadline(now_ns))
    }

    /// The virtual time at which the byte being delivered takes effect.
    fn effect_time(&self) -> u64 {
        let Some(w) = &self.window else {
            return self.vnow_ns;
        };
        let delay = self.cfg.answer_delay_ns.unwrap_or_else(|| {
            self.pacer.wire_time_ns(w.line_bytes)
                + self.cfg.pc_latency_ns
                + self.pacer.wire_time_ns(w.answer_bytes)
        });
        (w.tick_ns + delay.min(self.cfg.period_ns)).max(self.vnow_ns)
    }

    fn deliver_byte(&mut self, now: u64) {
        let Some(byte) = self.rx.pop() else {
            return;
        };
        self.pacer.rx_taken(1);
        if let Some(w) = &mut self.window {
            w.answer_bytes += 1;
        }
        let t = self.effect_time();
        let executed = execute_rx_byte(
            &mut self.board,
            &mut self.pacer,
            &mut self.hook,
            byte,
            now,
            t,
        );
        if let Some((cmd, changed)) = executed {
            if changed {
                self.vnow_ns = t;
            }
            if matches!(
                cmd,
                Command::Duty(_) | Command::Stop | Command::Stream(false)
            ) {
                if let Some(w) = &mut self.window {
                    w.complete = true;
                }
            }
        }
    }

    /// Closes the window if its answer is complete or timed out, and takes the next frame if
    /// the board streams.
    fn advance(&mut self, now: u64) {
        if let Some(w) = self.window {
            let waited = now.saturating_sub(w.opened_wall_ns);
            if !w.complete && waited < self.cfg.timeout_ns {
                return;
            }
            if w.complete {
                self.stats.answers += 1;
            } else {
                self.stats.timeouts += 1;
            }
            self.stats.max_answer_wait_ns = self.stats.max_answer_wait_ns.max(waited);
            self.hook.answered(waited, !w.complete);
            self.window = None;
        }
        if self.finished || !self.board.streaming() || self.board.stopped() {
            return;
        }
        let period = self.cfg.period_ns;
        let t = match self.last_tick_ns {
            Some(last) => last + period,
            None => (self.vnow_ns / period + 1) * period,
        };
        if self.cfg.end_ns.is_some_and(|end| t > end) {
            self.finished = true;
            return;
        }
        if !self.gate_open && self.cfg.gate_ns.is_some_and(|g| t > g) {
            return;
        }
        // Streaming restarted after a pause: resume on the next period boundary.
        let t = if t < self.vnow_ns {
            (self.vnow_ns / period + 1) * period
        } else {
            t
        };
        self.hook
            .board_state(self.board.streaming(), self.board.stopped());
        let sample = self.hook.sample(t);
        self.vnow_ns = t;
        self.last_tick_ns = Some(t);
        self.stats.frames += 1;
        let was_empty = self.board.tx_len() == 0;
        let len_before = self.board.tx_len();
        if self.board.on_stream_period(&sample) {
            self.pacer.tx_enqueued(now, was_empty);
        }
        self.window = Some(Window {
            tick_ns: t,
            line_bytes: (self.board.tx_len() - len_before) as u64,
            answer_bytes: 0,
            opened_wall_ns: now,
            complete: false,
        });
    }

    fn write_due(&mut self, now: u64) -> io::Result<()> {
        self.tx_blocked = false;
        loop {
            let front = self.board.tx_front();
            let k = if self.cfg.pace {
                self.pacer.tx_due(now, front)
            } else {
                front.len()
            };
            if k == 0 {
                return Ok(());
            }
            let written = write_some(&self.pty, &front[..k])?;
            self.stats.tx_bytes += written as u64;
            self.pacer.tx_written(written);
            self.board.tx_consume(written);
            if written < k {
                // The pty is full: wait for the PC to read (never drop bytes in lock-step).
                self.tx_blocked = true;
                return Ok(());
            }
        }
    }

    fn next_deadline(&self, now: u64) -> u64 {
        let mut deadline = now + MAX_WAIT_NS;
        if let Some(w) = &self.window {
            if !w.complete {
                deadline = deadline.min(w.opened_wall_ns.saturating_add(self.cfg.timeout_ns));
            }
        }
        if self.cfg.pace {
            if let Some(t) = self.pacer.rx_next_at(self.rx.staged()) {
                deadline = deadline.min(t);
            }
            if !self.tx_blocked {
                if let Some(t) = self.pacer.tx_next_at(self.board.tx_front()) {
                    deadline = deadline.min(t);
                }
            }
        }
        deadline
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::board::StreamSample;
    use crate::board_loop::FnHook;
    use crate::client::Port;
    use rig_protocol::{parse_line, BoardLine};

    /// The arming gate: frames stop at the gate's time whatever the PC does, and the next one
    /// is taken only after `open_gate`; then streaming goes on to the end.
    #[test]
    fn frames_wait_at_the_gate_until_it_opens() {
        let period = 4_000_000;
        let cfg = LockStepConfig {
            period_ns: period,
            gate_ns: Some(5 * period),
            end_ns: Some(8 * period),
            ..LockStepConfig::default()
        };
        let pty = Pty::open(cfg.baud, None).expect("pty");
        let slave = pty.slave_path().to_path_buf();
        let hook = FnHook(
            |t: u64| StreamSample {
                t_ms: (t / 1_000_000) as u32,
                theta_raw: 2048,
                phi_raw: 0,
                tau_raw: 2048,
            },
            |_: u64, _: u8, _: bool| {},
        );
        let mut lp = LockStepLoop::new(pty, cfg, hook);
        // The PC: stream on, then answer every line with duty 0 and report its board time.
        let (tx, rx) = std::sync::mpsc::channel::<u32>();
        let pc = std::thread::spawn(move || {
            let mut port = Port::open(&slave, 115_200).expect("open slave");
            port.send(b"$B,1\r\n").unwrap();
            while let Ok(Some(line)) = port.next_line(3_000_000_000) {
                if let Ok(BoardLine::Stream { t_ms, .. }) = parse_line(line) {
                    port.send(b"$F,0\r\n").unwrap();
                    if tx.send(t_ms).is_err() {
                        return;
                    }
                }
            }
        });
        let soon = |ms: u64| monotonic_ns() + ms * 1_000_000;
        // Until it waits at the gate (a loaded host may take long: no wall-clock bound
        // below 10 s), then the PC's reports of the lines it answered.
        let end = soon(10_000);
        while !lp.at_gate() && monotonic_ns() < end {
            lp.run_until(soon(20), || false).unwrap();
        }
        assert!(lp.at_gate(), "not waiting at the gate after 10 s");
        let mut before: Vec<u32> = (0..5)
            .filter_map(|_| rx.recv_timeout(std::time::Duration::from_secs(2)).ok())
            .collect();
        before.extend(rx.try_iter());
        assert_eq!(before, vec![4, 8, 12, 16, 20], "frames before the gate");
        lp.run_until(soon(100), || false).unwrap();
        assert_eq!(
            rx.try_iter().count(),
            0,
            "a frame went past the closed gate"
        );
        lp.open_gate();
        assert!(!lp.at_gate());
        lp.run_until(soon(2000), || false).unwrap();
        let after: Vec<u32> = (0..3)
            .filter_map(|_| rx.recv_timeout(std::time::Duration::from_secs(1)).ok())
            .collect();
        assert_eq!(after, vec![24, 28, 32], "frames after the gate opened");
        assert!(lp.finished());
        assert_eq!(lp.stats().timeouts, 0);
        drop(lp);
        pc.join().unwrap();
    }
}
