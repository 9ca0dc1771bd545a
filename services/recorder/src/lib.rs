//! `sepf-recorder`: records every topic of a sepf stack into an MCAP file.
//!
//! It subscribes to the five topics of the contract (`sensor/points`,
//! `operator/command`, `vehicle/state`, `filter/reference`, `stack/health`)
//! and keeps each sample as its exact contract bytes, one MCAP channel per
//! topic whose schema is named by the contract type name and version
//! ([`channels`]), so a replay reads back what the stack saw, bit for bit.
//! Clouds are read in place from shared memory and copied once, into a
//! buffer of a fixed pool; the file is written on its own thread from a
//! bounded queue ([`writer`]): the subscriber loop never waits for the disk,
//! and a full queue drops the sample and counts it.
//!
//! Beside each contract channel, the file gets the sample's Foxglove
//! messages (`sepf_foxglove`: point clouds, the pose, velocity arrows,
//! JSON diagnostics, health logs), made on the writer thread, so a viewer
//! opens the recording without plugins (`--no-foxglove` leaves them out).
//! `--view HOST:PORT` serves the same messages live on the Foxglove
//! WebSocket protocol (Foxglove's SDK server), plus the SEPF surfaces; with
//! `--view` alone nothing is written. The view is fed from the writer
//! thread through per-client queues that drop a slow client's oldest
//! messages: a stalled viewer never holds up the recorder, and the
//! recorder never holds up the flight.
//!
//! MCAP times: `log_time` is when the recorder received the sample,
//! `publish_time` the sample's `stamp_published_ns`, both `CLOCK_MONOTONIC`
//! nanoseconds (the contract's clock; a viewer shows them as times since
//! boot). The sequence is the contract `seq` (its low 32 bits; the bytes
//! hold all 64).
//!
//! # When things go wrong
//! - Killed (SIGKILL included): chunks end at least every `--chunk-ms`
//!   (1 s), and each finished chunk is in the file, so every MCAP reader
//!   reads the file up to its last finished chunk (it has no summary:
//!   readers read it from the start).
//! - A write error (a full disk): the recorder stops with the error, naming
//!   the file (exit 1). It is a process of its own, so the flight goes on.
//! - The file exists already (a restarted recorder): the recording goes to
//!   `NAME-1.mcap`, `NAME-2.mcap`, ... instead, so no flight is overwritten.
//!
//! # Subscriber slots
//! The recorder takes one subscriber port on every topic. The contract's
//! limits leave room for it in the demo stack (`vehicle/state`: sensor,
//! filter, supervisor monitor, recorder = its 4), not next to the keyboard
//! operator's view as well: there the recorder's setup fails (exit 3,
//! naming the topic) and the flight goes on without it. That is why the
//! live view lives in this process and not in one of its own.
//!
//! # Stats file
//! At a clean exit with `SEPF_STATS_DIR` set: `$SEPF_STATS_DIR/<id>.<pid>.json`
//! with `id`, `pid`, `service`, `file`, `duration_s`, per topic `received`,
//! `lost` (seq gaps), `restarts`, `recorded` (written to the file), `dropped`
//! (queue full); `chunks`, `payload_bytes`, `file_bytes`, `finished`.

pub mod channels;
pub mod writer;

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Parser;
use serde_json::json;

use sepf_msgs::{monotonic_ns, Heartbeat, OperatorCommand, VehicleState, VelocityReference};
use sepf_node::service::{
    open_node, run_main, stats_dir, write_stats_into, ArgError, Identity, IdentityArgs,
};
use sepf_node::{exit_code, EventLoop, Flow, Message, Received, SeqStats, Subscriber};

use crate::channels::{header_bytes, payload_bytes, point_bytes, CONTRACT_CHANNELS};
use crate::writer::{FoxgloveOutput, Record, RecordQueue, Times, WriterOptions, FIXED_MAX};
use sepf_foxglove::SurfaceOptions;
use std::sync::Arc;

/// The service's name: the default process id and the stats file's
/// `service`.
pub const SERVICE: &str = "sepf-recorder";

/// The metadata record describing the recording.
pub const RECORDING_METADATA: &str = "sepf.recording";

/// Command line of `sepf-recorder`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "sepf-recorder",
    version,
    about = "Records every topic of a sepf stack into an MCAP file (contract bytes, zstd chunks)"
)]
pub struct Args {
    /// `--domain`, `--id` (default `sepf-recorder`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// The MCAP file to write (an existing one is kept: NAME-1.mcap, ... is written instead).
    #[arg(long, value_name = "FILE", required_unless_present = "view")]
    pub output: Option<PathBuf>,
    /// Serve a live view on the Foxglove WebSocket protocol at HOST:PORT
    /// (port 0: any free port, logged); open it in Foxglove with "Open connection".
    #[arg(long, value_name = "HOST:PORT")]
    pub view: Option<String>,
    /// Keep only the contract channels in the file (no Foxglove channels).
    #[arg(long)]
    pub no_foxglove: bool,
    /// Scheduling policy of every recorder thread: `idle` (SCHED_IDLE: any waking
    /// thread of the flight preempts it; on a loaded machine the recorder falls
    /// behind and drops, counted, before the flight does), `batch` or `other`.
    #[arg(long, default_value = "idle", value_parser = ["idle", "batch", "other"])]
    pub sched: String,
    /// Niceness (0..=19) with `--sched batch` or `other`.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub nice: i32,
    /// The filter's parameters (TOML, as the filter's --params; unnamed ones are the
    /// defaults): the view draws the SEPF surfaces with them. Attached to the recording.
    #[arg(long, value_name = "P.toml")]
    pub sepf_params: Option<PathBuf>,
    /// Longest time between two finished chunks, ms: at most this much is lost when killed.
    #[arg(long, default_value_t = 1000)]
    pub chunk_ms: u64,
    /// Samples queued for the disk before new ones are dropped (and counted).
    #[arg(long, default_value_t = 1024)]
    pub queue: usize,
    /// Cloud buffers in flight to the disk (each grows once to the largest cloud).
    #[arg(long, default_value_t = 8)]
    pub cloud_buffers: usize,
    /// A file to keep in the recording as an attachment (e.g. the filter's --params file).
    #[arg(long, value_name = "FILE")]
    pub attach: Vec<PathBuf>,
    /// KEY=VALUE for the recording's metadata (e.g. filter.scenario=builtin:demo_room).
    #[arg(long, value_name = "KEY=VALUE")]
    pub meta: Vec<String>,
}

/// Bad arguments (exit status 2); the message names the flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A flag's value breaks its rule (or `--domain` is missing).
    #[error(transparent)]
    Arg(#[from] ArgError),
}

/// Everything [`run`] needs, resolved and validated.
#[derive(Debug, Clone)]
pub struct Config {
    /// iceoryx2 domain.
    pub domain: String,
    /// Process id.
    pub id: String,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// The file asked for, when recording.
    pub output: Option<PathBuf>,
    /// Where the live view listens: (host, port).
    pub view: Option<(String, u16)>,
    /// Whether the file also gets the Foxglove channels.
    pub foxglove_in_file: bool,
    /// The filter's parameters for the view's SEPF surfaces.
    pub sepf_params: sepf::Params,
    /// Scheduling policy (`libc::SCHED_*`) and niceness to take before any
    /// thread starts.
    pub sched: (i32, i32),
    /// How the writer thread runs.
    pub chunk_period: Duration,
    /// Queue length, samples.
    pub queue: usize,
    /// Cloud buffers.
    pub cloud_buffers: usize,
    /// Files to attach: (name in the recording, contents).
    pub attachments: Vec<(String, Vec<u8>)>,
    /// The `--meta` pairs.
    pub meta: BTreeMap<String, String>,
    /// `SEPF_STATS_DIR`, if set.
    pub stats_dir: Option<PathBuf>,
}

impl Config {
    /// Resolves `args` with the environment read through `env`:
    /// `SEPF_DOMAIN`, `SEPF_PROCESS_ID`, `SEPF_STATS_DIR`. Attached files
    /// are read here, so a missing one is a usage error naming it.
    pub fn resolve(args: Args, env: impl Fn(&str) -> Option<String>) -> Result<Self, ConfigError> {
        let Identity {
            domain,
            id,
            heartbeat,
        } = args.identity.resolve(SERVICE, &env)?;
        if args.chunk_ms == 0 || args.chunk_ms > 60_000 {
            return Err(ArgError::invalid(
                "--chunk-ms",
                format!("{} must be in 1..=60000", args.chunk_ms),
            )
            .into());
        }
        if args.queue == 0 || args.cloud_buffers == 0 {
            return Err(ArgError::invalid(
                if args.queue == 0 {
                    "--queue"
                } else {
                    "--cloud-buffers"
                },
                "must be > 0",
            )
            .into());
        }
        if args
            .output
            .as_ref()
            .is_some_and(|o| o.as_os_str().is_empty())
        {
            return Err(ArgError::invalid("--output", "must name a file").into());
        }
        let view = args.view.as_deref().map(parse_view).transpose()?;
        let mut attachments = Vec::new();
        let mut sepf_params = sepf::Params::default();
        if let Some(path) = &args.sepf_params {
            let text = std::fs::read_to_string(path).map_err(|e| {
                ArgError::invalid(
                    "--sepf-params",
                    format!("{}: cannot be read: {e}", path.display()),
                )
            })?;
            sepf_params = toml::from_str::<sepf::Params>(&text)
                .map_err(|e| e.to_string())
                .and_then(|p| p.validate().map(|()| p).map_err(|e| e.to_string()))
                .map_err(|e| {
                    ArgError::invalid(
                        "--sepf-params",
                        format!("{}: {}", path.display(), e.trim_end().replace('\n', " ")),
                    )
                })?;
            attachments.push((path.display().to_string(), text.into_bytes()));
        }
        for path in &args.attach {
            let data = std::fs::read(path).map_err(|e| {
                ArgError::invalid(
                    "--attach",
                    format!("{}: cannot be read: {e}", path.display()),
                )
            })?;
            attachments.push((path.display().to_string(), data));
        }
        let mut meta = BTreeMap::new();
        for pair in &args.meta {
            let Some((key, value)) = pair.split_once('=').filter(|(k, _)| !k.is_empty()) else {
                return Err(
                    ArgError::invalid("--meta", format!("{pair:?}: must be KEY=VALUE")).into(),
                );
            };
            meta.insert(key.to_owned(), value.to_owned());
        }
        Ok(Self {
            domain,
            id,
            heartbeat,
            output: args.output,
            view,
            foxglove_in_file: !args.no_foxglove,
            sepf_params,
            sched: (
                match args.sched.as_str() {
                    "idle" => libc::SCHED_IDLE,
                    "batch" => libc::SCHED_BATCH,
                    _ => libc::SCHED_OTHER,
                },
                args.nice,
            ),
            chunk_period: Duration::from_millis(args.chunk_ms),
            queue: args.queue,
            cloud_buffers: args.cloud_buffers,
            attachments,
            meta,
            stats_dir: stats_dir(&env),
        })
    }
}

/// `HOST:PORT` of `--view` (`[::1]:PORT` for IPv6); the host must not be
/// empty, the port is 0 (any free one) to 65535.
fn parse_view(addr: &str) -> Result<(String, u16), ArgError> {
    let bad = |why: &str| ArgError::invalid("--view", format!("{addr:?}: {why}"));
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| bad("must be HOST:PORT, e.g. 127.0.0.1:8765"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(bad(
            "the host is empty (127.0.0.1 serves this machine only)",
        ));
    }
    let port = port
        .parse::<u16>()
        .map_err(|_| bad("the port must be a number in 0..=65535"))?;
    Ok((host.to_owned(), port))
}

/// What a clean run ended with.
pub use sepf_node::service::Report;
/// [`run`] failed: `Usage` (the file cannot be created), `Setup`, or
/// `Runtime` (a write error: the message names the file).
pub use sepf_node::service::RunError;

/// `path`, or when a regular file is there already, the first of
/// `STEM-1.EXT`, `STEM-2.EXT`, ... that is not; created exclusively, so two
/// recorders never share a file. A path that is not a regular file (a
/// device, a pipe) is opened as it is.
pub fn create_output(path: &Path) -> std::io::Result<(PathBuf, File)> {
    if path.exists() && !path.is_file() {
        return OpenOptions::new()
            .write(true)
            .open(path)
            .map(|f| (path.to_owned(), f));
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
    let ext = path.extension().map(|s| s.to_string_lossy().into_owned());
    for n in 0u32.. {
        let candidate = if n == 0 {
            path.to_owned()
        } else {
            let name = match &ext {
                Some(ext) => format!("{}-{n}.{ext}", stem.as_deref().unwrap_or("")),
                None => format!("{}-{n}", stem.as_deref().unwrap_or("")),
            };
            path.with_file_name(name)
        };
        match OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&candidate)
        {
            Ok(file) => return Ok((candidate, file)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    unreachable!("u32 names run out only after 4 billion recordings")
}

/// Per-topic counts of the loop.
#[derive(Debug, Default, Clone, Copy)]
struct TopicCounts {
    queued: u64,
    dropped: u64,
}

/// Copies each queued sample of `subscriber` into the queue.
fn record_fixed<T: Message>(
    subscriber: &Subscriber<T>,
    queue: &RecordQueue,
    counts: &mut TopicCounts,
) -> Result<(), RunError> {
    let topic = T::TOPIC.id.index();
    subscriber
        .for_each(|r: Received<T>| {
            let payload = payload_bytes(&r.msg);
            let mut bytes = [0u8; FIXED_MAX];
            bytes[..payload.len()].copy_from_slice(payload);
            let record = Record::Fixed {
                topic,
                header: Times {
                    sequence: r.msg.seq() as u32,
                    log_time: r.received_ns,
                    publish_time: published_ns(payload),
                },
                bytes,
                len: payload.len(),
            };
            if queue.push(record) {
                counts.queued += 1;
            } else {
                counts.dropped += 1;
            }
        })
        .map(|_| ())
        .map_err(|e| RunError::Runtime(format!("{}: {e}", T::TOPIC.service)))
}

/// `stamp_published_ns` of a contract payload: every payload starts with
/// `seq`, `stamp_taken_ns`, `stamp_published_ns` (u64 each).
fn published_ns(payload: &[u8]) -> u64 {
    payload
        .get(16..24)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .unwrap_or(0)
}

/// A port of `topic` could not be opened.
fn port_error(topic: &'static str) -> impl Fn(sepf_node::PortError) -> RunError {
    move |e| RunError::setup(topic, e)
}

/// Takes `(policy, nice)` for this thread before any other starts: Linux
/// keeps both per thread, and the writer thread and the view's server
/// threads inherit them. SCHED_IDLE is the default because a recorder at
/// normal priority on two cores moved the filter's end-to-end p99 by x1.87
/// at 100k points, 30 Hz (bench/README.md); at SCHED_IDLE by x0.90, the
/// recorder dropping 1.7 % of the clouds instead. A failure is logged, not
/// fatal: the recording matters less than the flight, not more.
fn set_priority((policy, nice): (i32, i32)) {
    if policy != libc::SCHED_OTHER {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: `param` is a valid sched_param for the call's duration;
        // pid 0 is this thread.
        if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
            tracing::warn!(
                "--sched: {} (running at the inherited policy)",
                std::io::Error::last_os_error()
            );
        }
    }
    if nice > 0 {
        // SAFETY: setpriority takes plain integers; `who = 0` is this thread.
        if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) } != 0 {
            tracing::warn!("--nice {nice}: {}", std::io::Error::last_os_error());
        }
    }
}

/// The view's SEPF surfaces at most this often (10 Hz): enough to watch,
/// a few hundred kB/s at most to a viewer.
pub const VIEW_SURFACES_PERIOD_NS: u64 = 100_000_000;

/// The live view: the Foxglove context its channels log into, and the
/// WebSocket server sending them.
struct View {
    context: Arc<foxglove::Context>,
    server: foxglove::WebSocketServerHandle,
}

/// The file to record into, created (`None` without `--output`).
fn open_output(config: &Config) -> Result<Option<(PathBuf, File)>, RunError> {
    let Some(output) = &config.output else {
        return Ok(None);
    };
    let (path, file) = create_output(output).map_err(|e| {
        RunError::Usage(format!(
            "--output {}: cannot be created: {e}",
            output.display()
        ))
    })?;
    if path != *output {
        tracing::warn!(
            "{} exists: recording to {} instead",
            output.display(),
            path.display()
        );
    }
    Ok(Some((path, file)))
}

/// The live view's server, listening (`None` without `--view`). Its
/// clients get messages from per-client queues that drop the oldest when a
/// client falls behind, so a stalled viewer never holds the recorder up.
fn start_view(config: &Config) -> Result<Option<View>, RunError> {
    let Some((host, port)) = &config.view else {
        return Ok(None);
    };
    let context = foxglove::Context::new();
    let server = foxglove::WebSocketServer::new()
        .name(format!("sepf ({})", config.domain))
        .bind(host.clone(), *port)
        .context(&context)
        .start_blocking()
        .map_err(|e| RunError::Usage(format!("--view {host}:{port}: cannot listen: {e}")))?;
    tracing::info!(
        "view: ws://{host}:{} (Foxglove: Open connection; layout in deploy/foxglove/)",
        server.port()
    );
    Ok(Some(View { context, server }))
}

/// The `sepf.recording` metadata record: the `--meta` pairs, and what a
/// reader needs to know about the recording.
fn recording_metadata(config: &Config, start_ns: u64) -> BTreeMap<String, String> {
    let mut recording = config.meta.clone();
    recording.insert("domain".into(), config.domain.clone());
    recording.insert("recorder_id".into(), config.id.clone());
    recording.insert(
        "contract".into(),
        "sepf v1 (crates/msgs/CONTRACT.md)".into(),
    );
    recording.insert(
        "clock".into(),
        "CLOCK_MONOTONIC ns; log_time = received by the recorder, publish_time = stamp_published_ns"
            .into(),
    );
    recording.insert("start_ns".into(), start_ns.to_string());
    recording.insert(
        "foxglove".into(),
        if config.foxglove_in_file {
            "channels /sepf/... and /tf (Foxglove schemas) beside the contract channels".into()
        } else {
            "off (--no-foxglove): contract channels only".into()
        },
    );
    recording
}

/// Runs the recorder until SIGINT/SIGTERM (or a write error); finishes the
/// file and writes the stats file at a clean exit. Never blocks outside the
/// `EventLoop`.
pub fn run(config: &Config) -> Result<Report, RunError> {
    let start_ns = monotonic_ns();
    set_priority(config.sched);
    let output = open_output(config)?;
    let path = output.as_ref().map(|(p, _)| p.clone());
    let view = start_view(config)?;
    let options = WriterOptions {
        queue_len: config.queue,
        cloud_buffers: config.cloud_buffers,
        chunk_period: config.chunk_period,
        metadata: vec![(
            RECORDING_METADATA.to_owned(),
            recording_metadata(config, start_ns),
        )],
        attachments: config
            .attachments
            .iter()
            .map(|(name, data)| (name.clone(), "text/plain".to_owned(), data.clone()))
            .collect(),
        foxglove: FoxgloveOutput {
            in_file: config.foxglove_in_file,
            view: view.as_ref().map(|v| Arc::clone(&v.context)),
            surfaces: view.as_ref().map(|_| SurfaceOptions {
                params: config.sepf_params,
                min_period_ns: VIEW_SURFACES_PERIOD_NS,
            }),
        },
    };
    let (queue, handle) = writer::spawn(output.map(|(p, f)| (f, p)), options)
        .map_err(|e| RunError::Runtime(format!("recording stopped: {e}")))?;

    let Some(ctx) =
        open_node(&config.domain, &config.id).map_err(|e| RunError::Setup(e.to_string()))?
    else {
        drop(queue);
        handle.join();
        return Ok(Report::terminated_during_setup(&config.id, SERVICE));
    };
    let clouds = ctx
        .cloud_subscriber()
        .map_err(port_error("sensor/points"))?;
    let commands = ctx
        .subscriber::<OperatorCommand>()
        .map_err(port_error("operator/command"))?;
    let states = ctx
        .subscriber::<VehicleState>()
        .map_err(port_error("vehicle/state"))?;
    let references = ctx
        .subscriber::<VelocityReference>()
        .map_err(port_error("filter/reference"))?;
    let health = ctx
        .subscriber::<Heartbeat>()
        .map_err(port_error("stack/health"))?;
    let event_loop = EventLoop::with_heartbeat(&ctx, config.heartbeat)
        .map_err(|e| RunError::setup("event loop", e))?;
    event_loop.track_cloud(&clouds);
    event_loop.track(&commands);
    event_loop.track(&states);
    event_loop.track(&references);
    event_loop.track(&health);
    let attach = |e| RunError::setup("attach", e);
    let cloud_wake = event_loop.attach(&clouds).map_err(attach)?;
    let command_wake = event_loop.attach(&commands).map_err(attach)?;
    let state_wake = event_loop.attach(&states).map_err(attach)?;
    let reference_wake = event_loop.attach(&references).map_err(attach)?;
    let health_wake = event_loop.attach(&health).map_err(attach)?;
    // Checks the writer's health, and takes a vehicle state kept as history
    // (it arrives without a notification).
    let tick = event_loop
        .attach_interval(Duration::from_millis(100))
        .map_err(attach)?;

    let mut counts = [TopicCounts::default(); CONTRACT_CHANNELS.len()];
    let mut fatal: Option<RunError> = None;
    event_loop.set_ready();
    match &path {
        Some(path) => tracing::info!(
            "started: domain {} id {} recording to {} (zstd chunks every {} ms at most{})",
            config.domain,
            config.id,
            path.display(),
            config.chunk_period.as_millis(),
            if config.foxglove_in_file {
                ", Foxglove channels too"
            } else {
                ", contract channels only"
            }
        ),
        None => tracing::info!(
            "started: domain {} id {} live view only (no --output: nothing is recorded)",
            config.domain,
            config.id
        ),
    }
    tracing::info!("ready");

    let exit = event_loop.run(|wake| {
        let result = (|| -> Result<(), RunError> {
            if wake.fired(&cloud_wake) {
                let c = &mut counts[0];
                while let Some(cloud) = clouds
                    .receive()
                    .map_err(|e| RunError::Runtime(format!("sensor/points: {e}")))?
                {
                    let Some(mut buffer) = queue.cloud_buffer() else {
                        c.dropped += 1;
                        continue;
                    };
                    buffer.clear();
                    // Read in place from shared memory: the one copy is into
                    // the pool's buffer (no allocation once it has grown).
                    buffer.extend_from_slice(header_bytes(cloud.header()));
                    buffer.extend_from_slice(point_bytes(cloud.points()));
                    let record = Record::Cloud {
                        header: Times {
                            sequence: cloud.header().seq as u32,
                            log_time: cloud.received_ns(),
                            publish_time: cloud.header().stamp_published_ns,
                        },
                        buffer,
                    };
                    if queue.push(record) {
                        c.queued += 1;
                    } else {
                        c.dropped += 1;
                    }
                }
            }
            if wake.fired(&command_wake) {
                record_fixed(&commands, &queue, &mut counts[1])?;
            }
            if wake.fired(&state_wake) {
                record_fixed(&states, &queue, &mut counts[2])?;
            }
            if wake.fired(&reference_wake) {
                record_fixed(&references, &queue, &mut counts[3])?;
            }
            if wake.fired(&health_wake) {
                record_fixed(&health, &queue, &mut counts[4])?;
            }
            if wake.fired(&tick) {
                record_fixed(&states, &queue, &mut counts[2])?;
                if let Some(failure) = handle.failure() {
                    return Err(RunError::Runtime(format!(
                        "recording stopped: {failure} (the stack's other processes go on)"
                    )));
                }
            }
            Ok(())
        })();
        match result {
            Ok(()) => Flow::Continue,
            Err(e) => {
                fatal = Some(e);
                Flow::Stop
            }
        }
    });
    drop(queue);
    let written = handle.join();
    if let Some(e) = fatal {
        tracing::error!("{e}");
        return Err(e);
    }
    let exit = exit.map_err(|e| RunError::Runtime(e.to_string()))?;

    let duration_s = monotonic_ns().saturating_sub(start_ns) as f64 * 1e-9;
    let seq_stats: [SeqStats; 5] = [
        clouds.stats(),
        commands.stats(),
        states.stats(),
        references.stats(),
        health.stats(),
    ];
    let mut topics = serde_json::Map::new();
    for (i, channel) in CONTRACT_CHANNELS.iter().enumerate() {
        topics.insert(
            channel.topic.to_owned(),
            json!({
                "received": seq_stats[i].received,
                "lost": seq_stats[i].lost,
                "restarts": seq_stats[i].restarts,
                "recorded": written.written[i],
                "dropped": counts[i].dropped,
            }),
        );
    }
    let view_port = view.as_ref().map(|v| v.server.port());
    if let Some(view) = view {
        view.server.stop().wait_blocking();
    }
    let file_bytes = path
        .as_ref()
        .and_then(|p| std::fs::metadata(p).ok())
        .map_or(0, |m| m.len());
    let file = path.as_ref().map(|p| p.display().to_string());
    let stats = json!({
        "id": config.id,
        "pid": std::process::id(),
        "service": SERVICE,
        "file": file,
        "view_port": view_port,
        "foxglove_written": written.foxglove_written,
        "duration_s": duration_s,
        "topics": topics,
        "chunks": written.chunks_flushed,
        "payload_bytes": written.payload_bytes,
        "file_bytes": file_bytes,
        "finished": written.finished,
    });
    tracing::info!(
        "stopped ({exit:?}) after {duration_s:.1} s: {} written ({} bytes), recorded {:?}, dropped {:?}",
        file.as_deref().unwrap_or("nothing"),
        file_bytes,
        written.written,
        counts.map(|c| c.dropped),
    );
    let stats_file = write_stats_into(config.stats_dir.as_deref(), &config.id, &stats)?;
    Ok(Report {
        exit: Some(exit),
        stats,
        stats_file,
    })
}

/// The binary: resolve the configuration from `args` and the process
/// environment, run, and return the exit status (0 clean stop, 2 bad
/// arguments or an output that cannot be created, 3 IPC setup, 1 a write
/// error).
pub fn main_with(args: Args) -> i32 {
    sepf_node::logging::init();
    run_main(
        "error: ",
        Config::resolve(args, |k| std::env::var(k).ok()),
        |config| run(&config),
        |report| {
            if let Some(path) = report.stats_file {
                tracing::info!("stats: {}", path.display());
            }
            exit_code::OK
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resolve(extra: &[&str]) -> Result<Config, ConfigError> {
        let mut argv = vec!["sepf-recorder", "--domain", "d", "--output", "x.mcap"];
        argv.extend_from_slice(extra);
        Config::resolve(Args::try_parse_from(argv).unwrap(), |_| None)
    }

    #[test]
    fn bad_values_name_their_flag() {
        for (args, flag) in [
            (&["--chunk-ms", "0"][..], "--chunk-ms"),
            (&["--queue", "0"][..], "--queue"),
            (&["--cloud-buffers", "0"][..], "--cloud-buffers"),
            (&["--meta", "novalue"][..], "--meta"),
            (&["--meta", "=v"][..], "--meta"),
            (&["--attach", "/nonexistent/p.toml"][..], "--attach"),
        ] {
            let e = resolve(args).unwrap_err().to_string();
            assert!(e.starts_with(flag), "{args:?}: {e}");
        }
        let c = resolve(&["--meta", "a=b=c"]).unwrap();
        assert_eq!(c.meta["a"], "b=c");
        assert_eq!(c.chunk_period, Duration::from_secs(1));
    }

    #[test]
    fn view_and_parameter_flags_are_checked_and_named() {
        let c = resolve(&["--view", "127.0.0.1:0"]).unwrap();
        assert_eq!(c.view, Some(("127.0.0.1".to_owned(), 0)));
        assert!(c.foxglove_in_file);
        assert_eq!(
            resolve(&["--view", "[::1]:8765"]).unwrap().view,
            Some(("::1".to_owned(), 8765))
        );
        for bad in ["8765", ":8765", "host:99999", "host:x"] {
            let e = resolve(&["--view", bad]).unwrap_err().to_string();
            assert!(e.starts_with("--view"), "{bad}: {e}");
        }
        // A view alone needs no file; neither is refused by clap.
        let view_only = Args::try_parse_from(["sepf-recorder", "--domain", "d", "--view", "h:1"]);
        assert!(view_only.unwrap().output.is_none());
        assert!(Args::try_parse_from(["sepf-recorder", "--domain", "d"]).is_err());

        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("p.toml");
        std::fs::write(&good, "d_s = 0.8\naggregate = \"sum\"\n").unwrap();
        let c = resolve(&["--sepf-params", good.to_str().unwrap()]).unwrap();
        assert_eq!(c.sepf_params.d_s, 0.8);
        assert_eq!(c.sepf_params.r_u, sepf::Params::default().r_u);
        assert_eq!(c.attachments.len(), 1, "the parameters are attached");
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "d_s = -1.0\n").unwrap();
        let e = resolve(&["--sepf-params", bad.to_str().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--sepf-params") && e.contains("bad.toml") && e.contains("d_s"),
            "{e}"
        );
        std::fs::write(&bad, "no_such = 1\n").unwrap();
        let e = resolve(&["--sepf-params", bad.to_str().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no_such"), "{e}");
    }

    #[test]
    fn an_existing_recording_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flight.mcap");
        let (first, _) = create_output(&path).unwrap();
        assert_eq!(first, path);
        std::fs::write(&path, b"earlier flight").unwrap();
        let (second, _) = create_output(&path).unwrap();
        assert_eq!(second, dir.path().join("flight-1.mcap"));
        let (third, _) = create_output(&path).unwrap();
        assert_eq!(third, dir.path().join("flight-2.mcap"));
        assert_eq!(std::fs::read(&path).unwrap(), b"earlier flight");
    }

    #[test]
    fn published_stamp_is_the_third_word() {
        let r = VelocityReference {
            stamp_published_ns: 0x0102_0304_0506_0708,
            ..Default::default()
        };
        assert_eq!(published_ns(payload_bytes(&r)), 0x0102_0304_0506_0708);
    }
}
