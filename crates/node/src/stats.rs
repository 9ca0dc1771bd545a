//! The stats file every service writes at a clean exit, and the latency
//! summaries in it.
//!
//! `$SEPF_STATS_DIR/<id>.<pid>.json`: the supervisor (and tests) read it after
//! the process ended, so it is written once, atomically (a temporary file in
//! the same directory, then `rename`), never half.

use std::io::Write;
use std::path::{Path, PathBuf};

use hdrhistogram::Histogram;
use serde_json::{json, Value};

/// Largest latency a histogram records, µs (60 s); larger values saturate.
/// Three significant digits: 0.1 % resolution at every magnitude.
pub const HISTOGRAM_MAX_US: u64 = 60_000_000;

/// A histogram of microseconds, 1 µs .. [`HISTOGRAM_MAX_US`], 3 digits.
pub fn latency_histogram() -> Histogram<u64> {
    // The bounds are constants that hdrhistogram accepts (low ≥ 1,
    // high ≥ 2 low, 3 significant digits).
    Histogram::new_with_bounds(1, HISTOGRAM_MAX_US, 3).expect("constant histogram bounds are valid")
}

/// Records `ns` nanoseconds as whole microseconds (saturating at the top).
pub fn record_ns(histogram: &mut Histogram<u64>, ns: u64) {
    histogram.saturating_record(ns / 1_000);
}

/// `{"p50", "p90", "p99", "p999", "max", "count"}` in µs; the percentiles and
/// max are `null` when nothing was recorded (0 would look like a measurement).
pub fn summary(histogram: &Histogram<u64>) -> Value {
    let count = histogram.len();
    if count == 0 {
        return json!({"p50": null, "p90": null, "p99": null, "p999": null, "max": null, "count": 0});
    }
    json!({
        "p50": histogram.value_at_quantile(0.50),
        "p90": histogram.value_at_quantile(0.90),
        "p99": histogram.value_at_quantile(0.99),
        "p999": histogram.value_at_quantile(0.999),
        "max": histogram.max(),
        "count": count,
    })
}

/// The achieved rate of a periodic event, from the first to the last
/// occurrence (so the setup time before the loop does not count).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RateMeter {
    first_ns: Option<u64>,
    last_ns: u64,
    count: u64,
}

impl RateMeter {
    /// Counts one occurrence at `now_ns` (monotonic).
    pub fn record(&mut self, now_ns: u64) {
        self.first_ns.get_or_insert(now_ns);
        self.last_ns = now_ns;
        self.count += 1;
    }

    /// Occurrences per second between the first and the last, Hz; 0 with
    /// fewer than two.
    pub fn rate_hz(&self) -> f64 {
        match self.first_ns {
            Some(first) if self.count > 1 && self.last_ns > first => {
                (self.count - 1) as f64 / ((self.last_ns - first) as f64 * 1e-9)
            }
            _ => 0.0,
        }
    }
}

/// The stats file's path for process `id` with OS pid `pid`.
pub fn stats_path(dir: &Path, id: &str, pid: u32) -> PathBuf {
    dir.join(format!("{id}.{pid}.json"))
}

/// Writes `stats` (pretty JSON) to `dir/<id>.<pid>.json` atomically; returns
/// the path.
pub fn write_stats(dir: &Path, id: &str, pid: u32, stats: &Value) -> std::io::Result<PathBuf> {
    let path = stats_path(dir, id, pid);
    let tmp = dir.join(format!(".{id}.{pid}.json.tmp"));
    {
        let mut file = std::fs::File::create(&tmp)?;
        serde_json::to_writer_pretty(&mut file, stats)?;
        file.write_all(b"\n")?;
        file.sync_all()?;
    }
    std::fs::rename(&tmp, &path)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_empty_and_filled_histograms() {
        let mut h = latency_histogram();
        assert_eq!(summary(&h)["count"], 0);
        assert!(summary(&h)["p50"].is_null());
        for us in 1..=1000u64 {
            record_ns(&mut h, us * 1_000);
        }
        let s = summary(&h);
        assert_eq!(s["count"], 1000);
        let p50 = s["p50"].as_u64().unwrap();
        assert!((499..=501).contains(&p50), "{p50}");
        assert!(s["max"].as_u64().unwrap() >= 1000);
        record_ns(&mut h, u64::MAX);
        assert!(summary(&h)["max"].as_u64().unwrap() >= HISTOGRAM_MAX_US);
    }

    #[test]
    fn rate_from_first_to_last() {
        let mut r = RateMeter::default();
        assert_eq!(r.rate_hz(), 0.0);
        r.record(1_000_000_000);
        assert_eq!(r.rate_hz(), 0.0);
        for i in 1..=200u64 {
            r.record(1_000_000_000 + i * 5_000_000);
        }
        assert!((r.rate_hz() - 200.0).abs() < 1e-9, "{}", r.rate_hz());
    }

    #[test]
    fn stats_file_is_written_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_stats(dir.path(), "dyn", 42, &json!({"id": "dyn"})).unwrap();
        assert_eq!(path, dir.path().join("dyn.42.json"));
        let back: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(back["id"], "dyn");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file left");
    }
}
