//! Every message that crosses a process boundary, defined once.
//!
//! All types are fixed-size `#[repr(C)]` plain data so iceoryx2 can hand them over in shared
//! memory without copying or serialising. Enums travel as `u8` codes (see the `*Code` helpers),
//! because a Rust enum with an unexpected discriminant read from shared memory would be UB.
//! Every message carries the [`Stamp`] of the measurement it descends from, so any process can
//! compute sensor-to-self latency.

use iceoryx2::prelude::ZeroCopySend;

/// Identity of the measurement a message descends from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, ZeroCopySend)]
#[repr(C)]
pub struct Stamp {
    /// Sequence number assigned by `rig-io`, one per stream frame, starting at 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC time (ns) at which the frame's last byte was read by `rig-io`.
    pub t_rx_ns: u64,
}

/// Bits of [`Measurement::flags`].
pub mod measurement_flags {
    /// One or more frames were missing before this one (board time jumped).
    pub const GAP: u32 = 1 << 0;
    /// The board time wrapped around u32::MAX between the previous frame and this one.
    pub const TIME_WRAP: u32 = 1 << 1;
    /// First frame after `rig-io` (re)started or the link came back.
    pub const FIRST: u32 = 1 << 2;
    /// The board's clock went back: it was reset (power-cycled, browned out) since the
    /// previous frame. The supervisor disarms and waits for `rig arm`.
    pub const BOARD_RESET: u32 = 1 << 3;
    /// One read of the port brought more frames than the stall limit
    /// (`safety.max_consecutive_deadline_misses`): `rig-io`, or the board, stood still that
    /// long. The supervisor disarms as for any stall.
    pub const STALLED: u32 = 1 << 4;
}

/// Bits of [`State::flags`] and [`Command::flags`].
pub mod output_flags {
    /// The producer woke to a jump of more frames than the rig file's stall limit
    /// (`safety.max_consecutive_deadline_misses`): it stood still (SIGSTOP, a stuck call, a
    /// suspended machine) and this output is its first since. The supervisor disarms and
    /// never re-arms by itself after it.
    pub const STALLED: u8 = 1 << 0;
    /// A standby instance (`rig up --standby`) that is not warm yet: it computes every frame
    /// from the same inputs as its peer, but its output is not used until it has matched its
    /// peer's long enough (docs/STANDBY.md). Consumers skip such outputs.
    pub const WARMING: u8 = 1 << 1;
}

/// One stream frame from the board, converted to SI units. `rig/measurement`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Measurement {
    pub stamp: Stamp,
    /// Board time since power-up, unwrapped to 64 bits by `rig-io`, in s.
    pub t_board_s: f64,
    /// Passive joint angle (gymnast θ from hanging down; IWIP q1 from upright), rad.
    pub theta: f64,
    /// Actuated joint angle relative to the passive link (gymnast φ; IWIP wheel q2), rad.
    pub phi: f64,
    /// Motor torque from the current sense, N·m at the output shaft.
    pub tau_measured: f64,
    /// Board time as sent, ms (wraps at u32::MAX).
    pub t_board_ms: u32,
    /// Raw potentiometer counts, 0..=4095.
    pub theta_raw: u16,
    /// Raw current-sense counts, 0..=4095.
    pub tau_raw: u16,
    /// Raw encoder edges since board power-up.
    pub phi_raw: i32,
    /// Frames missing just before this one (from board time), count.
    pub missed_frames: u32,
    /// See [`measurement_flags`].
    pub flags: u32,
    pub _pad: u32,
}

/// Which estimator produced a [`State`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum EstimatorKind {
    Backward3 = 1,
    Levant = 2,
    Kalman = 3,
}

impl EstimatorKind {
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Self::Backward3),
            2 => Some(Self::Levant),
            3 => Some(Self::Kalman),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Backward3 => "backward3",
            Self::Levant => "levant",
            Self::Kalman => "kalman",
        }
    }
}

/// Estimated plant state. `rig/state`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct State {
    pub stamp: Stamp,
    /// Board time of the measurement, s.
    pub t_board_s: f64,
    /// Passive joint angle, rad.
    pub theta: f64,
    /// Actuated joint angle, rad.
    pub phi: f64,
    /// Passive joint rate, rad/s.
    pub theta_dot: f64,
    /// Actuated joint rate, rad/s.
    pub phi_dot: f64,
    /// Passive joint acceleration where estimated (else NaN), rad/s².
    pub theta_ddot: f64,
    /// Actuated joint acceleration where estimated (else NaN), rad/s².
    pub phi_ddot: f64,
    /// [`EstimatorKind`] code.
    pub estimator: u8,
    /// 1 once the estimator has enough history for its rates to mean something.
    pub valid: u8,
    /// See [`output_flags`].
    pub flags: u8,
    /// Which instance produced it: 0, or 1 for the second of a standby pair.
    pub replica: u8,
    pub _pad: [u8; 4],
}

/// Controller modes carried in [`Command::mode`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ControllerMode {
    /// Holding zero torque (waiting for valid state, or no law selected).
    Idle = 0,
    SwingUp = 1,
    Balance = 2,
    /// IWIP RISE stabilisation.
    Rise = 3,
    /// A simple test law (scenario sanity checks, benchmarks).
    Test = 4,
}

impl ControllerMode {
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Idle),
            1 => Some(Self::SwingUp),
            2 => Some(Self::Balance),
            3 => Some(Self::Rise),
            4 => Some(Self::Test),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::SwingUp => "swing-up",
            Self::Balance => "balance",
            Self::Rise => "rise",
            Self::Test => "test",
        }
    }
}

/// Number of controller-internal signals carried for plotting.
pub const COMMAND_SIGNALS: usize = 6;

/// The controller's request. `rig/command`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Command {
    pub stamp: Stamp,
    /// Requested motor torque, N·m at the output shaft (not yet limited).
    pub tau_request: f64,
    /// CLOCK_MONOTONIC ns at which the controller read `rig/actuation` before this step (0:
    /// not known). The answers decided before it are those it could have fed its law with:
    /// `rig replay` hands its law the same ones (the frame's receive time, used before, is too
    /// early by the estimator's step and any stall).
    pub t_answers_ns: u64,
    /// Internal signals worth plotting; their meaning depends on `mode` (e.g. energy in J,
    /// RISE error e2, integral term ν, reference φ_d in rad). Unused slots are 0.
    pub signals: [f64; COMMAND_SIGNALS],
    /// [`ControllerMode`] code.
    pub mode: u8,
    /// See [`output_flags`].
    pub flags: u8,
    /// Which instance produced it: 0, or 1 for the second of a standby pair.
    pub replica: u8,
    pub _pad: [u8; 5],
}

/// Reason codes for [`Actuation::reason`] and [`SafetyEvent::reason`].
pub mod reason {
    pub const NONE: u8 = 0;
    pub const OPERATOR_ARM: u8 = 1;
    pub const OPERATOR_DISARM: u8 = 2;
    pub const ESTOP: u8 = 3;
    pub const STALE_MEASUREMENT: u8 = 4;
    pub const STALE_STATE: u8 = 5;
    pub const CONTROLLER_LOST: u8 = 6;
    pub const ESTIMATOR_LOST: u8 = 7;
    pub const NON_FINITE: u8 = 8;
    pub const DEADLINE_MISSES: u8 = 9;
    pub const MECHANICAL_STOP: u8 = 10;
    pub const OUTSIDE_ENVELOPE: u8 = 11;
    pub const PROCESS_MISSING: u8 = 12;
    pub const TORQUE_LIMITED: u8 = 13;
    pub const AUTO_REARM: u8 = 14;
    pub const STARTUP: u8 = 15;
    pub const ALREADY: u8 = 16;
    pub const NO_COMMAND: u8 = 17;
    /// A process of the control path stood still for longer than the stall limit.
    pub const STALL: u8 = 18;
    /// The board was reset (its clock went back).
    pub const BOARD_RESET: u8 = 19;
    /// The operator cleared a latched e-stop (`rig estop --clear`).
    pub const ESTOP_CLEARED: u8 = 20;
    /// A supervisor started beside its armed standby peer joined armed (docs/STANDBY.md).
    pub const JOINED_PEER: u8 = 21;
    /// The warm standby peer disarmed (or refused an arm this one took): followed, so the
    /// disarm holds when that peer then dies or hangs (docs/STANDBY.md).
    pub const PEER_DISARMED: u8 = 22;

    /// Human-readable name of a reason code.
    pub fn name(code: u8) -> &'static str {
        match code {
            NONE => "none",
            OPERATOR_ARM => "operator arm",
            OPERATOR_DISARM => "operator disarm",
            ESTOP => "e-stop",
            STALE_MEASUREMENT => "stale measurement",
            STALE_STATE => "stale state",
            CONTROLLER_LOST => "controller lost",
            ESTIMATOR_LOST => "estimator lost",
            NON_FINITE => "non-finite value",
            DEADLINE_MISSES => "repeated deadline misses",
            MECHANICAL_STOP => "mechanical stop reached",
            OUTSIDE_ENVELOPE => "plant outside arm envelope",
            PROCESS_MISSING => "required process not alive",
            TORQUE_LIMITED => "torque limited",
            AUTO_REARM => "automatic re-arm",
            STARTUP => "start-up",
            ALREADY => "already in that state",
            NO_COMMAND => "no command for this frame",
            STALL => "stall",
            BOARD_RESET => "board reset",
            ESTOP_CLEARED => "e-stop cleared",
            JOINED_PEER => "joined its armed standby peer",
            PEER_DISARMED => "its standby peer disarmed",
            _ => "unknown",
        }
    }
}

/// What `rig-io` must apply. `rig/actuation`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Actuation {
    pub stamp: Stamp,
    /// Torque to apply, already limited, N·m at the output shaft. Always 0 when not armed.
    pub tau: f64,
    /// The largest |τ| this supervisor lets through now (its `safety.torque_limit_nm`), N·m.
    /// Under `rig up --standby`, rig-io holds an answer that goes out without its peer's (a
    /// late peer) to the peer's limit, so the lower limit binds on every frame.
    pub tau_limit: f64,
    /// CLOCK_MONOTONIC ns at which the supervisor decided it: when the frame's command came,
    /// or when its deadline expired. With the frame's `t_rx_ns` this places the command in
    /// the supervisor's own time line, which `rig replay` needs to reproduce its decisions.
    pub t_ns: u64,
    /// 1 when armed.
    pub armed: u8,
    /// 1 when the e-stop is latched: `rig-io` sends `X` to the board.
    pub estop: u8,
    /// A [`reason`] code for the latest limiting or disarm.
    pub reason: u8,
    /// See [`output_flags`] (`WARMING`: a standby supervisor not yet warm; rig-io skips it).
    pub flags: u8,
    /// Which supervisor decided it: 0, or 1 for the second of a standby pair.
    pub replica: u8,
    pub _pad: [u8; 3],
}

/// Supervisor states in [`SafetyEvent`].
pub mod arm_state {
    pub const DISARMED: u8 = 0;
    pub const ARMED: u8 = 1;
    pub const ESTOPPED: u8 = 2;

    pub fn name(code: u8) -> &'static str {
        match code {
            DISARMED => "disarmed",
            ARMED => "armed",
            ESTOPPED => "e-stopped",
            _ => "unknown",
        }
    }
}

/// Fixed-capacity UTF-8 text for messages (truncated on a char boundary).
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct Text<const N: usize> {
    pub len: u16,
    pub bytes: [u8; N],
}

impl<const N: usize> Default for Text<N> {
    fn default() -> Self {
        Self {
            len: 0,
            bytes: [0; N],
        }
    }
}

impl<const N: usize> Text<N> {
    pub fn new(s: &str) -> Self {
        let mut t = Self::default();
        t.set(s);
        t
    }
    pub fn set(&mut self, s: &str) {
        let mut end = s.len().min(N);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        self.bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
        self.len = end as u16;
    }
    pub fn as_str(&self) -> &str {
        let len = (self.len as usize).min(N);
        core::str::from_utf8(&self.bytes[..len]).unwrap_or("<invalid utf-8>")
    }
}

/// `write!` into a [`Text`] without allocating (what does not fit is dropped at a char
/// boundary): the control loops format refusals this way.
impl<const N: usize> core::fmt::Write for Text<N> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let len = (self.len as usize).min(N);
        let mut end = s.len().min(N - len);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        self.bytes[len..len + end].copy_from_slice(&s.as_bytes()[..end]);
        self.len = (len + end) as u16;
        Ok(())
    }
}

impl<const N: usize> core::fmt::Debug for Text<N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// An arm/disarm transition or an answer to an operator request. `rig/safety`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SafetyEvent {
    /// CLOCK_MONOTONIC, ns.
    pub t_ns: u64,
    /// Measurement in force when it happened.
    pub stamp: Stamp,
    /// The [`OperatorRequest::id`] this answers, 0 if spontaneous.
    pub request_id: u64,
    /// [`arm_state`] before.
    pub from: u8,
    /// [`arm_state`] after (equal to `from` for a refusal).
    pub to: u8,
    /// [`reason`] code.
    pub reason: u8,
    /// 1 when this answers a request that was refused.
    pub refused: u8,
    /// Which supervisor said it: 0, or 1 for the second of a standby pair (`rig arm` needs
    /// the answer of each).
    pub replica: u8,
    /// 1 when the supervisor that said it runs as one of a standby pair (`--standby`):
    /// `rig arm` then waits for the other's answer too; 0 alone, where the first answer is
    /// the answer.
    pub pair: u8,
    pub _pad: [u8; 2],
    /// Details for people, e.g. "theta_dot=NaN" or "controller heartbeat 35 ms old".
    pub detail: Text<96>,
}

/// The transition for people, as the operator is answered (`rig arm`, the live view):
/// `disarmed -> armed: operator arm`, with ` (detail)` when there is one.
impl core::fmt::Display for SafetyEvent {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} -> {}: {}",
            arm_state::name(self.from),
            arm_state::name(self.to),
            reason::name(self.reason)
        )?;
        match self.detail.as_str() {
            "" => Ok(()),
            detail => write!(f, " ({detail})"),
        }
    }
}

/// Operator requests in [`OperatorRequest::request`].
pub mod operator {
    pub const ARM: u8 = 1;
    pub const DISARM: u8 = 2;
    pub const ESTOP: u8 = 3;
    /// Ask for the current state without changing it.
    pub const QUERY: u8 = 4;
    /// Clear a latched e-stop (after the board was power-cycled): e-stopped -> disarmed.
    pub const ESTOP_CLEAR: u8 = 5;
}

/// From `rig arm|disarm|estop` to the supervisor. `rig/operator`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct OperatorRequest {
    /// CLOCK_MONOTONIC, ns.
    pub t_ns: u64,
    /// Non-zero id chosen by the requester; the answer on `rig/safety` carries it.
    pub id: u64,
    /// An [`operator`] code.
    pub request: u8,
    pub _pad: [u8; 7],
}

/// Capacity of a serialised histogram in [`LatencySnapshot`].
pub const LATENCY_SNAPSHOT_BYTES: usize = 12 * 1024;

/// A cumulative latency histogram of one stage, hdrhistogram V2 serialised. `rig/latency/<p>`.
#[derive(Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct LatencySnapshot {
    /// CLOCK_MONOTONIC, ns, when taken.
    pub t_ns: u64,
    /// CLOCK_MONOTONIC, ns, when the histogram started (process start).
    pub t_start_ns: u64,
    /// Number of recorded values.
    pub count: u64,
    /// Values that exceeded the deadline of this stage, count.
    pub deadline_misses: u64,
    /// pid of the publishing process.
    pub pid: u32,
    /// Length of `data` in use, bytes.
    pub len: u32,
    /// Stage name, e.g. `io.loop` or `controller`.
    pub stage: Text<32>,
    pub _pad: [u8; 6],
    /// V2 serialised hdrhistogram, values in ns.
    pub data: [u8; LATENCY_SNAPSHOT_BYTES],
}

impl core::fmt::Debug for LatencySnapshot {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LatencySnapshot")
            .field("stage", &self.stage)
            .field("count", &self.count)
            .field("len", &self.len)
            .finish()
    }
}

/// The simulated true state, for scoring runs. `rig/truth`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Truth {
    /// Simulated time since the simulator started, s.
    pub t_sim_s: f64,
    /// Board time stamp of the frame this truth belongs to, ms.
    pub t_board_ms: u32,
    /// Duty currently applied by the simulated board, percent.
    pub duty: u8,
    /// Direction currently applied (1 = positive torque).
    pub direction: u8,
    /// 1 once `X` has latched the simulated board.
    pub stopped: u8,
    /// 1 while the board's port exists (0 while `rig chaos` or `rig sim unplug` has pulled it).
    pub linked: u8,
    /// Passive joint angle, rad.
    pub theta: f64,
    /// Actuated joint angle, rad.
    pub phi: f64,
    /// Passive joint rate, rad/s.
    pub theta_dot: f64,
    /// Actuated joint rate, rad/s.
    pub phi_dot: f64,
    /// Torque the motor applies, N·m at the output.
    pub tau_applied: f64,
    /// External push on the passive joint, N·m.
    pub tau_push: f64,
    /// Total mechanical energy, J.
    pub energy: f64,
    /// Duty commands (`$F`) the board executed since the simulator started (wraps): one that
    /// did not grow from the previous frame's truth marks a frame without a fresh command.
    pub duty_commands: u32,
    pub _pad: [u8; 4],
}

/// Processes of the stack, in [`Heartbeat::process`] and [`Lifecycle::process`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum ProcessKind {
    Io = 1,
    Estimator = 2,
    Controller = 3,
    Supervisor = 4,
    Logger = 5,
    Simplant = 6,
    Launcher = 7,
    /// `rig-bridge`: the Foxglove WebSocket live view (not on the control path, not in
    /// [`ProcessKind::STACK`]: `rig up` adds it unless told `--foxglove off`).
    Bridge = 8,
}

impl ProcessKind {
    /// All processes `rig up` starts, in start order.
    pub const STACK: [ProcessKind; 6] = [
        ProcessKind::Simplant,
        ProcessKind::Io,
        ProcessKind::Estimator,
        ProcessKind::Controller,
        ProcessKind::Supervisor,
        ProcessKind::Logger,
    ];

    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Self::Io),
            2 => Some(Self::Estimator),
            3 => Some(Self::Controller),
            4 => Some(Self::Supervisor),
            5 => Some(Self::Logger),
            6 => Some(Self::Simplant),
            7 => Some(Self::Launcher),
            8 => Some(Self::Bridge),
            _ => None,
        }
    }
    /// Short name: `io`, `estimator`, …
    pub fn name(self) -> &'static str {
        match self {
            Self::Io => "io",
            Self::Estimator => "estimator",
            Self::Controller => "controller",
            Self::Supervisor => "supervisor",
            Self::Logger => "logger",
            Self::Simplant => "simplant",
            Self::Launcher => "launcher",
            Self::Bridge => "bridge",
        }
    }
    /// Binary name: `rig-io`, …
    pub fn binary(self) -> &'static str {
        match self {
            Self::Io => "rig-io",
            Self::Estimator => "rig-estimator",
            Self::Controller => "rig-controller",
            Self::Supervisor => "rig-supervisor",
            Self::Logger => "rig-logger",
            Self::Simplant => "rig-simplant",
            Self::Launcher => "rig",
            Self::Bridge => "rig-bridge",
        }
    }
    pub fn from_name(name: &str) -> Option<Self> {
        let name = name.strip_prefix("rig-").unwrap_or(name);
        [
            Self::Io,
            Self::Estimator,
            Self::Controller,
            Self::Supervisor,
            Self::Logger,
            Self::Simplant,
            Self::Launcher,
            Self::Bridge,
        ]
        .into_iter()
        .find(|p| p.name() == name)
    }
}

/// Liveness of one process, sent at [`crate::HEARTBEAT_PERIOD`]. `rig/heartbeat`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct Heartbeat {
    /// CLOCK_MONOTONIC, ns.
    pub t_ns: u64,
    /// CLOCK_MONOTONIC, ns, when the process started (the supervisor: when its inputs were
    /// open, which is where `rig replay` starts feeding it).
    pub t_start_ns: u64,
    /// Cycles (frames handled) since start.
    pub cycles: u64,
    /// Newest measurement seq this process has handled.
    pub last_seq: u64,
    /// pid.
    pub pid: u32,
    /// How often `rig up` restarted this process (from `RIG_RESTART_COUNT`).
    pub restarts: u32,
    /// [`ProcessKind`] code.
    pub process: u8,
    /// Process-specific state (supervisor: [`arm_state`]; io: [`io_state`]).
    pub state: u8,
    /// Which instance: 0, or 1 for the second of a standby pair (`rig up --standby`).
    pub replica: u8,
    pub _pad: [u8; 5],
    /// Heap allocations since start ([`crate::alloc`]); [`NOT_COUNTED`] when the process does
    /// not count them. Constant while a loop runs without allocating.
    pub allocations: u64,
}

/// Heartbeat `state` of `rig-io`.
pub mod io_state {
    /// The port is not open, or the board is silent.
    pub const LINK_DOWN: u8 = 0;
    /// Frames arriving.
    pub const LINK_UP: u8 = 1;
    /// The standby of a pair (`rig up --standby`): watching, never touching the port.
    pub const STANDBY: u8 = 2;
}

/// [`Heartbeat::allocations`] of a process that does not count its allocations.
pub const NOT_COUNTED: u64 = u64::MAX;

/// Heartbeat `state` of `rig-logger`.
pub mod logger_state {
    /// A file is open and the last write went through.
    pub const WRITING: u8 = 0;
    /// Nothing is being kept: no file could be opened, or writing fails (a full disk). The
    /// logger keeps running, counts what it cannot write and tries again every second.
    pub const NOT_WRITING: u8 = 1;
}

/// Heartbeat `state` of `rig-simplant`: 0 = idle (not streaming), 1 = streaming, 2 = `X`
/// latched; +4 in lock-step.
pub mod simplant_state {
    /// Not streaming.
    pub const IDLE: u8 = 0;
    /// Streaming.
    pub const STREAMING: u8 = 1;
    /// `X` latched.
    pub const STOPPED: u8 = 2;
    /// Added in lock-step mode.
    pub const LOCK_STEP: u8 = 4;
    /// Added while simulated time stands at the arming gate (`--arm-gate-s`).
    pub const AT_GATE: u8 = 8;
}

/// Shortest gap between two `IoStatus` messages published because of a new deadline miss, ns:
/// a miss is on the bus within this time (plus a frame) of happening.
pub const MISS_STATUS_GAP_NS: u64 = 50_000_000;

/// Counters of the board link, from `rig-io`, once a second, on link changes and (at most every
/// [`MISS_STATUS_GAP_NS`]) when a frame misses its deadline. `rig/io/status`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct IoStatus {
    /// CLOCK_MONOTONIC, ns.
    pub t_ns: u64,
    /// Stream frames parsed.
    pub frames: u64,
    /// Echo lines received from the board.
    pub echoes: u64,
    /// Lines that failed to parse.
    pub malformed: u64,
    /// Lines longer than the framer's buffer.
    pub overlong: u64,
    /// Bytes outside any line.
    pub garbage_bytes: u64,
    /// Values outside their range (e.g. ADC > 4095).
    pub out_of_range: u64,
    /// Frames missing according to board time.
    pub missed_frames: u64,
    /// Board time wrap-arounds seen.
    pub time_wraps: u64,
    /// Frames whose actuation did not arrive before the deadline:
    /// `superseded + answer_timeouts`.
    pub deadline_misses: u64,
    /// Of `deadline_misses`: frames a newer frame replaced before they were answered (two
    /// frames in one read — the board, or the simulator after a stall of its own, sent them
    /// back to back, or rig-io read the port late).
    pub superseded: u64,
    /// Of `deadline_misses`: frames whose deadline passed with no actuation.
    pub answer_timeouts: u64,
    /// Actuations for a frame that had already missed its deadline (the stack was late, not
    /// silent).
    pub late_actuations: u64,
    /// Echoes that matched no command waiting for its echo.
    pub echo_mismatches: u64,
    /// Commands whose echo did not come within the echo timeout.
    pub echo_missing: u64,
    /// Times the watchdog sent duty 0 on its own.
    pub watchdog_zero: u64,
    /// Of `watchdog_zero`: those that took non-zero (or unknown) duty away.
    pub watchdog_cuts: u64,
    /// Commands written to the board.
    pub commands_sent: u64,
    /// Times the link went down.
    pub link_losses: u64,
    /// 1 when the port is open and frames arrive.
    pub link_up: u8,
    /// An [`io_estop`] code: where the e-stop stands at the board.
    pub estop: u8,
    pub _pad: [u8; 6],
    /// Port path.
    pub port: Text<62>,
}

/// Codes of [`IoStatus::estop`].
pub mod io_estop {
    /// No e-stop latched.
    pub const NONE: u8 = 0;
    /// Latched, `X` not written yet (the link is down): it goes out as soon as the link is back.
    pub const PENDING: u8 = 1;
    /// `X` written to the port.
    pub const SENT: u8 = 2;
    /// The board echoed `$X`: it is stopped.
    pub const CONFIRMED: u8 = 3;

    pub fn name(code: u8) -> &'static str {
        match code {
            NONE => "none",
            PENDING => "latched, not yet sent (link down)",
            SENT => "X sent",
            CONFIRMED => "X confirmed by the board",
            _ => "unknown",
        }
    }
}

/// Lifecycle events of processes, from `rig up`. `rig/lifecycle`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct Lifecycle {
    /// CLOCK_MONOTONIC, ns.
    pub t_ns: u64,
    /// pid of the process concerned.
    pub pid: u32,
    /// Exit code if it exited, or -signal if killed, else 0.
    pub status: i32,
    /// Restarts so far.
    pub restarts: u32,
    /// [`ProcessKind`] code.
    pub process: u8,
    /// A [`lifecycle_event`] code.
    pub event: u8,
    /// Which instance: 0, or 1 for the second of a standby pair.
    pub replica: u8,
    pub _pad: [u8; 1],
    /// The line `rig up` printed.
    pub text: Text<110>,
}

/// Codes of [`Lifecycle::event`].
pub mod lifecycle_event {
    pub const STARTED: u8 = 1;
    pub const EXITED: u8 = 2;
    pub const RESTARTED: u8 = 3;
    pub const GAVE_UP: u8 = 4;
    pub const STOPPED: u8 = 5;
    /// Its heartbeat was older than the rig file's `timing.heartbeat_timeout_ms`: killed.
    pub const HUNG: u8 = 6;
}

/// A fault the simulated board is asked to act out (`rig chaos`, `rig sim`). Only
/// `rig-simplant` listens; a real board never sees it. `rig/sim/control`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct SimControl {
    /// CLOCK_MONOTONIC, ns, when it was sent.
    pub t_ns: u64,
    /// Request id (the simulator acts once per id).
    pub id: u64,
    /// For [`sim_action::UNPLUG`]: how long the port stays away, ms.
    pub duration_ms: u32,
    /// A [`sim_action`] code.
    pub action: u8,
    pub _pad: [u8; 3],
}

/// Codes of [`SimControl::action`].
pub mod sim_action {
    /// The board power-cycles: duty 0, streaming off, board clock back to 0, `X` released.
    /// The plant keeps moving.
    pub const POWER_CYCLE: u8 = 1;
    /// The port disappears (pty closed, link removed) for `duration_ms`, then comes back at
    /// the same link. The board keeps running, and keeps its duty, as a real board whose USB
    /// cable was pulled.
    pub const UNPLUG: u8 = 2;
    /// The plant goes back to the rig file's initial state (angles and rates; the backlash
    /// gap closed), as if put back by hand. The board, its clock and its duty are untouched.
    pub const RESET: u8 = 3;
}

/// Codes of [`ParamRequest::op`].
pub mod param_op {
    /// Every run-time parameter: one [`super::ParamEvent`] per key (status `INFO`).
    pub const LIST: u8 = 1;
    /// One key's current value and bounds.
    pub const GET: u8 = 2;
    /// Change one key (checked against its bounds by the process that owns it).
    pub const SET: u8 = 3;
}

/// Codes of [`ParamEvent::status`].
pub mod param_status {
    /// An answer to a list or get: the key's current value, unchanged.
    pub const INFO: u8 = 0;
    /// A set was applied (`value` is in force from frame `applied_seq` on).
    pub const APPLIED: u8 = 1;
    /// A set was refused: `detail` names the bound (or why), nothing changed.
    pub const REFUSED: u8 = 2;
    /// A set was accepted and its new gains are being computed off the control path; an
    /// `APPLIED` (or `REFUSED`) with the same request id follows.
    pub const PENDING: u8 = 3;
    /// No process owns that key (or it is not declared run-time in the rig file).
    pub const UNKNOWN: u8 = 4;

    pub fn name(code: u8) -> &'static str {
        match code {
            INFO => "info",
            APPLIED => "applied",
            REFUSED => "refused",
            PENDING => "pending",
            UNKNOWN => "unknown key",
            _ => "unknown",
        }
    }
}

/// Longest run-time parameter key, bytes (e.g. `controller.swing_up.energy_offset_j`).
pub const PARAM_KEY_BYTES: usize = 54;

/// A run-time parameter request from `rig param` or `rig-bridge` (Foxglove's Parameters
/// panel) to the process that owns the key. `rig/param/request`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ParamRequest {
    /// CLOCK_MONOTONIC, ns.
    pub t_ns: u64,
    /// Non-zero id chosen by the requester; every answer on `rig/params` carries it.
    pub id: u64,
    /// New value for a set, in the key's unit.
    pub value: f64,
    /// A [`param_op`] code.
    pub op: u8,
    /// Who asks: a [`ProcessKind`] code (launcher = `rig param`, bridge = a Foxglove client).
    pub source: u8,
    pub _pad: [u8; 6],
    /// The dotted rig-file key (empty for a list).
    pub key: Text<PARAM_KEY_BYTES>,
}

/// A run-time parameter's value, bounds and unit, as an answer or a change. Every applied
/// change is one of these, so the MCAP (`/rig/params`) records each one. `rig/params`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ParamEvent {
    /// CLOCK_MONOTONIC, ns.
    pub t_ns: u64,
    /// The [`ParamRequest::id`] this answers (0: none).
    pub request_id: u64,
    /// Measurement seq of the frame from which an applied value is in force (0 otherwise).
    pub applied_seq: u64,
    /// Current value (after an applied set: the new one), in `unit`.
    pub value: f64,
    /// Value before an applied set (else equal to `value`).
    pub previous: f64,
    /// Lowest value allowed.
    pub min: f64,
    /// Highest value allowed.
    pub max: f64,
    /// A [`param_status`] code.
    pub status: u8,
    /// Owner: a [`ProcessKind`] code.
    pub owner: u8,
    /// Who asked: a [`ProcessKind`] code (0 when not an answer).
    pub source: u8,
    /// Index of this key in a list answer and how many keys the owner has.
    pub index: u8,
    pub count: u8,
    pub _pad: [u8; 1],
    /// The dotted rig-file key.
    pub key: Text<PARAM_KEY_BYTES>,
    /// Unit, e.g. `J`, `N m`, `1/(N m)^2`.
    pub unit: Text<22>,
    /// Why a set was refused (naming the bound), or empty.
    pub detail: Text<96>,
}

/// Layout of every message, checked at compile time. The processes of a stack may come from
/// different builds (one restarted after a rebuild): a field added, moved or widened must
/// change these numbers on purpose, never by accident. Every message is 8-aligned, its size a
/// multiple of 8, its padding explicit (`_pad` fields), and the stamp, where there is one,
/// first.
const _: () = {
    use core::mem::{align_of, offset_of, size_of};
    macro_rules! layout {
        ($($t:ty => $size:expr),* $(,)?) => {$(
            assert!(size_of::<$t>() == $size, concat!("size of ", stringify!($t), " changed"));
            assert!(align_of::<$t>() == 8, concat!("alignment of ", stringify!($t), " changed"));
        )*};
    }
    layout!(
        Stamp => 16,
        Measurement => 72,
        State => 80,
        Command => 88,
        Actuation => 48,
        SafetyEvent => 144,
        OperatorRequest => 24,
        LatencySnapshot => 12368,
        Truth => 80,
        Heartbeat => 56,
        IoStatus => 224,
        Lifecycle => 136,
        SimControl => 24,
        ParamRequest => 88,
        ParamEvent => 240,
    );
    assert!(offset_of!(Measurement, stamp) == 0);
    assert!(offset_of!(State, stamp) == 0);
    assert!(offset_of!(Command, stamp) == 0);
    assert!(offset_of!(Actuation, stamp) == 0);
    assert!(offset_of!(SafetyEvent, stamp) == 8);
    assert!(offset_of!(Measurement, flags) == 64);
    assert!(offset_of!(State, flags) == 74);
    assert!(offset_of!(Command, flags) == 81);
    assert!(offset_of!(Truth, linked) == 15);
    assert!(offset_of!(IoStatus, estop) == 153);
    // Text<N> is a u16 length and N bytes: N + 2 rounded up to 2.
    assert!(size_of::<Text<62>>() == 64 && size_of::<Text<110>>() == 112);
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_safety_event_reads_as_its_transition_and_detail() {
        let mut e = SafetyEvent {
            from: arm_state::DISARMED,
            to: arm_state::ARMED,
            reason: reason::OPERATOR_ARM,
            ..Default::default()
        };
        assert_eq!(e.to_string(), "disarmed -> armed: operator arm");
        e.detail.set("theta_dot=NaN");
        assert_eq!(
            e.to_string(),
            "disarmed -> armed: operator arm (theta_dot=NaN)"
        );
    }
}
