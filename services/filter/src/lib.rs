//! The `sepf-filter` service: the SEPF filter between the sensor, the
//! operator and the vehicle.
//!
//! Inputs `sensor/points` (latest wins), `operator/command`, `vehicle/state`;
//! output `filter/reference`. The math is `sepf::Filter` and the fail-safe
//! rules (docs/specification.md, "Fail-safe rules") are
//! `sepf_failsafe::filter` (shared with the lockstep simulator);
//! this crate adds the parameter sources ([`params`]), the command line
//! ([`config`]), the iceoryx2 loop ([`service`]) and the stats file
//! ([`stats`]).
//!
//! Decisions documented here (the contract leaves them to the filter):
//! - Freshness is by stamp: an input is fresh while
//!   `now - min(stamp_taken_ns, received_ns) <= timeout`. A sample already
//!   older than its timeout on arrival counts in `stale_stamps` and is stale
//!   at once; one stamped more than 50 ms ahead of its arrival counts in
//!   `future_stamps`, is used, and ages from its arrival.
//! - `--scenario` and `--params` combine: defaults < scenario `[filter]` <
//!   `--params` file (per parameter) < `--aggregate`. Only the scenario's
//!   `[filter]` table is read (`sepf-scenarios`, no simulator linked); its
//!   other tables are checked by the services that use them.
//! - A braking reference (every status but `Ok` and `NoCommand`) has
//!   `v_ref = 0` and `yaw_rate = 0`; its diagnostics and `v_in` still show
//!   what the step saw and what the pilot asked for.
//! - `cloud_seq`, `command_seq`, `state_seq` name the newest sample of each
//!   input the filter has (fresh or not; the status says which is stale).
//! - An empty cloud is valid ("nothing in range", counted in
//!   `empty_clouds`); a cloud in an unknown `frame` is refused
//!   (`InvalidInput`, counted in `unknown_frame`).
//! - The process id defaults to `filter`.

pub mod config;
pub mod params;
pub mod producers;
pub mod service;
pub mod stats;

pub use config::{Args, ConfigError, FilterConfig};
pub use sepf_node::service::Report;
pub use service::{run, FilterLoop, FilterPorts, ServiceError};

/// What `main` does with parsed arguments: resolve, run, exit status. Also
/// the entry of `sepf __service sepf-filter` (the multi-call binary).
pub fn main_with(args: Args) -> i32 {
    sepf_node::service::run_main(
        "sepf-filter: ",
        args.resolve(),
        |config| run(&config),
        |report| {
            report
                .exit
                .map_or(sepf_node::exit_code::OK, |exit| exit.exit_code())
        },
    )
}
