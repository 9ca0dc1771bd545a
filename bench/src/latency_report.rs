//! What `sepf-bench latency` reports: the `--json` document, the order
//! and labels of its hops, and the human table. The run (`latency`) fills
//! it; the table and the plot (`latency_plot`) read it.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::{anyhow, Result};
use serde::Serialize;
use serde_json::Value;

use crate::latency_baseline::BaselineReport;
use crate::latency_ipc::Summary;

/// Everything a run measured (the `--json` document).
/// One topic in the recorder's stats file.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct TopicStats {
    /// Samples the recorder's subscriber received.
    pub received: u64,
    /// Written to the file.
    pub recorded: u64,
    /// Dropped by the recorder (its queue or cloud pool full).
    pub dropped: u64,
    /// Seq gaps seen by its subscriber (missed before it could read them).
    pub lost: u64,
}

/// What the recorder of a run wrote, from its stats file.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct RecorderStats {
    pub file: String,
    pub file_bytes: u64,
    /// The recorder's whole run (it starts first and stops last).
    pub duration_s: f64,
    /// `file_bytes / duration_s`, 10⁶ bytes per second.
    pub mb_per_s: f64,
    /// The same per minute.
    pub mb_per_min: f64,
    pub chunks: u64,
    /// Whether the file has its summary (a clean end).
    pub finished: bool,
    pub topics: BTreeMap<String, TopicStats>,
}

impl RecorderStats {
    /// Reads `sepf-recorder`'s stats file (see `services/recorder`).
    pub fn of_stats_json(v: &Value) -> Result<Self> {
        let u = |v: &Value| v.as_u64().unwrap_or(0);
        let topics = v["topics"]
            .as_object()
            .ok_or_else(|| anyhow!("recorder stats without topics: {v}"))?
            .iter()
            .map(|(name, t)| {
                (
                    name.clone(),
                    TopicStats {
                        received: u(&t["received"]),
                        recorded: u(&t["recorded"]),
                        dropped: u(&t["dropped"]),
                        lost: u(&t["lost"]),
                    },
                )
            })
            .collect();
        let file_bytes = u(&v["file_bytes"]);
        let duration_s = v["duration_s"].as_f64().unwrap_or(0.0);
        let mb_per_s = if duration_s > 0.0 {
            file_bytes as f64 / duration_s / 1e6
        } else {
            0.0
        };
        Ok(Self {
            file: v["file"].as_str().unwrap_or("").to_owned(),
            file_bytes,
            duration_s,
            mb_per_s,
            mb_per_min: mb_per_s * 60.0,
            chunks: u(&v["chunks"]),
            finished: v["finished"].as_bool().unwrap_or(false),
            topics,
        })
    }

    /// Samples dropped by the recorder over every topic.
    pub fn dropped(&self) -> u64 {
        self.topics.values().map(|t| t.dropped).sum()
    }

    /// The lines of the human table.
    pub fn print(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(
            out,
            "  recorder: {} bytes in {:.1} s ({:.2} MB/s, {:.1} MB/min), {} chunks, finished {}: {}",
            self.file_bytes,
            self.duration_s,
            self.mb_per_s,
            self.mb_per_min,
            self.chunks,
            self.finished,
            self.file
        )?;
        for (name, t) in &self.topics {
            writeln!(
                out,
                "    {name:<18} received {:>6} recorded {:>6} dropped {:>4} lost {:>4}",
                t.received, t.recorded, t.dropped, t.lost
            )?;
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct LatencyReport {
    /// End-to-end samples (references naming a cloud received by the
    /// dynamics).
    pub samples: u64,
    /// Clouds without a reference in the measured window, plus references
    /// the dynamics lost.
    pub lost: u64,
    /// Cloud scheduled → reference received by the dynamics, µs.
    pub end_to_end_us: Option<Summary>,
    pub hops: BTreeMap<String, Summary>,
    /// The filter step on the same cloud in the bench process, µs.
    pub kernel_us: Option<Summary>,
    pub baseline: BaselineReport,
    pub counts: Counts,
    pub targets: Targets,
    pub config: Value,
    /// With `--record`: what the recorder wrote (its stats file).
    pub recorder: Option<RecorderStats>,
}

/// Samples and losses, by seq.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Counts {
    pub clouds_sent: u64,
    pub clouds_in_window: u64,
    pub clouds_with_reference: u64,
    pub clouds_without_reference: u64,
    pub clouds_lost_at_filter: Option<u64>,
    pub references_seen: u64,
    pub references_braking: u64,
    pub references_received_by_dynamics: Option<u64>,
    pub references_lost_by_dynamics: Option<u64>,
    pub monitor_missed: u64,
    pub window_s: f64,
}

/// The targets, checked on this run's figures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Targets {
    pub zero_loss: bool,
    /// 2 × baseline one-way p50 + kernel p50 + 10 µs.
    pub p50_bound_us: Option<f64>,
    pub p50_ok: Option<bool>,
    pub p999_bound_us: f64,
    pub p999_ok: Option<bool>,
}

/// The order and labels of the table's rows.
pub const ROWS: [(&str, &str); 7] = [
    ("sensor_send_delay", "sensor: scheduled → sent"),
    ("sensor_to_filter", "sensor sent → filter received"),
    ("filter_compute", "filter compute"),
    ("filter_receive_to_send", "filter received → sent"),
    ("filter_to_dynamics", "filter sent → dynamics received"),
    ("scheduled_to_filter_send", "scheduled → filter sent"),
    ("", ""),
];

fn row(out: &mut impl Write, label: &str, s: Option<&Summary>) -> std::io::Result<()> {
    match s {
        Some(s) => writeln!(
            out,
            "  {label:<34} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>7}",
            s.p50, s.p90, s.p99, s.p999, s.max, s.count
        ),
        None => writeln!(out, "  {label:<34} {:>9}", "-"),
    }
}

/// The human table (stdout).
pub fn print_table(r: &LatencyReport) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    let c = &r.config;
    writeln!(
        out,
        "latency: {} points @ {} Hz, {} s, load {}: {} samples, {} lost",
        c["points"], c["rate_hz"], c["duration_s"], c["load"], r.samples, r.lost
    )?;
    writeln!(
        out,
        "  {:<34} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}",
        "µs", "p50", "p90", "p99", "p99.9", "max", "n"
    )?;
    row(
        &mut out,
        "END TO END (scheduled → dynamics)",
        r.end_to_end_us.as_ref(),
    )?;
    for (key, label) in ROWS.iter().filter(|(k, _)| !k.is_empty()) {
        row(&mut out, label, r.hops.get(*key))?;
    }
    row(&mut out, "kernel (in-process step)", r.kernel_us.as_ref())?;
    row(
        &mut out,
        "baseline one-way (stamps)",
        r.baseline.one_way_us.as_ref(),
    )?;
    row(
        &mut out,
        "  ping → echo (echo slept)",
        r.baseline.ping_to_echo_us.as_ref(),
    )?;
    row(
        &mut out,
        "  echo → ping (ping just waiting)",
        r.baseline.echo_to_ping_us.as_ref(),
    )?;
    row(&mut out, "baseline RTT/2", r.baseline.rtt_half_us.as_ref())?;
    let k = &r.counts;
    writeln!(
        out,
        "  clouds sent {}, in window {} ({:.1} s), with reference {}, without {}; filter lost \
         {:?} clouds; dynamics received {:?} references, lost {:?}; monitor missed {}",
        k.clouds_sent,
        k.clouds_in_window,
        k.window_s,
        k.clouds_with_reference,
        k.clouds_without_reference,
        k.clouds_lost_at_filter,
        k.references_received_by_dynamics,
        k.references_lost_by_dynamics,
        k.monitor_missed
    )?;
    if let Some(rec) = &r.recorder {
        rec.print(&mut out)?;
    }
    let t = &r.targets;
    let verdict = |b: Option<bool>| match b {
        Some(true) => "ok",
        Some(false) => "MISSED",
        None => "n/a",
    };
    writeln!(
        out,
        "  targets: zero loss {}; e2e p50 {:?} ≤ 2×baseline p50 + kernel p50 + 10 = {:.1?} µs {}; \
         e2e p99.9 {:?} ≤ {} µs {}",
        if t.zero_loss { "ok" } else { "MISSED" },
        r.end_to_end_us.map(|e| e.p50),
        t.p50_bound_us,
        verdict(t.p50_ok),
        r.end_to_end_us.map(|e| e.p999),
        t.p999_bound_us,
        verdict(t.p999_ok),
    )?;
    Ok(())
}
