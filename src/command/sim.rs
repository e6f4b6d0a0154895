//! `rig sim`: faults of the simulated board, on demand (`rig/sim/control`): a power cycle (a
//! board browning out while its USB adapter stays up) and an unplug (the port disappears for a
//! while), and putting the simulated plant back at its initial state (`rig sim reset`).
//! Refused, with the reason, where no simulated board runs: a real board cannot be
//! power-cycled, or its pendulum put back, from here.

use rig_bus::msg::{sim_action, Heartbeat, ProcessKind};
use rig_bus::{now_ns, Bus, Instance};
use std::process::ExitCode;
use std::time::Duration;

/// `rig sim`.
#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    #[command(subcommand)]
    cmd: SimCmd,
}

impl SimArgs {
    /// Sends the request and prints the line saying so.
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        let bus = Bus::open(instance, "rig-sim").map_err(|e| e.to_string())?;
        println!("{}", request(&bus, &self.cmd)?);
        Ok(ExitCode::SUCCESS)
    }
}

/// `rig sim ...`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum SimCmd {
    /// The simulated board power-cycles: duty 0, streaming off, its clock and encoder count
    /// back to 0, a latched X released. The plant keeps moving; rig-io sees a board reset.
    PowerCycle,
    /// The simulated board's port disappears (pty closed, link removed) and comes back.
    Unplug {
        /// How long it stays away, ms (10..=10000).
        #[arg(long, default_value_t = 500)]
        ms: u32,
    },
    /// The simulated plant goes back to the rig file's initial state (angles and rates), as if
    /// put back by hand; the board and the stack go on. Disarm first: an armed controller sees
    /// its plant jump.
    Reset,
}

/// Whether a simulated board of this instance sent a heartbeat within `within`.
pub fn simulator_alive(bus: &Bus, within: Duration) -> Result<bool, String> {
    let beats = bus.reader::<Heartbeat>(128).map_err(|e| e.to_string())?;
    let end = now_ns() + within.as_nanos() as u64;
    loop {
        let mut seen = false;
        beats.drain(|h| seen |= h.process == ProcessKind::Simplant as u8);
        if seen {
            return Ok(true);
        }
        if now_ns() >= end {
            return Ok(false);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Sends the request; the line to print.
pub fn request(bus: &Bus, cmd: &SimCmd) -> Result<String, String> {
    // Heartbeats come every 20 ms by default; a quarter second is plenty.
    if !simulator_alive(bus, Duration::from_millis(250))? {
        return Err(format!(
            "no simulated board in instance {:?} (rig-simplant is not running; a real board \
             cannot be power-cycled, unplugged or reset from here)",
            bus.instance().name()
        ));
    }
    let (action, ms, what) = match cmd {
        SimCmd::PowerCycle => (sim_action::POWER_CYCLE, 0, "power cycle".to_string()),
        SimCmd::Unplug { ms } => (sim_action::UNPLUG, *ms, format!("unplug for {ms} ms")),
        SimCmd::Reset => (sim_action::RESET, 0, "plant reset".to_string()),
    };
    let id = rig_bus::sim_control::request(bus, action, ms)?;
    Ok(format!("simulated board: {what} requested (id {id:#x})"))
}
