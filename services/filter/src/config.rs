//! Command line and resolved configuration of `sepf-filter`.

use core::time::Duration;
use std::path::PathBuf;

use clap::Parser;
use sepf::{Aggregate, Params};
use sepf_node::service::{process_env, ArgError, IdentityArgs};
use serde_json::{json, Value};

use crate::params::{resolve_params, ParamsError};
use sepf_failsafe::coverage::Coverage;
use sepf_failsafe::filter::Timeouts;
use sepf_failsafe::sensors::{BodyBox, SensorDecl, SensorsConfig, UncoveredPolicy};
use sepf_failsafe::stray::StrayRule;

/// The default process id when neither `--id` nor `SEPF_PROCESS_ID` is set.
pub const DEFAULT_ID: &str = "filter";

/// Default cap on the points one step looks at.
pub const DEFAULT_MAX_POINTS: usize = 2_000_000;

/// `sepf-filter`: the SEPF collision-avoidance filter as a service.
///
/// Subscribes `sensor/points`, `operator/command`, `vehicle/state`;
/// publishes `filter/reference` on every new cloud, on every change of the
/// command in use, and while braking at least every refresh period
/// (min timeout / 2). Parameters: defaults, then the scenario's `[filter]`,
/// then `--params` (per parameter), then `--aggregate`.
#[derive(Debug, Clone, Parser)]
#[command(name = "sepf-filter", version, about, long_about = None)]
pub struct Args {
    /// `--domain`, `--id` (default `filter`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// TOML file of filter parameters (names as in docs/specification.md); overrides the
    /// scenario's `[filter]` parameter by parameter.
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Scenario (`builtin:NAME` or a path) whose `[filter]` table gives the
    /// base parameters.
    #[arg(long, value_name = "S")]
    pub scenario: Option<String>,
    /// Aggregation rule override: axial, extremal, sum, mean.
    #[arg(long, value_name = "RULE", value_parser = parse_aggregate)]
    pub aggregate: Option<Aggregate>,
    /// Newest cloud older than this → brake (StaleCloud), ms.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub cloud_timeout_ms: u64,
    /// No command within this → v_in = 0 (NoCommand), ms.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub command_timeout_ms: u64,
    /// Newest vehicle state older than this → brake (StaleState), ms.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub state_timeout_ms: u64,
    /// Points per step at most; the rest of a longer cloud is ignored and
    /// counted (`points_truncated`).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_POINTS, value_parser = parse_max_points)]
    pub max_points: usize,
    /// Live publishers `operator/command` may have (a stack with several
    /// pilots says so); more brake (`SecondProducer`), as a second
    /// `vehicle/state` or `filter/reference` publisher always does.
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub command_publishers: u64,
    /// A sensor on `sensor/points` (repeat per sensor, at most 4):
    /// `ID` or `ID,az=MIN:MAX,el=MIN:MAX,range=MIN:MAX,pos=X:Y:Z,rpy=R:P:Y`
    /// (degrees, m; sensor frame x forward, y left, z up; mount sensor ->
    /// body). With coverage, a stale or missing sensor takes only its space
    /// away; without, it is taken as all round and its staleness brakes.
    #[arg(long = "sensor", value_name = "SPEC", value_parser = parse_sensor)]
    pub sensors: Vec<SensorDecl>,
    /// Commanded motion into space no fresh sensor covers: `block` (none),
    /// `slow:SPEED` (m/s), `allow` (unchanged: unsafe).
    #[arg(long, value_name = "POLICY", default_value = "block")]
    pub uncovered: UncoveredPolicy,
    /// Self returns: points inside `XMIN:YMIN:ZMIN:XMAX:YMAX:ZMAX` (body
    /// FLU, m) are ignored and counted.
    #[arg(long, value_name = "BOX", value_parser = parse_body_box)]
    pub body_box: Option<BodyBox>,
    /// Stray-return debounce: `RADIUS_M:PER_M:NEAR_M` (a point nearer than
    /// NEAR_M needs a neighbour within RADIUS_M + PER_M x distance in its
    /// frame or the sensor's previous one) or `off`. Keep NEAR_M at least
    /// `r_s` (10 m by default): the filter reacts to points that far ahead.
    #[arg(long, value_name = "RULE", default_value = "0.1:0.05:10", value_parser = parse_stray)]
    pub stray: StrayArg,
}

/// `--stray`: the rule, or off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrayArg(pub Option<StrayRule>);

fn parse_sensor(s: &str) -> Result<SensorDecl, String> {
    let (id, fields) = match s.split_once(',') {
        Some((id, fields)) => (id, Some(fields)),
        None => (s, None),
    };
    let id = id
        .trim()
        .parse::<u32>()
        .map_err(|e| format!("sensor id `{id}`: {e}"))?;
    let coverage = fields
        .map(Coverage::parse_fields)
        .transpose()
        .map_err(|e| format!("sensor {id}: {e}"))?;
    Ok(SensorDecl { id, coverage })
}

fn parse_body_box(s: &str) -> Result<BodyBox, String> {
    BodyBox::parse(s)
}

fn parse_stray(s: &str) -> Result<StrayArg, String> {
    StrayRule::parse_or_off(s).map(StrayArg)
}

fn parse_max_points(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

fn parse_aggregate(s: &str) -> Result<Aggregate, String> {
    s.parse()
}

/// Everything `run` needs, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    /// iceoryx2 domain.
    pub domain: String,
    /// Process id.
    pub id: String,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// The filter parameters.
    pub params: Params,
    /// Input timeouts.
    pub timeouts: Timeouts,
    /// Points per step at most.
    pub max_points: usize,
    /// Live `operator/command` publishers allowed.
    pub command_publishers: usize,
    /// Where the parameters came from, for the startup line.
    pub params_source: String,
    /// The sensors, the uncovered-space policy, the body box, the debounce.
    pub sensors: SensorsConfig,
}

/// The configuration is unusable (exit status 2).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// `--domain`, `--id` or `--heartbeat-ms` breaks its rule.
    #[error(transparent)]
    Identity(#[from] ArgError),
    /// The scenario cannot be loaded (names file and field).
    #[error("--scenario {0}")]
    Scenario(String),
    /// A parameter source is wrong (names file and parameter).
    #[error("{0}")]
    Params(#[from] ParamsError),
    /// The `--sensor` declarations break a rule.
    #[error("--sensor: {0}")]
    Sensors(String),
}

impl Args {
    /// Loads the scenario and parameter files and checks everything.
    pub fn resolve(&self) -> Result<FilterConfig, ConfigError> {
        let identity = self.identity.resolve(DEFAULT_ID, process_env)?;
        let scenario_params = match &self.scenario {
            Some(s) => Some(
                sepf_scenarios::read_scenario_arg(s)
                    .and_then(|text| text.filter_params())
                    .map_err(|e| ConfigError::Scenario(e.to_string()))?,
            ),
            None => None,
        };
        let params = resolve_params(
            scenario_params.as_ref(),
            self.params.as_deref(),
            self.aggregate,
        )?;
        let mut sources = vec!["defaults".to_string()];
        if let Some(s) = &self.scenario {
            sources.push(format!("scenario {s}"));
        }
        if let Some(p) = &self.params {
            sources.push(format!("params {}", p.display()));
        }
        if let Some(a) = self.aggregate {
            sources.push(format!("--aggregate {a}"));
        }
        Ok(FilterConfig {
            domain: identity.domain,
            id: identity.id,
            heartbeat: identity.heartbeat,
            params,
            timeouts: Timeouts {
                cloud: Duration::from_millis(self.cloud_timeout_ms),
                command: Duration::from_millis(self.command_timeout_ms),
                state: Duration::from_millis(self.state_timeout_ms),
            },
            max_points: self.max_points,
            command_publishers: usize::try_from(self.command_publishers).unwrap_or(usize::MAX),
            params_source: sources.join(" < "),
            sensors: {
                let sensors = SensorsConfig {
                    sensors: self.sensors.clone(),
                    uncovered: self.uncovered,
                    body_box: self.body_box,
                    stray: self.stray.0,
                };
                sensors.validate().map_err(ConfigError::Sensors)?;
                sensors
            },
        })
    }
}

impl FilterConfig {
    /// How often a braking reference is repeated while nothing else
    /// triggers one: half the shortest timeout (at least 5 ms), so the
    /// dynamics, which brakes on its own when references stop, keeps seeing
    /// the filter's brake.
    pub fn refresh_period(&self) -> Duration {
        self.timeouts.refresh_period()
    }

    /// The configuration as JSON (startup line, stats file).
    pub fn to_json(&self) -> Value {
        let ms = |d: Duration| d.as_secs_f64() * 1000.0;
        json!({
            "domain": self.domain,
            "params": self.params,
            "params_source": self.params_source,
            "cloud_timeout_ms": ms(self.timeouts.cloud),
            "command_timeout_ms": ms(self.timeouts.command),
            "state_timeout_ms": ms(self.timeouts.state),
            "refresh_ms": ms(self.refresh_period()),
            "heartbeat_ms": ms(self.heartbeat),
            "max_points": self.max_points,
            "command_publishers": self.command_publishers,
            "sensors": self.sensors.sensors.iter().map(|s| json!({
                "id": s.id,
                "coverage": s.coverage.map(|c| c.to_fields()),
            })).collect::<Vec<_>>(),
            "uncovered": self.sensors.uncovered.to_string(),
            "body_box": self.sensors.body_box.map(|b| json!({"min_m": b.min_m, "max_m": b.max_m})),
            "stray": self.sensors.stray.map(|r| json!({
                "radius_m": r.radius_m,
                "radius_per_m": r.radius_per_m,
                "near_m": r.near_m,
            })),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Args, clap::Error> {
        Args::try_parse_from(std::iter::once("sepf-filter").chain(args.iter().copied()))
    }

    #[test]
    fn defaults_and_overrides() {
        let a = parse(&["--domain", "d1", "--id", "f"]).unwrap();
        let c = a.resolve().unwrap();
        assert_eq!((c.domain.as_str(), c.id.as_str()), ("d1", "f"));
        assert_eq!(c.timeouts, Timeouts::default());
        assert_eq!(c.max_points, DEFAULT_MAX_POINTS);
        assert_eq!(c.refresh_period(), Duration::from_millis(250));
        assert_eq!(c.params, Params::default());
        assert_eq!(c.sensors.uncovered, UncoveredPolicy::Block);
        assert_eq!(c.sensors.stray, Some(StrayRule::default()));
        assert!(c.sensors.sensors.is_empty() && c.sensors.body_box.is_none());
        let a = parse(&[
            "--domain",
            "d1",
            "--scenario",
            "builtin:head_on",
            "--aggregate",
            "extremal",
            "--cloud-timeout-ms",
            "100",
        ])
        .unwrap();
        let c = a.resolve().unwrap();
        assert_eq!(c.params.aggregate, Aggregate::Extremal);
        assert_eq!(c.refresh_period(), Duration::from_millis(50));
    }

    #[test]
    fn bad_values_are_usage_errors() {
        for args in [
            &["--domain", "d", "--aggregate", "median"][..],
            &["--domain", "d", "--max-points", "0"][..],
            &["--domain", "d", "--cloud-timeout-ms", "0"][..],
        ] {
            let e = parse(args).unwrap_err();
            assert_eq!(e.exit_code(), 2, "{args:?}: {e}");
        }
        // The one identity rule of every service: an id that cannot name a
        // stats file is refused before the service starts.
        for (args, flag) in [
            (&["--domain", "d", "--id", "a/b"][..], "--id"),
            (&["--domain", "a.b"][..], "--domain"),
            (
                &["--domain", "d", "--heartbeat-ms", "0"][..],
                "--heartbeat-ms",
            ),
        ] {
            let e = parse(args).unwrap().resolve().unwrap_err();
            assert!(matches!(e, ConfigError::Identity(_)), "{args:?}: {e}");
            assert!(e.to_string().starts_with(flag), "{args:?}: {e}");
        }
        for (args, says) in [
            (&["--sensor", "x"][..], "sensor id `x`"),
            (
                &["--sensor", "1,az=10:-10"][..],
                "sensor 1: az_max_deg = -10",
            ),
            (
                &["--uncovered", "fast"][..],
                "expected block, allow or slow",
            ),
            (&["--body-box", "0:0:0:1:1"][..], "expected 6 numbers"),
            (&["--stray", "0.1:0.1"][..], "RADIUS_M:PER_M:NEAR_M"),
        ] {
            let e = parse(args).unwrap_err();
            assert_eq!(e.exit_code(), 2, "{args:?}: {e}");
            assert!(e.to_string().contains(says), "{args:?}: {e}");
        }
        let e = parse(&["--domain", "d", "--sensor", "1", "--sensor", "1"])
            .unwrap()
            .resolve()
            .unwrap_err();
        assert_eq!(e.to_string(), "--sensor: sensor 1: declared twice");
        let c = parse(&[
            "--domain",
            "d",
            "--sensor",
            "2,az=-43.5:43.5,range=0.2:10",
            "--stray",
            "off",
        ])
        .unwrap()
        .resolve()
        .unwrap();
        assert_eq!(c.sensors.sensors[0].id, 2);
        assert_eq!(c.sensors.sensors[0].coverage.unwrap().range_max_m, 10.0);
        assert_eq!(c.sensors.stray, None);
        let a = parse(&["--domain", "d", "--scenario", "builtin:nope"]).unwrap();
        let e = a.resolve().unwrap_err().to_string();
        assert!(e.contains("nope"), "{e}");
    }
}
