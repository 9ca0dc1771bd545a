//! Pictures, as SVG (plotters' SVG backend):
//!
//! - `sepf plot field`: the SEPF itself, the paper's Fig. 2: the strength
//!   of a point's vector over a horizontal slice (x–y, z = 0) and a vertical
//!   one (x–z, y = 0) of the body frame, for a vehicle flying forward at
//!   `--speed` with a forward command: the inner (forbidden) surface, the
//!   outer surface and iso-lines of `|w|`. Every value comes from
//!   [`sepf::reference::strength`] and [`sepf::SuperEllipsoid::radius`] on a
//!   [`sepf::StepSetup`]: the picture shows the filter's own math.
//! - [`scenario_svg`] (`sepf scenario run --plot DIR`): one file per run, a
//!   top view (x–y, world ENU) with the obstacles cut at flight height, the
//!   trajectory and, at intervals, the command `v_in`, the avoidance `−v_ca`
//!   and the reference `v_ref` (rotated from the heading frame to the world;
//!   0.5 m of arrow per m/s), like the paper's Figs. 3 and 5; plus a side view
//!   (x–z or y–z) when the run moves or is commanded vertically (Fig. 6).
//!   `v_ref = v_in − v_ca`, so the red arrow is what the filter adds to the
//!   command.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use glam::{Quat, Vec2, Vec3};
use plotters::prelude::*;
use sepf::{reference, Params, Sepf, StepSetup};
use sepf_sim::world::{rotation_from_rpy_deg, ShapeKind};
use sepf_sim::{Run, Scenario};

#[derive(Debug, clap::Subcommand)]
pub enum PlotCmd {
    /// Contour slices of the SEPF at a given speed (the paper's Fig. 2).
    Field(FieldArgs),
}

#[derive(Debug, clap::Args)]
pub struct FieldArgs {
    /// Vehicle speed along body x, m/s; the command is the same (forward).
    #[arg(long, value_name = "V", default_value_t = 2.0)]
    pub speed: f32,
    /// Forward command, m/s (default: the speed).
    #[arg(long, value_name = "V")]
    pub command: Option<f32>,
    /// Tip flattening exponent n of the super-ellipsoids (>= 2, <= 12).
    #[arg(long, value_name = "N", default_value_t = 4.0)]
    pub n: f32,
    /// Grid cells along the longer side of each slice.
    #[arg(long, value_name = "CELLS", default_value_t = 120)]
    pub grid: usize,
    /// Output SVG file.
    #[arg(long, value_name = "FILE", default_value = "sepf_field.svg")]
    pub out: PathBuf,
}

/// Entry point of `sepf plot ...`.
pub fn run(cmd: PlotCmd) -> ExitCode {
    match cmd {
        PlotCmd::Field(a) => match field_svg(&a) {
            Ok(()) => {
                eprintln!("wrote {}", a.out.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("sepf plot: error: {e}");
                ExitCode::from(2)
            }
        },
    }
}

/// Turns any plotters error into a message.
pub(crate) fn pe<E: std::fmt::Debug>(e: E) -> String {
    format!("drawing failed: {e:?}")
}

pub(crate) const CMD_COLOR: RGBColor = RGBColor(31, 90, 200);
pub(crate) const CA_COLOR: RGBColor = RGBColor(210, 40, 40);
pub(crate) const REF_COLOR: RGBColor = RGBColor(20, 150, 60);
pub(crate) const TRAJ_COLOR: RGBColor = RGBColor(20, 20, 20);
pub(crate) const OBST_COLOR: RGBColor = RGBColor(120, 120, 130);
/// Arrow length per speed in scenario pictures, m per m/s (= seconds).
const ARROW_S: f32 = 0.5;

// ---------------------------------------------------------------------------
// sepf plot field

/// What `sepf plot field` draws: the step's setup for the arguments and
/// the distinct SEPFs of it.
struct FieldPlot {
    params: Params,
    setup: StepSetup,
    /// The SEPFs to draw, the first ("main") filled with its strength.
    sepfs: Vec<Sepf>,
    /// Which SEPFs these are, for the title.
    kind: String,
    /// The forward command, m/s.
    command: f32,
}

impl FieldPlot {
    /// Checks the arguments and sets up the step they describe.
    fn new(a: &FieldArgs) -> Result<FieldPlot, String> {
        let command = a.command.unwrap_or(a.speed);
        if !(a.speed.is_finite() && a.speed >= 0.0 && command.is_finite() && command >= 0.0) {
            return Err("--speed and --command must be finite and >= 0".into());
        }
        if !(8..=1000).contains(&a.grid) {
            return Err("--grid must be within 8..=1000".into());
        }
        let params = Params {
            n: a.n,
            ..Params::default()
        };
        params
            .validate()
            .map_err(|e| format!("--n: {} (got {})", e.rule, e.value))?;
        let setup = StepSetup::new(&params, Vec3::X * a.speed, Vec3::X * command);
        // With `v` along `v_in` and a command given, the motion SEPF has the
        // command SEPF's axis and shape: draw it once.
        let mut sepfs: Vec<Sepf> = Vec::new();
        for s in setup.sepfs() {
            let same = sepfs
                .iter()
                .any(|t| t.frame == s.frame && t.outer == s.outer && t.inner == s.inner);
            if !same {
                sepfs.push(*s);
            }
        }
        let Some(main) = sepfs.first() else {
            return Err("with --speed 0 and --command 0 there is no SEPF to draw".into());
        };
        let kind = if setup.sepfs().count() > sepfs.len() {
            "command SEPF = motion SEPF".to_string()
        } else {
            format!("{:?} SEPF", main.kind)
                .to_lowercase()
                .replace("sepf", "SEPF")
        };
        Ok(FieldPlot {
            params,
            setup,
            sepfs,
            kind,
            command,
        })
    }

    /// The SEPF whose strength fills the slices.
    fn main(&self) -> Sepf {
        self.sepfs[0]
    }

    /// The strength at `p` (body frame) in the main SEPF; 1 at the centre.
    fn strength(&self, p: Vec3) -> f32 {
        let r = p.length();
        if r < 1e-6 {
            1.0
        } else {
            reference::strength(&self.main(), self.params.n, p, r)
        }
    }
}

/// One slice of the field: horizontal (x–y, z = 0) or vertical (x–z, y = 0).
#[derive(Debug, Clone, Copy)]
struct Slice {
    vertical: bool,
}

impl Slice {
    /// The body-frame point at plot coordinates `(u, v)`.
    fn to3(self, u: f32, v: f32) -> Vec3 {
        if self.vertical {
            Vec3::new(u, 0.0, v)
        } else {
            Vec3::new(u, v, 0.0)
        }
    }

    /// Plot coordinates of body-frame point `p`.
    fn to2(self, p: Vec3) -> (f32, f32) {
        if self.vertical {
            (p.x, p.z)
        } else {
            (p.x, p.y)
        }
    }

    fn label(self) -> &'static str {
        if self.vertical {
            "vertical slice y = 0 (x forward, z up), body frame"
        } else {
            "horizontal slice z = 0 (x forward, y left), body frame"
        }
    }
}

fn field_svg(a: &FieldArgs) -> Result<(), String> {
    let plot = FieldPlot::new(a)?;
    let (params, main) = (&plot.params, plot.main());
    // Extent of the slices: the outer surface plus a margin.
    let x0 = -params.b_o - 1.0;
    let x1 = main.outer.a_front + 1.0;
    let h = params.b_o.max(params.c_o) + 1.0;
    let (w_px, panel_h) = (1000u32, 460u32);
    let root = SVGBackend::new(&a.out, (w_px, 2 * panel_h + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(pe)?;
    let (title, body) = root.split_vertically(40);
    title
        .draw(&Text::new(
            format!(
                "SEPF strength, {}: |v| = {:.2} m/s forward, |v_in| = {:.2} m/s forward, n = {}, d_min = {:.2} m{}",
                plot.kind,
                a.speed,
                plot.command,
                a.n,
                plot.setup.d_min,
                if main.clamped { " (inner front clamped)" } else { "" }
            ),
            (12, 12),
            ("sans-serif", 17),
        ))
        .map_err(pe)?;
    let (upper, lower) = body.split_vertically(panel_h);
    for (area, vertical) in [(upper, false), (lower, true)] {
        let slice = Slice { vertical };
        let (xr, yr) = equal_aspect((x0, x1), (-h, h), &area, 50, 60, 30);
        let mut chart = ChartBuilder::on(&area)
            .caption(slice.label(), ("sans-serif", 15))
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(pe)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc(if vertical { "z (m)" } else { "y (m)" })
            .light_line_style(RGBColor(240, 240, 240))
            .draw()
            .map_err(pe)?;
        let cell = (xr.1 - xr.0) / a.grid as f32;
        draw_strength_cells(&mut chart, &plot, slice, (xr, yr), a.grid)?;
        draw_iso_lines(&mut chart, &plot, slice, (xr, yr), cell / 2.0)?;
        draw_surfaces(&mut chart, &plot, slice)?;
        draw_vehicle_and_command(&mut chart, &plot, (xr, yr))?;
        if !vertical {
            legend_box(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    root.present().map_err(pe)
}

/// Plot ranges `(x, y)` of a slice.
type Ranges = ((f32, f32), (f32, f32));

/// The strength as filled square cells, `nx` across the slice, where it
/// is above 0.
fn draw_strength_cells(
    chart: &mut Chart<'_, '_>,
    plot: &FieldPlot,
    slice: Slice,
    (xr, yr): Ranges,
    nx: usize,
) -> Result<(), String> {
    let cell = (xr.1 - xr.0) / nx as f32;
    let ny = ((yr.1 - yr.0) / cell).ceil() as usize;
    let mut cells = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let u = xr.0 + (i as f32 + 0.5) * cell;
            let v = yr.0 + (j as f32 + 0.5) * cell;
            let k = plot.strength(slice.to3(u, v));
            if k > 0.0 {
                cells.push(Rectangle::new(
                    [
                        (u - 0.5 * cell, v - 0.5 * cell),
                        (u + 0.5 * cell, v + 0.5 * cell),
                    ],
                    heat(k).filled(),
                ));
            }
        }
    }
    chart.draw_series(cells).map_err(pe)?;
    Ok(())
}

/// Iso-lines of `|w|` by marching squares on the strength sampled every
/// `fine` m; the horizontal slice labels them.
fn draw_iso_lines(
    chart: &mut Chart<'_, '_>,
    plot: &FieldPlot,
    slice: Slice,
    (xr, yr): Ranges,
    fine: f32,
) -> Result<(), String> {
    let levels = [0.25f32, 0.5, 0.75];
    let gx = ((xr.1 - xr.0) / fine) as usize + 1;
    let gy = ((yr.1 - yr.0) / fine) as usize + 1;
    let grid: Vec<f32> = (0..gy)
        .flat_map(|j| (0..gx).map(move |i| (i, j)))
        .map(|(i, j)| plot.strength(slice.to3(xr.0 + i as f32 * fine, yr.0 + j as f32 * fine)))
        .collect();
    for (li, &level) in levels.iter().enumerate() {
        let segs = marching_squares(&grid, gx, gy, level);
        let style = RGBColor(90, 0, 0).stroke_width(1);
        let series = segs.into_iter().map(move |(p, q)| {
            PathElement::new(
                vec![
                    (xr.0 + p.x * fine, yr.0 + p.y * fine),
                    (xr.0 + q.x * fine, yr.0 + q.y * fine),
                ],
                style,
            )
        });
        let s = chart.draw_series(series).map_err(pe)?;
        if li == 0 && !slice.vertical {
            s.label(format!(
                "|w| = {} m/s (25, 50, 75 % of m)",
                levels
                    .map(|l| format!("{:.2}", l * plot.main().magnitude))
                    .join(", ")
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
    }
    Ok(())
}

/// The surfaces, exactly: `R(u)` of each super-ellipsoid in the slice's
/// plane; a second SEPF dashed (thinner).
fn draw_surfaces(chart: &mut Chart<'_, '_>, plot: &FieldPlot, slice: Slice) -> Result<(), String> {
    for (si, sepf) in plot.sepfs.iter().enumerate() {
        let dashed = si > 0;
        for (surface, color, name) in [
            (&sepf.outer, RGBColor(0, 0, 160), "outer surface (|w| = 0)"),
            (&sepf.inner, RGBColor(0, 0, 0), "inner surface (|w| = m)"),
        ] {
            let pts: Vec<(f32, f32)> = (0..=720)
                .map(|k| {
                    let t = k as f32 / 720.0 * std::f32::consts::TAU;
                    let u = slice.to3(t.cos(), t.sin());
                    let r = surface.radius(plot.params.n, sepf.frame.to_local(u));
                    slice.to2(u * r)
                })
                .collect();
            let style = color.stroke_width(if dashed { 1 } else { 2 });
            let s = chart.draw_series(LineSeries::new(pts, style)).map_err(pe)?;
            if !slice.vertical {
                let who = if dashed {
                    format!("{name}, {:?} SEPF", sepf.kind).to_lowercase()
                } else {
                    name.to_string()
                };
                s.label(who)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            }
        }
    }
    Ok(())
}

/// The vehicle sphere and, when there is one, the command arrow.
fn draw_vehicle_and_command(
    chart: &mut Chart<'_, '_>,
    plot: &FieldPlot,
    (xr, yr): Ranges,
) -> Result<(), String> {
    let r_u = plot.params.r_u;
    let ring: Vec<(f32, f32)> = (0..=90)
        .map(|k| {
            let t = k as f32 / 90.0 * std::f32::consts::TAU;
            (r_u * t.cos(), r_u * t.sin())
        })
        .collect();
    chart
        .draw_series(std::iter::once(Polygon::new(
            ring,
            RGBColor(60, 60, 60).mix(0.6).filled(),
        )))
        .map_err(pe)?
        .label(format!("vehicle sphere r_u = {r_u} m"))
        .legend(|(x, y)| Circle::new((x + 10, y), 5, RGBColor(60, 60, 60).filled()));
    if plot.command > 0.0 {
        draw_arrow(
            chart,
            Vec2::ZERO,
            Vec2::new(plot.command, 0.0),
            CMD_COLOR,
            xr,
            yr,
        )?;
    }
    Ok(())
}

/// White (0) → yellow → red → dark red (1).
fn heat(k: f32) -> RGBColor {
    let k = k.clamp(0.0, 1.0);
    let lerp = |a: f32, b: f32, t: f32| (a + (b - a) * t).round() as u8;
    if k < 0.5 {
        let t = k / 0.5;
        RGBColor(255, lerp(255.0, 200.0, t), lerp(240.0, 90.0, t))
    } else {
        let t = (k - 0.5) / 0.5;
        RGBColor(
            lerp(255.0, 170.0, t),
            lerp(200.0, 30.0, t),
            lerp(90.0, 30.0, t),
        )
    }
}

/// Segments (in grid units) of the iso-line `level` of a `gx × gy` grid
/// (row-major, row = y).
fn marching_squares(g: &[f32], gx: usize, gy: usize, level: f32) -> Vec<(Vec2, Vec2)> {
    let mut out = Vec::new();
    let at = |i: usize, j: usize| g[j * gx + i];
    for j in 0..gy.saturating_sub(1) {
        for i in 0..gx.saturating_sub(1) {
            // Corners counter-clockwise from (i, j).
            let c = [
                (Vec2::new(i as f32, j as f32), at(i, j)),
                (Vec2::new(i as f32 + 1.0, j as f32), at(i + 1, j)),
                (Vec2::new(i as f32 + 1.0, j as f32 + 1.0), at(i + 1, j + 1)),
                (Vec2::new(i as f32, j as f32 + 1.0), at(i, j + 1)),
            ];
            let mut cross = Vec::with_capacity(4);
            for e in 0..4 {
                let (p, a) = c[e];
                let (q, b) = c[(e + 1) % 4];
                if (a >= level) != (b >= level) {
                    let t = (level - a) / (b - a);
                    cross.push(p + (q - p) * t);
                }
            }
            match cross.len() {
                2 => out.push((cross[0], cross[1])),
                4 => {
                    out.push((cross[0], cross[1]));
                    out.push((cross[2], cross[3]));
                }
                _ => {}
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------
// Scenario pictures

/// The file stem a scenario's picture gets: its file's stem (built-ins:
/// `head_on`), else its name, with anything but letters, digits, `-` and `_`
/// replaced by `_`.
pub fn file_stem(s: &Scenario) -> String {
    let stem = Path::new(&s.file)
        .file_stem()
        .map(|x| x.to_string_lossy().to_string())
        .filter(|x| !x.is_empty())
        .unwrap_or_else(|| s.name.clone());
    stem.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// A convex obstacle as vertices and edges (world ENU, m), or a ball.
enum Solid {
    Polytope {
        vertices: Vec<Vec3>,
        edges: Vec<(usize, usize)>,
    },
    Ball {
        center: Vec3,
        radius: f32,
    },
}

/// The obstacles of `s` as solids. Meshes are drawn as their world AABB.
fn solids(s: &Scenario) -> Vec<Solid> {
    let mut out = Vec::new();
    for (i, o) in s.obstacles.iter().enumerate() {
        let c = Vec3::from_array(o.center);
        let rot: Quat = rotation_from_rpy_deg(o.rotation_deg);
        match o.shape {
            ShapeKind::Box => {
                let h = Vec3::from_array(o.half_extents.unwrap_or([0.0; 3]));
                out.push(cuboid(c, h, rot));
            }
            ShapeKind::Ball => out.push(Solid::Ball {
                center: c,
                radius: o.radius.unwrap_or(0.0),
            }),
            ShapeKind::Cylinder => {
                let r = o.radius.unwrap_or(0.0);
                let hh = o.half_height.unwrap_or(0.0);
                let k = 32;
                let mut vertices = Vec::with_capacity(2 * k);
                for z in [-hh, hh] {
                    for j in 0..k {
                        let t = j as f32 / k as f32 * std::f32::consts::TAU;
                        vertices.push(c + rot * Vec3::new(r * t.cos(), r * t.sin(), z));
                    }
                }
                let mut edges = Vec::new();
                for j in 0..k {
                    edges.push((j, (j + 1) % k));
                    edges.push((k + j, k + (j + 1) % k));
                    edges.push((j, k + j));
                }
                out.push(Solid::Polytope { vertices, edges });
            }
            ShapeKind::Mesh => {
                if let Some(bb) = s.world.obstacle_aabb(i) {
                    let lo = bb.mins;
                    let hi = bb.maxs;
                    out.push(cuboid((lo + hi) * 0.5, (hi - lo) * 0.5, Quat::IDENTITY));
                }
            }
        }
    }
    out
}

fn cuboid(c: Vec3, h: Vec3, rot: Quat) -> Solid {
    let mut vertices = Vec::with_capacity(8);
    for k in 0..8 {
        let s = Vec3::new(
            if k & 1 == 0 { -1.0 } else { 1.0 },
            if k & 2 == 0 { -1.0 } else { 1.0 },
            if k & 4 == 0 { -1.0 } else { 1.0 },
        );
        vertices.push(c + rot * (s * h));
    }
    let mut edges = Vec::new();
    for a in 0..8usize {
        for bit in [1usize, 2, 4] {
            let b = a | bit;
            if b != a {
                edges.push((a, b));
            }
        }
    }
    Solid::Polytope { vertices, edges }
}

/// A view: which world axis is horizontal/vertical on the page, and the
/// cutting plane (normal axis and offset).
#[derive(Clone, Copy)]
struct View {
    /// Page x and y as world axes (0 = x, 1 = y, 2 = z).
    u: usize,
    v: usize,
    /// The axis normal to the page, and where the section is taken, m.
    w: usize,
    at: f32,
}

impl View {
    fn project(&self, p: Vec3) -> (f32, f32) {
        (p[self.u], p[self.v])
    }
}

/// The outline of a solid in a view: `(polygon, cut)` where `cut` says the
/// plane goes through it (the polygon is the section) or not (the polygon is
/// the silhouette).
fn outline(solid: &Solid, view: View) -> (Vec<(f32, f32)>, bool) {
    match solid {
        Solid::Polytope { vertices, edges } => {
            let mut pts = Vec::new();
            for &(a, b) in edges {
                let (pa, pb) = (vertices[a], vertices[b]);
                let (da, db) = (pa[view.w] - view.at, pb[view.w] - view.at);
                if da == 0.0 {
                    pts.push(view.project(pa));
                }
                if (da < 0.0 && db > 0.0) || (da > 0.0 && db < 0.0) {
                    let t = da / (da - db);
                    pts.push(view.project(pa + (pb - pa) * t));
                }
            }
            let section = convex_hull(pts);
            if section.len() >= 3 {
                (section, true)
            } else {
                (
                    convex_hull(vertices.iter().map(|&p| view.project(p)).collect()),
                    false,
                )
            }
        }
        Solid::Ball { center, radius } => {
            let d = center[view.w] - view.at;
            let (r, cut) = if d.abs() < *radius {
                ((radius * radius - d * d).sqrt(), true)
            } else {
                (*radius, false)
            };
            let (cu, cv) = view.project(*center);
            let pts = (0..64)
                .map(|k| {
                    let t = k as f32 / 64.0 * std::f32::consts::TAU;
                    (cu + r * t.cos(), cv + r * t.sin())
                })
                .collect();
            (pts, cut)
        }
    }
}

/// Andrew's monotone chain; counter-clockwise, no repeated end point.
fn convex_hull(mut pts: Vec<(f32, f32)>) -> Vec<(f32, f32)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    pts.dedup_by(|a, b| (a.0 - b.0).abs() < 1e-6 && (a.1 - b.1).abs() < 1e-6);
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: (f32, f32), a: (f32, f32), b: (f32, f32)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f32, f32)> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f32, f32)>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Clips a polygon to the rectangle `[x0, x1] × [y0, y1]`
/// (Sutherland–Hodgman), so nothing is drawn over the axes.
fn clip(poly: &[(f32, f32)], xr: (f32, f32), yr: (f32, f32)) -> Vec<(f32, f32)> {
    let mut out: Vec<(f32, f32)> = poly.to_vec();
    // (axis, bound, keep if >= bound)
    for (axis, bound, keep_ge) in [
        (0, xr.0, true),
        (0, xr.1, false),
        (1, yr.0, true),
        (1, yr.1, false),
    ] {
        if out.is_empty() {
            break;
        }
        let inside = |p: (f32, f32)| {
            let c = if axis == 0 { p.0 } else { p.1 };
            if keep_ge {
                c >= bound
            } else {
                c <= bound
            }
        };
        let input = std::mem::take(&mut out);
        for k in 0..input.len() {
            let cur = input[k];
            let prev = input[(k + input.len() - 1) % input.len()];
            let cross_pt = || {
                let (a, b) = if axis == 0 {
                    (prev.0, cur.0)
                } else {
                    (prev.1, cur.1)
                };
                let t = (bound - a) / (b - a);
                (prev.0 + (cur.0 - prev.0) * t, prev.1 + (cur.1 - prev.1) * t)
            };
            match (inside(prev), inside(cur)) {
                (true, true) => out.push(cur),
                (true, false) => out.push(cross_pt()),
                (false, true) => {
                    out.push(cross_pt());
                    out.push(cur);
                }
                (false, false) => {}
            }
        }
    }
    out
}

/// Ranges with equal scale on both axes for a chart in `area` with the
/// given label areas and caption (pixels): the smaller range is widened
/// about its centre.
pub(crate) fn equal_aspect<DB: DrawingBackend>(
    xr: (f32, f32),
    yr: (f32, f32),
    area: &DrawingArea<DB, plotters::coord::Shift>,
    x_label: u32,
    y_label: u32,
    caption: u32,
) -> ((f32, f32), (f32, f32)) {
    let (w, h) = area.dim_in_pixel();
    let pw = w.saturating_sub(2 * 12 + y_label).max(1) as f32;
    let ph = h.saturating_sub(2 * 12 + x_label + caption).max(1) as f32;
    let (dx, dy) = (xr.1 - xr.0, yr.1 - yr.0);
    let scale = (dx / pw).max(dy / ph); // m per pixel
    let (cx, cy) = ((xr.0 + xr.1) / 2.0, (yr.0 + yr.1) / 2.0);
    (
        (cx - scale * pw / 2.0, cx + scale * pw / 2.0),
        (cy - scale * ph / 2.0, cy + scale * ph / 2.0),
    )
}

pub(crate) type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf32, plotters::coord::types::RangedCoordf32>,
>;

/// An arrow from `from` to `to` (data units) with a head 18 % of its length
/// (at most 0.35 m); nothing for a vector shorter than 2 cm.
fn draw_arrow(
    chart: &mut Chart<'_, '_>,
    from: Vec2,
    to: Vec2,
    color: RGBColor,
    xr: (f32, f32),
    yr: (f32, f32),
) -> Result<(), String> {
    let d = to - from;
    let len = d.length();
    if len < 0.02 {
        return Ok(());
    }
    let inside = |p: Vec2| p.x >= xr.0 && p.x <= xr.1 && p.y >= yr.0 && p.y <= yr.1;
    if !inside(from) || !inside(to) {
        return Ok(());
    }
    let dir = d / len;
    let head = (0.18 * len).min(0.35);
    let side = Vec2::new(-dir.y, dir.x) * head * 0.5;
    let base = to - dir * head;
    let style = color.stroke_width(2);
    chart
        .draw_series([
            PathElement::new(vec![(from.x, from.y), (base.x, base.y)], style),
            PathElement::new(
                vec![
                    ((base + side).x, (base + side).y),
                    (to.x, to.y),
                    ((base - side).x, (base - side).y),
                ],
                style,
            ),
        ])
        .map_err(pe)?;
    Ok(())
}

/// Whether a run deserves a side view: it moves or is commanded vertically.
fn is_vertical(run: &Run) -> bool {
    let (lo, hi) = run
        .trajectory
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), s| {
            (lo.min(s.position.z), hi.max(s.position.z))
        });
    hi - lo > 0.3 || run.trajectory.iter().any(|s| s.v_in.z.abs() > 0.05)
}

/// Writes the picture of one run of `s` to `path` (SVG): a top view, and
/// under it a side view when the run moves or is commanded vertically.
pub fn scenario_svg(s: &Scenario, run: &Run, path: &Path) -> Result<(), String> {
    if run.trajectory.is_empty() {
        return Err("the run has no trajectory samples".into());
    }
    let start = s.vehicle.start;
    let solids = solids(s);
    let vertical = is_vertical(run);
    let (lo, hi) = picture_bounds(s, run, &solids);

    let top = View {
        u: 0,
        v: 1,
        w: 2,
        at: start.z,
    };
    // Side view along the longer horizontal extent, cut through the start.
    let side_u = if hi.x - lo.x >= hi.y - lo.y { 0 } else { 1 };
    let side = View {
        u: side_u,
        v: 2,
        w: 1 - side_u,
        at: start[1 - side_u],
    };

    let width = 1000u32;
    let top_xr = widen(lo.x, hi.x, 14.0);
    let top_yr = widen(lo.y, hi.y, 10.0);
    let top_h = panel_height(width, top_xr, top_yr);
    let side_xr = widen(lo[side_u], hi[side_u], 14.0);
    let side_yr = widen(lo.z, hi.z, 8.0);
    let side_h = if vertical {
        panel_height(width, side_xr, side_yr)
    } else {
        0
    };
    let root = SVGBackend::new(path, (width, top_h + side_h)).into_drawing_area();
    root.fill(&WHITE).map_err(pe)?;
    let top_caption = format!(
        "{}: top view, obstacles cut at z = {:.2} m",
        run_title(run),
        start.z
    );
    let picture = Picture {
        scenario: s,
        run,
        solids: &solids,
    };
    if vertical {
        let (a, b) = root.split_vertically(top_h);
        picture.draw_view(&a, top, (top_xr, top_yr), &top_caption, true)?;
        let axis = ["x", "y"][side_u];
        let side_caption = format!(
            "side view {axis}–z, obstacles cut at {} = {:.2} m",
            ["x", "y"][1 - side_u],
            side.at
        );
        picture.draw_view(&b, side, (side_xr, side_yr), &side_caption, false)?;
    } else {
        picture.draw_view(&root, top, (top_xr, top_yr), &top_caption, true)?;
    }
    root.present().map_err(pe)
}

/// The world box a run's picture shows: its start and trajectory padded by
/// 3 m, grown to take in the sections at flight height of obstacles near the
/// trajectory (up to 6 m beyond it), so the picture shows what the vehicle
/// flew among.
fn picture_bounds(s: &Scenario, run: &Run, solids: &[Solid]) -> (Vec3, Vec3) {
    let start = s.vehicle.start;
    let (mut lo, mut hi) = (start, start);
    for p in run.trajectory.iter().map(|s| s.position) {
        lo = lo.min(p);
        hi = hi.max(p);
    }
    lo -= Vec3::splat(3.0);
    hi += Vec3::splat(3.0);
    let near = (lo - Vec3::splat(3.0), hi + Vec3::splat(3.0));
    let (mut lo2, mut hi2) = (lo, hi);
    let flight_height = View {
        u: 0,
        v: 1,
        w: 2,
        at: start.z,
    };
    for solid in solids {
        let (poly, cut) = outline(solid, flight_height);
        if !cut {
            continue;
        }
        for (x, y) in clip(&poly, (near.0.x, near.1.x), (near.0.y, near.1.y)) {
            lo2 = lo2.min(Vec3::new(x - 0.5, y - 0.5, lo.z));
            hi2 = hi2.max(Vec3::new(x + 0.5, y + 0.5, hi.z));
        }
    }
    (lo2, hi2)
}

/// The range `a..b` widened about its centre to at least `min`.
pub(crate) fn widen(a: f32, b: f32, min: f32) -> (f32, f32) {
    let c = (a + b) / 2.0;
    let half = ((b - a) / 2.0).max(min / 2.0);
    (c - half, c + half)
}

/// The headline of a run's picture: name, rule, verdict, minimum gap.
fn run_title(run: &Run) -> String {
    let r = &run.result;
    format!(
        "{} — rule {} — {}, min gap {:.3} m{}",
        r.name,
        r.aggregate,
        if r.passed { "passed" } else { "FAILED" },
        r.min_clearance_m,
        if r.collided { ", COLLISION" } else { "" }
    )
}

/// The pixel height that gives a `width`-wide panel equal scales, clamped.
fn panel_height(width: u32, xr: (f32, f32), yr: (f32, f32)) -> u32 {
    let pw = (width - 24 - 60) as f32;
    let ph = pw * (yr.1 - yr.0) / (xr.1 - xr.0);
    (ph as u32 + 24 + 50 + 30).clamp(320, 1100)
}

/// What one run's picture is drawn from.
struct Picture<'a> {
    scenario: &'a Scenario,
    run: &'a Run,
    solids: &'a [Solid],
}

/// A ring of 48 segments about `c` (page units).
fn ring(c: (f32, f32), r: f32) -> Vec<(f32, f32)> {
    (0..=48)
        .map(|k| {
            let t = k as f32 / 48.0 * std::f32::consts::TAU;
            (c.0 + r * t.cos(), c.1 + r * t.sin())
        })
        .collect()
}

impl Picture<'_> {
    /// One panel: axes, obstacles, trajectory, arrows, start/end/contact
    /// rings and (on the panel with `legend`) the legend.
    fn draw_view(
        &self,
        area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
        view: View,
        ranges: ((f32, f32), (f32, f32)),
        caption: &str,
        legend: bool,
    ) -> Result<(), String> {
        let (xr, yr) = equal_aspect(ranges.0, ranges.1, area, 50, 60, 30);
        let mut chart = view_chart(area, view, xr, yr, caption)?;
        draw_obstacles(&mut chart, self.solids, view, xr, yr)?;
        self.draw_trajectory(&mut chart, view, legend)?;
        self.draw_arrows(&mut chart, view, xr, yr)?;
        self.draw_rings(&mut chart, view, legend)?;
        if legend {
            draw_legend(&mut chart)?;
        }
        Ok(())
    }

    fn draw_trajectory(
        &self,
        chart: &mut Chart<'_, '_>,
        view: View,
        legend: bool,
    ) -> Result<(), String> {
        let pts: Vec<(f32, f32)> = self
            .run
            .trajectory
            .iter()
            .map(|x| view.project(x.position))
            .collect();
        let series = chart
            .draw_series(LineSeries::new(pts, TRAJ_COLOR.stroke_width(2)))
            .map_err(pe)?;
        if legend {
            series.label("trajectory").legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], TRAJ_COLOR.stroke_width(2))
            });
        }
        Ok(())
    }

    /// Arrows at intervals (at most ~45 sets over the run), skipping a set
    /// where the vehicle has barely moved and nothing changed, so a vehicle
    /// at rest does not pile arrows on one spot.
    fn draw_arrows(
        &self,
        chart: &mut Chart<'_, '_>,
        view: View,
        xr: (f32, f32),
        yr: (f32, f32),
    ) -> Result<(), String> {
        let tr = &self.run.trajectory;
        let duration = tr.last().map_or(0.0, |x| x.t);
        let mut every = 1.0f64;
        while duration / every > 45.0 {
            every *= 2.0;
        }
        let mut next = 0.0f64;
        let mut last: Option<(Vec3, [Vec3; 3])> = None;
        for x in tr {
            if x.t + 1e-9 < next {
                continue;
            }
            let heading = Quat::from_rotation_z(x.yaw);
            let vecs = [heading * x.v_in, heading * -x.v_ca, heading * x.v_ref];
            if let Some((p, v)) = last {
                let moved = p.distance(x.position) >= 1.0;
                let changed = (0..3).any(|k| v[k].distance(vecs[k]) >= 0.25);
                if !moved && !changed {
                    continue;
                }
            }
            next = x.t + every;
            last = Some((x.position, vecs));
            let base = view.project(x.position);
            let base = Vec2::new(base.0, base.1);
            for (vec, color) in vecs.into_iter().zip([CMD_COLOR, CA_COLOR, REF_COLOR]) {
                let w = view.project(vec * ARROW_S);
                draw_arrow(chart, base, base + Vec2::new(w.0, w.1), color, xr, yr)?;
            }
        }
        Ok(())
    }

    /// Start, end, and the first contact: rings of radius r_u.
    fn draw_rings(
        &self,
        chart: &mut Chart<'_, '_>,
        view: View,
        legend: bool,
    ) -> Result<(), String> {
        let (s, tr) = (self.scenario, &self.run.trajectory);
        let p0 = view.project(s.vehicle.start);
        let p1 = view.project(tr.last().map_or(s.vehicle.start, |x| x.position));
        let r_u = sepf_sim::effective_params(s, &sepf_sim::RunOptions::default()).r_u;
        let start_style = REF_COLOR.stroke_width(3);
        let start_series = chart
            .draw_series([PathElement::new(ring(p0, r_u), start_style)])
            .map_err(pe)?;
        if legend {
            start_series
                .label(format!("start (ring: vehicle sphere r_u = {r_u} m)"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, start_style));
        }
        let end_style = RGBColor(130, 40, 160).stroke_width(3);
        let end_series = chart
            .draw_series([PathElement::new(ring(p1, r_u), end_style)])
            .map_err(pe)?;
        if legend {
            end_series
                .label("end")
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, end_style));
        }
        if let Some(t) = self.run.metrics.first_collision_t_s {
            if let Some(x) = tr
                .iter()
                .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))
            {
                let c = view.project(x.position);
                chart
                    .draw_series([Polygon::new(ring(c, r_u), RED.mix(0.6).filled())])
                    .map_err(pe)?
                    .label(format!("first contact, t = {t:.2} s"))
                    .legend(|(x, y)| Circle::new((x + 10, y), 5, RED.filled()));
            }
        }
        Ok(())
    }
}

/// The chart of one panel over `xr` × `yr`, with its caption and mesh.
fn view_chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
    view: View,
    xr: (f32, f32),
    yr: (f32, f32),
    caption: &str,
) -> Result<Chart<'a, 'b>, String> {
    let names = ["x east (m)", "y north (m)", "z up (m)"];
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 15))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc(names[view.u])
        .y_desc(names[view.v])
        .light_line_style(RGBColor(248, 248, 248))
        .draw()
        .map_err(pe)?;
    Ok(chart)
}

/// Obstacles: silhouettes light, sections darker with an outline.
fn draw_obstacles(
    chart: &mut Chart<'_, '_>,
    solids: &[Solid],
    view: View,
    xr: (f32, f32),
    yr: (f32, f32),
) -> Result<(), String> {
    for solid in solids {
        let (poly, cut) = outline(solid, view);
        let poly = clip(&poly, xr, yr);
        if poly.len() < 3 {
            continue;
        }
        let fill = if cut {
            OBST_COLOR.mix(0.55)
        } else {
            OBST_COLOR.mix(0.15)
        };
        let mut ring = poly.clone();
        ring.push(poly[0]);
        chart
            .draw_series([
                Polygon::new(poly, fill.filled()).into_dyn(),
                PathElement::new(ring, OBST_COLOR.stroke_width(if cut { 1 } else { 0 })).into_dyn(),
            ])
            .map_err(pe)?;
    }
    Ok(())
}

/// The arrow colours' entries, then the legend box, upper left.
fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>) -> Result<(), String> {
    for (name, color) in [
        ("command v_in (arrows: 0.5 m per m/s)", CMD_COLOR),
        ("avoidance −v_ca", CA_COLOR),
        ("reference v_ref = v_in − v_ca", REF_COLOR),
    ] {
        chart
            .draw_series(std::iter::empty::<PathElement<(f32, f32)>>())
            .map_err(pe)?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    legend_box(chart, SeriesLabelPosition::UpperLeft)
}

/// The legend box of every picture: the labelled series, white
/// translucent background, black border.
pub(crate) fn legend_box<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(position)
        .draw()
        .map_err(pe)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_and_clip() {
        let h = convex_hull(vec![
            (0.0, 0.0),
            (1.0, 0.0),
            (1.0, 1.0),
            (0.0, 1.0),
            (0.5, 0.5),
        ]);
        assert_eq!(h.len(), 4);
        let c = clip(&h, (0.5, 2.0), (-1.0, 2.0));
        assert_eq!(c.len(), 4);
        assert!(c.iter().all(|p| p.0 >= 0.5 - 1e-6));
        assert!(clip(&h, (2.0, 3.0), (0.0, 1.0)).is_empty());
    }

    #[test]
    fn box_section_at_flight_height_is_its_rotated_rectangle() {
        let s = cuboid(
            Vec3::new(5.0, 0.0, 1.0),
            Vec3::new(1.0, 2.0, 3.0),
            Quat::from_rotation_z(0.5),
        );
        let (poly, cut) = outline(
            &s,
            View {
                u: 0,
                v: 1,
                w: 2,
                at: 1.5,
            },
        );
        assert!(cut);
        assert_eq!(poly.len(), 4);
        // Area of the 2 x 4 rectangle.
        let area: f32 = (0..4)
            .map(|k| {
                let (a, b) = (poly[k], poly[(k + 1) % 4]);
                a.0 * b.1 - b.0 * a.1
            })
            .sum::<f32>()
            / 2.0;
        assert!((area - 8.0).abs() < 1e-3, "{area}");
    }

    #[test]
    fn marching_squares_finds_a_circle() {
        let n = 41;
        let g: Vec<f32> = (0..n * n)
            .map(|k| {
                let (i, j) = ((k % n) as f32 - 20.0, (k / n) as f32 - 20.0);
                (i * i + j * j).sqrt()
            })
            .collect();
        let segs = marching_squares(&g, n, n, 10.0);
        assert!(segs.len() > 40);
        for (p, _) in segs {
            let r = (p - Vec2::splat(20.0)).length();
            assert!((r - 10.0).abs() < 0.3, "{r}");
        }
    }
}
