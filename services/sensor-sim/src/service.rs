//! The sensor's loop over iceoryx2: take the newest `vehicle/state`, scan
//! the world from it ([`crate::scanner::SensorSim`], no IPC) at `--rate-hz`,
//! publish the cloud. Everything waits in the node crate's `EventLoop`, so
//! SIGINT/SIGTERM end it cleanly; [`SensorLoop`] holds what lives between
//! wake-ups and its methods are the loop body.

use std::time::Duration;

use hdrhistogram::Histogram;
use serde_json::{json, Value};

use sepf_msgs::{monotonic_ns, CloudHeader, Point, VehicleState, FRAME_BODY_FLU};
use sepf_node::logging::Tally;
use sepf_node::service::{
    open_node, write_stats_into, LoopFailure, Report, RunError, ServiceFailure, SetupError,
};
use sepf_node::{exit_code, CloudPublisher, EventLoop, Flow, NodeContext, Subscriber, TakeError};

use crate::config::Config;
use crate::scanner::{PoseSource, SensorSim};
use crate::stats::{latency_histogram, record_ns, summary, RateMeter};
use crate::SERVICE;

/// Without a new `vehicle/state` for this long the service says so in the
/// log (it keeps scanning from the last pose; the clouds carry that pose's
/// stamp, so consumers see them age).
pub const STATE_SILENCE: Duration = Duration::from_secs(1);

/// The service could not run; each kind has its exit status
/// ([`ServiceError::exit_code`]).
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The scenario's `[sensor]` cannot be built (exit 2).
    #[error("--scenario {scenario}: sensor.{source}")]
    Sensor {
        /// The scenario as given on the command line.
        scenario: String,
        /// Which field breaks which rule.
        #[source]
        source: sepf_sim::world::SpecError,
    },
    /// iceoryx2 setup failed: node, ports, event loop (exit 3).
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// Taking states, publishing clouds or the event loop failed (exit 1).
    #[error(transparent)]
    Loop(#[from] LoopFailure),
    /// The stats file could not be written (exit 1).
    #[error(transparent)]
    Stats(#[from] RunError),
}

impl ServiceError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::Sensor { .. } => exit_code::USAGE,
            Self::Setup(_) => exit_code::SETUP,
            Self::Loop(_) => exit_code::FAILURE,
            Self::Stats(e) => e.exit_code(),
        }
    }
}

impl ServiceFailure for ServiceError {
    fn exit_code(&self) -> i32 {
        ServiceError::exit_code(self)
    }
}

/// The input topic.
const STATES: &str = sepf_msgs::VEHICLE_STATE.service;
/// The output topic.
const CLOUDS: &str = sepf_msgs::SENSOR_POINTS.service;

/// The sensor's input and output ports.
pub struct SensorPorts {
    /// `vehicle/state`.
    pub states: Subscriber<VehicleState>,
    /// `sensor/points`, its shared memory sized for `max_points`.
    pub clouds: CloudPublisher,
}

impl SensorPorts {
    /// Opens both ports on `ctx`, the subscriber first (as every service:
    /// a peer that sees our output finds our input already there).
    pub fn open(ctx: &NodeContext, max_points: usize) -> Result<Self, SetupError> {
        let states = ctx
            .subscriber::<VehicleState>()
            .map_err(SetupError::port(STATES))?;
        let clouds = ctx
            .cloud_publisher(max_points)
            .map_err(SetupError::port(CLOUDS))?;
        Ok(Self { states, clouds })
    }
}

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
}

/// The sensor between wake-ups: the simulated sensor at its latest pose,
/// the counters and timings. [`SensorLoop::on_state`],
/// [`SensorLoop::on_state_silence`] and [`SensorLoop::on_tick`] are the
/// loop body [`run`] calls.
pub struct SensorLoop<'s> {
    sim: SensorSim<'s>,
    /// The scan period (a scan longer than it is said once).
    period: Duration,
    counters: Counters,
    scan_us: Histogram<u64>,
    publish_us: Histogram<u64>,
    cloud_rate: RateMeter,
    /// No state for [`STATE_SILENCE`]: said once until states flow again.
    state_silent: bool,
    slow_scan_logged: bool,
    /// Refused states (said once, counted in the stats).
    invalid_states: Tally,
}

impl<'s> SensorLoop<'s> {
    /// The sensor of `config`, at the scenario's start pose.
    pub fn new(config: &'s Config) -> Result<Self, ServiceError> {
        let sim = SensorSim::new(&config.scenario, config.sensor_id, Some(config.max_points))
            .map_err(|source| ServiceError::Sensor {
                scenario: config.scenario_arg.clone(),
                source,
            })?;
        Ok(Self {
            sim,
            period: Duration::from_secs_f64(1.0 / config.rate_hz),
            counters: Counters::default(),
            scan_us: latency_histogram(),
            publish_us: latency_histogram(),
            cloud_rate: RateMeter::default(),
            state_silent: false,
            slow_scan_logged: false,
            invalid_states: Tally::default(),
        })
    }

    /// Clouds published so far.
    pub fn clouds_published(&self) -> u64 {
        self.counters.clouds
    }

    /// A state arrived: says so if states had gone quiet, and takes the
    /// newest.
    pub fn on_state(&mut self, states: &Subscriber<VehicleState>) -> Result<(), TakeError> {
        if self.state_silent {
            tracing::info!("vehicle/state flowing again");
            self.state_silent = false;
        }
        self.take_state(states)
    }

    /// No state for [`STATE_SILENCE`]: said once (not before the first
    /// state: until then the start pose is the plan, not a silence).
    pub fn on_state_silence(&mut self) {
        if !self.state_silent && self.sim.pose().source != PoseSource::Start {
            tracing::warn!(
                "no vehicle/state for {} ms: scanning from the last pose (its stamp ages)",
                STATE_SILENCE.as_millis()
            );
            self.state_silent = true;
        }
    }

    /// One scan period: takes a state that came without a notification,
    /// scans at the current time and publishes the cloud.
    pub fn on_tick(&mut self, ports: &SensorPorts) -> Result<(), LoopFailure> {
        // A state kept as history (published before this process
        // subscribed) comes without a notification: poll it here too.
        self.take_state(&ports.states)
            .map_err(LoopFailure::receive(STATES))?;
        let t0 = monotonic_ns();
        let scan = self.sim.scan(t0);
        let t1 = monotonic_ns();
        record_ns(&mut self.scan_us, t1 - t0);
        if !self.slow_scan_logged && u128::from(t1 - t0) > self.period.as_nanos() {
            tracing::warn!(
                "scan took {} us, longer than the {} us period: the rate will fall short",
                (t1 - t0) / 1000,
                self.period.as_micros()
            );
            self.slow_scan_logged = true;
        }
        let c = &mut self.counters;
        if scan.pose.source == PoseSource::Start {
            c.scans_from_start += 1;
        }
        if scan.truncated > 0 {
            c.clouds_truncated += 1;
            c.points_truncated += scan.truncated as u64;
            if c.clouds_truncated == 1 {
                tracing::warn!(
                    "cloud of {} points cut to --max-points {} (further cuts only counted)",
                    scan.points.len() + scan.truncated,
                    scan.points.len()
                );
            }
        }
        let header = CloudHeader {
            stamp_taken_ns: scan.stamp_taken_ns,
            sensor_id: scan.sensor_id,
            frame: FRAME_BODY_FLU,
            ..Default::default()
        };
        let points = scan.points;
        let n = points.len();
        ports
            .clouds
            .publish_from_fn(header, n, |i| Point::from(points[i]))
            .map_err(LoopFailure::publish(CLOUDS))?;
        record_ns(&mut self.publish_us, monotonic_ns() - t1);
        self.cloud_rate.record(t1);
        c.clouds += 1;
        c.points_sum += n as u64;
        c.points_max = c.points_max.max(n);
        c.points_min = Some(c.points_min.map_or(n, |m| m.min(n)));
        Ok(())
    }

    /// Takes the newest state (if any) into the sensor; says the first one
    /// and the first refused one.
    fn take_state(&mut self, states: &Subscriber<VehicleState>) -> Result<(), TakeError> {
        let Some(r) = states.take_latest()? else {
            return Ok(());
        };
        let first = self.sim.pose().source == PoseSource::Start;
        match self.sim.set_state(&r.msg) {
            Ok(()) if first => tracing::info!(
                "vehicle/state received (seq {}): scanning from {:?}",
                r.msg.seq,
                r.msg.position
            ),
            Ok(()) => {}
            Err(e) => {
                if self.invalid_states.note() {
                    tracing::warn!(
                        "refused vehicle/state seq {}: {e}; keeping the previous pose (further ones only counted)",
                        r.msg.seq
                    );
                } else {
                    tracing::debug!("refused vehicle/state seq {}: {e}", r.msg.seq);
                }
            }
        }
        Ok(())
    }
}

/// Runs the service until SIGINT/SIGTERM; writes the stats file at a clean
/// exit. Never blocks outside the `EventLoop`.
pub fn run(config: &Config) -> Result<Report, ServiceError> {
    let start_ns = monotonic_ns();
    let mut sensor = SensorLoop::new(config)?;
    let identity = &config.identity;
    let Some(ctx) = open_node(&identity.domain, &identity.id).map_err(SetupError::Node)? else {
        return Ok(Report::terminated_during_setup(&identity.id, SERVICE));
    };
    let ports = SensorPorts::open(&ctx, config.max_points)?;
    let setup = SetupError::event_loop;
    let event_loop =
        EventLoop::with_heartbeat(&ctx, identity.heartbeat).map_err(setup("event loop"))?;
    event_loop.track(&ports.states);
    let state_wake = event_loop
        .attach_deadline(&ports.states, STATE_SILENCE)
        .map_err(setup("attach vehicle/state"))?;
    let tick = event_loop
        .attach_interval(sensor.period)
        .map_err(setup("attach interval"))?;

    event_loop.set_ready();
    log_start(config, &sensor);

    let mut fatal: Option<ServiceError> = None;
    let exit = event_loop.run(|wake| {
        if wake.fired(&state_wake) {
            if let Err(e) = sensor.on_state(&ports.states) {
                fatal = Some(LoopFailure::receive(STATES)(e).into());
                return Flow::Stop;
            }
        }
        if wake.missed_deadline(&state_wake) {
            sensor.on_state_silence();
        }
        if wake.fired(&tick) {
            if let Err(e) = sensor.on_tick(&ports) {
                fatal = Some(e.into());
                return Flow::Stop;
            }
        }
        Flow::Continue
    });
    if let Some(e) = fatal {
        return Err(e);
    }
    let exit = exit.map_err(LoopFailure::Loop)?;

    let duration_s = monotonic_ns().saturating_sub(start_ns) as f64 * 1e-9;
    let st = ports.states.stats();
    let stats = stats_json(config, &sensor, &st, duration_s);
    let c = &sensor.counters;
    tracing::info!(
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
    let stats_file = write_stats_into(config.stats_dir.as_deref(), &identity.id, &stats)?;
    Ok(Report {
        exit: Some(exit),
        stats,
        stats_file,
    })
}

/// The startup lines: who, which sensor, at what rate, from which pose.
fn log_start(config: &Config, sensor: &SensorLoop<'_>) {
    let scenario = &config.scenario;
    let spec = sensor.sim.sensor().spec();
    tracing::info!(
        "started: domain {} id {} scenario {} ({}) sensor {} of {}: {:?} {} rays, range {} m, \
         {} Hz, max {} points ({} obstacles)",
        config.identity.domain,
        config.identity.id,
        config.scenario_arg,
        scenario.name,
        config.sensor_id,
        scenario.sensors.len(),
        spec.kind,
        sensor.sim.sensor().ray_count(),
        spec.range_m,
        config.rate_hz,
        config.max_points,
        scenario.world.len(),
    );
    tracing::info!(
        "no vehicle/state yet: scanning from the scenario's start pose {:?}, yaw {} deg",
        scenario.vehicle.start.to_array(),
        scenario.vehicle.yaw_deg
    );
}

/// The stats file's content (the fields the crate doc lists).
fn stats_json(
    config: &Config,
    sensor: &SensorLoop<'_>,
    st: &sepf_node::SeqStats,
    duration_s: f64,
) -> Value {
    let c = &sensor.counters;
    let topic = sepf_msgs::VEHICLE_STATE.service;
    json!({
        "id": config.identity.id,
        "pid": std::process::id(),
        "service": SERVICE,
        "scenario": config.scenario.name,
        "sensor": {"id": config.sensor_id, "kind": format!("{:?}", sensor.sim.sensor().spec().kind).to_lowercase(), "rays": sensor.sim.sensor().ray_count()},
        "rate_hz": config.rate_hz,
        "max_points": config.max_points,
        "duration_s": duration_s,
        "received": { topic: st.received },
        "lost": { topic: st.lost },
        "restarts": { topic: st.restarts },
        "clouds_published": c.clouds,
        // Clouds per second from the first to the last (not the setup).
        "rate_hz_measured": sensor.cloud_rate.rate_hz(),
        "points_per_cloud": {
            "mean": if c.clouds > 0 { c.points_sum as f64 / c.clouds as f64 } else { 0.0 },
            "min": c.points_min.unwrap_or(0),
            "max": c.points_max,
        },
        "clouds_truncated": c.clouds_truncated,
        "points_truncated": c.points_truncated,
        "scans_from_start_pose": c.scans_from_start,
        "invalid_states": sensor.invalid_states.count(),
        "scan_us": summary(&sensor.scan_us),
        "publish_us": summary(&sensor.publish_us),
    })
}
