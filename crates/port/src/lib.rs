//! `rig-port`: the board's serial port, opened with `serialport` (8N1, no flow control,
//! exclusive: `TIOCEXCL` and an exclusive `flock`), then used through its raw descriptor,
//! non-blocking, with `poll(2)` deciding when to read — so no read ever blocks and nothing
//! spins.
//!
//! The same code serves a USB serial adapter and `rig-simplant`'s pseudo-terminal. Stale input
//! is thrown away at open (`tcflush(TCIFLUSH)`): a pty keeps what the board wrote while nobody
//! was reading, and those old frames must not be taken for new ones.
//!
//! Whole lines only ([`set_line_mode`]): the tty's line discipline is put in canonical mode with
//! every editing character disabled, so `poll(2)` says readable only once a line's `\n` is in,
//! and nothing but `\n` is special (no erase, kill, end-of-file, signals, flow control, echo or
//! CR/NL mapping: every other byte, NUL and `0xff` included, arrives as sent). A stream line
//! comes off a 115200-baud wire, or the simulator's paced pty, in several pieces; in raw mode
//! each piece woke `rig-io` (4-5 wake-ups a frame), now only the line's last byte does, at the
//! same moment as before, so a complete line is not held up at all. [`Port::read`] takes every
//! complete line there is (a canonical read returns one line per call).
//!
//! Two users: `rig-io` ([`Port::open`] by path when run on its own, or [`Port::adopt`] of a
//! descriptor inherited from `rig up`), and `rig up`, which opens the port first, hands a
//! duplicate to each `rig-io` it starts and keeps its own, on which it writes [`ZERO_DUTY`] the
//! moment `rig-io` dies or hangs (docs/FAULTS.md "Who owns the port"). Both descriptors share
//! one open file description, so the exclusive lock holds for as long as either is open and no
//! other program (a terminal, ModemManager) can open the port meanwhile.
//!
//! - [`lowlat`]: low latency on a real adapter (`ASYNC_LOW_LATENCY`, an FTDI adapter's
//!   `latency_timer` at 1 ms) and what sysfs says about each port, for `rig-io` after it opens
//!   a real port and for `rig ports` (docs/SERIAL.md).

pub mod lowlat;

use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::time::Duration;

use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits, TTYPort};

/// An open board port.
pub struct Port {
    port: TTYPort,
}

/// What a read found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadOutcome {
    /// `n` bytes.
    Data(usize),
    /// Nothing there right now.
    Empty,
}

impl Port {
    /// Opens `path` at `baud`, 8N1, clears stale input and makes the descriptor non-blocking.
    pub fn open(path: &str, baud: u32) -> Result<Port, String> {
        let port = serialport::new(path, baud)
            .data_bits(DataBits::Eight)
            .parity(Parity::None)
            .stop_bits(StopBits::One)
            .flow_control(FlowControl::None)
            .timeout(Duration::from_millis(10))
            .open_native()
            .map_err(|e| format!("cannot open {path} at {baud} baud: {e}"))?;
        set_line_mode(port.as_raw_fd())
            .map_err(|e| format!("cannot set line mode on {path}: {e}"))?;
        port.clear(ClearBuffer::Input)
            .map_err(|e| format!("cannot flush {path}: {e}"))?;
        set_nonblocking(port.as_raw_fd())
            .map_err(|e| format!("cannot make {path} non-blocking: {e}"))?;
        Ok(Port { port })
    }

    /// Takes over `fd`, a descriptor of an open serial port (inherited from `rig up`), and
    /// configures it like [`Port::open`]: `baud`, 8N1, no flow control, stale input dropped,
    /// non-blocking. `name` is for messages. The descriptor is closed when the port is dropped.
    ///
    /// # Safety
    /// `fd` must be an open descriptor that nothing else in this process uses or closes.
    pub unsafe fn adopt(fd: RawFd, name: &str, baud: u32) -> Result<Port, String> {
        // SAFETY: the caller hands over `fd`; TTYPort closes it on drop.
        let mut port = unsafe { <TTYPort as std::os::fd::FromRawFd>::from_raw_fd(fd) };
        let e =
            |what: &str, err: serialport::Error| format!("{name} (descriptor {fd}): {what}: {err}");
        port.set_baud_rate(baud)
            .map_err(|err| e("baud rate", err))?;
        port.set_data_bits(DataBits::Eight)
            .map_err(|err| e("data bits", err))?;
        port.set_parity(Parity::None)
            .map_err(|err| e("parity", err))?;
        port.set_stop_bits(StopBits::One)
            .map_err(|err| e("stop bits", err))?;
        port.set_flow_control(FlowControl::None)
            .map_err(|err| e("flow control", err))?;
        set_line_mode(fd).map_err(|err| format!("{name}: cannot set line mode: {err}"))?;
        port.clear(ClearBuffer::Input)
            .map_err(|err| e("flush", err))?;
        set_nonblocking(fd).map_err(|err| format!("{name}: cannot make it non-blocking: {err}"))?;
        Ok(Port { port })
    }

    /// Takes over `fd` from a `rig-io` that stopped working it (a hot standby's takeover,
    /// docs/STANDBY.md): the descriptor shares its open file description with the one the old
    /// `rig-io` configured, so nothing is set again and, unlike [`Port::adopt`], the input is
    /// *not* flushed: the frame waiting there is the next one to answer.
    ///
    /// # Safety
    /// As [`Port::adopt`].
    pub unsafe fn take_over(fd: RawFd, name: &str) -> Result<Port, String> {
        // SAFETY: the caller hands over `fd`; TTYPort closes it on drop.
        let port = unsafe { <TTYPort as std::os::fd::FromRawFd>::from_raw_fd(fd) };
        set_nonblocking(fd).map_err(|err| format!("{name}: cannot make it non-blocking: {err}"))?;
        Ok(Port { port })
    }

    /// Whether the other side is gone (`POLLHUP`/`POLLERR`: a pty whose simulator exited, a
    /// pulled USB adapter). Never reads: the bytes are `rig-io`'s.
    pub fn hung_up(&self) -> bool {
        fd_hung_up(self.fd())
    }

    /// Whether the port is the slave side of a Unix98 pseudo-terminal (character device, major
    /// 136–143): the simulated board's, never a real adapter's (ttyUSB 188, ttyACM 166,
    /// ttyS 4). For refusing settings meant only for the simulator.
    pub fn is_pseudo_terminal(&self) -> bool {
        is_pseudo_terminal_fd(self.fd())
    }

    /// The descriptor, for poll(2).
    pub fn fd(&self) -> RawFd {
        self.port.as_raw_fd()
    }

    /// Non-blocking: every complete line there is, as far as `buf` holds them (a canonical read
    /// returns one line per call, so this reads until nothing is left or `buf` is full: frames
    /// that queued up still arrive in one call, which is how `rig-io` tells a stall). EOF and
    /// errors (EIO when a pty's other side closed, ENODEV / EIO when a USB adapter is pulled)
    /// are `Err`: the port is gone (after lines read in the same call, at the next call).
    pub fn read(&self, buf: &mut [u8]) -> io::Result<ReadOutcome> {
        let mut n = 0;
        while n < buf.len() {
            match self.read_once(&mut buf[n..]) {
                Ok(ReadOutcome::Data(k)) => n += k,
                Ok(ReadOutcome::Empty) => break,
                Err(e) if n == 0 => return Err(e),
                Err(_) => break,
            }
        }
        Ok(if n > 0 {
            ReadOutcome::Data(n)
        } else {
            ReadOutcome::Empty
        })
    }

    fn read_once(&self, buf: &mut [u8]) -> io::Result<ReadOutcome> {
        loop {
            // SAFETY: `buf` is valid for writes of its length; the fd is owned by `self.port`.
            let n = unsafe { libc::read(self.fd(), buf.as_mut_ptr().cast(), buf.len()) };
            if n > 0 {
                return Ok(ReadOutcome::Data(n as usize));
            }
            if n == 0 {
                return Err(io::Error::new(io::ErrorKind::UnexpectedEof, "end of file"));
            }
            let e = io::Error::last_os_error();
            match e.kind() {
                io::ErrorKind::Interrupted => continue,
                io::ErrorKind::WouldBlock => return Ok(ReadOutcome::Empty),
                _ => return Err(e),
            }
        }
    }

    /// Writes all of `bytes` without blocking. A short write (output buffer full: nobody is
    /// taking bytes off the wire) is an error like any other: the caller treats the port as
    /// gone rather than wait or spin.
    pub fn write_all(&self, bytes: &[u8]) -> io::Result<()> {
        let mut rest = bytes;
        while !rest.is_empty() {
            // SAFETY: `rest` is valid for reads of its length; the fd is owned by `self.port`.
            let n = unsafe { libc::write(self.fd(), rest.as_ptr().cast(), rest.len()) };
            if n > 0 {
                rest = &rest[(n as usize).min(rest.len())..];
                continue;
            }
            let e = if n == 0 {
                io::Error::new(io::ErrorKind::WriteZero, "wrote nothing")
            } else {
                io::Error::last_os_error()
            };
            if e.kind() == io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        Ok(())
    }
}

/// The board's zero-duty command, `$F,0` (docs/PROTOCOL.md "PC → board"): what `rig up`
/// writes on its own descriptor when `rig-io` is lost. `rig-io`'s tests check that its
/// protocol encoder gives the same bytes.
pub const ZERO_DUTY: &[u8] = b"$F,0\r\n";

/// Canonical input with nothing special but `\n`: see the crate docs. Output and the line
/// settings (baud, 8N1, no flow control) stay as they are (raw). A NUL control character is
/// `_POSIX_VDISABLE` on Linux: the line discipline then never matches it, NUL bytes included.
pub fn set_line_mode(fd: RawFd) -> io::Result<()> {
    // SAFETY: tcgetattr/tcsetattr on a descriptor the caller owns, into a zeroed termios.
    let mut t: libc::termios = unsafe { core::mem::zeroed() };
    if unsafe { libc::tcgetattr(fd, &mut t) } != 0 {
        return Err(io::Error::last_os_error());
    }
    t.c_lflag |= libc::ICANON;
    t.c_lflag &= !(libc::ECHO
        | libc::ECHOE
        | libc::ECHOK
        | libc::ECHONL
        | libc::ECHOCTL
        | libc::ECHOPRT
        | libc::ECHOKE
        | libc::ISIG
        | libc::IEXTEN
        | libc::EXTPROC);
    t.c_iflag &= !(libc::ICRNL
        | libc::INLCR
        | libc::IGNCR
        | libc::IXON
        | libc::IXOFF
        | libc::IXANY
        | libc::ISTRIP
        | libc::IUCLC
        | libc::IUTF8
        | libc::INPCK
        | libc::PARMRK
        | libc::BRKINT);
    for c in [
        libc::VINTR,
        libc::VQUIT,
        libc::VERASE,
        libc::VKILL,
        libc::VEOF,
        libc::VEOL,
        libc::VEOL2,
        libc::VSTART,
        libc::VSTOP,
        libc::VSUSP,
        libc::VREPRINT,
        libc::VDISCARD,
        libc::VWERASE,
        libc::VLNEXT,
    ] {
        t.c_cc[c] = 0;
    }
    // SAFETY: as above, with the termios read from the same descriptor.
    if unsafe { libc::tcsetattr(fd, libc::TCSANOW, &t) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

fn set_nonblocking(fd: RawFd) -> io::Result<()> {
    // SAFETY: F_GETFL/F_SETFL on a descriptor the caller owns.
    let ok = unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        flags != -1 && libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) != -1
    };
    if ok {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Serial ports the system knows (sysfs, then the `serialport` crate; no libudev), one line
/// each as `rig ports` prints them.
pub fn list_ports() -> Result<Vec<String>, String> {
    let sys = std::path::Path::new(lowlat::SYS);
    Ok(lowlat::render(sys, &lowlat::all_ports(sys)))
}

/// See [`Port::is_pseudo_terminal`].
pub fn is_pseudo_terminal_fd(fd: RawFd) -> bool {
    // SAFETY: fstat on a descriptor into a zeroed stat buffer.
    let mut st: libc::stat = unsafe { core::mem::zeroed() };
    if unsafe { libc::fstat(fd, &mut st) } != 0 {
        return false;
    }
    is_pty_slave(&st)
}

/// Whether `path` (links followed) is a pseudo-terminal's slave; None if it cannot be looked
/// at (not there yet).
pub fn is_pseudo_terminal_path(path: &str) -> Option<bool> {
    use std::os::unix::fs::{FileTypeExt, MetadataExt};
    let m = std::fs::metadata(path).ok()?;
    let major = libc::major(m.rdev());
    Some(m.file_type().is_char_device() && (136..=143).contains(&major))
}

fn is_pty_slave(st: &libc::stat) -> bool {
    st.st_mode & libc::S_IFMT == libc::S_IFCHR && (136..=143).contains(&libc::major(st.st_rdev))
}

/// Bytes of complete lines waiting in `fd`'s input (`FIONREAD`; in line mode the tty counts
/// only what a read would return). Never reads: a standby `rig-io` watches the port this way
/// while the active one owns its bytes.
pub fn pending_input(fd: RawFd) -> io::Result<usize> {
    let mut n: libc::c_int = 0;
    // SAFETY: FIONREAD writes one c_int through the pointer.
    let rc = unsafe { libc::ioctl(fd, libc::FIONREAD, &mut n) };
    if rc < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(usize::try_from(n).unwrap_or(0))
}

/// Whether `fd`'s other side is gone (see [`Port::hung_up`]), for a descriptor not yet
/// wrapped in a [`Port`].
pub fn fd_hung_up(fd: RawFd) -> bool {
    let mut p = libc::pollfd {
        fd,
        events: 0,
        revents: 0,
    };
    // SAFETY: one valid pollfd, zero timeout.
    let n = unsafe { libc::poll(&mut p, 1, 0) };
    n > 0 && p.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0
}

#[cfg(test)]
mod pty_tests {
    use super::*;
    use std::os::fd::AsRawFd;

    /// A board that stops taking bytes (the pty's other side never read): the output buffer
    /// fills, and `write_all` then fails with `WouldBlock` at once, neither blocking nor
    /// spinning, and says so (rig-io then treats the port as lost and reopens it).
    #[test]
    fn a_full_output_buffer_is_an_error_not_a_wait() {
        let (master, slave) = open_pty();
        let name = slave_name(slave);
        let port = Port::open(&name, 115_200).expect("open the pty slave");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let line = b"$F,100\r\n";
            let mut written = 0usize;
            let err = loop {
                match port.write_all(line) {
                    Ok(()) => written += line.len(),
                    Err(e) => break e,
                }
                if written > 16 << 20 {
                    panic!("16 MiB written to a pty nobody reads");
                }
            };
            let _ = tx.send((written, err.kind()));
        });
        let (written, kind) = rx
            .recv_timeout(std::time::Duration::from_secs(10))
            .expect("write_all blocked on a full output buffer");
        println!("{written} bytes went in before the buffer was full");
        assert!(written > 0);
        assert_eq!(kind, std::io::ErrorKind::WouldBlock);
        // SAFETY: closing the descriptors openpty gave us.
        unsafe {
            libc::close(slave);
            libc::close(master);
        }
    }

    fn readable(port: &Port, timeout_ms: i32) -> bool {
        let mut p = libc::pollfd {
            fd: port.fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let n = unsafe { libc::poll(&mut p, 1, timeout_ms) };
        n > 0 && p.revents & libc::POLLIN != 0
    }

    fn write_master(master: i32, bytes: &[u8]) {
        // SAFETY: `bytes` is valid for reads of its length.
        let n = unsafe { libc::write(master, bytes.as_ptr().cast(), bytes.len()) };
        assert_eq!(
            n,
            bytes.len() as isize,
            "{}",
            std::io::Error::last_os_error()
        );
    }

    fn read_all(port: &Port) -> Vec<u8> {
        let mut buf = [0u8; 256];
        match port.read(&mut buf).expect("read") {
            ReadOutcome::Data(n) => buf[..n].to_vec(),
            ReadOutcome::Empty => Vec::new(),
        }
    }

    /// Line mode: a line in pieces (as off a wire) is not readable until its `\n` is in, then
    /// it and every other complete line come in one read; the start of the next line stays
    /// for later.
    #[test]
    fn only_complete_lines_are_readable_and_come_in_one_read() {
        let (master, slave) = open_pty();
        let port = Port::open(&slave_name(slave), 115_200).expect("open the pty slave");
        for piece in [&b"$1234,10"[..], b"24,-5", b"5,0\r"] {
            write_master(master, piece);
            assert!(!readable(&port, 20), "readable after {piece:?}");
            assert_eq!(read_all(&port), b"", "a partial line was read");
        }
        write_master(master, b"\n$F,37\r\n$2000,1,2,3\r\n$F,");
        assert!(readable(&port, 1000), "a complete line is not readable");
        assert_eq!(
            read_all(&port),
            b"$1234,1024,-55,0\r\n$F,37\r\n$2000,1,2,3\r\n".to_vec()
        );
        assert!(!readable(&port, 20), "the next line's start is readable");
        write_master(master, b"0\r\n");
        assert!(readable(&port, 1000));
        assert_eq!(read_all(&port), b"$F,0\r\n".to_vec());
        // SAFETY: closing the descriptors openpty gave us.
        unsafe {
            libc::close(slave);
            libc::close(master);
        }
    }

    /// A standby's view of the port: `pending_input` counts complete lines without reading
    /// them (a partial line is not counted), and a takeover of a duplicate descriptor keeps
    /// what is waiting (an adopt would flush it).
    #[test]
    fn a_standby_sees_waiting_lines_without_reading_and_takes_them_over() {
        let (master, slave) = open_pty();
        let active = Port::open(&slave_name(slave), 115_200).expect("open the pty slave");
        // SAFETY: dup of a valid descriptor.
        let dup = unsafe { libc::dup(active.fd()) };
        assert!(dup >= 0);
        assert_eq!(pending_input(dup).expect("FIONREAD"), 0);
        write_master(master, b"$1234,1024,-55,0\r\n$12");
        assert!(readable(&active, 1000));
        assert_eq!(
            pending_input(dup).expect("FIONREAD"),
            18,
            "complete line only"
        );
        assert_eq!(
            pending_input(dup).expect("FIONREAD"),
            18,
            "FIONREAD read something"
        );
        drop(active);
        // SAFETY: `dup` is ours and used by nothing else.
        let standby = unsafe { Port::take_over(dup, "pty") }.expect("take over");
        write_master(master, b"38,1,2,3\r\n");
        assert!(readable(&standby, 1000));
        assert_eq!(
            read_all(&standby),
            b"$1234,1024,-55,0\r\n$1238,1,2,3\r\n".to_vec()
        );
        assert!(!fd_hung_up(standby.fd()));
        // SAFETY: closing the descriptors openpty gave us (the standby's dup closes on drop).
        unsafe {
            libc::close(slave);
            libc::close(master);
        }
        assert!(
            fd_hung_up(standby.fd()),
            "no hang-up seen with the board side gone"
        );
    }

    /// Line mode edits nothing: NUL, DEL, ^D, ^U, ^C, ^S, ^Q, ^V, ^W, CR and 0xff arrive as
    /// sent (none is erase, kill, end-of-file, a signal or flow control), and nothing is
    /// echoed back to the board.
    #[test]
    fn line_mode_passes_every_byte_and_echoes_nothing() {
        let (master, slave) = open_pty();
        let port = Port::open(&slave_name(slave), 115_200).expect("open the pty slave");
        let mut line: Vec<u8> = b"$1,2".to_vec();
        line.extend([
            0u8, 0x7f, 0x04, 0x15, 0x03, 0x13, 0x11, 0x16, 0x17, b'\r', 0xff, 0x80,
        ]);
        line.extend(b"x\r\n");
        write_master(master, &line);
        assert!(readable(&port, 1000));
        assert_eq!(read_all(&port), line);
        // Nothing came back on the master side (no echo).
        let mut p = libc::pollfd {
            fd: master,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let n = unsafe { libc::poll(&mut p, 1, 50) };
        assert_eq!(n, 0, "the slave echoed something to the board");
        // SAFETY: closing the descriptors openpty gave us.
        unsafe {
            libc::close(slave);
            libc::close(master);
        }
    }

    /// The slave's path (ttyname_r: the tests run in parallel, ttyname's buffer is shared).
    fn slave_name(slave: i32) -> String {
        let mut buf = [0 as libc::c_char; 128];
        // SAFETY: a buffer of the length given, for an open descriptor.
        let rc = unsafe { libc::ttyname_r(slave, buf.as_mut_ptr(), buf.len()) };
        assert_eq!(rc, 0, "ttyname_r: {rc}");
        // SAFETY: ttyname_r wrote a NUL-terminated string into `buf`.
        unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) }
            .to_string_lossy()
            .into_owned()
    }

    fn open_pty() -> (i32, i32) {
        let mut master = -1;
        let mut slave = -1;
        // SAFETY: openpty with out-pointers to two ints and no name, termios or winsize.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
        (master, slave)
    }

    #[test]
    fn a_pty_slave_is_one_and_other_character_devices_are_not() {
        let (master, slave) = open_pty();
        assert!(is_pseudo_terminal_fd(slave), "the slave side");
        let name = slave_name(slave);
        assert_eq!(is_pseudo_terminal_path(&name), Some(true), "{name}");
        // /dev/null: a character device, major 1.
        let null = std::fs::File::open("/dev/null").expect("/dev/null");
        assert!(!is_pseudo_terminal_fd(null.as_raw_fd()));
        assert_eq!(is_pseudo_terminal_path("/dev/null"), Some(false));
        assert_eq!(is_pseudo_terminal_path("/nonexistent/port"), None);
        // SAFETY: closing the two descriptors openpty gave us.
        unsafe {
            libc::close(slave);
            libc::close(master);
        }
    }
}
