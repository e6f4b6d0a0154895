//! `rig estop [--clear]`: the e-stop ([`rig_launch::operator::estop`]) or its end
//! ([`rig_launch::operator::estop_clear`]); the lines are printed, and the exit is 1 when the
//! board was not reached (or the e-stop could not be cleared).

use rig_bus::{Bus, Instance};
use rig_launch::operator;
use std::process::ExitCode;
use std::time::Duration;

/// `rig estop`.
#[derive(clap::Args)]
pub struct EstopArgs {
    /// End the e-stop, after the board was power-cycled: supervisor disarmed, rig-io
    /// streaming again. Arming still needs `rig arm`.
    #[arg(long)]
    clear: bool,
}

impl EstopArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        let bus = Bus::open(instance, "rig-operator").map_err(|e| e.to_string())?;
        let (lines, ok) = if self.clear {
            match operator::estop_clear(&bus, Duration::from_secs(2)) {
                Ok(lines) => (lines, true),
                Err(lines) => (lines, false),
            }
        } else {
            let o = operator::estop(&bus, Duration::from_secs(1));
            (o.lines, o.board_reached)
        };
        for l in lines {
            println!("{l}");
        }
        Ok(if ok {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        })
    }
}
