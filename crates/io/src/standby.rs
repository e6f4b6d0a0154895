//! The standby `rig-io` of `rig up --standby` (docs/STANDBY.md "rig-io"): when to take the
//! port over from the active one, as a pure machine driven with CLOCK_MONOTONIC times.
//!
//! Both instances hold a descriptor of the same open port (`--port-fd`, from `rig up`). Only
//! the active one reads and writes it. The standby ([`Watch`]) never reads it: it sees the
//! active's measurements on `rig/measurement` (which wake it), the active's heartbeats (its
//! pid), and how many bytes of complete lines wait in the port ([`rig_port::pending_input`]).
//!
//! - [`Watch::on_measurement`]: the active published a frame (read without waking, when the
//!   watch is due; its receive time is what counts). That frame is what a takeover
//!   continues from ([`crate::link::Link::on_takeover`]): the next frame gets the next number,
//!   θ stays in its revolution, the estimator keeps its state.
//! - [`Watch::on_heartbeat`]: an active `rig-io` beat (any heartbeat of the other instance
//!   whose state is not [`io_state::STANDBY`]); its pid is the one to fence.
//! - [`Watch::check`]: what to do now, given the bytes waiting and what the kernel says of
//!   the active process ([`Active`], from `/proc/<pid>/stat`: [`active_state`]).
//!   - **Warm**: a line waits and no frame came for a while since the last one: the active
//!     stopped reading. How long depends on what it is doing:
//!     - gone, a zombie, or stopped (SIGSTOP): [`WatchParams::certain_after_ns`], 1.5 stream
//!       periods; the frame left waiting is answered itself, late, so the board misses no
//!       command;
//!     - asleep or in a driver call (hung: a lost wake-up, a stuck `write(2)`), or unknown:
//!       [`WatchParams::takeover_after_ns`], 2.5 periods; the board goes one frame without a
//!       fresh command (the one left unread, superseded by the next);
//!     - runnable (it would run, but its CPU is not given to it: the host holds its vCPU, as
//!       this 2-core VM does for up to 10 ms now and then): [`WatchParams::starved_after_ns`],
//!       4.5 periods. A host stall is not a hang, and each needless takeover restarts a
//!       process; a process that stays runnable this long is taken over all the same.
//!
//!     The standby then fences it (SIGKILL: a stopped process cannot wake up to write) and
//!     answers the newest frame waiting.
//!   - **Cold**: no active at all (no heartbeat, no frame for `lonely_ns`: both instances
//!     were restarted, or the active never got going). The standby opens the port as a new
//!     `rig-io` does: duty 0 first.
//!   - A warm takeover waits until the standby has seen [`WatchParams::settle_frames`]
//!     frames of the active (`standby.join_frames`, 50): a standby that has just started (its memory locked and faulted in, its
//!     services opened, on a 2-core machine) loads the machine enough to hold the active up
//!     for a few milliseconds, and must not take that for a stall.
//!   - Two standbys never take over together. Warm: with two instances there is one standby
//!     while an active runs, and a standby that started after the active was lost has seen no
//!     frames to be settled with. Cold (both restarted): instance 1 waits `lonely_ns` longer
//!     than instance 0, whose heartbeats reach it before its own time comes.
//! - [`Watch::due_ns`]: when to check next, for the standby's `ppoll`;
//!   [`Watch::frames_overdue`]: whether the port needs a look (not per frame: `FIONREAD`
//!   write-locks the tty's termios semaphore, which the active one's reads take too).
//!
//! Nothing here allocates or panics.

use rig_bus::msg::{Heartbeat, Measurement, ProcessKind};

/// [`Heartbeat::state`] of `rig-io`.
pub use rig_bus::msg::io_state;

/// Longest gap between two checks of a standby that finds nothing to do past the warm
/// deadline (a board that does not stream), ns.
pub const IDLE_CHECK_MAX_NS: u64 = 100_000_000;

/// The numbers a [`Watch`] works with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchParams {
    /// The board's stream period, ns.
    pub period_ns: u64,
    /// No frame for this long with a line waiting, the active gone or stopped, ns.
    pub certain_after_ns: u64,
    /// No frame for this long with a line waiting, the active asleep, in a driver call, or
    /// of unknown state: it stopped reading, ns.
    pub takeover_after_ns: u64,
    /// No frame for this long with a line waiting, the active runnable (starved by the host,
    /// or spinning), ns.
    pub starved_after_ns: u64,
    /// No active heartbeat and no frame for this long: there is no active, ns.
    pub lonely_ns: u64,
    /// A measurement older than this is not continued from (the board's state is unknown:
    /// the link's silence time-out), ns.
    pub warm_for_ns: u64,
    /// Frames of the active a standby must have seen before it may take over warm (the
    /// rig file's `standby.join_frames`).
    pub settle_frames: u32,
    /// This instance: 0 or 1.
    pub replica: u8,
}

impl WatchParams {
    /// 1.5, 2.5 and 4.5 periods to notice a stopped, a hung and a starved active (see the
    /// module docs), the heartbeat time-out to notice a missing one, the link's silence
    /// time-out for how old a frame may be to continue from.
    pub fn new(
        period_ns: u64,
        heartbeat_timeout_ns: u64,
        silent_ns: u64,
        settle_frames: u32,
        replica: u8,
    ) -> Self {
        Self {
            settle_frames: settle_frames.max(1),
            period_ns,
            certain_after_ns: period_ns * 3 / 2,
            takeover_after_ns: period_ns * 5 / 2,
            starved_after_ns: period_ns * 9 / 2,
            lonely_ns: heartbeat_timeout_ns,
            warm_for_ns: silent_ns,
            replica,
        }
    }

    /// Instance 1's extra patience before a cold open (see the module docs; a warm takeover
    /// needs none).
    fn cold_extra_ns(&self) -> u64 {
        if self.replica == 0 {
            0
        } else {
            self.lonely_ns
        }
    }
}

/// What the standby should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Keep watching.
    Wait,
    /// Take the port over and continue from `last` (fence `pid` first, if known).
    Warm { last: Measurement, pid: Option<u32> },
    /// Open the port as a fresh `rig-io` does (fence `pid` first, if known).
    Cold { pid: Option<u32> },
}

/// What the kernel says of the active `rig-io` process ([`active_state`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Active {
    /// No such process, a zombie, exiting, or another program under that pid.
    Gone,
    /// Stopped (SIGSTOP) or traced.
    Stopped,
    /// Runnable: it would run but is not given a CPU.
    Runnable,
    /// Asleep, in a driver call, or anything else.
    Blocked,
    /// Not known (no pid yet, `/proc` unreadable).
    Unknown,
}

impl WatchParams {
    /// How long frames may stop with a line waiting before a warm takeover, given what the
    /// active is doing, ns.
    pub fn patience_ns(&self, active: Active) -> u64 {
        match active {
            Active::Gone | Active::Stopped => self.certain_after_ns,
            Active::Blocked | Active::Unknown => self.takeover_after_ns,
            Active::Runnable => self.starved_after_ns,
        }
    }
}

/// The standby's view of the active `rig-io`: see the module docs.
#[derive(Debug, Clone, Copy)]
pub struct Watch {
    p: WatchParams,
    started_ns: u64,
    last: Option<Measurement>,
    /// The newest frame's receive time (rig-io's read of it).
    last_seen_ns: u64,
    /// Frames seen (saturating at [`WatchParams::settle_frames`]).
    seen: u32,
    /// Checks since the warm deadline passed without a takeover (nothing waiting, or not
    /// settled): the next one backs off from half a period to [`IDLE_CHECK_MAX_NS`].
    idle_checks: u32,
    /// When to check again while idle (0: at the warm deadline).
    idle_due_ns: u64,
    active_pid: Option<u32>,
    active_beat_ns: u64,
}

impl Watch {
    pub fn new(p: WatchParams, now: u64) -> Self {
        Self {
            p,
            started_ns: now,
            last: None,
            last_seen_ns: 0,
            seen: 0,
            idle_checks: 0,
            idle_due_ns: 0,
            active_pid: None,
            active_beat_ns: 0,
        }
    }

    pub fn params(&self) -> &WatchParams {
        &self.p
    }

    /// A frame the active published, read at `now`: it counts from its receive time (the
    /// standby reads frames when it is due, not as they come).
    pub fn on_measurement(&mut self, m: &Measurement, now: u64) {
        self.last = Some(*m);
        self.last_seen_ns = self.last_seen_ns.max(m.stamp.t_rx_ns.min(now));
        self.seen = (self.seen + 1).min(self.p.settle_frames);
        self.idle_checks = 0;
        self.idle_due_ns = 0;
    }

    /// A heartbeat; only an active `rig-io` other than this instance counts.
    pub fn on_heartbeat(&mut self, hb: &Heartbeat, now: u64) {
        if hb.process == ProcessKind::Io as u8
            && hb.replica != self.p.replica
            && hb.state != io_state::STANDBY
        {
            self.active_pid = Some(hb.pid);
            self.active_beat_ns = now;
        }
    }

    /// The standby woke more than half a period after it was due: it stood still itself, so
    /// the whole machine may have (a host stall), and the active gets as long again to catch
    /// up before its silence counts, as if a frame had just come.
    pub fn on_own_stall(&mut self, now: u64) {
        self.last_seen_ns = self.last_seen_ns.max(now);
    }

    /// Whether waking `late_ns` after the due time is a stall of the standby itself.
    pub fn stood_still(&self, late_ns: u64) -> bool {
        late_ns > self.p.period_ns / 2
    }

    /// The pid of the active `rig-io`, as its heartbeats last said.
    pub fn active_pid(&self) -> Option<u32> {
        self.active_pid
    }

    /// The newest frame the active published.
    pub fn last(&self) -> Option<&Measurement> {
        self.last.as_ref()
    }

    /// Whether no frame came for [`WatchParams::certain_after_ns`]: only then does
    /// [`Watch::check`] need to know what waits in the port and what the active does.
    pub fn frames_overdue(&self, now: u64) -> bool {
        let frame = self.last_seen_ns.max(self.started_ns);
        now >= frame.saturating_add(self.p.certain_after_ns)
    }

    /// What to do at `now`, `pending` bytes of complete lines waiting in the port, the
    /// active in state `active`. A wait past the first deadline (a silent board, a standby
    /// not settled yet, an active that may still catch up) sets the next check later,
    /// backing off but never past the next deadline, so a standby never spins.
    pub fn check(&mut self, now: u64, pending: usize, active: Active) -> Verdict {
        let v = self.verdict(now, pending, active);
        let frame = self.last_seen_ns.max(self.started_ns);
        if v == Verdict::Wait && now >= frame.saturating_add(self.p.certain_after_ns) {
            let step = (self.p.period_ns / 2).max(1) << self.idle_checks.min(16);
            let next_deadline = [self.p.takeover_after_ns, self.p.starved_after_ns]
                .into_iter()
                .map(|d| frame.saturating_add(d))
                .find(|&t| t > now)
                .unwrap_or(u64::MAX);
            self.idle_due_ns = now
                .saturating_add(step.min(IDLE_CHECK_MAX_NS))
                .min(next_deadline);
            self.idle_checks += 1;
        }
        v
    }

    fn verdict(&self, now: u64, pending: usize, active: Active) -> Verdict {
        let pid = self.active_pid;
        let since_frame = now.saturating_sub(self.last_seen_ns.max(self.started_ns));
        let settled = self.seen >= self.p.settle_frames;
        if settled && pending > 0 && since_frame >= self.p.patience_ns(active) {
            return match self.last {
                Some(last) if now.saturating_sub(last.stamp.t_rx_ns) <= self.p.warm_for_ns => {
                    Verdict::Warm { last, pid }
                }
                // Lines wait, but nothing recent to continue from: the active stopped long
                // ago (or never published). Fresh, duty 0 first.
                _ if since_frame >= self.p.warm_for_ns => Verdict::Cold { pid },
                _ => Verdict::Wait,
            };
        }
        let since_beat = now.saturating_sub(self.active_beat_ns.max(self.started_ns));
        let lonely = self.p.lonely_ns + self.p.cold_extra_ns();
        if since_beat >= lonely && since_frame >= lonely {
            return Verdict::Cold { pid };
        }
        Verdict::Wait
    }

    /// When [`Watch::check`] could next say something else than [`Verdict::Wait`] without a
    /// new frame or heartbeat, CLOCK_MONOTONIC ns.
    pub fn due_ns(&self) -> u64 {
        let frame = self.last_seen_ns.max(self.started_ns);
        let warm = frame
            .saturating_add(self.p.certain_after_ns)
            .max(self.idle_due_ns);
        let lonely = self.p.lonely_ns + self.p.cold_extra_ns();
        let cold = self
            .active_beat_ns
            .max(self.started_ns)
            .max(frame)
            .saturating_add(lonely);
        warm.min(cold)
    }
}

/// Stops `pid` for good if it is a `rig-io` (its `/proc/<pid>/comm`, so a pid reused since
/// its last heartbeat is left alone). SIGKILL reaches a stopped process too, and a killed
/// process never returns to user space: once this returns true the old `rig-io` writes
/// nothing more (except a `write(2)` already inside the kernel). Returns whether a signal was
/// sent.
pub fn fence(pid: u32) -> bool {
    let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).unwrap_or_default();
    if comm.trim_end() != "rig-io" {
        return false;
    }
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: kill(2) with a pid and a signal number.
    unsafe { libc::kill(pid, libc::SIGKILL) == 0 }
}

/// `PF_EXITING` in `/proc/<pid>/stat`'s flags: the process is on its way out (it runs no
/// more user code and makes no more system calls of its own).
const PF_EXITING: u64 = 0x4;

/// What `/proc/<pid>/stat` says of the active `rig-io` (read once frames are overdue, never
/// per frame). Another program under that pid (reused) counts as gone.
pub fn active_state(pid: Option<u32>) -> Active {
    let Some(pid) = pid else {
        return Active::Unknown;
    };
    let mut buf = [0u8; 512];
    match read_stat(pid, &mut buf) {
        Ok(Some(text)) => parse_stat(text),
        Ok(None) => Active::Gone,
        Err(_) => Active::Unknown,
    }
}

/// The stat line of `pid` in `buf`; None if there is no such process.
fn read_stat(pid: u32, buf: &mut [u8; 512]) -> std::io::Result<Option<&str>> {
    use std::io::Read as _;
    let mut path = [0u8; 32];
    let mut w = &mut path[..];
    std::io::Write::write_fmt(&mut w, format_args!("/proc/{pid}/stat"))?;
    let len = 32 - w.len();
    let path = std::str::from_utf8(&path[..len]).map_err(std::io::Error::other)?;
    let mut f = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    let n = f.read(buf)?;
    Ok(std::str::from_utf8(&buf[..n]).ok())
}

/// The state of a `/proc/<pid>/stat` line: `pid (comm) S ppid pgrp session tty tpgid flags …`.
fn parse_stat(stat: &str) -> Active {
    // The name is parenthesised and may itself hold spaces or parentheses: split at the last.
    let Some((head, rest)) = stat.rsplit_once(") ") else {
        return Active::Unknown;
    };
    if head.split_once('(').map(|(_, comm)| comm) != Some("rig-io") {
        return Active::Gone;
    }
    let mut fields = rest.split_ascii_whitespace();
    let state = fields.next().and_then(|f| f.chars().next());
    let flags = fields
        .nth(5)
        .and_then(|f| f.parse::<u64>().ok())
        .unwrap_or(0);
    if flags & PF_EXITING != 0 {
        return Active::Gone;
    }
    match state {
        Some('Z' | 'X' | 'x') => Active::Gone,
        Some('T' | 't') => Active::Stopped,
        Some('R') => Active::Runnable,
        Some(_) => Active::Blocked,
        None => Active::Unknown,
    }
}

/// After [`fence`]: waits up to `max` for `pid` to be on its way out (exiting, a zombie, or
/// gone), not for its memory to be torn down, which can take milliseconds. True if it is.
pub fn wait_exiting(pid: u32, max: std::time::Duration) -> bool {
    let end = std::time::Instant::now() + max;
    loop {
        if active_state(Some(pid)) == Active::Gone {
            return true;
        }
        if std::time::Instant::now() >= end {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_micros(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_bus::msg::Stamp;

    const MS: u64 = 1_000_000;

    fn watch(replica: u8) -> Watch {
        Watch::new(WatchParams::new(4 * MS, 100 * MS, 250 * MS, 5, replica), 0)
    }

    fn frame(seq: u64, t: u64) -> Measurement {
        Measurement {
            stamp: Stamp { seq, t_rx_ns: t },
            ..Default::default()
        }
    }

    fn beat(replica: u8, state: u8, pid: u32) -> Heartbeat {
        Heartbeat {
            process: ProcessKind::Io as u8,
            replica,
            state,
            pid,
            ..Default::default()
        }
    }

    /// Frames every period keep the standby waiting whatever waits in the port; a line left
    /// unread 2.5 periods after the last frame makes it take over from that frame, fencing
    /// the pid of the active's heartbeat.
    #[test]
    fn a_line_left_unread_for_two_and_a_half_periods_is_a_warm_takeover() {
        let mut w = watch(0);
        w.on_heartbeat(&beat(1, io_state::LINK_UP, 77), MS);
        for k in 1..50u64 {
            let t = 100 * MS + k * 4 * MS;
            w.on_measurement(&frame(k, t), t + 50_000);
            assert_eq!(w.due_ns(), t + 6 * MS);
            assert_eq!(w.check(t + 3 * MS, 19, Active::Blocked), Verdict::Wait);
            w.on_heartbeat(&beat(1, io_state::LINK_UP, 77), t);
        }
        let t = 100 * MS + 49 * 4 * MS;
        assert_eq!(w.due_ns(), t + 6 * MS);
        assert_eq!(w.check(t + 10 * MS - 1, 19, Active::Blocked), Verdict::Wait);
        assert_eq!(
            w.check(t + 10 * MS, 0, Active::Blocked),
            Verdict::Wait,
            "nothing waits: board silent"
        );
        assert_eq!(
            w.check(t + 10 * MS, 19, Active::Blocked),
            Verdict::Warm {
                last: frame(49, t),
                pid: Some(77)
            }
        );
    }

    /// A standby that has seen fewer than [`WatchParams::settle_frames`] frames (it has just started)
    /// does not take a late frame for a stall.
    #[test]
    fn a_standby_that_just_started_does_not_take_over_warm() {
        let mut w = watch(0);
        for k in 0..4u64 {
            w.on_measurement(&frame(k, k * 4 * MS), k * 4 * MS);
        }
        assert_eq!(w.check(30 * MS, 19, Active::Blocked), Verdict::Wait);
        w.on_measurement(&frame(4, 16 * MS), 16 * MS);
        assert!(matches!(
            w.check(30 * MS, 19, Active::Blocked),
            Verdict::Warm { .. }
        ));
    }

    /// Instance 1 takes over warm as soon as instance 0 would.
    #[test]
    fn instance_one_takes_over_warm_as_soon_as_instance_zero() {
        let mut w = watch(1);
        for k in 0..5 {
            w.on_measurement(&frame(5 + k, 184 * MS + k * 4 * MS), 184 * MS + k * 4 * MS);
        }
        assert_eq!(w.check(209 * MS, 19, Active::Blocked), Verdict::Wait);
        assert!(matches!(
            w.check(210 * MS, 19, Active::Blocked),
            Verdict::Warm { .. }
        ));
    }

    /// Heartbeats of this instance, or of a standby, name no active; with none for the
    /// heartbeat time-out (instance 1: twice) the standby opens the port cold.
    #[test]
    fn without_an_active_heartbeat_the_standby_opens_cold() {
        let mut w = watch(0);
        w.on_heartbeat(&beat(0, io_state::LINK_UP, 5), 10 * MS);
        w.on_heartbeat(&beat(1, io_state::STANDBY, 6), 10 * MS);
        assert_eq!(w.active_pid(), None);
        assert_eq!(w.check(99 * MS, 0, Active::Blocked), Verdict::Wait);
        assert_eq!(
            w.check(100 * MS, 0, Active::Blocked),
            Verdict::Cold { pid: None }
        );
        let mut w = watch(1);
        w.on_heartbeat(&beat(0, io_state::LINK_DOWN, 5), 10 * MS);
        assert_eq!(
            w.check(200 * MS, 0, Active::Blocked),
            Verdict::Wait,
            "an active whose link is down"
        );
        assert_eq!(
            w.check(210 * MS, 0, Active::Blocked),
            Verdict::Cold { pid: Some(5) }
        );
    }

    /// Lines waiting with no recent frame to continue from: cold, but only once even the
    /// newest frame is too old to be warm.
    #[test]
    fn lines_with_nothing_recent_to_continue_from_open_cold() {
        let mut w = watch(0);
        for k in 0..5 {
            w.on_measurement(&frame(k, k * 2 * MS), k * 2 * MS);
        }
        w.on_measurement(&frame(3, 10 * MS), 10 * MS);
        for t in [20 * MS, 40 * MS] {
            w.on_heartbeat(&beat(1, io_state::LINK_UP, 8), t);
        }
        assert!(matches!(
            w.check(20 * MS, 19, Active::Blocked),
            Verdict::Warm { .. }
        ));
        assert_eq!(
            w.check(261 * MS, 19, Active::Blocked),
            Verdict::Cold { pid: Some(8) }
        );
    }

    /// A standby that woke late (the machine stood still) gives the active as long again
    /// before its silence counts.
    #[test]
    fn a_standby_that_stood_still_gives_the_active_time_to_catch_up() {
        let mut w = watch(0);
        for k in 0..5u64 {
            w.on_measurement(&frame(k, k * 4 * MS), k * 4 * MS);
        }
        assert_eq!(w.due_ns(), 22 * MS);
        assert!(w.stood_still(6 * MS));
        assert!(!w.stood_still(MS));
        w.on_own_stall(28 * MS);
        assert_eq!(w.check(28 * MS, 60, Active::Blocked), Verdict::Wait);
        assert_eq!(w.due_ns(), 34 * MS);
        assert_eq!(w.check(34 * MS, 60, Active::Blocked), Verdict::Wait);
        assert!(w.due_ns() <= 38 * MS);
        assert_eq!(w.check(38 * MS - 1, 60, Active::Blocked), Verdict::Wait);
        assert!(matches!(
            w.check(38 * MS, 60, Active::Blocked),
            Verdict::Warm { .. }
        ));
    }

    /// Past the warm deadline with nothing waiting (a board that does not stream), the next
    /// check backs off from half a period to 100 ms: the standby never spins; a frame brings
    /// the deadline back to 2.5 periods after it.
    #[test]
    fn a_standby_with_nothing_to_do_backs_off_instead_of_spinning() {
        let mut w = watch(0);
        for k in 0..5u64 {
            w.on_measurement(&frame(k, k * 4 * MS), k * 4 * MS);
        }
        let mut now = w.due_ns();
        let mut gaps = Vec::new();
        for _ in 0..12 {
            assert_eq!(w.check(now, 0, Active::Blocked), Verdict::Wait);
            let due = w.due_ns().min(now + 1_000 * MS);
            assert!(due > now, "due {due} not after {now}: it would spin");
            gaps.push((due - now) / MS);
            now = due;
            w.on_heartbeat(&beat(1, io_state::LINK_UP, 3), now);
        }
        // 1.5 periods after the last frame, then 2 ms, 2 ms (to the 2.5-period deadline),
        // 8 ms (to the 4.5-period one), then doubling.
        assert_eq!(gaps[..4], [2, 2, 8, 16]);
        assert_eq!(*gaps.last().unwrap(), 100);
        w.on_measurement(&frame(9, now), now);
        assert_eq!(w.due_ns(), now + 6 * MS);
    }

    /// A standby that has not settled yet and sees a line waiting does not spin either.
    #[test]
    fn an_unsettled_standby_with_a_line_waiting_does_not_spin() {
        let mut w = watch(0);
        w.on_measurement(&frame(1, 0), 0);
        let now = w.due_ns();
        assert_eq!(w.check(now, 19, Active::Blocked), Verdict::Wait);
        assert!(w.due_ns() > now);
    }

    /// An active that is gone or stopped is taken over after 1.5 periods (its waiting frame
    /// answered itself), a hung one after 2.5, a runnable one (starved by the host) after 4.5.
    #[test]
    fn the_patience_follows_what_the_active_is_doing() {
        let settled = || {
            let mut w = watch(0);
            w.on_heartbeat(&beat(1, io_state::LINK_UP, 77), MS);
            for k in 1..10u64 {
                w.on_measurement(&frame(k, k * 4 * MS), k * 4 * MS);
            }
            w
        };
        let t = 9 * 4 * MS;
        for (active, after) in [
            (Active::Gone, 6 * MS),
            (Active::Stopped, 6 * MS),
            (Active::Blocked, 10 * MS),
            (Active::Unknown, 10 * MS),
            (Active::Runnable, 18 * MS),
        ] {
            let mut w = settled();
            assert_eq!(
                w.check(t + after - 1, 19, active),
                Verdict::Wait,
                "{active:?}"
            );
            assert!(
                w.due_ns() <= t + after,
                "{active:?}: the deadline would be missed"
            );
            assert!(
                matches!(w.check(t + after, 19, active), Verdict::Warm { .. }),
                "{active:?}"
            );
        }
    }

    #[test]
    fn proc_stat_lines_say_what_the_active_is_doing() {
        let line = |comm: &str, state: char, flags: u64| {
            format!("4242 ({comm}) {state} 1 4242 4242 0 -1 {flags} 120 0 0 0 5 3 0 0 -100 0")
        };
        assert_eq!(parse_stat(&line("rig-io", 'R', 4194560)), Active::Runnable);
        assert_eq!(parse_stat(&line("rig-io", 'S', 4194560)), Active::Blocked);
        assert_eq!(parse_stat(&line("rig-io", 'D', 4194560)), Active::Blocked);
        assert_eq!(parse_stat(&line("rig-io", 'T', 4194560)), Active::Stopped);
        assert_eq!(parse_stat(&line("rig-io", 'Z', 4194564)), Active::Gone);
        assert_eq!(
            parse_stat(&line("rig-io", 'R', 4194564)),
            Active::Gone,
            "exiting"
        );
        assert_eq!(
            parse_stat(&line("bash", 'R', 0)),
            Active::Gone,
            "a reused pid"
        );
        assert_eq!(
            parse_stat(&line("a) (rig-io", 'S', 0)),
            Active::Gone,
            "another name"
        );
        assert_eq!(parse_stat("garbage"), Active::Unknown);
        assert_eq!(active_state(None), Active::Unknown);
        assert_eq!(
            active_state(Some(u32::MAX)),
            Active::Gone,
            "no such process"
        );
        // This test binary is running (R) but is no rig-io.
        assert_eq!(active_state(Some(std::process::id())), Active::Gone);
    }

    /// A pid that is not a rig-io is never signalled.
    #[test]
    fn fencing_leaves_other_programs_alone() {
        assert!(!fence(std::process::id()), "the test binary is not rig-io");
        assert!(!fence(u32::MAX));
    }
}
