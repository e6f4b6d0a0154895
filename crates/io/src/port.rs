//! The serial port: opened with `serialport` (8N1, no flow control), then used through its raw
//! descriptor, non-blocking, with `poll(2)` deciding when to read — so no read ever blocks and
//! nothing spins.
//!
//! The same code serves a USB serial adapter and `rig-simplant`'s pseudo-terminal. Stale input
//! is thrown away at open (`tcflush(TCIFLUSH)`): a pty keeps what the board wrote while nobody
//! was reading, and those old frames must not be taken for new ones.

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
        port.clear(ClearBuffer::Input)
            .map_err(|e| format!("cannot flush {path}: {e}"))?;
        let fd = port.as_raw_fd();
        // SAFETY: F_GETFL/F_SETFL on a descriptor `port` owns.
        let ok = unsafe {
            let flags = libc::fcntl(fd, libc::F_GETFL);
            flags != -1 && libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) != -1
        };
        if !ok {
            return Err(format!(
                "cannot make {path} non-blocking: {}",
                io::Error::last_os_error()
            ));
        }
        Ok(Port { port })
    }

    /// The descriptor, for poll(2).
    pub fn fd(&self) -> RawFd {
        self.port.as_raw_fd()
    }

    /// One non-blocking read. EOF and errors (EIO when a pty's other side closed, ENODEV /
    /// EIO when a USB adapter is pulled) are `Err`: the port is gone.
    pub fn read(&self, buf: &mut [u8]) -> io::Result<ReadOutcome> {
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

/// Serial ports the system knows (from /sys/class/tty; no libudev), as `path (kind)` lines.
pub fn list_ports() -> Result<Vec<String>, String> {
    let ports = serialport::available_ports().map_err(|e| e.to_string())?;
    Ok(ports
        .into_iter()
        .map(|p| {
            let kind = match p.port_type {
                serialport::SerialPortType::UsbPort(u) => format!(
                    "USB {:04x}:{:04x}{}",
                    u.vid,
                    u.pid,
                    u.product.map(|s| format!(" {s}")).unwrap_or_default()
                ),
                serialport::SerialPortType::PciPort => "PCI".into(),
                serialport::SerialPortType::BluetoothPort => "Bluetooth".into(),
                serialport::SerialPortType::Unknown => "unknown".into(),
            };
            format!("{} ({kind})", p.port_name)
        })
        .collect())
}
