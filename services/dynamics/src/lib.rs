//! `sepf-dynamics`: the simulated vehicle of a sepf stack.
//!
//! Integrates the scenario's vehicle model in real time with
//! [`sepf_sim::VehicleModel::step`] (the function the lockstep runner calls),
//! applying the latest `filter/reference` and braking to rest when it goes
//! stale; publishes `vehicle/state` with ground-truth clearance on every
//! tick. The service has the shape of every sepf service: [`config`] (the
//! command line, checked), [`vehicle`] (the logic, no IPC, unit tested) and
//! [`service`] ([`run`]: the iceoryx2 loop through `sepf-node`'s `EventLoop`,
//! the only place it waits, its body the methods of [`DynamicsLoop`]).
//!
//! # Publishing rate
//! One `vehicle/state` per tick, i.e. at `--rate-hz` (default 200 Hz): a
//! 96-byte sample, cheap, and the filter and sensor always see a pose at most
//! one period old. Subscribers buffer 8 (contract), so a 50 Hz consumer that
//! drains on every notification loses nothing.
//!
//! # Latency
//! For every reference received: end to end = receive time −
//! `cloud_stamp_taken_ns` (cloud taken → reference at the dynamics; only when
//! the reference names a cloud), and the hop filter → dynamics = receive
//! time − `stamp_published_ns`; both in µs in hdrhistograms.
//!
//! # Stats file
//! At a clean exit with `SEPF_STATS_DIR` set: `$SEPF_STATS_DIR/<id>.<pid>.json`
//! with `id`, `pid`, `service`, `scenario`, `model`, `duration_s`,
//! `received`/`lost`/`restarts` per topic, `ticks`, `states_published`,
//! `rate_hz_measured`, `tick_interval_us`, `clamped_ticks`, `model_steps`,
//! `sim_time_s`, `final_position`, `final_speed_mps`, `min_clearance_m` (null
//! in an empty world), `collisions`, `distance_m`, `stale_transitions`,
//! `references_non_finite`, `end_to_end_us`, `filter_to_dynamics_us`
//! (`{p50, p90, p99, p999, max, count}`), `trajectory_rows`.

pub mod config;
pub mod service;
/// The stats file and latency summaries, shared by every service.
pub use sepf_node::stats;
pub mod trajectory;
pub mod vehicle;

use sepf_node::exit_code;
use sepf_node::service::run_main;

pub use config::{Args, Config, ConfigError, MAX_RATE_HZ, MIN_RATE_HZ};
/// What a clean run ended with.
pub use sepf_node::service::Report;
pub use service::{run, DynamicsLoop, DynamicsPorts, ServiceError};

/// The service's name: the default process id and the stats file's
/// `service`.
pub const SERVICE: &str = "sepf-dynamics";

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
