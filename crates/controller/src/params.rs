//! The controller's run-time parameters (`rig param`, Foxglove's Parameters panel).
//!
//! [`Tuning::poll`] runs in the loop between two steps, so a change is in force from the next
//! frame on. Plain values (swing-up gains and energy aim, the dither) are written in place. A
//! balance weight needs the Riccati equation solved again: that runs on a design thread of its
//! own (normal scheduling, started before the loop), and the new [`BalanceDesign`] — a
//! fixed-size value — comes back through a bounded channel and is swapped in whole at a frame
//! boundary. Nothing here allocates in the loop: the channels' slots are allocated when they are
//! made, and refusals are written into fixed-size [`Text`].

use crate::gymnast::BalanceDesign;
use crate::{Controller, Law};
use core::fmt::Write;
use rig_bus::msg::{ProcessKind, Text};
use rig_bus::params::{Decision, ParamServer};
use rig_bus::{Bus, BusError};
use rig_model::config::{BalanceConfig, ControllerConfig, ParamOwner};
use rig_model::{Gymnast, RigFile};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};

/// A redesign asked of the design thread: the LQR weights to design with.
#[derive(Clone, Copy)]
struct Job {
    q: [f64; 4],
    r: f64,
}

type Designed = Result<BalanceDesign, Text<96>>;

/// A redesign in flight: which request, key and value it answers.
struct InFlight {
    id: u64,
    source: u8,
    key: &'static str,
    value: f64,
    job: Job,
}

/// The controller's parameter server and its design thread.
pub struct Tuning {
    server: ParamServer,
    jobs: Option<SyncSender<Job>>,
    results: Option<Receiver<Designed>>,
    /// LQR weights in force.
    weights: Job,
    in_flight: Option<InFlight>,
}

/// The LQR key's index: 0–3 the state weights, 4 the input weight.
fn lqr_index(key: &str) -> Option<usize> {
    match key {
        "controller.balance.lqr_q_diag.0" => Some(0),
        "controller.balance.lqr_q_diag.1" => Some(1),
        "controller.balance.lqr_q_diag.2" => Some(2),
        "controller.balance.lqr_q_diag.3" => Some(3),
        "controller.balance.lqr_r" => Some(4),
        _ => None,
    }
}

impl Tuning {
    /// Call before the loop (it starts the design thread, which allocates).
    /// A controller restarted while the stack runs starts from the values its predecessor had
    /// in force (`rig param set`), from the record [`ParamServer::restore`] reads; a balance
    /// weight is redesigned here, before the loop.
    pub fn new(bus: &Bus, rig: &RigFile, controller: &mut Controller) -> Result<Self, BusError> {
        let mut server =
            ParamServer::new(bus, ProcessKind::Controller, ParamOwner::Controller, rig)?;
        let (mut jobs, mut results) = (None, None);
        if let (Law::Gymnast(g), ControllerConfig::Gymnast(c)) = (&controller.law, &rig.controller)
        {
            let (jtx, jrx) = sync_channel::<Job>(1);
            let (rtx, rrx) = sync_channel::<Designed>(1);
            let plant = *g.plant();
            let cfg = c.balance_in_use();
            let tau_max = rig.safety.torque_limit_nm;
            // Spawned at normal scheduling: a redesign must never compete with the loop.
            let spawned = rig_bus::rt::with_normal_scheduling(|| {
                std::thread::Builder::new()
                    .name("lqr-design".into())
                    .spawn(move || design_thread(plant, cfg, tau_max, jrx, rtx))
            });
            if spawned.is_ok() {
                jobs = Some(jtx);
                results = Some(rrx);
            }
        }
        // The rig file's weights, then those restored: the design thread's jobs start there.
        let mut applier = Applier::new(rig);
        let restored = server.restore(|key, value| applier.apply(controller, rig, key, value));
        let weights = applier.weights;
        for (key, value) in &restored.applied {
            eprintln!("rig-controller: {key} = {value}, in force before the restart");
        }
        for line in &restored.problems {
            eprintln!(
                "rig-controller: run-time parameter record: {line}; the rig file's value holds"
            );
        }
        Ok(Tuning {
            server,
            jobs,
            results,
            weights,
            in_flight: None,
        })
    }

    /// Between two steps: a finished redesign is swapped in, then new requests are handled.
    /// `next_seq` is the first frame a change made now is in force for.
    pub fn poll(&mut self, controller: &mut Controller, next_seq: u64) {
        if let Some(rx) = &self.results {
            if let Ok(result) = rx.try_recv() {
                if let Some(f) = self.in_flight.take() {
                    match result {
                        Ok(design) => {
                            if let Law::Gymnast(g) = &mut controller.law {
                                g.set_design(design);
                            }
                            self.weights = f.job;
                            self.server
                                .complete(f.id, f.source, f.key, f.value, next_seq, None);
                        }
                        Err(why) => self.server.complete(
                            f.id,
                            f.source,
                            f.key,
                            f.value,
                            next_seq,
                            Some(why),
                        ),
                    }
                }
            }
        }
        let Tuning {
            server,
            jobs,
            weights,
            in_flight,
            ..
        } = self;
        server.poll(next_seq, |id, source, key, value| {
            let g = match &mut controller.law {
                Law::Gymnast(g) => g,
                Law::Iwip(r) => return apply_rise(r, key, value),
            };
            if let Some(i) = lqr_index(key) {
                if in_flight.is_some() {
                    return refuse(format_args!(
                        "{key}: a balance redesign is still running; try again"
                    ));
                }
                let Some(tx) = jobs else {
                    return refuse(format_args!("{key}: no design thread"));
                };
                let mut job = *weights;
                if i < 4 {
                    job.q[i] = value;
                } else {
                    job.r = value;
                }
                if tx.try_send(job).is_err() {
                    return refuse(format_args!("{key}: the design thread is busy"));
                }
                *in_flight = Some(InFlight {
                    id,
                    source,
                    key: static_key(key),
                    value,
                    job,
                });
                return Decision::Pending;
            }
            apply_plain(g, key, value)
        });
    }
}

/// Run-time parameters applied to a controller at once, where the loop cannot wait for the
/// design thread: a restarted controller's restore (before its loop) and `rig replay` (which
/// applies each recorded change at the frame it was in force from). A balance weight is
/// redesigned here, by the same computation as the design thread's, so the gains are the same
/// to the bit.
pub struct Applier {
    weights: Job,
}

impl Applier {
    /// The rig file's weights in force.
    pub fn new(rig: &RigFile) -> Self {
        let weights = match &rig.controller {
            ControllerConfig::Gymnast(c) => Job {
                q: c.balance.lqr_q_diag,
                r: c.balance_in_use().lqr_r,
            },
            _ => Job {
                q: [0.0; 4],
                r: 1.0,
            },
        };
        Applier { weights }
    }

    /// Sets `key` to `value` now (bounds are the caller's: [`ParamServer`] checked them).
    pub fn apply(
        &mut self,
        controller: &mut Controller,
        rig: &RigFile,
        key: &str,
        value: f64,
    ) -> Decision {
        let g = match &mut controller.law {
            Law::Gymnast(g) => g,
            Law::Iwip(r) => return apply_rise(r, key, value),
        };
        let (Some(i), ControllerConfig::Gymnast(c)) = (lqr_index(key), &rig.controller) else {
            return apply_plain(g, key, value);
        };
        let mut job = self.weights;
        if i < 4 {
            job.q[i] = value;
        } else {
            job.r = value;
        }
        let mut cfg = c.balance_in_use();
        cfg.lqr_q_diag = job.q;
        cfg.lqr_r = job.r;
        match BalanceDesign::new(g.plant(), &cfg, rig.safety.torque_limit_nm) {
            Ok(design) => {
                g.set_design(design);
                self.weights = job;
                Decision::Applied
            }
            Err(e) => refuse(format_args!("{key}: the redesign failed: {e}")),
        }
    }
}

/// A RISE gain, written in place: in force from the next step (the integral ν is kept).
fn apply_rise(r: &mut crate::iwip::RiseController, key: &str, value: f64) -> Decision {
    let c = r.config_mut();
    match key {
        "controller.rise.alpha1" => c.alpha1 = value,
        "controller.rise.alpha2" => c.alpha2 = value,
        "controller.rise.ks" => c.ks = value,
        "controller.rise.beta" => c.beta = value,
        _ => return refuse(format_args!("{key}: not handled by rig-controller")),
    }
    Decision::Applied
}

/// A value written in place (no redesign), in force from the next step.
fn apply_plain(g: &mut crate::gymnast::GymnastController, key: &str, value: f64) -> Decision {
    match key {
        "controller.swing_up.energy_offset_j" => g.swing_up_mut().energy_offset_j = value,
        "controller.swing_up.kp" => g.swing_up_mut().kp = value,
        "controller.swing_up.kd" => g.swing_up_mut().kd = value,
        "controller.balance.dither_nm" => g.set_dither_nm(value),
        _ => return refuse(format_args!("{key}: not handled by rig-controller")),
    }
    Decision::Applied
}

/// The catalogue's own `&'static str` for a key (the request's text does not live on).
fn static_key(key: &str) -> &'static str {
    rig_model::config::CATALOGUE
        .iter()
        .find(|t| t.key == key)
        .map_or("", |t| t.key)
}

fn refuse(args: core::fmt::Arguments<'_>) -> Decision {
    let mut t = Text::<96>::default();
    let _ = t.write_fmt(args);
    Decision::Refused(t)
}

fn design_thread(
    plant: Gymnast,
    mut cfg: BalanceConfig,
    tau_max: f64,
    jobs: Receiver<Job>,
    results: SyncSender<Designed>,
) {
    for job in jobs {
        cfg.lqr_q_diag = job.q;
        cfg.lqr_r = job.r;
        let out = BalanceDesign::new(&plant, &cfg, tau_max).map_err(|e| {
            let mut t = Text::<96>::default();
            let _ = write!(t, "the redesign failed: {e}");
            t
        });
        if results.send(out).is_err() {
            return;
        }
    }
}
