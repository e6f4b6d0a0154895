//! Low latency on a real serial adapter (docs/SERIAL.md).
//!
//! An FTDI adapter (`ftdi_sio`, `/dev/ttyUSB*`) holds received bytes until 62 of them are in
//! or its `latency_timer` runs out, 16 ms by default: a 4 ms loop would see its measurements
//! arrive in bursts, late. Two ways to get it down to 1 ms, both tried after every open of a
//! real port by [`tune_for_low_latency`]:
//!
//! - `ASYNC_LOW_LATENCY` in the port's `serial_struct` flags (`TIOCGSERIAL`, then
//!   `TIOCSSERIAL`): `ftdi_sio` then sets the timer to 1 ms itself, and no privilege is needed
//!   ([`request_low_latency`]). Other drivers take the flag, ignore it (`cdc_acm`) or refuse
//!   the call (a pseudo-terminal: `ENOTTY`), all of which is fine;
//! - the timer itself, `/sys/bus/usb-serial/devices/ttyUSB0/latency_timer` (also
//!   `/sys/class/tty/ttyUSB0/device/latency_timer`), writable by root
//!   ([`ensure_latency_timer`]). Where it stays above 1 ms the warning gives the exact command
//!   that fixes it.
//!
//! An ACM device (`cdc_acm`, `/dev/ttyACM*`, e.g. an STM32 virtual COM port) has no such
//! timer: it delivers each USB packet as it comes.
//!
//! The sysfs helpers take the sysfs root (normally `/sys`, [`SYS`]) so the tests can run them
//! on a fake tree. [`list_ports`] and [`port_info`] are what `rig ports` shows.

use std::fs;
use std::io::{self, Read, Write};
use std::os::fd::RawFd;
use std::path::{Path, PathBuf};

use libc::{c_char, c_int, c_uchar, c_uint, c_ulong, c_ushort};

/// The real sysfs root.
pub const SYS: &str = "/sys";

/// `TIOCGSERIAL`: read the port's [`SerialStruct`] (include/uapi/asm-generic/ioctls.h).
pub const TIOCGSERIAL: libc::Ioctl = libc::TIOCGSERIAL;
/// `TIOCSSERIAL`: write it.
pub const TIOCSSERIAL: libc::Ioctl = libc::TIOCSSERIAL;
/// `ASYNC_LOW_LATENCY` in [`SerialStruct::flags`] (include/uapi/linux/tty_flags.h,
/// `ASYNCB_LOW_LATENCY` = 13).
pub const ASYNC_LOW_LATENCY: c_int = 1 << 13;

/// Linux `struct serial_struct` (include/uapi/linux/serial.h), field for field.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SerialStruct {
    pub type_: c_int,
    pub line: c_int,
    pub port: c_uint,
    pub irq: c_int,
    pub flags: c_int,
    pub xmit_fifo_size: c_int,
    pub custom_divisor: c_int,
    pub baud_base: c_int,
    pub close_delay: c_ushort,
    pub io_type: c_char,
    pub reserved_char: [c_char; 1],
    pub hub6: c_int,
    pub closing_wait: c_ushort,
    pub closing_wait2: c_ushort,
    pub iomem_base: *mut c_uchar,
    pub iomem_reg_shift: c_ushort,
    pub port_high: c_uint,
    pub iomap_base: c_ulong,
}

// The kernel's layout on x86_64 (pahole): 4 bytes of padding before `iomem_base`, 72 in all.
#[cfg(target_arch = "x86_64")]
const _: () = {
    assert!(core::mem::size_of::<SerialStruct>() == 72);
    assert!(core::mem::offset_of!(SerialStruct, flags) == 16);
    assert!(core::mem::offset_of!(SerialStruct, close_delay) == 32);
    assert!(core::mem::offset_of!(SerialStruct, hub6) == 36);
    assert!(core::mem::offset_of!(SerialStruct, closing_wait) == 40);
    assert!(core::mem::offset_of!(SerialStruct, iomem_base) == 48);
    assert!(core::mem::offset_of!(SerialStruct, iomem_reg_shift) == 56);
    assert!(core::mem::offset_of!(SerialStruct, port_high) == 60);
    assert!(core::mem::offset_of!(SerialStruct, iomap_base) == 64);
};

impl SerialStruct {
    /// All zero (a null `iomem_base`), to be filled by `TIOCGSERIAL`.
    pub fn zeroed() -> SerialStruct {
        // SAFETY: integers, a char array and a raw pointer: all zero is a valid value.
        unsafe { core::mem::zeroed() }
    }
}

/// What asking for `ASYNC_LOW_LATENCY` came to.
#[derive(Debug)]
pub enum LowLatency {
    /// No `TIOCGSERIAL`/`TIOCSSERIAL` here (`ENOTTY`/`EINVAL`: a pseudo-terminal, or a driver
    /// without them), or a driver that took the flag and dropped it (`cdc_acm`).
    NotSupported,
    /// The flag was already set.
    AlreadySet,
    /// Set now, and read back.
    Set,
    /// The driver said no (`EPERM`, `EIO`, ...).
    Refused(io::Error),
}

/// Sets `ASYNC_LOW_LATENCY` on the serial port `fd` if its driver takes it (read, set, read
/// back). Writes back exactly the `serial_struct` it read with one more flag, nothing else.
pub fn request_low_latency(fd: RawFd) -> LowLatency {
    let failed = |e: io::Error| match e.raw_os_error() {
        Some(libc::ENOTTY) | Some(libc::EINVAL) | Some(libc::EOPNOTSUPP) => {
            LowLatency::NotSupported
        }
        _ => LowLatency::Refused(e),
    };
    let mut ss = match get_serial(fd) {
        Ok(ss) => ss,
        Err(e) => return failed(e),
    };
    if ss.flags & ASYNC_LOW_LATENCY != 0 {
        return LowLatency::AlreadySet;
    }
    ss.flags |= ASYNC_LOW_LATENCY;
    // SAFETY: TIOCSSERIAL reads one serial_struct from a valid pointer.
    if unsafe { libc::ioctl(fd, TIOCSSERIAL, &ss as *const SerialStruct) } != 0 {
        return failed(io::Error::last_os_error());
    }
    match get_serial(fd) {
        Ok(back) if back.flags & ASYNC_LOW_LATENCY != 0 => LowLatency::Set,
        Ok(_) => LowLatency::NotSupported,
        Err(e) => failed(e),
    }
}

fn get_serial(fd: RawFd) -> io::Result<SerialStruct> {
    let mut ss = SerialStruct::zeroed();
    // SAFETY: TIOCGSERIAL writes one serial_struct through a valid pointer.
    if unsafe { libc::ioctl(fd, TIOCGSERIAL, &mut ss as *mut SerialStruct) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(ss)
}

/// A serial port as sysfs describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortInfo {
    /// The tty's name, `ttyUSB0`.
    pub name: String,
    /// `/dev/ttyUSB0`.
    pub device: PathBuf,
    /// The driver bound to the port or the nearest device above it: `ftdi_sio`, `cdc_acm`,
    /// `serial` (a PNP 8250 UART).
    pub driver: Option<String>,
    /// (idVendor, idProduct) of the USB device it is on.
    pub usb_ids: Option<(u16, u16)>,
    pub manufacturer: Option<String>,
    pub product: Option<String>,
    /// The FTDI latency timer, ms; None where the driver has none.
    pub latency_timer_ms: Option<u32>,
}

/// Longest sysfs attribute read (they are one short line; this also bounds a read of
/// anything odd that a fake or broken tree points at).
const ATTR_MAX: u64 = 4096;

fn read_attr(path: &Path) -> io::Result<String> {
    let mut s = String::new();
    fs::File::open(path)?
        .take(ATTR_MAX)
        .read_to_string(&mut s)?;
    Ok(s.trim().to_owned())
}

fn read_number(path: &Path) -> io::Result<u32> {
    let s = read_attr(path)?;
    s.parse()
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, format!("not a number: {s:?}")))
}

fn read_hex_u16(path: &Path) -> Option<u16> {
    u16::from_str_radix(&read_attr(path).ok()?, 16).ok()
}

/// `sys_root/class/tty/NAME`.
fn class_dir(sys_root: &Path, name: &str) -> PathBuf {
    sys_root.join("class").join("tty").join(name)
}

/// Where the port's `latency_timer` would be.
fn latency_timer_path(sys_root: &Path, name: &str) -> PathBuf {
    class_dir(sys_root, name)
        .join("device")
        .join("latency_timer")
}

/// The path to give in a command: the well-known `/sys/bus/usb-serial/devices/NAME/...` where
/// it exists, else the one under `class/tty`.
fn latency_timer_fix_path(sys_root: &Path, name: &str) -> PathBuf {
    let bus = sys_root
        .join("bus")
        .join("usb-serial")
        .join("devices")
        .join(name)
        .join("latency_timer");
    if bus.exists() {
        bus
    } else {
        latency_timer_path(sys_root, name)
    }
}

/// The command that sets the timer to `want_ms` (until the adapter is replugged).
pub fn latency_timer_fix(sys_root: &Path, name: &str, want_ms: u32) -> String {
    format!(
        "echo {want_ms} | sudo tee {}",
        latency_timer_fix_path(sys_root, name).display()
    )
}

/// What sysfs says about the tty `name` (`ttyUSB0`); None if it is not a tty with a device
/// behind it (a virtual console, a pseudo-terminal, nothing of that name).
pub fn port_info(sys_root: &Path, name: &str) -> Option<PortInfo> {
    if name.is_empty() || name.contains('/') {
        return None;
    }
    let dev = fs::canonicalize(class_dir(sys_root, name).join("device")).ok()?;
    if !dev.is_dir() {
        return None;
    }
    let root = fs::canonicalize(sys_root).unwrap_or_else(|_| sys_root.to_path_buf());
    // The device and the ones above it, up to (not including) the sysfs root.
    let above = || {
        dev.ancestors()
            .take_while(|d| d.starts_with(&root) && *d != root.as_path())
    };
    let driver = above().find_map(|d| {
        let target = fs::read_link(d.join("driver")).ok()?;
        // `bus/serial-base/drivers/port`: the serial core's own layer (Linux 6.5+), which
        // says nothing about the hardware; the UART driver is further up.
        let bus = target.parent()?.parent()?.file_name()?;
        if bus == "serial-base" {
            return None;
        }
        Some(target.file_name()?.to_string_lossy().into_owned())
    });
    let usb = above().find(|d| d.join("idVendor").is_file());
    let usb_ids = usb.and_then(|d| {
        Some((
            read_hex_u16(&d.join("idVendor"))?,
            read_hex_u16(&d.join("idProduct"))?,
        ))
    });
    let string = |file: &str| {
        usb.and_then(|d| read_attr(&d.join(file)).ok())
            .filter(|s| !s.is_empty())
    };
    Some(PortInfo {
        name: name.to_owned(),
        device: Path::new("/dev").join(name),
        driver,
        usb_ids,
        manufacturer: string("manufacturer"),
        product: string("product"),
        latency_timer_ms: read_number(&dev.join("latency_timer")).ok(),
    })
}

/// The serial ports under `sys_root/class/tty`: every tty with a device behind it (not the
/// virtual consoles, `tty`, `console`, `ptmx`), except 8250 `ttyS` slots that report no UART
/// (`type` 0). Sorted by name, numbers in order (`ttyUSB2` before `ttyUSB10`).
pub fn list_ports(sys_root: &Path) -> Vec<PortInfo> {
    let Ok(entries) = fs::read_dir(sys_root.join("class").join("tty")) else {
        return Vec::new();
    };
    let mut ports: Vec<PortInfo> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|name| {
            !(name.starts_with("ttyS")
                && read_attr(&class_dir(sys_root, name).join("type")).is_ok_and(|t| t == "0"))
        })
        .filter_map(|name| port_info(sys_root, &name))
        .collect();
    ports.sort_by(|a, b| name_key(&a.name).cmp(&name_key(&b.name)));
    ports
}

/// (`ttyUSB`, 10) for `ttyUSB10`.
fn name_key(name: &str) -> (&str, u64, &str) {
    let digits = name.len() - name.trim_end_matches(|c: char| c.is_ascii_digit()).len();
    let (stem, num) = name.split_at(name.len() - digits);
    (stem, num.parse().unwrap_or(0), name)
}

/// What [`ensure_latency_timer`] found or did.
#[derive(Debug)]
pub enum LatencyTimer {
    /// No `latency_timer` (not an FTDI adapter, or not a port sysfs knows).
    NoTimer,
    /// At or below what was wanted already (ms).
    AlreadyLow(u32),
    /// Lowered from `from` ms to what was wanted.
    Lowered { from: u32 },
    /// It is `ms` and could not be lowered (`err`); `fix` is the shell command that does it.
    CannotLower {
        ms: u32,
        err: io::Error,
        fix: String,
    },
}

/// Makes the `latency_timer` of the tty `name` at most `want_ms`: writes it if it is above
/// (root only, normally), and reads it back.
pub fn ensure_latency_timer(sys_root: &Path, name: &str, want_ms: u32) -> LatencyTimer {
    if name.is_empty() || name.contains('/') {
        return LatencyTimer::NoTimer;
    }
    let path = latency_timer_path(sys_root, name);
    let Ok(ms) = read_number(&path) else {
        return LatencyTimer::NoTimer;
    };
    if ms <= want_ms {
        return LatencyTimer::AlreadyLow(ms);
    }
    let cannot = |ms, err| LatencyTimer::CannotLower {
        ms,
        err,
        fix: latency_timer_fix(sys_root, name, want_ms),
    };
    // One write(2), as sysfs wants it.
    let written = fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .and_then(|mut f| f.write_all(format!("{want_ms}\n").as_bytes()));
    if let Err(e) = written {
        return cannot(ms, e);
    }
    match read_number(&path) {
        Ok(now) if now <= want_ms => LatencyTimer::Lowered { from: ms },
        Ok(now) => cannot(
            now,
            io::Error::other(format!("still {now} ms after writing {want_ms}")),
        ),
        Err(e) => cannot(ms, e),
    }
}

/// The tty name of a port path: `/dev/ttyUSB0` → `ttyUSB0`, and a link such as
/// `/dev/serial/by-id/usb-FTDI_..-if00-port0` → (followed) → `ttyUSB0`.
pub fn tty_name(path: &Path) -> Option<String> {
    let real = fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    Some(real.file_name()?.to_str()?.to_owned())
}

/// The tty name of an open descriptor (what `/proc/self/fd/N` points at: the device actually
/// open, even if `path` has been pointed elsewhere meanwhile), else of `path`.
fn tty_name_of(fd: RawFd, path: &str) -> Option<String> {
    fs::read_link(format!("/proc/self/fd/{fd}"))
        .ok()
        .filter(|p| p.starts_with("/dev"))
        .and_then(|p| tty_name(&p))
        .or_else(|| tty_name(Path::new(path)))
}

/// Called by `rig-io` after it opens (or adopts) a real port `fd` (`path` is for messages and
/// as a fallback for finding the tty): asks the driver for `ASYNC_LOW_LATENCY` and makes sure
/// an FTDI `latency_timer` is 1 ms. Never fails; returns what the operator should be told (one
/// line each, nothing when all is well or when there is nothing to tune, as on a
/// pseudo-terminal).
pub fn tune_for_low_latency(fd: RawFd, path: &str) -> Vec<String> {
    tune_in(Path::new(SYS), fd, path)
}

fn tune_in(sys_root: &Path, fd: RawFd, path: &str) -> Vec<String> {
    let asked = request_low_latency(fd);
    let timer = match tty_name_of(fd, path) {
        Some(name) => ensure_latency_timer(sys_root, &name, 1),
        None => LatencyTimer::NoTimer,
    };
    let mut warnings = Vec::new();
    match &timer {
        LatencyTimer::CannotLower { ms, err, fix } => warnings.push(format!(
            "{path}: latency_timer is {ms} ms: received bytes wait up to {ms} ms before they \
             are passed on; cannot set it to 1 ms ({err}); fix: `{fix}` (for good: the udev \
             rule in docs/SERIAL.md)"
        )),
        LatencyTimer::NoTimer | LatencyTimer::AlreadyLow(_) | LatencyTimer::Lowered { .. } => {}
    }
    // Where a timer is at 1 ms the flag does not matter; elsewhere a refusal is worth a line.
    if let LowLatency::Refused(e) = &asked {
        if matches!(timer, LatencyTimer::NoTimer) {
            warnings.push(format!(
                "{path}: the driver refused ASYNC_LOW_LATENCY (TIOCSSERIAL): {e}"
            ));
        }
    }
    warnings
}

/// Every serial port: sysfs first ([`list_ports`]), then anything the `serialport` crate finds
/// that the sysfs walk did not, with what it says.
pub fn all_ports(sys: &Path) -> Vec<PortInfo> {
    let mut ports = list_ports(sys);
    // Anything the serialport crate finds that the sysfs walk did not, with what it says.
    if let Ok(more) = serialport::available_ports() {
        for p in more {
            let name = tty_name(Path::new(&p.port_name)).unwrap_or_default();
            if ports.iter().any(|q| q.name == name) {
                continue;
            }
            let mut info = port_info(sys, &name).unwrap_or(PortInfo {
                name,
                device: p.port_name.clone().into(),
                driver: None,
                usb_ids: None,
                manufacturer: None,
                product: None,
                latency_timer_ms: None,
            });
            if let serialport::SerialPortType::UsbPort(u) = p.port_type {
                info.usb_ids.get_or_insert((u.vid, u.pid));
                if info.product.is_none() {
                    info.product = u.product;
                }
            }
            ports.push(info);
        }
    }
    ports
}

/// One line a port, columns aligned.
pub fn render(sys: &Path, ports: &[PortInfo]) -> Vec<String> {
    let rows: Vec<[String; 4]> = ports
        .iter()
        .map(|p| {
            let usb = match (p.usb_ids, &p.product) {
                (Some((v, d)), Some(product)) => format!("{v:04x}:{d:04x} {product}"),
                (Some((v, d)), None) => format!("{v:04x}:{d:04x}"),
                (None, _) => "-".into(),
            };
            let timer = match p.latency_timer_ms {
                None => "-".into(),
                Some(ms) if ms <= 1 => format!("{ms} ms"),
                Some(ms) => format!("{ms} ms (run: {})", latency_timer_fix(sys, &p.name, 1)),
            };
            [
                p.device.display().to_string(),
                p.driver.clone().unwrap_or_else(|| "-".into()),
                usb,
                format!("latency_timer {timer}"),
            ]
        })
        .collect();
    let width = |i: usize| rows.iter().map(|r| r[i].len()).max().unwrap_or(0);
    let (w0, w1, w2) = (width(0), width(1), width(2));
    rows.iter()
        .map(|[dev, driver, usb, timer]| format!("{dev:w0$}  {driver:w1$}  {usb:w2$}  {timer}"))
        .collect()
}

/// The warnings already given, so that each is printed once however often the port is
/// reopened. Owned by whoever opens the port (rig-io's `Io`), not global.
#[derive(Debug, Default)]
pub struct Warned(std::collections::HashSet<String>);

impl Warned {
    /// Of `warnings`, those not returned before.
    pub fn first_time(&mut self, warnings: Vec<String>) -> Vec<String> {
        warnings
            .into_iter()
            .filter(|w| self.0.insert(w.clone()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::{symlink, PermissionsExt};
    use std::sync::atomic::{AtomicU32, Ordering};

    /// A fake sysfs tree under the temp dir, removed on drop. Laid out like the real one:
    ///
    /// ```text
    /// devices/pci0000:00/0000:00:14.0/usb1/1-1/{idVendor,idProduct,manufacturer,product}
    /// devices/.../usb1/1-1/1-1:1.0/ttyUSB0/latency_timer
    /// devices/.../usb1/1-1/1-1:1.0/ttyUSB0/driver -> bus/usb-serial/drivers/ftdi_sio
    /// devices/.../usb1/1-1/1-1:1.0/ttyUSB0/tty/ttyUSB0/device -> ../../../ttyUSB0
    /// devices/.../usb1/1-2/{idVendor,idProduct}, 1-2:1.0/{driver -> bus/usb/drivers/cdc_acm}
    /// devices/.../usb1/1-2/1-2:1.0/tty/ttyACM0/device -> ../../../1-2:1.0
    /// devices/virtual/tty/tty0 (no device link)
    /// class/tty/NAME -> ../../devices/.../tty/NAME
    /// bus/usb-serial/devices/ttyUSB0 -> ../../../devices/.../1-1:1.0/ttyUSB0
    /// ```
    struct FakeSys {
        root: PathBuf,
    }

    const USB1: &str = "devices/pci0000:00/0000:00:14.0/usb1";

    impl FakeSys {
        fn new() -> FakeSys {
            static N: AtomicU32 = AtomicU32::new(0);
            let root = std::env::temp_dir().join(format!(
                "rig-port-fake-sys-{}-{}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            let _ = fs::remove_dir_all(&root);
            let s = FakeSys { root };
            for d in [
                "class/tty",
                "bus/usb-serial/drivers/ftdi_sio",
                "bus/usb-serial/devices",
                "bus/usb/drivers/cdc_acm",
                "devices/virtual/tty/tty0",
            ] {
                s.mkdir(d);
            }
            symlink(
                "../../devices/virtual/tty/tty0",
                s.root.join("class/tty/tty0"),
            )
            .unwrap();
            s.add_ftdi("1-1", "ttyUSB0", "16");
            // The ACM device: the tty hangs off the USB interface, which cdc_acm drives.
            let dev = format!("{USB1}/1-2");
            s.mkdir(&dev);
            s.write(&format!("{dev}/idVendor"), "0483\n");
            s.write(&format!("{dev}/idProduct"), "5740\n");
            s.write(&format!("{dev}/product"), "STM32 Virtual ComPort\n");
            let intf = format!("{dev}/1-2:1.0");
            s.add_tty(&intf, "ttyACM0");
            s.link(
                "../../../../../../bus/usb/drivers/cdc_acm",
                &format!("{intf}/driver"),
            );
            s
        }

        /// An FTDI adapter on USB port `usb` (`1-1`) as tty `name`, its timer at `timer`.
        fn add_ftdi(&self, usb: &str, name: &str, timer: &str) {
            let dev = format!("{USB1}/{usb}");
            self.mkdir(&dev);
            self.write(&format!("{dev}/idVendor"), "0403\n");
            self.write(&format!("{dev}/idProduct"), "6001\n");
            self.write(&format!("{dev}/manufacturer"), "FTDI\n");
            self.write(&format!("{dev}/product"), "FT232R USB UART\n");
            let port = format!("{dev}/{usb}:1.0/{name}");
            self.add_tty(&port, name);
            self.write(&format!("{port}/latency_timer"), &format!("{timer}\n"));
            self.link(
                "../../../../../../../bus/usb-serial/drivers/ftdi_sio",
                &format!("{port}/driver"),
            );
            self.link(
                &format!("../../../{port}"),
                &format!("bus/usb-serial/devices/{name}"),
            );
        }

        /// tty `name` under device directory `dev`: `dev/tty/name`, its `device` link back to
        /// `dev`, and `class/tty/name`, as the kernel lays them out.
        fn add_tty(&self, dev: &str, name: &str) {
            self.mkdir(&format!("{dev}/tty/{name}"));
            let last = dev.rsplit('/').next().unwrap_or(dev);
            self.link(
                &format!("../../../{last}"),
                &format!("{dev}/tty/{name}/device"),
            );
            self.link(
                &format!("../../{dev}/tty/{name}"),
                &format!("class/tty/{name}"),
            );
        }

        /// A symbolic link at `rel` (under the root) to `target`.
        fn link(&self, target: &str, rel: &str) {
            symlink(target, self.root.join(rel)).unwrap();
        }

        fn mkdir(&self, rel: &str) {
            fs::create_dir_all(self.root.join(rel)).unwrap();
        }

        fn write(&self, rel: &str, text: &str) {
            fs::write(self.root.join(rel), text).unwrap();
        }

        fn timer(&self, name: &str) -> PathBuf {
            self.root
                .join(format!("bus/usb-serial/devices/{name}/latency_timer"))
        }
    }

    impl Drop for FakeSys {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.root);
        }
    }

    #[test]
    fn list_ports_finds_the_ftdi_and_the_acm_port_and_not_the_console() {
        let sys = FakeSys::new();
        let ports = list_ports(&sys.root);
        let names: Vec<&str> = ports.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["ttyACM0", "ttyUSB0"], "{ports:#?}");
        assert_eq!(
            ports[1],
            PortInfo {
                name: "ttyUSB0".into(),
                device: "/dev/ttyUSB0".into(),
                driver: Some("ftdi_sio".into()),
                usb_ids: Some((0x0403, 0x6001)),
                manufacturer: Some("FTDI".into()),
                product: Some("FT232R USB UART".into()),
                latency_timer_ms: Some(16),
            }
        );
        assert_eq!(
            ports[0],
            PortInfo {
                name: "ttyACM0".into(),
                device: "/dev/ttyACM0".into(),
                driver: Some("cdc_acm".into()),
                usb_ids: Some((0x0483, 0x5740)),
                manufacturer: None,
                product: Some("STM32 Virtual ComPort".into()),
                latency_timer_ms: None,
            }
        );
        assert_eq!(
            port_info(&sys.root, "tty0"),
            None,
            "a console has no device"
        );
        assert_eq!(port_info(&sys.root, "ttyUSB7"), None);
        assert_eq!(port_info(&sys.root, "../ttyUSB0"), None);
    }

    #[test]
    fn ports_sort_by_number_and_8250_slots_without_a_uart_are_left_out() {
        let sys = FakeSys::new();
        sys.add_ftdi("1-3", "ttyUSB10", "16");
        sys.add_ftdi("1-4", "ttyUSB2", "1");
        // Linux 6.5+: the tty hangs off a serial-base port (driver `port`) under a
        // serial-base controller (`ctrl`) under the PNP UART (driver `serial`).
        sys.mkdir("bus/pnp/drivers/serial");
        sys.mkdir("bus/serial-base/drivers/port");
        for (i, ty) in [(0, "4"), (1, "0")] {
            let name = format!("ttyS{i}");
            let pnp = format!("devices/pnp0/00:0{i}");
            let port = format!("{pnp}/00:0{i}:0/00:0{i}:0.0");
            sys.add_tty(&port, &name);
            sys.write(&format!("{port}/tty/{name}/type"), &format!("{ty}\n"));
            sys.link("../../../bus/pnp/drivers/serial", &format!("{pnp}/driver"));
            sys.link(
                "../../../../../bus/serial-base/drivers/port",
                &format!("{port}/driver"),
            );
        }
        let ports = list_ports(&sys.root);
        let names: Vec<&str> = ports.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(
            names,
            ["ttyACM0", "ttyS0", "ttyUSB0", "ttyUSB2", "ttyUSB10"]
        );
        assert_eq!(
            ports[1].driver.as_deref(),
            Some("serial"),
            "not serial-base's `port`"
        );
        assert_eq!(ports[1].usb_ids, None);
        assert_eq!(ports[3].latency_timer_ms, Some(1));
    }

    #[test]
    fn ensure_latency_timer_lowers_16_to_1_and_leaves_1_alone() {
        let sys = FakeSys::new();
        match ensure_latency_timer(&sys.root, "ttyUSB0", 1) {
            LatencyTimer::Lowered { from: 16 } => {}
            other => panic!("{other:?}"),
        }
        assert_eq!(
            fs::read_to_string(sys.timer("ttyUSB0")).unwrap().trim(),
            "1"
        );
        assert_eq!(
            port_info(&sys.root, "ttyUSB0").unwrap().latency_timer_ms,
            Some(1)
        );
        match ensure_latency_timer(&sys.root, "ttyUSB0", 1) {
            LatencyTimer::AlreadyLow(1) => {}
            other => panic!("{other:?}"),
        }
        match ensure_latency_timer(&sys.root, "ttyACM0", 1) {
            LatencyTimer::NoTimer => {}
            other => panic!("{other:?}"),
        }
        match ensure_latency_timer(&sys.root, "tty0", 1) {
            LatencyTimer::NoTimer => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_timer_that_cannot_be_written_gives_the_exact_fix() {
        let sys = FakeSys::new();
        let timer = sys.timer("ttyUSB0");
        // SAFETY: geteuid has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        let want_ms = if root {
            // Root writes a 0444 file regardless; a read-only sysctl it cannot write (the
            // kernel refuses, whoever asks) stands in for the timer: 65536 "ms".
            let ro = Path::new("/proc/sys/kernel/ngroups_max");
            if !ro.is_file() {
                println!(
                    "skipped: no {} to stand in for a read-only timer",
                    ro.display()
                );
                return;
            }
            let dev = fs::canonicalize(timer.parent().unwrap()).unwrap();
            fs::remove_file(dev.join("latency_timer")).unwrap();
            symlink(ro, dev.join("latency_timer")).unwrap();
            read_number(ro).unwrap()
        } else {
            fs::set_permissions(&timer, fs::Permissions::from_mode(0o444)).unwrap();
            16
        };
        match ensure_latency_timer(&sys.root, "ttyUSB0", 1) {
            LatencyTimer::CannotLower { ms, err, fix } => {
                assert_eq!(ms, want_ms);
                let refused = [libc::EACCES, libc::EPERM, libc::EROFS];
                assert!(refused.contains(&err.raw_os_error().unwrap_or(0)), "{err}");
                assert_eq!(fix, format!("echo 1 | sudo tee {}", timer.display()));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            latency_timer_fix(&sys.root, "ttyUSB9", 1),
            format!(
                "echo 1 | sudo tee {}/class/tty/ttyUSB9/device/latency_timer",
                sys.root.display()
            ),
            "without a bus/usb-serial link: the class path"
        );
        assert_eq!(
            latency_timer_fix(&sys.root, "ttyUSB0", 1),
            format!(
                "echo 1 | sudo tee {}/bus/usb-serial/devices/ttyUSB0/latency_timer",
                sys.root.display()
            )
        );
    }

    #[test]
    fn tty_names_from_paths_and_links() {
        let sys = FakeSys::new();
        assert_eq!(
            tty_name(Path::new("/dev/ttyUSB0")).as_deref(),
            Some("ttyUSB0")
        );
        let dev = sys.root.join("dev");
        fs::create_dir_all(dev.join("serial/by-id")).unwrap();
        fs::write(dev.join("ttyUSB3"), "").unwrap();
        let link = dev.join("serial/by-id/usb-FTDI_FT232R_USB_UART_A10K5XYZ-if00-port0");
        symlink("../../ttyUSB3", &link).unwrap();
        assert_eq!(tty_name(&link).as_deref(), Some("ttyUSB3"));
    }

    #[test]
    fn the_serial_ioctls_and_flag_are_the_kernels() {
        assert_eq!(TIOCGSERIAL, 0x541E);
        assert_eq!(TIOCSSERIAL, 0x541F);
        assert_eq!(ASYNC_LOW_LATENCY, 0x2000);
    }

    /// A pseudo-terminal (what the simulator gives rig-io) has no serial_struct: that is
    /// NotSupported, and nothing to warn about.
    #[test]
    fn a_pseudo_terminal_is_not_supported_and_not_warned_about() {
        // SAFETY: the usual posix_openpt / grantpt / unlockpt / ptsname_r sequence, with a
        // buffer of the length given; the descriptors are closed at the end.
        let (master, slave, name) = unsafe {
            let master = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY);
            assert!(master >= 0, "posix_openpt: {}", io::Error::last_os_error());
            assert_eq!(libc::grantpt(master), 0);
            assert_eq!(libc::unlockpt(master), 0);
            let mut buf = [0 as c_char; 128];
            assert_eq!(libc::ptsname_r(master, buf.as_mut_ptr(), buf.len()), 0);
            let name = std::ffi::CStr::from_ptr(buf.as_ptr()).to_owned();
            let slave = libc::open(name.as_ptr(), libc::O_RDWR | libc::O_NOCTTY);
            assert!(slave >= 0, "open {name:?}: {}", io::Error::last_os_error());
            (master, slave, name.into_string().unwrap())
        };
        assert!(crate::is_pseudo_terminal_fd(slave));
        match request_low_latency(slave) {
            LowLatency::NotSupported => {}
            other => panic!("{name}: {other:?}"),
        }
        let sys = FakeSys::new();
        assert_eq!(tune_in(&sys.root, slave, &name), Vec::<String>::new());
        assert_eq!(tune_for_low_latency(slave, &name), Vec::<String>::new());
        // SAFETY: closing the two descriptors opened above.
        unsafe {
            libc::close(slave);
            libc::close(master);
        }
    }

    #[test]
    fn each_warning_is_passed_on_once() {
        let a = "rig-port test: warning a".to_string();
        let b = "rig-port test: warning b".to_string();
        let mut warned = Warned::default();
        assert_eq!(warned.first_time(vec![a.clone()]), vec![a.clone()]);
        assert_eq!(
            warned.first_time(vec![a.clone(), b.clone()]),
            vec![b.clone()]
        );
        assert_eq!(warned.first_time(vec![a, b]), Vec::<String>::new());
    }

    #[test]
    fn one_aligned_line_a_port_with_the_fix_when_the_timer_is_high() {
        let port = |name: &str, driver: &str, ids, product: Option<&str>, timer| PortInfo {
            name: name.into(),
            device: Path::new("/dev").join(name),
            driver: Some(driver.into()),
            usb_ids: ids,
            manufacturer: None,
            product: product.map(Into::into),
            latency_timer_ms: timer,
        };
        // No bus/usb-serial there: the fix names the class path, whatever this machine has.
        let lines = render(
            Path::new("/nonexistent/sys"),
            &[
                port("ttyACM0", "cdc_acm", Some((0x0483, 0x5740)), None, None),
                port("ttyS0", "serial", None, None, None),
                port(
                    "ttyUSB0",
                    "ftdi_sio",
                    Some((0x0403, 0x6001)),
                    Some("FT232R USB UART"),
                    Some(16),
                ),
                port("ttyUSB1", "ftdi_sio", Some((0x0403, 0x6001)), None, Some(1)),
            ],
        );
        assert_eq!(
            lines,
            [
                "/dev/ttyACM0  cdc_acm   0483:5740                  latency_timer -",
                "/dev/ttyS0    serial    -                          latency_timer -",
                "/dev/ttyUSB0  ftdi_sio  0403:6001 FT232R USB UART  latency_timer 16 ms (run: \
                 echo 1 | sudo tee /nonexistent/sys/class/tty/ttyUSB0/device/latency_timer)",
                "/dev/ttyUSB1  ftdi_sio  0403:6001                  latency_timer 1 ms",
            ]
        );
    }
}
