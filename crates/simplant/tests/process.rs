//! The real `rig-simplant` process over its real pseudo-terminal, driven from the test like a
//! serial port: lock-step determinism (with and without a CPU hog), energy conservation with
//! zero duty, raw counts against the truth, a `--push` at its simulated time, and the real-time
//! stream period.
//!
//! The binary is the one Cargo built next to this test ([`rig_testkit::binary`]). Each run gets
//! its own instance (`t<pid>sim<tag><n>`) and a temporary directory for the pty symlink and the
//! truth CSV.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rig_model::calibration::wrap_pi;
use rig_model::RigFile;
use rig_protocol::{parse_line, BoardLine};
use rig_simplant::client::{encode_answer, PdLaw, Port};
use rig_simplant::pty::monotonic_ns;
use rig_simplant::sensors::pot_counts;

const BAUD: u32 = 115_200;

mod common;
use common::Simplant as Sim;

impl Sim {
    fn start(tag: &str, args: &[&str]) -> Sim {
        Sim::spawn(&format!("sim{tag}"), args, false)
    }

    fn truth_path(&self) -> PathBuf {
        self.dir.join("truth.csv")
    }

    /// Waits for the process to exit by itself; asserts success.
    fn wait(&mut self) {
        let st = self
            .child
            .wait_exit(Duration::from_secs(20))
            .expect("rig-simplant did not exit");
        assert!(st.success(), "rig-simplant exited with {st}");
        assert!(!self.link.exists(), "symlink left behind");
    }
}

/// One stream line as the test received it.
#[derive(Debug, Clone, Copy)]
struct Frame {
    t_ms: u32,
    theta_raw: u16,
    phi_raw: i32,
    tau_raw: u16,
}

/// How the test answers.
#[derive(Clone, Copy)]
enum Answer {
    Pd,
    Zero,
}

/// Drives a lock-step run to its end: `$B,1`, then one answer per stream line. Returns the
/// frames and the truth CSV.
fn lockstep_run(tag: &str, extra: &[&str], answer: Answer, hog: bool) -> (Vec<Frame>, String) {
    let stop = Arc::new(AtomicBool::new(false));
    let hog_thread = hog.then(|| {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut x = 0u64;
            while !stop.load(Ordering::Relaxed) {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        })
    });
    let mut args = vec!["--lockstep", "--truth-out", "truth.csv"];
    args.extend_from_slice(extra);
    let mut sim = Sim::start(tag, &args);
    let mut port = Port::open(&sim.link, BAUD).expect("open port");
    port.send(b"$B,1\r\n").unwrap();
    let mut law = PdLaw::new(30);
    let mut last_dir = None;
    let mut out = [0u8; 16];
    let mut frames = Vec::new();
    loop {
        let line = match port.next_line(10_000_000_000) {
            Ok(Some(l)) => l,
            Ok(None) => panic!("no line for 10 s"),
            Err(_) => break, // the board is gone: the run ended
        };
        if let Ok(BoardLine::Stream {
            t_ms,
            theta_raw,
            phi_raw,
            tau_raw,
        }) = parse_line(line)
        {
            frames.push(Frame {
                t_ms,
                theta_raw,
                phi_raw,
                tau_raw,
            });
            let (dir, duty) = match answer {
                Answer::Pd => law.answer(theta_raw, phi_raw),
                Answer::Zero => (true, 0),
            };
            let n = encode_answer(&mut out, dir, &mut last_dir, duty);
            if port.send(&out[..n]).is_err() {
                break;
            }
        }
    }
    sim.wait();
    stop.store(true, Ordering::Relaxed);
    if let Some(h) = hog_thread {
        h.join().unwrap();
    }
    let csv = std::fs::read_to_string(sim.truth_path()).expect("truth CSV");
    (frames, csv)
}

/// The CSV's rows as numbers.
fn rows(csv: &str) -> Vec<Vec<f64>> {
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("t_sim_s,t_board_ms,theta"));
    lines
        .map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap()).collect())
        .collect()
}

// Columns of the truth CSV.
const T: usize = 0;
const T_MS: usize = 1;
const THETA: usize = 2;
const THETA_DOT: usize = 4;
const TAU_PUSH: usize = 7;
const ENERGY: usize = 8;
const DUTY: usize = 9;
const THETA_RAW: usize = 12;
const PHI_RAW: usize = 13;
const TAU_RAW: usize = 14;

#[test]
fn lockstep_runs_are_bit_identical_under_load() {
    let args = ["--duration", "2", "--seed", "7", "--noise"];
    let (f1, a) = lockstep_run("det1", &args, Answer::Pd, false);
    let (f2, b) = lockstep_run("det2", &args, Answer::Pd, true);
    assert_eq!(f1.len(), 500, "frames in 2 s at 4 ms");
    assert_eq!(f2.len(), 500);
    assert_eq!(rows(&a).len(), 500);
    assert!(a == b, "truth CSVs differ");
    // The law really drove the motor (otherwise this would prove little).
    let r = rows(&a);
    assert!(r.iter().any(|row| row[DUTY] > 0.0));
    println!(
        "determinism: 2 lock-step runs (one with a CPU hog) gave identical truth CSVs of {} bytes",
        a.len()
    );
}

#[test]
fn zero_duty_conserves_energy_and_counts_match_truth_and_push_lands() {
    // The shipped rig's simulated plant has friction; energy is conserved without it.
    let mut frictionless = RigFile::default_gymnast();
    frictionless.simulation.plant = None;
    let rig_path = std::env::temp_dir().join(format!("rig-energy-{}.toml", std::process::id()));
    std::fs::write(&rig_path, frictionless.to_toml().unwrap()).unwrap();
    let rig_arg = rig_path.to_str().unwrap().to_string();
    let base = ["--duration", "1", "--no-noise", "--rig", rig_arg.as_str()];
    let (frames, csv) = lockstep_run("energy", &base, Answer::Zero, false);
    let r = rows(&csv);
    assert_eq!(r.len(), 250);
    let e0 = r[0][ENERGY];
    let drift = r.iter().map(|x| (x[ENERGY] - e0).abs()).fold(0.0, f64::max);
    println!("zero duty, 1 s lock-step: max |E - E0| = {drift:.3e} J");
    assert!(drift < 1e-6, "energy drift {drift}");
    assert!(r.iter().all(|x| x[DUTY] == 0.0 && x[TAU_PUSH] == 0.0));

    // Counts: the lines the PC received are the truth's, and the pot count is θ's within one.
    let rig = RigFile::default_gymnast();
    let pot = rig.sensors.passive_pot;
    assert_eq!(frames.len(), r.len());
    for (f, row) in frames.iter().zip(&r) {
        assert_eq!(f64::from(f.t_ms), row[T_MS]);
        assert_eq!(f64::from(f.theta_raw), row[THETA_RAW]);
        assert_eq!(f64::from(f.phi_raw), row[PHI_RAW]);
        assert_eq!(f64::from(f.tau_raw), row[TAU_RAW]);
        let ideal = pot_counts(&pot, row[THETA], 0.0);
        assert!((i32::from(f.theta_raw) - i32::from(ideal)).abs() <= 1);
        let back = pot.counts_to_angle(f.theta_raw);
        assert!(wrap_pi(back - row[THETA]).abs() <= pot.rad_per_count());
        assert_eq!(f.t_ms as f64 / 1000.0, row[T]);
    }

    // The same run with a push at 0.2 s: identical before, the push in the truth during it,
    // and the passive joint's rate changed after.
    let mut pushed = base.to_vec();
    pushed.extend_from_slice(&["--push", "0.2:0.5:0.02"]);
    let (_, csv2) = lockstep_run("push", &pushed, Answer::Zero, false);
    let p = rows(&csv2);
    assert_eq!(p.len(), r.len());
    for (a, b) in r.iter().zip(&p) {
        let t = a[T];
        if t < 0.2 - 1e-9 {
            assert_eq!(a, b, "before the push at t = {t}");
        }
        if (0.2 + 1e-9..0.22 - 1e-9).contains(&t) {
            assert_eq!(b[TAU_PUSH], 0.5, "during the push at t = {t}");
        }
        if !(0.2 - 1e-9..=0.22 + 1e-9).contains(&t) {
            assert_eq!(b[TAU_PUSH], 0.0, "outside the push at t = {t}");
        }
    }
    let after = |rows: &Vec<Vec<f64>>| rows.iter().find(|x| x[T] > 0.23).unwrap()[THETA_DOT];
    let dv = after(&p) - after(&r);
    // Impulse 0.5 N·m × 0.02 s on the passive joint: a clear rate change.
    assert!(dv.abs() > 0.01, "push had no visible effect: {dv}");
    println!("push 0.5 N*m x 20 ms at 0.2 s: passive rate changed by {dv:+.4} rad/s");
}

#[test]
fn realtime_streams_at_the_period() {
    let mut sim = Sim::start("rt", &["--realtime"]);
    let mut port = Port::open(&sim.link, BAUD).expect("open port");
    port.send(b"$B,1\r\n").unwrap();
    let mut stamps = Vec::new();
    let mut t_ms = Vec::new();
    while stamps.len() < 160 {
        let line = port
            .next_line(1_000_000_000)
            .expect("port")
            .expect("stream line within 1 s");
        let now = monotonic_ns();
        if let Ok(BoardLine::Stream { t_ms: t, .. }) = parse_line(line) {
            stamps.push(now);
            t_ms.push(t);
            port.send(b"$F,0\r\n").unwrap();
        }
    }
    sim.terminate();
    assert!(!sim.link.exists(), "symlink left behind after SIGTERM");
    let mut d: Vec<u64> = stamps[10..].windows(2).map(|w| w[1] - w[0]).collect();
    d.sort_unstable();
    let median = d[d.len() / 2] as f64;
    println!(
        "real time: median stream interval {:.4} ms over {} frames (min {:.3}, max {:.3})",
        median / 1e6,
        d.len(),
        d[0] as f64 / 1e6,
        d[d.len() - 1] as f64 / 1e6
    );
    assert!((median - 4e6).abs() < 0.05 * 4e6, "median {median} ns");
    // Every period a line, each 4 ms of board time after the last: none lost, none doubled.
    assert!(
        t_ms.windows(2).all(|w| w[1].wrapping_sub(w[0]) == 4),
        "board time steps: {t_ms:?}"
    );
}
