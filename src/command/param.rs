//! `rig param list | get KEY | set KEY VALUE`: the run-time parameters of a running stack
//! (the rig file's `[live.params]`), over `rig/param/request` and `rig/params`
//! ([`rig_bus::params`]). The process that owns a key checks the bounds; a refused set exits 1
//! and prints the bound.

use rig_bus::msg::{param_op, param_status, ParamEvent, ProcessKind};
use rig_bus::params::{describe, ParamClient, ANSWER_TIMEOUT};
use rig_bus::{Bus, Instance};
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// `rig param`.
#[derive(clap::Args)]
pub struct ParamArgs {
    #[command(subcommand)]
    op: ParamOp,
}

#[derive(clap::Subcommand)]
enum ParamOp {
    /// Every run-time parameter: value, unit, bounds.
    List,
    /// One parameter's value and bounds.
    Get { key: String },
    /// Change a parameter while the stack runs (applied at a frame boundary).
    Set {
        key: String,
        #[arg(allow_negative_numbers = true)]
        value: f64,
    },
}

/// After the first answer to a list, how long the other owners get to answer too.
const LIST_SETTLE: Duration = Duration::from_millis(300);

impl ParamArgs {
    pub fn run(&self, instance: &Instance) -> Result<ExitCode, String> {
        let bus = Bus::open(instance, "rig-param").map_err(|e| e.to_string())?;
        let mut client =
            ParamClient::new(&bus, ProcessKind::Launcher).map_err(|e| e.to_string())?;
        let none = |key: &str| {
            format!(
                "no answer for {key:?}: not a run-time parameter of the running stack (see \
                 `rig param list`), or the stack is not running"
            )
        };
        match &self.op {
            ParamOp::List => {
                let got = list(&mut client)?;
                if got.is_empty() {
                    return Err(
                        "no answer: is the stack running (`rig status`)? The controller and \
                         the supervisor answer for their parameters"
                            .into(),
                    );
                }
                for e in got.values() {
                    println!("{}", describe(e));
                }
                Ok(ExitCode::SUCCESS)
            }
            ParamOp::Get { key } => {
                let e = client
                    .get(key)
                    .map_err(|e| e.to_string())?
                    .ok_or_else(|| none(key))?;
                println!("{}", describe(&e));
                Ok(ExitCode::SUCCESS)
            }
            ParamOp::Set { key, value } => {
                let e = client
                    .set(key, *value)
                    .map_err(|e| e.to_string())?
                    .ok_or_else(|| none(key))?;
                println!("{}", describe(&e));
                Ok(if e.status == param_status::APPLIED {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(1)
                })
            }
        }
    }
}

/// Every owner's answer to one list, by key.
fn list(client: &mut ParamClient) -> Result<BTreeMap<String, ParamEvent>, String> {
    let id = client
        .send(param_op::LIST, "", 0.0)
        .map_err(|e| e.to_string())?;
    let start = Instant::now();
    let mut first: Option<Instant> = None;
    let mut got = BTreeMap::new();
    while start.elapsed() < ANSWER_TIMEOUT {
        client.drain(|e| {
            if e.request_id == id {
                got.insert(e.key.as_str().to_string(), *e);
                first.get_or_insert_with(Instant::now);
            }
        });
        if first.is_some_and(|t| t.elapsed() >= LIST_SETTLE) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(got)
}
