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
#[derive(Debug, Clone)]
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

/// Opens `file` (already created at `path`), writes the header, schemas,
/// channels, metadata and attachments, and starts the thread.
pub fn spawn(
    file: File,
    path: &Path,
    options: WriterOptions,
) -> Result<(RecordQueue, WriterHandle), WriteFailure> {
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
    let mut channel_ids = [0u16; CONTRACT_CHANNELS.len()];
    for (i, channel) in CONTRACT_CHANNELS.iter().enumerate() {
        let schema = mcap
            .add_schema(
                channel.schema_name,
                CONTRACT_SCHEMA_ENCODING,
                channel.schema_text.as_bytes(),
            )
            .map_err(|e| failure(path, "writing a schema", &e))?;
        channel_ids[i] = mcap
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

    let (records, incoming) = sync_channel(options.queue_len.max(1));
    let (recycle, free_clouds) = sync_channel(options.cloud_buffers.max(1));
    for _ in 0..options.cloud_buffers.max(1) {
        // Empty until the first cloud: they grow once to the cloud size.
        let _ = recycle.try_send(Vec::new());
    }
    let recycle_for_loop = recycle.clone();
    let shared_failure = Arc::new(Mutex::new(None));
    let thread_failure = Arc::clone(&shared_failure);
    let thread_path = path.to_owned();
    let period = options.chunk_period;
    let thread = std::thread::Builder::new()
        .name("mcap-writer".into())
        .spawn(move || {
            let mut stats = WriterStats::default();
            let outcome = write_loop(
                &mut mcap,
                &channel_ids,
                &incoming,
                &recycle,
                period,
                &mut stats,
            )
            .and_then(|()| {
                mcap.finish()
                    .map(|_| ())
                    .map_err(|e| ("writing the summary", e))
            });
            match outcome {
                Ok(()) => stats.finished = true,
                Err((what, e)) => {
                    if let Ok(mut slot) = thread_failure.lock() {
                        *slot = Some(failure(&thread_path, what, &e));
                    }
                    // The loop sees the failure and stops queueing; mcap's
                    // writer, dropped here, tries to finish once more and
                    // ignores what fails.
                }
            }
            stats
        })
        .map_err(|e| failure(path, "starting the writer thread", &e))?;
    Ok((
        RecordQueue {
            records,
            free_clouds,
            recycle: recycle_for_loop,
        },
        WriterHandle {
            thread: Some(thread),
            failure: shared_failure,
            path: path.to_owned(),
        },
    ))
}

/// Writes records until the queue's sender is dropped, finishing a chunk at
/// least every `period`.
fn write_loop(
    mcap: &mut McapFile,
    channel_ids: &[u16; CONTRACT_CHANNELS.len()],
    incoming: &Receiver<Record>,
    recycle: &SyncSender<Vec<u8>>,
    period: Duration,
    stats: &mut WriterStats,
) -> Result<(), (&'static str, mcap::McapError)> {
    let mut next_flush = Instant::now() + period;
    let mut unflushed = false;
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
                mcap.write_to_known_channel(
                    &MessageHeader {
                        channel_id: channel_ids[topic],
                        sequence: times.sequence,
                        log_time: times.log_time,
                        publish_time: times.publish_time,
                    },
                    bytes,
                )
                .map_err(|e| ("writing a message", e))?;
                stats.written[topic] += 1;
                stats.payload_bytes += bytes.len() as u64;
                unflushed = true;
                if let Record::Cloud { buffer, .. } = record {
                    let _ = recycle.try_send(buffer);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
        if Instant::now() >= next_flush {
            if unflushed {
                mcap.flush().map_err(|e| ("finishing a chunk", e))?;
                stats.chunks_flushed += 1;
                unflushed = false;
            }
            next_flush = Instant::now() + period;
        }
    }
}
