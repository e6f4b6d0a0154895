//! `rig arm` and `rig disarm`: one request to the supervisor each
//! ([`rig_launch::operator::request`]); its answer is printed, a refusal with its reason.

use rig_bus::msg::operator;
use rig_bus::{Bus, Instance};
use std::process::ExitCode;
use std::time::Duration;

/// `rig arm` (no options).
#[derive(clap::Args)]
pub struct ArmArgs {}

/// `rig disarm` (no options).
#[derive(clap::Args)]
pub struct DisarmArgs {}

impl ArmArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        request(instance, operator::ARM)
    }
}

impl DisarmArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        request(instance, operator::DISARM)
    }
}

fn request(instance: &Instance, code: u8) -> Result<ExitCode, String> {
    let bus = Bus::open(instance, "rig-operator").map_err(|e| e.to_string())?;
    let answer = rig_launch::operator::request(&bus, code, Duration::from_secs(2))?;
    println!("{answer}");
    Ok(ExitCode::SUCCESS)
}
