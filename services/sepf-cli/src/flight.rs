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

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Subcommand;
use glam::Vec3;
use sepf_failsafe::filter::{CloudInfo, Timed};
use sepf_failsafe::sensors::MultiSensorFilter;
use sepf_msgs::{
    CloudHeader, OperatorCommand, ReferenceStatus, VehicleState, VelocityReference, NO_SEQ,
};
use serde_json::{json, Value};

use crate::flight_data::{differing_outputs, info, read_recorded, FlightInfo, Recorded, StepDiff};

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

/// Feeds every recorded reference's inputs (the cloud, command and state it
/// names by seq, the cloud's receive time as the reference says it, the
/// others' as recorded) through the filter's own fail-safe layer
/// ([`MultiSensorFilter`], with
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
    let mut replayer = Replayer::new(config)?;
    Ok(rec
        .references
        .iter()
        .map(|(log_time, recorded)| replayer.step(rec, *log_time, recorded))
        .collect())
}

/// A recorded cloud: (log_time, header, points).
type CloudOccurrence = (u64, CloudHeader, Vec<Vec3>);

/// The inputs a reference names, as recorded (`None`: it named none).
type NamedInputs<'r> = (
    Option<&'r CloudOccurrence>,
    Option<&'r (u64, OperatorCommand)>,
    Option<&'r (u64, VehicleState)>,
);

/// The filter's fail-safe layer fed a recording reference by reference
/// ([`replay`]), and what it has been fed so far.
struct Replayer {
    core: MultiSensorFilter,
    /// (sensor id, seq) of the last cloud fed.
    fed: Option<(u32, u64)>,
    /// Sensors whose first named cloud was fed.
    started: BTreeSet<u32>,
}

impl Replayer {
    /// The layer as the recorded configuration builds it, fed nothing yet.
    fn new(config: &sepf_filter_service::FilterConfig) -> Result<Self, String> {
        Ok(Self {
            core: config.fail_safe_layer().map_err(|e| e.to_string())?,
            fed: None,
            started: BTreeSet::new(),
        })
    }

    /// The recorded reference `recorded` (logged at `log_time`) replayed:
    /// its inputs fed, the reference computed at its own instant and
    /// compared. A step whose inputs the recording lacks is not replayed.
    fn step(&mut self, rec: &Recorded, log_time: u64, recorded: &VelocityReference) -> StepDiff {
        let mut step = StepDiff::recorded(recorded);
        let (cloud, command, state) = match named_inputs(rec, recorded, log_time) {
            Ok(inputs) => inputs,
            Err(missing) => {
                step.missing = Some(missing);
                return step;
            }
        };
        let mut alternative = cloud.and_then(|(_, h, points)| {
            self.feed_cloud(rec, log_time, h, points, recorded.cloud_received_ns)
        });
        for core in std::iter::once(&mut self.core).chain(alternative.as_mut()) {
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
        let (replayed, differing_fields) = self.compute(recorded, alternative);
        step.replayed(&replayed, differing_fields);
        step
    }

    /// Feeds the named cloud `h` (received at `received_ns`, as the
    /// reference says) unless it was the last one fed. Before it, the
    /// clouds recorded since this sensor's last named one; or, at this
    /// sensor's first named cloud, a second history that also took the
    /// cloud before it is made, fed the same, and returned.
    fn feed_cloud(
        &mut self,
        rec: &Recorded,
        log_time: u64,
        h: &CloudHeader,
        points: &[Vec3],
        received_ns: u64,
    ) -> Option<MultiSensorFilter> {
        if self.fed == Some((h.sensor_id, h.seq)) {
            return None;
        }
        let mut alternative = None;
        if let Some((_, last)) = self.fed.filter(|(id, _)| *id == h.sensor_id) {
            self.feed_unnamed_since(rec, log_time, h, last);
        } else if self.started.insert(h.sensor_id) {
            alternative = self.history_with_cloud_before(rec, log_time, h);
        }
        let info = cloud_info(h, received_ns, points.len());
        self.core.receive(h.sensor_id, info, points);
        if let Some(alt) = alternative.as_mut() {
            alt.receive(h.sensor_id, info, points);
        }
        self.fed = Some((h.sensor_id, h.seq));
        alternative
    }

    /// The filter takes every queued cloud, so the ones of `h`'s sensor
    /// recorded between its last named cloud `last` and `h` went through
    /// its stray debounce too (as its previous frames), unless the filter
    /// lost them: they are fed, at their recorded times.
    fn feed_unnamed_since(&mut self, rec: &Recorded, log_time: u64, h: &CloudHeader, last: u64) {
        for list in rec.clouds.range(last + 1..h.seq).map(|(_, l)| l) {
            let Some((t, hh, pp)) = occurrence(Some(list), |c| c.0, log_time) else {
                continue;
            };
            if hh.sensor_id != h.sensor_id {
                continue;
            }
            self.core
                .receive(hh.sensor_id, cloud_info(hh, *t, pp.len()), pp);
        }
    }

    /// At a sensor's first named cloud `h`: whether the live filter also
    /// took the cloud before it (published while the filter was starting:
    /// taken or not, no reference names it) the recording cannot say, and
    /// the stray debounce compares each cloud with the one before. So a
    /// copy of the layer that took it is returned, when it was recorded;
    /// the history the recorded reference agrees with is kept
    /// ([`Replayer::compute`]).
    fn history_with_cloud_before(
        &self,
        rec: &Recorded,
        log_time: u64,
        h: &CloudHeader,
    ) -> Option<MultiSensorFilter> {
        let (t, hh, pp) = h
            .seq
            .checked_sub(1)
            .and_then(|seq| occurrence(rec.clouds.get(&seq), |c| c.0, log_time))
            .filter(|(_, hh, _)| hh.sensor_id == h.sensor_id)?;
        let mut alt = self.core.clone();
        alt.receive(hh.sensor_id, cloud_info(hh, *t, pp.len()), pp);
        Some(alt)
    }

    /// The reference at `recorded`'s instant and the outputs that differ
    /// from it. When they differ and the `alternative` history agrees, that
    /// history is kept from now on.
    fn compute(
        &mut self,
        recorded: &VelocityReference,
        alternative: Option<MultiSensorFilter>,
    ) -> (VelocityReference, Vec<&'static str>) {
        let mut replayed = self
            .core
            .compute(recorded.stamp_taken_ns)
            .computed
            .reference;
        let mut fields = differing_outputs(recorded, &replayed);
        if let Some(mut alt) = alternative.filter(|_| !fields.is_empty()) {
            let other = alt.compute(recorded.stamp_taken_ns).computed.reference;
            let other_fields = differing_outputs(recorded, &other);
            if other_fields.is_empty() {
                self.core = alt;
                replayed = other;
                fields = other_fields;
            }
        }
        (replayed, fields)
    }
}

/// The cloud, command and state `recorded` names, as recorded at or before
/// `log_time`; `Err` with the first (in this order) the recording lacks.
fn named_inputs<'r>(
    rec: &'r Recorded,
    recorded: &VelocityReference,
    log_time: u64,
) -> Result<NamedInputs<'r>, &'static str> {
    let cloud = named(recorded.cloud_seq, &rec.clouds, |c| c.0, log_time);
    let command = named(recorded.command_seq, &rec.commands, |c| c.0, log_time);
    let state = named(recorded.state_seq, &rec.states, |s| s.0, log_time);
    match (cloud, command, state) {
        (Ok(cloud), Ok(command), Ok(state)) => Ok((cloud, command, state)),
        (Err(()), _, _) => Err("sensor/points"),
        (_, Err(()), _) => Err("operator/command"),
        _ => Err("vehicle/state"),
    }
}

/// What the fail-safe layer knows of a cloud with header `h`, received at
/// `received_ns`, holding `len` points.
fn cloud_info(h: &CloudHeader, received_ns: u64, len: usize) -> CloudInfo {
    CloudInfo {
        seq: h.seq,
        stamp_taken_ns: h.stamp_taken_ns,
        stamp_published_ns: h.stamp_published_ns,
        received_ns,
        len,
        frame: h.frame,
    }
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
