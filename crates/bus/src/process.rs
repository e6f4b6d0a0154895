//! What every process does at start, on every wake-up and at the end ([`Node`]), and the
//! flags every process takes. Keeps each process's `main` thin and their start-up identical.

use crate::bus::Bus;
use crate::error::{Error, Result};
use crate::heartbeat::HeartbeatSender;
use crate::instance::Instance;
use crate::latency::{LatencyRecorder, LatencyReporter};
use crate::msg::ProcessKind;
use crate::rt::{self, RealtimeRequest};
use crate::shutdown::Shutdown;
use rig_model::config::ProcessName;
use rig_model::RigFile;
use std::path::PathBuf;

/// Flags every process takes.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CommonArgs {
    /// Stack instance (isolates stacks on one machine); default: $RIG_INSTANCE or "default".
    #[arg(long)]
    pub instance: Option<String>,
    /// Rig file (default: the compiled-in rigs/gymnast.toml).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Which instance of a standby pair this is (`rig up --standby`, docs/STANDBY.md): 0, or
    /// 1 for the second. Its outputs carry it; it starts warming when its peer runs.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=1))]
    pub replica: u8,
    /// This instance is one of a standby pair (`rig up --standby`): its outputs count only
    /// once it is warm (`rig_bus::standby`).
    #[arg(long)]
    pub standby: bool,
}

/// A running process of the stack: the one way every process starts, beats and stops.
///
/// [`Node::start`] installs the signal handlers (SIGINT, SIGTERM and SIGHUP ask for a clean
/// stop), joins the instance, applies the real-time request (one warning line if refused) and
/// opens the heartbeat and the latency reporter. The loop then sleeps at most
/// [`Node::due_in_ns`], calls [`Node::tick`] on every wake-up, and checks
/// [`Node::running`]; [`Node::enter_loop`], once just before it, starts counting the loop
/// thread's allocations (carried in the heartbeat); [`Node::finish`] publishes the last
/// latency snapshot on the way out.
pub struct Node {
    pub kind: ProcessKind,
    /// 0, or 1 for the second instance of a standby pair.
    pub replica: u8,
    /// One of a standby pair (`--standby`): see [`crate::standby::Member::of_node`].
    pub standby: bool,
    pub bus: Bus,
    pub shutdown: Shutdown,
    pub instance: Instance,
    heartbeat: HeartbeatSender,
    reporter: LatencyReporter,
}

/// The rig file's name of a stack process (its `[realtime.priority]` key); None for the tools.
pub fn rig_name(kind: ProcessKind) -> Option<ProcessName> {
    Some(match kind {
        ProcessKind::Io => ProcessName::Io,
        ProcessKind::Estimator => ProcessName::Estimator,
        ProcessKind::Controller => ProcessName::Controller,
        ProcessKind::Supervisor => ProcessName::Supervisor,
        ProcessKind::Logger => ProcessName::Logger,
        ProcessKind::Simplant => ProcessName::Simplant,
        _ => return None,
    })
}

/// The process kind of a rig-file process name (the inverse of [`rig_name`]).
pub fn kind_of(name: ProcessName) -> ProcessKind {
    match name {
        ProcessName::Io => ProcessKind::Io,
        ProcessName::Estimator => ProcessKind::Estimator,
        ProcessName::Controller => ProcessKind::Controller,
        ProcessName::Supervisor => ProcessKind::Supervisor,
        ProcessName::Logger => ProcessKind::Logger,
        ProcessName::Simplant => ProcessKind::Simplant,
    }
}

/// What `rig`'s `[realtime]` section asks for process `kind`: its SCHED_FIFO priority, the CPU
/// pinning and mlockall (normal scheduling for a process the rig file does not name).
pub fn realtime_request(kind: ProcessKind, rig: &RigFile) -> RealtimeRequest {
    let rt = &rig.realtime;
    RealtimeRequest::new(
        rig_name(kind).and_then(|p| rt.priority_for(p)),
        &rt.cpu_affinity,
        rt.mlockall,
    )
}

impl Node {
    /// [`Node::start`] with what the rig file asks for this process: [`realtime_request`] and
    /// `timing.heartbeat_period_ms`.
    pub fn start_from_rig(kind: ProcessKind, args: &CommonArgs, rig: &RigFile) -> Result<Node> {
        Self::start(
            kind,
            args,
            &realtime_request(kind, rig),
            rig.timing.heartbeat_period_ms,
        )
    }

    /// `heartbeat_period_ms`: the rig file's `timing.heartbeat_period_ms`.
    pub fn start(
        kind: ProcessKind,
        args: &CommonArgs,
        realtime: &RealtimeRequest,
        heartbeat_period_ms: u32,
    ) -> Result<Node> {
        let shutdown = Shutdown::install();
        let instance = Instance::resolve(args.instance.as_deref())?;
        Self::join_replica(
            kind,
            args.replica,
            args.standby,
            instance,
            shutdown,
            realtime,
            heartbeat_period_ms,
        )
    }

    /// As [`Node::start`], for a process that resolved its instance and installed its
    /// shutdown flag itself (a library run in-process by a test, as the logger is).
    pub fn join(
        kind: ProcessKind,
        instance: Instance,
        shutdown: Shutdown,
        realtime: &RealtimeRequest,
        heartbeat_period_ms: u32,
    ) -> Result<Node> {
        Self::join_replica(
            kind,
            0,
            false,
            instance,
            shutdown,
            realtime,
            heartbeat_period_ms,
        )
    }

    fn join_replica(
        kind: ProcessKind,
        replica: u8,
        standby: bool,
        instance: Instance,
        shutdown: Shutdown,
        realtime: &RealtimeRequest,
        heartbeat_period_ms: u32,
    ) -> Result<Node> {
        let name = node_name(kind, replica);
        let bus = Bus::open(&instance, &name)?;
        rt::apply(kind.binary(), realtime);
        let heartbeat = HeartbeatSender::new(&bus, kind, replica, heartbeat_period_ms)?;
        let reporter = LatencyReporter::new(&bus, kind)?;
        Ok(Node {
            kind,
            replica,
            standby,
            bus,
            shutdown,
            instance,
            heartbeat,
            reporter,
        })
    }

    /// The process's inputs are open: its heartbeats' start time is now (see
    /// [`HeartbeatSender::mark_start`]; the supervisor, whose decisions `rig replay` rebuilds
    /// from the heartbeats and lifecycle events it saw).
    pub fn inputs_open(&mut self) {
        self.heartbeat.mark_start();
    }

    /// No stop asked for.
    #[inline]
    pub fn running(&self) -> bool {
        !self.shutdown.requested()
    }

    /// Call once, in the loop's thread, just before the loop: from here on its allocations
    /// are counted ([`crate::alloc`]).
    pub fn enter_loop(&self) {
        crate::alloc::count_this_thread();
    }

    /// Nanoseconds until a heartbeat or snapshot is due, at least `min_ns` (no spinning).
    pub fn due_in_ns(&self, now: u64, min_ns: u64) -> u64 {
        self.heartbeat
            .due_in_ns(now)
            .min(self.reporter.due_in_ns(now))
            .max(min_ns)
    }

    /// Sends what is due: [`Node::beat`] and [`Node::report`].
    pub fn tick(
        &mut self,
        now: u64,
        cycles: u64,
        last_seq: u64,
        state: u8,
        recorders: &mut [&mut LatencyRecorder],
    ) {
        self.beat(now, cycles, last_seq, state);
        self.report(now, recorders);
    }

    /// A heartbeat, if one is due. `state` is process-specific (see `Heartbeat::state`).
    pub fn beat(&mut self, now: u64, cycles: u64, last_seq: u64, state: u8) {
        self.heartbeat.tick(now, cycles, last_seq, state);
    }

    /// Whether a latency snapshot is due (for a process that must lock a recorder first).
    pub fn report_due(&self, now: u64) -> bool {
        self.reporter.due_in_ns(now) == 0
    }

    /// The recorders' latency snapshots, if due.
    pub fn report(&mut self, now: u64, recorders: &mut [&mut LatencyRecorder]) {
        self.reporter.tick(now, recorders);
    }

    /// The last latency snapshot, on the way out (a short run is reported too).
    pub fn finish(&mut self, recorders: &mut [&mut LatencyRecorder]) {
        self.reporter.publish(recorders);
    }
}

/// The node (and display) name of instance `replica` of `kind`: `rig-controller`, and
/// `rig-controller.1` for the second of a standby pair.
pub fn node_name(kind: ProcessKind, replica: u8) -> String {
    if replica == 0 {
        kind.binary().to_string()
    } else {
        format!("{}.{replica}", kind.binary())
    }
}

/// The command line of the process named `binary`: `A`'s flags ([`CommonArgs`], and those of
/// its own), `--help` headed by `about`, and `--version`. The name and the version are the
/// same for every process this way ([`ProcessKind::binary`], the workspace's version); a bad
/// flag prints clap's message and exits 2, as a derived `Parser` does.
pub fn parse_args<A: clap::Args>(binary: &'static str, about: &'static str) -> A {
    let mut command = A::augment_args(clap::Command::new(binary))
        .version(env!("CARGO_PKG_VERSION"))
        .about(about);
    let mut matches = command.get_matches_mut();
    A::from_arg_matches_mut(&mut matches).unwrap_or_else(|e| e.format(&mut command).exit())
}

/// A process's whole `main`: its command line ([`parse_args`] under `kind`'s name), then
/// `run`, an error becoming one line and exit status 1 ([`exit_on_error`]).
pub fn main<A: clap::Args, E: Into<Error>>(
    kind: ProcessKind,
    about: &'static str,
    run: impl FnOnce(A) -> Result<(), E>,
) -> std::process::ExitCode {
    let args = parse_args(kind.binary(), about);
    exit_on_error(kind, || run(args))
}

/// Exit status of a `rig-io` whose port, inherited from `rig up`, was lost: `rig up` reopens
/// the port and starts it again (not a crash).
pub const EXIT_PORT_LOST: u8 = 3;

/// Runs `body` and turns an error into one line on stderr, `rig-<process>: error: ...`, and
/// exit status 1. `body` returns an [`Error`], or anything that becomes one (a `String`, for a
/// process not converted yet).
pub fn exit_on_error<E: Into<Error>>(
    kind: ProcessKind,
    body: impl FnOnce() -> Result<(), E>,
) -> std::process::ExitCode {
    match body() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let e: Error = e.into();
            eprintln!("{}: error: {e}", kind.binary());
            std::process::ExitCode::from(1)
        }
    }
}
