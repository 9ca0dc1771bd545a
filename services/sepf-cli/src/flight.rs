//! `sepf flight ...`: recordings made by `sepf-recorder` (MCAP, one channel
//! per contract topic, messages = the samples' contract bytes).
//!
//! `sepf flight info FILE.mcap`: topics, counts, duration, gaps and the
//! parameters used. The file is read from the start, record by record, as
//! any MCAP reader reads a file without a summary, so a recording whose
//! recorder was killed is read up to its last finished chunk, and said to be
//! cut.
//!
//! Gaps are `seq` gaps per publisher (the contract's `seq`: +1 per sample
//! from 0, back to 0 at a restart), the samples the recorder never received;
//! `stack/health` has one publisher per process, told apart by the
//! heartbeat's `process_id` and `pid`. The longest silence is the largest
//! time between two recorded samples of a topic (their `log_time`).
//!
//! Parameters: the filter does not publish its parameters on a topic, so
//! the recorder keeps what the stack file gives it: its `--meta KEY=VALUE`
//! pairs (the `sepf.recording` metadata record, e.g.
//! `filter.scenario=builtin:demo_room`) and the files it was given with
//! `--attach` (e.g. the filter's `--params` file) as attachments.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Subcommand;
use glam::Vec3;
use sepf_msgs::{
    CloudHeader, OperatorCommand, ReferenceStatus, VehicleState, VelocityReference, NO_SEQ,
};
use serde_json::{json, Value};

/// `sepf flight ...`
#[derive(Debug, Subcommand)]
pub enum FlightCmd {
    /// Topics, counts, duration, gaps and parameters of a recording.
    Info {
        /// The MCAP file (written by sepf-recorder).
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Re-runs the recorded references through the filter's own step and
    /// fail-safe rules, on the recorded inputs and clock, and compares.
    ///
    /// With the recorded parameters every reference must come out bit for
    /// bit as recorded (exit 1 otherwise); with `--params` laid over them,
    /// it reports where and how much the references differ.
    Replay {
        /// The MCAP file (written by sepf-recorder).
        file: PathBuf,
        /// TOML parameters laid over the recorded ones (names as in docs/specification.md).
        #[arg(long, value_name = "P.toml")]
        params: Option<PathBuf>,
        /// Write every step and the sum as JSON here.
        #[arg(long, value_name = "OUT")]
        json: Option<PathBuf>,
        /// Aggregation rule for the re-run, over the recorded parameters
        /// and `--params`: axial, extremal, sum or mean.
        #[arg(long, value_name = "RULE", value_parser = parse_aggregate)]
        aggregate: Option<sepf::Aggregate>,
        /// Write SVG figures of recorded vs re-run over time (speed, v_ref
        /// per axis, braking |v_ca|, nearest distance, |Δv_ref|) and
        /// summary.txt into this directory (made if missing).
        #[arg(long, value_name = "DIR")]
        plot: Option<PathBuf>,
    },
    /// Pictures of a recording: the path with the clouds in the world
    /// frame, speed and clearance, v_in against v_ref, the filter's status,
    /// latency, and an index.html showing them with the `flight info`.
    Report {
        /// The MCAP file (written by sepf-recorder).
        file: PathBuf,
        /// Directory for index.html and the SVGs (made if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
}

/// `--aggregate`: one of the rule names of [`sepf::Aggregate`].
fn parse_aggregate(s: &str) -> Result<sepf::Aggregate, String> {
    s.parse()
}

/// Runs a `sepf flight` command.
pub fn run(cmd: FlightCmd) -> ExitCode {
    match cmd {
        FlightCmd::Info { file, json } => match info(&file) {
            Ok(info) => {
                if json {
                    println!(
                        "{}",
                        serde_json::to_string_pretty(&info.to_json()).expect("serialises")
                    );
                } else {
                    print!("{}", info.to_text());
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("sepf flight info: error: {e}");
                ExitCode::from(2)
            }
        },
        FlightCmd::Replay {
            file,
            params,
            json,
            aggregate,
            plot,
        } => {
            let opts = ReplayOptions {
                params: params.as_deref(),
                json_out: json.as_deref(),
                aggregate,
                plot: plot.as_deref(),
            };
            match run_replay(&file, &opts) {
                Ok(code) => code,
                Err(e) => {
                    eprintln!("sepf flight replay: error: {e}");
                    ExitCode::from(2)
                }
            }
        }
        FlightCmd::Report { file, out } => match crate::flight_plot::report(&file, &out) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("sepf flight report: error: {e}");
                ExitCode::from(2)
            }
        },
    }
}

/// What `sepf flight replay` was asked for besides the file.
struct ReplayOptions<'a> {
    params: Option<&'a Path>,
    json_out: Option<&'a Path>,
    aggregate: Option<sepf::Aggregate>,
    plot: Option<&'a Path>,
}

/// `sepf flight replay`: prints the sum (and the first differing steps);
/// exit 1 when the recorded parameters do not reproduce a reference.
fn run_replay(file: &Path, opts: &ReplayOptions<'_>) -> Result<ExitCode, String> {
    let ReplayOptions {
        params,
        json_out,
        aggregate,
        plot,
    } = *opts;
    let info = info(file).map_err(|e| e.to_string())?;
    let scratch = tempfile_dir()?;
    let config = recorded_config(&info, params, &scratch);
    let _ = std::fs::remove_dir_all(&scratch);
    let mut config = config?;
    if let Some(rule) = aggregate {
        config.params.aggregate = rule;
        config
            .params_source
            .push_str(&format!(", --aggregate {rule}"));
    }
    let recorded = read_recorded(file).map_err(|e| e.to_string())?;
    let steps = replay(&recorded, &config)?;
    let summary = replay_summary(&steps);
    let mut over = Vec::new();
    if let Some(p) = params {
        over.push(p.display().to_string());
    }
    if let Some(rule) = aggregate {
        over.push(format!("--aggregate {rule}"));
    }
    let params_used = if over.is_empty() {
        "the recorded parameters".to_owned()
    } else {
        format!(
            "the recorded parameters with {} over them",
            over.join(" and ")
        )
    };
    println!(
        "{}: {} references replayed with {params_used} ({})",
        file.display(),
        steps.len(),
        config.params_source
    );
    for s in steps
        .iter()
        .filter(|s| s.missing.is_none() && !s.identical)
        .take(10)
    {
        println!(
            "  reference seq {} at t={} ns: v_ref {:?} -> {:?}, status {} -> {}, nearest {} -> {} m (differ: {})",
            s.seq, s.t_ns, s.v_ref[0], s.v_ref[1], s.status[0], s.status[1], s.nearest_m[0], s.nearest_m[1],
            s.differing_fields.join(", ")
        );
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&summary).expect("serialises")
    );
    if let Some(dir) = plot {
        let written = crate::flight_plot::replay_figures(file, &steps, &summary, dir)?;
        for path in written {
            eprintln!("wrote {}", path.display());
        }
    }
    if let Some(out) = json_out {
        let t0 = steps.first().map_or(0, |s| s.t_ns);
        let rows: Vec<Value> = steps
            .iter()
            .map(|s| {
                json!({"seq": s.seq, "t_ns": s.t_ns, "t_s": s.t_s(t0), "missing": s.missing,
                       "identical": s.identical, "differing_fields": s.differing_fields, "v_ref": s.v_ref, "v_ca": s.v_ca,
                       "status": s.status, "nearest_m": s.nearest_m,
                       "speed_mps": s.speed(), "braking_mps": s.braking(),
                       "diff": {"v_ref_mps": s.v_ref_diff(), "speed_mps": s.speed()[1] - s.speed()[0],
                                "braking_mps": s.braking()[1] - s.braking()[0],
                                "nearest_m": s.nearest_m[1] - s.nearest_m[0]}})
            })
            .collect();
        let doc = json!({"file": file.display().to_string(), "params": config.params,
                         "params_source": config.params_source, "summary": summary, "steps": rows});
        std::fs::write(out, serde_json::to_string_pretty(&doc).expect("serialises"))
            .map_err(|e| format!("--json {}: {e}", out.display()))?;
    }
    let differing = summary["differing"].as_u64().unwrap_or(0);
    Ok(
        if params.is_none() && aggregate.is_none() && differing > 0 {
            eprintln!("sepf flight replay: {differing} references not reproduced bit for bit with the recorded parameters");
            ExitCode::from(1)
        } else {
            ExitCode::SUCCESS
        },
    )
}

/// A private scratch directory for the recorded parameter file.
fn tempfile_dir() -> Result<PathBuf, String> {
    let dir = std::env::temp_dir().join(format!("sepf-flight-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    Ok(dir)
}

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

use sepf_foxglove::contract::from_bytes as decode;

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

/// Of the samples with one `seq` (several after a publisher restart), the
/// one recorded last before `at_ns` (else the first after it).
fn occurrence<T>(list: Option<&Vec<T>>, log_time: impl Fn(&T) -> u64, at_ns: u64) -> Option<&T> {
    let list = list?;
    list.iter()
        .filter(|x| log_time(x) <= at_ns)
        .max_by_key(|x| log_time(x))
        .or_else(|| list.first())
}

/// The input a reference names by `seq` (`NO_SEQ`: it named none, `Ok(None)`),
/// as recorded at or before `at_ns` ([`occurrence`]); `Err` when the
/// recording does not hold it.
fn named<T>(
    seq: u64,
    recorded: &BTreeMap<u64, Vec<T>>,
    log_time: impl Fn(&T) -> u64,
    at_ns: u64,
) -> Result<Option<&T>, ()> {
    if seq == NO_SEQ {
        return Ok(None);
    }
    occurrence(recorded.get(&seq), log_time, at_ns)
        .map(Some)
        .ok_or(())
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
fn differing_outputs(a: &VelocityReference, b: &VelocityReference) -> Vec<&'static str> {
    let mut names: Vec<&'static str> = outputs(a)
        .into_iter()
        .zip(outputs(b))
        .filter(|(x, y)| x.1 != y.1)
        .map(|(x, _)| x.0)
        .collect();
    names.dedup();
    names
}

/// Feeds every recorded reference's inputs (the cloud, command and state it
/// names by seq, the cloud's receive time as the reference says it, the
/// others' as recorded) through the filter's own fail-safe layer
/// ([`MultiSensorFilter`](sepf_failsafe::sensors::MultiSensorFilter), with
/// the recorded configuration's sensors, body box and stray debounce) at
/// the reference's own instant, and compares. A named cloud is received
/// once, when the first reference naming it comes, after the recorded
/// clouds of its sensor since the last named one (the live filter takes
/// every queued cloud, and its stray debounce compares each with the
/// previous one it received). Before a sensor's first named cloud, the
/// recording cannot say whether the live filter took the cloud before it
/// (one published while the filter was starting): both histories are run
/// and the one the recorded reference agrees with is kept. A cloud the live
/// filter lost is still fed,
/// and the other sensors' clouds of a multi-sensor recording are not: such
/// steps may differ.
pub fn replay(
    rec: &Recorded,
    config: &sepf_filter_service::FilterConfig,
) -> Result<Vec<StepDiff>, String> {
    use sepf_failsafe::filter::{CloudInfo, Timed};
    use sepf_failsafe::sensors::MultiSensorFilter;
    let filter = sepf::Filter::new(config.params).map_err(|e| e.to_string())?;
    let mut core =
        MultiSensorFilter::new(filter, config.timeouts, config.max_points, &config.sensors)?;
    // (sensor id, seq) of the last cloud fed.
    let mut fed: Option<(u32, u64)> = None;
    // Sensors whose first named cloud was fed.
    let mut started = std::collections::BTreeSet::new();
    let info_of = |h: &sepf_msgs::CloudHeader, received_ns: u64, len: usize| CloudInfo {
        seq: h.seq,
        stamp_taken_ns: h.stamp_taken_ns,
        stamp_published_ns: h.stamp_published_ns,
        received_ns,
        len,
        frame: h.frame,
    };
    let mut steps = Vec::with_capacity(rec.references.len());
    for (log_time, recorded) in &rec.references {
        let mut step = StepDiff {
            seq: recorded.seq,
            t_ns: recorded.stamp_taken_ns,
            missing: None,
            identical: false,
            v_ref: [recorded.v_ref, [f32::NAN; 3]],
            status: [recorded.status, u32::MAX],
            nearest_m: [recorded.nearest_distance_m, f32::NAN],
            v_ca: [recorded.v_ca, [f32::NAN; 3]],
            differing_fields: Vec::new(),
        };
        let cloud = named(recorded.cloud_seq, &rec.clouds, |c| c.0, *log_time);
        let command = named(recorded.command_seq, &rec.commands, |c| c.0, *log_time);
        let state = named(recorded.state_seq, &rec.states, |s| s.0, *log_time);
        // The first input (in this order) the recording lacks marks the step.
        let missing = [
            (cloud.is_err(), "sensor/points"),
            (command.is_err(), "operator/command"),
            (state.is_err(), "vehicle/state"),
        ]
        .into_iter()
        .find_map(|(lacking, topic)| lacking.then_some(topic));
        let (Ok(cloud), Ok(command), Ok(state)) = (cloud, command, state) else {
            step.missing = missing;
            steps.push(step);
            continue;
        };
        // A second history, tried once per sensor (below).
        let mut alternative: Option<MultiSensorFilter> = None;
        if let Some((_, h, points)) = cloud {
            if fed != Some((h.sensor_id, h.seq)) {
                // The filter takes every queued cloud, so the ones recorded
                // between the last named cloud of this sensor and this one
                // went through its stray debounce too (as its previous
                // frames), unless the filter lost them.
                if let Some((_, last)) = fed.filter(|(id, _)| *id == h.sensor_id) {
                    for list in rec.clouds.range(last + 1..h.seq).map(|(_, l)| l) {
                        let Some((t, hh, pp)) = occurrence(Some(list), |c| c.0, *log_time) else {
                            continue;
                        };
                        if hh.sensor_id != h.sensor_id {
                            continue;
                        }
                        core.receive(hh.sensor_id, info_of(hh, *t, pp.len()), pp);
                    }
                } else if started.insert(h.sensor_id) {
                    // This sensor's first named cloud. Whether the live
                    // filter also took the cloud before it (published while
                    // the filter was starting: taken or not, no reference
                    // names it) the recording cannot say, and the stray
                    // debounce compares each cloud with the one before. Both
                    // histories are run; the one the recorded reference
                    // agrees with is kept.
                    let before = h
                        .seq
                        .checked_sub(1)
                        .and_then(|seq| occurrence(rec.clouds.get(&seq), |c| c.0, *log_time))
                        .filter(|(_, hh, _)| hh.sensor_id == h.sensor_id);
                    if let Some((t, hh, pp)) = before {
                        let mut alt = core.clone();
                        alt.receive(hh.sensor_id, info_of(hh, *t, pp.len()), pp);
                        alternative = Some(alt);
                    }
                }
                let info = info_of(h, recorded.cloud_received_ns, points.len());
                core.receive(h.sensor_id, info, points);
                if let Some(alt) = alternative.as_mut() {
                    alt.receive(h.sensor_id, info, points);
                }
                fed = Some((h.sensor_id, h.seq));
            }
        }
        for core in std::iter::once(&mut core).chain(alternative.as_mut()) {
            if let Some(&(t, msg)) = command {
                core.set_command(Timed {
                    msg,
                    received_ns: t,
                });
            }
            if let Some(&(t, msg)) = state {
                core.set_state(Timed {
                    msg,
                    received_ns: t,
                });
            }
        }
        let mut replayed = core.compute(recorded.stamp_taken_ns).computed.reference;
        step.differing_fields = differing_outputs(recorded, &replayed);
        if let Some(mut alt) = alternative.filter(|_| !step.differing_fields.is_empty()) {
            let other = alt.compute(recorded.stamp_taken_ns).computed.reference;
            let other_fields = differing_outputs(recorded, &other);
            if other_fields.is_empty() {
                core = alt;
                replayed = other;
                step.differing_fields = other_fields;
            }
        }
        step.identical = step.differing_fields.is_empty();
        step.v_ref[1] = replayed.v_ref;
        step.status[1] = replayed.status;
        step.nearest_m[1] = replayed.nearest_distance_m;
        step.v_ca[1] = replayed.v_ca;
        steps.push(step);
    }
    Ok(steps)
}

/// The filter configuration of the recording: the filter's own flags
/// rebuilt from the `sepf.recording` metadata (`filter.scenario`,
/// `filter.aggregate`) and the attachment named by `filter.params`, then
/// `extra` laid over the parameters.
pub fn recorded_config(
    info: &FlightInfo,
    extra: Option<&Path>,
    scratch: &Path,
) -> Result<sepf_filter_service::FilterConfig, String> {
    use clap::Parser;
    let meta = info.metadata.get(sepf_recorder::RECORDING_METADATA);
    let get = |k: &str| meta.and_then(|m| m.get(k)).cloned();
    let mut argv = vec!["sepf-filter".to_owned(), "--domain".into(), "replay".into()];
    if let Some(s) = get("filter.scenario") {
        argv.extend(["--scenario".into(), s]);
    }
    if let Some(a) = get("filter.aggregate") {
        argv.extend(["--aggregate".into(), a]);
    }
    if let Some(name) = get("filter.params") {
        let text = info
            .attachments
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.clone())
            .ok_or_else(|| format!("filter.params names {name:?}, which is not attached"))?;
        let file = scratch.join("recorded-params.toml");
        std::fs::write(&file, text).map_err(|e| format!("{}: {e}", file.display()))?;
        argv.extend(["--params".into(), file.display().to_string()]);
    }
    let args = sepf_filter_service::Args::try_parse_from(&argv).map_err(|e| e.to_string())?;
    let mut config = args.resolve().map_err(|e| e.to_string())?;
    if let Some(path) = extra {
        config.params = sepf_filter_service::params::overlay_params_file(&config.params, path)
            .map_err(|e| e.to_string())?;
    }
    Ok(config)
}

/// The mean and largest of `values` (`{"max": 0, "mean": 0}` for none).
fn max_mean(values: impl Iterator<Item = f32>) -> Value {
    let (mut max, mut sum, mut n) = (0.0f32, 0.0f32, 0usize);
    for v in values.filter(|v| v.is_finite()) {
        max = max.max(v);
        sum += v;
        n += 1;
    }
    json!({"max": max, "mean": if n == 0 { 0.0 } else { sum / n as f32 }})
}

/// How many of the largest `|Δv_ref|` steps the summary lists.
pub const LARGEST_DIFFS: usize = 5;

/// The sum of a replay: how many steps were identical, how far the others
/// moved (`v_ref`, speed `|v_ref|`, braking `|v_ca|`, nearest distance:
/// max and mean of the absolute differences), and when: the span of the
/// differing steps and the steps of the largest `|Δv_ref|`, in seconds
/// since the first reference (`t_s`).
pub fn replay_summary(steps: &[StepDiff]) -> Value {
    let t0 = steps.first().map_or(0, |s| s.t_ns);
    let replayed: Vec<&StepDiff> = steps.iter().filter(|s| s.missing.is_none()).collect();
    let identical = replayed.iter().filter(|s| s.identical).count();
    let braking = |status: u32| ReferenceStatus::try_from(status).is_ok_and(|s| s.is_braking());
    let differing: Vec<&&StepDiff> = replayed.iter().filter(|s| !s.identical).collect();
    let mut largest: Vec<&&StepDiff> = differing.clone();
    largest.sort_by(|a, b| b.v_ref_diff().total_cmp(&a.v_ref_diff()));
    let largest: Vec<Value> = largest
        .iter()
        .take(LARGEST_DIFFS)
        .map(|s| {
            json!({"seq": s.seq, "t_s": s.t_s(t0), "v_ref_diff_mps": s.v_ref_diff(),
                        "speed_mps": s.speed(), "status": s.status})
        })
        .collect();
    let span = match (differing.first(), differing.last()) {
        (Some(a), Some(b)) => json!([a.t_s(t0), b.t_s(t0)]),
        _ => Value::Null,
    };
    let abs_diff = |f: fn(&StepDiff) -> [f32; 2]| {
        max_mean(replayed.iter().map(move |s| {
            let [a, b] = f(s);
            (b - a).abs()
        }))
    };
    let mean = |f: &dyn Fn(&StepDiff) -> f32| {
        replayed.iter().map(|s| f(s)).sum::<f32>() / replayed.len().max(1) as f32
    };
    let min_nearest = |k: usize| {
        replayed
            .iter()
            .map(|s| s.nearest_m[k])
            .filter(|d| d.is_finite())
            .fold(f32::INFINITY, f32::min)
    };
    json!({
        "references": steps.len(),
        "replayed": replayed.len(),
        "missing_inputs": steps.len() - replayed.len(),
        "identical": identical,
        "differing": differing.len(),
        "status_changed": replayed.iter().filter(|s| s.status[0] != s.status[1]).count(),
        "braking": [replayed.iter().filter(|s| braking(s.status[0])).count(),
                    replayed.iter().filter(|s| braking(s.status[1])).count()],
        "v_ref_diff_mps": max_mean(replayed.iter().map(|s| s.v_ref_diff())),
        "speed_diff_mps": abs_diff(StepDiff::speed),
        "braking_diff_mps": abs_diff(StepDiff::braking),
        "nearest_diff_m": abs_diff(|s| s.nearest_m),
        "mean_speed_mps": [mean(&|s| s.speed()[0]), mean(&|s| s.speed()[1])],
        "mean_braking_mps": [mean(&|s| s.braking()[0]), mean(&|s| s.braking()[1])],
        "min_nearest_m": [min_nearest(0), min_nearest(1)],
        "differing_span_s": span,
        "largest_v_ref_diffs": largest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording written as the recorder writes one, by the recorder's own
    /// writer, with a gap in the commands and two heartbeat publishers.
    fn write_recording(dir: &Path) -> PathBuf {
        use sepf_recorder::channels::payload_bytes;
        use sepf_recorder::writer::{spawn, Record, Times, WriterOptions, FIXED_MAX};
        let path = dir.join("f.mcap");
        let file = std::fs::File::create(&path).unwrap();
        let mut meta = BTreeMap::new();
        meta.insert("filter.scenario".to_owned(), "builtin:demo_room".to_owned());
        let (queue, handle) = spawn(
            Some((file, path.clone())),
            WriterOptions {
                queue_len: 64,
                cloud_buffers: 1,
                chunk_period: std::time::Duration::from_secs(10),
                metadata: vec![("sepf.recording".into(), meta)],
                attachments: vec![(
                    "params.toml".into(),
                    "text/plain".into(),
                    b"n = 4.0\n".to_vec(),
                )],
                foxglove: Default::default(),
            },
        )
        .unwrap();
        let fixed = |topic: usize, t: u64, payload: &[u8]| {
            let mut bytes = [0u8; FIXED_MAX];
            bytes[..payload.len()].copy_from_slice(payload);
            Record::Fixed {
                topic,
                header: Times {
                    sequence: 0,
                    log_time: t,
                    publish_time: t,
                },
                bytes,
                len: payload.len(),
            }
        };
        // Commands 0, 1, 4, 5 (2 and 3 lost), 0 (a restart).
        for (i, seq) in [0u64, 1, 4, 5, 0].into_iter().enumerate() {
            let cmd = sepf_msgs::OperatorCommand {
                seq,
                ..Default::default()
            };
            assert!(queue.push(fixed(
                1,
                1_000_000_000 + i as u64 * 100_000_000,
                payload_bytes(&cmd)
            )));
        }
        // Two processes beating 0, 1, 2 each: no gap.
        for seq in 0..3u64 {
            for id in ["filter", "dynamics"] {
                let beat = sepf_msgs::Heartbeat {
                    seq,
                    process_id: sepf_msgs::encode_process_id(id).unwrap(),
                    ..Default::default()
                };
                assert!(queue.push(fixed(
                    4,
                    1_000_000_000 + seq * 50_000_000,
                    payload_bytes(&beat)
                )));
            }
        }
        drop(queue);
        assert!(handle.join().finished);
        path
    }

    #[test]
    fn info_counts_topics_gaps_restarts_and_keeps_the_parameters() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_recording(dir.path());
        let info = info(&path).unwrap();
        assert!(info.complete, "{:?}", info.cut);
        let cmd = &info.topics["operator/command"];
        assert_eq!((cmd.count, cmd.seq_gaps, cmd.restarts), (5, 2, 1));
        assert_eq!(cmd.schema, "sepf.OperatorCommand.v1");
        assert_eq!(cmd.longest_silence_ns, 100_000_000);
        let health = &info.topics["stack/health"];
        assert_eq!(
            (health.count, health.seq_gaps, health.publishers),
            (6, 0, 2)
        );
        assert!((info.duration_s() - 0.4).abs() < 1e-9);
        assert_eq!(
            info.metadata["sepf.recording"]["filter.scenario"],
            "builtin:demo_room"
        );
        assert_eq!(
            info.attachments,
            vec![("params.toml".to_owned(), "n = 4.0\n".to_owned())]
        );
        let text = info.to_text();
        assert!(
            text.contains("complete") && text.contains("filter.scenario = builtin:demo_room"),
            "{text}"
        );
    }

    #[test]
    fn a_cut_file_is_read_up_to_its_last_chunk_and_said_to_be_cut() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_recording(dir.path());
        let mut bytes = std::fs::read(&path).unwrap();
        // Without its summary and a few bytes more: as a killed recorder
        // leaves it (the one chunk here ends before the summary).
        let summary_start = {
            let footer = mcap::read::footer(&bytes).unwrap();
            footer.summary_start as usize
        };
        bytes.truncate(summary_start - 3);
        std::fs::write(&path, &bytes).unwrap();
        let info = info(&path).unwrap();
        assert!(!info.complete);
        assert!(info.cut.is_some());
        assert!(info.to_text().contains("cut short"));
        // The metadata and attachments come before the chunk: still there.
        assert_eq!(info.attachments.len(), 1);
    }

    #[test]
    fn not_an_mcap_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"hello").unwrap();
        let e = info(&path).unwrap_err().to_string();
        assert!(e.starts_with(&path.display().to_string()), "{e}");
    }
}
