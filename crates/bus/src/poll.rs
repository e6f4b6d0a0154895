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

/// What [`wait_listening`] waits on and clears: a [`crate::Sub`]'s listener.
pub trait Listening {
    /// The descriptor to poll (-1: none, skipped).
    fn fd(&self) -> i32;
    /// Consumes the pending notifications ([`crate::Sub::clear_events`]).
    fn clear_events(&self);
}

impl<T: crate::topic::Topic> Listening for crate::Sub<T> {
    fn fd(&self) -> i32 {
        crate::Sub::fd(self)
    }
    fn clear_events(&self) {
        crate::Sub::clear_events(self)
    }
}

/// [`wait_readable`] on `listeners` then `fds` (bit i for `listeners[i]`, then bit
/// `listeners.len() + j` for `fds[j]`), and the rule every loop on the bus keeps: a listener's
/// notification is consumed when its descriptor polled readable *and* whenever the wait timed
/// out, so a wake-up iceoryx2 lost (a listener left "notified" that never polls readable
/// again: [`crate::Sub::clear_events`]) costs at most one time-out. Only the waking listeners
/// are cleared otherwise (each clear is two `recvfrom`s). The caller then looks at every queue.
pub fn wait_listening(listeners: &[&dyn Listening], fds: &[i32], timeout: Duration) -> u32 {
    let mut all = [-1; MAX_FDS];
    let n = (listeners.len() + fds.len()).min(MAX_FDS);
    for (slot, fd) in all
        .iter_mut()
        .zip(listeners.iter().map(|l| l.fd()).chain(fds.iter().copied()))
    {
        *slot = fd;
    }
    let mask = wait_readable(&all[..n], timeout);
    for (i, l) in listeners.iter().enumerate().take(MAX_FDS) {
        if mask == 0 || mask & (1 << i) != 0 {
            l.clear_events();
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    /// A listener stand-in: a pipe's read end, and how often it was cleared.
    struct Pipe {
        rx: i32,
        tx: i32,
        cleared: Cell<u32>,
    }

    impl Pipe {
        fn new() -> Self {
            let mut fds = [0; 2];
            // SAFETY: pipe(2) writes two descriptors into the array.
            assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
            Self {
                rx: fds[0],
                tx: fds[1],
                cleared: Cell::new(0),
            }
        }
        fn poke(&self) {
            // SAFETY: one byte from a valid buffer to our pipe's write end.
            assert_eq!(unsafe { libc::write(self.tx, b"x".as_ptr().cast(), 1) }, 1);
        }
    }

    impl Drop for Pipe {
        fn drop(&mut self) {
            // SAFETY: the pipe's descriptors are ours.
            unsafe {
                libc::close(self.rx);
                libc::close(self.tx);
            }
        }
    }

    impl Listening for Pipe {
        fn fd(&self) -> i32 {
            self.rx
        }
        fn clear_events(&self) {
            self.cleared.set(self.cleared.get() + 1);
        }
    }

    #[test]
    fn listeners_are_cleared_when_readable_and_on_a_time_out_only() {
        let (a, b, extra) = (Pipe::new(), Pipe::new(), Pipe::new());
        let wait = |t_ms| wait_listening(&[&a, &b], &[extra.rx], Duration::from_millis(t_ms));
        // A time-out clears every listener (a lost wake-up is repaired there).
        assert_eq!(wait(1), 0);
        assert_eq!((a.cleared.get(), b.cleared.get()), (1, 1));
        // A readable listener is cleared, the other is not.
        b.poke();
        assert_eq!(wait(1000), 0b010);
        assert_eq!((a.cleared.get(), b.cleared.get()), (1, 2));
        // Another descriptor's bit follows the listeners'; no listener is cleared for it.
        extra.poke();
        assert_eq!(wait(1000), 0b110);
        assert_eq!((a.cleared.get(), b.cleared.get()), (1, 3));
    }
}
