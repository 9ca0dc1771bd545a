//! The recorder's loop over iceoryx2: take every sample of the five
//! contract topics, copy its bytes into the writer's queue ([`crate::writer`]
//! does the disk and the view on its own thread). Everything waits in the
//! node crate's `EventLoop`, so SIGINT/SIGTERM end it cleanly;
//! [`RecorderLoop`] holds what lives between wake-ups and its methods are
//! the loop body.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use serde_json::{json, Value};

use sepf_foxglove::SurfaceOptions;
use sepf_msgs::{monotonic_ns, Heartbeat, OperatorCommand, VehicleState, VelocityReference};
use sepf_node::service::{
    open_node, write_stats_into, LoopFailure, Report, RunError, ServiceFailure, SetupError,
};
use sepf_node::{
    exit_code, Attachment, CloudSubscriber, EventLoop, Flow, LoopExit, Message, NodeContext,
    Received, SeqStats, Subscriber, Wake,
};

use crate::channels::{header_bytes, payload_bytes, point_bytes, CONTRACT_CHANNELS};
use crate::config::Config;
use crate::writer::{
    self, FoxgloveOutput, Record, RecordQueue, Times, WriteFailure, WriterHandle, WriterOptions,
    WriterStats, FIXED_MAX,
};
use crate::{RECORDING_METADATA, SERVICE};

/// The view's SEPF surfaces at most this often (10 Hz): enough to watch,
/// a few hundred kB/s at most to a viewer.
pub const VIEW_SURFACES_PERIOD_NS: u64 = 100_000_000;

/// How often the loop checks the writer's health and polls `vehicle/state`.
const TICK: Duration = Duration::from_millis(100);

/// The number of contract topics, one count of each per topic id.
const TOPICS: usize = CONTRACT_CHANNELS.len();

/// The recorder could not run; each kind has its exit status
/// ([`ServiceError::exit_code`]).
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The `--output` file cannot be created (exit 2: the argument names a
    /// file that cannot be written).
    #[error("--output {}: cannot be created: {source}", path.display())]
    Output {
        /// The file asked for.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The `--view` address cannot be listened on (exit 2).
    #[error("--view {host}:{port}: cannot listen: {source}")]
    View {
        /// The host asked for.
        host: String,
        /// The port asked for.
        port: u16,
        /// Why.
        #[source]
        source: foxglove::FoxgloveError,
    },
    /// iceoryx2 setup failed: node, ports, event loop (exit 3).
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The file's header, channels or attachments could not be written, or
    /// the writer thread not started (exit 1).
    #[error("runtime: recording stopped: {0}")]
    WriterStart(#[source] WriteFailure),
    /// The writer thread stopped on a write error, e.g. a full disk (exit 1;
    /// only the recorder stops).
    #[error("runtime: recording stopped: {0} (the stack's other processes go on)")]
    Write(#[source] WriteFailure),
    /// Taking samples or the event loop failed (exit 1).
    #[error(transparent)]
    Loop(#[from] LoopFailure),
    /// The stats file could not be written (exit 1).
    #[error(transparent)]
    Stats(#[from] RunError),
}

impl ServiceError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::Output { .. } | Self::View { .. } => exit_code::USAGE,
            Self::Setup(_) => exit_code::SETUP,
            Self::WriterStart(_) | Self::Write(_) | Self::Loop(_) => exit_code::FAILURE,
            Self::Stats(e) => e.exit_code(),
        }
    }
}

impl ServiceFailure for ServiceError {
    fn exit_code(&self) -> i32 {
        ServiceError::exit_code(self)
    }
}

/// `sensor/points`.
const CLOUDS: &str = sepf_msgs::SENSOR_POINTS.service;

/// The recorder's subscribers, one per contract topic.
pub struct RecorderPorts {
    /// `sensor/points`.
    pub clouds: CloudSubscriber,
    /// `operator/command`.
    pub commands: Subscriber<OperatorCommand>,
    /// `vehicle/state`.
    pub states: Subscriber<VehicleState>,
    /// `filter/reference`.
    pub references: Subscriber<VelocityReference>,
    /// `stack/health`.
    pub health: Subscriber<Heartbeat>,
}

impl RecorderPorts {
    /// Opens the five subscribers on `ctx`, in topic-id order; the first
    /// that finds its topic full (no subscriber slot left) fails naming it.
    pub fn open(ctx: &NodeContext) -> Result<Self, SetupError> {
        Ok(Self {
            clouds: ctx.cloud_subscriber().map_err(SetupError::port(CLOUDS))?,
            commands: subscriber(ctx)?,
            states: subscriber(ctx)?,
            references: subscriber(ctx)?,
            health: subscriber(ctx)?,
        })
    }

    /// Lets the heartbeat report every subscriber's sequence counts.
    fn track(&self, event_loop: &EventLoop) {
        event_loop.track_cloud(&self.clouds);
        event_loop.track(&self.commands);
        event_loop.track(&self.states);
        event_loop.track(&self.references);
        event_loop.track(&self.health);
    }

    /// The sequence counts of every topic, by topic id.
    fn seq_stats(&self) -> [SeqStats; TOPICS] {
        [
            self.clouds.stats(),
            self.commands.stats(),
            self.states.stats(),
            self.references.stats(),
            self.health.stats(),
        ]
    }
}

/// The subscriber of `T`'s topic, a failure naming the topic.
fn subscriber<T: Message>(ctx: &NodeContext) -> Result<Subscriber<T>, SetupError> {
    ctx.subscriber::<T>()
        .map_err(SetupError::port(T::TOPIC.service))
}

/// What wakes the loop: each subscriber's notifications, and the tick.
struct Wakes<'w, 'a> {
    clouds: Attachment<'w, 'a>,
    commands: Attachment<'w, 'a>,
    states: Attachment<'w, 'a>,
    references: Attachment<'w, 'a>,
    health: Attachment<'w, 'a>,
    /// Checks the writer's health, and takes a vehicle state kept as
    /// history (it arrives without a notification).
    tick: Attachment<'w, 'static>,
}

impl<'w, 'a> Wakes<'w, 'a> {
    /// Attaches every port of `ports` and the tick to `event_loop`.
    fn attach(event_loop: &'w EventLoop, ports: &'a RecorderPorts) -> Result<Self, SetupError> {
        let attach = SetupError::event_loop("attach");
        Ok(Self {
            clouds: event_loop.attach(&ports.clouds).map_err(&attach)?,
            commands: event_loop.attach(&ports.commands).map_err(&attach)?,
            states: event_loop.attach(&ports.states).map_err(&attach)?,
            references: event_loop.attach(&ports.references).map_err(&attach)?,
            health: event_loop.attach(&ports.health).map_err(&attach)?,
            tick: event_loop.attach_interval(TICK).map_err(&attach)?,
        })
    }
}

/// The recorder between wake-ups: the writer's queue and thread, and how
/// many samples of each topic were queued or dropped. [`RecorderLoop::on_wake`]
/// is the loop body [`run`] calls; it never waits (a full queue drops).
pub struct RecorderLoop {
    queue: RecordQueue,
    writer: WriterHandle,
    /// Per topic id.
    counts: [TopicCounts; TOPICS],
}

/// Per-topic counts of the loop.
#[derive(Debug, Default, Clone, Copy)]
struct TopicCounts {
    queued: u64,
    dropped: u64,
}

/// What the recording came to, read once the writer thread has ended.
struct Recorded {
    /// The writer thread's counts.
    written: WriterStats,
    /// Samples dropped by the loop (queue full, no cloud buffer), per topic id.
    dropped: [u64; TOPICS],
}

impl RecorderLoop {
    /// The loop feeding the writer thread behind `queue` and `writer`.
    fn new(queue: RecordQueue, writer: WriterHandle) -> Self {
        Self {
            queue,
            writer,
            counts: [TopicCounts::default(); TOPICS],
        }
    }

    /// One wake-up: every topic that fired, in topic-id order, then the
    /// tick. Stops at the first failure.
    fn on_wake(
        &mut self,
        wake: &Wake<'_>,
        wakes: &Wakes<'_, '_>,
        ports: &RecorderPorts,
    ) -> Result<(), ServiceError> {
        if wake.fired(&wakes.clouds) {
            self.on_clouds(&ports.clouds)?;
        }
        if wake.fired(&wakes.commands) {
            self.on_samples(&ports.commands)?;
        }
        if wake.fired(&wakes.states) {
            self.on_samples(&ports.states)?;
        }
        if wake.fired(&wakes.references) {
            self.on_samples(&ports.references)?;
        }
        if wake.fired(&wakes.health) {
            self.on_samples(&ports.health)?;
        }
        if wake.fired(&wakes.tick) {
            self.on_tick(&ports.states)?;
        }
        Ok(())
    }

    /// Queues every cloud waiting in `clouds`. Each is read in place from
    /// shared memory: the one copy is into a buffer of the writer's pool
    /// (no allocation once it has grown); no free buffer drops the cloud.
    pub fn on_clouds(&mut self, clouds: &CloudSubscriber) -> Result<(), LoopFailure> {
        let c = &mut self.counts[sepf_msgs::SENSOR_POINTS.id.index()];
        while let Some(cloud) = clouds.receive().map_err(LoopFailure::receive(CLOUDS))? {
            let Some(mut buffer) = self.queue.cloud_buffer() else {
                c.dropped += 1;
                continue;
            };
            buffer.clear();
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
            c.count(self.queue.push(record));
        }
        Ok(())
    }

    /// Queues a copy of each sample waiting in `subscriber` (fixed-size
    /// payloads: copied into the record itself, no allocation).
    pub fn on_samples<T: Message>(
        &mut self,
        subscriber: &Subscriber<T>,
    ) -> Result<(), LoopFailure> {
        let topic = T::TOPIC.id.index();
        let (queue, c) = (&self.queue, &mut self.counts[topic]);
        subscriber
            .for_each(|r: Received<T>| c.count(queue.push(fixed_record(topic, &r))))
            .map_err(LoopFailure::receive(T::TOPIC.service))?;
        Ok(())
    }

    /// The tick: takes a `vehicle/state` kept as history (it came before
    /// this process subscribed, without a notification), then stops the
    /// recorder if the writer thread has failed.
    pub fn on_tick(&mut self, states: &Subscriber<VehicleState>) -> Result<(), ServiceError> {
        self.on_samples(states)?;
        match self.writer.failure() {
            Some(failure) => Err(ServiceError::Write(failure)),
            None => Ok(()),
        }
    }

    /// Closes the queue, which tells the writer thread to finish the file,
    /// and waits for it.
    fn finish(self) -> Recorded {
        drop(self.queue);
        Recorded {
            written: self.writer.join(),
            dropped: self.counts.map(|c| c.dropped),
        }
    }
}

impl TopicCounts {
    /// One sample queued (`true`) or dropped.
    fn count(&mut self, queued: bool) {
        if queued {
            self.queued += 1;
        } else {
            self.dropped += 1;
        }
    }
}

/// The record of one fixed-size sample of `topic`: its contract bytes, the
/// receive time as `log_time` and its `stamp_published_ns` as
/// `publish_time`.
fn fixed_record<T: Message>(topic: usize, r: &Received<T>) -> Record {
    let payload = payload_bytes(&r.msg);
    let mut bytes = [0u8; FIXED_MAX];
    bytes[..payload.len()].copy_from_slice(payload);
    Record::Fixed {
        topic,
        header: Times {
            sequence: r.msg.seq() as u32,
            log_time: r.received_ns,
            publish_time: published_ns(payload),
        },
        bytes,
        len: payload.len(),
    }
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

/// Runs the recorder until SIGINT/SIGTERM (or a write error); finishes the
/// file and writes the stats file at a clean exit. Never blocks outside the
/// `EventLoop`. The priority is taken first, before the writer's and the
/// view's threads start (they inherit it).
pub fn run(config: &Config) -> Result<Report, ServiceError> {
    let start_ns = monotonic_ns();
    set_priority(config.sched);
    let output = open_output(config)?;
    let path = output.as_ref().map(|(p, _)| p.clone());
    let view = start_view(config)?;
    let options = writer_options(config, start_ns, view.as_ref());
    let (queue, writer) =
        writer::spawn(output.map(|(p, f)| (f, p)), options).map_err(ServiceError::WriterStart)?;
    let mut recorder = RecorderLoop::new(queue, writer);

    let identity = &config.identity;
    let Some(ctx) = open_node(&identity.domain, &identity.id).map_err(SetupError::Node)? else {
        recorder.finish();
        return Ok(Report::terminated_during_setup(&identity.id, SERVICE));
    };
    let ports = RecorderPorts::open(&ctx)?;
    let event_loop = EventLoop::with_heartbeat(&ctx, identity.heartbeat)
        .map_err(SetupError::event_loop("event loop"))?;
    ports.track(&event_loop);
    let wakes = Wakes::attach(&event_loop, &ports)?;
    event_loop.set_ready();
    log_start(config, path.as_deref());
    tracing::info!("ready");

    let mut fatal: Option<ServiceError> = None;
    let exit = event_loop.run(|wake| match recorder.on_wake(wake, &wakes, &ports) {
        Ok(()) => Flow::Continue,
        Err(e) => {
            fatal = Some(e);
            Flow::Stop
        }
    });
    let recorded = recorder.finish();
    if let Some(e) = fatal {
        tracing::error!("{e}");
        return Err(e);
    }
    let exit = exit.map_err(LoopFailure::Loop)?;

    let summary = RunSummary::new(start_ns, path.as_deref(), view, ports.seq_stats(), recorded);
    let stats = summary.stats_json(config);
    summary.log(exit);
    let stats_file = write_stats_into(config.stats_dir.as_deref(), &identity.id, &stats)?;
    Ok(Report {
        exit: Some(exit),
        stats,
        stats_file,
    })
}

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

/// The live view: the Foxglove context its channels log into, and the
/// WebSocket server sending them.
struct View {
    context: Arc<foxglove::Context>,
    server: foxglove::WebSocketServerHandle,
}

/// The file to record into, created (`None` without `--output`).
fn open_output(config: &Config) -> Result<Option<(PathBuf, File)>, ServiceError> {
    let Some(output) = &config.output else {
        return Ok(None);
    };
    let (path, file) = create_output(output).map_err(|source| ServiceError::Output {
        path: output.clone(),
        source,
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
fn start_view(config: &Config) -> Result<Option<View>, ServiceError> {
    let Some((host, port)) = &config.view else {
        return Ok(None);
    };
    let context = foxglove::Context::new();
    let server = foxglove::WebSocketServer::new()
        .name(format!("sepf ({})", config.identity.domain))
        .bind(host.clone(), *port)
        .context(&context)
        .start_blocking()
        .map_err(|source| ServiceError::View {
            host: host.clone(),
            port: *port,
            source,
        })?;
    tracing::info!(
        "view: ws://{host}:{} (Foxglove: Open connection; layout in deploy/foxglove/)",
        server.port()
    );
    Ok(Some(View { context, server }))
}

/// How the writer thread runs: the queue and pool sizes, the chunk period,
/// the metadata and attachments it writes first, and where the Foxglove
/// messages go (the file, the view with its SEPF surfaces, or neither).
fn writer_options(config: &Config, start_ns: u64, view: Option<&View>) -> WriterOptions {
    WriterOptions {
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
            view: view.map(|v| Arc::clone(&v.context)),
            surfaces: view.map(|_| SurfaceOptions {
                params: config.sepf_params,
                min_period_ns: VIEW_SURFACES_PERIOD_NS,
            }),
        },
    }
}

/// The `sepf.recording` metadata record: the `--meta` pairs, and what a
/// reader needs to know about the recording.
fn recording_metadata(config: &Config, start_ns: u64) -> BTreeMap<String, String> {
    let mut recording = config.meta.clone();
    recording.insert("domain".into(), config.identity.domain.clone());
    recording.insert("recorder_id".into(), config.identity.id.clone());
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

/// The startup line: who, and where the recording goes.
fn log_start(config: &Config, path: Option<&Path>) {
    let identity = &config.identity;
    match path {
        Some(path) => tracing::info!(
            "started: domain {} id {} recording to {} (zstd chunks every {} ms at most{})",
            identity.domain,
            identity.id,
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
            identity.domain,
            identity.id
        ),
    }
}

/// A clean run's end, gathered once the writer thread has finished the
/// file and the view has stopped: what the stats file and the last log
/// line say.
struct RunSummary {
    duration_s: f64,
    /// The file written, if any.
    file: Option<String>,
    /// Its size at the end (0 without one, or when it cannot be read).
    file_bytes: u64,
    /// The port the view listened on, if any.
    view_port: Option<u16>,
    /// Sequence counts per topic id.
    seq: [SeqStats; TOPICS],
    recorded: Recorded,
}

impl RunSummary {
    /// Stops the view (waiting for its server) and reads the file's size.
    fn new(
        start_ns: u64,
        path: Option<&Path>,
        view: Option<View>,
        seq: [SeqStats; TOPICS],
        recorded: Recorded,
    ) -> Self {
        let duration_s = monotonic_ns().saturating_sub(start_ns) as f64 * 1e-9;
        let view_port = view.as_ref().map(|v| v.server.port());
        if let Some(view) = view {
            view.server.stop().wait_blocking();
        }
        Self {
            duration_s,
            file: path.map(|p| p.display().to_string()),
            file_bytes: path
                .and_then(|p| std::fs::metadata(p).ok())
                .map_or(0, |m| m.len()),
            view_port,
            seq,
            recorded,
        }
    }

    /// The stats file's content (the fields the crate doc lists).
    fn stats_json(&self, config: &Config) -> Value {
        let written = &self.recorded.written;
        let mut topics = serde_json::Map::new();
        for (i, channel) in CONTRACT_CHANNELS.iter().enumerate() {
            topics.insert(
                channel.topic.to_owned(),
                json!({
                    "received": self.seq[i].received,
                    "lost": self.seq[i].lost,
                    "restarts": self.seq[i].restarts,
                    "recorded": written.written[i],
                    "dropped": self.recorded.dropped[i],
                }),
            );
        }
        json!({
            "id": config.identity.id,
            "pid": std::process::id(),
            "service": SERVICE,
            "file": self.file,
            "view_port": self.view_port,
            "foxglove_written": written.foxglove_written,
            "duration_s": self.duration_s,
            "topics": topics,
            "chunks": written.chunks_flushed,
            "payload_bytes": written.payload_bytes,
            "file_bytes": self.file_bytes,
            "finished": written.finished,
        })
    }

    /// The last log line: why the loop ended, what went to the file and
    /// what was dropped.
    fn log(&self, exit: LoopExit) {
        tracing::info!(
            "stopped ({exit:?}) after {:.1} s: {} written ({} bytes), recorded {:?}, dropped {:?}",
            self.duration_s,
            self.file.as_deref().unwrap_or("nothing"),
            self.file_bytes,
            self.recorded.written.written,
            self.recorded.dropped,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn each_error_has_its_exit_status_and_names_its_cause() {
        let failure = WriteFailure {
            path: "/dev/full".into(),
            what: "writing",
            message: "No space left on device".into(),
        };
        let e = ServiceError::Write(failure.clone());
        assert_eq!(e.exit_code(), exit_code::FAILURE);
        assert_eq!(
            e.to_string(),
            "runtime: recording stopped: /dev/full: writing: No space left on device \
             (the stack's other processes go on)"
        );
        let e = ServiceError::WriterStart(failure);
        assert_eq!(e.exit_code(), exit_code::FAILURE);
        assert_eq!(
            e.to_string(),
            "runtime: recording stopped: /dev/full: writing: No space left on device"
        );
        let e = ServiceError::Output {
            path: "/no/such/dir/f.mcap".into(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        assert_eq!(e.exit_code(), exit_code::USAGE);
        assert!(
            e.to_string()
                .starts_with("--output /no/such/dir/f.mcap: cannot be created: "),
            "{e}"
        );
    }
}
