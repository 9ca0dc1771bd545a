//! The command line of `sepf-dynamics` and the configuration it resolves
//! to: every flag checked here, so [`crate::service::run`] starts only with
//! values it can use (a bad one exits 2 naming its flag, file or field).

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;

use sepf_node::service::{stats_dir, ArgError, Identity, IdentityArgs};
use sepf_sim::resolve::load_scenario_arg;
use sepf_sim::Scenario;

use crate::SERVICE;

/// Lowest `--rate-hz`: the vehicle is integrated and published at least at
/// 200 Hz so the filter's state is never more than 5 ms old.
pub const MIN_RATE_HZ: f64 = 200.0;
/// Highest `--rate-hz` accepted (beyond it the WaitSet wake-up cost dominates
/// a 2-core host).
pub const MAX_RATE_HZ: f64 = 5_000.0;

/// Command line of `sepf-dynamics`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "sepf-dynamics",
    version,
    about = "Simulated vehicle: integrates the scenario's model in real time from filter/reference, publishes vehicle/state"
)]
pub struct Args {
    /// `--domain`, `--id` (default `sepf-dynamics`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// Scenario: a TOML file or builtin:NAME (vehicle start, model, obstacles, filter r_u).
    #[arg(long)]
    pub scenario: String,
    /// Integration and vehicle/state rate, Hz (at least 200).
    #[arg(long, default_value_t = 200.0)]
    pub rate_hz: f64,
    /// A reference older than this (or none) brakes the vehicle to rest, ms.
    #[arg(long, default_value_t = 200)]
    pub reference_timeout_ms: u64,
    /// Write the trajectory as CSV to this file (flushed at exit).
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Rows per second of the trajectory CSV.
    #[arg(long, default_value_t = 20.0)]
    pub trajectory_hz: f64,
}

/// Bad arguments or configuration (exit status 2); the message names the
/// flag, file or field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A flag's value breaks its rule (or `--domain` is missing).
    #[error(transparent)]
    Arg(#[from] ArgError),
    /// The scenario cannot be used (names file, field and rule).
    #[error("--scenario: {0}")]
    Scenario(#[from] sepf_sim::ScenarioError),
}

/// Everything [`crate::service::run`] needs, resolved and validated.
#[derive(Debug, Clone)]
pub struct Config {
    /// Domain, process id and heartbeat period.
    pub identity: Identity,
    /// The scenario as given on the command line.
    pub scenario_arg: String,
    /// The loaded scenario.
    pub scenario: Scenario,
    /// Tick rate, Hz.
    pub rate_hz: f64,
    /// Reference staleness timeout.
    pub reference_timeout: Duration,
    /// Trajectory CSV, if wanted.
    pub trajectory: Option<PathBuf>,
    /// Trajectory rows per second.
    pub trajectory_hz: f64,
    /// `SEPF_STATS_DIR`, if set.
    pub stats_dir: Option<PathBuf>,
}

impl Config {
    /// Resolves `args` with the environment read through `env` (so tests can
    /// pass their own): `SEPF_DOMAIN`, `SEPF_PROCESS_ID`, `SEPF_STATS_DIR`.
    pub fn resolve(args: Args, env: impl Fn(&str) -> Option<String>) -> Result<Self, ConfigError> {
        let identity = args.identity.resolve(SERVICE, &env)?;
        if !(args.rate_hz.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&args.rate_hz)) {
            return Err(ArgError::invalid(
                "--rate-hz",
                format!(
                    "{} is outside [{MIN_RATE_HZ}, {MAX_RATE_HZ}] Hz",
                    args.rate_hz
                ),
            )
            .into());
        }
        if args.reference_timeout_ms == 0 {
            return Err(ArgError::invalid("--reference-timeout-ms", "must be > 0").into());
        }
        if !(args.trajectory_hz.is_finite()
            && args.trajectory_hz > 0.0
            && args.trajectory_hz <= args.rate_hz)
        {
            return Err(ArgError::invalid(
                "--trajectory-hz",
                format!(
                    "{} must be > 0 and at most --rate-hz ({})",
                    args.trajectory_hz, args.rate_hz
                ),
            )
            .into());
        }
        let scenario = load_scenario_arg(&args.scenario)?;
        Ok(Self {
            identity,
            scenario_arg: args.scenario,
            scenario,
            rate_hz: args.rate_hz,
            reference_timeout: Duration::from_millis(args.reference_timeout_ms),
            trajectory: args.trajectory,
            trajectory_hz: args.trajectory_hz,
            stats_dir: stats_dir(&env),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(extra: &[&str]) -> Args {
        let mut argv = vec!["sepf-dynamics", "--scenario", "builtin:head_on"];
        argv.extend_from_slice(extra);
        Args::try_parse_from(argv).unwrap()
    }

    fn no_env(_: &str) -> Option<String> {
        None
    }

    #[test]
    fn domain_comes_from_the_flag_or_the_environment() {
        assert!(matches!(
            Config::resolve(args(&[]), no_env),
            Err(ConfigError::Arg(ArgError::NoDomain))
        ));
        let env = |k: &str| match k {
            "SEPF_DOMAIN" => Some("env_dom".to_string()),
            "SEPF_PROCESS_ID" => Some("dyn1".to_string()),
            "SEPF_STATS_DIR" => Some("/tmp/x".to_string()),
            _ => None,
        };
        let c = Config::resolve(args(&[]), env).unwrap();
        assert_eq!(
            (c.identity.domain.as_str(), c.identity.id.as_str()),
            ("env_dom", "dyn1")
        );
        assert_eq!(c.stats_dir, Some(PathBuf::from("/tmp/x")));
        let c = Config::resolve(args(&["--domain", "flag_dom", "--id", "d"]), env).unwrap();
        assert_eq!(
            (c.identity.domain.as_str(), c.identity.id.as_str()),
            ("flag_dom", "d")
        );
        let c = Config::resolve(args(&["--domain", "x"]), no_env).unwrap();
        assert_eq!(c.identity.id, SERVICE);
        assert_eq!(c.rate_hz, 200.0);
        assert_eq!(c.reference_timeout, Duration::from_millis(200));
    }

    #[test]
    fn bad_values_name_their_flag() {
        let err = |extra: &[&str]| {
            let mut all = vec!["--domain", "d"];
            all.extend_from_slice(extra);
            Config::resolve(args(&all), no_env).unwrap_err().to_string()
        };
        assert!(err(&["--rate-hz", "100"]).starts_with("--rate-hz"));
        assert!(err(&["--rate-hz", "NaN"]).starts_with("--rate-hz"));
        assert!(err(&["--reference-timeout-ms", "0"]).starts_with("--reference-timeout-ms"));
        assert!(err(&["--trajectory-hz", "0"]).starts_with("--trajectory-hz"));
        assert!(err(&["--heartbeat-ms", "0"]).starts_with("--heartbeat-ms"));
        let e = Config::resolve(args(&["--domain", "a.b"]), no_env)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("--domain"), "{e}");
        let a = Args::try_parse_from(["x", "--domain", "d", "--scenario", "/nope/s.toml"]).unwrap();
        let e = Config::resolve(a, no_env).unwrap_err().to_string();
        assert!(e.contains("/nope/s.toml"), "{e}");
    }
}
