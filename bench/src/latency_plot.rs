//! `--plot FILE`: the latency percentiles of every hop, end to end, the
//! kernel and the baseline as an SVG (one line per series, log scale).

use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use crate::latency_ipc::Summary;
use crate::latency_report::{LatencyReport, ROWS};

const QUANTILES: [&str; 5] = ["p50", "p90", "p99", "p99.9", "max"];

/// The series drawn, in legend order.
fn series(r: &LatencyReport) -> Vec<(String, Summary)> {
    let mut out = Vec::new();
    if let Some(s) = r.end_to_end_us {
        out.push(("end to end (scheduled → dynamics)".to_string(), s));
    }
    for (key, label) in ROWS.iter().filter(|(k, _)| !k.is_empty()) {
        if let Some(s) = r.hops.get(*key) {
            out.push((label.to_string(), *s));
        }
    }
    if let Some(s) = r.kernel_us {
        out.push(("kernel (in-process step)".to_string(), s));
    }
    if let Some(s) = r.baseline.one_way_us {
        out.push(("baseline one-way (raw iceoryx2)".to_string(), s));
    }
    out
}

/// Writes the SVG.
pub fn draw(r: &LatencyReport, path: &Path) -> Result<()> {
    let series = series(r);
    if series.is_empty() {
        return Err(anyhow!("--plot: nothing was measured"));
    }
    let values = series.iter().flat_map(|(_, s)| s.values());
    let lo = values.clone().fold(f64::INFINITY, f64::min).max(0.1);
    let hi = values.fold(0.0f64, f64::max).max(lo * 10.0);
    let (lo, hi) = (lo / 2.0, hi * 2.0);
    let c = &r.config;
    let title = format!(
        "sepf latency: {} points @ {} Hz, load {} ({} samples, {} lost)",
        c["points"], c["rate_hz"], c["load"], r.samples, r.lost
    );
    let root = SVGBackend::new(path, (1000, 640)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("--plot {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.2f64..4.2f64, (lo..hi).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_labels(5)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && (0.0..=4.0).contains(&i) {
                QUANTILES[i as usize].to_string()
            } else {
                String::new()
            }
        })
        .y_desc("latency, µs (log)")
        .draw()
        .map_err(|e| err(&e))?;
    for (i, (label, s)) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let points: Vec<(f64, f64)> = s
            .values()
            .iter()
            .enumerate()
            .map(|(x, v)| (x as f64, v.max(lo)))
            .collect();
        chart
            .draw_series(LineSeries::new(points.clone(), color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart
            .draw_series(
                points
                    .into_iter()
                    .map(|p| Circle::new(p, 3, color.filled())),
            )
            .map_err(|e| err(&e))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
