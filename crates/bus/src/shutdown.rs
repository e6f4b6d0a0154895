//! Clean shutdown on SIGINT, SIGTERM and SIGHUP (the terminal closed: stop as on Ctrl-C,
//! not die mid-write): a flag the loops check between bounded waits.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Set once SIGINT, SIGTERM or SIGHUP arrived.
#[derive(Clone)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    /// Installs the handlers (signal-hook: async-signal-safe, just sets the flag).
    pub fn install() -> Self {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [
            signal_hook::consts::SIGINT,
            signal_hook::consts::SIGTERM,
            signal_hook::consts::SIGHUP,
        ] {
            if let Err(e) = signal_hook::flag::register(sig, flag.clone()) {
                eprintln!("warning: cannot install handler for signal {sig}: {e}");
            }
        }
        Self(flag)
    }

    /// A flag that is never set by signals (for tests driving loops directly).
    pub fn manual() -> Self {
        Self(Arc::new(AtomicBool::new(false)))
    }

    #[inline]
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    pub fn request(&self) {
        self.0.store(true, Ordering::Relaxed)
    }
}
