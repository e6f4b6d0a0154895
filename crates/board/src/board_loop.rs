//! The simulated board on its pseudo-terminal: the loop that joins [`Board`], [`Pacer`] and
//! [`Pty`], and the hook through which the physics feeds it.
//!
//! Once per stream period the loop asks the physics ([`PlantHook::sample`]) for the raw
//! readings and, if the board is streaming, queues a stream line; whenever a command changes
//! duty or direction it tells the physics ([`PlantHook::actuation`]) with the time the command's
//! last byte arrived on the (virtual) wire. Bytes from the PC are read as soon as `ppoll` says
//! so, staged, and handed to the board at their wire arrival times; bytes to the PC are written
//! no earlier than their wire times. Events are processed in time order (stream ticks and
//! command arrivals interleave as they would on the board).
//!
//! The loop sleeps in `ppoll` until the next thing is due (tick, outgoing burst, incoming line),
//! never spins, and allocates nothing after [`BoardLoop::new`].
//!
//! A real UART never blocks: when the pty's buffer is full (nobody reading the port), due bytes
//! are dropped and counted, as they would be lost on a wire nobody listens to.
//!
//! Two faults of a real board can be acted out (`rig-simplant` does so on `rig/sim/control`):
//!
//! * [`BoardLoop::power_cycle`]: the board browns out and restarts while its USB adapter stays
//!   up — [`Board::power_cycle`], the plant told duty 0, the board's clock and encoder counter
//!   restarted ([`PlantHook::power_cycle`]), the stream period timer restarted. The pty stays.
//! * [`BoardLoop::unplug`] / [`BoardLoop::replug`]: the USB cable is pulled — the pty is
//!   closed and its symlink removed, while the board keeps running (ticks, physics, its duty);
//!   bytes it sends meanwhile are lost (counted in [`LoopStats::tx_lost_bytes`]). Replugging
//!   hands the loop a fresh [`Pty`] (the caller opens it at the same link).
//!
//! [`BoardLoop::set_wake_fd`] adds a descriptor to the loop's `ppoll`, so that a caller's
//! request (a bus listener) ends [`BoardLoop::run_until`] at once instead of at the end of the
//! slice.

use std::io;
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::board::{Board, RxOutcome, StreamSample};
use crate::pty::{monotonic_ns, set_timer_slack_ns, wait_any, Pacer, Pty, DEFAULT_MAX_BURST};
use rig_protocol::Command;

/// Incoming staging capacity (bytes read from the pty, not yet arrived at the board).
pub const RX_STAGE_CAPACITY: usize = 4096;

/// Longest the loop sleeps before re-checking its stop flag.
const MAX_WAIT_NS: u64 = 20_000_000;

/// If the loop falls more than this many periods behind (the host stalled it), it skips ahead,
/// counting overruns, instead of sending a long burst of stale lines. Shorter stalls are caught
/// up: every period's sample is taken and its line sent (late, as fast as the wire allows).
/// Virtual machines stall threads for ~60 ms now and then; 100 ms rides those out.
pub const MAX_CATCH_UP_PERIODS: u64 = 25;

/// The physics side of the simulated board.
pub trait PlantHook {
    /// A stream period elapsed at `now_ns` (CLOCK_MONOTONIC, the period's scheduled time, which
    /// may be a little in the past): the raw readings for it. Called every period, streaming or
    /// not, so the physics can follow the board's clock. Periods are at `start + k · period`;
    /// after a host stall longer than [`MAX_CATCH_UP_PERIODS`] some `k` are skipped, so the
    /// physics should advance to `now_ns` rather than by one fixed step per call.
    fn sample(&mut self, now_ns: u64) -> StreamSample;

    /// The board applied a new duty cycle (percent) and direction (`true` = positive torque)
    /// at `t_ns`, the wire arrival time of the command's last byte.
    fn actuation(&mut self, t_ns: u64, duty: u8, direction: bool);

    /// The board executed a duty command (`$F`, whatever its value, changed or not) at
    /// `t_ns`: a fresh command reached it. For counting frames without one (the truth's
    /// `duty_commands`). Default: ignored.
    fn duty_command(&mut self, _t_ns: u64) {}

    /// Called just before [`PlantHook::sample`] with the board's streaming and `X`-latched
    /// flags, for hooks that report them (the truth). Default: ignored.
    fn board_state(&mut self, _streaming: bool, _stopped: bool) {}

    /// The board power-cycled at `t_ns` (the loop's clock): from now on its millisecond stamp
    /// and its encoder count start again from 0, as a real board's RAM counters do after a
    /// brown-out. The plant itself goes on (its duty change came through
    /// [`PlantHook::actuation`] just before). Default: ignored.
    fn power_cycle(&mut self, _t_ns: u64) {}

    /// The board's port appeared (`true`) or disappeared (`false`, the USB cable pulled).
    /// Default: ignored.
    fn link_state(&mut self, _linked: bool) {}

    /// Lock-step only (the simulator's lock-step loop): the PC's answer to the last frame completed after
    /// `wait_ns` of wall-clock time, or the wait `timed_out`. For statistics only; never feeds
    /// the physics. Default: ignored.
    fn answered(&mut self, _wait_ns: u64, _timed_out: bool) {}
}

/// A [`PlantHook`] from two closures: `sample(now_ns)` and `actuation(t_ns, duty, direction)`.
pub struct FnHook<S, A>(pub S, pub A);

impl<S, A> PlantHook for FnHook<S, A>
where
    S: FnMut(u64) -> StreamSample,
    A: FnMut(u64, u8, bool),
{
    fn sample(&mut self, now_ns: u64) -> StreamSample {
        (self.0)(now_ns)
    }

    fn actuation(&mut self, t_ns: u64, duty: u8, direction: bool) {
        (self.1)(t_ns, duty, direction)
    }
}

/// Link settings of the simulated board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardLoopConfig {
    /// Baud rate (10 bits per byte).
    pub baud: u32,
    /// Stream period, ns.
    pub period_ns: u64,
    /// Most bytes written to the pty at once (see [`Pacer`]).
    pub max_burst: usize,
}

impl Default for BoardLoopConfig {
    fn default() -> Self {
        Self {
            baud: 115_200,
            period_ns: 4_000_000,
            max_burst: DEFAULT_MAX_BURST,
        }
    }
}

/// What the loop has done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopStats {
    /// Times the loop woke up.
    pub wakeups: u64,
    /// Stream periods elapsed (samples taken).
    pub periods: u64,
    /// Periods skipped because the loop fell too far behind.
    pub overruns: u64,
    /// Latest a period was processed after its due time, ns.
    pub max_tick_late_ns: u64,
    /// Bytes read from the PC.
    pub rx_bytes: u64,
    /// Bytes written to the PC.
    pub tx_bytes: u64,
    /// Bytes that were due but could not be written (pty full: nobody reading; or unplugged).
    pub tx_lost_bytes: u64,
    /// Times the board was power-cycled ([`BoardLoop::power_cycle`]).
    pub power_cycles: u64,
    /// Times the port was unplugged ([`BoardLoop::unplug`]).
    pub unplugs: u64,
}

/// Bytes read from the pty that have not yet reached the board (linear buffer, compacted).
/// Public for the simulator's lock-step loop, which stages bytes the same way.
pub struct RxStage {
    buf: Box<[u8; RX_STAGE_CAPACITY]>,
    start: usize,
    end: usize,
}

impl Default for RxStage {
    fn default() -> Self {
        Self::new()
    }
}

impl RxStage {
    pub fn new() -> Self {
        Self {
            buf: Box::new([0; RX_STAGE_CAPACITY]),
            start: 0,
            end: 0,
        }
    }

    pub fn staged(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn len(&self) -> usize {
        self.end - self.start
    }

    pub fn free(&mut self) -> &mut [u8] {
        if self.start > 0 && self.end == RX_STAGE_CAPACITY {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        &mut self.buf[self.end..]
    }

    pub fn commit(&mut self, n: usize) {
        self.end = (self.end + n).min(RX_STAGE_CAPACITY);
    }

    /// Reads what the PC sent from `pty` until it has nothing more or the stage is full,
    /// telling the wire's clock (`pacer`) that it arrived at `now`; adds the bytes read to
    /// `count`. Shared by the real-time and the lock-step loop.
    pub fn read_from(
        &mut self,
        pty: &Pty,
        pacer: &mut Pacer,
        now: u64,
        count: &mut u64,
    ) -> io::Result<()> {
        loop {
            let staged_before = self.len();
            let free = self.free();
            if free.is_empty() {
                return Ok(());
            }
            match pty.read(free) {
                Ok(0) => return Ok(()),
                Ok(n) => {
                    pacer.rx_received(now, staged_before);
                    self.commit(n);
                    *count += n as u64;
                }
                Err(e) if is_transient(&e) => return Ok(()),
                Err(e) => return Err(e),
            }
        }
    }

    /// Forgets every staged byte (they were on a wire that went away).
    pub fn clear(&mut self) {
        self.start = 0;
        self.end = 0;
    }

    pub fn pop(&mut self) -> Option<u8> {
        if self.start == self.end {
            return None;
        }
        let b = self.buf[self.start];
        self.start += 1;
        if self.start == self.end {
            self.start = 0;
            self.end = 0;
        }
        Some(b)
    }
}

/// The simulated board serving its pty.
pub struct BoardLoop<H> {
    /// `None` while unplugged.
    pty: Option<Pty>,
    /// Ends [`BoardLoop::run_until`] when readable.
    wake_fd: Option<RawFd>,
    board: Board,
    pacer: Pacer,
    rx: RxStage,
    hook: H,
    cfg: BoardLoopConfig,
    next_tick_ns: Option<u64>,
    stats: LoopStats,
}

impl<H: PlantHook> BoardLoop<H> {
    /// A powered-up board on `pty`, fed by `hook`. The first period starts when
    /// [`BoardLoop::run`] does.
    pub fn new(pty: Pty, cfg: BoardLoopConfig, hook: H) -> Self {
        let cfg = BoardLoopConfig {
            period_ns: cfg.period_ns.max(1),
            ..cfg
        };
        Self {
            pty: Some(pty),
            wake_fd: None,
            board: Board::new(),
            pacer: Pacer::new(cfg.baud, cfg.max_burst),
            rx: RxStage::new(),
            hook,
            cfg,
            next_tick_ns: None,
            stats: LoopStats::default(),
        }
    }

    /// The board.
    pub fn board(&self) -> &Board {
        &self.board
    }

    /// The board, e.g. to power-cycle it.
    pub fn board_mut(&mut self) -> &mut Board {
        &mut self.board
    }

    /// The physics hook.
    pub fn hook(&self) -> &H {
        &self.hook
    }

    /// The physics hook, mutably.
    pub fn hook_mut(&mut self) -> &mut H {
        &mut self.hook
    }

    /// The pty (`None` while unplugged).
    pub fn pty(&self) -> Option<&Pty> {
        self.pty.as_ref()
    }

    /// Whether the port exists (not unplugged).
    pub fn linked(&self) -> bool {
        self.pty.is_some()
    }

    /// Adds `fd` to the loop's `ppoll`: when it becomes readable, [`BoardLoop::run_until`]
    /// returns at once. The caller must then consume what made it readable (otherwise every
    /// following call returns at once). `None` removes it.
    pub fn set_wake_fd(&mut self, fd: Option<RawFd>) {
        self.wake_fd = fd;
    }

    /// The wire's clock.
    pub fn pacer(&self) -> &Pacer {
        &self.pacer
    }

    /// The settings.
    pub fn config(&self) -> &BoardLoopConfig {
        &self.cfg
    }

    /// What the loop has done so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// Serves the pty until `stop` is set (checked at least every 20 ms). Returns only on
    /// `stop` or an unexpected pty error.
    pub fn run(&mut self, stop: &AtomicBool) -> io::Result<()> {
        set_timer_slack_ns(1_000);
        self.run_until(u64::MAX, || stop.load(Ordering::Relaxed))
    }

    /// Serves the pty until CLOCK_MONOTONIC reaches `until_ns` or `stop()` says so (checked
    /// after every wake-up, at least every 20 ms, and after a signal interrupted the wait), so
    /// a process can do its housekeeping (heartbeats) between calls. Also returns as soon as
    /// the wake descriptor ([`BoardLoop::set_wake_fd`]) is readable, and on an unexpected pty
    /// error. While unplugged it keeps the board's time (ticks, outgoing bytes lost) with only
    /// the wake descriptor to watch.
    pub fn run_until(&mut self, until_ns: u64, stop: impl Fn() -> bool) -> io::Result<()> {
        loop {
            let now = monotonic_ns();
            if now >= until_ns || stop() {
                return Ok(());
            }
            let deadline = self.poll_once(now)?.min(until_ns);
            let want_read = self.rx.len() < RX_STAGE_CAPACITY;
            let ready = wait_any(self.pty.as_ref(), want_read, false, self.wake_fd, deadline)?;
            if ready.woken {
                return Ok(());
            }
        }
    }

    /// Power-cycles the board at `now_ns` (CLOCK_MONOTONIC, not in the past): first everything
    /// due until then is processed, then [`Board::power_cycle`] (duty 0, streaming off, `X`
    /// released, queued output and any partial command lost), the plant told the new duty, the
    /// hook told to restart the board's clock and encoder count ([`PlantHook::power_cycle`]),
    /// and the stream period timer restarted (first period one period after power-up, as on a
    /// board whose timer starts at reset). The pty, and bytes on the wire towards the board,
    /// stay: the USB adapter did not lose power.
    pub fn power_cycle(&mut self, now_ns: u64) -> io::Result<()> {
        self.catch_up(now_ns)?;
        let before = (self.board.duty(), self.board.direction());
        self.board.power_cycle();
        let after = (self.board.duty(), self.board.direction());
        if after != before {
            self.hook.actuation(now_ns, after.0, after.1);
        }
        self.hook.power_cycle(now_ns);
        self.next_tick_ns = Some(now_ns + self.cfg.period_ns);
        self.stats.power_cycles += 1;
        Ok(())
    }

    /// Unplugs the port at `now_ns` (CLOCK_MONOTONIC, not in the past): everything due until
    /// then is processed, then the pty is closed (the PC side's descriptor hangs up: EIO) and
    /// its symlink removed. Bytes staged from the PC but not yet arrived are lost. The board
    /// keeps running: [`BoardLoop::run_until`] goes on ticking, with its duty and direction,
    /// and what it sends is lost. Does nothing if already unplugged.
    pub fn unplug(&mut self, now_ns: u64) -> io::Result<()> {
        if self.pty.is_none() {
            return Ok(());
        }
        self.catch_up(now_ns)?;
        self.pty = None; // Pty's drop removes the link, then closes master and slave
        self.rx.clear();
        self.hook.link_state(false);
        self.stats.unplugs += 1;
        Ok(())
    }

    /// Plugs the port back in: the loop serves `pty` (freshly opened by the caller, normally at
    /// the same link) from now on. Replaces the current pty if there is one.
    pub fn replug(&mut self, pty: Pty) {
        self.pty = Some(pty);
        self.hook.link_state(true);
    }

    /// Processes and writes what is due at `now`, without reading the pty.
    fn catch_up(&mut self, now: u64) -> io::Result<()> {
        if self.next_tick_ns.is_none() {
            self.next_tick_ns = Some(now + self.cfg.period_ns);
        }
        self.process_due(now);
        self.write_due(now)
    }

    /// Schedules the first stream period at `t_ns` (CLOCK_MONOTONIC) instead of one period
    /// after the first pass, so the caller can line the board's clock up with its own.
    pub fn set_first_tick(&mut self, t_ns: u64) {
        self.next_tick_ns = Some(t_ns);
    }

    /// One pass at `now_ns`: read what the PC sent, process everything due (command arrivals,
    /// stream ticks), write what is due. Returns when the loop should next wake up (absent
    /// input). [`BoardLoop::run`] calls this between `ppoll`s; tests may call it directly.
    pub fn poll_once(&mut self, now_ns: u64) -> io::Result<u64> {
        self.stats.wakeups += 1;
        if self.next_tick_ns.is_none() {
            self.next_tick_ns = Some(now_ns + self.cfg.period_ns);
        }
        if let Some(pty) = &self.pty {
            self.rx
                .read_from(pty, &mut self.pacer, now_ns, &mut self.stats.rx_bytes)?;
        }
        self.process_due(now_ns);
        self.write_due(now_ns)?;
        Ok(self.next_deadline(now_ns))
    }

    /// Delivers due incoming bytes and stream ticks in time order.
    fn process_due(&mut self, now: u64) {
        let period = self.cfg.period_ns;
        loop {
            let rx_at = (!self.rx.is_empty())
                .then(|| self.pacer.rx_arrival_ns(1))
                .filter(|&t| t <= now);
            let tick_at = self.next_tick_ns.filter(|&t| t <= now);
            match (rx_at, tick_at) {
                (Some(tr), tt) if tt.is_none_or(|tt| tr <= tt) => self.deliver_byte(tr),
                (_, Some(tt)) => {
                    let behind = (now - tt) / period;
                    if behind > MAX_CATCH_UP_PERIODS {
                        self.stats.overruns += behind;
                        self.next_tick_ns = Some(tt + behind * period);
                        continue;
                    }
                    self.stats.max_tick_late_ns = self.stats.max_tick_late_ns.max(now - tt);
                    self.tick(tt);
                    self.next_tick_ns = Some(tt + period);
                }
                _ => return,
            }
        }
    }

    fn deliver_byte(&mut self, t: u64) {
        let Some(byte) = self.rx.pop() else {
            return;
        };
        self.pacer.rx_taken(1);
        execute_rx_byte(&mut self.board, &mut self.pacer, &mut self.hook, byte, t, t);
    }

    fn tick(&mut self, t: u64) {
        self.stats.periods += 1;
        self.hook
            .board_state(self.board.streaming(), self.board.stopped());
        let sample = self.hook.sample(t);
        let was_empty = self.board.tx_len() == 0;
        if self.board.on_stream_period(&sample) {
            self.pacer.tx_enqueued(t, was_empty);
        }
    }

    fn write_due(&mut self, now: u64) -> io::Result<()> {
        loop {
            let front = self.board.tx_front();
            let k = self.pacer.tx_due(now, front);
            if k == 0 {
                return Ok(());
            }
            let written = match &self.pty {
                Some(pty) => write_some(pty, &front[..k])?,
                None => 0, // unplugged: the UART sends into a cable that is not there
            };
            // The UART sent all k bytes; what the pty did not take is lost.
            self.stats.tx_bytes += written as u64;
            self.stats.tx_lost_bytes += (k - written.min(k)) as u64;
            self.pacer.tx_written(k);
            self.board.tx_consume(k);
        }
    }

    fn next_deadline(&self, now: u64) -> u64 {
        let mut deadline = now + MAX_WAIT_NS;
        if let Some(t) = self.next_tick_ns {
            deadline = deadline.min(t);
        }
        if let Some(t) = self.pacer.rx_next_at(self.rx.staged()) {
            deadline = deadline.min(t);
        }
        if let Some(t) = self.pacer.tx_next_at(self.board.tx_front()) {
            deadline = deadline.min(t);
        }
        deadline
    }
}

/// One byte from the PC into `board`, taking effect at board time `t`: the wire's clock
/// (`pacer`) told of the answer it queued at `now`, `hook` of an executed duty command and of a
/// change of the motor's duty or direction. Returns the executed command, and whether the
/// actuation changed. The real-time loop and the lock-step loop (whose `t` is the answer's
/// simulated time) feed the board this way.
pub fn execute_rx_byte<H: PlantHook>(
    board: &mut Board,
    pacer: &mut Pacer,
    hook: &mut H,
    byte: u8,
    now: u64,
    t: u64,
) -> Option<(Command, bool)> {
    let was_empty = board.tx_len() == 0;
    let before = (board.duty(), board.direction());
    let Some(RxOutcome::Executed(cmd)) = board.on_rx_byte(byte, t) else {
        return None;
    };
    pacer.tx_enqueued(now, was_empty);
    if matches!(cmd, Command::Duty(_)) {
        hook.duty_command(t);
    }
    let after = (board.duty(), board.direction());
    let changed = after != before;
    if changed {
        hook.actuation(t, after.0, after.1);
    }
    Some((cmd, changed))
}

/// Writes what `pty` takes of `bytes` now: the count, 0 when it takes nothing (full, or no
/// slave open); an error only when the pty is broken.
pub fn write_some(pty: &Pty, bytes: &[u8]) -> io::Result<usize> {
    match pty.write(bytes) {
        Ok(n) => Ok(n),
        Err(e) if is_transient(&e) => Ok(0),
        Err(e) => Err(e),
    }
}

/// Errors that mean "nothing now" rather than a broken pty: no data / buffer full, and EIO
/// (no slave open; cannot happen while we hold one, but harmless).
fn is_transient(e: &io::Error) -> bool {
    e.kind() == io::ErrorKind::WouldBlock || e.raw_os_error() == Some(libc::EIO)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rx_stage_compacts_without_losing_bytes() {
        let mut s = RxStage::new();
        let free = s.free();
        assert_eq!(free.len(), RX_STAGE_CAPACITY);
        free[..RX_STAGE_CAPACITY].fill(b'a');
        s.commit(RX_STAGE_CAPACITY);
        assert!(s.free().is_empty());
        for _ in 0..10 {
            assert_eq!(s.pop(), Some(b'a'));
        }
        let free = s.free();
        assert_eq!(free.len(), 10);
        free.fill(b'b');
        s.commit(10);
        assert_eq!(s.len(), RX_STAGE_CAPACITY);
        assert_eq!(s.staged()[RX_STAGE_CAPACITY - 10..], [b'b'; 10]);
        while s.pop().is_some() {}
        assert_eq!(s.len(), 0);
        assert_eq!(s.free().len(), RX_STAGE_CAPACITY);
    }
}
