//! The service binaries behind one executable. `sepf` carries the four
//! services, the recorded-cloud publisher `sepf-replay` and the flight
//! recorder `sepf-recorder` and the ground-station link `sepf-bridge` (not the fault fixture, a test-only binary of
//! `tests/`): for `bin = "sepf-filter"` (and the others) `sepf up` runs
//! `sepf __service sepf-filter ARGS...`, which calls the very same library
//! entry the service's own `main` calls; each is still its own process. So
//! the supervisor always runs services of its own build (never a stale copy
//! left next to it or on `PATH`), and `cargo run --bin sepf` needs nothing
//! else built. A separately built service runs when the stack names it by a
//! path (`bin = "./bin/sepf-filter"`) or `--bin-dir` holds it.

use std::ffi::OsString;
use std::path::PathBuf;

/// The hidden first argument of the multi-call entry.
pub const SERVICE_ARG: &str = "__service";

/// The services this binary carries.
pub const SERVICES: [&str; 7] = [
    "sepf-dynamics",
    "sepf-sensor-sim",
    "sepf-filter",
    "sepf-operator",
    "sepf-replay",
    "sepf-recorder",
    "sepf-bridge",
];

/// The program (and leading arguments) that provides `bin`, if this binary
/// carries it.
pub fn carried(bin: &str) -> Option<(PathBuf, Vec<String>)> {
    if !SERVICES.contains(&bin) {
        return None;
    }
    let exe = std::env::current_exe().ok()?;
    Some((exe, vec![SERVICE_ARG.to_string(), bin.to_string()]))
}

/// Runs service `bin` with `args` (without the program name); returns its
/// exit status.
pub fn run_service(bin: &str, args: Vec<OsString>) -> i32 {
    use clap::Parser;
    let argv = std::iter::once(OsString::from(bin)).chain(args);
    match bin {
        "sepf-dynamics" => {
            sepf_dynamics_service::main_with(sepf_dynamics_service::Args::parse_from(argv))
        }
        "sepf-sensor-sim" => {
            sepf_sensor_sim_service::main_with(sepf_sensor_sim_service::Args::parse_from(argv))
        }
        "sepf-filter" => {
            sepf_filter_service::main_with(sepf_filter_service::Args::parse_from(argv))
        }
        "sepf-operator" => {
            sepf_operator_service::main_with(sepf_operator_service::Args::parse_from(argv))
        }
        "sepf-replay" => sepf_replay::main_with(sepf_replay::Args::parse_from(argv)),
        "sepf-recorder" => sepf_recorder::main_with(sepf_recorder::Args::parse_from(argv)),
        "sepf-bridge" => sepf_bridge::main_with(sepf_bridge::Args::parse_from(argv)),
        other => {
            eprintln!(
                "sepf: `{other}` is not a service of this binary (have: {})",
                SERVICES.join(", ")
            );
            2
        }
    }
}
