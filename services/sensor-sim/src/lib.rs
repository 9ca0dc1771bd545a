//! `sepf-sensor-sim`: the simulated range sensor of a sepf stack.
//!
//! Scans the scenario's world with its `[sensor]` (lidar or depth camera,
//! [`sepf_sim::Sensor::scan`], the function the lockstep runner calls) from
//! the latest `vehicle/state` at a fixed rate from a WaitSet interval, and
//! publishes each cloud on `sensor/points` with a [`sepf_msgs::CloudHeader`].
//! The logic lives in [`scanner`] (no IPC, unit tested; frame and stamp rules
//! are documented there); [`run`] wires it to iceoryx2 through `sepf-node`.
//!
//! # Memory
//! The cloud publisher's shared memory is sized once from `--max-points`
//! (default: the sensor's ray count, the most one scan can return), and the
//! scan buffer is allocated once with the ray count: no allocation per scan.
//! Points are written straight from that buffer into the loaned sample.
//!
//! # Stats file
//! At a clean exit with `SEPF_STATS_DIR` set: `$SEPF_STATS_DIR/<id>.<pid>.json`
//! with `id`, `pid`, `service`, `scenario`, `sensor` (`kind`, `rays`),
//! `rate_hz`, `max_points`, `duration_s`, `received`/`lost`/`restarts` per
//! topic, `clouds_published`, `rate_hz_measured`, `points_per_cloud`
//! (`{mean, min, max}`), `clouds_truncated`, `points_truncated`,
//! `scans_from_start_pose`, `invalid_states`, `scan_us` and `publish_us`
//! (`{p50, p90, p99, p999, max, count}`).

pub mod scanner;
/// The stats file and latency summaries, shared by every service.
pub use sepf_node::stats;

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use serde_json::json;

use sepf_msgs::{monotonic_ns, CloudHeader, Point, VehicleState, FRAME_BODY_FLU};
use sepf_node::service::{
    open_node, run_main, stats_dir, write_stats_into, ArgError, Identity, IdentityArgs,
};
use sepf_node::{exit_code, EventLoop, Flow};
use sepf_sim::resolve::load_scenario_arg;
use sepf_sim::Scenario;

use crate::scanner::{PoseSource, SensorSim};
use crate::stats::{latency_histogram, record_ns, summary, RateMeter};

/// The service's name: the default process id and the stats file's
/// `service`.
pub const SERVICE: &str = "sepf-sensor-sim";

/// Highest `--rate-hz` accepted.
pub const MAX_RATE_HZ: f64 = 1_000.0;

/// Without a new `vehicle/state` for this long the service says so in the
/// log (it keeps scanning from the last pose; the clouds carry that pose's
/// stamp, so consumers see them age).
pub const STATE_SILENCE: Duration = Duration::from_secs(1);

/// Command line of `sepf-sensor-sim`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "sepf-sensor-sim",
    version,
    about = "Simulated range sensor: scans the scenario world from the latest vehicle/state, publishes sensor/points"
)]
pub struct Args {
    /// `--domain`, `--id` (default `sepf-sensor-sim`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// Scenario: a TOML file or builtin:NAME (world, [sensor], vehicle start pose).
    #[arg(long)]
    pub scenario: String,
    /// Scan rate, Hz [default: the scenario's sensor rate_hz].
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

/// Everything [`run`] needs, resolved and validated.
#[derive(Debug, Clone)]
pub struct Config {
    /// iceoryx2 domain.
    pub domain: String,
    /// Process id.
    pub id: String,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// The scenario as given on the command line.
    pub scenario_arg: String,
    /// The loaded scenario.
    pub scenario: Scenario,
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
        let Identity {
            domain,
            id,
            heartbeat,
        } = args.identity.resolve(SERVICE, &env)?;
        let scenario = load_scenario_arg(&args.scenario)?;
        let rate_hz = args.rate_hz.unwrap_or(f64::from(scenario.sensor.rate_hz));
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= MAX_RATE_HZ) {
            return Err(ArgError::invalid(
                "--rate-hz",
                format!("{rate_hz} must be > 0 and at most {MAX_RATE_HZ} Hz"),
            )
            .into());
        }
        // The scenario validated its sensor, so the ray count fits in memory.
        let rays = scenario.sensor.ray_count() as usize;
        let max_points = args.max_points.unwrap_or(rays);
        if max_points == 0 || max_points > u32::MAX as usize {
            return Err(ArgError::invalid(
                "--max-points",
                format!("{max_points} must be in 1..={}", u32::MAX),
            )
            .into());
        }
        Ok(Self {
            domain,
            id,
            heartbeat,
            scenario_arg: args.scenario,
            scenario,
            rate_hz,
            max_points,
            stats_dir: stats_dir(&env),
        })
    }
}

/// What a clean run ended with.
pub use sepf_node::service::Report;
/// [`run`] failed (`Usage`: the scenario's sensor cannot be built).
pub use sepf_node::service::RunError;

/// Counters outside [`SensorSim`].
#[derive(Debug, Default)]
struct Counters {
    clouds: u64,
    points_sum: u64,
    points_min: Option<usize>,
    points_max: usize,
    clouds_truncated: u64,
    points_truncated: u64,
    scans_from_start: u64,
    invalid_states: u64,
}

/// Runs the service until SIGINT/SIGTERM; writes the stats file at a clean
/// exit. Never blocks outside the `EventLoop`.
pub fn run(config: &Config) -> Result<Report, RunError> {
    let start_ns = monotonic_ns();
    let scenario = &config.scenario;
    let mut sim = SensorSim::new(scenario, Some(config.max_points))
        .map_err(|e| RunError::Usage(format!("--scenario {}: sensor.{e}", config.scenario_arg)))?;

    let Some(ctx) =
        open_node(&config.domain, &config.id).map_err(|e| RunError::Setup(e.to_string()))?
    else {
        return Ok(Report::terminated_during_setup(&config.id, SERVICE));
    };
    let states = ctx
        .subscriber::<VehicleState>()
        .map_err(|e| RunError::setup("vehicle/state", e))?;
    let clouds = ctx
        .cloud_publisher(config.max_points)
        .map_err(|e| RunError::setup("sensor/points", e))?;
    let event_loop = EventLoop::with_heartbeat(&ctx, config.heartbeat)
        .map_err(|e| RunError::setup("event loop", e))?;
    event_loop.track(&states);
    let state_wake = event_loop
        .attach_deadline(&states, STATE_SILENCE)
        .map_err(|e| RunError::setup("attach vehicle/state", e))?;
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let tick = event_loop
        .attach_interval(period)
        .map_err(|e| RunError::setup("attach interval", e))?;

    let mut scan_us = latency_histogram();
    let mut publish_us = latency_histogram();
    let mut c = Counters::default();
    let mut cloud_rate = RateMeter::default();
    let mut fatal: Option<RunError> = None;
    let mut state_silent = false;
    let mut slow_scan_logged = false;
    let mut invalid_logged = false;

    event_loop.set_ready();
    let spec = sim.sensor().spec();
    eprintln!(
        "started: domain {} id {} scenario {} ({}) sensor {:?} {} rays, range {} m, {} Hz, \
         max {} points ({} obstacles)",
        config.domain,
        config.id,
        config.scenario_arg,
        scenario.name,
        spec.kind,
        sim.sensor().ray_count(),
        spec.range_m,
        config.rate_hz,
        config.max_points,
        scenario.world.len(),
    );
    eprintln!(
        "no vehicle/state yet: scanning from the scenario's start pose {:?}, yaw {} deg",
        scenario.vehicle.start.to_array(),
        scenario.vehicle.yaw_deg
    );

    // Takes the newest state (if any) into the sensor; logs the first one.
    let mut take_state = |sim: &mut SensorSim<'_>, c: &mut Counters| -> Result<(), RunError> {
        let latest = states
            .take_latest()
            .map_err(|e| RunError::Runtime(format!("vehicle/state: {e}")))?;
        if let Some(r) = latest {
            let first = sim.pose().source == PoseSource::Start;
            match sim.set_state(&r.msg) {
                Ok(()) if first => eprintln!(
                    "vehicle/state received (seq {}): scanning from {:?}",
                    r.msg.seq, r.msg.position
                ),
                Ok(()) => {}
                Err(e) => {
                    c.invalid_states += 1;
                    if !invalid_logged {
                        eprintln!(
                            "refused vehicle/state seq {}: {e}; keeping the previous pose (further ones only counted)",
                            r.msg.seq
                        );
                        invalid_logged = true;
                    }
                }
            }
        }
        Ok(())
    };

    let exit = event_loop.run(|wake| {
        if wake.fired(&state_wake) {
            if state_silent {
                eprintln!("vehicle/state flowing again");
                state_silent = false;
            }
            if let Err(e) = take_state(&mut sim, &mut c) {
                fatal = Some(e);
                return Flow::Stop;
            }
        }
        if wake.missed_deadline(&state_wake)
            && !state_silent
            && sim.pose().source != PoseSource::Start
        {
            eprintln!(
                "no vehicle/state for {} ms: scanning from the last pose (its stamp ages)",
                STATE_SILENCE.as_millis()
            );
            state_silent = true;
        }
        if wake.fired(&tick) {
            // A state kept as history (published before this process
            // subscribed) comes without a notification: poll it here too.
            if let Err(e) = take_state(&mut sim, &mut c) {
                fatal = Some(e);
                return Flow::Stop;
            }
            let t0 = monotonic_ns();
            let scan = sim.scan(t0);
            let t1 = monotonic_ns();
            record_ns(&mut scan_us, t1 - t0);
            if !slow_scan_logged && u128::from(t1 - t0) > period.as_nanos() {
                eprintln!(
                    "scan took {} us, longer than the {} us period: the rate will fall short",
                    (t1 - t0) / 1000,
                    period.as_micros()
                );
                slow_scan_logged = true;
            }
            if scan.pose.source == PoseSource::Start {
                c.scans_from_start += 1;
            }
            if scan.truncated > 0 {
                c.clouds_truncated += 1;
                c.points_truncated += scan.truncated as u64;
                if c.clouds_truncated == 1 {
                    eprintln!(
                        "cloud of {} points cut to --max-points {} (further cuts only counted)",
                        scan.points.len() + scan.truncated,
                        scan.points.len()
                    );
                }
            }
            let header = CloudHeader {
                stamp_taken_ns: scan.stamp_taken_ns,
                sensor_id: 0,
                frame: FRAME_BODY_FLU,
                ..Default::default()
            };
            let points = scan.points;
            let n = points.len();
            if let Err(e) = clouds.publish_from_fn(header, n, |i| Point::from(points[i])) {
                fatal = Some(RunError::Runtime(format!("sensor/points: {e}")));
                return Flow::Stop;
            }
            record_ns(&mut publish_us, monotonic_ns() - t1);
            cloud_rate.record(t1);
            c.clouds += 1;
            c.points_sum += n as u64;
            c.points_max = c.points_max.max(n);
            c.points_min = Some(c.points_min.map_or(n, |m| m.min(n)));
        }
        Flow::Continue
    });
    if let Some(e) = fatal {
        return Err(e);
    }
    let exit = exit.map_err(|e| RunError::Runtime(e.to_string()))?;

    let duration_s = monotonic_ns().saturating_sub(start_ns) as f64 * 1e-9;
    let st = states.stats();
    let topic = sepf_msgs::VEHICLE_STATE.service;
    let stats = json!({
        "id": config.id,
        "pid": std::process::id(),
        "service": SERVICE,
        "scenario": scenario.name,
        "sensor": {"kind": format!("{:?}", sim.sensor().spec().kind).to_lowercase(), "rays": sim.sensor().ray_count()},
        "rate_hz": config.rate_hz,
        "max_points": config.max_points,
        "duration_s": duration_s,
        "received": { topic: st.received },
        "lost": { topic: st.lost },
        "restarts": { topic: st.restarts },
        "clouds_published": c.clouds,
        // Clouds per second from the first to the last (not the setup).
        "rate_hz_measured": cloud_rate.rate_hz(),
        "points_per_cloud": {
            "mean": if c.clouds > 0 { c.points_sum as f64 / c.clouds as f64 } else { 0.0 },
            "min": c.points_min.unwrap_or(0),
            "max": c.points_max,
        },
        "clouds_truncated": c.clouds_truncated,
        "points_truncated": c.points_truncated,
        "scans_from_start_pose": c.scans_from_start,
        "invalid_states": c.invalid_states,
        "scan_us": summary(&scan_us),
        "publish_us": summary(&publish_us),
    });
    eprintln!(
        "stopped ({exit:?}) after {duration_s:.1} s: {} clouds ({:.1} Hz), {:.0} points per cloud \
         (max {}), scan p50/p99/max {}/{}/{} us, vehicle/state received {} lost {}",
        c.clouds,
        stats["rate_hz_measured"].as_f64().unwrap_or(0.0),
        stats["points_per_cloud"]["mean"].as_f64().unwrap_or(0.0),
        c.points_max,
        stats["scan_us"]["p50"],
        stats["scan_us"]["p99"],
        stats["scan_us"]["max"],
        st.received,
        st.lost,
    );
    let stats_file = write_stats_into(config.stats_dir.as_deref(), &config.id, &stats)?;
    Ok(Report {
        exit: Some(exit),
        stats,
        stats_file,
    })
}

/// The binary: resolve the configuration from `args` and the process
/// environment, run, and return the exit status (0 clean stop, 2 bad
/// arguments, 3 IPC setup, 1 runtime failure).
pub fn main_with(args: Args) -> i32 {
    run_main(
        "error: ",
        Config::resolve(args, |k| std::env::var(k).ok()),
        |config| run(&config),
        |report| {
            if let Some(path) = report.stats_file {
                eprintln!("stats: {}", path.display());
            }
            exit_code::OK
        },
    )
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
        assert_eq!(c.id, SERVICE);
        let c = resolve(&["--rate-hz", "20", "--max-points", "500"]).unwrap();
        assert_eq!((c.rate_hz, c.max_points), (20.0, 500));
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
