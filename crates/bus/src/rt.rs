//! Real-time setup: SCHED_FIFO (through `thread-priority`), CPU affinity and mlockall.
//!
//! Where the system refuses (no root, no CAP_SYS_NICE, containers), the process says so once in
//! one line and carries on with normal scheduling: a desk run must still work.

use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadPriorityValue, ThreadSchedulePolicy,
};

/// What a process asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeRequest {
    /// Ask for anything at all.
    pub enabled: bool,
    /// SCHED_FIFO priority, 1–99.
    pub priority: u8,
    /// Pin to these CPUs (empty: no pinning).
    pub cpus: Vec<usize>,
    /// Lock all current and future pages in RAM (no page faults in the loop).
    pub mlockall: bool,
}

impl Default for RealtimeRequest {
    fn default() -> Self {
        Self {
            enabled: false,
            priority: 50,
            cpus: Vec::new(),
            mlockall: false,
        }
    }
}

impl RealtimeRequest {
    /// From a rig file's `[realtime]` values: `priority` None means normal scheduling.
    pub fn new(priority: Option<u8>, cpus: &[usize], mlockall: bool) -> Self {
        Self {
            enabled: priority.is_some() || !cpus.is_empty() || mlockall,
            priority: priority.unwrap_or(0),
            cpus: cpus.to_vec(),
            mlockall,
        }
    }
}

/// What was granted.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RealtimeOutcome {
    pub fifo: bool,
    pub affinity: bool,
    pub locked: bool,
    /// Refusals, one phrase each (empty when all granted).
    pub refused: Vec<String>,
}

/// Applies `req` to the calling thread/process, printing at most one warning line.
pub fn apply(process: &str, req: &RealtimeRequest) -> RealtimeOutcome {
    let out = apply_silently(req);
    report(process, &out);
    out
}

/// Applies `req` to the calling thread without printing; true if everything was granted
/// (for helper threads whose owner reports once, e.g. the benchmark's probes).
pub fn apply_quiet(req: &RealtimeRequest) -> bool {
    apply_silently(req).refused.is_empty()
}

fn apply_silently(req: &RealtimeRequest) -> RealtimeOutcome {
    let mut out = RealtimeOutcome::default();
    if !req.enabled {
        return out;
    }
    if req.mlockall {
        // MCL_ONFAULT: lock pages as they are touched instead of faulting whole mappings in
        // when they appear — a subscriber connecting later (a restarted logger) maps shared
        // memory into every publisher, and prefaulting that stalled the control loop.
        // SAFETY: plain syscall with constant flags.
        let rc =
            unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
        if rc == 0 {
            out.locked = true;
        } else {
            out.refused
                .push(format!("mlockall: {}", std::io::Error::last_os_error()));
        }
    }
    if !req.cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data; CPU_SET does not bounds-check, so filter first.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            for &cpu in req.cpus.iter().filter(|c| **c < libc::CPU_SETSIZE as usize) {
                libc::CPU_SET(cpu, &mut set);
            }
            libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc == 0 {
            out.affinity = true;
        } else {
            out.refused.push(format!(
                "affinity to CPUs {:?}: {}",
                req.cpus,
                std::io::Error::last_os_error()
            ));
        }
    }
    if req.priority == 0 {
        return out;
    }
    let prio = req.priority.clamp(1, 99);
    match ThreadPriorityValue::try_from(prio) {
        Ok(value) => match set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(value),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        ) {
            Ok(()) => out.fifo = true,
            Err(e) => out.refused.push(format!("SCHED_FIFO {prio}: {e:?}")),
        },
        Err(e) => out.refused.push(format!("SCHED_FIFO {prio}: {e}")),
    }
    out
}

fn report(process: &str, out: &RealtimeOutcome) {
    if !out.refused.is_empty() {
        eprintln!(
            "{process}: warning: real-time setup refused ({}); running with normal scheduling",
            out.refused.join("; ")
        );
    }
}

/// SCHED_FIFO at `priority` for the calling thread, with `SCHED_RESET_ON_FORK`: the threads
/// and processes it creates start with normal scheduling and ask for their own. For a
/// watcher (the launcher) that must outrank what it watches without handing its priority to
/// the children it spawns. Err: the kernel's refusal, for the caller's one warning line.
pub fn fifo_reset_on_fork(priority: u8) -> Result<(), String> {
    fifo_with(priority, libc::SCHED_RESET_ON_FORK)
}

/// Puts the calling thread at SCHED_FIFO `priority` (a standby `rig-io` taking the port
/// over goes from its watching priority to its own).
pub fn set_fifo(priority: u8) -> Result<(), String> {
    fifo_with(priority, 0)
}

fn fifo_with(priority: u8, flags: libc::c_int) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority.clamp(1, 99)),
    };
    // SAFETY: plain syscall on the calling thread (pid 0) with a valid sched_param.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO | flags, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "SCHED_FIFO {priority}: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Runs `f` with the calling thread at normal scheduling, then restores what it had: for a
/// real-time watcher's slow, non-urgent work (spawning, cleaning up after the dead), which
/// must not hold off the real-time processes of its own priority.
pub fn with_normal_scheduling<R>(f: impl FnOnce() -> R) -> R {
    // SAFETY: querying and setting the calling thread's own policy.
    let policy = unsafe { libc::sched_getscheduler(0) };
    let mut param = libc::sched_param { sched_priority: 0 };
    let got = unsafe { libc::sched_getparam(0, &mut param) } == 0;
    let realtime = got && policy & !libc::SCHED_RESET_ON_FORK != libc::SCHED_OTHER;
    if realtime {
        let other = libc::sched_param { sched_priority: 0 };
        // SAFETY: as above.
        unsafe {
            libc::sched_setscheduler(0, libc::SCHED_OTHER | libc::SCHED_RESET_ON_FORK, &other)
        };
    }
    let r = f();
    if realtime {
        // SAFETY: as above; back to the policy and priority read before.
        unsafe { libc::sched_setscheduler(0, policy, &param) };
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Children of a thread with SCHED_RESET_ON_FORK start with normal scheduling (where the
    /// kernel grants SCHED_FIFO at all: as root).
    #[test]
    fn reset_on_fork_gives_children_normal_scheduling() {
        let t = std::thread::spawn(|| {
            if fifo_reset_on_fork(10).is_err() {
                return None; // not permitted here: nothing to check
            }
            // SAFETY: querying the calling thread.
            let own = unsafe { libc::sched_getscheduler(0) };
            let child = std::thread::spawn(|| unsafe { libc::sched_getscheduler(0) })
                .join()
                .expect("child thread");
            Some((own, child))
        });
        if let Some((own, child)) = t.join().expect("thread") {
            assert_eq!(own & !libc::SCHED_RESET_ON_FORK, libc::SCHED_FIFO);
            assert_eq!(child, libc::SCHED_OTHER);
        }
    }

    /// Inside `with_normal_scheduling` the thread is SCHED_OTHER; afterwards FIFO again, at
    /// its priority.
    #[test]
    fn normal_scheduling_for_a_while_then_back() {
        let t = std::thread::spawn(|| {
            if fifo_reset_on_fork(12).is_err() {
                return None;
            }
            // SAFETY: querying the calling thread.
            let inside = with_normal_scheduling(|| unsafe { libc::sched_getscheduler(0) });
            let after = unsafe { libc::sched_getscheduler(0) };
            let mut p = libc::sched_param { sched_priority: 0 };
            unsafe { libc::sched_getparam(0, &mut p) };
            Some((inside, after, p.sched_priority))
        });
        if let Some((inside, after, prio)) = t.join().expect("thread") {
            assert_eq!(inside & !libc::SCHED_RESET_ON_FORK, libc::SCHED_OTHER);
            assert_eq!(after & !libc::SCHED_RESET_ON_FORK, libc::SCHED_FIFO);
            assert_eq!(prio, 12);
        }
    }
}
