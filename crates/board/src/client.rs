//! A minimal PC side of the board link, for the benchmark and the tests: opens the board's
//! port like a serial device (raw 8N1 termios), writes commands, reads whole lines with a
//! timeout (`poll`, no busy waiting) and when their bytes arrived, and a deterministic answer
//! law for stream lines.
//!
//! This is not `rig-io` (which owns the real PC side); it is just enough of a PC to drive the
//! simulated board from the outside, byte for byte over the real pty.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::Path;

use rig_protocol::{LineFramer, MAX_LINE};

use crate::pty::{monotonic_ns, set_raw};

/// Opens a terminal (a pty slave, its symlink, a tty) like a serial device: read-write, not
/// as the controlling terminal, close-on-exec, in raw 8N1 mode at `baud` ([`set_raw`]).
/// `nonblocking`: reads and writes return at once instead of waiting (`O_NONBLOCK`).
pub fn open_raw(path: &Path, baud: u32, nonblocking: bool) -> io::Result<OwnedFd> {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes())
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "path contains NUL"))?;
    let mut flags = libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC;
    if nonblocking {
        flags |= libc::O_NONBLOCK;
    }
    // SAFETY: valid C string; the descriptor is checked and then owned.
    let fd = unsafe { libc::open(c.as_ptr(), flags) };
    if fd < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: a fresh descriptor we own.
    let fd = unsafe { OwnedFd::from_raw_fd(fd) };
    set_raw(fd.as_raw_fd(), baud)?;
    Ok(fd)
}

/// The PC's end of the board link.
pub struct Port {
    fd: OwnedFd,
    framer: LineFramer,
    buf: [u8; 512],
    pos: usize,
    len: usize,
    /// When the read that filled `buf` returned, ns.
    buf_t: u64,
    line: [u8; MAX_LINE],
    line_len: usize,
    /// When the read holding the current line's `$` returned, ns.
    line_start: u64,
    /// (first, last): when the reads holding the last line's `$` and its end returned, ns.
    line_times: (u64, u64),
    bytes_read: u64,
}

impl Port {
    /// Opens `path` (the pty slave or its symlink) in raw mode at `baud` ([`open_raw`]).
    pub fn open(path: &Path, baud: u32) -> io::Result<Port> {
        Ok(Port {
            fd: open_raw(path, baud, false)?,
            framer: LineFramer::new(),
            buf: [0; 512],
            pos: 0,
            len: 0,
            buf_t: 0,
            line: [0; MAX_LINE],
            line_len: 0,
            line_start: 0,
            line_times: (0, 0),
            bytes_read: 0,
        })
    }

    /// When the line [`Port::next_line`] returned last arrived: (first, last), the
    /// [`monotonic_ns`] at which the reads that brought its `$` and its terminator returned
    /// (first is 0 for a line without `$`).
    pub fn line_times(&self) -> (u64, u64) {
        self.line_times
    }

    /// Bytes read from the port so far (in lines or not).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read
    }

    /// Writes all of `bytes` (blocking).
    pub fn send(&self, mut bytes: &[u8]) -> io::Result<()> {
        while !bytes.is_empty() {
            // SAFETY: valid buffer.
            let n = unsafe { libc::write(self.fd.as_raw_fd(), bytes.as_ptr().cast(), bytes.len()) };
            if n < 0 {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(e);
            }
            bytes = &bytes[n as usize..];
        }
        Ok(())
    }

    /// The next complete line (with its terminator), waiting at most `timeout_ns`; `Ok(None)`
    /// on time-out, an error when the board side is gone (EOF / EIO).
    pub fn next_line(&mut self, timeout_ns: u64) -> io::Result<Option<&[u8]>> {
        let deadline = monotonic_ns().saturating_add(timeout_ns);
        loop {
            while self.pos < self.len {
                let b = self.buf[self.pos];
                self.pos += 1;
                if b == b'$' {
                    self.line_start = self.buf_t;
                }
                if let Some(line) = self.framer.push_byte(b) {
                    let n = line.len().min(MAX_LINE);
                    self.line[..n].copy_from_slice(&line[..n]);
                    self.line_len = n;
                    self.line_times = (self.line_start, self.buf_t);
                    self.line_start = 0;
                    return Ok(Some(&self.line[..self.line_len]));
                }
            }
            let now = monotonic_ns();
            if now >= deadline {
                return Ok(None);
            }
            let mut pfd = libc::pollfd {
                fd: self.fd.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            let ms = (deadline - now).div_ceil(1_000_000).min(i32::MAX as u64) as libc::c_int;
            // SAFETY: one valid pollfd.
            let rc = unsafe { libc::poll(&mut pfd, 1, ms) };
            if rc < 0 {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(e);
            }
            if rc == 0 {
                continue;
            }
            // SAFETY: valid buffer.
            let n = unsafe {
                libc::read(
                    self.fd.as_raw_fd(),
                    self.buf.as_mut_ptr().cast(),
                    self.buf.len(),
                )
            };
            if n < 0 {
                let e = io::Error::last_os_error();
                if matches!(
                    e.kind(),
                    io::ErrorKind::Interrupted | io::ErrorKind::WouldBlock
                ) {
                    continue;
                }
                return Err(e);
            }
            if n == 0 {
                return Err(io::Error::new(io::ErrorKind::UnexpectedEof, "board gone"));
            }
            self.buf_t = monotonic_ns();
            self.bytes_read += n as u64;
            self.pos = 0;
            self.len = n as usize;
        }
    }
}

/// A deterministic answer law on the raw counts: a PD on the hip encoder around a set point
/// that follows the potentiometer's motion (pumps a little energy in), integer arithmetic only.
/// Returns `(direction, duty)`.
#[derive(Debug, Clone, Default)]
pub struct PdLaw {
    prev_theta: Option<i32>,
    prev_phi: Option<i32>,
    /// Duty limit, percent.
    pub max_duty: i32,
}

impl PdLaw {
    /// A law with duty limit `max_duty` (percent).
    pub fn new(max_duty: u8) -> Self {
        Self {
            max_duty: i32::from(max_duty.min(100)),
            ..Default::default()
        }
    }

    /// The answer to one stream line's counts.
    pub fn answer(&mut self, theta_raw: u16, phi_raw: i32) -> (bool, u8) {
        let th = i32::from(theta_raw);
        let dth = self.prev_theta.map_or(0, |p| th - p);
        let dphi = self.prev_phi.map_or(0, |p| phi_raw.saturating_sub(p));
        self.prev_theta = Some(th);
        self.prev_phi = Some(phi_raw);
        let target = 40 * dth.clamp(-3, 3);
        let u = 2 * (target - phi_raw.clamp(-10_000, 10_000)) / 8 - 3 * dphi.clamp(-1000, 1000);
        let duty = u.abs().min(self.max_duty) as u8;
        (u >= 0, duty)
    }
}

/// Formats `$F,<duty>\r\n` (and `$I,<dir>\r\n` first when `dir` differs from `last_dir`) into
/// `out`; returns the length.
pub fn encode_answer(
    out: &mut [u8; 16],
    dir: bool,
    last_dir: &mut Option<bool>,
    duty: u8,
) -> usize {
    use rig_protocol::Command;
    let mut n = 0;
    if *last_dir != Some(dir) {
        n += Command::Direction(dir).encode(&mut out[n..]);
        *last_dir = Some(dir);
    }
    n += Command::Duty(duty.min(100)).encode(&mut out[n..]);
    n
}
