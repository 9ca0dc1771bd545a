//! `sepf-dynamics`: the simulated vehicle of a sepf stack.
//!
//! Integrates the scenario's vehicle model in real time with
//! [`sepf_sim::VehicleModel::step`] (the function the lockstep runner calls),
//! applying the latest `filter/reference` and braking to rest when it goes
//! stale; publishes `vehicle/state` with ground-truth clearance on every
//! tick. The logic lives in [`vehicle`] (no IPC, unit tested); [`run`] wires it
//! to iceoryx2 through `sepf-node`'s `EventLoop`, the only place it waits.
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

pub mod vehicle;
/// The stats file and latency summaries, shared by every service.
pub use sepf_node::stats;
pub mod trajectory;

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use hdrhistogram::Histogram;
use serde_json::{json, Value};

use sepf_msgs::{monotonic_ns, VehicleState, VelocityReference, NO_SEQ};
use sepf_node::service::{
    open_node, run_main, stats_dir, write_stats_into, ArgError, Identity, IdentityArgs,
};
use sepf_node::{exit_code, EventLoop, Flow};
use sepf_sim::resolve::load_scenario_arg;
use sepf_sim::Scenario;

use crate::stats::{latency_histogram, record_ns, summary, RateMeter};
use crate::trajectory::TrajectoryWriter;
use crate::vehicle::{Dynamics, InputState, ReferenceOutcome, TickEvents};

/// The service's name: the default process id and the stats file's
/// `service`.
pub const SERVICE: &str = "sepf-dynamics";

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
        let Identity {
            domain,
            id,
            heartbeat,
        } = args.identity.resolve(SERVICE, &env)?;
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
            domain,
            id,
            heartbeat,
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

/// What a clean run ended with.
pub use sepf_node::service::Report;
/// [`run`] failed (`Usage`: the trajectory file cannot be written).
pub use sepf_node::service::RunError;

/// Everything measured outside [`Dynamics`].
struct Measures {
    end_to_end: Histogram<u64>,
    filter_to_dynamics: Histogram<u64>,
    tick_interval: Histogram<u64>,
    tick_rate: RateMeter,
    states_published: u64,
    trajectory_rows: u64,
}

/// Runs the service until SIGINT/SIGTERM; writes the stats file at a clean
/// exit. Never blocks outside the `EventLoop`.
pub fn run(config: &Config) -> Result<Report, RunError> {
    let start_ns = monotonic_ns();
    let Some(ctx) =
        open_node(&config.domain, &config.id).map_err(|e| RunError::Setup(e.to_string()))?
    else {
        return Ok(Report::terminated_during_setup(&config.id, SERVICE));
    };
    // The subscriber before the publisher: once a peer sees our first state,
    // our subscription exists and no reference it sends is missed.
    let references = ctx
        .subscriber::<VelocityReference>()
        .map_err(|e| RunError::setup("filter/reference", e))?;
    let states = ctx
        .publisher::<VehicleState>()
        .map_err(|e| RunError::setup("vehicle/state", e))?;
    let event_loop = EventLoop::with_heartbeat(&ctx, config.heartbeat)
        .map_err(|e| RunError::setup("event loop", e))?;
    event_loop.track(&references);
    let reference_wake = event_loop
        .attach(&references)
        .map_err(|e| RunError::setup("attach filter/reference", e))?;
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let tick = event_loop
        .attach_interval(period)
        .map_err(|e| RunError::setup("attach interval", e))?;

    let mut trajectory = match &config.trajectory {
        Some(path) => Some(
            TrajectoryWriter::create(path, config.trajectory_hz, start_ns)
                .map_err(|e| RunError::Usage(format!("--trajectory {}: {e}", path.display())))?,
        ),
        None => None,
    };

    let scenario = &config.scenario;
    let mut dynamics = Dynamics::new(scenario, config.reference_timeout, monotonic_ns());
    let mut m = Measures {
        end_to_end: latency_histogram(),
        filter_to_dynamics: latency_histogram(),
        tick_interval: latency_histogram(),
        tick_rate: RateMeter::default(),
        states_published: 0,
        trajectory_rows: 0,
    };
    let mut last_tick_ns: Option<u64> = None;
    let mut fatal: Option<RunError> = None;
    let mut trajectory_failed = false;
    let mut non_finite_logged = false;

    event_loop.set_ready();
    eprintln!(
        "started: domain {} id {} scenario {} ({}) model {} start {:?} yaw {} deg, r_u {} m, \
         {} Hz ({} sub-step(s) of max {:.4} s), reference timeout {} ms, trajectory {}",
        config.domain,
        config.id,
        config.scenario_arg,
        scenario.name,
        scenario.vehicle.model.name(),
        scenario.vehicle.start.to_array(),
        scenario.vehicle.yaw_deg,
        scenario.filter.r_u,
        config.rate_hz,
        vehicle::substeps_for(
            (1.0 / config.rate_hz) as f32,
            scenario.vehicle.model.max_dt()
        ),
        scenario.vehicle.model.max_dt(),
        config.reference_timeout.as_millis(),
        config
            .trajectory
            .as_ref()
            .map_or("off".to_string(), |p| format!(
                "{} at {} Hz",
                p.display(),
                config.trajectory_hz
            )),
    );
    eprintln!("no reference yet: holding at rest (v_ref = 0)");

    let mut last_cloud_seq: Option<u64> = None;
    let exit = event_loop.run(|wake| {
        if wake.fired(&reference_wake) {
            let result = references.for_each(|r| {
                let outcome = dynamics.on_reference(&r.msg, r.received_ns);
                if outcome == ReferenceOutcome::NonFinite && !non_finite_logged {
                    eprintln!(
                        "refused reference seq {}: non-finite v_ref {:?} / yaw rate {} (further ones only counted)",
                        r.msg.seq, r.msg.v_ref, r.msg.yaw_rate
                    );
                    non_finite_logged = true;
                }
                record_ns(
                    &mut m.filter_to_dynamics,
                    r.received_ns.saturating_sub(r.msg.stamp_published_ns),
                );
                // End to end is per cloud: the filter also re-publishes on a
                // command change or a brake refresh with the same (older)
                // cloud's stamps, which would read as a long latency.
                if r.msg.cloud_seq != NO_SEQ
                    && r.msg.cloud_stamp_taken_ns != 0
                    && last_cloud_seq.replace(r.msg.cloud_seq) != Some(r.msg.cloud_seq)
                {
                    record_ns(
                        &mut m.end_to_end,
                        r.received_ns.saturating_sub(r.msg.cloud_stamp_taken_ns),
                    );
                }
            });
            if let Err(e) = result {
                fatal = Some(RunError::Runtime(format!("filter/reference: {e}")));
                return Flow::Stop;
            }
        }
        if wake.fired(&tick) {
            let now = monotonic_ns();
            m.tick_rate.record(now);
            if let Some(last) = last_tick_ns.replace(now) {
                record_ns(&mut m.tick_interval, now.saturating_sub(last));
            }
            let events = dynamics.tick(now);
            log_events(&events, &dynamics);
            event_loop.set_degraded(dynamics.input().is_braking());
            match states.publish(dynamics.state_message(now)) {
                Ok(_) => m.states_published += 1,
                Err(e) => {
                    fatal = Some(RunError::Runtime(format!("vehicle/state: {e}")));
                    return Flow::Stop;
                }
            }
            if let Some(w) = trajectory.as_mut().filter(|_| !trajectory_failed) {
                if let Err(e) = w.maybe_write(&dynamics, now, start_ns) {
                    eprintln!("trajectory: write failed, no more rows: {e}");
                    trajectory_failed = true;
                }
            }
        }
        Flow::Continue
    });

    if let Some(w) = trajectory.as_mut() {
        m.trajectory_rows = w.rows();
        if let Err(e) = w.flush() {
            eprintln!("trajectory: flush failed: {e}");
        }
    }
    if let Some(e) = fatal {
        return Err(e);
    }
    let exit = exit.map_err(|e| RunError::Runtime(e.to_string()))?;

    let duration_s = monotonic_ns().saturating_sub(start_ns) as f64 * 1e-9;
    let stats = stats_json(config, &dynamics, &references.stats(), &m, duration_s);
    let metrics = dynamics.metrics();
    eprintln!(
        "stopped ({exit:?}) after {duration_s:.1} s: {} ticks ({:.0} Hz), final position {:?}, \
         min clearance {:.3} m, collisions {}, references {} (lost {}), stale transitions {}, \
         end-to-end p50/p99/max {}/{}/{} us",
        metrics.ticks,
        m.tick_rate.rate_hz(),
        dynamics.state().position.to_array(),
        metrics.min_clearance_m,
        metrics.collisions,
        references.stats().received,
        references.stats().lost,
        metrics.stale_transitions,
        stats["end_to_end_us"]["p50"],
        stats["end_to_end_us"]["p99"],
        stats["end_to_end_us"]["max"],
    );
    let stats_file = write_stats_into(config.stats_dir.as_deref(), &config.id, &stats)?;
    Ok(Report {
        exit: Some(exit),
        stats,
        stats_file,
    })
}

fn log_events(events: &TickEvents, dynamics: &Dynamics<'_>) {
    if let Some((before, after)) = events.input_change {
        match (before, after) {
            (_, InputState::Fresh) => eprintln!(
                "reference {}: applying seq {} ({})",
                if before == InputState::NoReference {
                    "received"
                } else {
                    "fresh again"
                },
                dynamics.held_reference().map_or(NO_SEQ, |h| h.seq),
                dynamics.status_word(),
            ),
            (_, InputState::Stale) => eprintln!(
                "reference stale (last seq {}): braking to rest",
                dynamics.held_reference().map_or(NO_SEQ, |h| h.seq),
            ),
            (_, InputState::NoReference) => {}
        }
    }
    if events.collision_entered {
        eprintln!(
            "COLLISION: clearance {:.3} m at {:?}",
            dynamics.clearance_m(),
            dynamics.state().position.to_array()
        );
    }
    if events.collision_left {
        eprintln!(
            "clear of obstacles again: clearance {:.3} m",
            dynamics.clearance_m()
        );
    }
    if let Some(stall) = events.stalled_s {
        eprintln!(
            "stall: {:.0} ms since the last tick, integrated {:.0} ms",
            stall * 1e3,
            vehicle::MAX_TICK_DT_S * 1e3
        );
    }
}

fn stats_json(
    config: &Config,
    dynamics: &Dynamics<'_>,
    refs: &sepf_node::SeqStats,
    m: &Measures,
    duration_s: f64,
) -> Value {
    let metrics = dynamics.metrics();
    let topic = sepf_msgs::FILTER_REFERENCE.service;
    json!({
        "id": config.id,
        "pid": std::process::id(),
        "service": SERVICE,
        "scenario": config.scenario.name,
        "model": config.scenario.vehicle.model.name(),
        "duration_s": duration_s,
        "received": { topic: refs.received },
        "lost": { topic: refs.lost },
        "restarts": { topic: refs.restarts },
        "ticks": metrics.ticks,
        "states_published": m.states_published,
        // Ticks per second from the first tick to the last (not the setup).
        "rate_hz_measured": m.tick_rate.rate_hz(),
        "tick_interval_us": summary(&m.tick_interval),
        "clamped_ticks": metrics.clamped_ticks,
        "model_steps": metrics.model_steps,
        "sim_time_s": metrics.sim_time_s,
        "final_position": dynamics.state().position.to_array(),
        "final_speed_mps": dynamics.state().speed(),
        // serde_json writes a non-finite number (empty world: +inf) as null.
        "min_clearance_m": metrics.min_clearance_m,
        "collisions": metrics.collisions,
        "distance_m": metrics.distance_m,
        "stale_transitions": metrics.stale_transitions,
        "references_non_finite": metrics.references_non_finite,
        "end_to_end_us": summary(&m.end_to_end),
        "filter_to_dynamics_us": summary(&m.filter_to_dynamics),
        "trajectory_rows": m.trajectory_rows,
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
        assert_eq!((c.domain.as_str(), c.id.as_str()), ("env_dom", "dyn1"));
        assert_eq!(c.stats_dir, Some(PathBuf::from("/tmp/x")));
        let c = Config::resolve(args(&["--domain", "flag_dom", "--id", "d"]), env).unwrap();
        assert_eq!((c.domain.as_str(), c.id.as_str()), ("flag_dom", "d"));
        let c = Config::resolve(args(&["--domain", "x"]), no_env).unwrap();
        assert_eq!(c.id, SERVICE);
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
