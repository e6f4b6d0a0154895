//! `rig-identify`: what a free swing says about a rig — the passive joint's Coulomb and viscous
//! friction and the pendulum's natural frequency — from the measured angles alone (the pot's θ
//! and the encoder's φ, quantised and noisy, as a real rig records them). No I/O: `rig identify`
//! reads the log and prints; this crate only fits.
//!
//! # The passive joint's friction: a momentum balance with a modulating function
//!
//! The passive joint's row of `D(q) q̈ + h(q, q̇) + ψ(q) + f(q̇) = [τ_ext, τ]ᵀ` has no motor
//! torque in it. Where the kinetic energy does not depend on the passive angle (∂T/∂q1 = 0, true
//! of the gymnast, whose `D` depends on φ only), Lagrange's equation of that joint is
//!
//! `d/dt p1 + ψ1(q) + c·sgn(q̇1) + b·q̇1 = τ0`, with `p1 = D11(q) q̇1 + D12(q) q̇2`
//!
//! (`h1` is exactly `Ḋ11 q̇1 + Ḋ12 q̇2`; the tests check it), where `c` is the Coulomb torque,
//! `b` the viscous coefficient and `τ0` a constant torque standing for what the model lacks at
//! rest (a pot zero off by δ, or the encoder reading half an edge low, shows as a `τ0`).
//! Multiplied by `g(t) = sin²(π (t − ta)/L)`, which vanishes with its slope at both ends of a
//! window `[ta, ta + L]`, and integrated by parts:
//!
//! `∫g ψ1 dt − ∫ġ D11 dq1 − ∫ġ D12 dq2 = −c ∫g sgn(q̇1) dt − b ∫g dq1 + τ0 ∫g dt`
//!
//! linear in `(c, b, τ0)`. Every term is a sum over the measured angles' increments (a
//! Stieltjes sum), so no derivative of a quantised signal is taken: the smoothed rate is used
//! only for the sign of q̇1. Windows start every L/2; the least-squares solution over all of
//! them is the estimate. `D` and `ψ` are the nominal `[plant]`: an error in them is mostly in
//! phase with q1 (stiffness, inertia) and so nearly orthogonal to the friction regressors,
//! which are in phase with q̇1. Windows that dwell at rest (or stuck) are left out, as Coulomb
//! friction is not `c·sgn(q̇1)` there.
//!
//! On simulated swings the error is dominated by the encoder: the hip moves within one edge
//! (7 mrad) unseen, and `D12 q̈2` of that motion is a few mN·m. A release from about 1 rad
//! gives c and b within a few percent; from 0.5 rad the viscous part is known to about 20 %.
//!
//! The uncertainty is the larger of a delete-one-block jackknife over contiguous blocks of
//! windows (the residuals of overlapping windows are correlated, which an ordinary
//! least-squares covariance ignores) and the least-squares covariance itself.
//!
//! # The natural frequency
//!
//! Turning points of q1 (sign changes of the smoothed rate, with hysteresis): with Coulomb
//! friction a half swing still lasts `π/ω` exactly, with viscous friction `π/ω_d`; period
//! estimates come from the half swings at small amplitude, where the pendulum's amplitude
//! dependence (about `A²/16` of the period) is negligible. [`model_frequencies`] gives the
//! linearised model's values to compare with.
//!
//! Units: s, rad, rad/s, N·m, N·m·s/rad, Hz.

use nalgebra::{DMatrix, DVector, Matrix2, Matrix4, Vector2, Vector4};
use rig_model::plant::{sgn0, Plant};

/// Measured angles against time.
#[derive(Debug, Clone, Copy)]
pub struct Swing<'a> {
    /// Sample times, s, strictly increasing (gaps allowed).
    pub t_s: &'a [f64],
    /// Passive joint angle (gymnast θ), rad, unwrapped.
    pub theta_rad: &'a [f64],
    /// Actuated joint angle (gymnast φ, relative to link 1), rad.
    pub phi_rad: &'a [f64],
}

/// Default window length in periods of the swing: on simulated swings one period did best
/// (shorter windows see more of the sensors' quantisation, longer ones start to cancel the
/// friction they integrate).
pub const WINDOW_PERIODS: f64 = 1.0;

/// Tuning of the fit; [`Options::default`] suits a 250 Hz stream of a ~1 Hz pendulum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Half-width of the local cubic fit that smooths angles and gives rates, s.
    pub smoothing_half_width_s: f64,
    /// Length of each window of the fit, s; None: [`WINDOW_PERIODS`] of the swing's period
    /// (from its turning points).
    pub window_s: Option<f64>,
    /// Below this passive rate the joint counts as still, rad/s: windows that dwell there
    /// (stuck, or at rest) are left out, as Coulomb friction is not `c·sgn(q̇)` then.
    pub still_rate_rad_s: f64,
    /// Longest stretch a window may spend below `still_rate_rad_s`, s (a turning point passes
    /// through in a few tens of ms, a turn of 0.02 rad in about 0.2 s).
    pub max_still_s: f64,
    /// Half swings with an amplitude above this do not count for the frequency, rad.
    pub small_amplitude_rad: f64,
    /// Blocks of the jackknife (fewer when there are few windows).
    pub blocks: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            smoothing_half_width_s: 0.06,
            window_s: None,
            still_rate_rad_s: 0.05,
            max_still_s: 0.3,
            small_amplitude_rad: 0.15,
            blocks: 20,
        }
    }
}

/// A value with its standard uncertainty (1σ), in the value's unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub std: f64,
}

/// Smoothed angles and rates at every sample; NaN where the neighbourhood is too thin for the
/// local fit (the ends of the series, around gaps).
#[derive(Debug, Clone, Default)]
pub struct Smoothed {
    /// Passive angle, rad.
    pub theta: Vec<f64>,
    /// Passive rate, rad/s.
    pub theta_dot: Vec<f64>,
    /// Actuated angle, rad.
    pub phi: Vec<f64>,
    /// Actuated rate, rad/s.
    pub phi_dot: Vec<f64>,
}

/// The passive joint's friction, fitted.
#[derive(Debug, Clone, PartialEq)]
pub struct FrictionFit {
    /// Coulomb torque c, N·m.
    pub coulomb_nm: Estimate,
    /// Viscous coefficient b, N·m·s/rad.
    pub viscous_nm_s: Estimate,
    /// Constant torque τ0 on the passive joint that the model lacks, N·m.
    pub offset_nm: Estimate,
    /// Length of the windows, s.
    pub window_s: f64,
    /// Windows in the fit, and windows left out (still, or at rest).
    pub windows: usize,
    pub windows_left_out: usize,
    /// Jackknife blocks.
    pub blocks: usize,
    /// Time span the fitted windows cover, s (first start, last end).
    pub span_s: (f64, f64),
    /// Largest |q1| excursion from its final value within the fitted windows, rad.
    pub max_amplitude_rad: f64,
    /// Residual RMS per window divided by the window's weight ∫g dt: a torque, N·m.
    pub residual_rms_nm: f64,
    /// Ordinary least-squares standard errors of (c, b) alone (the estimates' `std` is the
    /// larger of these and the jackknife's), N·m and N·m·s/rad.
    pub ols_std: (f64, f64),
}

/// The natural frequency from the turning points.
#[derive(Debug, Clone, PartialEq)]
pub struct Frequency {
    /// Natural (damped) frequency, Hz.
    pub hz: Estimate,
    /// Half swings used.
    pub half_swings: usize,
    /// Largest amplitude among them, rad.
    pub amplitude_rad: f64,
    /// False when no half swing was small enough and the larger ones were used.
    pub small_amplitude: bool,
    /// Every half swing found: (start s, duration s, amplitude rad).
    pub all_half_swings: Vec<(f64, f64, f64)>,
}

/// The linearised model's frequencies about a stable rest configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelFrequencies {
    /// Actuated joint locked (the hip held by its gearbox: one rigid pendulum), Hz.
    pub locked_hz: f64,
    /// Both joints free (a double pendulum): the two modes, slow first, Hz.
    pub free_hz: [f64; 2],
}

/// Checks the series: equal lengths, finite values, strictly increasing times.
fn check(swing: &Swing) -> Result<(), String> {
    let n = swing.t_s.len();
    if swing.theta_rad.len() != n || swing.phi_rad.len() != n {
        return Err(format!(
            "time, theta and phi have different lengths ({n}, {}, {})",
            swing.theta_rad.len(),
            swing.phi_rad.len()
        ));
    }
    for i in 0..n {
        let (t, a, b) = (swing.t_s[i], swing.theta_rad[i], swing.phi_rad[i]);
        if !(t.is_finite() && a.is_finite() && b.is_finite()) {
            return Err(format!(
                "sample {i} is not finite (t {t}, theta {a}, phi {b})"
            ));
        }
        if i > 0 && t <= swing.t_s[i - 1] {
            return Err(format!(
                "times must increase: sample {i} at {t} s follows {} s",
                swing.t_s[i - 1]
            ));
        }
    }
    Ok(())
}

/// Fastest plausible joint rate, rad/s: a bigger step between two samples is a jump (the plant
/// put back by hand or by `rig sim reset`, a board reset), which no fit or window may span.
pub const MAX_RATE_RAD_S: f64 = 60.0;

/// Segment number of every sample: a new segment starts after a jump (see
/// [`MAX_RATE_RAD_S`]) or a time gap longer than `max_gap_s`.
fn segments(swing: &Swing, max_gap_s: f64) -> Vec<usize> {
    let mut seg = 0;
    let mut out = Vec::with_capacity(swing.t_s.len());
    for k in 0..swing.t_s.len() {
        if k > 0 {
            let dt = swing.t_s[k] - swing.t_s[k - 1];
            let jump = (swing.theta_rad[k] - swing.theta_rad[k - 1])
                .abs()
                .max((swing.phi_rad[k] - swing.phi_rad[k - 1]).abs());
            if dt > max_gap_s || jump > MAX_RATE_RAD_S * dt {
                seg += 1;
            }
        }
        out.push(seg);
    }
    out
}

/// Median sample spacing, s.
fn median_dt(t: &[f64]) -> f64 {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return f64::NAN;
    }
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

/// Local cubic least-squares fits over ±`half_width_s` around every sample (a Savitzky–Golay
/// filter that takes the actual times, so missed frames do no harm): the fit's value and slope
/// at the centre. A sample needs at least 3 neighbours on each side reaching 60 % of the
/// half-width, otherwise its entries are NaN.
pub fn smooth(swing: &Swing, half_width_s: f64) -> Result<Smoothed, String> {
    check(swing)?;
    if !(half_width_s > 0.0 && half_width_s.is_finite()) {
        return Err(format!(
            "smoothing half-width must be a positive number of seconds, got {half_width_s}"
        ));
    }
    let t = swing.t_s;
    let n = t.len();
    // Neighbours come from the sample's own segment: never across a jump or a long gap.
    let seg = segments(swing, half_width_s);
    let mut out = Smoothed {
        theta: vec![f64::NAN; n],
        theta_dot: vec![f64::NAN; n],
        phi: vec![f64::NAN; n],
        phi_dot: vec![f64::NAN; n],
    };
    let (mut lo, mut hi) = (0usize, 0usize);
    for i in 0..n {
        while t[i] - t[lo] > half_width_s || seg[lo] != seg[i] {
            lo += 1;
        }
        hi = hi.max(i + 1);
        while hi < n && t[hi] - t[i] <= half_width_s && seg[hi] == seg[i] {
            hi += 1;
        }
        while hi > i + 1 && seg[hi - 1] != seg[i] {
            hi -= 1;
        }
        let (left, right) = (i - lo, hi - i - 1);
        let reach = 0.6 * half_width_s;
        if left < 3 || right < 3 || t[i] - t[lo] < reach || t[hi - 1] - t[i] < reach {
            continue;
        }
        let mut a = Matrix4::<f64>::zeros();
        let (mut r_theta, mut r_phi) = (Vector4::<f64>::zeros(), Vector4::<f64>::zeros());
        for j in lo..hi {
            // Normalised time and values relative to the centre keep the 4×4 well conditioned.
            let x = (t[j] - t[i]) / half_width_s;
            let v = Vector4::new(1.0, x, x * x, x * x * x);
            a += v * v.transpose();
            r_theta += v * (swing.theta_rad[j] - swing.theta_rad[i]);
            r_phi += v * (swing.phi_rad[j] - swing.phi_rad[i]);
        }
        let Some(ch) = a.cholesky() else { continue };
        let (ct, cp) = (ch.solve(&r_theta), ch.solve(&r_phi));
        out.theta[i] = swing.theta_rad[i] + ct[0];
        out.theta_dot[i] = ct[1] / half_width_s;
        out.phi[i] = swing.phi_rad[i] + cp[0];
        out.phi_dot[i] = cp[1] / half_width_s;
    }
    Ok(out)
}

/// ∫ sgn(r) dt over one sample interval of length `dt` with r linear between `r0` and `r1`.
fn sign_integral(r0: f64, r1: f64, dt: f64) -> f64 {
    let (s0, s1) = (sgn0(r0), sgn0(r1));
    if s0 == s1 || s0 == 0.0 || s1 == 0.0 {
        return 0.5 * (s0 + s1) * dt;
    }
    let f = r0 / (r0 - r1); // the zero crossing, as a fraction of the interval
    (s0 * f + s1 * (1.0 - f)) * dt
}

/// One window's equation: `y = −c·s − b·v + τ0·w` (see the crate doc).
#[derive(Debug, Clone, Copy)]
struct Window {
    /// ∫g ψ1 dt − ∫ġ D11 dq1 − ∫ġ D12 dq2, N·m·s.
    y: f64,
    /// ∫g sgn(q̇1) dt, s.
    s: f64,
    /// ∫g dq1, rad.
    v: f64,
    /// ∫g dt, s.
    w: f64,
    t0: f64,
    len: f64,
    /// Largest |q1 − q1_end| in the window, rad (the amplitude about the final rest).
    amp: f64,
}

/// The modulating function on a window of length `len`: `g = sin²(π x/len)` and `ġ`, at `x` s
/// from the window's start. Both vanish at the ends, so the integration by parts leaves no
/// boundary terms (no rates needed there).
fn modulating(x: f64, len: f64) -> (f64, f64) {
    let a = std::f64::consts::PI * x / len;
    (
        a.sin().powi(2),
        std::f64::consts::PI / len * (2.0 * a).sin(),
    )
}

/// The windows of `swing` (each `opts.window_s` long, starting every half window), and how
/// many were left out (still, at rest).
fn windows<P: Plant + ?Sized>(
    plant: &P,
    swing: &Swing,
    sm: &Smoothed,
    opts: &Options,
    len: f64,
) -> (Vec<Window>, usize) {
    let t = swing.t_s;
    let (q1, q2) = (swing.theta_rad, swing.phi_rad);
    let n = t.len();
    let max_gap = 2.5 * median_dt(t);
    let seg = segments(swing, max_gap);
    let valid = |k: usize| sm.theta_dot[k].is_finite();
    // The final rest, for the amplitude: the last valid smoothed angle.
    let rest = (0..n)
        .rev()
        .find(|&k| valid(k))
        .map_or(0.0, |k| sm.theta[k]);
    let mut out = Vec::new();
    let mut left_out = 0usize;
    let mut a = 0usize;
    while a < n {
        if !valid(a) {
            a += 1;
            continue;
        }
        // The window [t_a, t_a + len]: every sample in it valid, no gap.
        let mut b = a;
        while b + 1 < n && t[b + 1] - t[a] <= len + 1e-9 {
            if !valid(b + 1) || seg[b + 1] != seg[a] {
                break;
            }
            b += 1;
        }
        if t[b] - t[a] < len - max_gap {
            // Cut short by a gap, an invalid sample or the end: start again after it.
            a = b + 1;
            continue;
        }
        let mut win = Window {
            y: 0.0,
            s: 0.0,
            v: 0.0,
            w: 0.0,
            t0: t[a],
            len,
            amp: 0.0,
        };
        // The longest stretch below the still rate, and the current one, s.
        let (mut still, mut run) = (0.0f64, 0.0);
        for k in a..b {
            let dt = t[k + 1] - t[k];
            let (g, gd) = modulating(0.5 * (t[k] + t[k + 1]) - t[a], len);
            let mid = Vector2::new(0.5 * (q1[k] + q1[k + 1]), 0.5 * (q2[k] + q2[k + 1]));
            let d = plant.mass_matrix(&mid);
            let (dq1, dq2) = (q1[k + 1] - q1[k], q2[k + 1] - q2[k]);
            win.y += g * plant.gravity(&mid)[0] * dt - gd * (d[(0, 0)] * dq1 + d[(0, 1)] * dq2);
            win.s += g * sign_integral(sm.theta_dot[k], sm.theta_dot[k + 1], dt);
            win.v += g * dq1;
            win.w += g * dt;
            if sm.theta_dot[k + 1].abs() < opts.still_rate_rad_s {
                run += dt;
                still = still.max(run);
            } else {
                run = 0.0;
            }
            win.amp = win.amp.max((sm.theta[k + 1] - rest).abs());
        }
        if still > opts.max_still_s {
            left_out += 1;
        } else {
            out.push(win);
        }
        // The next window starts half a window on.
        let next = t[a] + 0.5 * len;
        let mut k = a + 1;
        while k < n && t[k] < next {
            k += 1;
        }
        a = k;
    }
    (out, left_out)
}

/// Least squares of `y = X β` with X's rows `[−s, −v, w]`; None if X is rank deficient.
fn solve(ws: &[&Window]) -> Option<(Vector4<f64>, DVector<f64>, DMatrix<f64>)> {
    let m = ws.len();
    if m < 3 {
        return None;
    }
    let x = DMatrix::from_fn(m, 3, |i, j| match j {
        0 => -ws[i].s,
        1 => -ws[i].v,
        _ => ws[i].w,
    });
    let y = DVector::from_iterator(m, ws.iter().map(|w| w.y));
    let svd = x.clone().svd(true, true);
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    // Also catches NaN: a swing whose regressors are not finite is no fit.
    if smin.is_nan() || smin <= 1e-9 * smax {
        return None;
    }
    let beta = svd.solve(&y, 1e-12 * smax).ok()?;
    let resid = &y - &x * &beta;
    Some((Vector4::new(beta[0], beta[1], beta[2], 0.0), resid, x))
}

/// Fits the passive joint's Coulomb and viscous friction (and a constant torque) to a swing,
/// with the nominal `plant` for `D` and `ψ` (see the crate doc for the method).
///
/// Errors, in words a user can act on: too few samples, no motion, too little amplitude range
/// to tell Coulomb from viscous friction.
pub fn fit_passive_friction<P: Plant + ?Sized>(
    plant: &P,
    swing: &Swing,
    opts: &Options,
) -> Result<FrictionFit, String> {
    let sm = smooth(swing, opts.smoothing_half_width_s)?;
    fit_smoothed(plant, swing, &sm, opts)
}

fn fit_smoothed<P: Plant + ?Sized>(
    plant: &P,
    swing: &Swing,
    sm: &Smoothed,
    opts: &Options,
) -> Result<FrictionFit, String> {
    let len = match opts.window_s {
        Some(l) if l > 0.0 && l.is_finite() => l,
        Some(l) => {
            return Err(format!(
                "window must be a positive number of seconds, got {l}"
            ))
        }
        None => frequency_smoothed(swing, sm, opts)
            .map(|f| WINDOW_PERIODS / f.hz.value)
            .map_err(|e| format!("too little motion to fit friction ({e})"))?,
    };
    let (ws, left_out) = windows(plant, swing, sm, opts, len);
    // Eight windows (they overlap by half) span about four window lengths: the least that
    // gives the three unknowns and a spread to judge them by.
    const MIN_WINDOWS: usize = 8;
    if ws.len() < MIN_WINDOWS {
        return Err(format!(
            "too little motion: {} windows of {len:.2} s with the passive joint moving \
             (|rate| above {} rad/s), at least {MIN_WINDOWS} needed; \
             {left_out} windows were still (at rest or stuck). Release the pendulum from \
             about 1 rad and record until it comes to rest",
            ws.len(),
            opts.still_rate_rad_s
        ));
    }
    let all: Vec<&Window> = ws.iter().collect();
    let (beta, resid, x) = solve(&all).ok_or_else(|| {
        "the swing cannot separate Coulomb from viscous friction (its amplitude hardly \
         changes over the log): record a longer swing, until it comes to rest"
            .to_string()
    })?;
    let m = ws.len();
    let dof = (m - 3).max(1) as f64;
    let sigma2 = resid.norm_squared() / dof;
    // Delete-one-block jackknife over contiguous blocks of windows.
    let blocks = opts.blocks.clamp(2, (m / 3).max(2)).min(m);
    let mut reps: Vec<Vector4<f64>> = Vec::with_capacity(blocks);
    for k in 0..blocks {
        let (lo, hi) = (k * m / blocks, (k + 1) * m / blocks);
        let kept: Vec<&Window> = all[..lo].iter().chain(&all[hi..]).copied().collect();
        if let Some((b, _, _)) = solve(&kept) {
            reps.push(b);
        }
    }
    if reps.len() < 2 {
        return Err(
            "the fit rests on a single part of the swing (leaving any block out \
                    makes it unsolvable): record a longer swing"
                .into(),
        );
    }
    let g = reps.len() as f64;
    let mean: Vector4<f64> = reps.iter().sum::<Vector4<f64>>() / g;
    let var: Vector4<f64> = reps
        .iter()
        .map(|b| (b - mean).component_mul(&(b - mean)))
        .sum::<Vector4<f64>>()
        * ((g - 1.0) / g);
    // The larger of the jackknife's and least squares' errors: either alone was a little
    // optimistic on some simulated swings.
    let ols_var = (x.transpose() * &x)
        .try_inverse()
        .map(|c| Vector4::new(c[(0, 0)], c[(1, 1)], c[(2, 2)], 0.0) * sigma2)
        .unwrap_or(Vector4::repeat(f64::NAN));
    let est = |i: usize| Estimate {
        value: beta[i],
        std: var[i].max(ols_var[i]).sqrt(),
    };
    let rms = (ws
        .iter()
        .zip(resid.iter())
        .map(|(w, r)| (r / w.w).powi(2))
        .sum::<f64>()
        / m as f64)
        .sqrt();
    Ok(FrictionFit {
        coulomb_nm: est(0),
        viscous_nm_s: est(1),
        offset_nm: est(2),
        window_s: len,
        windows: m,
        windows_left_out: left_out,
        blocks: reps.len(),
        span_s: (ws[0].t0, ws[m - 1].t0 + ws[m - 1].len),
        max_amplitude_rad: ws.iter().map(|w| w.amp).fold(0.0, f64::max),
        residual_rms_nm: rms,
        ols_std: (ols_var[0].sqrt(), ols_var[1].sqrt()),
    })
}

/// Turning points of the passive joint: where the smoothed rate changes sign between two
/// excursions beyond ±`threshold` of opposite signs (of several crossings in between, which
/// noise makes near a slow turn, the last); each with the smoothed angle there.
fn turning_points(t: &[f64], sm: &Smoothed, threshold: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    // Sign of the last excursion beyond the threshold (0: none yet), and the last crossing.
    let mut sign = 0.0;
    let mut crossing: Option<(f64, f64)> = None;
    for k in 1..t.len() {
        let (r0, r1) = (sm.theta_dot[k - 1], sm.theta_dot[k]);
        if !(r0.is_finite() && r1.is_finite()) {
            (sign, crossing) = (0.0, None); // a gap: start afresh
            continue;
        }
        if sgn0(r0) * sgn0(r1) < 0.0 {
            let f = r0 / (r0 - r1);
            crossing = Some((
                t[k - 1] + f * (t[k] - t[k - 1]),
                sm.theta[k - 1] + f * (sm.theta[k] - sm.theta[k - 1]),
            ));
        }
        if r1.abs() > threshold && sgn0(r1) != sign {
            if sign != 0.0 {
                out.extend(crossing);
            }
            (sign, crossing) = (sgn0(r1), None);
        }
    }
    out
}

/// The passive joint's natural frequency from the turning points of a free swing (no motor
/// torque: pass only the part of a log where the stack was not driving).
pub fn natural_frequency(swing: &Swing, opts: &Options) -> Result<Frequency, String> {
    let sm = smooth(swing, opts.smoothing_half_width_s)?;
    frequency_smoothed(swing, &sm, opts)
}

fn frequency_smoothed(swing: &Swing, sm: &Smoothed, opts: &Options) -> Result<Frequency, String> {
    // Twice the still rate: a turn must be an excursion well clear of the rate's noise.
    let tp = turning_points(swing.t_s, sm, 2.0 * opts.still_rate_rad_s);
    let halves: Vec<(f64, f64, f64)> = tp
        .windows(2)
        .map(|w| (w[0].0, w[1].0 - w[0].0, 0.5 * (w[1].1 - w[0].1).abs()))
        .collect();
    if halves.len() < 2 {
        return Err(format!(
            "too little free motion for a frequency: {} turning points of the passive joint \
             (at least 3 needed)",
            tp.len()
        ));
    }
    // A swing too slow for the hysteresis merges with its neighbours into one long "half
    // swing" (near rest, or where the hip's mode beats against the bar's): durations far from
    // the median are such merges or splits, not periods.
    let mut d: Vec<f64> = halves.iter().map(|h| h.1).collect();
    d.sort_by(f64::total_cmp);
    let median = d[d.len() / 2];
    let regular = |h: &&(f64, f64, f64)| h.1 > 0.75 * median && h.1 < 1.25 * median;
    let small: Vec<&(f64, f64, f64)> = halves
        .iter()
        .filter(regular)
        .filter(|h| h.2 <= opts.small_amplitude_rad)
        .collect();
    let small_amplitude = small.len() >= 2;
    let used: Vec<&(f64, f64, f64)> = if small_amplitude {
        small
    } else {
        halves.iter().filter(regular).collect()
    };
    if used.len() < 2 {
        return Err(format!(
            "too little free motion for a frequency: {} half swings, {} of a regular length",
            halves.len(),
            used.len()
        ));
    }
    let n = used.len() as f64;
    let mean = used.iter().map(|h| h.1).sum::<f64>() / n;
    let sd = (used.iter().map(|h| (h.1 - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let hz = 1.0 / (2.0 * mean);
    Ok(Frequency {
        hz: Estimate {
            value: hz,
            std: hz * (sd / n.sqrt()) / mean,
        },
        half_swings: used.len(),
        amplitude_rad: used.iter().map(|h| h.2).fold(0.0, f64::max),
        small_amplitude,
        all_half_swings: halves,
    })
}

/// Frequencies of the linearised model about the rest configuration `q0` (gymnast hanging:
/// θ = 0, φ = 0): `D(q0) q̈ + ∂ψ/∂q(q0) q = 0`. None if `q0` is not a stable rest (the IWIP's
/// upright).
pub fn model_frequencies<P: Plant + ?Sized>(
    plant: &P,
    q0: &Vector2<f64>,
) -> Option<ModelFrequencies> {
    let d = plant.mass_matrix(q0);
    let k = plant.gravity_jacobian(q0);
    let tau = std::f64::consts::TAU;
    // Locked: only q1 moves, so the inertia is D11 and the stiffness ∂ψ1/∂q1.
    let locked = k[(0, 0)] / d[(0, 0)];
    // Free: ω² are the eigenvalues of D⁻¹K (real and positive for a stable rest).
    let a: Matrix2<f64> = d.try_inverse()? * k;
    let (tr, det) = (a.trace(), a.determinant());
    let disc = tr * tr / 4.0 - det;
    if !(locked > 0.0 && det > 0.0 && disc >= 0.0 && tr > 0.0) {
        return None;
    }
    let (w2_lo, w2_hi) = (tr / 2.0 - disc.sqrt(), tr / 2.0 + disc.sqrt());
    if w2_lo <= 0.0 {
        return None;
    }
    Some(ModelFrequencies {
        locked_hz: locked.sqrt() / tau,
        free_hz: [w2_lo.sqrt() / tau, w2_hi.sqrt() / tau],
    })
}

/// Everything from one swing: friction, and frequency where there is free motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    pub friction: FrictionFit,
    /// Err: why no frequency could be measured.
    pub frequency: Result<Frequency, String>,
    /// Range of the actuated joint's angle over the swing, rad (how far the hip moved).
    pub phi_range_rad: f64,
}

/// Fits the friction to `swing` and measures the frequency on `free` (the part without motor
/// torque; the whole swing for a disarmed log).
pub fn identify<P: Plant + ?Sized>(
    plant: &P,
    swing: &Swing,
    free: Option<&Swing>,
    opts: &Options,
) -> Result<Identified, String> {
    let sm = smooth(swing, opts.smoothing_half_width_s)?;
    let friction = fit_smoothed(plant, swing, &sm, opts)?;
    let frequency = match free {
        Some(f) => natural_frequency(f, opts),
        None => Err("no part of the log was free of motor torque".into()),
    };
    let (lo, hi) = swing
        .phi_rad
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &p| {
            (l.min(p), h.max(p))
        });
    Ok(Identified {
        friction,
        frequency,
        phi_range_rad: hi - lo,
    })
}

#[cfg(test)]
mod tests;
