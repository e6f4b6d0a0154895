//! A counting global allocator for the stack's processes: each process installs it in its
//! `main`, its loop thread says so ([`count_this_thread`]), and its heartbeat (sent from that
//! thread) carries the count of that thread's allocations, so a test (or `rig top`) can see from outside that a
//! control loop in steady state allocates nothing. Other threads (a printer, a signal handler
//! thread) are not the loop and are not counted.
//!
//! The count is one relaxed atomic add per allocation (tens of nanoseconds): cheap enough to
//! leave in the shipped binaries, where it is the evidence.
//!
//! One allocation is not ours and is counted apart: iceoryx2 0.10 allocates a small
//! reference-counted box for the shared state of every sample a publisher loans
//! (`ChunkMutSharedState::new`, one per `loan_uninit`). It comes from the allocator's
//! per-thread cache and is freed when the sample is sent, so it costs no system call in steady
//! state; [`Pub::send`](crate::Pub::send) marks it with [`in_bus_loan`], and
//! [`allocations`] counts everything else.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

static INSTALLED: AtomicBool = AtomicBool::new(false);

// Per thread: a counting thread reads its own counts (the heartbeat is sent from the loop), and
// tests counting in parallel threads do not see each other's allocations. Const-initialised
// cells without destructors: safe to touch from inside the allocator.
thread_local! {
    /// This thread is inside a publisher's loan (see the module doc).
    static IN_LOAN: Cell<bool> = const { Cell::new(false) };
    /// This thread counts its allocations.
    static IS_LOOP: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
    static LOANS: Cell<u64> = const { Cell::new(0) };
}

fn bump(c: &'static std::thread::LocalKey<Cell<u64>>) {
    let _ = c.try_with(|c| c.set(c.get() + 1));
}

fn read(c: &'static std::thread::LocalKey<Cell<u64>>) -> u64 {
    c.try_with(Cell::get).unwrap_or(0)
}

/// `System`, counting allocations and reallocations (not frees). Install it with
/// `#[global_allocator] static ALLOC: rig_bus::alloc::Counting = rig_bus::alloc::Counting;`.
pub struct Counting;

#[inline]
fn note() {
    // try_with: no thread-local left while a thread is torn down (not the loop).
    if !IS_LOOP.try_with(Cell::get).unwrap_or(false) {
        return;
    }
    if IN_LOAN.try_with(Cell::get).unwrap_or(false) {
        bump(&LOANS);
    } else {
        bump(&COUNT);
    }
}

/// Counts the calling thread's allocations from now on (call it once, in the loop's thread,
/// before the loop). Without [`Counting`] installed nothing is counted and [`allocations`]
/// stays None.
pub fn count_this_thread() {
    let _ = IS_LOOP.try_with(|c| c.set(true));
    // Installed if an allocation now reaches `note` (one probe, not in the loop).
    let before = read(&COUNT);
    drop(std::hint::black_box(Box::new(0u8)));
    if read(&COUNT) != before {
        INSTALLED.store(true, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded to `System` with the caller's arguments unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// The calling thread's allocations since it called [`count_this_thread`], but for those
/// inside [`in_bus_loan`]; None if [`Counting`] is not this process's allocator or this thread
/// does not count.
pub fn allocations() -> Option<u64> {
    (INSTALLED.load(Ordering::Relaxed) && IS_LOOP.try_with(Cell::get).unwrap_or(false))
        .then(|| read(&COUNT))
}

/// The calling thread's allocations inside [`in_bus_loan`] (iceoryx2's, one per sample).
pub fn loan_allocations() -> u64 {
    read(&LOANS)
}

/// Runs `f` (a publisher's loan) with its allocations counted in [`loan_allocations`].
#[inline]
pub fn in_bus_loan<R>(f: impl FnOnce() -> R) -> R {
    let _ = IN_LOAN.try_with(|c| c.set(true));
    let r = f();
    let _ = IN_LOAN.try_with(|c| c.set(false));
    r
}
