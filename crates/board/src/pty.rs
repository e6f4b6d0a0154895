//! The simulated board's serial port: a pseudo-terminal, and the wire's timing.
//!
//! `rig-io` opens a serial device; for the simulator that device is the slave side of a
//! pseudo-terminal whose master side [`Pty`] holds. The slave is put in raw 8N1 mode at the
//! configured baud (cosmetic on a pty, but an honest `stty` readout), its path is printed by
//! the caller and published through a stable symlink (e.g. `/tmp/rig-<instance>/board`), which
//! is replaced if stale and removed on drop. The simulator keeps its own slave descriptor
//! open, so the PC side can close and reopen the port without the master seeing EIO/HUP.
//!
//! A pty moves bytes instantly, a UART does not: [`Pacer`] is the wire's clock. It says when
//! each outgoing byte may be written (no byte before the moment its last bit would have left
//! the wire, 10 bit times per byte) and when each incoming byte counts as arrived (no faster
//! than the wire would deliver them). It is pure arithmetic on CLOCK_MONOTONIC nanoseconds and
//! unit-tested; the syscalls (`posix_openpt`, termios, `ppoll`, `clock_nanosleep`) live in the
//! thin [`Pty`] wrapper and the free functions below. Nothing here busy-waits.

use std::ffi::CStr;
use std::fs;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};

/// Bits per byte on the wire: start, 8 data, stop.
pub const BITS_PER_BYTE: u64 = 10;

/// Default number of bytes written to the pty at once (see [`Pacer`]).
pub const DEFAULT_MAX_BURST: usize = 8;

const NS_PER_S: u128 = 1_000_000_000;

// ---------------------------------------------------------------------------------------------
// Pacer: pure timing
// ---------------------------------------------------------------------------------------------

/// One direction of the wire: bytes counted from a base time at which the wire went busy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Lane {
    base_ns: u64,
    bytes: u64,
}

/// The wire's clock for both directions of one UART link.
///
/// Outgoing (board → PC): bytes enter the virtual UART when queued; the wire starts a byte as
/// soon as it is free, so byte *k* after the wire went busy at `t0` leaves at
/// `t0 + k · 10 / baud`. A byte may be written to the pty no earlier than that. To keep wake-ups
/// few, bytes are written in bursts of up to `max_burst`, each burst when its *last* byte is
/// due; a burst always ends after a `$` or a `\n`, so the first and the last byte of every line
/// are written exactly at their wire time (the inner bytes are held a little longer, never
/// released early).
///
/// Incoming (PC → board): bytes read from the pty are staged; byte *k* after the wire went busy
/// at `t0` arrives at `t0 + k · 10 / baud`. So a command's last byte arrives at least its wire
/// time after its first. The loop needs waking only when a `\n` (or `max_burst` bytes) is due.
///
/// Times are exact (`base + n · 10⁹ · 10 / baud` in integer ns from the burst's base, no drift).
#[derive(Debug, Clone)]
pub struct Pacer {
    baud: u32,
    max_burst: usize,
    tx: Lane,
    rx: Lane,
}

impl Pacer {
    /// A pacer for `baud` (0 is taken as 1) writing at most `max_burst` (at least 1) bytes at
    /// once.
    pub fn new(baud: u32, max_burst: usize) -> Self {
        Self {
            baud: baud.max(1),
            max_burst: max_burst.max(1),
            tx: Lane {
                base_ns: 0,
                bytes: 0,
            },
            rx: Lane {
                base_ns: 0,
                bytes: 0,
            },
        }
    }

    /// The baud rate.
    pub fn baud(&self) -> u32 {
        self.baud
    }

    /// The wire time of `n` bytes, in ns (rounded down).
    pub fn wire_time_ns(&self, n: u64) -> u64 {
        let t = u128::from(n) * u128::from(BITS_PER_BYTE) * NS_PER_S / u128::from(self.baud);
        t.min(u128::from(u64::MAX)) as u64
    }

    /// The time one byte takes on the wire, in ns (fractional).
    pub fn byte_time_ns(&self) -> f64 {
        (BITS_PER_BYTE as f64) * 1e9 / f64::from(self.baud)
    }

    /// Completion time of the `k`-th byte after those already counted on `lane`.
    fn at(&self, lane: &Lane, k: u64) -> u64 {
        lane.base_ns
            .saturating_add(self.wire_time_ns(lane.bytes.saturating_add(k)))
    }

    /// Bytes whose completion time is at or before `now` (beyond those already counted).
    fn elapsed_bytes(&self, lane: &Lane, now: u64) -> u64 {
        let dt = u128::from(now.saturating_sub(lane.base_ns));
        let n = dt * u128::from(self.baud) / (u128::from(BITS_PER_BYTE) * NS_PER_S);
        (n.min(u128::from(u64::MAX)) as u64).saturating_sub(lane.bytes)
    }

    /// Size of the next burst of `pending`: up to `max_burst` bytes, ending after the first
    /// line end (`\n`), or, when `split_at_dollar`, after the first `$`.
    fn burst_len(&self, pending: &[u8], split_at_dollar: bool) -> usize {
        let limit = pending.len().min(self.max_burst);
        pending[..limit]
            .iter()
            .position(|&b| b == b'\n' || (split_at_dollar && b == b'$'))
            .map_or(limit, |i| i + 1)
    }

    /// How many of `pending` may be taken at `now`: 0 until the next burst is due, then every
    /// byte that is due.
    fn due(&self, lane: &Lane, now: u64, pending: &[u8], split_at_dollar: bool) -> usize {
        let m = self.burst_len(pending, split_at_dollar);
        if m == 0 || now < self.at(lane, m as u64) {
            return 0;
        }
        let k = self.elapsed_bytes(lane, now).min(pending.len() as u64) as usize;
        k.max(m)
    }

    fn restart_if_idle(lane: &mut Lane, idle: bool, at_ns: u64, busy_until: u64) {
        if idle && at_ns > busy_until {
            *lane = Lane {
                base_ns: at_ns,
                bytes: 0,
            };
        }
    }

    // --- outgoing ---

    /// Bytes were queued for output at `at_ns`; `queue_was_empty` tells whether the outgoing
    /// queue was empty just before (then the wire starts afresh at `at_ns` if it was idle).
    pub fn tx_enqueued(&mut self, at_ns: u64, queue_was_empty: bool) {
        let busy_until = self.at(&self.tx, 0);
        Self::restart_if_idle(&mut self.tx, queue_was_empty, at_ns, busy_until);
    }

    /// How many bytes from the front of `pending` may be written now.
    pub fn tx_due(&self, now_ns: u64, pending: &[u8]) -> usize {
        self.due(&self.tx, now_ns, pending, true)
    }

    /// When the next burst of `pending` becomes writable (`None` when nothing is pending).
    pub fn tx_next_at(&self, pending: &[u8]) -> Option<u64> {
        let m = self.burst_len(pending, true);
        (m > 0).then(|| self.at(&self.tx, m as u64))
    }

    /// `n` bytes were written.
    pub fn tx_written(&mut self, n: usize) {
        self.tx.bytes = self.tx.bytes.saturating_add(n as u64);
    }

    /// The time at which the last written byte left the wire.
    pub fn tx_busy_until(&self) -> u64 {
        self.at(&self.tx, 0)
    }

    // --- incoming ---

    /// Bytes were read from the pty at `now_ns`; `staged_before` is how many were still staged
    /// (not yet taken by the board) just before.
    pub fn rx_received(&mut self, now_ns: u64, staged_before: usize) {
        let busy_until = self.at(&self.rx, 0);
        Self::restart_if_idle(&mut self.rx, staged_before == 0, now_ns, busy_until);
    }

    /// How many staged bytes the board may take at `now`.
    pub fn rx_due(&self, now_ns: u64, staged: &[u8]) -> usize {
        self.due(&self.rx, now_ns, staged, false)
    }

    /// When the `k`-th next staged byte (1-based) arrives.
    pub fn rx_arrival_ns(&self, k: usize) -> u64 {
        self.at(&self.rx, k as u64)
    }

    /// When the next burst of `staged` is due (`None` when nothing is staged).
    pub fn rx_next_at(&self, staged: &[u8]) -> Option<u64> {
        let m = self.burst_len(staged, false);
        (m > 0).then(|| self.at(&self.rx, m as u64))
    }

    /// `n` staged bytes were taken by the board.
    pub fn rx_taken(&mut self, n: usize) {
        self.rx.bytes = self.rx.bytes.saturating_add(n as u64);
    }
}

// ---------------------------------------------------------------------------------------------
// Clock and waiting
// ---------------------------------------------------------------------------------------------

/// CLOCK_MONOTONIC, in ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

fn timespec_from_ns(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute; EINTR resumes).
pub fn sleep_until(deadline_ns: u64) {
    let ts = timespec_from_ns(deadline_ns);
    loop {
        // SAFETY: valid timespec pointer; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Asks for fine timer slack on the calling thread (best effort), so that `ppoll` timeouts of a
/// few tens of µs are honoured closely. Returns whether the kernel accepted.
pub fn set_timer_slack_ns(ns: u64) -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes an unsigned long and affects only this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns as libc::c_ulong, 0, 0, 0) == 0 }
}

/// What [`Pty::wait`] or [`wait_any`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Ready {
    /// The master has bytes to read.
    pub readable: bool,
    /// The master can take bytes.
    pub writable: bool,
    /// The extra descriptor of [`wait_any`] is readable.
    pub woken: bool,
}

// ---------------------------------------------------------------------------------------------
// Pty
// ---------------------------------------------------------------------------------------------

fn cvt(rc: libc::c_int) -> io::Result<libc::c_int> {
    if rc == -1 {
        Err(io::Error::last_os_error())
    } else {
        Ok(rc)
    }
}

/// The termios speed constant for `baud`, if Linux has one.
fn speed_constant(baud: u32) -> Option<libc::speed_t> {
    Some(match baud {
        9600 => libc::B9600,
        19200 => libc::B19200,
        38400 => libc::B38400,
        57600 => libc::B57600,
        115200 => libc::B115200,
        230400 => libc::B230400,
        460800 => libc::B460800,
        500000 => libc::B500000,
        576000 => libc::B576000,
        921600 => libc::B921600,
        1000000 => libc::B1000000,
        1152000 => libc::B1152000,
        1500000 => libc::B1500000,
        2000000 => libc::B2000000,
        2500000 => libc::B2500000,
        3000000 => libc::B3000000,
        3500000 => libc::B3500000,
        4000000 => libc::B4000000,
        _ => return None,
    })
}

/// Puts `fd` in raw 8N1 mode (no echo, no line editing, no translation) at `baud`. Returns
/// whether the speed could be set (only rates with a termios constant can).
pub fn set_raw(fd: RawFd, baud: u32) -> io::Result<bool> {
    // SAFETY: termios is plain old data; zeroed is a valid value to be overwritten.
    let mut t: libc::termios = unsafe { std::mem::zeroed() };
    // SAFETY: `fd` is a terminal descriptor owned by the caller; `t` is a valid out-pointer.
    cvt(unsafe { libc::tcgetattr(fd, &mut t) })?;
    // SAFETY: `t` is a valid termios.
    unsafe { libc::cfmakeraw(&mut t) };
    t.c_cflag &= !(libc::CSIZE | libc::PARENB | libc::CSTOPB | libc::CRTSCTS);
    t.c_cflag |= libc::CS8 | libc::CREAD | libc::CLOCAL;
    t.c_cc[libc::VMIN] = 1;
    t.c_cc[libc::VTIME] = 0;
    let speed = speed_constant(baud);
    if let Some(s) = speed {
        // SAFETY: `t` is a valid termios; `s` is a valid speed constant.
        unsafe {
            libc::cfsetispeed(&mut t, s);
            libc::cfsetospeed(&mut t, s);
        }
    }
    // SAFETY: as above.
    cvt(unsafe { libc::tcsetattr(fd, libc::TCSANOW, &t) })?;
    Ok(speed.is_some())
}

/// Points `link` at `target`, replacing whatever file or stale symlink was there (atomically,
/// through a temporary link renamed over it). Creates the parent directory.
fn install_link(target: &Path, link: &Path) -> io::Result<()> {
    if let Some(parent) = link.parent() {
        if !parent.as_os_str().is_empty() {
            fs::create_dir_all(parent)?;
        }
    }
    let name = link
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "link path has no file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    let tmp = link.with_file_name(tmp_name);
    let _ = fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    fs::rename(&tmp, link).inspect_err(|_| {
        let _ = fs::remove_file(&tmp);
    })
}

/// The master side of the simulated board's pseudo-terminal (and a held slave descriptor).
#[derive(Debug)]
pub struct Pty {
    master: OwnedFd,
    /// Held open so that the master never sees HUP/EIO while the PC side reopens the port.
    _slave: OwnedFd,
    slave_path: PathBuf,
    link: Option<PathBuf>,
    baud: u32,
    speed_set: bool,
}

impl Pty {
    /// Opens a pty pair: slave in raw 8N1 mode at `baud`, master non-blocking, both
    /// close-on-exec. If `link` is given, a symlink there points at the slave (replacing a
    /// stale one) and is removed on drop.
    pub fn open(baud: u32, link: Option<&Path>) -> io::Result<Pty> {
        // SAFETY: posix_openpt returns a new descriptor or -1.
        let m =
            cvt(unsafe { libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC) })?;
        // SAFETY: `m` is a fresh descriptor we own.
        let master = unsafe { OwnedFd::from_raw_fd(m) };
        // SAFETY: `m` is a pty master.
        cvt(unsafe { libc::grantpt(m) })?;
        // SAFETY: as above.
        cvt(unsafe { libc::unlockpt(m) })?;
        let mut name = [0 as libc::c_char; 128];
        // SAFETY: `name` is a writable buffer of the given length.
        let rc = unsafe { libc::ptsname_r(m, name.as_mut_ptr(), name.len()) };
        if rc != 0 {
            return Err(io::Error::from_raw_os_error(rc));
        }
        // SAFETY: ptsname_r succeeded, so `name` holds a NUL-terminated string.
        let cname = unsafe { CStr::from_ptr(name.as_ptr()) };
        let slave_path = PathBuf::from(std::ffi::OsStr::from_bytes(cname.to_bytes()));
        // SAFETY: `cname` is a valid C string path.
        let s = cvt(unsafe {
            libc::open(
                cname.as_ptr(),
                libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC,
            )
        })?;
        // SAFETY: `s` is a fresh descriptor we own.
        let slave = unsafe { OwnedFd::from_raw_fd(s) };
        let speed_set = set_raw(s, baud)?;
        // SAFETY: F_GETFL/F_SETFL on a descriptor we own.
        let flags = cvt(unsafe { libc::fcntl(m, libc::F_GETFL) })?;
        // SAFETY: as above.
        cvt(unsafe { libc::fcntl(m, libc::F_SETFL, flags | libc::O_NONBLOCK) })?;
        let mut pty = Pty {
            master,
            _slave: slave,
            slave_path,
            link: None,
            baud,
            speed_set,
        };
        if let Some(link) = link {
            install_link(&pty.slave_path, link)?;
            pty.link = Some(link.to_path_buf());
        }
        Ok(pty)
    }

    /// The slave device (`/dev/pts/N`), what the PC side opens.
    pub fn slave_path(&self) -> &Path {
        &self.slave_path
    }

    /// The stable symlink to the slave, if one was asked for.
    pub fn link_path(&self) -> Option<&Path> {
        self.link.as_deref()
    }

    /// The path the PC side should open: the symlink if any, else the slave.
    pub fn port_path(&self) -> &Path {
        self.link.as_deref().unwrap_or(&self.slave_path)
    }

    /// The configured baud rate.
    pub fn baud(&self) -> u32 {
        self.baud
    }

    /// Whether the baud rate could be set on the slave's termios (a rate without a termios
    /// constant is paced correctly but not shown by `stty`).
    pub fn speed_set(&self) -> bool {
        self.speed_set
    }

    /// The master descriptor (non-blocking), for poll(2).
    pub fn master_fd(&self) -> RawFd {
        self.master.as_raw_fd()
    }

    /// Reads from the master; `ErrorKind::WouldBlock` when nothing is there. EINTR is retried.
    pub fn read(&self, buf: &mut [u8]) -> io::Result<usize> {
        // SAFETY: `buf` is valid for writes of its length.
        retry_interrupted(|| unsafe {
            libc::read(self.master_fd(), buf.as_mut_ptr().cast(), buf.len())
        })
    }

    /// Writes to the master; `ErrorKind::WouldBlock` when the pty's buffer is full. EINTR is
    /// retried.
    pub fn write(&self, buf: &[u8]) -> io::Result<usize> {
        // SAFETY: `buf` is valid for reads of its length.
        retry_interrupted(|| unsafe {
            libc::write(self.master_fd(), buf.as_ptr().cast(), buf.len())
        })
    }

    /// Waits with `ppoll` until the master is readable (if `want_read`), writable (if
    /// `want_write`), or CLOCK_MONOTONIC reaches `deadline_ns`. A signal ends the wait early
    /// with nothing ready.
    pub fn wait(&self, want_read: bool, want_write: bool, deadline_ns: u64) -> io::Result<Ready> {
        wait_any(Some(self), want_read, want_write, None, deadline_ns)
    }
}

/// Waits with one `ppoll` until the master of `pty` (if there is one: none while the simulated
/// cable is unplugged) is readable (if `want_read`) or writable (if `want_write`), `wake_fd`
/// (if given: e.g. a bus listener's descriptor) is readable, or CLOCK_MONOTONIC reaches
/// `deadline_ns`. A signal ends the wait early with nothing ready. Never spins: with neither
/// descriptor it simply sleeps until the deadline.
pub fn wait_any(
    pty: Option<&Pty>,
    want_read: bool,
    want_write: bool,
    wake_fd: Option<RawFd>,
    deadline_ns: u64,
) -> io::Result<Ready> {
    // poll(2) ignores entries with a negative descriptor.
    let mut pfds = [
        libc::pollfd {
            fd: pty.map_or(-1, Pty::master_fd),
            events: if want_read { libc::POLLIN } else { 0 }
                | if want_write { libc::POLLOUT } else { 0 },
            revents: 0,
        },
        libc::pollfd {
            fd: wake_fd.unwrap_or(-1),
            events: libc::POLLIN,
            revents: 0,
        },
    ];
    let timeout = timespec_from_ns(deadline_ns.saturating_sub(monotonic_ns()));
    // SAFETY: two valid pollfds, a valid timeout, no signal mask change.
    let rc = unsafe { libc::ppoll(pfds.as_mut_ptr(), 2, &timeout, std::ptr::null()) };
    if rc < 0 {
        let e = io::Error::last_os_error();
        if e.kind() == io::ErrorKind::Interrupted {
            return Ok(Ready::default());
        }
        return Err(e);
    }
    let hit = |p: &libc::pollfd| p.revents & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0;
    Ok(Ready {
        readable: pfds[0].fd >= 0 && hit(&pfds[0]),
        writable: pfds[0].fd >= 0 && pfds[0].revents & libc::POLLOUT != 0,
        woken: pfds[1].fd >= 0 && hit(&pfds[1]),
    })
}

/// A read(2) or write(2) (`call`, its return value), again while a signal interrupts it: the
/// count, or the error.
fn retry_interrupted(mut call: impl FnMut() -> isize) -> io::Result<usize> {
    loop {
        let n = call();
        if n >= 0 {
            return Ok(n as usize);
        }
        let e = io::Error::last_os_error();
        if e.kind() != io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        if let Some(link) = &self.link {
            // Only remove the link if it is still ours (another instance may have replaced it).
            if fs::read_link(link).is_ok_and(|t| t == self.slave_path) {
                let _ = fs::remove_file(link);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BYTE_115200: u64 = 86_805; // 10 bits / 115200 baud = 86 805.5 ns

    #[test]
    fn wire_time_is_exact_and_drift_free() {
        let p = Pacer::new(115_200, 8);
        assert_eq!(p.wire_time_ns(1), BYTE_115200);
        assert_eq!(p.wire_time_ns(2), 173_611);
        assert_eq!(p.wire_time_ns(11_520), 1_000_000_000);
        assert!((p.byte_time_ns() - 86_805.555).abs() < 0.01);
        assert_eq!(Pacer::new(0, 0).wire_time_ns(1), 10_000_000_000);
    }

    #[test]
    fn tx_never_writes_a_byte_before_its_wire_time() {
        let line = b"$1234,2048,-896,17\r\n$B,1\r\n";
        let mut p = Pacer::new(115_200, 8);
        let t0 = 1_000_000;
        p.tx_enqueued(t0, true);
        let mut sent = 0usize;
        let mut writes = Vec::new();
        let mut now = t0;
        while sent < line.len() {
            let pending = &line[sent..];
            let next = p.tx_next_at(pending).unwrap();
            assert_eq!(p.tx_due(next - 1, pending), 0, "nothing early");
            now = now.max(next);
            let k = p.tx_due(now, pending);
            assert!(k > 0);
            // Every byte written now is due: its completion time is <= now.
            assert!(p.wire_time_ns((sent + k) as u64) + t0 <= now);
            writes.push((now, line[sent..sent + k].to_vec()));
            p.tx_written(k);
            sent += k;
        }
        // `$` goes alone, and every burst ends at a line end or after a `$`.
        assert_eq!(writes[0].1, b"$");
        assert_eq!(writes[0].0, t0 + BYTE_115200);
        for (_, w) in &writes {
            assert!(w.len() <= 8);
            assert!(!w[..w.len() - 1].contains(&b'$') && !w[..w.len() - 1].contains(&b'\n'));
        }
        // The first line's `\n` leaves exactly at its wire time.
        let lf = writes.iter().find(|(_, w)| w.ends_with(b"\n")).unwrap();
        assert_eq!(lf.0, t0 + p.wire_time_ns(20));
        // The second line's `$` right after, at its own time.
        let second = writes.iter().position(|(_, w)| w.ends_with(b"\n")).unwrap() + 1;
        assert_eq!(writes[second].1, b"$");
        assert_eq!(writes[second].0, t0 + p.wire_time_ns(21));
        assert_eq!(p.tx_busy_until(), t0 + p.wire_time_ns(line.len() as u64));
    }

    #[test]
    fn tx_late_wakeup_writes_everything_due_and_nothing_more() {
        let line = b"$1,2,3,4\r\n";
        let mut p = Pacer::new(115_200, 4);
        p.tx_enqueued(0, true);
        // Woken 5.5 bytes late: five bytes are due.
        let now = p.wire_time_ns(5) + 40_000;
        assert_eq!(p.tx_due(now, line), 5);
        p.tx_written(5);
        assert_eq!(p.tx_next_at(&line[5..]), Some(p.wire_time_ns(9)));
    }

    #[test]
    fn tx_idle_wire_restarts_at_enqueue_time_and_busy_wire_queues() {
        let mut p = Pacer::new(115_200, 8);
        p.tx_enqueued(0, true);
        p.tx_written(10);
        // Queued while the wire is still busy: no restart, bytes follow on.
        p.tx_enqueued(p.wire_time_ns(5), false);
        assert_eq!(p.tx_next_at(b"$"), Some(p.wire_time_ns(11)));
        // Queue empty and the wire idle long after: starts afresh.
        let later = 50_000_000;
        p.tx_enqueued(later, true);
        assert_eq!(p.tx_next_at(b"$"), Some(later + BYTE_115200));
        // Queue empty but the last byte is still on the wire: no restart either.
        p.tx_written(1);
        p.tx_enqueued(later + 10, true);
        assert_eq!(p.tx_next_at(b"$"), Some(later + p.wire_time_ns(2)));
    }

    #[test]
    fn rx_bytes_arrive_no_faster_than_the_wire() {
        let cmd = b"$F,37\r\n$B,1\r\n";
        let mut p = Pacer::new(115_200, 64);
        let t0 = 7_000_000;
        p.rx_received(t0, 0);
        // The first command is due when its `\n` has arrived: 7 bytes after t0.
        let first_due = t0 + p.wire_time_ns(7);
        assert_eq!(p.rx_next_at(cmd), Some(first_due));
        assert_eq!(p.rx_due(first_due - 1, cmd), 0);
        assert_eq!(p.rx_due(first_due, cmd), 7);
        for k in 1..=7 {
            assert_eq!(p.rx_arrival_ns(k), t0 + p.wire_time_ns(k as u64));
        }
        // The last byte arrives (7 - 1) byte times after the first: its wire time.
        assert!(p.rx_arrival_ns(7) - p.rx_arrival_ns(1) >= 6 * BYTE_115200);
        p.rx_taken(7);
        // More bytes read while some are staged do not restart the lane.
        p.rx_received(first_due + 1, 6);
        assert_eq!(p.rx_next_at(&cmd[7..]), Some(t0 + p.wire_time_ns(13)));
        assert_eq!(p.rx_due(u64::MAX, &cmd[7..]), 6);
    }

    #[test]
    fn rx_garbage_without_newline_drains_in_bursts() {
        let junk = [b'x'; 40];
        let mut p = Pacer::new(115_200, 16);
        p.rx_received(0, 0);
        assert_eq!(p.rx_next_at(&junk), Some(p.wire_time_ns(16)));
    }

    #[test]
    fn pty_opens_raw_links_and_unlinks() {
        let dir = std::env::temp_dir().join(format!("rig-pty-unit-{}", std::process::id()));
        let link = dir.join("board");
        // A stale link (dangling) is replaced.
        fs::create_dir_all(&dir).unwrap();
        let _ = fs::remove_file(&link);
        std::os::unix::fs::symlink("/nonexistent/stale", &link).unwrap();
        let pty = Pty::open(115_200, Some(&link)).unwrap();
        assert!(pty.speed_set());
        assert_eq!(fs::read_link(&link).unwrap(), pty.slave_path());
        assert_eq!(pty.port_path(), link.as_path());
        // Nothing to read yet: non-blocking master.
        let mut buf = [0u8; 8];
        assert_eq!(
            pty.read(&mut buf).unwrap_err().kind(),
            io::ErrorKind::WouldBlock
        );
        // A timed wait with nothing to read returns at its deadline, not before.
        let t0 = monotonic_ns();
        let r = pty.wait(true, false, t0 + 2_000_000).unwrap();
        assert!(!r.readable);
        assert!(monotonic_ns() >= t0 + 2_000_000);
        drop(pty);
        assert!(fs::symlink_metadata(&link).is_err());
        let _ = fs::remove_dir(&dir);
    }

    #[test]
    fn sleep_until_is_absolute() {
        let t0 = monotonic_ns();
        sleep_until(t0 + 1_000_000);
        assert!(monotonic_ns() >= t0 + 1_000_000);
        sleep_until(0); // in the past: returns at once
    }
}
