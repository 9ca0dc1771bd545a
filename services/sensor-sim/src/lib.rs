//! `sepf-sensor-sim`: the simulated range sensor of a sepf stack.
//!
//! Scans the scenario's world with one of its sensors (lidar, depth camera
//! or rangefinder; [`sepf_sim::Sensor::scan`], the function the lockstep
//! runner calls) from the latest `vehicle/state` at a fixed rate from a
//! WaitSet interval, and publishes each cloud on `sensor/points` with a
//! [`sepf_msgs::CloudHeader`]. `--sensor ID` picks the sensor (its position
//! in `[[sensors]]`, 0 for a lone `[sensor]`) and is the clouds'
//! `sensor_id`: a vehicle with several sensors runs one process per sensor
//! (`deploy/stacks/camera-pair.toml`).
//! The service has the shape of every sepf service: [`config`] (the command
//! line, checked), [`scanner`] (the logic, no IPC, unit tested; frame and
//! stamp rules are documented there) and [`service`] ([`run`]: the iceoryx2
//! loop through `sepf-node`, its body the methods of [`SensorLoop`]).
//!
//! # Memory
//! The cloud publisher's shared memory is sized once from `--max-points`
//! (default: the sensor's ray count), and the scan buffer is allocated once
//! for the most points one scan can return (every ray, the spurious cap,
//! the self returns): no allocation per scan. Points are written straight
//! from that buffer into the loaned sample; the one allocation per cycle is
//! iceoryx2's loan (`tests/no_alloc.rs`).
//!
//! # Stats file
//! At a clean exit with `SEPF_STATS_DIR` set: `$SEPF_STATS_DIR/<id>.<pid>.json`
//! with `id`, `pid`, `service`, `scenario`, `sensor` (`id`, `kind`, `rays`),
//! `rate_hz`, `max_points`, `duration_s`, `received`/`lost`/`restarts` per
//! topic, `clouds_published`, `rate_hz_measured`, `points_per_cloud`
//! (`{mean, min, max}`), `clouds_truncated`, `points_truncated`,
//! `scans_from_start_pose`, `invalid_states`, `scan_us` and `publish_us`
//! (`{p50, p90, p99, p999, max, count}`).

pub mod config;
pub mod scanner;
pub mod service;
/// The stats file and latency summaries, shared by every service.
pub use sepf_node::stats;

use sepf_node::exit_code;
use sepf_node::service::run_main;

pub use config::{Args, Config, ConfigError, MAX_RATE_HZ};
/// What a clean run ended with.
pub use sepf_node::service::Report;
pub use service::{run, SensorLoop, SensorPorts, ServiceError, STATE_SILENCE};

/// The service's name: the default process id and the stats file's
/// `service`.
pub const SERVICE: &str = "sepf-sensor-sim";

/// The binary: resolve the configuration from `args` and the process
/// environment, run, and return the exit status (0 clean stop, 2 bad
/// arguments, 3 IPC setup, 1 runtime failure).
pub fn main_with(args: Args) -> i32 {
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
