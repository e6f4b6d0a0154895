//! `rig up`: creates the services once and holds them, starts the processes, restarts one that
//! dies (back-off, limit), prints one line per lifecycle event, stops everything on Ctrl-C.

use rig_bus::clock::now_ns;
use rig_bus::heartbeat::RESTART_COUNT_ENV;
use rig_bus::msg::{lifecycle_event, Lifecycle, ProcessKind, Text};
use rig_bus::{Bus, BusError, Instance, Pub, Shutdown};
use std::collections::VecDeque;
use std::os::unix::process::ExitStatusExt;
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
}

/// Window over which restarts are counted for the limit.
pub const RESTART_WINDOW: Duration = Duration::from_secs(60);
// The first restart is quick: an IWIP falls onto its stops in well under a second.
const BACKOFF_MIN: Duration = Duration::from_millis(20);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// A process that ran this long without dying gets its back-off reset: a crash loop dies
/// within milliseconds of starting; a process killed after half a second of work is not one.
const STABLE_AFTER: Duration = Duration::from_millis(500);
/// Launcher loop period: child exits are noticed within this.
const TICK: Duration = Duration::from_millis(10);

struct Managed {
    kind: ProcessKind,
    child: Option<Child>,
    pid: u32,
    restarts: u32,
    started_at: Instant,
    next_start: Option<Instant>,
    backoff: Duration,
    recent: VecDeque<Instant>,
    gave_up: bool,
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
    let p = bin_dir().join(kind.binary());
    if p.exists() {
        Ok(p)
    } else {
        Err(format!(
            "{} not found next to {} (build all binaries: `cargo build --workspace --bins`)",
            kind.binary(),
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
        ];
        for p in ProcessKind::STACK {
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
    procs: Vec<Managed>,
    board_link: PathBuf,
}

impl Launcher {
    pub fn new(opts: UpOptions) -> Result<Self, String> {
        for p in &opts.processes {
            binary(*p)?;
        }
        let owner = ServiceOwner::create(&opts.instance).map_err(|e| e.to_string())?;
        let lifecycle = owner
            .bus
            .publisher::<Lifecycle>()
            .map_err(|e| e.to_string())?;
        let board_link = opts.instance.board_link();
        let procs = opts
            .processes
            .iter()
            .map(|&kind| Managed {
                kind,
                child: None,
                pid: 0,
                restarts: 0,
                started_at: Instant::now(),
                next_start: Some(Instant::now()),
                backoff: BACKOFF_MIN,
                recent: VecDeque::new(),
                gave_up: false,
            })
            .collect();
        Ok(Self {
            opts,
            owner,
            lifecycle,
            procs,
            board_link,
        })
    }

    fn say(&self, kind: ProcessKind, event: u8, pid: u32, status: i32, restarts: u32, line: &str) {
        if self.opts.verbose {
            println!("rig: {line}");
        }
        let _ = self.lifecycle.send(&Lifecycle {
            t_ns: now_ns(),
            pid,
            status,
            restarts,
            process: kind as u8,
            event,
            _pad: [0; 2],
            text: Text::new(line),
        });
    }

    fn args_for(&self, kind: ProcessKind) -> Vec<String> {
        let mut args = vec![
            "--instance".to_string(),
            self.opts.instance.name().to_string(),
        ];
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
        let args = self.args_for(kind);
        let restarts = self.procs[idx].restarts;
        let mut cmd = Command::new(&path);
        cmd.args(&args)
            .env(RESTART_COUNT_ENV, restarts.to_string())
            .stdin(std::process::Stdio::null());
        for (k, v) in &self.opts.env {
            cmd.env(k, v);
        }
        match cmd.spawn() {
            Ok(child) => {
                let pid = child.id();
                let m = &mut self.procs[idx];
                m.child = Some(child);
                m.pid = pid;
                m.started_at = Instant::now();
                m.next_start = None;
                let (event, line) = if restarts == 0 {
                    (
                        lifecycle_event::STARTED,
                        format!("{} started (pid {pid})", kind.binary()),
                    )
                } else {
                    (
                        lifecycle_event::RESTARTED,
                        format!(
                            "{} restarted (pid {pid}, restart {restarts})",
                            kind.binary()
                        ),
                    )
                };
                self.say(kind, event, pid, 0, restarts, &line);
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
            let (kind, pid, restarts) = (m.kind, m.pid, m.restarts);
            let line = format!(
                "{} died {} times within {}s: giving up on it",
                kind.binary(),
                max,
                RESTART_WINDOW.as_secs()
            );
            self.say(kind, lifecycle_event::GAVE_UP, pid, 0, restarts, &line);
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
                let m = &mut self.procs[idx];
                m.child = None;
                let (kind, pid, restarts) = (m.kind, m.pid, m.restarts);
                let (text, code) = describe(status);
                let line = format!("{} (pid {pid}) {text}", kind.binary());
                self.say(kind, lifecycle_event::EXITED, pid, code, restarts, &line);
                self.schedule_restart(idx);
            }
        }
        any
    }

    /// Waits for the simulated board's pseudo-terminal before starting `rig-io`, so the first
    /// open succeeds (rig-io would retry anyway, this just keeps the log quiet).
    fn io_may_start(&self) -> bool {
        if self.opts.port.is_some() || !self.opts.processes.contains(&ProcessKind::Simplant) {
            return true;
        }
        self.board_link.exists()
    }

    /// Runs until Ctrl-C/SIGTERM (or the configured duration), then stops everything.
    pub fn run(&mut self, shutdown: &Shutdown) -> i32 {
        let started = Instant::now();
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
            if self.reap() || last_clean.elapsed() > Duration::from_secs(1) {
                // Dead nodes hold publisher slots and keep listeners from hearing that the
                // publisher is gone: clean them as soon as a child dies.
                self.owner.bus.cleanup_dead_nodes();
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
                    self.start(idx);
                }
            }
            if self.procs.iter().all(|m| m.gave_up && m.child.is_none()) {
                eprintln!("rig: every process has stopped; exiting");
                return 1;
            }
            std::thread::sleep(TICK);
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
                eprintln!("rig: {} did not stop in time; killing it", m.kind.binary());
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        if self.opts.verbose {
            println!("rig: stopped");
        }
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
        let (kind, pid, restarts) = (m.kind, m.pid, m.restarts);
        let (text, code) = describe(status);
        let line = format!("{} (pid {pid}) stopped: {text}", kind.binary());
        self.say(kind, lifecycle_event::STOPPED, pid, code, restarts, &line);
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
