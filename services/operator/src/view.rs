//! The keyboard teleop's live view: a top-down map in the vehicle's frame
//! (forward up, left to the left) with the nearby points, the vehicle
//! marker `▲` and the `v_in` / `v_ca` / `v_ref` arrows (1 m/s drawn as 1 m),
//! and status lines with the filter's diagnostics and the measured latency
//! (reference received here − the cloud's `stamp_taken_ns`).

use glam::Vec3;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{self, Canvas, Points};
use ratatui::widgets::{Block, Paragraph};
use ratatui::Frame;
use sepf_msgs::{
    Point, VehicleState, VelocityReference, NO_SEQ, REFERENCE_FLAG_CLAMPED,
    REFERENCE_FLAG_COMMAND_CLAMPED, REFERENCE_FLAG_REFERENCE_CLAMPED,
};
use sepf_node::Received;

use crate::source::PilotCommand;

/// Points drawn: within this height of the vehicle (m), so a floor or a
/// ceiling does not paint the whole map.
pub const Z_BAND_M: f32 = 1.0;
/// A reference or state older than this is shown as stale.
pub const STALE_NS: u64 = 500_000_000;
/// The vehicle marker on the map.
pub const VEHICLE_MARKER: &str = "▲";

/// Points of a cloud for drawing: those within `range` (m) horizontally and
/// [`Z_BAND_M`] vertically, one per `cell` × `cell` square (m), at most
/// `max`, as body `(x, y)`. Non-finite points are dropped.
pub fn downsample(points: &[Point], range: f32, cell: f32, max: usize) -> Vec<(f32, f32)> {
    let cell = cell.max(1e-3);
    let mut keyed: Vec<(i32, i32, f32, f32)> = points
        .iter()
        .filter(|p| {
            p.x.is_finite()
                && p.y.is_finite()
                && p.z.is_finite()
                && p.z.abs() <= Z_BAND_M
                && p.x.abs() <= range
                && p.y.abs() <= range
        })
        .map(|p| {
            (
                (p.x / cell).floor() as i32,
                (p.y / cell).floor() as i32,
                p.x,
                p.y,
            )
        })
        .collect();
    keyed.sort_unstable_by_key(|k| (k.0, k.1));
    keyed.dedup_by_key(|k| (k.0, k.1));
    let stride = keyed.len().div_ceil(max.max(1)).max(1);
    keyed
        .into_iter()
        .step_by(stride)
        .map(|k| (k.2, k.3))
        .collect()
}

/// What the view shows, updated from the subscriptions at the redraw rate.
#[derive(Debug, Clone, Default)]
pub struct ViewData {
    /// Half width of the map's short side, m.
    pub range_m: f32,
    /// Newest `vehicle/state`.
    pub state: Option<Received<VehicleState>>,
    /// Newest `filter/reference`.
    pub reference: Option<Received<VelocityReference>>,
    /// Newest cloud, downsampled (body x, y).
    pub cloud: Vec<(f32, f32)>,
    /// Points in that cloud before downsampling.
    pub cloud_total: usize,
    /// When it arrived (0: none yet).
    pub cloud_received_ns: u64,
    /// The newest log line of the operator, if any.
    pub message: Option<String>,
}

fn v3(v: [f32; 3]) -> String {
    format!("({:5.2},{:5.2},{:5.2})", v[0], v[1], v[2])
}

/// The status lines under the map (pure: tested without a terminal).
pub fn status_lines(
    data: &ViewData,
    now_ns: u64,
    pilot: &PilotCommand,
    source_status: &str,
) -> Vec<String> {
    let mut lines = Vec::new();
    match &data.reference {
        None => lines.push("filter: no filter/reference yet".to_string()),
        Some(r) => {
            let m = &r.msg;
            let age = now_ns.saturating_sub(r.received_ns);
            let status = m.status().map(|s| s.as_str()).unwrap_or("unknown");
            let nearest = if m.nearest_distance_m.is_finite() {
                format!("{:.2} m", m.nearest_distance_m)
            } else {
                "-".into()
            };
            let mut clamped = Vec::new();
            for (bit, name) in [
                (REFERENCE_FLAG_CLAMPED, "a_fi"),
                (REFERENCE_FLAG_COMMAND_CLAMPED, "command"),
                (REFERENCE_FLAG_REFERENCE_CLAMPED, "reference"),
            ] {
                if m.flags & bit != 0 {
                    clamped.push(name);
                }
            }
            let latency = if m.cloud_seq != NO_SEQ && r.received_ns >= m.cloud_stamp_taken_ns {
                format!(
                    "{:.2} ms",
                    (r.received_ns - m.cloud_stamp_taken_ns) as f64 / 1e6
                )
            } else {
                "-".into()
            };
            lines.push(format!(
                "filter {status}{} | nearest {nearest} | points {} used, {} skipped | clamped {} \
                 | latency {latency}",
                if age > STALE_NS {
                    format!(" (stale {:.1} s)", age as f64 / 1e9)
                } else {
                    String::new()
                },
                m.points_used,
                m.points_skipped,
                if clamped.is_empty() {
                    "no".to_string()
                } else {
                    clamped.join("+")
                },
            ));
        }
    }
    let (ca, rf) = data
        .reference
        .as_ref()
        .map(|r| (v3(r.msg.v_ca), v3(r.msg.v_ref)))
        .unwrap_or_else(|| ("-".into(), "-".into()));
    lines.push(format!(
        "v_in {} v_ca {ca} v_ref {rf} m/s | yaw {:.0} deg/s",
        v3(pilot.v_in.to_array()),
        pilot.yaw_rate.to_degrees()
    ));
    let vehicle = match &data.state {
        None => "vehicle: no vehicle/state yet".to_string(),
        Some(s) => {
            let m = &s.msg;
            format!(
                "vehicle ({:.2}, {:.2}, {:.2}) {:.2} m/s{}",
                m.position[0],
                m.position[1],
                m.position[2],
                Vec3::from(m.velocity_body).length(),
                if m.clearance_m.is_finite() {
                    format!(" clearance {:.2} m", m.clearance_m)
                } else {
                    String::new()
                }
            )
        }
    };
    lines.push(format!(
        "pilot: {source_status} | deadman {} | {vehicle}",
        if pilot.deadman { "HELD" } else { "released" }
    ));
    lines.push(data.message.clone().unwrap_or_else(|| {
        "W/S A/D ↑↓←→ move  R/F up/down  Q/E yaw  +/- speed  Space stop  Esc quit".into()
    }));
    lines
}

/// The map's bounds for `area` so a metre is as long across as up (a cell
/// is about twice as tall as wide).
pub fn bounds(area: Rect, range: f64) -> ([f64; 2], [f64; 2]) {
    let w = f64::from(area.width.max(1));
    let h = 2.0 * f64::from(area.height.max(1));
    if w >= h {
        let x = range * w / h;
        ([-x, x], [-range, range])
    } else {
        let y = range * h / w;
        ([-range, range], [-y, y])
    }
}

/// Body (x forward, y left) to map (right, up).
fn map_xy(x: f32, y: f32) -> (f64, f64) {
    (-f64::from(y), f64::from(x))
}

fn arrow(ctx: &mut canvas::Context<'_>, v: [f32; 3], color: Color, head: f64) {
    let (x, y) = map_xy(v[0], v[1]);
    let len = (x * x + y * y).sqrt();
    if len < 1e-3 {
        return;
    }
    ctx.draw(&canvas::Line::new(0.0, 0.0, x, y, color));
    let (ux, uy) = (x / len, y / len);
    let h = head.min(len * 0.5);
    for s in [1.0, -1.0] {
        // Back from the tip, 30 degrees off the shaft.
        let (c, sn) = (0.866, 0.5 * s);
        let bx = -(ux * c - uy * sn) * h;
        let by = -(ux * sn + uy * c) * h;
        ctx.draw(&canvas::Line::new(x, y, x + bx, y + by, color));
    }
}

/// Draws the whole view.
pub fn draw(frame: &mut Frame<'_>, data: &ViewData, lines: &[String], pilot: &PilotCommand) {
    let [map_area, status_area] =
        Layout::vertical([Constraint::Min(6), Constraint::Length(lines.len() as u16)])
            .areas(frame.area());
    let block = Block::bordered().title(Line::from(vec![
        Span::raw(" sepf teleop: top-down, forward up, 1 m/s = 1 m | "),
        Span::styled("v_in", Style::new().fg(Color::Yellow)),
        Span::raw(" "),
        Span::styled("v_ca", Style::new().fg(Color::Red)),
        Span::raw(" "),
        Span::styled("v_ref", Style::new().fg(Color::Green)),
        Span::raw(format!(
            " | {} of {} points ",
            data.cloud.len(),
            data.cloud_total
        )),
    ]));
    let inner = block.inner(map_area);
    let range = f64::from(data.range_m.max(0.5));
    let (xb, yb) = bounds(inner, range);
    let coords: Vec<(f64, f64)> = data.cloud.iter().map(|&(x, y)| map_xy(x, y)).collect();
    let reference = data.reference.map(|r| r.msg);
    let v_in = pilot.v_in.to_array();
    let map = Canvas::default()
        .block(block)
        .x_bounds(xb)
        .y_bounds(yb)
        .marker(ratatui::symbols::Marker::Braille)
        .paint(move |ctx| {
            ctx.draw(&Points {
                coords: &coords,
                color: Color::White,
            });
            ctx.layer();
            let head = range * 0.06;
            arrow(ctx, v_in, Color::Yellow, head);
            if let Some(r) = &reference {
                arrow(ctx, r.v_ca, Color::Red, head);
                arrow(ctx, r.v_ref, Color::Green, head);
            }
            ctx.print(
                0.0,
                0.0,
                Span::styled(VEHICLE_MARKER, Style::new().fg(Color::Cyan)),
            );
        });
    frame.render_widget(map, map_area);
    let text: Vec<Line> = lines.iter().map(|l| Line::raw(l.clone())).collect();
    frame.render_widget(Paragraph::new(text), status_area);
}

#[cfg(test)]
mod tests {
    use super::*;
    use sepf_msgs::ReferenceStatus;
    use sepf_node::SeqEvent;

    #[test]
    fn downsampling_keeps_one_point_per_cell_in_range_and_band() {
        let mut pts = Vec::new();
        for i in 0..1000 {
            pts.push(Point::new(2.0 + (i % 10) as f32 * 0.001, 0.5, 0.0));
        }
        pts.push(Point::new(1.0, 1.0, 5.0)); // above the band
        pts.push(Point::new(50.0, 0.0, 0.0)); // out of range
        pts.push(Point::new(f32::NAN, 0.0, 0.0));
        pts.push(Point::new(-1.0, -1.0, 0.5));
        let d = downsample(&pts, 10.0, 0.1, 100);
        assert_eq!(d.len(), 2, "{d:?}");
        let many: Vec<Point> = (0..10_000)
            .map(|i| Point::new((i % 100) as f32 * 0.1, (i / 100) as f32 * 0.1, 0.0))
            .collect();
        let d = downsample(&many, 20.0, 0.05, 500);
        assert!(d.len() <= 500 && d.len() >= 250, "{}", d.len());
    }

    #[test]
    fn status_lines_show_diagnostics_and_latency() {
        let reference = VelocityReference {
            cloud_seq: 7,
            cloud_stamp_taken_ns: 1_000_000_000,
            status: ReferenceStatus::Ok as u32,
            flags: REFERENCE_FLAG_CLAMPED,
            points_used: 1200,
            points_skipped: 34,
            nearest_distance_m: 1.25,
            v_ref: [0.5, 0.0, 0.0],
            v_ca: [0.5, 0.0, 0.0],
            ..Default::default()
        };
        let data = ViewData {
            range_m: 5.0,
            reference: Some(Received {
                msg: reference,
                received_ns: 1_002_500_000,
                seq_event: SeqEvent::First,
                origin: Default::default(),
            }),
            ..Default::default()
        };
        let pilot = PilotCommand {
            v_in: Vec3::new(1.0, 0.0, 0.0),
            yaw_rate: 0.0,
            deadman: true,
        };
        let lines = status_lines(&data, 1_010_000_000, &pilot, "speed 1.00 m/s | keys W");
        assert!(lines[0].starts_with("filter ok |"), "{}", lines[0]);
        assert!(lines[0].contains("nearest 1.25 m"), "{}", lines[0]);
        assert!(
            lines[0].contains("points 1200 used, 34 skipped"),
            "{}",
            lines[0]
        );
        assert!(lines[0].contains("clamped a_fi"), "{}", lines[0]);
        assert!(lines[0].contains("latency 2.50 ms"), "{}", lines[0]);
        assert!(
            lines[1].contains("v_in ( 1.00, 0.00, 0.00)"),
            "{}",
            lines[1]
        );
        assert!(lines[2].contains("deadman HELD"), "{}", lines[2]);
        assert!(lines[2].contains("no vehicle/state yet"), "{}", lines[2]);
        let stale = status_lines(&data, 3_000_000_000, &PilotCommand::RELEASED, "");
        assert!(stale[0].contains("stale 2.0 s"), "{}", stale[0]);
        assert!(stale[2].contains("deadman released"), "{}", stale[2]);
        let none = status_lines(&ViewData::default(), 0, &PilotCommand::RELEASED, "");
        assert!(none[0].contains("no filter/reference yet"), "{}", none[0]);
    }

    #[test]
    fn bounds_keep_metres_square() {
        let (x, y) = bounds(Rect::new(0, 0, 80, 20), 5.0);
        assert_eq!(y, [-5.0, 5.0]);
        assert_eq!(x, [-10.0, 10.0]);
        let (x, y) = bounds(Rect::new(0, 0, 20, 20), 5.0);
        assert_eq!(x, [-5.0, 5.0]);
        assert_eq!(y, [-10.0, 10.0]);
    }
}
