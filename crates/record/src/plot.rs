//! `rig plot FILE -o out.png`: the figure of the source documents from a log — the passive and
//! actuated angles (θ, φ for the gymnast; q1, q2 for the IWIP), their rates and the torque
//! against time in stacked panels, with the spans where the stack was armed shaded green.
//!
//! Drawn with plotters' bitmap backend. Text uses the `ab_glyph` rasteriser with DejaVu Sans
//! compiled in (from the `dejavu` crate), so no system font, fontconfig or freetype is needed.
//! Long runs are reduced to a min/max envelope per pixel column, which keeps every spike
//! visible while drawing a few thousand points per series.

use crate::read::{self, Rec};
use plotters::prelude::*;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// Size of the picture.
#[derive(Debug, Clone)]
pub struct PlotOptions {
    pub width: u32,
    pub height: u32,
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self {
            width: 1400,
            height: 1500,
        }
    }
}

/// What `plot` drew.
#[derive(Debug, Clone)]
pub struct PlotReport {
    /// The clock of the time axis.
    pub time_base: TimeBase,
    pub output: PathBuf,
    /// Samples of state (or measurement when there is no state), actuation, command.
    pub samples: usize,
    pub duration_s: f64,
    /// Armed spans found, (start, end) in s from the start of the plot.
    pub armed: Vec<(f64, f64)>,
}

#[derive(Deserialize)]
struct Row {
    theta: Option<f64>,
    phi: Option<f64>,
    theta_dot: Option<f64>,
    phi_dot: Option<f64>,
    tau: Option<f64>,
    tau_request: Option<f64>,
    tau_measured: Option<f64>,
    armed: Option<u8>,
    t_board_s: Option<f64>,
    stamp: Option<RowStamp>,
    /// `rig/command`: the controller's mode and plotting signals.
    mode: Option<u8>,
    signals: Option<Vec<f64>>,
}

/// The gymnast's planned θ and φ (rad) of a `rig/command` row while the trajectory swing-up
/// tracks its plan (swing-up mode with signals[5] = 1: docs/CONTROL.md "Trajectory
/// swing-up"), else NaN.
fn planned(r: &Row) -> [f64; 2] {
    let tracking = r.mode == Some(rig_bus::msg::ControllerMode::SwingUp as u8)
        && r.signals
            .as_ref()
            .is_some_and(|s| s.len() > 5 && s[5] == 1.0);
    match (&r.signals, tracking) {
        (Some(s), true) => [s[1], s[2]],
        _ => [f64::NAN; 2],
    }
}

/// Lines whose label starts with this are drawn dashed (the plan beside the measurement).
const PLANNED: &str = "planned";

#[derive(Deserialize)]
struct RowStamp {
    seq: Option<u64>,
}

#[derive(Default)]
struct Series {
    /// Wall-clock publish time, ns.
    t: Vec<u64>,
    /// Measurement seq the message descends from.
    seq: Vec<Option<u64>>,
    /// Board time, s (measurement and state carry it).
    board: Vec<Option<f64>>,
    v: Vec<[f64; 4]>,
}

/// The clock a plot's time axis follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBase {
    /// The board's time stamps (measurement/state `t_board_s`).
    Board,
    /// Publish times on the PC's clock.
    Wall,
}

/// Replaces every series' times by board times (ns) if all messages can be placed on the
/// board's clock, and says which clock the times now follow.
fn board_times(series: &mut [&mut Series]) -> TimeBase {
    let mut by_seq: std::collections::HashMap<u64, f64> = std::collections::HashMap::new();
    for s in series.iter() {
        for (q, b) in s.seq.iter().zip(&s.board) {
            if let (Some(q), Some(b)) = (q, b) {
                match by_seq.insert(*q, *b) {
                    // The same seq at two board times: rig-io restarted and numbered again.
                    Some(old) if (old - b).abs() > 1e-9 => return TimeBase::Wall,
                    _ => {}
                }
            }
        }
    }
    let mut placed: Vec<Vec<u64>> = Vec::with_capacity(series.len());
    for s in series.iter() {
        let mut t = Vec::with_capacity(s.t.len());
        for (q, b) in s.seq.iter().zip(&s.board) {
            let board = b.or_else(|| q.and_then(|q| by_seq.get(&q).copied()));
            match board {
                Some(x) if x >= 0.0 => t.push((x * 1e9).round() as u64),
                _ => return TimeBase::Wall,
            }
        }
        placed.push(t);
    }
    for (s, t) in series.iter_mut().zip(placed) {
        s.t = t;
    }
    TimeBase::Board
}

/// What the figure's title and time axis say.
#[derive(Clone, Copy)]
struct Labels<'a> {
    input: &'a Path,
    iwip: bool,
    x_desc: &'a str,
}

fn nan(x: Option<f64>) -> f64 {
    x.unwrap_or(f64::NAN)
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The compiled-in font is valid; if it were not, text would be missing, not a crash.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Reduces (x, y) to at most ~2 × `buckets` points: the min and max of each x bucket, in order.
fn envelope(points: &[(f64, f64)], x0: f64, x1: f64, buckets: usize) -> Vec<(f64, f64)> {
    if points.len() <= 2 * buckets || x1 <= x0 {
        return points.to_vec();
    }
    let mut out = Vec::with_capacity(2 * buckets + 2);
    let width = (x1 - x0) / buckets as f64;
    let mut i = 0;
    while i < points.len() {
        let b = ((points[i].0 - x0) / width).floor();
        let mut lo = points[i];
        let mut hi = points[i];
        let mut j = i;
        while j < points.len() && ((points[j].0 - x0) / width).floor() == b {
            if points[j].1 < lo.1 {
                lo = points[j];
            }
            if points[j].1 > hi.1 {
                hi = points[j];
            }
            j += 1;
        }
        if lo.0 <= hi.0 {
            out.push(lo);
            if hi != lo {
                out.push(hi);
            }
        } else {
            out.push(hi);
            out.push(lo);
        }
        i = j;
    }
    out
}

/// Splits a series at non-finite values into runs of finite points.
fn runs(points: impl Iterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for (x, y) in points {
        if y.is_finite() {
            if let Some(last) = out.last_mut() {
                last.push((x, y));
            }
        } else if out.last().is_some_and(|l| !l.is_empty()) {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}

/// One curve: legend label, colour, points (s, value).
type Line = (String, RGBColor, Vec<(f64, f64)>);

struct Panel {
    label: String,
    lines: Vec<Line>,
}

/// One log's series, on one time base.
struct RunData {
    state: Series,
    meas: Series,
    act: Series,
    cmd: Series,
    rig_text: String,
    time_base: TimeBase,
}

/// Reads the series `plot` draws from `input`.
fn read_run(input: &Path) -> Result<RunData, String> {
    let bytes = read::read_file(input)?;
    let mut state = Series::default();
    let mut meas = Series::default();
    let mut act = Series::default();
    let mut cmd = Series::default();
    let mut rig_text = String::new();
    let scan = read::scan(&bytes, |rec| {
        match rec {
            Rec::Message {
                channel,
                header,
                data,
            } => {
                let target = match channel.topic.as_str() {
                    "/rig/state" => &mut state,
                    "/rig/measurement" => &mut meas,
                    "/rig/actuation" => &mut act,
                    "/rig/command" => &mut cmd,
                    _ => return Ok(()),
                };
                let Ok(r) = serde_json::from_slice::<Row>(data) else {
                    return Ok(());
                };
                // publish_time is the message's own stamp (t_rx_ns of its measurement) on
                // the wall clock: the same time base for every topic.
                target.t.push(header.publish_time);
                target.seq.push(r.stamp.as_ref().and_then(|s| s.seq));
                target.board.push(r.t_board_s.filter(|x| x.is_finite()));
                target.v.push(match channel.topic.as_str() {
                    "/rig/state" => [nan(r.theta), nan(r.phi), nan(r.theta_dot), nan(r.phi_dot)],
                    "/rig/measurement" => [nan(r.theta), nan(r.phi), nan(r.tau_measured), f64::NAN],
                    "/rig/actuation" => [
                        nan(r.tau),
                        r.armed.map_or(f64::NAN, f64::from),
                        f64::NAN,
                        f64::NAN,
                    ],
                    _ => {
                        let [theta, phi] = planned(&r);
                        [nan(r.tau_request), theta, phi, f64::NAN]
                    }
                });
            }
            Rec::Metadata(m) if m.name == "rig" => {
                rig_text = m.metadata.get("text").cloned().unwrap_or_default();
            }
            _ => {}
        }
        Ok(())
    })
    .map_err(|e| format!("{}: {e}", input.display()))?;

    // The board's clock is the time axis when every message can be placed on it (command and
    // actuation through their measurement's seq): a lock-step run's wall clock runs at
    // whatever speed the machine allowed. Otherwise (seqs reused after a rig-io restart,
    // messages without a measurement), the wall clock.
    let time_base = board_times(&mut [&mut state, &mut meas, &mut act, &mut cmd]);
    if state.t.is_empty() && meas.t.is_empty() {
        return Err(format!(
            "{}: no /rig/state or /rig/measurement messages to plot{}",
            input.display(),
            scan.stopped.map(|s| format!(" ({s})")).unwrap_or_default()
        ));
    }
    Ok(RunData {
        state,
        meas,
        act,
        cmd,
        rig_text,
        time_base,
    })
}

impl RunData {
    fn all(&self) -> [&Series; 4] {
        [&self.state, &self.meas, &self.act, &self.cmd]
    }
    fn t0(&self) -> u64 {
        self.all()
            .iter()
            .filter_map(|s| s.t.iter().min())
            .min()
            .copied()
            .unwrap_or(0)
    }
    fn t1(&self) -> u64 {
        self.all()
            .iter()
            .filter_map(|s| s.t.iter().max())
            .max()
            .copied()
            .unwrap_or(0)
    }
    fn positions(&self) -> &Series {
        if self.state.t.is_empty() {
            &self.meas
        } else {
            &self.state
        }
    }
}

/// Draws `input`'s θ/φ (or q1/q2), their rates and τ against time into the PNG `output`.
pub fn plot(input: &Path, output: &Path, opts: &PlotOptions) -> Result<PlotReport, String> {
    plot_runs(&[input], output, opts)
}

/// Colours of the first run (the one whose armed spans are shaded) and of the others, in
/// the order: position and rate, applied τ, requested τ, measured τ.
const PALETTES: [[RGBColor; 4]; 3] = [
    [
        RGBColor(31, 90, 180),
        RGBColor(200, 40, 40),
        RGBColor(110, 110, 110),
        RGBColor(230, 150, 30),
    ],
    [
        RGBColor(240, 120, 20),
        RGBColor(130, 40, 170),
        RGBColor(60, 160, 150),
        RGBColor(150, 110, 60),
    ],
    [
        RGBColor(20, 150, 60),
        RGBColor(220, 60, 160),
        RGBColor(90, 90, 200),
        RGBColor(120, 120, 40),
    ],
];

/// Draws one or more runs over each other (`rig plot A.mcap B.mcap`: a recording and its
/// replay, or two replays), each against its own start, each run in its own colours; the
/// first run's armed spans are shaded. The report is the first run's.
pub fn plot_runs(
    inputs: &[&Path],
    output: &Path,
    opts: &PlotOptions,
) -> Result<PlotReport, String> {
    if inputs.is_empty() || inputs.len() > PALETTES.len() {
        return Err(format!(
            "plot takes 1 to {} logs, got {}",
            PALETTES.len(),
            inputs.len()
        ));
    }
    let runs_data = inputs
        .iter()
        .map(|p| read_run(p))
        .collect::<Result<Vec<_>, _>>()?;
    let overlay = runs_data.len() > 1;
    let names: Vec<String> = inputs
        .iter()
        .map(|p| {
            p.file_name()
                .map_or("log".into(), |n| n.to_string_lossy().into_owned())
        })
        .collect();
    let x1 = runs_data
        .iter()
        .map(|r| r.t1().saturating_sub(r.t0()) as f64 * 1e-9)
        .fold(1e-3, f64::max);
    let first = &runs_data[0];
    let col = |r: &RunData, s: &Series, k: usize| -> Vec<(f64, f64)> {
        let t0 = r.t0();
        let mut p: Vec<(f64, f64)> =
            s.t.iter()
                .zip(&s.v)
                .map(|(t, v)| (t.saturating_sub(t0) as f64 * 1e-9, v[k]))
                .collect();
        p.sort_by(|a, b| a.0.total_cmp(&b.0));
        p
    };

    // Armed spans from actuation.armed.
    let mut armed = Vec::new();
    let mut start: Option<f64> = None;
    for (x, a) in col(first, &first.act, 1) {
        match (a >= 0.5, start) {
            (true, None) => start = Some(x),
            (false, Some(s)) => {
                armed.push((s, x));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        armed.push((s, x1));
    }

    let iwip = rig_model::config::RigFile::parse_unvalidated(&first.rig_text)
        .map(|r| r.kind() == rig_model::config::RigKind::Iwip)
        .unwrap_or(false);
    let (p, a) = if iwip { ("q1", "q2") } else { ("θ", "φ") };
    let mut panels = vec![
        Panel {
            label: format!("{p} (rad)"),
            lines: vec![],
        },
        Panel {
            label: format!("{a} (rad)"),
            lines: vec![],
        },
    ];
    if !first.state.t.is_empty() {
        panels.push(Panel {
            label: format!("d{p}/dt (rad/s)"),
            lines: vec![],
        });
        panels.push(Panel {
            label: format!("d{a}/dt (rad/s)"),
            lines: vec![],
        });
    }
    panels.push(Panel {
        label: "τ (N·m)".into(),
        lines: vec![],
    });
    let tau_panel = panels.len() - 1;
    for (i, r) in runs_data.iter().enumerate() {
        let [pos, applied, requested, measured] = PALETTES[i];
        // In an overlay each line's legend names its log; alone, the τ lines are named.
        let tag = |what: &str| {
            if overlay {
                format!("{what} {}", names[i])
            } else {
                what.to_string()
            }
        };
        panels[0]
            .lines
            .push((tag(p), pos, col(r, r.positions(), 0)));
        panels[1]
            .lines
            .push((tag(a), pos, col(r, r.positions(), 1)));
        // The trajectory swing-up's plan, dashed beside the measured angles.
        for (k, panel) in panels.iter_mut().take(2).enumerate() {
            let plan = col(r, &r.cmd, k + 1);
            if plan.iter().any(|p| p.1.is_finite()) {
                panel.lines.push((tag(PLANNED), applied, plan));
            }
        }
        if !first.state.t.is_empty() && !r.state.t.is_empty() {
            panels[2]
                .lines
                .push((tag("rate"), pos, col(r, &r.state, 2)));
            panels[3]
                .lines
                .push((tag("rate"), pos, col(r, &r.state, 3)));
        }
        let tau = &mut panels[tau_panel].lines;
        if !r.cmd.t.is_empty() {
            tau.push((tag("requested"), requested, col(r, &r.cmd, 0)));
        }
        if !r.meas.t.is_empty() && !overlay {
            tau.push((tag("measured"), measured, col(r, &r.meas, 2)));
        }
        if !r.act.t.is_empty() {
            tau.push((tag("applied"), applied, col(r, &r.act, 0)));
        }
    }

    register_font();
    let x_desc = match first.time_base {
        TimeBase::Board => "t (s), board clock",
        TimeBase::Wall => "t (s), wall clock",
    };
    let title = names.join(" vs ");
    let labels = Labels {
        input: Path::new(&title),
        iwip,
        x_desc,
    };
    draw(output, opts, &panels, &armed, x1, &labels)
        .map_err(|e| format!("cannot draw {}: {e}", output.display()))?;
    let positions = first.positions();
    Ok(PlotReport {
        time_base: first.time_base,
        output: output.to_path_buf(),
        samples: positions.t.len() + first.act.t.len() + first.cmd.t.len(),
        duration_s: x1,
        armed,
    })
}

fn draw(
    output: &Path,
    opts: &PlotOptions,
    panels: &[Panel],
    armed: &[(f64, f64)],
    x1: f64,
    labels: &Labels,
) -> Result<(), String> {
    let Labels {
        input,
        iwip,
        x_desc,
    } = *labels;
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let root =
        BitMapBackend::new(output, (opts.width.max(200), opts.height.max(200))).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (top, rest) = root.split_vertically(44);
    let name = input
        .file_name()
        .map_or("log".into(), |n| n.to_string_lossy().into_owned());
    top.draw_text(
        &format!(
            "{name} — {} — green: armed",
            if iwip { "IWIP" } else { "gymnast" }
        ),
        &("sans-serif", 22).into_font().color(&BLACK),
        (80, 12),
    )
    .map_err(|x| e(&x))?;
    let areas = rest.split_evenly((panels.len(), 1));
    let buckets = (opts.width as usize).max(200);
    let shade = RGBColor(205, 240, 205);
    for (i, (panel, area)) in panels.iter().zip(areas.iter()).enumerate() {
        let last = i + 1 == panels.len();
        let (y0, y1) = range(panel.lines.iter().flat_map(|l| l.2.iter().map(|p| p.1)));
        let mut chart = ChartBuilder::on(area)
            .margin_left(10)
            .margin_right(20)
            .margin_top(6)
            .margin_bottom(4)
            .x_label_area_size(if last { 40 } else { 18 })
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..x1, y0..y1)
            .map_err(|x| e(&x))?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(panel.label.as_str())
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235));
        if last {
            mesh.x_desc(x_desc);
        }
        mesh.draw().map_err(|x| e(&x))?;
        chart
            .draw_series(
                armed
                    .iter()
                    .map(|(a, b)| Rectangle::new([(*a, y0), (*b, y1)], shade.filled())),
            )
            .map_err(|x| e(&x))?;
        let mut legend = false;
        for (label, color, points) in &panel.lines {
            let color = *color;
            let mut first = true;
            for run in runs(points.iter().copied()) {
                let pts = envelope(&run, 0.0, x1, buckets);
                let s = if label.starts_with(PLANNED) {
                    chart.draw_series(DashedLineSeries::new(pts, 6, 4, color.stroke_width(2)))
                } else {
                    chart.draw_series(LineSeries::new(pts, color.stroke_width(1)))
                }
                .map_err(|x| e(&x))?;
                if first && panel.lines.len() > 1 {
                    s.label(label.as_str()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                    });
                    legend = true;
                }
                first = false;
            }
        }
        if legend {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(("sans-serif", 14))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|x| e(&x))?;
        }
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_keeps_extremes() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| {
                (
                    i as f64 * 1e-3,
                    if i == 54_321 { 50.0 } else { (i as f64).sin() },
                )
            })
            .collect();
        let e = envelope(&pts, 0.0, 100.0, 500);
        assert!(e.len() <= 1002);
        assert!(e.iter().any(|p| p.1 == 50.0));
        assert!(e.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn runs_split_at_nan() {
        let r = runs([(0.0, 1.0), (1.0, f64::NAN), (2.0, 2.0), (3.0, 3.0)].into_iter());
        assert_eq!(r.len(), 2);
        assert_eq!(r[1].len(), 2);
    }
}
