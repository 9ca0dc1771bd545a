//! The command line of `sepf-sensor-sim` and the configuration it resolves
//! to: every flag checked here, so [`crate::service::run`] starts only with
//! values it can use (a bad one exits 2 naming its flag, file or field).

use std::path::PathBuf;

use clap::Parser;

use sepf_node::service::{stats_dir, ArgError, Identity, IdentityArgs};
use sepf_sim::resolve::load_scenario_arg;
use sepf_sim::Scenario;

use crate::SERVICE;

/// Highest `--rate-hz` accepted.
pub const MAX_RATE_HZ: f64 = 1_000.0;

/// Command line of `sepf-sensor-sim`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "sepf-sensor-sim",
    version,
    about = "Simulated range sensor: scans the scenario world from the latest vehicle/state, publishes sensor/points (one process per sensor of the scenario)"
)]
pub struct Args {
    /// `--domain`, `--id` (default `sepf-sensor-sim`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// Scenario: a TOML file or `builtin:NAME` (world, `[sensor]` table,
    /// vehicle start pose); the help text is given verbatim (plain text).
    #[arg(
        long,
        help = "Scenario: a TOML file or builtin:NAME (world, [sensor], vehicle start pose)"
    )]
    pub scenario: String,
    /// Which of the scenario's sensors this process is: its position in
    /// `[[sensors]]` (0 for a lone `[sensor]`), published as the cloud's
    /// `sensor_id`. A vehicle with several sensors runs one process per
    /// sensor (each with its own stack `id`), as real drivers do.
    #[arg(long, value_name = "ID", default_value_t = 0)]
    pub sensor: u32,
    /// Scan rate, Hz [default: the sensor's rate_hz].
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Largest cloud sent; sizes the shared memory once [default: the sensor's ray count].
    #[arg(long)]
    pub max_points: Option<usize>,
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
    /// The sensor simulated: an index into `scenario.sensors`, and the
    /// clouds' `sensor_id`.
    pub sensor_id: u32,
    /// Scan rate, Hz.
    pub rate_hz: f64,
    /// Largest cloud, points.
    pub max_points: usize,
    /// `SEPF_STATS_DIR`, if set.
    pub stats_dir: Option<PathBuf>,
}

impl Config {
    /// Resolves `args` with the environment read through `env`:
    /// `SEPF_DOMAIN`, `SEPF_PROCESS_ID`, `SEPF_STATS_DIR`.
    pub fn resolve(args: Args, env: impl Fn(&str) -> Option<String>) -> Result<Self, ConfigError> {
        let identity = args.identity.resolve(SERVICE, &env)?;
        let scenario = load_scenario_arg(&args.scenario)?;
        let count = scenario.sensors.len();
        let Some(spec) = scenario.sensors.get(args.sensor as usize) else {
            return Err(ArgError::invalid(
                "--sensor",
                format!(
                    "{} is not a sensor of scenario {} ({}): it has {count}, ids 0..={}",
                    args.sensor,
                    args.scenario,
                    scenario.name,
                    count.saturating_sub(1)
                ),
            )
            .into());
        };
        let rate_hz = args.rate_hz.unwrap_or(f64::from(spec.rate_hz));
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= MAX_RATE_HZ) {
            return Err(ArgError::invalid(
                "--rate-hz",
                format!("{rate_hz} must be > 0 and at most {MAX_RATE_HZ} Hz"),
            )
            .into());
        }
        // The scenario validated its sensor, so the ray count fits in memory.
        let rays = spec.ray_count() as usize;
        let max_points = args.max_points.unwrap_or(rays);
        if max_points == 0 || max_points > u32::MAX as usize {
            return Err(ArgError::invalid(
                "--max-points",
                format!("{max_points} must be in 1..={}", u32::MAX),
            )
            .into());
        }
        Ok(Self {
            identity,
            scenario_arg: args.scenario,
            scenario,
            sensor_id: args.sensor,
            rate_hz,
            max_points,
            stats_dir: stats_dir(&env),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resolve(extra: &[&str]) -> Result<Config, ConfigError> {
        let mut argv = vec![
            "sepf-sensor-sim",
            "--domain",
            "d",
            "--scenario",
            "builtin:head_on",
        ];
        argv.extend_from_slice(extra);
        Config::resolve(Args::try_parse_from(argv).unwrap(), |_| None)
    }

    #[test]
    fn defaults_come_from_the_scenario() {
        let c = resolve(&[]).unwrap();
        assert_eq!(c.rate_hz, 50.0);
        assert_eq!(c.max_points, 180 * 15);
        assert_eq!(c.identity.id, SERVICE);
        assert_eq!(c.sensor_id, 0);
        let c = resolve(&["--rate-hz", "20", "--max-points", "500"]).unwrap();
        assert_eq!((c.rate_hz, c.max_points), (20.0, 500));
    }

    #[test]
    fn each_sensor_of_a_scenario_is_its_own_process() {
        let two = |id: &str| {
            Config::resolve(
                Args::try_parse_from([
                    "sepf-sensor-sim",
                    "--domain",
                    "d",
                    "--scenario",
                    "builtin:camera_pair_backwards",
                    "--sensor",
                    id,
                ])
                .unwrap(),
                |_| None,
            )
        };
        let rear = two("1").unwrap();
        assert_eq!(rear.sensor_id, 1);
        assert_eq!((rear.rate_hz, rear.max_points), (30.0, 160 * 120));
        let e = two("2").unwrap_err().to_string();
        assert!(
            e.starts_with("--sensor") && e.contains("it has 2, ids 0..=1"),
            "{e}"
        );
        let e = resolve(&["--sensor", "1"]).unwrap_err().to_string();
        assert!(e.contains("it has 1, ids 0..=0"), "{e}");
    }

    #[test]
    fn bad_values_name_their_flag() {
        for (args, flag) in [
            (&["--rate-hz", "0"][..], "--rate-hz"),
            (&["--rate-hz", "inf"][..], "--rate-hz"),
            (&["--max-points", "0"][..], "--max-points"),
            (&["--heartbeat-ms", "0"][..], "--heartbeat-ms"),
            (&["--id", ""][..], ""),
        ] {
            match resolve(args) {
                Err(e) => assert!(e.to_string().starts_with(flag), "{args:?}: {e}"),
                Ok(_) if flag.is_empty() => {}
                Ok(_) => panic!("{args:?} accepted"),
            }
        }
        let e = Config::resolve(
            Args::try_parse_from(["x", "--scenario", "builtin:head_on"]).unwrap(),
            |_| None,
        )
        .unwrap_err();
        assert!(matches!(e, ConfigError::Arg(ArgError::NoDomain)));
    }
}
