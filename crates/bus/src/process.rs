//! What every process does at start: common flags, joining the instance, real-time setup,
//! signal handlers. Keeps each process's `main` thin and their start-up identical.

use crate::bus::{Bus, BusError};
use crate::heartbeat::HeartbeatSender;
use crate::instance::Instance;
use crate::latency::{LatencyRecorder, LatencyReporter};
use crate::msg::ProcessKind;
use crate::rt::{self, RealtimeRequest};
use crate::shutdown::Shutdown;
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
}

/// A started process: its bus and its shutdown flag.
pub struct Started {
    pub bus: Bus,
    pub shutdown: Shutdown,
    pub instance: Instance,
}

/// Installs signal handlers, joins the instance, and applies the real-time request (which
/// prints one warning line if refused).
pub fn start(
    kind: ProcessKind,
    args: &CommonArgs,
    realtime: &RealtimeRequest,
) -> Result<Started, String> {
    let shutdown = Shutdown::install();
    let instance = Instance::resolve(args.instance.as_deref()).map_err(|e| e.to_string())?;
    let bus = Bus::open(&instance, kind.binary()).map_err(|e| e.to_string())?;
    rt::apply(kind.binary(), realtime);
    Ok(Started {
        bus,
        shutdown,
        instance,
    })
}

/// Exit status of a `rig-io` whose port, inherited from `rig up`, was lost: `rig up` reopens
/// the port and starts it again (not a crash).
pub const EXIT_PORT_LOST: u8 = 3;

/// Runs `body` and turns an error into one line on stderr and exit status 1.
pub fn exit_on_error(
    kind: ProcessKind,
    body: impl FnOnce() -> Result<(), String>,
) -> std::process::ExitCode {
    match body() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{}: error: {e}", kind.binary());
            std::process::ExitCode::from(1)
        }
    }
}

/// What every process does besides its work: heartbeats and once-a-second latency snapshots,
/// and how long it may sleep before one of them is due.
pub struct Housekeeping {
    heartbeat: HeartbeatSender,
    reporter: LatencyReporter,
}

impl Housekeeping {
    /// `heartbeat_period_ms`: the rig file's `timing.heartbeat_period_ms`.
    pub fn new(bus: &Bus, kind: ProcessKind, heartbeat_period_ms: u32) -> Result<Self, BusError> {
        Ok(Self {
            heartbeat: HeartbeatSender::new(bus, kind, heartbeat_period_ms)?,
            reporter: LatencyReporter::new(bus, kind)?,
        })
    }

    /// Nanoseconds until a heartbeat or snapshot is due, at least `min_ns` (no spinning).
    pub fn due_in_ns(&self, now: u64, min_ns: u64) -> u64 {
        self.heartbeat
            .due_in_ns(now)
            .min(self.reporter.due_in_ns(now))
            .max(min_ns)
    }

    /// Sends what is due. `state` is process-specific (see `Heartbeat::state`).
    pub fn tick(
        &mut self,
        now: u64,
        cycles: u64,
        last_seq: u64,
        state: u8,
        recorders: &mut [&mut LatencyRecorder],
    ) {
        self.heartbeat.tick(now, cycles, last_seq, state);
        self.reporter.tick(now, recorders);
    }
}
