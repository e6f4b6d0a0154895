//! `rig ports`: the serial ports the system lists, one a line with its kind.

use std::process::ExitCode;

/// `rig ports` (no options).
#[derive(clap::Args)]
pub struct PortsArgs {}

impl PortsArgs {
    pub fn run(&self) -> Result<ExitCode, String> {
        let ports = serialport::available_ports().map_err(|e| e.to_string())?;
        if ports.is_empty() {
            println!("no serial ports found");
        }
        for p in ports {
            println!("{}  {:?}", p.port_name, p.port_type);
        }
        Ok(ExitCode::SUCCESS)
    }
}
