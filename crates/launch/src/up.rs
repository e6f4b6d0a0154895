//! `rig up`: creates the services once and holds them, starts the processes, restarts one that
//! dies (back-off, limit) or hangs, prints one line per lifecycle event, stops everything on
//! Ctrl-C.
//!
//! - **Deaths** are noticed at once: the loop waits on a pidfd per child.
//! - **Hangs**: every child's heartbeat is watched; one older than the rig file's
//!   `timing.heartbeat_timeout_ms` (or none within [`STARTUP_GRACE`] of its start) is hung:
//!   SIGKILLed, reported (`rig/lifecycle` event `HUNG`), and restarted like a death.
//! - **The port**: when it runs `rig-io`, `rig up` opens the board's port itself, first, and
//!   hands each `rig-io` a duplicate (`--port-fd`). The moment `rig-io` is lost — dead, or hung
//!   and about to be killed — `rig up` writes the zero-duty command on its own descriptor, so the
//!   motor never keeps its last duty because `rig-io` is gone. A `rig-io` whose port was lost
//!   exits with `EXIT_PORT_LOST`; `rig up` reopens the port (the simulator's new pty, a
//!   replugged adapter) and starts it again. See docs/FAULTS.md "Who owns the port".
//! - Lines are printed by a thread of their own: a terminal frozen with Ctrl-S stalls the
//!   printing, never the watching.

use rig_bus::clock::now_ns;
use rig_bus::heartbeat::RESTART_COUNT_ENV;
use rig_bus::msg::{lifecycle_event, Heartbeat, Lifecycle, ProcessKind, Text};
use rig_bus::process::EXIT_PORT_LOST;
use rig_bus::{Bus, BusError, Instance, Pub, Shutdown, Sub};
use rig_model::config::ProcessName;
use rig_model::RigFile;
use rig_port::Port;
use std::collections::VecDeque;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// How `rig up` was asked to run.
#[derive(Debug, Clone)]
pub struct UpOptions {
    pub instance: Instance,
    /// Rig file passed to every process (None: the compiled-in gymnast).
    pub rig: Option<PathBuf>,
    /// Serial port of a real board; None starts `rig-simplant` and uses its pseudo-terminal.
    pub port: Option<String>,
    /// Processes to run.
    pub processes: Vec<ProcessKind>,
    /// Restart processes that die.
    pub restart: bool,
    /// Most restarts of one process within [`RESTART_WINDOW`] before giving up on it.
    pub max_restarts: usize,
    /// Extra arguments per process (e.g. `--lockstep` for the simulator).
    pub extra_args: Vec<(ProcessKind, Vec<String>)>,
    /// Extra environment for every child.
    pub env: Vec<(String, String)>,
    /// Stop after this long (None: until Ctrl-C).
    pub duration: Option<Duration>,
    /// Print lifecycle lines.
    pub verbose: bool,
    /// Hold the rig file's PM QoS bound (`[realtime] pm_qos`) while running; false overrides
    /// the rig file (`rig up --no-pm-qos`).
    pub pm_qos: bool,
    /// Run a standby pair of the estimator, the controller and the supervisor (`rig up
    /// --standby`, or the rig file's `standby.enabled`; docs/STANDBY.md).
    pub standby: bool,
}

/// The processes that run as a pair under standby (rig-io only with `standby.io`).
pub fn has_standby(kind: ProcessKind) -> bool {
    matches!(
        kind,
        ProcessKind::Io
            | ProcessKind::Estimator
            | ProcessKind::Controller
            | ProcessKind::Supervisor
    )
}

/// Window over which restarts are counted for the limit.
pub const RESTART_WINDOW: Duration = Duration::from_secs(60);
// The first restart is quick: an IWIP falls onto its stops in well under a second.
const BACKOFF_MIN: Duration = Duration::from_millis(20);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// A process that ran this long without dying gets its back-off reset: a crash loop dies
/// within milliseconds of starting; a process killed after half a second of work is not one.
const STABLE_AFTER: Duration = Duration::from_millis(500);
/// Longest wait of the launcher loop (restarts, the port, dead-node clean-up). Deaths wake it
/// at once (pidfd) and hang checks are timed to the heartbeat deadline.
const TICK: Duration = Duration::from_millis(10);
/// A child that has sent no heartbeat this long after its start is hung (start-up takes
/// real-time setup and shared-memory work; a debug build on a loaded 2-core runner is slow).
pub const STARTUP_GRACE: Duration = Duration::from_secs(10);
/// How long the first start of `rig-io` waits for the logger to be reading (see
/// `io_may_start`); a logger that takes longer loses the first frames, nothing else.
const LOGGER_FIRST_WAIT: Duration = Duration::from_secs(3);

/// The least heartbeat age at which the logger counts as hung.
pub const LOGGER_HANG_TIMEOUT: Duration = Duration::from_secs(1);
/// Port reopen back-off.
const PORT_RETRY_MIN: Duration = Duration::from_millis(20);
const PORT_RETRY_MAX: Duration = Duration::from_secs(1);

struct Managed {
    kind: ProcessKind,
    /// 0, or 1 for the second of a standby pair.
    replica: u8,
    /// `rig-controller`, `rig-controller.1`: what lines and the bus call it.
    name: String,
    child: Option<Child>,
    /// Readable when the child has exited (None where pidfds are not available: the loop's
    /// tick then notices exits).
    pidfd: Option<OwnedFd>,
    /// CLOCK_MONOTONIC of its newest heartbeat, ns (0: none yet).
    last_beat_ns: u64,
    /// When it was started, CLOCK_MONOTONIC ns.
    started_ns: u64,
    /// It was SIGKILLed as hung; its exit is reported as such.
    hung: bool,
    hangs: u32,
    pid: u32,
    restarts: u32,
    started_at: Instant,
    next_start: Option<Instant>,
    backoff: Duration,
    recent: VecDeque<Instant>,
    gave_up: bool,
}

/// Process names from the command line (`io`, `estimator`, …), with an error naming a bad one.
pub fn parse_processes(names: &[String]) -> Result<Vec<ProcessKind>, String> {
    names
        .iter()
        .map(|n| {
            ProcessKind::from_name(n)
                .filter(|k| *k != ProcessKind::Launcher)
                .ok_or_else(|| {
                    format!(
                        "unknown process {n:?} (expected one of io, estimator, controller, \
                         supervisor, logger, simplant, bridge)"
                    )
                })
        })
        .collect()
}

/// Directory holding the `rig-*` binaries: `$RIG_BIN_DIR`, else next to the running
/// executable (for a test binary in `target/<profile>/deps/`, its parent).
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("RIG_BIN_DIR") {
        return PathBuf::from(dir);
    }
    let dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."));
    if dir.file_name().is_some_and(|n| n == "deps") {
        if let Some(up) = dir.parent() {
            return up.to_path_buf();
        }
    }
    dir
}

/// Path of a process binary, with a clear error if it was not built.
pub fn binary(kind: ProcessKind) -> Result<PathBuf, String> {
    tool(kind.binary())
}

/// Path of one of the workspace's binaries (`rig-replay`, a process's), with a clear error if
/// it was not built.
pub fn tool(name: &str) -> Result<PathBuf, String> {
    let p = bin_dir().join(name);
    if p.exists() {
        Ok(p)
    } else {
        Err(format!(
            "{name} not found next to {} (build all binaries: `cargo build --workspace --bins`)",
            bin_dir().display()
        ))
    }
}

/// Opens and holds every fixed service of the instance, so no process has to create one (a
/// process killed mid-creation would wedge it) and they survive any process's restart.
pub struct ServiceOwner {
    pub bus: Bus,
    _held: Vec<Box<dyn std::any::Any>>,
}

impl ServiceOwner {
    pub fn create(instance: &Instance) -> Result<Self, BusError> {
        use rig_bus::msg::*;
        let mut bus = Bus::open(instance, "rig-launcher")?;
        bus.set_owner(true);
        let mut held: Vec<Box<dyn std::any::Any>> = vec![
            Box::new(bus.service::<Measurement>()?),
            Box::new(bus.service::<State>()?),
            Box::new(bus.service::<rig_bus::msg::Command>()?),
            Box::new(bus.service::<Actuation>()?),
            Box::new(bus.service::<SafetyEvent>()?),
            Box::new(bus.service::<OperatorRequest>()?),
            Box::new(bus.service::<Truth>()?),
            Box::new(bus.service::<Heartbeat>()?),
            Box::new(bus.service::<IoStatus>()?),
            Box::new(bus.service::<Lifecycle>()?),
            Box::new(bus.service::<SimControl>()?),
            Box::new(bus.service::<ParamRequest>()?),
            Box::new(bus.service::<ParamEvent>()?),
        ];
        // rig-bridge's too (its Node publishes one): a bridge killed while creating it would
        // wedge it for every later bridge.
        for p in ProcessKind::STACK.into_iter().chain([ProcessKind::Bridge]) {
            held.push(Box::new(bus.service_named::<LatencySnapshot>(
                &rig_bus::topic::latency_service(p),
            )?));
        }
        Ok(Self { bus, _held: held })
    }
}

fn describe(status: ExitStatus) -> (String, i32) {
    if let Some(code) = status.code() {
        (format!("exited with status {code}"), code)
    } else if let Some(sig) = status.signal() {
        (
            format!("killed by signal {sig} ({})", signal_name(sig)),
            -sig,
        )
    } else {
        ("exited".to_string(), 0)
    }
}

/// A pidfd for `pid` (Linux ≥ 5.3), readable once it exits.
fn pidfd_open(pid: u32) -> Option<OwnedFd> {
    // SAFETY: plain syscall; a non-negative result is a new descriptor we own.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
    if fd < 0 {
        return None;
    }
    // SAFETY: `fd` was just returned by pidfd_open and is owned by nobody else.
    Some(unsafe { OwnedFd::from_raw_fd(fd as RawFd) })
}

/// `rig up`'s own descriptor of the board's port: opened before `rig-io`, handed to it,
/// written on only to zero the duty when `rig-io` is lost, never read.
pub struct PortGuard {
    path: String,
    baud: u32,
    port: Option<Port>,
    next_try: Instant,
    backoff: Duration,
    failures: u64,
    /// Zero-duty commands written.
    pub zeroed: u64,
}

impl PortGuard {
    pub fn new(path: String, baud: u32) -> Self {
        Self {
            path,
            baud,
            port: None,
            next_try: Instant::now(),
            backoff: PORT_RETRY_MIN,
            failures: 0,
            zeroed: 0,
        }
    }

    /// The descriptor to hand to `rig-io`, if the port is open.
    pub fn fd(&self) -> Option<RawFd> {
        self.port.as_ref().map(Port::fd)
    }

    /// Drops a port whose other side is gone; (re)opens it when due. Returns a line to print.
    fn maintain(&mut self) -> Option<String> {
        if self.port.as_ref().is_some_and(Port::hung_up) {
            self.port = None;
            self.next_try = Instant::now();
            self.backoff = PORT_RETRY_MIN;
            return Some(format!("{}: port gone; reopening", self.path));
        }
        if self.port.is_some() || Instant::now() < self.next_try {
            return None;
        }
        match Port::open(&self.path, self.baud) {
            Ok(p) => {
                self.port = Some(p);
                self.failures = 0;
                self.backoff = PORT_RETRY_MIN;
                Some(format!("{} open, held for rig-io", self.path))
            }
            Err(e) => {
                self.failures += 1;
                self.next_try = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(PORT_RETRY_MAX);
                // A simulator's link appears a moment after its start: not worth a line.
                (self.failures == 50).then(|| format!("{e}; still trying"))
            }
        }
    }

    /// Writes the zero-duty command. Err says why the board was not reached.
    pub fn zero_duty(&mut self) -> Result<(), String> {
        let Some(p) = &self.port else {
            return Err(format!("{} is not open", self.path));
        };
        p.write_all(rig_port::ZERO_DUTY)
            .map_err(|e| format!("{}: {e}", self.path))?;
        self.zeroed += 1;
        Ok(())
    }

    fn close(&mut self) {
        self.port = None;
        self.next_try = Instant::now();
        self.backoff = PORT_RETRY_MIN;
    }
}

/// Prints launcher lines from a thread of its own (bounded queue; a full one drops lines):
/// a stdout that blocks — a terminal frozen with Ctrl-S — must not stop the watching.
struct Printer {
    tx: Option<std::sync::mpsc::SyncSender<String>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Printer {
    fn new() -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel::<String>(256);
        let thread = std::thread::Builder::new()
            .name("rig-up-print".into())
            .spawn(move || {
                use std::io::Write;
                for line in rx {
                    let mut out = std::io::stdout().lock();
                    let _ = writeln!(out, "rig: {line}");
                    let _ = out.flush();
                }
            })
            .ok();
        Self {
            tx: Some(tx),
            thread,
        }
    }

    fn line(&self, line: String) {
        if let Some(tx) = &self.tx {
            let _ = tx.try_send(line);
        }
    }
}

impl Drop for Printer {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGHUP => "SIGHUP",
        _ => "signal",
    }
}

/// The running launcher.
pub struct Launcher {
    opts: UpOptions,
    owner: ServiceOwner,
    lifecycle: Pub<Lifecycle>,
    heartbeats: Sub<Heartbeat>,
    procs: Vec<Managed>,
    board_link: PathBuf,
    /// The port, held when `rig-io` is one of the processes.
    guard: Option<PortGuard>,
    hang_timeout_ns: u64,
    /// SCHED_FIFO priority of the watch loop (rig-io's): with rig-io gone, `rig up` is what
    /// writes duty 0, and a launcher at normal scheduling waits behind every real-time
    /// process of the stack before it can.
    watch_priority: Option<u8>,
    /// The PM QoS bound to hold while running, µs (None: none).
    pm_qos_bound_us: Option<u32>,
    printer: Printer,
}

impl Launcher {
    pub fn new(opts: UpOptions) -> Result<Self, String> {
        for p in &opts.processes {
            binary(*p)?;
        }
        let rig = RigFile::load(opts.rig.as_deref())?;
        let half = 0.5 * rig.motor.stall_torque_nm;
        if rig.safety.torque_limit_nm > half + 1e-9 {
            // Allowed only by name (the rig file check); said once, where the operator looks.
            eprintln!(
                "rig: torque limit {} N·m is above half of the stall torque ({half} N·m), as \
                 safety.torque_limit_above_half_stall allows",
                rig.safety.torque_limit_nm
            );
        }
        let owner = ServiceOwner::create(&opts.instance).map_err(|e| e.to_string())?;
        // Run-time parameters set on an earlier stack of this instance are not this one's:
        // only a process restarted under this launcher starts from its predecessor's values.
        if rig_bus::params::clear_records(&opts.instance) > 0 {
            eprintln!("rig: run-time parameters start from the rig file (earlier changes dropped)");
        }
        let lifecycle = owner
            .bus
            .publisher::<Lifecycle>()
            .map_err(|e| e.to_string())?;
        // Read at every turn of the watch loop, never waking it (a reader): heartbeats cost
        // their senders no notification for us.
        let heartbeats = owner
            .bus
            .reader::<Heartbeat>(128)
            .map_err(|e| e.to_string())?;
        let board_link = opts.instance.board_link();
        let guard = opts.processes.contains(&ProcessKind::Io).then(|| {
            let path = opts
                .port
                .clone()
                .unwrap_or_else(|| board_link.display().to_string());
            PortGuard::new(path, rig.link.baud)
        });
        let standby = opts.standby || rig.standby.enabled;
        // rig-io's standby only when the rig file asks for it too (`standby.io`).
        let standby_io = standby && rig.standby.io;
        let procs = opts
            .processes
            .iter()
            .flat_map(|&kind| {
                let pair = standby && has_standby(kind) && (kind != ProcessKind::Io || standby_io);
                (0..if pair { 2u8 } else { 1 }).map(move |r| (kind, r))
            })
            .map(|(kind, replica)| Managed {
                kind,
                replica,
                name: rig_bus::process::node_name(kind, replica),
                child: None,
                pidfd: None,
                last_beat_ns: 0,
                started_ns: 0,
                hung: false,
                hangs: 0,
                pid: 0,
                restarts: 0,
                started_at: Instant::now(),
                next_start: Some(Instant::now()),
                backoff: BACKOFF_MIN,
                recent: VecDeque::new(),
                gave_up: false,
            })
            .collect();
        let pm_qos_bound_us = rig.realtime.pm_qos_bound_us().filter(|_| opts.pm_qos);
        let mut opts = opts;
        opts.standby = standby;
        Ok(Self {
            pm_qos_bound_us,
            opts,
            owner,
            lifecycle,
            heartbeats,
            procs,
            board_link,
            guard,
            hang_timeout_ns: u64::from(rig.timing.heartbeat_timeout_ms) * 1_000_000,
            watch_priority: rig.realtime.priority_for(ProcessName::Io),
            printer: Printer::new(),
        })
    }

    fn note(&self, line: String) {
        if self.opts.verbose {
            self.printer.line(line);
        }
    }

    fn say(&self, idx: usize, event: u8, pid: u32, status: i32, restarts: u32, line: &str) {
        self.note(line.to_string());
        let (kind, replica) = (self.procs[idx].kind, self.procs[idx].replica);
        let _ = self.lifecycle.send(&Lifecycle {
            t_ns: now_ns(),
            pid,
            status,
            restarts,
            process: kind as u8,
            event,
            replica,
            _pad: [0; 1],
            text: Text::new(line),
        });
    }

    fn args_for(&self, kind: ProcessKind, replica: u8) -> Vec<String> {
        let mut args = vec![
            "--instance".to_string(),
            self.opts.instance.name().to_string(),
        ];
        if self.paired(kind) {
            args.extend(["--standby".into(), "--replica".into(), replica.to_string()]);
        }
        if let Some(rig) = &self.opts.rig {
            args.push("--rig".into());
            args.push(rig.display().to_string());
        }
        match kind {
            ProcessKind::Io => {
                args.push("--port".into());
                args.push(
                    self.opts
                        .port
                        .clone()
                        .unwrap_or_else(|| self.board_link.display().to_string()),
                );
                if let Some(fd) = self.guard.as_ref().and_then(PortGuard::fd) {
                    args.push("--port-fd".into());
                    args.push(fd.to_string());
                    // Beside a running rig-io, a (re)started one is its standby: it never
                    // touches the port until the active one stops reading it.
                    if self.io_peer_running(replica) {
                        args.push("--passive".into());
                    }
                }
            }
            ProcessKind::Simplant => {
                args.push("--link".into());
                args.push(self.board_link.display().to_string());
            }
            _ => {}
        }
        for (k, extra) in &self.opts.extra_args {
            if *k == kind {
                args.extend(extra.iter().cloned());
            }
        }
        args
    }

    fn start(&mut self, idx: usize) {
        let kind = self.procs[idx].kind;
        let path = match binary(kind) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("rig: {e}");
                self.procs[idx].gave_up = true;
                return;
            }
        };
        let args = self.args_for(kind, self.procs[idx].replica);
        let name = self.procs[idx].name.clone();
        let restarts = self.procs[idx].restarts;
        let mut cmd = Command::new(&path);
        cmd.args(&args)
            .env(RESTART_COUNT_ENV, restarts.to_string())
            .stdin(std::process::Stdio::null());
        for (k, v) in &self.opts.env {
            cmd.env(k, v);
        }
        // A stack without its launcher has nobody to notice a hang, write duty 0 for a hung
        // rig-io or restart anything: when the launcher dies, however (SIGKILL of `rig up`, a
        // harness killed), every child is sent SIGTERM and stops as on Ctrl-C (rig-io leaves
        // the board at duty 0). The signal follows the thread that spawned the child, which is
        // the launcher's loop for as long as it runs.
        let launcher = std::process::id();
        // SAFETY: prctl and getppid in the forked child; nothing allocates.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) == -1 {
                    return Err(std::io::Error::last_os_error());
                }
                // The launcher died between the fork and the prctl: nobody would send it.
                if libc::getppid() as u32 != launcher {
                    return Err(std::io::Error::other("the launcher is gone"));
                }
                Ok(())
            });
        }
        if kind == ProcessKind::Io {
            if let Some(fd) = self.guard.as_ref().and_then(PortGuard::fd) {
                // Only rig-io inherits the port: its copy loses close-on-exec in the child.
                // SAFETY: fcntl on a descriptor that exists in the forked child; nothing
                // allocates.
                unsafe {
                    cmd.pre_exec(move || {
                        if libc::fcntl(fd, libc::F_SETFD, 0) == -1 {
                            return Err(std::io::Error::last_os_error());
                        }
                        Ok(())
                    });
                }
            }
        }
        match cmd.spawn() {
            Ok(child) => {
                let pid = child.id();
                let m = &mut self.procs[idx];
                m.child = Some(child);
                m.pidfd = pidfd_open(pid);
                m.pid = pid;
                m.started_at = Instant::now();
                m.started_ns = now_ns();
                m.last_beat_ns = 0;
                m.hung = false;
                m.next_start = None;
                let (event, line) = if restarts == 0 {
                    (
                        lifecycle_event::STARTED,
                        format!("{name} started (pid {pid})"),
                    )
                } else {
                    (
                        lifecycle_event::RESTARTED,
                        format!("{name} restarted (pid {pid}, restart {restarts})"),
                    )
                };
                self.say(idx, event, pid, 0, restarts, &line);
            }
            Err(e) => {
                eprintln!("rig: cannot start {}: {e}", path.display());
                self.schedule_restart(idx);
            }
        }
    }

    fn schedule_restart(&mut self, idx: usize) {
        let now = Instant::now();
        let restart = self.opts.restart;
        let max = self.opts.max_restarts;
        let m = &mut self.procs[idx];
        if !restart {
            m.gave_up = true;
            return;
        }
        if m.started_at.elapsed() > STABLE_AFTER {
            m.backoff = BACKOFF_MIN;
        }
        while m.recent.front().is_some_and(|t| now - *t > RESTART_WINDOW) {
            m.recent.pop_front();
        }
        if m.recent.len() >= max {
            m.gave_up = true;
            let (pid, restarts) = (m.pid, m.restarts);
            let line = format!(
                "{} died {} times within {}s: giving up on it",
                m.name,
                max,
                RESTART_WINDOW.as_secs()
            );
            self.say(idx, lifecycle_event::GAVE_UP, pid, 0, restarts, &line);
            return;
        }
        m.recent.push_back(now);
        m.next_start = Some(now + m.backoff);
        m.backoff = (m.backoff * 2).min(BACKOFF_MAX);
        m.restarts += 1;
    }

    /// Checks children for exits; returns true if any exited.
    fn reap(&mut self) -> bool {
        let mut any = false;
        for idx in 0..self.procs.len() {
            let exited = match self.procs[idx].child.as_mut().map(|c| c.try_wait()) {
                Some(Ok(Some(status))) => Some(status),
                Some(Err(_)) => None,
                _ => None,
            };
            if let Some(status) = exited {
                any = true;
                let kind = self.procs[idx].kind;
                // A hung rig-io got its duty 0 when it was found hung; beside a running
                // standby pair's peer, the peer answers (it takes over, or it is active).
                let replica = self.procs[idx].replica;
                let peer = kind == ProcessKind::Io && self.io_peer_running(replica);
                let zero = if kind == ProcessKind::Io && !self.procs[idx].hung && !peer {
                    // First, before any line is written: the board must not keep the duty.
                    self.zero_duty()
                } else if peer {
                    // Its standby fences an active it takes the port from with SIGKILL.
                    "; the other rig-io of the pair has the port".into()
                } else {
                    String::new()
                };
                let m = &mut self.procs[idx];
                m.child = None;
                m.pidfd = None;
                let (pid, restarts, hung) = (m.pid, m.restarts, m.hung);
                let (text, code) = describe(status);
                let port_lost =
                    kind == ProcessKind::Io && status.code() == Some(EXIT_PORT_LOST.into());
                let line = if hung {
                    format!("{} (pid {pid}) killed as hung{zero}", self.procs[idx].name)
                } else if port_lost {
                    format!(
                        "{} (pid {pid}) lost the port{zero}; starting it once the port is back",
                        kind.binary()
                    )
                } else {
                    format!("{} (pid {pid}) {text}{zero}", self.procs[idx].name)
                };
                self.say(idx, lifecycle_event::EXITED, pid, code, restarts, &line);
                if port_lost {
                    // Not a crash: the port went away (simulator restarted, cable pulled).
                    if let Some(g) = &mut self.guard {
                        g.close();
                    }
                    let m = &mut self.procs[idx];
                    m.restarts += 1;
                    m.backoff = BACKOFF_MIN;
                    m.next_start = Some(Instant::now());
                } else {
                    self.schedule_restart(idx);
                }
            }
        }
        any
    }

    /// `rig-io` starts on the port `rig up` holds: only once it is open. Its first start also
    /// waits (up to [`LOGGER_FIRST_WAIT`]) for the logger's first heartbeat, sent once it reads
    /// every topic: the log then holds the run from its first frame, and every process's first
    /// outputs, which `rig replay` needs to reproduce them.
    fn io_may_start(&self) -> bool {
        let port_open = self.guard.as_ref().is_none_or(|g| g.fd().is_some());
        let first_io = self
            .procs
            .iter()
            .any(|m| m.kind == ProcessKind::Io && m.pid == 0);
        let logger_ready = self
            .procs
            .iter()
            .filter(|m| m.kind == ProcessKind::Logger)
            .all(|m| {
                m.last_beat_ns != 0 || m.gave_up || m.started_at.elapsed() > LOGGER_FIRST_WAIT
            });
        port_open && (!first_io || logger_ready)
    }

    /// Whether `kind` runs as a standby pair.
    fn paired(&self, kind: ProcessKind) -> bool {
        self.procs.iter().any(|m| m.kind == kind && m.replica == 1)
    }

    /// Whether the other `rig-io` of a standby pair runs (started, not found hung): it is
    /// active, or takes the port over within 2.5 stream periods of this one's loss, so `rig
    /// up` must not write duty 0 (that would be a frame without a fresh command, and a third
    /// writer on the port).
    fn io_peer_running(&self, replica: u8) -> bool {
        self.paired(ProcessKind::Io)
            && self.procs.iter().any(|m| {
                m.kind == ProcessKind::Io && m.replica != replica && m.child.is_some() && !m.hung
            })
    }

    /// Zero duty on `rig up`'s own descriptor of the port: the text to append to the line
    /// that reports the loss of `rig-io`.
    fn zero_duty(&mut self) -> String {
        match self.guard.as_mut().map(PortGuard::zero_duty) {
            Some(Ok(())) => ": duty 0 written to the board".into(),
            Some(Err(e)) => format!(": duty 0 not written ({e})"),
            None => String::new(),
        }
    }

    /// Newest heartbeat per child (matched by pid: a dead predecessor's beats do not count).
    fn pump_heartbeats(&mut self) {
        let procs = &mut self.procs;
        self.heartbeats.drain(|hb| {
            if let Some(m) = procs
                .iter_mut()
                .find(|m| m.kind as u8 == hb.process && m.pid == hb.pid && m.child.is_some())
            {
                m.last_beat_ns = m.last_beat_ns.max(hb.t_ns);
            }
        });
    }

    /// When the next hang check falls due, CLOCK_MONOTONIC ns.
    fn next_hang_check_ns(&self) -> u64 {
        self.procs
            .iter()
            .filter(|m| m.child.is_some() && !m.hung)
            .map(|m| self.hang_deadline_ns(m))
            .min()
            .unwrap_or(u64::MAX)
    }

    fn hang_deadline_ns(&self, m: &Managed) -> u64 {
        let timeout = self.hang_timeout_ns(m.kind);
        if m.last_beat_ns == 0 {
            m.started_ns
                .saturating_add(STARTUP_GRACE.as_nanos() as u64)
                .max(m.started_ns.saturating_add(timeout))
        } else {
            m.last_beat_ns.saturating_add(timeout)
        }
    }

    /// The heartbeat age at which a child is hung: the rig file's
    /// `timing.heartbeat_timeout_ms`; for the logger at least [`LOGGER_HANG_TIMEOUT`] (it runs
    /// at normal scheduling, where other work can hold it off that long, and is not on the
    /// control path: killing it early would only lose its open chunk).
    fn hang_timeout_ns(&self, kind: ProcessKind) -> u64 {
        // The bridge too: normal scheduling, off the control path.
        if matches!(kind, ProcessKind::Logger | ProcessKind::Bridge) {
            self.hang_timeout_ns
                .max(LOGGER_HANG_TIMEOUT.as_nanos() as u64)
        } else {
            self.hang_timeout_ns
        }
    }

    /// SIGKILLs every child whose heartbeat was overdue at `now` (taken before the heartbeats
    /// were read: a launcher held off between reading and judging must not blame the child).
    /// rig-io: duty 0 first.
    fn check_hangs(&mut self, now: u64) {
        for idx in 0..self.procs.len() {
            let m = &self.procs[idx];
            if m.child.is_none() || m.hung || now <= self.hang_deadline_ns(m) {
                continue;
            }
            let (kind, replica) = (m.kind, m.replica);
            let zero = if kind == ProcessKind::Io && !self.io_peer_running(replica) {
                self.zero_duty()
            } else {
                String::new()
            };
            let m = &mut self.procs[idx];
            // SAFETY: kill(2) on our own child's pid, not yet reaped.
            unsafe { libc::kill(m.pid as i32, libc::SIGKILL) };
            m.hung = true;
            m.hangs += 1;
            let (pid, restarts) = (m.pid, m.restarts);
            let age = if m.last_beat_ns == 0 {
                format!(
                    "no heartbeat {:.1} s after its start",
                    now.saturating_sub(m.started_ns) as f64 / 1e9
                )
            } else {
                format!(
                    "heartbeat {:.0} ms old (limit {} ms)",
                    now.saturating_sub(m.last_beat_ns) as f64 / 1e6,
                    self.hang_timeout_ns(kind) / 1_000_000
                )
            };
            let line = format!(
                "{} (pid {pid}) hung: {age}: killed{zero}",
                self.procs[idx].name
            );
            self.say(idx, lifecycle_event::HUNG, pid, 0, restarts, &line);
        }
    }

    /// Waits until a child exits, the port hangs up, a hang check or `limit` is due.
    fn wait(&self, limit: Duration) {
        let now = now_ns();
        let until_hang = self.next_hang_check_ns().saturating_sub(now);
        let timeout = limit.min(Duration::from_nanos(until_hang));
        let mut fds: Vec<libc::pollfd> = self
            .procs
            .iter()
            .filter_map(|m| m.pidfd.as_ref())
            .map(|fd| libc::pollfd {
                fd: fd.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            })
            .collect();
        if let Some(fd) = self.guard.as_ref().and_then(PortGuard::fd) {
            // Events 0: only a hang-up wakes us; the bytes are rig-io's.
            fds.push(libc::pollfd {
                fd,
                events: 0,
                revents: 0,
            });
        }
        // Round up so a due check is not missed by a sub-millisecond remainder.
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32;
        // SAFETY: `fds` is a valid array of pollfds for the duration of the call.
        unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, ms) };
    }

    /// Runs until Ctrl-C/SIGTERM (or the configured duration), then stops everything.
    pub fn run(&mut self, shutdown: &Shutdown) -> i32 {
        let started = Instant::now();
        if let Some(priority) = self.watch_priority {
            // Reset on fork: the children ask for their own scheduling (the logger for none).
            match rig_bus::rt::fifo_reset_on_fork(priority) {
                Ok(()) => self.note(format!("rig: watching at SCHED_FIFO {priority}")),
                Err(e) => eprintln!(
                    "rig: warning: real-time setup refused ({e}); watching with normal scheduling"
                ),
            }
        }
        // Held until this function returns: every way out of `rig up` ends the request.
        let _pm_qos =
            self.pm_qos_bound_us
                .and_then(|bound| match rig_bus::pm_qos::PmQos::hold(bound) {
                    Ok(q) => {
                        self.note(format!(
                        "rig: holding {} at {bound} µs while the stack runs (no CPU idle state \
                         slower to leave; [realtime] cpu_dma_latency_us)",
                        rig_bus::pm_qos::DEVICE
                    ));
                        Some(q)
                    }
                    Err(e) => {
                        if self.opts.verbose {
                            eprintln!("rig: warning: {}", rig_bus::pm_qos::refusal(&e));
                        }
                        None
                    }
                });
        let mut last_clean = Instant::now();
        if self.opts.port.is_none() && self.opts.processes.contains(&ProcessKind::Simplant) {
            let _ = std::fs::remove_file(&self.board_link);
        }
        while !shutdown.requested() {
            if let Some(d) = self.opts.duration {
                if started.elapsed() >= d {
                    break;
                }
            }
            self.wait(TICK);
            // The time first, then the heartbeats, then the judgement: a launcher that was
            // itself late must not take its own lateness for a hang.
            let now = now_ns();
            self.pump_heartbeats();
            let died = self.reap();
            self.check_hangs(now);
            if let Some(line) = self.guard.as_mut().and_then(PortGuard::maintain) {
                self.note(line);
            }
            if died || last_clean.elapsed() > Duration::from_secs(1) {
                // Slow and not urgent (duty 0 was written in `reap`): at normal scheduling, so
                // rig-io, at the watch's own priority, is never held off by it.
                rig_bus::rt::with_normal_scheduling(|| {
                    // `rig status` and `rig top` subscribe late: hand them the lifecycle
                    // history.
                    self.lifecycle.update_connections();
                    // Dead nodes hold publisher slots and keep listeners from hearing that the
                    // publisher is gone: clean them as soon as a child dies.
                    self.owner.bus.cleanup_dead_nodes();
                });
                last_clean = Instant::now();
            }
            let now = Instant::now();
            for idx in 0..self.procs.len() {
                let m = &self.procs[idx];
                if m.gave_up || m.child.is_some() {
                    continue;
                }
                if m.next_start.is_some_and(|t| now >= t) {
                    if m.kind == ProcessKind::Io && !self.io_may_start() {
                        continue;
                    }
                    // Spawning is slow: at normal scheduling (see above).
                    rig_bus::rt::with_normal_scheduling(|| self.start(idx));
                }
            }
            if self.procs.iter().all(|m| m.gave_up && m.child.is_none()) {
                eprintln!("rig: every process has stopped; exiting");
                return 1;
            }
        }
        self.stop_all();
        0
    }

    /// SIGTERM to all — `rig-io` first, since it zeroes the motor — then SIGKILL stragglers.
    pub fn stop_all(&mut self) {
        let order = [
            ProcessKind::Io,
            ProcessKind::Supervisor,
            ProcessKind::Controller,
            ProcessKind::Estimator,
            ProcessKind::Simplant,
            ProcessKind::Logger,
            ProcessKind::Bridge,
        ];
        for kind in order {
            for m in self.procs.iter_mut().filter(|m| m.kind == kind) {
                if let Some(child) = &m.child {
                    // SAFETY: plain kill(2) on our own child's pid.
                    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
                }
            }
            if kind == ProcessKind::Io {
                // Let rig-io write duty 0 and stream off before the board goes away.
                self.wait_exit(ProcessKind::Io, Duration::from_millis(500));
            }
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline && self.procs.iter().any(|m| m.child.is_some()) {
            for idx in 0..self.procs.len() {
                self.reap_one_quiet(idx);
            }
            std::thread::sleep(TICK);
        }
        for m in self.procs.iter_mut() {
            if let Some(mut child) = m.child.take() {
                eprintln!("rig: {} did not stop in time; killing it", m.name);
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        self.note("stopped".into());
    }

    fn wait_exit(&mut self, kind: ProcessKind, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            let mut alive = false;
            for idx in 0..self.procs.len() {
                if self.procs[idx].kind == kind {
                    self.reap_one_quiet(idx);
                    alive |= self.procs[idx].child.is_some();
                }
            }
            if !alive {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn reap_one_quiet(&mut self, idx: usize) {
        let status = match self.procs[idx].child.as_mut().map(|c| c.try_wait()) {
            Some(Ok(Some(s))) => s,
            _ => return,
        };
        let m = &mut self.procs[idx];
        m.child = None;
        m.pidfd = None;
        let (pid, restarts) = (m.pid, m.restarts);
        let (text, code) = describe(status);
        let line = format!("{} (pid {pid}) stopped: {text}", m.name);
        self.say(idx, lifecycle_event::STOPPED, pid, code, restarts, &line);
    }

    /// Children killed as hung so far, per process.
    pub fn hangs(&self) -> Vec<(ProcessKind, u32)> {
        self.procs.iter().map(|m| (m.kind, m.hangs)).collect()
    }

    /// pids of the running children, for tools that kill them (`rig chaos`).
    pub fn pids(&self) -> Vec<(ProcessKind, u32)> {
        self.procs
            .iter()
            .filter(|m| m.child.is_some())
            .map(|m| (m.kind, m.pid))
            .collect()
    }
}
