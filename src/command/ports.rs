//! `rig ports`: the serial ports sysfs knows, one a line: device, driver, USB ids and product,
//! and the FTDI latency timer with the command that lowers it when it is above 1 ms
//! (docs/SERIAL.md; [`rig_port::lowlat`] does the work).

use std::path::Path;
use std::process::ExitCode;

use rig_port::lowlat;

/// `rig ports` (no options).
#[derive(clap::Args)]
pub struct PortsArgs {}

impl PortsArgs {
    pub fn run(&self) -> Result<ExitCode, String> {
        let sys = Path::new(lowlat::SYS);
        let ports = lowlat::all_ports(sys);
        if ports.is_empty() {
            println!("no serial ports found");
        }
        for line in lowlat::render(sys, &ports) {
            println!("{line}");
        }
        Ok(ExitCode::SUCCESS)
    }
}
