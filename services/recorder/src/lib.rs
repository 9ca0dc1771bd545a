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
//! The service has the shape of every sepf service: [`config`] (the
//! command line, checked, its files read), [`channels`] and [`writer`] (the
//! recording, no IPC, unit tested) and [`service`] ([`run`]: the iceoryx2
//! loop through `sepf-node`'s `EventLoop`, the only place it waits, its body
//! the methods of [`RecorderLoop`]).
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
//! with `id`, `pid`, `service`, `file`, `view_port`, `foxglove_written`,
//! `duration_s`, per topic `received`, `lost` (seq gaps), `restarts`,
//! `recorded` (written to the file), `dropped` (queue full); `chunks`,
//! `payload_bytes`, `file_bytes`, `finished`.

pub mod channels;
pub mod config;
pub mod service;
pub mod writer;

use sepf_node::exit_code;
use sepf_node::service::run_main;

pub use config::{Args, Config, ConfigError};
/// What a clean run ended with.
pub use sepf_node::service::Report;
pub use service::{
    create_output, run, RecorderLoop, RecorderPorts, ServiceError, VIEW_SURFACES_PERIOD_NS,
};

/// The service's name: the default process id and the stats file's
/// `service`.
pub const SERVICE: &str = "sepf-recorder";

/// The metadata record describing the recording.
pub const RECORDING_METADATA: &str = "sepf.recording";

/// The binary: resolve the configuration from `args` and the process
/// environment, run, and return the exit status (0 clean stop, 2 bad
/// arguments or an output that cannot be created, 3 IPC setup, 1 a write
/// error).
pub fn main_with(args: Args) -> i32 {
    sepf_node::logging::init();
    run_main(
        "error: ",
        Config::resolve(args, sepf_node::service::process_env),
        |config| run(&config),
        |report| {
            if let Some(path) = report.stats_file {
                tracing::info!("stats: {}", path.display());
            }
            exit_code::OK
        },
    )
}
