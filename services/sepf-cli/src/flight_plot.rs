//! Pictures of recordings (SVG, plotters' SVG backend, the style of
//! [`crate::plot`]):
//!
//! - [`replay_figures`] (`sepf flight replay --plot DIR`): recorded against
//!   re-run over time: speed `|v_ref|`, `v_ref` per axis, braking `|v_ca|`,
//!   the nearest distance, `|Δv_ref|`, and `summary.txt`.
//! - [`report`] (`sepf flight report FILE --out DIR`): the flight itself:
//!   the path seen from above with the clouds in the world frame, speed and
//!   clearance, `v_in` against `v_ref`, the filter's status as colour bands,
//!   the latency, and `index.html` showing them under the `flight info`.
//!
//! Time axes are seconds since the first step (replay) or since the first
//! message of the recording (report), on the recording's one clock
//! (`CLOCK_MONOTONIC`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3, Vec3};
use plotters::coord::Shift;
use plotters::prelude::*;
use sepf_msgs::{ReferenceStatus, VehicleState, VelocityReference, NO_SEQ};
use serde_json::Value;

use crate::flight_data::{self, FlightInfo, Recorded, StepDiff};
use crate::plot::{
    equal_aspect, legend_box, pe, widen, Chart, CA_COLOR, CMD_COLOR, REF_COLOR, TRAJ_COLOR,
};

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// Width of every time figure, px.
const WIDTH: u32 = 1000;
/// Height of one time panel, px.
const PANEL_H: u32 = 260;
/// Points per line at most: longer lines keep each bucket's extremes.
const MAX_LINE_POINTS: usize = 3000;
/// Cloud points drawn in the path figure at most.
pub const MAX_CLOUD_POINTS: usize = 4000;

/// The recorded side of a replay figure.
const RECORDED_COLOR: RGBColor = RGBColor(140, 140, 150);

/// One line of a time panel: `(t, y)` points, non-finite `y` = a gap.
struct Line {
    name: String,
    color: RGBColor,
    width: u32,
    points: Vec<(f32, f32)>,
}

impl Line {
    fn new(name: impl Into<String>, color: RGBColor, width: u32, points: Vec<(f32, f32)>) -> Line {
        Line {
            name: name.into(),
            color,
            width,
            points,
        }
    }
}

/// The finite runs of `points` (a non-finite `y` splits them).
fn segments(points: &[(f32, f32)]) -> Vec<Vec<(f32, f32)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for &(t, y) in points {
        if t.is_finite() && y.is_finite() {
            cur.push((t, y));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// At most about `max` points of `seg`: per bucket its lowest and highest
/// point, in time order, so spikes stay visible.
fn decimate(seg: Vec<(f32, f32)>, max: usize) -> Vec<(f32, f32)> {
    if seg.len() <= max {
        return seg;
    }
    let per = seg.len().div_ceil(max / 2);
    let mut out = Vec::with_capacity(max + 2);
    for bucket in seg.chunks(per) {
        let lo = bucket
            .iter()
            .enumerate()
            .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
            .map(|(i, _)| i)
            .unwrap_or(0);
        let hi = bucket
            .iter()
            .enumerate()
            .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
            .map(|(i, _)| i)
            .unwrap_or(0);
        let (a, b) = (lo.min(hi), lo.max(hi));
        out.push(bucket[a]);
        if b != a {
            out.push(bucket[b]);
        }
    }
    out
}

/// The range of the finite values, padded; `(0, 1)` for none.
fn value_range(values: impl Iterator<Item = f32>) -> (f32, f32) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-6 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// The time range of every line's points.
fn time_range(lines: &[&[Line]]) -> (f32, f32) {
    let (lo, hi) = value_range(
        lines
            .iter()
            .flat_map(|ls| ls.iter())
            .flat_map(|l| l.points.iter().map(|p| p.0)),
    );
    (lo.min(hi - 1e-3), hi)
}

/// One panel of lines over `xr` (s): caption, axes, lines, legend. A line
/// without a finite point is in the legend as "(none)".
fn time_panel(
    area: &Area<'_>,
    caption: &str,
    y_desc: &str,
    xr: (f32, f32),
    lines: &[Line],
) -> Result<(), String> {
    let yr = value_range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)));
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 15))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .light_line_style(RGBColor(240, 240, 240))
        .draw()
        .map_err(pe)?;
    for line in lines {
        let style = line.color.stroke_width(line.width);
        let segs = segments(&line.points);
        let max_each = MAX_LINE_POINTS / segs.len().max(1) + 2;
        let mut labelled = false;
        for seg in segs {
            let series = chart
                .draw_series(LineSeries::new(decimate(seg, max_each), style))
                .map_err(pe)?;
            if !labelled {
                series
                    .label(line.name.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
                labelled = true;
            }
        }
        if !labelled {
            chart
                .draw_series(std::iter::empty::<PathElement<(f32, f32)>>())
                .map_err(pe)?
                .label(format!("{} (none)", line.name))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
    }
    legend_box(&mut chart, SeriesLabelPosition::UpperRight)
}

/// A figure of stacked time panels `(caption, y axis, lines)` over one
/// time range, with a title line.
fn time_figure(
    path: &Path,
    title: &str,
    panels: &[(String, &str, Vec<Line>)],
) -> Result<(), String> {
    let all: Vec<&[Line]> = panels.iter().map(|p| p.2.as_slice()).collect();
    let xr = time_range(&all);
    let n = panels.len() as u32;
    let root = SVGBackend::new(path, (WIDTH, 36 + n * PANEL_H)).into_drawing_area();
    root.fill(&WHITE).map_err(pe)?;
    let (head, body) = root.split_vertically(36);
    head.draw(&Text::new(title.to_owned(), (12, 10), ("sans-serif", 17)))
        .map_err(pe)?;
    for (area, (caption, y_desc, lines)) in body.split_evenly((panels.len(), 1)).iter().zip(panels)
    {
        time_panel(area, caption, y_desc, xr, lines)?;
    }
    root.present().map_err(pe)
}

/// `|v|`.
fn norm(v: [f32; 3]) -> f32 {
    Vec3::from_array(v).length()
}

/// Creates `dir` (and its parents); `flag` names it in the error.
fn make_dir(dir: &Path, flag: &str) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{flag} {}: {e}", dir.display()))
}

// ---------------------------------------------------------------------------
// sepf flight replay --plot DIR

/// The recorded and the re-run value of each step, as two lines.
fn both(steps: &[StepDiff], t0: u64, f: impl Fn(&StepDiff) -> [f32; 2]) -> Vec<Line> {
    let t = |s: &StepDiff| s.t_s(t0) as f32;
    let pick = |k: usize| steps.iter().map(|s| (t(s), f(s)[k])).collect::<Vec<_>>();
    vec![
        Line::new("recorded", RECORDED_COLOR, 4, pick(0)),
        Line::new("re-run", CA_COLOR, 1, pick(1)),
    ]
}

/// The short account of a replay's summary: counts, the largest `|Δv_ref|`
/// and where in time the differences are.
pub fn summary_text(file: &Path, summary: &Value) -> String {
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: {} references, {} replayed ({} with inputs missing), {} identical, {} differ, {} changed status",
        file.display(),
        summary["references"],
        summary["replayed"],
        summary["missing_inputs"],
        summary["identical"],
        summary["differing"],
        summary["status_changed"],
    );
    for (name, key, unit) in [
        ("|Δv_ref|", "v_ref_diff_mps", "m/s"),
        ("|Δspeed|", "speed_diff_mps", "m/s"),
        ("|Δbraking| (|v_ca|)", "braking_diff_mps", "m/s"),
        ("|Δnearest|", "nearest_diff_m", "m"),
    ] {
        let _ = writeln!(
            out,
            "{name}: max {:.3} {unit}, mean {:.3} {unit}",
            f(&summary[key]["max"]),
            f(&summary[key]["mean"])
        );
    }
    match summary["differing_span_s"].as_array() {
        Some(span) if span.len() == 2 => {
            let _ = writeln!(
                out,
                "differing steps from t = {:.2} s to t = {:.2} s",
                f(&span[0]),
                f(&span[1])
            );
        }
        _ => {
            let _ = writeln!(out, "no step differs");
        }
    }
    for s in summary["largest_v_ref_diffs"]
        .as_array()
        .into_iter()
        .flatten()
    {
        let _ = writeln!(
            out,
            "  t = {:.2} s (reference seq {}): |Δv_ref| {:.3} m/s",
            f(&s["t_s"]),
            s["seq"],
            f(&s["v_ref_diff_mps"])
        );
    }
    out
}

/// Writes the replay's figures and `summary.txt` into `dir` (made if
/// missing); returns the files written.
pub fn replay_figures(
    file: &Path,
    steps: &[StepDiff],
    summary: &Value,
    dir: &Path,
) -> Result<Vec<PathBuf>, String> {
    if steps.is_empty() {
        return Err(format!(
            "--plot: {} holds no filter/reference to compare",
            file.display()
        ));
    }
    make_dir(dir, "--plot")?;
    let t0 = steps[0].t_ns;
    let name = file.display();
    let mut written = Vec::new();
    let mut figure = |stem: &str, title: String, panels: Vec<(String, &str, Vec<Line>)>| {
        let path = dir.join(format!("{stem}.svg"));
        time_figure(&path, &title, &panels).map_err(|e| format!("{}: {e}", path.display()))?;
        written.push(path);
        Ok::<(), String>(())
    };
    figure(
        "replay-speed",
        format!("{name}: speed |v_ref|, recorded vs re-run"),
        vec![(
            "speed |v_ref|".into(),
            "m/s",
            both(steps, t0, StepDiff::speed),
        )],
    )?;
    figure(
        "replay-v_ref",
        format!("{name}: v_ref per body axis (FLU), recorded vs re-run"),
        ["x (forward)", "y (left)", "z (up)"]
            .into_iter()
            .enumerate()
            .map(|(k, axis)| {
                (
                    format!("v_ref {axis}"),
                    "m/s",
                    both(steps, t0, move |s| [s.v_ref[0][k], s.v_ref[1][k]]),
                )
            })
            .collect(),
    )?;
    figure(
        "replay-braking",
        format!(
            "{name}: braking |v_ca| (what the filter took off the command), recorded vs re-run"
        ),
        vec![(
            "braking |v_ca|".into(),
            "m/s",
            both(steps, t0, StepDiff::braking),
        )],
    )?;
    figure(
        "replay-nearest",
        format!("{name}: nearest used point, recorded vs re-run"),
        vec![(
            "nearest distance".into(),
            "m",
            both(steps, t0, |s| s.nearest_m),
        )],
    )?;
    let differing = summary["differing"].as_u64().unwrap_or(0);
    let max = summary["v_ref_diff_mps"]["max"].as_f64().unwrap_or(0.0);
    figure(
        "replay-diff",
        format!(
            "{name}: {differing} of {} steps differ, max |Δv_ref| {max:.3} m/s",
            steps.len()
        ),
        vec![(
            "|Δv_ref| = |v_ref re-run − v_ref recorded|".into(),
            "m/s",
            vec![Line::new(
                "|Δv_ref|",
                CA_COLOR,
                1,
                steps
                    .iter()
                    .map(|s| (s.t_s(t0) as f32, s.v_ref_diff()))
                    .collect(),
            )],
        )],
    )?;
    let text = dir.join("summary.txt");
    std::fs::write(&text, summary_text(file, summary))
        .map_err(|e| format!("--plot {}: {e}", text.display()))?;
    written.push(text);
    Ok(written)
}

// ---------------------------------------------------------------------------
// sepf flight report FILE --out DIR

/// The colour of a status band.
fn status_color(status: Result<ReferenceStatus, u32>) -> RGBColor {
    match status {
        Ok(ReferenceStatus::Ok) => RGBColor(40, 170, 70),
        Ok(ReferenceStatus::NoCommand) => RGBColor(150, 175, 215),
        Ok(ReferenceStatus::NoCloud) => RGBColor(235, 125, 20),
        Ok(ReferenceStatus::StaleCloud) => RGBColor(245, 195, 40),
        Ok(ReferenceStatus::InvalidInput) => RGBColor(150, 0, 150),
        Ok(ReferenceStatus::NoState) => RGBColor(200, 50, 50),
        Ok(ReferenceStatus::StaleState) => RGBColor(240, 130, 130),
        Ok(ReferenceStatus::SecondProducer) => RGBColor(50, 50, 50),
        Err(_) => RGBColor(190, 190, 190),
    }
}

/// A status's name (an unknown raw value as `unknown-N`).
fn status_name(status: Result<ReferenceStatus, u32>) -> String {
    match status {
        Ok(s) => s.as_str().to_owned(),
        Err(raw) => format!("unknown-{raw}"),
    }
}

/// Blue (low) → green → yellow → red (high), for `k` in 0..=1.
fn ramp(k: f32) -> RGBColor {
    let stops = [
        (0.0f32, (40.0f32, 60.0f32, 200.0f32)),
        (0.33, (30.0, 170.0, 170.0)),
        (0.66, (230.0, 200.0, 40.0)),
        (1.0, (210.0, 40.0, 40.0)),
    ];
    let k = if k.is_finite() {
        k.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let i = stops
        .iter()
        .rposition(|s| s.0 <= k)
        .unwrap_or(0)
        .min(stops.len() - 2);
    let (k0, a) = stops[i];
    let (k1, b) = stops[i + 1];
    let t = (k - k0) / (k1 - k0);
    let l = |x: f32, y: f32| (x + (y - x) * t).round() as u8;
    RGBColor(l(a.0, b.0), l(a.1, b.1), l(a.2, b.2))
}

/// What a report is drawn from: the recording sorted by time.
struct Flight<'a> {
    /// The first message's `log_time`, ns: t = 0 of every figure.
    t0: u64,
    /// States by `stamp_taken_ns`.
    states: Vec<&'a VehicleState>,
    /// References as recorded: (log_time, reference).
    refs: &'a [(u64, VelocityReference)],
    rec: &'a Recorded,
}

impl Flight<'_> {
    fn t(&self, ns: u64) -> f32 {
        ((ns as i128 - self.t0 as i128) as f64 * 1e-9) as f32
    }

    /// The state nearest in time to `ns` (its `stamp_taken_ns`).
    fn state_at(&self, ns: u64) -> Option<&VehicleState> {
        let i = self.states.partition_point(|s| s.stamp_taken_ns < ns);
        let before = i.checked_sub(1).map(|j| self.states[j]);
        let after = self.states.get(i).copied();
        match (before, after) {
            (Some(a), Some(b)) => Some(if ns - a.stamp_taken_ns <= b.stamp_taken_ns - ns {
                a
            } else {
                b
            }),
            (a, b) => a.or(b),
        }
    }
}

/// One picture of the report.
struct Figure {
    file: String,
    title: String,
    about: String,
}

/// A figure not drawn, and why.
type Skipped = (String, String);

/// `sepf flight report`: the figures and `index.html` in `out`.
pub fn report(file: &Path, out: &Path) -> Result<(), String> {
    let info = flight_data::info(file).map_err(|e| e.to_string())?;
    let rec = flight_data::read_recorded(file).map_err(|e| e.to_string())?;
    let count = |topic: &str| info.topics.get(topic).map_or(0, |t| t.count);
    if info.topics.values().all(|t| t.count == 0) {
        return Err(format!(
            "{}: the recording holds no messages (no vehicle/state, filter/reference or sensor/points): nothing to draw",
            file.display()
        ));
    }
    if rec.states.is_empty() && rec.references.is_empty() {
        let held: Vec<String> = info
            .topics
            .iter()
            .map(|(n, t)| format!("{n} {}", t.count))
            .collect();
        return Err(format!(
            "{}: no vehicle/state and no filter/reference messages (it holds {}): nothing to draw",
            file.display(),
            held.join(", ")
        ));
    }
    make_dir(out, "--out")?;
    let mut states: Vec<&VehicleState> = rec.states.values().flatten().map(|(_, s)| s).collect();
    states.sort_by_key(|s| s.stamp_taken_ns);
    let t0 = info.topics.values().map(|t| t.first_ns).min().unwrap_or(0);
    let flight = Flight {
        t0,
        states,
        refs: &rec.references,
        rec: &rec,
    };
    let mut figures = Vec::new();
    let mut skipped: Vec<Skipped> = Vec::new();
    type Draw = fn(&Flight<'_>, &Path) -> Result<Result<Figure, String>, String>;
    let draws: [(&str, &str, Draw); 5] = [
        ("path.svg", "path from above", path_figure),
        ("speed.svg", "speed and clearance", speed_figure),
        ("command.svg", "v_in against v_ref", command_figure),
        ("status.svg", "filter status", status_figure),
        ("latency.svg", "latency", latency_figure),
    ];
    for (name, what, draw) in draws {
        let path = out.join(name);
        match draw(&flight, &path).map_err(|e| format!("{}: {e}", path.display()))? {
            Ok(fig) => {
                eprintln!("wrote {}", path.display());
                figures.push(fig);
            }
            Err(why) => {
                eprintln!("sepf flight report: no {what} figure: {why}");
                skipped.push((what.to_owned(), why));
            }
        }
    }
    let index = out.join("index.html");
    std::fs::write(
        &index,
        index_html(&info, &figures, &skipped, count("filter/reference")),
    )
    .map_err(|e| format!("--out {}: {e}", index.display()))?;
    eprintln!("wrote {}", index.display());
    Ok(())
}

/// The top view: the path and the clouds' points in the world frame.
fn path_figure(f: &Flight<'_>, path: &Path) -> Result<Result<Figure, String>, String> {
    if f.states.is_empty() {
        return Ok(Err("no vehicle/state recorded".into()));
    }
    let track: Vec<(f32, f32)> = f
        .states
        .iter()
        .map(|s| (s.position[0] as f32, s.position[1] as f32))
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    let cloud = WorldPoints::of(f);
    let points = &cloud.points;
    let (zlo, zhi) = value_range(points.iter().map(|p| p.z));
    let (xr, yr) = top_view_extent(&track, points);
    let h = (((WIDTH - 90) as f32 * (yr.1 - yr.0) / (xr.1 - xr.0)) as u32 + 110).clamp(400, 1100);
    let root = SVGBackend::new(path, (WIDTH, h)).into_drawing_area();
    root.fill(&WHITE).map_err(pe)?;
    let (xr, yr) = equal_aspect(xr, yr, &root, 40, 50, 30);
    let total = cloud.total;
    let caption = format!(
        "top view, world ENU: path and {} of {total} cloud points (world frame, pose nearest the scan), coloured by height",
        points.len()
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(&caption, ("sans-serif", 15))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc("x east (m)")
        .y_desc("y north (m)")
        .light_line_style(RGBColor(246, 246, 246))
        .draw()
        .map_err(pe)?;
    draw_points_by_height(&mut chart, points, (zlo, zhi), (xr, yr))?;
    draw_track(&mut chart, &track)?;
    legend_box(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(pe)?;
    Ok(Ok(Figure {
        file: "path.svg".into(),
        title: "Path from above".into(),
        about: format!(
            "The vehicle/state positions (x east, y north), and {} of the {total} recorded cloud points \
             (a fixed pseudo-random one in {}), each turned into the world frame with the vehicle \
             pose whose stamp_taken_ns is nearest the cloud's, coloured by height (z from {zlo:.1} to {zhi:.1} m).",
            points.len(),
            cloud.every,
        ),
    }))
}

/// The recorded clouds' points in the world frame, thinned to about
/// [`MAX_CLOUD_POINTS`] so the SVG stays small.
struct WorldPoints {
    /// The points kept, world ENU, m.
    points: Vec<Vec3>,
    /// Points in every recorded cloud.
    total: usize,
    /// One point in `every` is kept.
    every: usize,
}

impl WorldPoints {
    /// Every cloud occurrence in the order recorded, each point turned into
    /// the world frame with the vehicle pose nearest the cloud's
    /// `stamp_taken_ns` (a cloud without one is skipped), keeping a fixed
    /// pseudo-random one in `every`: a plain stride would keep the same
    /// rays of every scan.
    fn of(f: &Flight<'_>) -> Self {
        let mut clouds: Vec<&(u64, sepf_msgs::CloudHeader, Vec<Vec3>)> =
            f.rec.clouds.values().flatten().collect();
        clouds.sort_by_key(|c| c.0);
        let total: usize = clouds.iter().map(|c| c.2.len()).sum();
        let every = total.div_ceil(MAX_CLOUD_POINTS).max(1);
        let keep = |i: usize| {
            let mut x = (i as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (x ^ (x >> 31)).is_multiple_of(every as u64)
        };
        let mut points: Vec<Vec3> = Vec::new();
        let mut index = 0usize;
        for (_, header, pts) in clouds {
            let Some(pose) = f.state_at(header.stamp_taken_ns) else {
                index += pts.len();
                continue;
            };
            let q = DQuat::from_array(pose.orientation.map(f64::from));
            let q = if q.is_finite() && q.length() > 0.5 {
                q.normalize()
            } else {
                DQuat::IDENTITY
            };
            let origin = DVec3::from_array(pose.position);
            for p in pts {
                index += 1;
                if !keep(index - 1) || !p.is_finite() {
                    continue;
                }
                let w = origin + q * p.as_dvec3();
                points.push(w.as_vec3());
            }
        }
        Self {
            points,
            total,
            every,
        }
    }
}

/// The x and y ranges holding the track and the points, with half a metre
/// of margin and at least 4 m wide.
fn top_view_extent(track: &[(f32, f32)], points: &[Vec3]) -> ((f32, f32), (f32, f32)) {
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for p in track
        .iter()
        .map(|&(x, y)| Vec3::new(x, y, 0.0))
        .chain(points.iter().copied())
    {
        lo = lo.min(p);
        hi = hi.max(p);
    }
    (
        widen(lo.x - 0.5, hi.x + 0.5, 4.0),
        widen(lo.y - 0.5, hi.y + 0.5, 4.0),
    )
}

/// The points inside the chart's `(xr, yr)`, coloured by height on
/// `(zlo, zhi)` and drawn low ones first, so what is at flight height is
/// on top; with five legend entries for the colour scale.
fn draw_points_by_height(
    chart: &mut Chart<'_, '_>,
    points: &[Vec3],
    (zlo, zhi): (f32, f32),
    (xr, yr): ((f32, f32), (f32, f32)),
) -> Result<(), String> {
    let k = |z: f32| (z - zlo) / (zhi - zlo);
    let inside = |p: &Vec3| p.x >= xr.0 && p.x <= xr.1 && p.y >= yr.0 && p.y <= yr.1;
    let mut sorted: Vec<&Vec3> = points.iter().filter(|p| inside(p)).collect();
    sorted.sort_by(|a, b| a.z.total_cmp(&b.z));
    chart
        .draw_series(
            sorted
                .iter()
                .map(|p| Circle::new((p.x, p.y), 2, ramp(k(p.z)).filled())),
        )
        .map_err(pe)?;
    for i in 0..5 {
        let z = zlo + (zhi - zlo) * (0.1 + 0.2 * i as f32);
        let color = ramp(k(z));
        chart
            .draw_series(std::iter::empty::<Circle<(f32, f32), u32>>())
            .map_err(pe)?
            .label(format!("cloud point at z ≈ {z:.1} m"))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
    }
    Ok(())
}

/// The path as a line (decimated to [`MAX_LINE_POINTS`]), its start and
/// its end.
fn draw_track(chart: &mut Chart<'_, '_>, track: &[(f32, f32)]) -> Result<(), String> {
    let track_style = TRAJ_COLOR.stroke_width(2);
    chart
        .draw_series(LineSeries::new(
            decimate(track.to_vec(), MAX_LINE_POINTS),
            track_style,
        ))
        .map_err(pe)?
        .label("path (vehicle/state position)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], track_style));
    if let (Some(&a), Some(&b)) = (track.first(), track.last()) {
        let start = REF_COLOR.stroke_width(3);
        chart
            .draw_series([Circle::new(a, 7, start)])
            .map_err(pe)?
            .label("start")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, start));
        let end = RGBColor(130, 40, 160).stroke_width(3);
        chart
            .draw_series([Circle::new(b, 7, end)])
            .map_err(pe)?
            .label("end")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, end));
    }
    Ok(())
}

/// Speed over time; the ground-truth clearance and the nearest point.
fn speed_figure(f: &Flight<'_>, path: &Path) -> Result<Result<Figure, String>, String> {
    let speed: Vec<(f32, f32)> = f
        .states
        .iter()
        .map(|s| (f.t(s.stamp_taken_ns), norm(s.velocity_body)))
        .collect();
    let clearance: Vec<(f32, f32)> = f
        .states
        .iter()
        .map(|s| (f.t(s.stamp_taken_ns), s.clearance_m))
        .collect();
    let nearest: Vec<(f32, f32)> = f
        .refs
        .iter()
        .map(|(_, r)| (f.t(r.stamp_taken_ns), r.nearest_distance_m))
        .collect();
    let v_ref: Vec<(f32, f32)> = f
        .refs
        .iter()
        .map(|(_, r)| (f.t(r.stamp_taken_ns), norm(r.v_ref)))
        .collect();
    time_figure(
        path,
        "speed and clearance",
        &[
            (
                "speed".into(),
                "m/s",
                vec![
                    Line::new("|velocity_body| (vehicle/state)", TRAJ_COLOR, 2, speed),
                    Line::new("|v_ref| (filter/reference)", REF_COLOR, 1, v_ref),
                ],
            ),
            (
                "distances".into(),
                "m",
                vec![
                    Line::new(
                        "clearance_m (vehicle/state, ground truth)",
                        CMD_COLOR,
                        2,
                        clearance,
                    ),
                    Line::new(
                        "nearest_distance_m (filter/reference)",
                        CA_COLOR,
                        1,
                        nearest,
                    ),
                ],
            ),
        ],
    )?;
    Ok(Ok(Figure {
        file: "speed.svg".into(),
        title: "Speed and clearance".into(),
        about: "Top: the vehicle's speed |velocity_body| and the reference's |v_ref|. Bottom: the \
                ground-truth gap clearance_m between the vehicle sphere and the nearest obstacle \
                (where the state knows it, i.e. simulated), and the distance from the vehicle centre \
                to the nearest point the filter used."
            .into(),
    }))
}

/// The command as used against the reference: norm and per axis.
fn command_figure(f: &Flight<'_>, path: &Path) -> Result<Result<Figure, String>, String> {
    if f.refs.is_empty() {
        return Ok(Err("no filter/reference recorded".into()));
    }
    let series = |g: &dyn Fn(&VelocityReference) -> f32| -> Vec<(f32, f32)> {
        f.refs
            .iter()
            .map(|(_, r)| (f.t(r.stamp_taken_ns), g(r)))
            .collect()
    };
    let pair = |g: &dyn Fn([f32; 3]) -> f32| {
        vec![
            Line::new(
                "v_in (the command as the filter used it)",
                CMD_COLOR,
                3,
                series(&|r| g(r.v_in)),
            ),
            Line::new("v_ref = v_in − v_ca", REF_COLOR, 1, series(&|r| g(r.v_ref))),
        ]
    };
    time_figure(
        path,
        "command v_in against reference v_ref (body FLU)",
        &[
            ("norm".into(), "m/s", pair(&norm)),
            ("x (forward)".into(), "m/s", pair(&|v| v[0])),
            ("y (left)".into(), "m/s", pair(&|v| v[1])),
            ("z (up)".into(), "m/s", pair(&|v| v[2])),
        ],
    )?;
    Ok(Ok(Figure {
        file: "command.svg".into(),
        title: "v_in against v_ref".into(),
        about: "The command as the filter used it (v_in of filter/reference: after its timeout and \
                the v_max clamp) and the safe reference v_ref, as norm and per body axis; where they \
                part, the filter took v_ca off the command."
            .into(),
    }))
}

/// The status of each reference as colour bands.
fn status_figure(f: &Flight<'_>, path: &Path) -> Result<Result<Figure, String>, String> {
    if f.refs.is_empty() {
        return Ok(Err("no filter/reference recorded".into()));
    }
    let times: Vec<f32> = f.refs.iter().map(|(_, r)| f.t(r.stamp_taken_ns)).collect();
    let mut dts: Vec<f32> = times.windows(2).map(|w| w[1] - w[0]).collect();
    dts.sort_by(f32::total_cmp);
    let typical = dts.get(dts.len() / 2).copied().unwrap_or(0.01).max(1e-3);
    // Runs of one status: (status, from, to).
    let mut runs: Vec<(Result<ReferenceStatus, u32>, f32, f32)> = Vec::new();
    for (i, (_, r)) in f.refs.iter().enumerate() {
        let (a, b) = (
            times[i],
            times.get(i + 1).copied().unwrap_or(times[i] + typical),
        );
        match runs.last_mut() {
            Some(last) if last.0 == r.status() => last.2 = b,
            _ => runs.push((r.status(), a, b)),
        }
    }
    let mut seen: Vec<(Result<ReferenceStatus, u32>, usize)> = Vec::new();
    for (_, r) in f.refs {
        match seen.iter_mut().find(|s| s.0 == r.status()) {
            Some(s) => s.1 += 1,
            None => seen.push((r.status(), 1)),
        }
    }
    seen.sort_by_key(|s| s.0.map_or(u32::MAX, u32::from));
    let xr = (times[0], runs.last().map_or(times[0] + 1.0, |r| r.2));
    let root = SVGBackend::new(path, (WIDTH, 300)).into_drawing_area();
    root.fill(&WHITE).map_err(pe)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "filter status (filter/reference status) over time",
            ("sans-serif", 15),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(20)
        .build_cartesian_2d(xr.0..xr.1, 0f32..1.6f32)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .disable_y_mesh()
        .disable_y_axis()
        .light_line_style(RGBColor(240, 240, 240))
        .draw()
        .map_err(pe)?;
    chart
        .draw_series(
            runs.iter()
                .map(|&(s, a, b)| Rectangle::new([(a, 0.0), (b, 1.0)], status_color(s).filled())),
        )
        .map_err(pe)?;
    let n = f.refs.len();
    for &(s, count) in &seen {
        let color = status_color(s);
        let braking = if s.is_ok_and(|s| s.is_braking()) {
            ", brakes"
        } else {
            ""
        };
        chart
            .draw_series(std::iter::empty::<Rectangle<(f32, f32)>>())
            .map_err(pe)?
            .label(format!(
                "{} ({count} of {n}, {:.1} %{braking})",
                status_name(s),
                100.0 * count as f64 / n as f64
            ))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], color.filled()));
    }
    legend_box(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(pe)?;
    let names: Vec<String> = seen.iter().map(|s| status_name(s.0)).collect();
    Ok(Ok(Figure {
        file: "status.svg".into(),
        title: "Filter status".into(),
        about: format!(
            "Each reference's status (VelocityReference::status) as a colour band from its \
             stamp_taken_ns to the next one's; statuses seen: {}. Every status but ok and \
             no-command means v_ref = 0 (brake).",
            names.join(", ")
        ),
    }))
}

/// Nearest-rank quantile of sorted values.
fn quantile(sorted: &[f32], q: f64) -> f32 {
    if sorted.is_empty() {
        return f32::NAN;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// End-to-end latency (cloud taken → reference received by the recorder)
/// and the filter's part (cloud taken → reference published).
fn latency_figure(f: &Flight<'_>, path: &Path) -> Result<Result<Figure, String>, String> {
    let with_cloud: Vec<&(u64, VelocityReference)> = f
        .refs
        .iter()
        .filter(|(_, r)| r.cloud_seq != NO_SEQ && r.cloud_stamp_taken_ns > 0)
        .collect();
    if with_cloud.is_empty() {
        return Ok(Err(
            "no filter/reference computed from a cloud recorded".into()
        ));
    }
    let ms = |a: u64, b: u64| ((a as i128 - b as i128) as f64 * 1e-6) as f32;
    let e2e: Vec<(f32, f32)> = with_cloud
        .iter()
        .map(|(log, r)| (f.t(r.stamp_taken_ns), ms(*log, r.cloud_stamp_taken_ns)))
        .collect();
    let published: Vec<(f32, f32)> = with_cloud
        .iter()
        .map(|(_, r)| {
            (
                f.t(r.stamp_taken_ns),
                ms(r.stamp_published_ns, r.cloud_stamp_taken_ns),
            )
        })
        .collect();
    let mut sorted: Vec<f32> = e2e.iter().map(|p| p.1).collect();
    sorted.sort_by(f32::total_cmp);
    let (p50, p99, max) = (
        quantile(&sorted, 0.5),
        quantile(&sorted, 0.99),
        sorted.last().copied().unwrap_or(f32::NAN),
    );
    time_figure(
        path,
        &format!(
            "latency of {} references: end to end p50 {p50:.1} ms, p99 {p99:.1} ms, max {max:.1} ms",
            with_cloud.len()
        ),
        &[(
            "latency from the cloud's stamp_taken_ns".into(),
            "ms",
            vec![
                Line::new(
                    "end to end: reference received (recorder log_time) − cloud_stamp_taken_ns",
                    CA_COLOR,
                    2,
                    e2e,
                ),
                Line::new(
                    "filter: stamp_published_ns − cloud_stamp_taken_ns",
                    CMD_COLOR,
                    1,
                    published,
                ),
            ],
        )],
    )?;
    Ok(Ok(Figure {
        file: "latency.svg".into(),
        title: "Latency".into(),
        about: format!(
            "End to end as the contract defines it, (time received) − cloud_stamp_taken_ns, with the \
             recorder as the receiver: each filter/reference's log_time (when the recorder received it) \
             minus the stamp_taken_ns of the cloud it was computed from; and the filter's part, the \
             reference's stamp_published_ns minus the same. End to end over {} references: p50 \
             {p50:.1} ms, p99 {p99:.1} ms, max {max:.1} ms.",
            with_cloud.len()
        ),
    }))
}

/// `s` with `&`, `<`, `>`, `"` escaped.
fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page: the `flight info` as header, then each figure, embedded and
/// linked (relative paths, nothing from the network).
fn index_html(
    info: &FlightInfo,
    figures: &[Figure],
    skipped: &[Skipped],
    references: u64,
) -> String {
    let mut h = String::new();
    let file = html_escape(&info.file);
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>sepf flight report: {file}</title>\n\
         <style>body{{font-family:sans-serif;max-width:1040px;margin:1em auto;padding:0 1em;color:#222}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 8px;text-align:right}}\
         th:first-child,td:first-child{{text-align:left}}img{{max-width:100%;border:1px solid #ddd}}\
         pre{{background:#f6f6f6;padding:.5em;overflow-x:auto}}</style>\n</head>\n<body>\n"
    );
    let _ = writeln!(h, "<h1>Flight {file}</h1>");
    let _ = writeln!(
        h,
        "<p>{} bytes, {:.2} s, {} chunks, {}; {references} filter references.</p>",
        info.file_bytes,
        info.duration_s(),
        info.chunks,
        match &info.cut {
            None => "complete".to_owned(),
            Some(why) => format!("cut short (recorder killed?): {}", html_escape(why)),
        }
    );
    let _ = writeln!(
        h,
        "<table>\n<tr><th>topic</th><th>count</th><th>seq gaps</th><th>restarts</th><th>publishers</th><th>longest silence (s)</th><th>schema</th></tr>"
    );
    for (name, t) in &info.topics {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td><td>{}</td></tr>",
            html_escape(name),
            t.count,
            t.seq_gaps,
            t.restarts,
            t.publishers,
            t.longest_silence_ns as f64 * 1e-9,
            html_escape(&t.schema)
        );
    }
    let _ = writeln!(h, "</table>");
    let _ = writeln!(
        h,
        "<details><summary><code>sepf flight info</code></summary>\n<pre>{}</pre>\n</details>",
        html_escape(&info.to_text())
    );
    let _ = writeln!(
        h,
        "<p>Time axes: seconds since the recording's first message, on its one clock (CLOCK_MONOTONIC).</p>"
    );
    for fig in figures {
        let src = html_escape(&fig.file);
        let _ = writeln!(
            h,
            "<h2>{}</h2>\n<p>{}</p>\n<a href=\"{src}\"><img src=\"{src}\" alt=\"{}\"></a>",
            html_escape(&fig.title),
            html_escape(&fig.about),
            html_escape(&fig.title)
        );
    }
    for (what, why) in skipped {
        let _ = writeln!(
            h,
            "<p>No {} figure: {}.</p>",
            html_escape(what),
            html_escape(why)
        );
    }
    let _ = writeln!(h, "</body>\n</html>");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_split_at_gaps_and_decimate_keeps_extremes() {
        let pts = vec![(0.0, 1.0), (1.0, f32::NAN), (2.0, 3.0), (3.0, 4.0)];
        assert_eq!(
            segments(&pts),
            vec![vec![(0.0, 1.0)], vec![(2.0, 3.0), (3.0, 4.0)]]
        );
        let long: Vec<(f32, f32)> = (0..10_000)
            .map(|i| (i as f32, if i == 5_123 { 100.0 } else { 0.0 }))
            .collect();
        let d = decimate(long, 500);
        assert!(d.len() <= 502, "{}", d.len());
        assert!(d.contains(&(5_123.0, 100.0)));
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }

    #[test]
    fn ramp_runs_blue_to_red() {
        assert_eq!(ramp(0.0), RGBColor(40, 60, 200));
        assert_eq!(ramp(1.0), RGBColor(210, 40, 40));
        assert_eq!(ramp(f32::NAN), ramp(0.0));
    }
}
