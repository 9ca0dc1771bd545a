//! What the filter counts while it runs, and the stats document written at
//! exit (`$SEPF_STATS_DIR/<id>.<pid>.json` through
//! `sepf_node::service::write_stats_file_logged`, merged by the supervisor's
//! report).

use hdrhistogram::Histogram;
use sepf_failsafe::sensors::MultiSensorFilter;
use sepf_msgs::{ReferenceStatus, OPERATOR_COMMAND, SENSOR_POINTS, VEHICLE_STATE};
use sepf_node::SeqStats;
use serde_json::{json, Map, Value};

/// Every status, in the contract's numeric order (index = raw value).
pub const STATUSES: [ReferenceStatus; 8] = [
    ReferenceStatus::Ok,
    ReferenceStatus::NoCloud,
    ReferenceStatus::StaleCloud,
    ReferenceStatus::NoCommand,
    ReferenceStatus::InvalidInput,
    ReferenceStatus::NoState,
    ReferenceStatus::StaleState,
    ReferenceStatus::SecondProducer,
];

/// The filter's three inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// `sensor/points`.
    Cloud,
    /// `operator/command`.
    Command,
    /// `vehicle/state`.
    State,
}

impl Input {
    /// Every input, in the order the stats document lists them.
    pub const ALL: [Input; 3] = [Input::Cloud, Input::Command, Input::State];

    /// The input's topic (its iceoryx2 service name).
    pub const fn topic(self) -> &'static str {
        match self {
            Input::Cloud => SENSOR_POINTS.service,
            Input::Command => OPERATOR_COMMAND.service,
            Input::State => VEHICLE_STATE.service,
        }
    }
}

/// One value per input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PerInput<T> {
    /// For `sensor/points`.
    pub cloud: T,
    /// For `operator/command`.
    pub command: T,
    /// For `vehicle/state`.
    pub state: T,
}

impl<T> core::ops::Index<Input> for PerInput<T> {
    type Output = T;

    fn index(&self, input: Input) -> &T {
        match input {
            Input::Cloud => &self.cloud,
            Input::Command => &self.command,
            Input::State => &self.state,
        }
    }
}

impl<T> core::ops::IndexMut<Input> for PerInput<T> {
    fn index_mut(&mut self, input: Input) -> &mut T {
        match input {
            Input::Cloud => &mut self.cloud,
            Input::Command => &mut self.command,
            Input::State => &mut self.state,
        }
    }
}

impl<T> PerInput<T> {
    /// `f` of every input's value.
    pub fn map<U>(&self, f: impl Fn(&T) -> U) -> PerInput<U> {
        PerInput {
            cloud: f(&self.cloud),
            command: f(&self.command),
            state: f(&self.state),
        }
    }
}

/// Counters of one run.
#[derive(Debug, Clone)]
pub struct FilterStats {
    /// References sent.
    pub references_published: u64,
    /// References that failed to publish (loan/send/notify).
    pub publish_errors: u64,
    /// References sent per status (index = raw status).
    pub statuses: [u64; STATUSES.len()],
    /// Samples already older than their timeout on arrival, per input.
    pub stale_stamps: PerInput<u64>,
    /// Samples stamped more than 50 ms ahead of their arrival, per input.
    pub future_stamps: PerInput<u64>,
    /// Clouds with no points (valid: nothing in range).
    pub empty_clouds: u64,
    /// Clouds longer than `--max-points`.
    pub clouds_truncated: u64,
    /// Points beyond `--max-points`, summed over the stepped clouds.
    pub points_truncated: u64,
    /// Non-finite points skipped, summed over the stepped clouds.
    pub points_nonfinite: u64,
    /// Clouds whose header `num_points` differs from the slice length.
    pub header_mismatch: u64,
    /// Clouds in a frame other than body FLU (refused: `InvalidInput`).
    pub unknown_frame: u64,
    /// Step durations, ns.
    pub compute_ns: Histogram<u64>,
}

impl Default for FilterStats {
    fn default() -> Self {
        Self::new()
    }
}

impl FilterStats {
    /// All zero.
    pub fn new() -> Self {
        Self {
            references_published: 0,
            publish_errors: 0,
            statuses: [0; STATUSES.len()],
            stale_stamps: PerInput::default(),
            future_stamps: PerInput::default(),
            empty_clouds: 0,
            clouds_truncated: 0,
            points_truncated: 0,
            points_nonfinite: 0,
            header_mismatch: 0,
            unknown_frame: 0,
            // 1 ns .. 60 s at 3 significant digits; values above saturate.
            compute_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("static histogram bounds are valid"),
        }
    }

    /// Records one step's duration (no allocation: the histogram is sized
    /// up front and saturates).
    pub fn record_compute(&mut self, ns: u64) {
        self.compute_ns.saturating_record(ns.max(1));
    }

    /// Counts one published reference of `status`.
    pub fn count_status(&mut self, status: ReferenceStatus) {
        self.statuses[status as usize] += 1;
    }

    /// Step-duration percentiles in µs: count, p50, p90, p99, p999, max, mean.
    pub fn compute_us_json(&self) -> Value {
        let h = &self.compute_ns;
        let us = |ns: u64| ns as f64 / 1000.0;
        if h.is_empty() {
            return json!({"count": 0});
        }
        json!({
            "count": h.len(),
            "p50": us(h.value_at_quantile(0.50)),
            "p90": us(h.value_at_quantile(0.90)),
            "p99": us(h.value_at_quantile(0.99)),
            "p999": us(h.value_at_quantile(0.999)),
            "max": us(h.max()),
            "mean": h.mean() / 1000.0,
        })
    }

    /// The statuses as `{"ok": n, "no-cloud": n, ...}` (all present).
    pub fn statuses_json(&self) -> Value {
        let map: Map<String, Value> = STATUSES
            .iter()
            .map(|s| (s.as_str().to_string(), json!(self.statuses[*s as usize])))
            .collect();
        Value::Object(map)
    }
}

fn per_topic(values: PerInput<u64>) -> Value {
    Value::Object(
        Input::ALL
            .iter()
            .map(|i| (i.topic().to_string(), json!(values[*i])))
            .collect(),
    )
}

/// The stats document: `{"id", "pid", "received", "lost", ...}` with the
/// per-topic maps keyed by service name. `seq` holds the subscribers'
/// counters; `extra` is merged in last (config).
pub fn stats_json(id: &str, seq: PerInput<SeqStats>, stats: &FilterStats, extra: Value) -> Value {
    let mut doc = json!({
        "id": id,
        "pid": std::process::id(),
        "received": per_topic(seq.map(|s| s.received)),
        "lost": per_topic(seq.map(|s| s.lost)),
        "restarts": per_topic(seq.map(|s| s.restarts)),
        "out_of_order": per_topic(seq.map(|s| s.out_of_order)),
        "references_published": stats.references_published,
        "publish_errors": stats.publish_errors,
        "statuses": stats.statuses_json(),
        "stale_stamps": per_topic(stats.stale_stamps),
        "future_stamps": per_topic(stats.future_stamps),
        "empty_clouds": stats.empty_clouds,
        "clouds_truncated": stats.clouds_truncated,
        "points_truncated": stats.points_truncated,
        "points_nonfinite": stats.points_nonfinite,
        "header_mismatch": stats.header_mismatch,
        "unknown_frame": stats.unknown_frame,
        "compute_us": stats.compute_us_json(),
    });
    if let (Value::Object(doc), Value::Object(extra)) = (&mut doc, extra) {
        doc.extend(extra);
    }
    doc
}

/// The `sensor/points` counters summed over the sensors (each sensor's
/// `seq` counted against its own).
pub fn sensors_seq_total(m: &MultiSensorFilter) -> SeqStats {
    m.sensors().iter().fold(SeqStats::default(), |mut t, s| {
        t.received += s.counters.received;
        t.lost += s.counters.lost;
        t.restarts += s.counters.restarts;
        t.out_of_order += s.counters.out_of_order;
        t
    })
}

/// Per-sensor counters: `[{"id", "declared", "coverage", "received", ...}]`,
/// declared sensors first, then in order of arrival.
pub fn sensors_json(m: &MultiSensorFilter) -> Value {
    let sensors: Vec<Value> = m
        .sensors()
        .iter()
        .map(|s| {
            let c = &s.counters;
            json!({
                "id": s.id,
                "declared": s.declared,
                "coverage": s.coverage.map(|c| json!({
                    "az_deg": [c.az_min_deg, c.az_max_deg],
                    "el_deg": [c.el_min_deg, c.el_max_deg],
                    "range_m": [c.range_min_m, c.range_max_m.min(f32::MAX)],
                    "mount_position_m": c.mount.position_m,
                    "mount_rpy_deg": [c.mount.roll_deg, c.mount.pitch_deg, c.mount.yaw_deg],
                })),
                "received": c.received,
                "lost": c.lost,
                "restarts": c.restarts,
                "out_of_order": c.out_of_order,
                "stale_stamps": c.stale_stamps,
                "future_stamps": c.future_stamps,
                "body_box_points": c.body_box_points,
                "stray_points": c.stray_points,
                "stray_unchecked": c.stray_unchecked,
                "points_truncated": c.points_truncated,
            })
        })
        .collect();
    json!({
        "uncovered_policy": m.uncovered_policy().to_string(),
        "no_slot_clouds": m.no_slot_clouds,
        "per_sensor": sensors,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn document_has_the_agreed_fields() {
        let mut s = FilterStats::new();
        s.count_status(ReferenceStatus::StaleCloud);
        s.record_compute(12_345);
        s.record_compute(0);
        s.stale_stamps[Input::Cloud] = 2;
        let seq = PerInput {
            cloud: SeqStats {
                received: 10,
                lost: 1,
                ..Default::default()
            },
            ..Default::default()
        };
        let doc = stats_json("filter", seq, &s, json!({"max_points": 5}));
        assert_eq!(doc["id"], "filter");
        assert_eq!(doc["received"]["sensor/points"], 10);
        assert_eq!(doc["lost"]["sensor/points"], 1);
        assert_eq!(doc["lost"]["vehicle/state"], 0);
        assert_eq!(doc["statuses"]["stale-cloud"], 1);
        assert_eq!(doc["statuses"]["ok"], 0);
        assert_eq!(doc["stale_stamps"]["sensor/points"], 2);
        assert_eq!(doc["compute_us"]["count"], 2);
        let max = doc["compute_us"]["max"].as_f64().unwrap();
        assert!((12.3..12.4).contains(&max), "{max}");
        assert_eq!(doc["max_points"], 5);
    }

    #[test]
    fn sensor_counters_are_listed_per_sensor_and_summed_for_the_topic() {
        use sepf_failsafe::filter::{CloudInfo, Timeouts};
        use sepf_failsafe::sensors::SensorsConfig;
        let filter = sepf::Filter::new(sepf::Params::default()).unwrap();
        let mut m =
            MultiSensorFilter::new(filter, Timeouts::default(), 100, &SensorsConfig::default())
                .unwrap();
        let info = |seq| CloudInfo {
            seq,
            stamp_taken_ns: 1_000_000_000,
            stamp_published_ns: 1_000_000_000,
            received_ns: 1_000_000_000,
            len: 0,
            frame: 0,
        };
        for (id, seq) in [(3, 0), (4, 0), (3, 1), (4, 3)] {
            m.receive(id, info(seq), &[]);
        }
        let total = sensors_seq_total(&m);
        assert_eq!((total.received, total.lost, total.restarts), (4, 2, 0));
        let doc = sensors_json(&m);
        assert_eq!(doc["uncovered_policy"], "block");
        let per = doc["per_sensor"].as_array().unwrap();
        assert_eq!(
            (per[0]["id"].as_u64(), per[0]["lost"].as_u64()),
            (Some(3), Some(0))
        );
        assert_eq!(
            (per[1]["id"].as_u64(), per[1]["lost"].as_u64()),
            (Some(4), Some(2))
        );
        assert_eq!(per[1]["declared"], false);
        assert!(per[1]["coverage"].is_null());
    }
}
