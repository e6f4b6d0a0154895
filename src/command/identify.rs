//! `rig identify LOG.mcap`: the passive joint's Coulomb and viscous friction and the
//! pendulum's natural frequency from a free swing (or any log where the bar joint moves: its
//! equation has no motor torque in it), printed as a `[plant.friction]` snippet for the rig
//! file with 1σ uncertainties. The fitting is `rig-identify`'s (crates/identify); this module
//! reads the log — `rig/measurement` (pot θ and encoder φ as the board reported them, never
//! `rig/truth`), `rig/actuation` (when the motor drove) and the rig file stored in it (the
//! nominal `[plant]`) — and prints.

use rig_identify::{Estimate, Identified, Options, Swing};
use rig_model::{RigFile, RigKind};
use rig_record::read::{self, Rec};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `rig identify`.
#[derive(clap::Args, Debug)]
pub struct IdentifyArgs {
    /// MCAP log of a free swing (disarmed, released from about 1 rad, until it comes to rest).
    pub file: PathBuf,
    /// Nominal plant to fit with (default: the rig file stored in the log).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Use the log from this many seconds after its first measurement (board time).
    #[arg(long, value_name = "S", value_parser = rig_bus::args::seconds)]
    pub from: Option<f64>,
    /// Use the log up to this many seconds after its first measurement (board time).
    #[arg(long, value_name = "S", value_parser = rig_bus::args::positive_seconds)]
    pub to: Option<f64>,
    /// Length of the fit's windows, s (default: 0.7 of the swing's period).
    #[arg(long, value_name = "S", value_parser = rig_bus::args::positive_seconds)]
    pub window: Option<f64>,
}

impl IdentifyArgs {
    pub fn run(&self) -> Result<ExitCode, String> {
        print!("{}", identify(self)?);
        Ok(ExitCode::SUCCESS)
    }
}

/// What the log holds for the fit.
#[derive(Default)]
struct LogData {
    /// Board time, s; passive and actuated angles, rad; measurement seq.
    t: Vec<f64>,
    theta: Vec<f64>,
    phi: Vec<f64>,
    seq: Vec<u64>,
    /// Seqs of frames whose actuation had a non-zero torque.
    driven: HashSet<u64>,
    actuations: usize,
    rig_text: Option<String>,
    /// Why reading stopped early, for a truncated file.
    stopped: Option<String>,
}

fn num(v: &serde_json::Value, key: &str) -> Option<f64> {
    v.get(key).and_then(serde_json::Value::as_f64)
}

fn seq_of(v: &serde_json::Value) -> Option<u64> {
    v.get("stamp")?.get("seq")?.as_u64()
}

fn read_log(path: &Path) -> Result<LogData, String> {
    let bytes = read::read_file(path)?;
    let mut d = LogData::default();
    let scan = read::scan(&bytes, |rec| {
        match rec {
            Rec::Message { channel, data, .. } => {
                let topic = channel.topic.as_str();
                if topic != "/rig/measurement" && topic != "/rig/actuation" {
                    return Ok(());
                }
                // A message that does not parse is skipped, as `rig plot` does.
                let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else {
                    return Ok(());
                };
                if topic == "/rig/measurement" {
                    if let (Some(t), Some(th), Some(ph), Some(q)) = (
                        num(&v, "t_board_s"),
                        num(&v, "theta"),
                        num(&v, "phi"),
                        seq_of(&v),
                    ) {
                        d.t.push(t);
                        d.theta.push(th);
                        d.phi.push(ph);
                        d.seq.push(q);
                    }
                } else {
                    d.actuations += 1;
                    if let (Some(tau), Some(q)) = (num(&v, "tau"), seq_of(&v)) {
                        if tau != 0.0 {
                            d.driven.insert(q);
                        }
                    }
                }
            }
            Rec::Metadata(m) if m.name == "rig" => {
                d.rig_text = m.metadata.get("text").cloned();
            }
            _ => {}
        }
        Ok(())
    })
    .map_err(|e| format!("{}: {e}", path.display()))?;
    if !scan.complete {
        d.stopped = scan.stopped;
    }
    Ok(d)
}

/// The longest run of samples with increasing board time (a board reset or a restarted rig-io
/// starts the clock again), as index bounds.
fn longest_increasing(t: &[f64]) -> (usize, usize) {
    let (mut best, mut start) = ((0, 0), 0);
    for i in 0..=t.len() {
        // JSON has no NaN (the logger writes null, which is skipped): the times are finite.
        if i == t.len() || (i > start && t[i] <= t[i - 1]) {
            if i - start > best.1 - best.0 {
                best = (start, i);
            }
            start = i;
        }
    }
    best
}

/// The longest run of samples in `lo..hi` without motor torque, as index bounds.
fn longest_free(d: &LogData, lo: usize, hi: usize) -> (usize, usize) {
    let (mut best, mut start) = ((lo, lo), lo);
    for i in lo..=hi {
        if i == hi || d.driven.contains(&d.seq[i]) {
            if i - start > best.1 - best.0 {
                best = (start, i);
            }
            start = i + 1;
        }
    }
    best
}

/// `value ± std` with two significant digits of the uncertainty.
fn pm(e: &Estimate) -> (String, String) {
    let decimals = if e.std.is_finite() && e.std > 0.0 {
        (1 - e.std.log10().floor() as i32).clamp(0, 9) as usize
    } else {
        6
    };
    (
        format!("{:.*}", decimals, e.value),
        format!("{:.*}", decimals, e.std),
    )
}

/// Reads, fits and words the result (the text `rig identify` prints).
pub fn identify(a: &IdentifyArgs) -> Result<String, String> {
    let d = read_log(&a.file)?;
    let name = a.file.display();
    let rig = match &a.rig {
        Some(p) => RigFile::from_path(p).map_err(|e| e.to_string())?,
        None => {
            let text = d.rig_text.as_deref().ok_or_else(|| {
                format!(
                    "{name} holds no rig file (metadata record `rig`): give the nominal plant \
                     with --rig FILE"
                )
            })?;
            RigFile::from_str(text).map_err(|e| {
                format!("{name}: the rig file stored in the log is invalid ({e}): use --rig FILE")
            })?
        }
    };
    if rig.kind() == RigKind::Iwip {
        return Err(
            "the IWIP is an inverted pendulum on its stops: it has no free swing to identify \
             from (a wheel coast-down is not supported yet); rig identify is for the gymnast"
                .into(),
        );
    }
    if d.t.is_empty() {
        return Err(format!(
            "{name} has no rig/measurement messages (the pot and encoder angles the fit \
             needs){}",
            d.stopped
                .as_deref()
                .map_or(String::new(), |s| format!("; reading stopped: {s}"))
        ));
    }
    let (lo, hi) = longest_increasing(&d.t);
    // Two swings' worth at 250 Hz is far more; fewer is no log of a swing.
    if hi - lo < 20 {
        return Err(format!(
            "{name}: only {} rig/measurement messages in a row with increasing board time \
             (of {}): not a recording of a swing",
            hi - lo,
            d.t.len()
        ));
    }
    let t0 = d.t[lo];
    let from = a
        .from
        .map_or(lo, |s| lo + d.t[lo..hi].partition_point(|&t| t - t0 < s));
    let to =
        a.to.map_or(hi, |s| lo + d.t[lo..hi].partition_point(|&t| t - t0 <= s));
    if to <= from + 1 {
        return Err(format!(
            "no measurements between --from and --to ({} s of board time in the log)",
            d.t[hi - 1] - t0
        ));
    }
    // Board time relative to the log's first frame, so the printed spans read as in `rig plot`.
    let t: Vec<f64> = d.t[from..to].iter().map(|x| x - t0).collect();
    let swing = Swing {
        t_s: &t,
        theta_rad: &d.theta[from..to],
        phi_rad: &d.phi[from..to],
    };
    let (f_lo, f_hi) = longest_free(&d, from, to);
    let free = Swing {
        t_s: &t[f_lo - from..f_hi - from],
        theta_rad: &d.theta[f_lo..f_hi],
        phi_rad: &d.phi[f_lo..f_hi],
    };
    let opts = Options {
        window_s: a.window,
        ..Options::default()
    };
    let nominal = rig.plant_model();
    // The frequency needs the free part; the friction fit takes the whole range, so a short
    // driven stretch (a step, a chirp) costs it nothing.
    let has_free = f_hi > f_lo + 1;
    let id = rig_identify::identify(&nominal, &swing, has_free.then_some(&free), &opts)
        .map_err(|e| format!("{name}: {e}"))?;
    let driven = (from..to).filter(|&i| d.driven.contains(&d.seq[i])).count();
    let free_span = match free.t_s {
        [first, .., last] => (*first, *last),
        _ => (0.0, 0.0),
    };
    Ok(report(a, &d, &rig, &id, &t, driven, free_span))
}

fn report(
    a: &IdentifyArgs,
    d: &LogData,
    rig: &RigFile,
    id: &Identified,
    t: &[f64],
    driven: usize,
    free_span: (f64, f64),
) -> String {
    let mut out = String::new();
    let name = a.file.display();
    let span = t.last().copied().unwrap_or(0.0) - t.first().copied().unwrap_or(0.0);
    let _ = writeln!(
        out,
        "rig identify {name}: {} \"{}\", {} measurements over {span:.1} s of board time{}",
        match rig.kind() {
            RigKind::Gymnast => "gymnast",
            RigKind::Iwip => "iwip",
        },
        rig.rig.name,
        t.len(),
        if d.actuations == 0 {
            ", no rig/actuation in the log (taken as never driven)".to_string()
        } else if driven == 0 {
            ", motor at zero torque throughout".to_string()
        } else {
            format!(", motor driving in {driven} frames")
        }
    );
    if let Some(s) = &d.stopped {
        let _ = writeln!(
            out,
            "  note: the log is incomplete ({s}); using what was read"
        );
    }
    let f = &id.friction;
    let _ = writeln!(
        out,
        "  fit: {} windows of {:.2} s from {:.1} s to {:.1} s ({} left out: at rest or stuck), \
         amplitude up to {:.2} rad, hip (phi) range {:.2} rad, residual {:.1} mN·m",
        f.windows,
        f.window_s,
        f.span_s.0,
        f.span_s.1,
        f.windows_left_out,
        f.max_amplitude_rad,
        id.phi_range_rad,
        f.residual_rms_nm * 1e3
    );
    let (c, cs) = pm(&f.coulomb_nm);
    let (b, bs) = pm(&f.viscous_nm_s);
    let nominal = rig.plant_model();
    let fr = rig_model::Plant::friction(&nominal);
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "# Passive joint (bar) friction identified by `rig identify` from {}; ± is 1σ.",
        a.file
            .file_name()
            .map_or(name.to_string(), |n| n.to_string_lossy().into())
    );
    let _ = writeln!(out, "[plant.friction]");
    let l1 = format!("passive_coulomb_nm = {c}");
    let l2 = format!("passive_viscous_nm_s = {b}");
    let l3 = format!("active_coulomb_nm = {}", fr.active_coulomb_nm);
    let l4 = format!("active_viscous_nm_s = {}", fr.active_viscous_nm_s);
    let w = [&l1, &l2, &l3, &l4]
        .iter()
        .map(|s| s.len())
        .max()
        .unwrap_or(0)
        + 2;
    let _ = writeln!(out, "{l1:w$}# ± {cs} N·m");
    let _ = writeln!(out, "{l2:w$}# ± {bs} N·m·s/rad");
    let _ = writeln!(out, "{l3:w$}# not identified: the log's rig file's value");
    let _ = writeln!(out, "{l4:w$}# not identified: the log's rig file's value");
    let _ = writeln!(out);
    match &id.frequency {
        Ok(fq) => {
            let (v, s) = pm(&fq.hz);
            let _ = writeln!(
                out,
                "natural frequency: {v} ± {s} Hz (period {:.3} s) from {} half swings of \
                 amplitude up to {:.2} rad{} (free swing from {:.1} s to {:.1} s)",
                1.0 / fq.hz.value,
                fq.half_swings,
                fq.amplitude_rad,
                if fq.small_amplitude {
                    ""
                } else {
                    " (none was small: the amplitude lengthens the period by about A²/16)"
                },
                free_span.0,
                free_span.1,
            );
        }
        Err(e) => {
            let _ = writeln!(out, "natural frequency: not measured: {e}");
        }
    }
    match rig_identify::model_frequencies(&nominal, &nalgebra::Vector2::zeros()) {
        Some(m) => {
            let _ = writeln!(
                out,
                "model ([plant] linearised at hanging): {:.4} Hz with the hip locked, \
                 {:.4} Hz and {:.4} Hz with it free (the swing lies between as far as the \
                 hip's friction holds it)",
                m.locked_hz, m.free_hz[0], m.free_hz[1]
            );
        }
        None => {
            let _ = writeln!(out, "model: hanging is not a stable rest of this [plant]");
        }
    }
    // A constant torque on the bar: what a pot zero off by δ (or the encoder's half-edge
    // reading) looks like to the model; in angle, δ = −τ0 / (∂ψ1/∂θ at hanging).
    let k11 = rig_model::Plant::gravity_jacobian(&nominal, &nalgebra::Vector2::zeros())[(0, 0)];
    let (o, os) = pm(&f.offset_nm);
    let delta = -f.offset_nm.value / k11;
    let counts = delta / std::f64::consts::TAU * rig.sensors.passive_pot.counts_per_rev as f64;
    let _ = writeln!(
        out,
        "constant torque on the bar the model lacks: {o} ± {os} N·m (as from a pot zero off by \
         {:+.2} mrad = {counts:+.1} counts, or the encoder reading half an edge low)",
        delta * 1e3
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_and_gaps() {
        assert_eq!(longest_increasing(&[]), (0, 0));
        assert_eq!(longest_increasing(&[0.0, 1.0, 2.0, 0.5, 1.0]), (0, 3));
        assert_eq!(longest_increasing(&[0.0, 1.0, 0.0, 1.0, 2.0, 3.0]), (2, 6));
        let e = Estimate {
            value: 0.0100912,
            std: 0.000251,
        };
        assert_eq!(pm(&e), ("0.01009".to_string(), "0.00025".to_string()));
        let e = Estimate {
            value: 1.5,
            std: f64::NAN,
        };
        assert_eq!(pm(&e).0, "1.500000");
    }
}
