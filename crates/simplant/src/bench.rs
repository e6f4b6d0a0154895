//! `rig-simplant bench-lockstep`: how fast lock-step runs, over the real pty.
//!
//! The lock-step board loop ([`LockStepLoop`]) runs on this thread with the rig file's plant
//! and sensors; a second thread plays the PC: it opens the pty's slave like a serial port,
//! sends `$B,1`, and answers every stream line with `$F,<duty>` (and `$I` when the direction
//! changes) from a small deterministic law on the counts ([`PdLaw`]). After `--seconds` of
//! simulated time the loop stops; the command prints simulated seconds per wall second, frames
//! per second and the time-outs (which should be 0).

use std::time::Instant;

use rig_protocol::{parse_line, BoardLine};

use crate::cli::BenchArgs;
use crate::client::{encode_answer, PdLaw, Port};
use crate::hook::SimHook;
use crate::lockstep::{LockStepConfig, LockStepLoop};
use crate::physics::SimPlant;
use crate::pty::{set_timer_slack_ns, Pty, DEFAULT_MAX_BURST};
use crate::sensors::Sensors;
use rig_bus::{Context, Error};
use rig_model::RigFile;

/// What one benchmark run measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchResult {
    /// Simulated seconds.
    pub sim_s: f64,
    /// Wall seconds.
    pub wall_s: f64,
    /// Frames simulated.
    pub frames: u64,
    /// Frames that timed out.
    pub timeouts: u64,
    /// Answers the client sent.
    pub answers: u64,
}

/// Runs the benchmark for `seconds` of simulated time.
pub fn bench(rig: &rig_model::RigFile, seconds: f64, pace: bool) -> rig_bus::Result<BenchResult> {
    let period_ns = u64::from(rig.link.stream_period_us) * 1000;
    let cfg = LockStepConfig {
        baud: rig.link.baud,
        period_ns,
        timeout_ns: u64::from(rig.simulation.lock_step_timeout_ms.max(1)) * 1_000_000,
        pace,
        end_ns: Some((seconds * 1e9).round() as u64),
        max_burst: DEFAULT_MAX_BURST,
        ..LockStepConfig::default()
    };
    let pty = Pty::open(rig.link.baud, None).context("pseudo-terminal")?;
    let slave = pty.slave_path().to_path_buf();
    let baud = rig.link.baud;
    let hook = SimHook::new(SimPlant::new(rig), Sensors::from_rig(rig), 0, false, ());
    let mut lp = LockStepLoop::new(pty, cfg, hook);
    let client = std::thread::spawn(move || -> rig_bus::Result<u64> {
        let mut port =
            Port::open(&slave, baud).with_context(|| format!("open {}", slave.display()))?;
        port.send(b"$B,1\r\n")?;
        let mut law = PdLaw::new(20);
        let mut last_dir = None;
        let mut out = [0u8; 16];
        let mut answers = 0u64;
        loop {
            let line = match port.next_line(2_000_000_000) {
                Ok(Some(l)) => l,
                Ok(None) | Err(_) => return Ok(answers),
            };
            if let Ok(BoardLine::Stream {
                theta_raw, phi_raw, ..
            }) = parse_line(line)
            {
                let (dir, duty) = law.answer(theta_raw, phi_raw);
                let n = encode_answer(&mut out, dir, &mut last_dir, duty);
                if port.send(&out[..n]).is_err() {
                    return Ok(answers);
                }
                answers += 1;
            }
        }
    });
    set_timer_slack_ns(1_000);
    let t0 = Instant::now();
    lp.run_until(u64::MAX, || false)
        .context("pseudo-terminal")?;
    let wall_s = t0.elapsed().as_secs_f64();
    let stats = *lp.stats();
    let sim_s = stats.frames as f64 * period_ns as f64 / 1e9;
    drop(lp); // closes the master: the client sees the board go
    let answers = client
        .join()
        .map_err(|_| Error::new("the client thread panicked"))??;
    Ok(BenchResult {
        sim_s,
        wall_s,
        frames: stats.frames,
        timeouts: stats.timeouts,
        answers,
    })
}

/// `rig-simplant bench-lockstep`.
pub fn run(a: &BenchArgs) -> rig_bus::Result<()> {
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!("--seconds {}: must be a positive number", a.seconds).into());
    }
    let rig = RigFile::load(a.rig.as_deref())?;
    let r = bench(&rig, a.seconds, a.pace)?;
    println!(
        "lock-step bench ({}, {} baud, period {} us{}): {:.3} simulated s in {:.3} wall s = \
         {:.2} simulated s per wall s; {} frames ({:.0} frames/s), {} answers, {} timeouts",
        rig.rig.name,
        rig.link.baud,
        rig.link.stream_period_us,
        if a.pace { ", paced" } else { "" },
        r.sim_s,
        r.wall_s,
        r.sim_s / r.wall_s,
        r.frames,
        r.frames as f64 / r.wall_s,
        r.answers,
        r.timeouts
    );
    Ok(())
}
