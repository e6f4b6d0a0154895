//! Waiting on several file descriptors (listeners, the serial port) at once with poll(2),
//! without allocating: the set lives on the stack.

use core::time::Duration;

/// Most descriptors one wait handles.
pub const MAX_FDS: usize = 8;

/// Waits until one of `fds` is readable or `timeout` passed. Returns a bit mask of the readable
/// (or hung-up / errored) entries: bit i for `fds[i]`. 0 means time-out or a signal.
pub fn wait_readable(fds: &[i32], timeout: Duration) -> u32 {
    let n = fds.len().min(MAX_FDS);
    let mut set = [libc::pollfd {
        fd: -1,
        events: 0,
        revents: 0,
    }; MAX_FDS];
    for (slot, fd) in set.iter_mut().zip(fds.iter()) {
        slot.fd = *fd;
        slot.events = libc::POLLIN;
    }
    // ppoll takes a timespec: a 300 µs deadline stays 300 µs (poll's ms would spin at 0).
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `set` holds `n` initialised pollfds; ppoll gives µs-precise time-outs.
    let rc = unsafe { libc::ppoll(set.as_mut_ptr(), n as libc::nfds_t, &ts, core::ptr::null()) };
    if rc <= 0 {
        return 0;
    }
    let mut mask = 0;
    for (i, slot) in set.iter().take(n).enumerate() {
        if slot.revents & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0 {
            mask |= 1 << i;
        }
    }
    mask
}
