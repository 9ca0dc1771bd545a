//! The disk side of the recorder: an MCAP writer on its own thread, fed by a
//! bounded queue, so the subscriber loop never waits for the disk.
//!
//! - The queue holds at most `queue_len` samples; [`RecordQueue::push`] never
//!   blocks: a full queue drops the sample and the caller counts it.
//! - Clouds travel in buffers from a fixed pool (`cloud_buffers` of them,
//!   grown once to the largest cloud seen and then reused): once every
//!   buffer is in flight, further clouds are dropped, and no cloud is
//!   allocated per sample after the first few.
//! - A chunk is finished (and the file flushed) at least every
//!   `chunk_period`, so a recorder killed by SIGKILL leaves a file readable
//!   up to its last finished chunk: at most one period of samples is lost.
//! - The first write error (a full disk) ends the thread; the error is kept
//!   for the loop to report ([`WriterHandle::failure`]) and nothing after it
//!   is written.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;

use sepf_foxglove::{Converter, FoxgloveChannel, SurfaceOptions};
use sepf_msgs::TopicId;

use crate::channels::{CONTRACT_CHANNELS, CONTRACT_MESSAGE_ENCODING, CONTRACT_SCHEMA_ENCODING};

/// The largest fixed-size payload (`sepf.Heartbeat.v1`, 208 bytes) with
/// room to spare; a fixed sample travels inline, without a heap buffer.
pub const FIXED_MAX: usize = 256;

/// One sample on its way to the disk: its contract bytes and times.
// A fixed sample travels inline on purpose: boxing it would allocate per
// sample on the subscriber loop.
#[allow(clippy::large_enum_variant)]
pub enum Record {
    /// A fixed-size payload (every topic but `sensor/points`).
    Fixed {
        /// Index into [`CONTRACT_CHANNELS`] (the topic id).
        topic: usize,
        /// MCAP times and sequence.
        header: Times,
        /// The payload's bytes, `len` of them.
        bytes: [u8; FIXED_MAX],
        /// How many of `bytes` are the payload.
        len: usize,
    },
    /// A cloud: `sepf.CloudHeader.v1` then the `sepf.Point.v1` slice, in a
    /// buffer of the pool (given back once written).
    Cloud {
        /// MCAP times and sequence.
        header: Times,
        /// Header bytes then point bytes.
        buffer: Vec<u8>,
    },
}

/// The MCAP message header's fields (the channel comes from the topic).
#[derive(Debug, Clone, Copy)]
pub struct Times {
    /// The contract `seq`, truncated to MCAP's 32 bits (the full one is in
    /// the bytes).
    pub sequence: u32,
    /// When the recorder received it, monotonic ns.
    pub log_time: u64,
    /// The sample's `stamp_published_ns`.
    pub publish_time: u64,
}

/// How the writer thread is set up.
#[derive(Clone)]
pub struct WriterOptions {
    /// Samples the queue holds before it drops.
    pub queue_len: usize,
    /// Cloud buffers in the pool.
    pub cloud_buffers: usize,
    /// Longest time between two finished chunks.
    pub chunk_period: Duration,
    /// Metadata records written right after the header (name → key/value).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Attachments written right after the header: (name, media type, bytes).
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// The Foxglove messages: into the file, to the view, or nowhere.
    pub foxglove: FoxgloveOutput,
}

/// What the writer thread did, read once it ended.
#[derive(Debug, Default, Clone)]
pub struct WriterStats {
    /// Messages written per topic index.
    pub written: [u64; CONTRACT_CHANNELS.len()],
    /// Chunks finished on the period (the last one, at `finish`, not counted).
    pub chunks_flushed: u64,
    /// Bytes of contract payload written.
    pub payload_bytes: u64,
    /// Foxglove messages written into the file (every channel).
    pub foxglove_written: u64,
    /// Whether the summary (footer) was written: a clean end.
    pub finished: bool,
}

/// Why the recording stopped early.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{path}: {what}: {message}")]
pub struct WriteFailure {
    /// The file.
    pub path: String,
    /// What was being done.
    pub what: &'static str,
    /// The I/O or MCAP error.
    pub message: String,
}

/// The loop's end of the queue.
pub struct RecordQueue {
    records: SyncSender<Record>,
    free_clouds: Receiver<Vec<u8>>,
    recycle: SyncSender<Vec<u8>>,
}

impl RecordQueue {
    /// A buffer for a cloud, if the pool has one free.
    pub fn cloud_buffer(&self) -> Option<Vec<u8>> {
        self.free_clouds.try_recv().ok()
    }

    /// Queues `record` without waiting; `false` when the queue is full or
    /// the writer has stopped: the sample is dropped (a cloud's buffer goes
    /// back to the pool).
    pub fn push(&self, record: Record) -> bool {
        match self.records.try_send(record) {
            Ok(()) => true,
            Err(TrySendError::Full(Record::Cloud { buffer, .. })) => {
                // The pool's channel has room for every buffer.
                let _ = self.recycle.try_send(buffer);
                false
            }
            Err(_) => false,
        }
    }
}

/// The writer thread, seen from the loop.
pub struct WriterHandle {
    thread: Option<JoinHandle<WriterStats>>,
    failure: Arc<Mutex<Option<WriteFailure>>>,
    path: PathBuf,
}

impl WriterHandle {
    /// The error that stopped the writer, once there is one.
    pub fn failure(&self) -> Option<WriteFailure> {
        self.failure.lock().ok().and_then(|f| f.clone())
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Waits for the thread (the queue's sender must be dropped first, which
    /// tells it to finish the file).
    pub fn join(mut self) -> WriterStats {
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

/// `e` with its sources (mcap's I/O error says only "I/O error"; its
/// source says "No space left on device").
fn failure(path: &Path, what: &'static str, e: &dyn std::error::Error) -> WriteFailure {
    let mut message = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        message.push_str(": ");
        message.push_str(&cause.to_string());
        source = cause.source();
    }
    WriteFailure {
        path: path.display().to_string(),
        what,
        message,
    }
}

type McapFile = mcap::Writer<BufWriter<File>>;

/// Where the Foxglove messages of each sample go ([`sepf_foxglove`]).
#[derive(Clone, Default)]
pub struct FoxgloveOutput {
    /// Also write the Foxglove channels into the MCAP file.
    pub in_file: bool,
    /// The live view's context: every message is logged to its channels,
    /// and its WebSocket server sends them to whoever is connected (a slow
    /// client loses messages, never the recorder).
    pub view: Option<Arc<foxglove::Context>>,
    /// Draw the SEPF surfaces (view only: they are a picture of the
    /// parameters, not data worth keeping at 10 Hz).
    pub surfaces: Option<SurfaceOptions>,
}

impl FoxgloveOutput {
    fn enabled(&self) -> bool {
        self.in_file || self.view.is_some()
    }
}

/// The writer thread's outputs: the MCAP file (when recording) and the
/// Foxglove channels of the file and the view.
struct Outputs {
    mcap: Option<McapFile>,
    contract_ids: [u16; CONTRACT_CHANNELS.len()],
    foxglove: FoxgloveOutput,
    /// MCAP channel of each Foxglove channel, added on first use (clouds
    /// exist per sensor, once one is seen).
    file_channels: BTreeMap<FoxgloveChannel, u16>,
    /// MCAP schema of each Foxglove schema name.
    file_schemas: BTreeMap<String, u16>,
    view_channels: BTreeMap<FoxgloveChannel, Arc<foxglove::RawChannel>>,
}

/// What failed, and mcap's error.
type SinkError = (&'static str, mcap::McapError);

impl Outputs {
    /// The MCAP channel of `channel`, written on first use; `None` when the
    /// file takes no Foxglove channels.
    fn file_channel(&mut self, channel: FoxgloveChannel) -> Result<Option<u16>, SinkError> {
        let Some(mcap) = self.mcap.as_mut().filter(|_| self.foxglove.in_file) else {
            return Ok(None);
        };
        if let Some(id) = self.file_channels.get(&channel) {
            return Ok(Some(*id));
        }
        let schema = channel.schema();
        let schema_id = match self.file_schemas.get(&schema.name) {
            Some(id) => *id,
            None => {
                let id = mcap
                    .add_schema(&schema.name, &schema.encoding, &schema.data)
                    .map_err(|e| ("writing a schema", e))?;
                self.file_schemas.insert(schema.name.clone(), id);
                id
            }
        };
        let id = mcap
            .add_channel(
                schema_id,
                &channel.topic(),
                channel.message_encoding(),
                &BTreeMap::new(),
            )
            .map_err(|e| ("writing a channel", e))?;
        self.file_channels.insert(channel, id);
        Ok(Some(id))
    }

    /// The view's channel of `channel`, made on first use; `None` without
    /// a view.
    fn view_channel(&mut self, channel: FoxgloveChannel) -> Option<&Arc<foxglove::RawChannel>> {
        let context = self.foxglove.view.as_ref()?;
        match self.view_channels.entry(channel) {
            std::collections::btree_map::Entry::Occupied(e) => Some(e.into_mut()),
            std::collections::btree_map::Entry::Vacant(e) => {
                let built = foxglove::ChannelBuilder::new(channel.topic())
                    .message_encoding(channel.message_encoding())
                    .schema(channel.schema())
                    .context(context)
                    .build_raw();
                match built {
                    Ok(c) => Some(e.insert(c)),
                    Err(err) => {
                        // A view channel that cannot be made costs the view
                        // that topic, never the recording.
                        tracing::warn!("view: {}: {err}", channel.topic());
                        None
                    }
                }
            }
        }
    }

    /// The sample's contract bytes on its contract channel.
    fn contract(
        &mut self,
        topic: usize,
        times: Times,
        bytes: &[u8],
        stats: &mut WriterStats,
    ) -> Result<(), SinkError> {
        if let Some(mcap) = self.mcap.as_mut() {
            mcap.write_to_known_channel(&times.header(self.contract_ids[topic]), bytes)
                .map_err(|e| ("writing a message", e))?;
            stats.written[topic] += 1;
            stats.payload_bytes += bytes.len() as u64;
        }
        Ok(())
    }

    /// One Foxglove message of a sample, to the file and the view.
    fn foxglove(
        &mut self,
        channel: FoxgloveChannel,
        times: Times,
        data: &[u8],
        stats: &mut WriterStats,
    ) -> Result<(), SinkError> {
        if let Some(id) = self.file_channel(channel)? {
            if let Some(mcap) = self.mcap.as_mut() {
                mcap.write_to_known_channel(&times.header(id), data)
                    .map_err(|e| ("writing a message", e))?;
                stats.foxglove_written += 1;
            }
        }
        if let Some(view) = self.view_channel(channel) {
            view.log_with_meta(
                data,
                foxglove::PartialMetadata {
                    log_time: Some(times.log_time),
                },
            );
        }
        Ok(())
    }
}

impl Times {
    /// The MCAP message header on channel `channel_id`.
    fn header(&self, channel_id: u16) -> MessageHeader {
        MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: self.log_time,
            publish_time: self.publish_time,
        }
    }
}

/// A recording written in the caller's thread: the MCAP file (when there
/// is one) with the contract channels and the Foxglove channels, and the
/// view's channels. The recorder's writer thread runs one; the lockstep
/// runner (`sepf scenario run --record`) runs one per scenario, on the
/// simulated clock.
pub struct Recording {
    outputs: Outputs,
    converter: Converter,
    path: PathBuf,
    unflushed: bool,
    stats: WriterStats,
}

impl Recording {
    /// Writes the file's header, contract schemas and channels, metadata
    /// and attachments (when `output` is given: a file created at its
    /// path); without a file it only feeds the view.
    pub fn new(
        output: Option<(File, PathBuf)>,
        options: &WriterOptions,
    ) -> Result<Self, WriteFailure> {
        let path = output.as_ref().map(|(_, p)| p.clone()).unwrap_or_default();
        let mut contract_ids = [0u16; CONTRACT_CHANNELS.len()];
        let mcap = match output {
            Some((file, path)) => Some(open_mcap(file, &path, options, &mut contract_ids)?),
            None => None,
        };
        Ok(Self {
            outputs: Outputs {
                mcap,
                contract_ids,
                foxglove: options.foxglove.clone(),
                file_channels: BTreeMap::new(),
                file_schemas: BTreeMap::new(),
                view_channels: BTreeMap::new(),
            },
            converter: match options.foxglove.surfaces {
                Some(surfaces) => Converter::with_surfaces(surfaces),
                None => Converter::new(),
            },
            path,
            unflushed: false,
            stats: WriterStats::default(),
        })
    }

    fn fail(&self, (what, e): SinkError) -> WriteFailure {
        failure(&self.path, what, &e)
    }

    /// One sample of topic `topic` (its index, [`CONTRACT_CHANNELS`] order)
    /// as its contract bytes: on its contract channel, then its Foxglove
    /// messages.
    pub fn write(&mut self, topic: usize, times: Times, bytes: &[u8]) -> Result<(), WriteFailure> {
        self.write_inner(topic, times, bytes)
            .map_err(|e| self.fail(e))
    }

    fn write_inner(&mut self, topic: usize, times: Times, bytes: &[u8]) -> Result<(), SinkError> {
        let Self {
            outputs,
            converter,
            stats,
            ..
        } = self;
        outputs.contract(topic, times, bytes, stats)?;
        if outputs.foxglove.enabled() {
            let mut first_error = None;
            converter.convert(TopicId::ALL[topic], bytes, &mut |channel, data| {
                if first_error.is_none() {
                    first_error = outputs.foxglove(channel, times, data, stats).err();
                }
            });
            if let Some(e) = first_error {
                return Err(e);
            }
        }
        self.unflushed |= self.outputs.mcap.is_some();
        Ok(())
    }

    /// A Foxglove message made by the caller (e.g. a scenario's world as a
    /// scene), on `channel`.
    pub fn write_foxglove(
        &mut self,
        channel: FoxgloveChannel,
        times: Times,
        data: &[u8],
    ) -> Result<(), WriteFailure> {
        let Self { outputs, stats, .. } = self;
        outputs
            .foxglove(channel, times, data, stats)
            .map_err(|e| failure(&self.path, e.0, &e.1))?;
        self.unflushed |= self.outputs.mcap.is_some();
        Ok(())
    }

    /// Ends the current chunk (when anything was written since the last):
    /// everything so far is in the file, readable if the process dies.
    pub fn end_chunk(&mut self) -> Result<(), WriteFailure> {
        if let Some(mcap) = self.outputs.mcap.as_mut().filter(|_| self.unflushed) {
            mcap.flush()
                .map_err(|e| failure(&self.path, "finishing a chunk", &e))?;
            self.stats.chunks_flushed += 1;
            self.unflushed = false;
        }
        Ok(())
    }

    /// Writes the summary and the footer; what was written.
    pub fn finish(mut self) -> Result<WriterStats, WriteFailure> {
        if let Some(mcap) = self.outputs.mcap.as_mut() {
            mcap.finish()
                .map_err(|e| failure(&self.path, "writing the summary", &e))?;
            self.stats.finished = true;
        }
        Ok(self.stats)
    }
}

/// Opens the MCAP file (when `output` is given: already created at its
/// path), writes the header, schemas, channels, metadata and attachments,
/// and starts the thread. Without a file the thread only feeds the view.
pub fn spawn(
    output: Option<(File, PathBuf)>,
    options: WriterOptions,
) -> Result<(RecordQueue, WriterHandle), WriteFailure> {
    let path = output.as_ref().map(|(_, p)| p.clone()).unwrap_or_default();
    let mut recording = Recording::new(output, &options)?;
    let (records, incoming) = sync_channel(options.queue_len.max(1));
    let (recycle, free_clouds) = sync_channel(options.cloud_buffers.max(1));
    for _ in 0..options.cloud_buffers.max(1) {
        // Empty until the first cloud: they grow once to the cloud size.
        let _ = recycle.try_send(Vec::new());
    }
    let recycle_for_loop = recycle.clone();
    let shared_failure = Arc::new(Mutex::new(None));
    let thread_failure = Arc::clone(&shared_failure);
    let period = options.chunk_period;
    let thread = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || {
            let outcome = write_loop(&mut recording, &incoming, &recycle, period);
            let stats = recording.stats.clone();
            match outcome.and_then(|()| recording.finish()) {
                Ok(stats) => stats,
                Err(e) => {
                    if let Ok(mut slot) = thread_failure.lock() {
                        *slot = Some(e);
                    }
                    // The loop sees the failure and stops queueing; mcap's
                    // writer, dropped here, tries to finish once more and
                    // ignores what fails.
                    stats
                }
            }
        })
        .map_err(|e| failure(&path, "starting the writer thread", &e))?;
    Ok((
        RecordQueue {
            records,
            free_clouds,
            recycle: recycle_for_loop,
        },
        WriterHandle {
            thread: Some(thread),
            failure: shared_failure,
            path,
        },
    ))
}

/// The MCAP writer on `file`: header, contract schemas and channels (their
/// ids into `contract_ids`), metadata, attachments, flushed.
fn open_mcap(
    file: File,
    path: &Path,
    options: &WriterOptions,
    contract_ids: &mut [u16; CONTRACT_CHANNELS.len()],
) -> Result<McapFile, WriteFailure> {
    let mut mcap = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        // One compressor thread: the writer thread itself. zstd's worker
        // threads would compete with the flight on a small machine.
        .compression_threads(0)
        // Chunks end on the period (see `chunk_period`), or at 4 MiB of
        // uncompressed data, whichever comes first.
        .chunk_size(Some(4 << 20))
        .profile("")
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(|e| failure(path, "writing the header", &e))?;
    for (i, channel) in CONTRACT_CHANNELS.iter().enumerate() {
        let schema = mcap
            .add_schema(
                channel.schema_name,
                CONTRACT_SCHEMA_ENCODING,
                channel.schema_text.as_bytes(),
            )
            .map_err(|e| failure(path, "writing a schema", &e))?;
        contract_ids[i] = mcap
            .add_channel(
                schema,
                channel.topic,
                CONTRACT_MESSAGE_ENCODING,
                &BTreeMap::new(),
            )
            .map_err(|e| failure(path, "writing a channel", &e))?;
    }
    for (name, metadata) in &options.metadata {
        mcap.write_metadata(&mcap::records::Metadata {
            name: name.clone(),
            metadata: metadata.clone(),
        })
        .map_err(|e| failure(path, "writing metadata", &e))?;
    }
    for (name, media_type, data) in &options.attachments {
        mcap.attach(&mcap::Attachment {
            log_time: sepf_msgs::monotonic_ns(),
            create_time: sepf_msgs::monotonic_ns(),
            name: name.clone(),
            media_type: media_type.clone(),
            data: data.as_slice().into(),
        })
        .map_err(|e| failure(path, "writing an attachment", &e))?;
    }
    mcap.flush()
        .map_err(|e| failure(path, "writing the header", &e))?;
    Ok(mcap)
}

/// Writes records until the queue's sender is dropped, finishing a chunk at
/// least every `period`.
fn write_loop(
    recording: &mut Recording,
    incoming: &Receiver<Record>,
    recycle: &SyncSender<Vec<u8>>,
    period: Duration,
) -> Result<(), WriteFailure> {
    let mut next_flush = Instant::now() + period;
    loop {
        let wait = next_flush.saturating_duration_since(Instant::now());
        match incoming.recv_timeout(wait) {
            Ok(record) => {
                let (topic, times, bytes): (usize, Times, &[u8]) = match &record {
                    Record::Fixed {
                        topic,
                        header,
                        bytes,
                        len,
                    } => (*topic, *header, &bytes[..*len]),
                    Record::Cloud { header, buffer } => (0, *header, buffer.as_slice()),
                };
                recording.write(topic, times, bytes)?;
                if let Record::Cloud { buffer, .. } = record {
                    let _ = recycle.try_send(buffer);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
        if Instant::now() >= next_flush {
            recording.end_chunk()?;
            next_flush = Instant::now() + period;
        }
    }
}
