//! What a recording holds and what a replay found, shared by the `sepf
//! flight` commands (`flight.rs`) and their figures (`flight_plot.rs`):
//! reading a recording (`info`, `read_recorded`) and one replayed step's
//! comparison (`StepDiff`). Both build on this module, not on each other.

use std::collections::BTreeMap;
use std::path::Path;

use glam::Vec3;
use sepf_foxglove::contract::from_bytes as decode;
use sepf_msgs::{CloudHeader, OperatorCommand, VehicleState, VelocityReference};
use serde_json::{json, Value};

/// A recording that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct FlightError {
    /// The file.
    pub file: String,
    /// What is wrong.
    pub message: String,
}

/// What one topic holds.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct TopicInfo {
    /// The schema's name (the contract type name and version).
    pub schema: String,
    /// Messages recorded.
    pub count: u64,
    /// Samples missing between recorded ones (seq gaps).
    pub seq_gaps: u64,
    /// Times a publisher's seq went back (a restart).
    pub restarts: u64,
    /// Publishers seen (by `stack/health` process; 1 for the others).
    pub publishers: usize,
    /// First and last `log_time`, ns.
    pub first_ns: u64,
    /// See `first_ns`.
    pub last_ns: u64,
    /// Largest time between two consecutive messages, ns.
    pub longest_silence_ns: u64,
    /// Contract bytes recorded.
    pub bytes: u64,
}

/// What `sepf flight info` reports.
#[derive(Debug, Default, Clone)]
pub struct FlightInfo {
    /// The file.
    pub file: String,
    /// Its size, bytes.
    pub file_bytes: u64,
    /// Per topic.
    pub topics: BTreeMap<String, TopicInfo>,
    /// Chunks read.
    pub chunks: u64,
    /// `false`: the file ends before its summary (the recorder was killed),
    /// and `cut` says where reading stopped.
    pub complete: bool,
    /// Why reading stopped early, if it did.
    pub cut: Option<String>,
    /// Metadata records: name → key → value.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Attachments: (name, contents as text when UTF-8, else its size).
    pub attachments: Vec<(String, String)>,
}

impl FlightInfo {
    /// First to last message over every topic, s.
    pub fn duration_s(&self) -> f64 {
        let first = self.topics.values().map(|t| t.first_ns).min();
        let last = self.topics.values().map(|t| t.last_ns).max();
        match (first, last) {
            (Some(f), Some(l)) if l >= f => (l - f) as f64 * 1e-9,
            _ => 0.0,
        }
    }

    /// The JSON form (`--json`).
    pub fn to_json(&self) -> Value {
        let topics: serde_json::Map<String, Value> = self
            .topics
            .iter()
            .map(|(name, t)| {
                (
                    name.clone(),
                    json!({
                        "schema": t.schema,
                        "count": t.count,
                        "seq_gaps": t.seq_gaps,
                        "restarts": t.restarts,
                        "publishers": t.publishers,
                        "longest_silence_s": t.longest_silence_ns as f64 * 1e-9,
                        "bytes": t.bytes,
                    }),
                )
            })
            .collect();
        json!({
            "file": self.file,
            "file_bytes": self.file_bytes,
            "duration_s": self.duration_s(),
            "complete": self.complete,
            "cut": self.cut,
            "chunks": self.chunks,
            "topics": topics,
            "metadata": self.metadata,
            "attachments": self.attachments.iter().map(|(name, text)| json!({"name": name, "content": text})).collect::<Vec<_>>(),
        })
    }

    /// The text form.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{}: {} bytes, {:.2} s, {} chunks, {}",
            self.file,
            self.file_bytes,
            self.duration_s(),
            self.chunks,
            match &self.cut {
                None => "complete".to_owned(),
                Some(why) => format!("cut short (recorder killed?): {why}"),
            }
        );
        let _ = writeln!(
            out,
            "{:<18} {:>8} {:>9} {:>8} {:>12}  schema",
            "topic", "count", "seq gaps", "restarts", "silence max"
        );
        for (name, t) in &self.topics {
            let _ = writeln!(
                out,
                "{:<18} {:>8} {:>9} {:>8} {:>10.3} s  {}",
                name,
                t.count,
                t.seq_gaps,
                t.restarts,
                t.longest_silence_ns as f64 * 1e-9,
                t.schema
            );
        }
        for (name, pairs) in &self.metadata {
            let _ = writeln!(out, "metadata {name}:");
            for (k, v) in pairs {
                let _ = writeln!(out, "  {k} = {v}");
            }
        }
        for (name, text) in &self.attachments {
            let _ = writeln!(out, "attachment {name}:");
            for line in text.lines() {
                let _ = writeln!(out, "  {line}");
            }
        }
        out
    }
}

/// Per publisher: the last seq seen.
#[derive(Debug, Default)]
struct SeqState {
    last: BTreeMap<Vec<u8>, u64>,
}

/// The bytes that tell a topic's publishers apart: `stack/health` carries
/// many processes (`pid` at 160, `process_id` at 168..200 of
/// `sepf.Heartbeat.v1`); every other topic has one publisher at a time.
fn publisher_key(topic: &str, data: &[u8]) -> Vec<u8> {
    if topic == sepf_msgs::STACK_HEALTH.service {
        data.get(160..200).map(<[u8]>::to_vec).unwrap_or_default()
    } else {
        Vec::new()
    }
}

/// The bytes of `path`, refused unless they start with the MCAP magic.
fn read_mcap_bytes(path: &Path) -> Result<Vec<u8>, FlightError> {
    let fail = |message: String| FlightError {
        file: path.display().to_string(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| fail(format!("cannot be read: {e}")))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(fail(
            "not an MCAP file (no MCAP magic at its start)".to_owned(),
        ));
    }
    Ok(bytes)
}

/// Reads `path` as `sepf flight info` reports it.
pub fn info(path: &Path) -> Result<FlightInfo, FlightError> {
    let fail = |message: String| FlightError {
        file: path.display().to_string(),
        message,
    };
    let bytes = read_mcap_bytes(path)?;
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let mut result = FlightInfo {
        file: path.display().to_string(),
        file_bytes: bytes.len() as u64,
        complete: true,
        ..Default::default()
    };

    // Top-level records: chunks (counted, not opened), metadata, attachments.
    let records = mcap::read::LinearReader::new_with_options(&bytes, options)
        .map_err(|e| fail(format!("not an MCAP file: {e}")))?;
    let mut saw_footer = false;
    for record in records {
        match record {
            Ok(mcap::records::Record::Chunk { .. }) => result.chunks += 1,
            Ok(mcap::records::Record::Metadata(m)) => {
                result.metadata.insert(m.name, m.metadata);
            }
            Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                let text = match std::str::from_utf8(&data) {
                    Ok(text) => text.to_owned(),
                    Err(_) => format!("<{} bytes, binary>", data.len()),
                };
                result.attachments.push((header.name, text));
            }
            Ok(mcap::records::Record::Footer(_)) => saw_footer = true,
            Ok(_) => {}
            Err(e) => {
                result.cut = Some(e.to_string());
                break;
            }
        }
    }
    if !saw_footer {
        result.complete = false;
        result.cut.get_or_insert_with(|| "no footer".to_owned());
    }

    let messages = mcap::MessageStream::new_with_options(&bytes, options)
        .map_err(|e| fail(format!("not an MCAP file: {e}")))?;
    let mut seqs: BTreeMap<String, SeqState> = BTreeMap::new();
    for message in messages {
        let Ok(message) = message else {
            // The cut the record pass already named.
            break;
        };
        let topic = message.channel.topic.clone();
        let t = result.topics.entry(topic.clone()).or_default();
        if t.count == 0 {
            t.schema = message
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            t.first_ns = message.log_time;
        } else {
            t.longest_silence_ns = t
                .longest_silence_ns
                .max(message.log_time.saturating_sub(t.last_ns));
        }
        t.count += 1;
        t.last_ns = t.last_ns.max(message.log_time);
        t.bytes += message.data.len() as u64;
        // Every contract payload (and the cloud's header) starts with seq;
        // the Foxglove channels beside them carry no seq of their own.
        if message.channel.message_encoding != sepf_recorder::channels::CONTRACT_MESSAGE_ENCODING {
            continue;
        }
        let Some(seq) = message
            .data
            .get(0..8)
            .and_then(|b| b.try_into().ok())
            .map(u64::from_le_bytes)
        else {
            continue;
        };
        let state = seqs.entry(topic.clone()).or_default();
        let key = publisher_key(&topic, &message.data);
        if let Some(&last) = state.last.get(&key) {
            if seq > last + 1 {
                t.seq_gaps += seq - last - 1;
            } else if seq <= last {
                t.restarts += 1;
            }
        }
        state.last.insert(key, seq);
        t.publishers = state.last.len();
    }
    Ok(result)
}

/// The recorded flight, decoded for a replay: every input sample by topic
/// and `seq` (each occurrence, with its `log_time`), and the references in
/// recorded order.
#[derive(Debug, Default)]
pub struct Recorded {
    /// Clouds: seq → (log_time, header, points).
    pub clouds: BTreeMap<u64, Vec<(u64, CloudHeader, Vec<Vec3>)>>,
    /// Commands: seq → (log_time, command).
    pub commands: BTreeMap<u64, Vec<(u64, OperatorCommand)>>,
    /// States: seq → (log_time, state).
    pub states: BTreeMap<u64, Vec<(u64, VehicleState)>>,
    /// References: (log_time, reference), in recorded order.
    pub references: Vec<(u64, VelocityReference)>,
}

/// The cloud of a `sensor/points` message: its header and points.
fn decode_cloud(data: &[u8]) -> Option<(CloudHeader, Vec<Vec3>)> {
    let (header, body) = sepf_foxglove::contract::split_cloud(data)?;
    let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    let points = body
        .chunks_exact(12)
        .map(|p| Vec3::new(f(&p[0..4]), f(&p[4..8]), f(&p[8..12])))
        .collect();
    Some((header, points))
}

/// Reads every sample of `path` (up to the cut of a killed recording).
pub fn read_recorded(path: &Path) -> Result<Recorded, FlightError> {
    let fail = |message: String| FlightError {
        file: path.display().to_string(),
        message,
    };
    let bytes = read_mcap_bytes(path)?;
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let messages = mcap::MessageStream::new_with_options(&bytes, options)
        .map_err(|e| fail(format!("not an MCAP file: {e}")))?;
    let mut rec = Recorded::default();
    for message in messages {
        let Ok(message) = message else { break };
        let t = message.log_time;
        let bad = || {
            fail(format!(
                "{} message at log_time {t}: not the contract's size",
                message.channel.topic
            ))
        };
        match message.channel.topic.as_str() {
            "sensor/points" => {
                let (h, points) = decode_cloud(&message.data).ok_or_else(bad)?;
                rec.clouds.entry(h.seq).or_default().push((t, h, points));
            }
            "operator/command" => {
                let c: OperatorCommand = decode(&message.data).ok_or_else(bad)?;
                rec.commands.entry(c.seq).or_default().push((t, c));
            }
            "vehicle/state" => {
                let s: VehicleState = decode(&message.data).ok_or_else(bad)?;
                rec.states.entry(s.seq).or_default().push((t, s));
            }
            "filter/reference" => {
                let r: VelocityReference = decode(&message.data).ok_or_else(bad)?;
                rec.references.push((t, r));
            }
            _ => {}
        }
    }
    Ok(rec)
}

/// How one replayed step compares with the recorded reference.
#[derive(Debug, Clone, PartialEq)]
pub struct StepDiff {
    /// The recorded reference's seq.
    pub seq: u64,
    /// Its `stamp_taken_ns` (the step's clock), ns.
    pub t_ns: u64,
    /// An input the reference names is not in the recording: the step was
    /// not replayed.
    pub missing: Option<&'static str>,
    /// Every output field equal, bit for bit (all but `seq`, the stamps
    /// the publisher sets and `compute_ns`).
    pub identical: bool,
    /// Recorded and replayed `v_ref`, m/s.
    pub v_ref: [[f32; 3]; 2],
    /// Recorded and replayed status.
    pub status: [u32; 2],
    /// Recorded and replayed nearest distance, m.
    pub nearest_m: [f32; 2],
    /// Recorded and replayed collision-avoidance vector `v_ca`, m/s.
    pub v_ca: [[f32; 3]; 2],
    /// The output fields that differ (contract names), empty when identical.
    pub differing_fields: Vec<&'static str>,
}

/// `|v|` of a 3-vector.
fn norm(v: [f32; 3]) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

impl StepDiff {
    /// The step of `recorded`, not replayed yet (the replayed sides NaN).
    pub(crate) fn recorded(recorded: &VelocityReference) -> Self {
        Self {
            seq: recorded.seq,
            t_ns: recorded.stamp_taken_ns,
            missing: None,
            identical: false,
            v_ref: [recorded.v_ref, [f32::NAN; 3]],
            status: [recorded.status, u32::MAX],
            nearest_m: [recorded.nearest_distance_m, f32::NAN],
            v_ca: [recorded.v_ca, [f32::NAN; 3]],
            differing_fields: Vec::new(),
        }
    }

    /// Fills the replayed side from `replayed`, whose outputs
    /// `differing_fields` differ from the recorded ones.
    pub(crate) fn replayed(
        &mut self,
        replayed: &VelocityReference,
        differing_fields: Vec<&'static str>,
    ) {
        self.identical = differing_fields.is_empty();
        self.differing_fields = differing_fields;
        self.v_ref[1] = replayed.v_ref;
        self.status[1] = replayed.status;
        self.nearest_m[1] = replayed.nearest_distance_m;
        self.v_ca[1] = replayed.v_ca;
    }

    /// Seconds since `t0_ns` (the first step's clock).
    pub fn t_s(&self, t0_ns: u64) -> f64 {
        (self.t_ns as i128 - t0_ns as i128) as f64 * 1e-9
    }

    /// Recorded and replayed speed `|v_ref|`, m/s (NaN: not replayed).
    pub fn speed(&self) -> [f32; 2] {
        self.v_ref.map(norm)
    }

    /// Recorded and replayed braking `|v_ca|`, m/s (NaN: not replayed).
    pub fn braking(&self) -> [f32; 2] {
        self.v_ca.map(norm)
    }

    /// `|v_ref replayed − v_ref recorded|`, m/s (NaN: not replayed).
    pub fn v_ref_diff(&self) -> f32 {
        let [a, b] = self.v_ref;
        norm([b[0] - a[0], b[1] - a[1], b[2] - a[2]])
    }
}

/// The outputs that must match bit for bit, by name.
fn outputs(r: &VelocityReference) -> Vec<(&'static str, u32)> {
    let mut v: Vec<(&'static str, u32)> = Vec::with_capacity(32);
    for (name, vec) in [("v_ref", r.v_ref), ("v_ca", r.v_ca), ("v_in", r.v_in)] {
        v.extend(vec.map(|x| (name, x.to_bits())));
    }
    v.extend(
        [
            ("yaw_rate", r.yaw_rate),
            ("nearest_distance_m", r.nearest_distance_m),
            ("limiting_strength", r.limiting_strength),
            ("d_min_m", r.d_min_m),
        ]
        .map(|(n, x)| (n, x.to_bits())),
    );
    v.extend(
        r.limiting_direction
            .map(|x| ("limiting_direction", x.to_bits())),
    );
    v.extend([
        ("status", r.status),
        ("flags", r.flags),
        ("points_used", r.points_used),
        ("points_skipped", r.points_skipped),
        ("skipped_nonfinite", r.skipped_nonfinite),
        ("skipped_far", r.skipped_far),
        ("skipped_origin", r.skipped_origin),
        ("points_active", r.points_active),
        ("points_truncated", r.points_truncated),
        ("limiting_sepf", r.limiting_sepf),
    ]);
    v
}

/// The names of the outputs of `a` and `b` that differ, in contract order.
pub(crate) fn differing_outputs(a: &VelocityReference, b: &VelocityReference) -> Vec<&'static str> {
    let mut names: Vec<&'static str> = outputs(a)
        .into_iter()
        .zip(outputs(b))
        .filter(|(x, y)| x.1 != y.1)
        .map(|(x, _)| x.0)
        .collect();
    names.dedup();
    names
}
