//! `sepf-bench latency`: the real multi-process stack under load, every hop
//! and end to end, beside a raw iceoryx2 ping-pong and the bare kernel
//! measured in the same run.
//!
//! One run:
//! 1. `--load K` CPU hogs (`sepf-bench burn` processes) start and run to the
//!    end.
//! 2. Baseline: raw iceoryx2 ping-pong with the same payload and wake-up
//!    mechanism, at the same rate ([`crate::latency_baseline`]).
//! 3. The stack, through the supervisor library (`sepf_stack::run`): the
//!    real `sepf-filter` and `sepf-dynamics` processes, and `sepf-bench
//!    publish-clouds` as the sensor (open loop: `stamp_taken_ns` is the
//!    scheduled time). A polled monitor thread records every
//!    `filter/reference` (per-sample hops up to the filter's send); the
//!    dynamics' stats file gives its receive-side figures (end to end and
//!    filter → dynamics, its own hdrhistograms).
//! 4. Kernel: the filter step on the same cloud in this process, at the same
//!    rate, under the same load.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use sepf_msgs::{monotonic_ns, ReferenceStatus, NO_SEQ};
use sepf_stack::{Event, IpcHealth, Options};
use serde_json::{json, Value};

use crate::latency_baseline;
use crate::latency_burn::Load;
use crate::latency_ipc::{ns_histogram, record_diff, sleep_until, Summary};
use crate::latency_monitor::Monitor;
use crate::latency_report::{print_table, Counts, LatencyReport, Targets};

/// The services the stack needs besides the harness's own publisher.
const SERVICES: [&str; 2] = ["sepf-filter", "sepf-dynamics"];

/// The flight recorder, in the stack with `--record`.
pub const RECORDER: &str = "sepf-recorder";

#[derive(Debug, Clone, clap::Args)]
pub struct LatencyArgs {
    /// Points per cloud.
    #[arg(long, default_value_t = 100_000)]
    pub points: usize,
    /// Clouds per second (open loop).
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
    /// Measured time of the stack, s (after the warm-up).
    #[arg(long, default_value_t = 10.0)]
    pub duration_s: f64,
    /// CPU-burning processes running for the whole run.
    #[arg(long, default_value_t = 0)]
    pub load: usize,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Draw the percentiles of every hop as SVG here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Clouds of the first seconds left out of the per-sample hops.
    #[arg(long, default_value_t = 1.0)]
    pub warmup_s: f64,
    /// Duration of the ping-pong baseline, s [default: min(duration, 10)].
    #[arg(long)]
    pub baseline_s: Option<f64>,
    /// Where `sepf-filter` and `sepf-dynamics` (or `sepf`) are [default:
    /// the directory of this executable].
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Sensor: write the points after the scheduled time (the copy counts).
    #[arg(long)]
    pub write_at_schedule: bool,
    /// Sensor: busy-wait the last µs before each scheduled send (a timer
    /// wake-up alone is ~50-60 µs late on this VM class; 0: sleep only).
    #[arg(long, default_value_t = 150)]
    pub spin_us: u64,
    /// Sensor: send N different scans in turn (same room, other jitter),
    /// not one cloud again and again, which zstd (the recorder's) stores
    /// almost for free; 3 defeats zstd's window at the default level.
    #[arg(long, default_value_t = 1)]
    pub distinct_clouds: usize,
    /// Extra argument for `sepf-filter` (repeat for more).
    #[arg(long = "filter-arg", allow_hyphen_values = true)]
    pub filter_args: Vec<String>,
    /// `sepf-dynamics --rate-hz` (integration and vehicle/state rate).
    #[arg(long, default_value_t = 200.0)]
    pub dynamics_rate_hz: f64,
    /// Experiment: run filter, dynamics and sensor SCHED_FIFO at this
    /// priority (1..=99; needs CAP_SYS_NICE). The hogs stay SCHED_OTHER.
    #[arg(long)]
    pub rt_prio: Option<i32>,
    /// Experiment: half a second after the sensor is ready, pin the main
    /// threads of sensor, filter and dynamics to this CPU (the filter's
    /// rayon workers, made earlier, stay free), so every wake-up of the
    /// chain is a same-core one.
    #[arg(long)]
    pub pin_cpu: Option<usize>,
    /// Keep the stack's log and stats files in this directory.
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Add `sepf-recorder` to the stack (started first; never made FIFO by
    /// --rt-prio nor pinned by --pin-cpu; see --record-sched), recording every topic into FILE_OR_DIR: a directory (one
    /// that exists, or a path ending in `/`) gets `latency-<domain>.mcap`;
    /// without a value the file goes into the run's work directory (removed
    /// at the end unless --keep). The report gets the recorder's stats.
    #[arg(long, value_name = "FILE_OR_DIR", num_args = 0..=1)]
    pub record: Option<Option<PathBuf>>,
    /// Runs the benchmark 2×N times, recorder off and on alternating (off,
    /// on, on, off, off, on, ...), each run a full one (baseline, stack,
    /// kernel); reports the median of each arm and the ratio on / off.
    /// With --record, the recordings go where it says.
    #[arg(long, value_name = "N")]
    pub record_ab: Option<usize>,
    /// The recorder's nice value (0..=19), passed as its `--nice`
    /// [default: 0, as `sepf up` runs it].
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub record_nice: i32,
    /// The recorder's scheduling policy, passed as its `--sched`: `idle`
    /// (SCHED_IDLE: a waking normal thread, the filter's, always preempts
    /// it; the recorder's own default, as `sepf up` runs it), `batch` or
    /// `other` (normal priority).
    #[arg(long, default_value = "idle", value_parser = ["other", "batch", "idle"])]
    pub record_sched: String,
    /// Extra argument for `sepf-recorder` (repeat for more).
    #[arg(long = "recorder-arg", allow_hyphen_values = true)]
    pub recorder_args: Vec<String>,
}

/// How the stack's services are started.
struct Services {
    bin_dirs: Vec<PathBuf>,
    /// `sepf __service` when the service binaries are not there.
    multi_call: Option<PathBuf>,
}

fn locate_services(bin_dir: Option<&Path>, recorder: bool) -> Result<Services> {
    let dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => std::env::current_exe()?
            .parent()
            .map(Path::to_path_buf)
            .ok_or_else(|| anyhow!("the executable has no directory"))?,
    };
    let needed: Vec<&str> = SERVICES
        .iter()
        .copied()
        .chain(recorder.then_some(RECORDER))
        .collect();
    if needed.iter().all(|s| dir.join(s).is_file()) {
        return Ok(Services {
            bin_dirs: vec![dir],
            multi_call: None,
        });
    }
    let sepf = dir.join("sepf");
    if sepf.is_file() {
        return Ok(Services {
            bin_dirs: vec![dir],
            multi_call: Some(sepf),
        });
    }
    Err(anyhow!(
        "cannot find {} in {} (nor the multi-call `sepf` there): build them first, e.g. \
         `cargo build --workspace --release` (same profile and target dir as sepf-bench), or \
         pass --bin-dir",
        needed.join(" and "),
        dir.display()
    ))
}

fn toml_str(s: &str) -> String {
    // A JSON string is a valid TOML basic string for what is written here.
    serde_json::to_string(s).expect("strings serialise")
}

fn toml_list(items: &[String]) -> String {
    format!(
        "[{}]",
        items
            .iter()
            .map(|s| toml_str(s))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// Where the recorder of a run writes: `None` without `--record`; `--record`
/// alone: `work/recording.mcap`; a directory (existing, or ending in `/`):
/// `latency-<domain>.mcap` in it; anything else: that file (the recorder
/// never overwrites: an existing one gets `-1`, `-2`, ...).
pub fn recording_path(record: Option<Option<&Path>>, domain: &str, work: &Path) -> Option<PathBuf> {
    let Some(given) = record? else {
        return Some(work.join("recording.mcap"));
    };
    let dir_like = given.is_dir() || given.as_os_str().to_string_lossy().ends_with('/');
    Some(if dir_like {
        given.join(format!("latency-{domain}.mcap"))
    } else {
        given.to_path_buf()
    })
}

/// The stack file of one run: with a `recording`, the recorder first (its
/// subscribers are there before the first sample), then the filter, then
/// the dynamics (so its state is there before the first cloud), then the
/// sensor. No restarts: a crash (the recorder's too) must end the
/// benchmark, not hide in it.
pub fn stack_toml(
    args: &LatencyArgs,
    domain: &str,
    exe: &Path,
    recording: Option<&Path>,
) -> String {
    let mut filter_args = vec!["--max-points".to_string(), args.points.to_string()];
    filter_args.extend(args.filter_args.iter().cloned());
    let dynamics_args: Vec<String> = vec![
        "--scenario".into(),
        "builtin:demo_room".into(),
        "--rate-hz".into(),
        args.dynamics_rate_hz.to_string(),
    ];
    let mut sensor_args = vec![
        "publish-clouds".to_string(),
        "--points".into(),
        args.points.to_string(),
        "--rate-hz".into(),
        args.rate_hz.to_string(),
        "--spin-us".into(),
        args.spin_us.to_string(),
    ];
    if args.write_at_schedule {
        sensor_args.push("--write-at-schedule".into());
    }
    if args.distinct_clouds > 1 {
        sensor_args.extend(["--distinct-clouds".into(), args.distinct_clouds.to_string()]);
    }
    let recorder = match recording {
        Some(path) => {
            let mut recorder_args = vec!["--output".to_string(), path.display().to_string()];
            // The recorder takes its policy itself, before any of its
            // threads starts; its defaults (idle, nice 0) need no flag.
            if args.record_sched != "idle" {
                recorder_args.extend(["--sched".to_string(), args.record_sched.clone()]);
            }
            if args.record_nice != 0 {
                recorder_args.extend(["--nice".to_string(), args.record_nice.to_string()]);
            }
            recorder_args.extend(args.recorder_args.iter().cloned());
            format!(
                r#"
[[process]]
id = "recorder"
bin = {}
args = {}
critical = true
"#,
                toml_str(RECORDER),
                toml_list(&recorder_args)
            )
        }
        None => String::new(),
    };
    format!(
        r#"name = "latency-bench"
domain = {domain}

[defaults]
restart = {{ policy = "never" }}
health = {{ startup_timeout_ms = 20000, heartbeat_timeout_ms = 3000, stop_grace_ms = 3000 }}
{recorder}
[[process]]
id = "filter"
bin = "sepf-filter"
args = {filter_args}
critical = true

[[process]]
id = "dynamics"
bin = "sepf-dynamics"
args = {dynamics_args}
critical = true
after = ["filter"]

[[process]]
id = "sensor"
bin = {exe}
args = {sensor_args}
critical = true
after = ["dynamics"]
"#,
        domain = toml_str(domain),
        filter_args = toml_list(&filter_args),
        dynamics_args = toml_list(&dynamics_args),
        exe = toml_str(&exe.display().to_string()),
        sensor_args = toml_list(&sensor_args),
    )
}

/// Reads the stats files of process `id` in `dir` (one per incarnation; the
/// newest wins).
fn stats_of(dir: &Path, id: &str) -> Option<Value> {
    let mut found: Vec<(std::time::SystemTime, PathBuf)> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "json")
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(&format!("{id}.")))
        })
        .filter_map(|p| Some((p.metadata().ok()?.modified().ok()?, p)))
        .collect();
    found.sort();
    let (_, path) = found.pop()?;
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// The filter step on the same cloud, in this process, at the stack's rate.
fn kernel(points: usize, rate_hz: f64, command_v: f32, rounds: u64) -> Result<Option<Summary>> {
    let filter = sepf::Filter::new(sepf::Params::default()).map_err(|e| anyhow!("{e}"))?;
    let cloud = crate::cloud::room_scan(points);
    let v = glam::Vec3::new(command_v, 0.0, 0.0);
    let period_ns = (1e9 / rate_hz).round() as u64;
    let mut h = ns_histogram();
    let t0 = monotonic_ns();
    for k in 0..rounds {
        sleep_until(t0 + k * period_ns, 0);
        let started = Instant::now();
        std::hint::black_box(filter.step(std::hint::black_box(&cloud), v, v));
        h.saturating_record(started.elapsed().as_nanos() as u64);
    }
    Ok(Summary::of_ns(&h))
}

/// Per-sample hops from the references the monitor saw.
struct Analysis {
    hops: BTreeMap<String, Summary>,
    counts: Counts,
}

fn analyse(
    refs: &[sepf_msgs::VelocityReference],
    monitor_missed: u64,
    sensor: &Value,
    warmup_s: f64,
) -> Result<Analysis> {
    let sent = sensor["sent"].as_u64().unwrap_or(0);
    let period = sensor["period_ns"]
        .as_u64()
        .ok_or_else(|| anyhow!("sensor stats file without period_ns"))?;
    // The window: after the warm-up, and before the stop (the last clouds
    // may be in flight when the stack is told to stop).
    let first = ((warmup_s * 1e9) as u64).div_ceil(period.max(1));
    let tail = (300_000_000u64).div_ceil(period.max(1)).max(2);
    let end = sent.saturating_sub(tail);
    let in_window = |seq: u64| seq >= first && seq < end;

    let mut names = [
        "sensor_send_delay",
        "sensor_to_filter",
        "filter_compute",
        "filter_receive_to_send",
        "scheduled_to_filter_send",
    ]
    .map(|n| (n, ns_histogram()));
    let mut seen = BTreeSet::new();
    let mut braking = 0u64;
    for r in refs {
        if r.cloud_seq == NO_SEQ || r.cloud_stamp_taken_ns == 0 || !in_window(r.cloud_seq) {
            continue;
        }
        // Only the first reference of each cloud (a status change may make
        // the filter run again on a cloud it holds).
        if !seen.insert(r.cloud_seq) {
            continue;
        }
        if r.status().is_ok_and(ReferenceStatus::is_braking) {
            braking += 1;
        }
        record_diff(
            &mut names[0].1,
            r.cloud_stamp_published_ns,
            r.cloud_stamp_taken_ns,
        );
        record_diff(
            &mut names[1].1,
            r.cloud_received_ns,
            r.cloud_stamp_published_ns,
        );
        names[2].1.saturating_record(u64::from(r.compute_ns));
        record_diff(&mut names[3].1, r.stamp_published_ns, r.cloud_received_ns);
        record_diff(
            &mut names[4].1,
            r.stamp_published_ns,
            r.cloud_stamp_taken_ns,
        );
    }
    let hops = names
        .iter()
        .filter_map(|(n, h)| Some((n.to_string(), Summary::of_ns(h)?)))
        .collect();
    let clouds_in_window = end.saturating_sub(first);
    let with = seen.len() as u64;
    Ok(Analysis {
        hops,
        counts: Counts {
            clouds_sent: sent,
            clouds_in_window,
            clouds_with_reference: with,
            clouds_without_reference: clouds_in_window.saturating_sub(with),
            references_seen: refs.len() as u64,
            references_braking: braking,
            monitor_missed,
            window_s: clouds_in_window as f64 * period as f64 * 1e-9,
            ..Counts::default()
        },
    })
}

/// Runs the benchmark.
pub fn run(args: &LatencyArgs) -> Result<LatencyReport> {
    if args.points == 0 {
        return Err(anyhow!("--points must be at least 1"));
    }
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 1000.0) {
        return Err(anyhow!("--rate-hz must be in (0, 1000]"));
    }
    if !(args.duration_s.is_finite() && args.duration_s > 0.0) {
        return Err(anyhow!("--duration-s must be > 0"));
    }
    let exe = std::env::current_exe().context("locating sepf-bench")?;
    let services = locate_services(args.bin_dir.as_deref(), args.record.is_some())?;
    let domain = format!(
        "sepfbench_{}_{}",
        std::process::id(),
        monotonic_ns() % 1_000_000_007
    );
    let work = match &args.keep {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(&domain),
    };
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let result = run_in(args, &exe, &services, &domain, &work);
    if let Err(e) = sepf_node::remove_domain_leftovers(&domain) {
        tracing::warn!("latency: cleaning up domain {domain}: {e}");
    }
    if args.keep.is_none() {
        if result.is_err() {
            if let Ok(log) = std::fs::read_to_string(work.join("stack.log")) {
                let lines: Vec<&str> = log.lines().collect();
                let from = lines.len().saturating_sub(40);
                tracing::warn!(
                    "latency: last lines of the stack's log:\n  {}",
                    lines[from..].join("\n  ")
                );
            }
        }
        let _ = std::fs::remove_dir_all(&work);
    }
    result
}

fn run_in(
    args: &LatencyArgs,
    exe: &Path,
    services: &Services,
    domain: &str,
    work: &Path,
) -> Result<LatencyReport> {
    let load = Load::start(exe, args.load)?;
    tracing::info!(
        "latency: {} points @ {} Hz, {} s, load {} (pids {:?}), domain {domain}",
        args.points,
        args.rate_hz,
        args.duration_s,
        args.load,
        load.pids()
    );
    std::thread::sleep(Duration::from_millis(300));
    let baseline_s = args.baseline_s.unwrap_or(args.duration_s.min(10.0));
    let baseline = run_baseline(args, exe, domain, baseline_s)?;
    let recording = recording_path(args.record.as_ref().map(Option::as_deref), domain, work);
    if let Some(dir) = recording.as_deref().and_then(Path::parent) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let run = run_stack(args, exe, services, domain, work, recording.as_deref())?;
    let measured = measure(args, &run)?;
    let kernel_us = run_kernel(args)?;
    drop(load);

    let analysis = measured.analysis;
    let end_to_end = measured.end_to_end;
    let lost = analysis.counts.clouds_without_reference
        + analysis.counts.references_lost_by_dynamics.unwrap_or(0);
    let targets = targets(&analysis.counts, lost, &baseline, kernel_us, end_to_end);
    let config = run_config(args, services, baseline_s, &run.report);
    Ok(LatencyReport {
        samples: end_to_end.map_or(0, |e| e.count),
        lost,
        end_to_end_us: end_to_end,
        hops: analysis.hops,
        kernel_us,
        baseline,
        counts: analysis.counts,
        targets,
        config,
        recorder: measured.recorder,
    })
}

/// Step 1: raw iceoryx2 ping-pong for `baseline_s` with the same payload.
/// With --rt-prio the baseline runs at the stack's priority (the echo sets
/// its own), and this thread goes back to SCHED_OTHER before the
/// supervisor spawns anything.
fn run_baseline(
    args: &LatencyArgs,
    exe: &Path,
    domain: &str,
    baseline_s: f64,
) -> Result<latency_baseline::BaselineReport> {
    tracing::info!("latency: baseline ping-pong for {baseline_s} s ...");
    if let Some(prio) = args.rt_prio {
        crate::latency_ipc::set_fifo(0, prio)?;
    }
    let baseline = latency_baseline::run(
        exe,
        domain,
        args.points,
        args.rate_hz,
        baseline_s,
        args.rt_prio,
    );
    if args.rt_prio.is_some() {
        crate::latency_ipc::set_fifo(0, 0)?;
    }
    let baseline = baseline?;
    tracing::info!(
        "latency: baseline one-way p50 {:?} µs over {} rounds ({} lost)",
        baseline.one_way_us.map(|s| s.p50),
        baseline.rounds,
        baseline.lost
    );
    Ok(baseline)
}

/// What the stack run left: the supervisor's report, the references the
/// monitor saw, the stats files' directory.
struct StackRun {
    report: sepf_stack::Report,
    observed: crate::latency_monitor::Observed,
    stats_dir: PathBuf,
    /// Whether the recorder was in the stack.
    recording: bool,
}

/// The supervisor's options for the generated stack: its bin dirs (or the
/// multi-call `sepf`), its duration, its log file, the stats directory.
fn stack_options(
    args: &LatencyArgs,
    services: &Services,
    work: &Path,
    stats_dir: &Path,
) -> Result<Options> {
    let log = std::fs::File::create(work.join("stack.log"))?;
    let mut opts = Options {
        bin_dirs: services.bin_dirs.clone(),
        duration: Some(Duration::from_secs_f64(
            args.warmup_s + args.duration_s + 1.0,
        )),
        log: Arc::new(Mutex::new(log)),
        ..Options::default()
    };
    opts.env
        .insert("SEPF_STATS_DIR".into(), stats_dir.display().to_string());
    if let Some(sepf) = services.multi_call.clone() {
        opts.bin_fallback = Some(Arc::new(move |bin: &str| {
            (SERVICES.contains(&bin) || bin == RECORDER)
                .then(|| (sepf.clone(), vec!["__service".to_string(), bin.to_string()]))
        }));
    }
    Ok(opts)
}

/// Step 2: the real stack under the supervisor, watched by the monitor;
/// with --rt-prio every spawned process gets the priority, with --pin-cpu
/// their threads are pinned once the sensor is ready. The recorder is left
/// out of both (it stays SCHED_OTHER on every CPU, as a background process
/// should be); --record-nice sets its nice value.
fn run_stack(
    args: &LatencyArgs,
    exe: &Path,
    services: &Services,
    domain: &str,
    work: &Path,
    recording: Option<&Path>,
) -> Result<StackRun> {
    let text = stack_toml(args, domain, exe, recording);
    std::fs::write(work.join("stack.toml"), &text)?;
    let stack = sepf_stack::parse_stack(&text, "<latency bench stack>", work)
        .map_err(|e| anyhow!("generated stack: {e}"))?;
    let stats_dir = work.join("stats");
    std::fs::create_dir_all(&stats_dir)?;
    let opts = stack_options(args, services, work, &stats_dir)?;
    let monitor = Monitor::start(domain, Duration::from_millis(5))?;
    let mut health = IpcHealth::new(domain, "supervisor").map_err(|e| anyhow!("{e}"))?;
    tracing::info!("latency: starting the stack ...");
    let started = Instant::now();
    let mut rt_errors = Vec::new();
    let mut pids: Vec<u32> = Vec::new();
    let report = sepf_stack::run(&stack, &mut health, &opts, |ev| match ev {
        // The recorder sets its own policy (`--sched`, `--nice`): it is
        // neither made FIFO nor pinned.
        Event::Spawned { id, .. } if id == "recorder" => {}
        Event::Spawned { id, pid } => {
            pids.push(*pid);
            if let Some(prio) = args.rt_prio {
                if let Err(e) = crate::latency_ipc::set_fifo(*pid, prio) {
                    rt_errors.push(format!("{id}: {e}"));
                }
            }
        }
        Event::Ready { id, after } => {
            tracing::info!(
                "latency: {id} ready after {:.2} s (t = {:.1} s)",
                after.as_secs_f64(),
                started.elapsed().as_secs_f64()
            );
            if let (Some(cpu), "sensor") = (args.pin_cpu, id.as_str()) {
                pin_later(pids.clone(), cpu);
            }
        }
        Event::Exited { id, status, .. } => {
            tracing::info!("latency: {id} exited: {status}")
        }
        Event::Stopping { reason } => tracing::info!("latency: stopping the stack ({reason})"),
        Event::GaveUp { id, .. } | Event::StartTimeout { id } | Event::Hung { id, .. } => {
            tracing::warn!("latency: {id} failed: {ev:?}")
        }
        _ => {}
    })
    .map_err(|e| anyhow!("{e}"))?;
    drop(health);
    let observed = monitor.finish()?;
    if !rt_errors.is_empty() {
        return Err(anyhow!(
            "--rt-prio / --record-nice: {}",
            rt_errors.join("; ")
        ));
    }
    if !report.reason.is_clean() || !report.killed_at_stop.is_empty() {
        return Err(anyhow!(
            "the stack did not run cleanly: {} (killed at stop: {:?})",
            report.reason,
            report.killed_at_stop
        ));
    }
    Ok(StackRun {
        report,
        observed,
        stats_dir,
        recording: recording.is_some(),
    })
}

/// Pins every thread of `pids` to `cpu`, half a second from now (once the
/// processes have started their threads).
fn pin_later(pids: Vec<u32>, cpu: usize) {
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(500));
        for pid in pids {
            if let Err(e) = crate::latency_ipc::pin_thread(pid, cpu) {
                tracing::warn!("latency: --pin-cpu: {e}");
            }
        }
    });
}

/// What the stack run measured: the per-hop analysis (with the dynamics'
/// and filter's counts) and the dynamics' end-to-end latency.
struct Measured {
    analysis: Analysis,
    end_to_end: Option<Summary>,
    recorder: Option<crate::latency_report::RecorderStats>,
}

/// Step 3: the hops from the monitor's references and the stats files.
fn measure(args: &LatencyArgs, run: &StackRun) -> Result<Measured> {
    let stats_dir = &run.stats_dir;
    let sensor = stats_of(stats_dir, "sensor")
        .ok_or_else(|| anyhow!("no stats file from the sensor in {}", stats_dir.display()))?;
    let dynamics = stats_of(stats_dir, "dynamics")
        .ok_or_else(|| anyhow!("no stats file from the dynamics in {}", stats_dir.display()))?;
    let filter = stats_of(stats_dir, "filter");

    let mut analysis = analyse(
        &run.observed.references,
        run.observed.missed,
        &sensor,
        args.warmup_s,
    )?;
    let refs_topic = sepf_msgs::FILTER_REFERENCE.service;
    let cloud_topic = sepf_msgs::SENSOR_POINTS.service;
    let c = &mut analysis.counts;
    c.references_received_by_dynamics = dynamics["received"][refs_topic].as_u64();
    c.references_lost_by_dynamics = dynamics["lost"][refs_topic].as_u64();
    c.clouds_lost_at_filter = filter
        .as_ref()
        .and_then(|f| f["lost"][cloud_topic].as_u64());
    let end_to_end = Summary::of_stats_json(&dynamics["end_to_end_us"]);
    if let Some(s) = Summary::of_stats_json(&dynamics["filter_to_dynamics_us"]) {
        analysis.hops.insert("filter_to_dynamics".into(), s);
    }
    if let Ok(s) = serde_json::from_value::<Summary>(sensor["late_us"].clone()) {
        analysis.hops.entry("sensor_send_delay".into()).or_insert(s);
    }
    let recorder = match run.recording {
        true => Some(crate::latency_report::RecorderStats::of_stats_json(
            &stats_of(stats_dir, "recorder").ok_or_else(|| {
                anyhow!("no stats file from the recorder in {}", stats_dir.display())
            })?,
        )?),
        false => None,
    };
    Ok(Measured {
        analysis,
        end_to_end,
        recorder,
    })
}

/// Step 4: the filter step on the same cloud in this process (with
/// --rt-prio at the stack's priority, the rayon workers too: the filter's
/// inherit its priority).
fn run_kernel(args: &LatencyArgs) -> Result<Option<Summary>> {
    let kernel_rounds = ((3.0 * args.rate_hz).ceil() as u64).clamp(30, 300);
    tracing::info!("latency: kernel in-process, {kernel_rounds} steps ...");
    if let Some(prio) = args.rt_prio {
        crate::latency_ipc::set_fifo(0, prio)?;
        rayon::broadcast(|_| crate::latency_ipc::set_fifo(0, prio))
            .into_iter()
            .collect::<Result<Vec<()>>>()?;
    }
    kernel(args.points, args.rate_hz, 1.0, kernel_rounds)
}

/// The pass/fail targets: no loss, p50 within twice the one-way baseline
/// plus the kernel plus 10 µs, p99.9 within 3 ms.
fn targets(
    counts: &Counts,
    lost: u64,
    baseline: &latency_baseline::BaselineReport,
    kernel_us: Option<Summary>,
    end_to_end: Option<Summary>,
) -> Targets {
    let p50_bound = match (baseline.one_way_us, kernel_us) {
        (Some(b), Some(k)) => Some(2.0 * b.p50 + k.p50 + 10.0),
        _ => None,
    };
    Targets {
        zero_loss: lost == 0 && counts.clouds_with_reference > 0,
        p50_bound_us: p50_bound,
        p50_ok: p50_bound.zip(end_to_end).map(|(b, e)| e.p50 <= b),
        p999_bound_us: 3000.0,
        p999_ok: end_to_end.map(|e| e.p999 <= 3000.0),
    }
}

/// The report's `config`: what was asked and where it ran.
fn run_config(
    args: &LatencyArgs,
    services: &Services,
    baseline_s: f64,
    report: &sepf_stack::Report,
) -> Value {
    json!({
        "points": args.points,
        "rate_hz": args.rate_hz,
        "duration_s": args.duration_s,
        "warmup_s": args.warmup_s,
        "load": args.load,
        "baseline_s": baseline_s,
        "write_at_schedule": args.write_at_schedule,
        "spin_us": args.spin_us,
        "distinct_clouds": args.distinct_clouds,
        "filter_args": args.filter_args,
        "dynamics_rate_hz": args.dynamics_rate_hz,
        "rt_prio": args.rt_prio,
        "pin_cpu": args.pin_cpu,
        "record": args.record.as_ref().map(|p| p.as_ref().map_or_else(
            || "(work directory)".to_string(),
            |p| p.display().to_string()
        )),
        "record_nice": args.record_nice,
        "record_sched": args.record_sched,
        "recorder_args": args.recorder_args,
        "services": if services.multi_call.is_some() { "sepf __service" } else { "binaries" },
        "machine": crate::kernel::machine(),
        "loadavg_at_end": std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.trim().to_string()),
        "stack_elapsed_s": report.elapsed.as_secs_f64(),
    })
}

/// `sepf-bench latency` without `--record-ab`: run, print, write JSON and
/// plot (`--record-ab` is [`crate::latency_record::main_ab`]).
pub fn main(args: &LatencyArgs) -> Result<()> {
    let report = run(args)?;
    print_table(&report)?;
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        tracing::info!("latency: wrote {}", path.display());
    }
    if let Some(path) = &args.plot {
        crate::latency_plot::draw(&report, path)?;
        tracing::info!("latency: wrote {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sepf_msgs::VelocityReference;

    fn args() -> LatencyArgs {
        use clap::Parser;
        #[derive(Parser)]
        struct Wrap {
            #[command(flatten)]
            a: LatencyArgs,
        }
        Wrap::parse_from([
            "x",
            "--points",
            "1000",
            "--filter-arg",
            "--cloud-timeout-ms=300",
        ])
        .a
    }

    #[test]
    fn the_generated_stack_is_valid_and_ordered() {
        let exe = Path::new("/opt/bench/sepf-bench");
        let text = stack_toml(&args(), "bench_dom", exe, None);
        let stack = sepf_stack::parse_stack(&text, "gen", Path::new("/tmp")).unwrap();
        let ids: Vec<&str> = stack.processes.iter().map(|p| p.id.as_str()).collect();
        assert_eq!(ids, ["filter", "dynamics", "sensor"]);
        assert_eq!(stack.domain, "bench_dom");
        assert_eq!(stack.processes[2].bin, exe.display().to_string());
        assert_eq!(stack.processes[2].args[0], "publish-clouds");
        assert!(stack.processes[0]
            .args
            .contains(&"--cloud-timeout-ms=300".to_string()));
        assert!(stack.processes.iter().all(|p| p.critical));
    }

    #[test]
    fn the_generated_stack_with_the_recorder_starts_it_first() {
        let exe = Path::new("/opt/bench/sepf-bench");
        let mut a = args();
        a.recorder_args = vec!["--chunk-ms".into(), "500".into()];
        let out = Path::new("/data/rec \"x\"/flight.mcap");
        let text = stack_toml(&a, "bench_dom", exe, Some(out));
        let stack = sepf_stack::parse_stack(&text, "gen", Path::new("/tmp")).unwrap();
        let ids: Vec<&str> = stack.processes.iter().map(|p| p.id.as_str()).collect();
        assert_eq!(ids, ["recorder", "filter", "dynamics", "sensor"]);
        let rec = &stack.processes[0];
        assert_eq!(rec.bin, RECORDER);
        assert_eq!(
            rec.args,
            [
                "--output",
                "/data/rec \"x\"/flight.mcap",
                "--chunk-ms",
                "500"
            ]
        );
        assert!(stack.processes.iter().all(|p| p.critical));
        // The rest is the stack without the recorder.
        let plain = sepf_stack::parse_stack(
            &stack_toml(&a, "bench_dom", exe, None),
            "gen",
            Path::new("/tmp"),
        )
        .unwrap();
        for (p, q) in stack.processes[1..].iter().zip(&plain.processes) {
            assert_eq!((&p.id, &p.bin, &p.args), (&q.id, &q.bin, &q.args));
        }
    }

    #[test]
    fn the_recording_goes_to_the_file_or_into_the_directory() {
        let work = Path::new("/w");
        assert_eq!(recording_path(None, "d", work), None);
        assert_eq!(
            recording_path(Some(None), "d", work),
            Some(PathBuf::from("/w/recording.mcap"))
        );
        assert_eq!(
            recording_path(Some(Some(Path::new("/nonexistent/out/"))), "d", work),
            Some(PathBuf::from("/nonexistent/out/latency-d.mcap"))
        );
        let tmp = std::env::temp_dir();
        assert_eq!(
            recording_path(Some(Some(&tmp)), "d", work),
            Some(tmp.join("latency-d.mcap"))
        );
        assert_eq!(
            recording_path(Some(Some(Path::new("/nonexistent/f.mcap"))), "d", work),
            Some(PathBuf::from("/nonexistent/f.mcap"))
        );
    }

    #[test]
    fn record_parses_with_and_without_a_value() {
        use clap::Parser;
        #[derive(Parser)]
        struct Wrap {
            #[command(flatten)]
            a: LatencyArgs,
        }
        let a = Wrap::parse_from(["x", "--record", "--points", "10"]).a;
        assert_eq!(a.record, Some(None));
        assert_eq!(a.points, 10);
        let a = Wrap::parse_from(["x", "--points", "10", "--record"]).a;
        assert_eq!(a.record, Some(None));
        let a = Wrap::parse_from(["x", "--record", "/tmp/r.mcap", "--record-ab", "3"]).a;
        assert_eq!(a.record, Some(Some(PathBuf::from("/tmp/r.mcap"))));
        assert_eq!(a.record_ab, Some(3));
        let a = Wrap::parse_from(["x"]).a;
        assert_eq!((a.record, a.record_ab, a.record_nice), (None, None, 0));
    }

    fn reference(seq: u64, cloud_seq: u64, period: u64) -> VelocityReference {
        let taken = 1_000_000_000 + cloud_seq * period;
        VelocityReference {
            seq,
            cloud_seq,
            cloud_stamp_taken_ns: taken,
            cloud_stamp_published_ns: taken + 1_000,
            cloud_received_ns: taken + 41_000,
            compute_ns: 500_000,
            stamp_published_ns: taken + 600_000,
            ..Default::default()
        }
    }

    #[test]
    fn analysis_counts_by_seq_in_the_window_and_takes_the_first_reference() {
        let period = 10_000_000; // 100 Hz
        let sensor = json!({"sent": 200, "t0_ns": 1_000_000_000u64, "period_ns": period});
        // Clouds 0..200 sent; the window is [100 (1 s warm-up), 170 (300 ms
        // tail)). Cloud 120 has no reference, cloud 130 two (the second,
        // slower, must not count).
        let mut refs = vec![VelocityReference {
            cloud_seq: NO_SEQ,
            ..Default::default()
        }];
        let mut seq = 1;
        for c in 0..200 {
            if c == 120 {
                continue;
            }
            refs.push(reference(seq, c, period));
            seq += 1;
            if c == 130 {
                let mut again = reference(seq, c, period);
                again.stamp_published_ns += 50_000_000;
                refs.push(again);
                seq += 1;
            }
        }
        let a = analyse(&refs, 0, &sensor, 1.0).unwrap();
        let c = &a.counts;
        assert_eq!(c.clouds_sent, 200);
        assert_eq!(c.clouds_in_window, 70);
        assert_eq!(c.clouds_with_reference, 69);
        assert_eq!(c.clouds_without_reference, 1);
        let s = a.hops["sensor_to_filter"];
        assert_eq!(s.count, 69);
        assert!((s.p50 - 40.0).abs() < 0.2, "{s:?}");
        let e = a.hops["scheduled_to_filter_send"];
        assert!((e.max - 600.0).abs() < 1.0, "the repeat was counted: {e:?}");
        assert!((a.hops["filter_compute"].p50 - 500.0).abs() < 1.0);
    }
}
