//! `sepf-bench latency --record` and `--record-ab N`: the cost of the flight
//! recorder on the stack's latency.
//!
//! - `--record [FILE_OR_DIR]` adds `sepf-recorder` to the generated stack
//!   ([`crate::latency::stack_toml`]); the report gets its stats file
//!   ([`RecorderStats`](crate::latency_report::RecorderStats): per topic received / recorded / dropped, file bytes,
//!   MB/s and MB/min).
//! - `--record-ab N` runs the whole benchmark 2×N times in one invocation,
//!   recorder off and on alternating in ABBA order (off, on, on, off, ...),
//!   so a drift of the machine's load hits both arms alike, and reports the
//!   median of each arm, the ratio of the medians (on / off) and the median
//!   of the per-pair ratios.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::{anyhow, Context, Result};
use serde::Serialize;
use serde_json::Value;

use crate::latency::{self, LatencyArgs};
use crate::latency_report::LatencyReport;

/// The median of `xs` (the mean of the middle two for an even count).
pub fn median(xs: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    })
}

/// The recorder arm of run `i` (0-based) of `2 × N`: ABBA order.
pub fn recorder_on(i: usize) -> bool {
    // Pairs (off, on), (on, off), (off, on), ...
    (i % 2 == 1) ^ ((i / 2) % 2 == 1)
}

/// One run of the A/B series.
#[derive(Debug, Clone, Serialize)]
pub struct AbRun {
    pub record: bool,
    pub report: LatencyReport,
}

/// The medians of one arm, µs (the recorder's figures for the "on" arm).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Arm {
    pub runs: usize,
    pub e2e_p50: Option<f64>,
    pub e2e_p90: Option<f64>,
    pub e2e_p99: Option<f64>,
    pub e2e_p999: Option<f64>,
    pub e2e_max: Option<f64>,
    pub filter_compute_p50: Option<f64>,
    pub filter_compute_p99: Option<f64>,
    pub sensor_to_filter_p99: Option<f64>,
    pub kernel_p50: Option<f64>,
    /// Summed over the arm's runs.
    pub lost: u64,
    pub samples: u64,
    pub recorder_mb_per_min: Option<f64>,
    /// Per topic, summed over the arm's runs.
    pub recorder_dropped: BTreeMap<String, u64>,
    pub recorder_recorded: BTreeMap<String, u64>,
}

impl Arm {
    fn of(runs: &[&LatencyReport]) -> Self {
        let med = |f: &dyn Fn(&LatencyReport) -> Option<f64>| {
            median(&runs.iter().filter_map(|r| f(r)).collect::<Vec<_>>())
        };
        let hop = |name: &'static str, q: fn(&crate::latency_ipc::Summary) -> f64| {
            move |r: &LatencyReport| r.hops.get(name).map(q)
        };
        let mut arm = Arm {
            runs: runs.len(),
            e2e_p50: med(&|r| r.end_to_end_us.map(|e| e.p50)),
            e2e_p90: med(&|r| r.end_to_end_us.map(|e| e.p90)),
            e2e_p99: med(&|r| r.end_to_end_us.map(|e| e.p99)),
            e2e_p999: med(&|r| r.end_to_end_us.map(|e| e.p999)),
            e2e_max: med(&|r| r.end_to_end_us.map(|e| e.max)),
            filter_compute_p50: med(&hop("filter_compute", |s| s.p50)),
            filter_compute_p99: med(&hop("filter_compute", |s| s.p99)),
            sensor_to_filter_p99: med(&hop("sensor_to_filter", |s| s.p99)),
            kernel_p50: med(&|r| r.kernel_us.map(|k| k.p50)),
            lost: runs.iter().map(|r| r.lost).sum(),
            samples: runs.iter().map(|r| r.samples).sum(),
            recorder_mb_per_min: med(&|r| r.recorder.as_ref().map(|s| s.mb_per_min)),
            ..Arm::default()
        };
        for rec in runs.iter().filter_map(|r| r.recorder.as_ref()) {
            for (name, t) in &rec.topics {
                *arm.recorder_dropped.entry(name.clone()).or_default() += t.dropped;
                *arm.recorder_recorded.entry(name.clone()).or_default() += t.recorded;
            }
        }
        arm
    }
}

/// The `--json` document of `--record-ab`.
#[derive(Debug, Clone, Serialize)]
pub struct AbReport {
    pub pairs: usize,
    pub off: Arm,
    pub on: Arm,
    /// on / off of the arms' medians.
    pub ratio_e2e_p50: Option<f64>,
    pub ratio_e2e_p99: Option<f64>,
    pub ratio_e2e_p999: Option<f64>,
    /// The median over pairs of (on / off) within each pair.
    pub pair_ratio_e2e_p50: Option<f64>,
    pub pair_ratio_e2e_p99: Option<f64>,
    pub runs: Vec<AbRun>,
}

fn ratio(on: Option<f64>, off: Option<f64>) -> Option<f64> {
    on.zip(off).filter(|(_, b)| *b > 0.0).map(|(a, b)| a / b)
}

impl AbReport {
    /// The medians and ratios of `runs`, in run order (pairs: runs 2k and
    /// 2k + 1).
    pub fn of(runs: Vec<AbRun>) -> Self {
        let arm = |on: bool| {
            Arm::of(
                &runs
                    .iter()
                    .filter(|r| r.record == on)
                    .map(|r| &r.report)
                    .collect::<Vec<_>>(),
            )
        };
        let (off, on) = (arm(false), arm(true));
        let pair_ratio = |q: fn(&crate::latency_ipc::Summary) -> f64| {
            let ratios: Vec<f64> = runs
                .chunks(2)
                .filter_map(|pair| {
                    let get = |rec: bool| {
                        pair.iter()
                            .find(|r| r.record == rec)
                            .and_then(|r| r.report.end_to_end_us.map(|e| q(&e)))
                    };
                    ratio(get(true), get(false))
                })
                .collect();
            median(&ratios)
        };
        AbReport {
            pairs: runs.len() / 2,
            ratio_e2e_p50: ratio(on.e2e_p50, off.e2e_p50),
            ratio_e2e_p99: ratio(on.e2e_p99, off.e2e_p99),
            ratio_e2e_p999: ratio(on.e2e_p999, off.e2e_p999),
            pair_ratio_e2e_p50: pair_ratio(|s| s.p50),
            pair_ratio_e2e_p99: pair_ratio(|s| s.p99),
            off,
            on,
            runs,
        }
    }
}

fn opt(x: Option<f64>, prec: usize) -> String {
    x.map_or_else(|| "-".to_owned(), |x| format!("{x:.prec$}"))
}

/// The human table of `--record-ab` (stdout).
pub fn print_ab(ab: &AbReport) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    let c = ab.runs.first().map(|r| &r.report.config);
    writeln!(
        out,
        "latency --record-ab: {} points @ {} Hz, {} s per run, load {}: {} pairs (ABBA order)",
        c.map_or(Value::Null, |c| c["points"].clone()),
        c.map_or(Value::Null, |c| c["rate_hz"].clone()),
        c.map_or(Value::Null, |c| c["duration_s"].clone()),
        c.map_or(Value::Null, |c| c["load"].clone()),
        ab.pairs
    )?;
    writeln!(
        out,
        "  {:>3} {:>8} {:>9} {:>9} {:>9} {:>9} {:>11} {:>11} {:>5} {:>9} {:>8}  loadavg",
        "run",
        "recorder",
        "e2e p50",
        "e2e p99",
        "p99.9",
        "max",
        "compute p50",
        "compute p99",
        "lost",
        "MB/min",
        "dropped"
    )?;
    for (i, r) in ab.runs.iter().enumerate() {
        let e = r.report.end_to_end_us;
        let comp = r.report.hops.get("filter_compute");
        writeln!(
            out,
            "  {:>3} {:>8} {:>9} {:>9} {:>9} {:>9} {:>11} {:>11} {:>5} {:>9} {:>8}  {}",
            i + 1,
            if r.record { "on" } else { "off" },
            opt(e.map(|e| e.p50), 0),
            opt(e.map(|e| e.p99), 0),
            opt(e.map(|e| e.p999), 0),
            opt(e.map(|e| e.max), 0),
            opt(comp.map(|s| s.p50), 0),
            opt(comp.map(|s| s.p99), 0),
            r.report.lost,
            opt(r.report.recorder.as_ref().map(|s| s.mb_per_min), 1),
            r.report
                .recorder
                .as_ref()
                .map_or_else(|| "-".to_owned(), |s| s.dropped().to_string()),
            r.report.config["loadavg_at_end"].as_str().unwrap_or("?"),
        )?;
    }
    for (name, arm) in [("off", &ab.off), ("on", &ab.on)] {
        writeln!(
            out,
            "  median {name:<3}: e2e p50 {} p90 {} p99 {} p99.9 {} max {} µs; filter compute p50 {} \
             p99 {}; kernel p50 {}; lost {} of {} samples",
            opt(arm.e2e_p50, 0),
            opt(arm.e2e_p90, 0),
            opt(arm.e2e_p99, 0),
            opt(arm.e2e_p999, 0),
            opt(arm.e2e_max, 0),
            opt(arm.filter_compute_p50, 0),
            opt(arm.filter_compute_p99, 0),
            opt(arm.kernel_p50, 0),
            arm.lost,
            arm.samples,
        )?;
    }
    writeln!(
        out,
        "  on / off: e2e p50 {} p99 {} p99.9 {} (ratio of medians); per-pair median: p50 {} p99 {}",
        opt(ab.ratio_e2e_p50, 3),
        opt(ab.ratio_e2e_p99, 3),
        opt(ab.ratio_e2e_p999, 3),
        opt(ab.pair_ratio_e2e_p50, 3),
        opt(ab.pair_ratio_e2e_p99, 3),
    )?;
    writeln!(
        out,
        "  recorder: {} MB/min (median); recorded {:?}; dropped {:?} (summed over the on runs)",
        opt(ab.on.recorder_mb_per_min, 1),
        ab.on.recorder_recorded,
        ab.on.recorder_dropped
    )?;
    Ok(())
}

/// `sepf-bench latency --record-ab N`.
pub fn main_ab(args: &LatencyArgs) -> Result<()> {
    let n = args.record_ab.unwrap_or(0);
    if n == 0 {
        return Err(anyhow!("--record-ab must be at least 1"));
    }
    if args.plot.is_some() {
        tracing::warn!("latency: --plot is ignored with --record-ab");
    }
    let mut runs = Vec::with_capacity(2 * n);
    for i in 0..2 * n {
        let on = recorder_on(i);
        let mut a = args.clone();
        a.record_ab = None;
        a.json = None;
        a.plot = None;
        a.record = on.then(|| args.record.clone().flatten());
        a.keep = args.keep.as_ref().map(|k| {
            k.join(format!(
                "run{:02}-{}",
                i + 1,
                if on { "recorder" } else { "plain" }
            ))
        });
        tracing::info!(
            "latency: --record-ab run {} of {}, recorder {}",
            i + 1,
            2 * n,
            if on { "on" } else { "off" }
        );
        let report = latency::run(&a).with_context(|| format!("--record-ab run {}", i + 1))?;
        tracing::info!(
            "latency: run {} (recorder {}): e2e p50 {:?} p99 {:?} µs, lost {}",
            i + 1,
            if on { "on" } else { "off" },
            report.end_to_end_us.map(|e| e.p50),
            report.end_to_end_us.map(|e| e.p99),
            report.lost
        );
        runs.push(AbRun { record: on, report });
    }
    let ab = AbReport::of(runs);
    print_ab(&ab)?;
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&ab)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        tracing::info!("latency: wrote {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::latency_report::RecorderStats;
    use serde_json::json;

    #[test]
    fn abba_order_has_one_of_each_per_pair() {
        let order: Vec<bool> = (0..8).map(recorder_on).collect();
        assert_eq!(order, [false, true, true, false, false, true, true, false]);
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
    }

    #[test]
    fn recorder_stats_file_is_read() {
        let v = json!({
            "file": "/tmp/x.mcap", "duration_s": 10.0, "file_bytes": 20_000_000u64,
            "chunks": 9, "finished": true,
            "topics": {
                "sensor/points": {"received": 300, "recorded": 298, "dropped": 2, "lost": 0, "restarts": 0},
                "filter/reference": {"received": 300, "recorded": 300, "dropped": 0, "lost": 1, "restarts": 0},
            }
        });
        let s = RecorderStats::of_stats_json(&v).unwrap();
        assert_eq!(s.file_bytes, 20_000_000);
        assert!((s.mb_per_s - 2.0).abs() < 1e-9);
        assert!((s.mb_per_min - 120.0).abs() < 1e-9);
        assert_eq!(s.dropped(), 2);
        assert_eq!(s.topics["filter/reference"].lost, 1);
        assert!(s.finished);
        assert!(RecorderStats::of_stats_json(&json!({})).is_err());
    }
}
