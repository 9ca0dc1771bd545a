//! The dynamics' loop over iceoryx2: take the references, tick the vehicle
//! ([`crate::vehicle::Dynamics`], no IPC) at `--rate-hz`, publish its state.
//! Everything waits in the node crate's `EventLoop`, so SIGINT/SIGTERM end
//! it cleanly; [`DynamicsLoop`] holds what lives between wake-ups and its
//! two methods are the loop body.

use std::path::PathBuf;
use std::time::Duration;

use hdrhistogram::Histogram;
use serde_json::{json, Value};

use sepf_msgs::{monotonic_ns, VehicleState, VelocityReference, NO_SEQ};
use sepf_node::logging::Tally;
use sepf_node::service::{
    open_node, write_stats_into, LoopFailure, Report, RunError, ServiceFailure, SetupError,
};
use sepf_node::{
    exit_code, EventLoop, Flow, NodeContext, PublishError, Publisher, Subscriber, TakeError,
};

use crate::config::Config;
use crate::stats::{latency_histogram, record_ns, summary, RateMeter};
use crate::trajectory::TrajectoryWriter;
use crate::vehicle::{self, Dynamics, InputState, ReferenceOutcome, TickEvents};
use crate::SERVICE;

/// The service could not run; each kind has its exit status
/// ([`ServiceError::exit_code`]).
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// iceoryx2 setup failed: node, ports, event loop (exit 3).
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The `--trajectory` file cannot be created (exit 2: the argument
    /// names a file that cannot be written).
    #[error("--trajectory {}: {source}", path.display())]
    Trajectory {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Taking references, publishing states or the event loop failed
    /// (exit 1).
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
            Self::Setup(_) => exit_code::SETUP,
            Self::Trajectory { .. } => exit_code::USAGE,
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
const REFERENCES: &str = sepf_msgs::FILTER_REFERENCE.service;
/// The output topic.
const STATES: &str = sepf_msgs::VEHICLE_STATE.service;

/// The dynamics' input and output ports.
pub struct DynamicsPorts {
    /// `filter/reference`.
    pub references: Subscriber<VelocityReference>,
    /// `vehicle/state`.
    pub states: Publisher<VehicleState>,
}

impl DynamicsPorts {
    /// Opens both ports on `ctx`, the subscriber first: once a peer sees
    /// our first state, our subscription exists and no reference it sends
    /// is missed.
    pub fn open(ctx: &NodeContext) -> Result<Self, SetupError> {
        let references = ctx
            .subscriber::<VelocityReference>()
            .map_err(SetupError::port(REFERENCES))?;
        let states = ctx
            .publisher::<VehicleState>()
            .map_err(SetupError::port(STATES))?;
        Ok(Self { references, states })
    }
}

/// Everything measured outside [`Dynamics`].
struct Measures {
    /// Cloud taken → reference received, per cloud, µs.
    end_to_end: Histogram<u64>,
    /// Reference published → received, µs.
    filter_to_dynamics: Histogram<u64>,
    /// Time between ticks, µs.
    tick_interval: Histogram<u64>,
    tick_rate: RateMeter,
    states_published: u64,
    trajectory_rows: u64,
}

/// The vehicle between wake-ups: the dynamics, the measures, the
/// trajectory file. [`DynamicsLoop::on_references`] and
/// [`DynamicsLoop::on_tick`] are the loop body [`run`] calls.
pub struct DynamicsLoop<'s> {
    dynamics: Dynamics<'s>,
    measures: Measures,
    trajectory: Option<TrajectoryWriter>,
    /// A write failed: no more rows (said once).
    trajectory_failed: bool,
    /// Non-finite references refused (said once, counted in the stats).
    non_finite: Tally,
    /// The cloud the last end-to-end latency was recorded for.
    last_cloud_seq: Option<u64>,
    last_tick_ns: Option<u64>,
    /// When the service started, monotonic ns (trajectory times count from
    /// it).
    start_ns: u64,
}

impl<'s> DynamicsLoop<'s> {
    /// The vehicle of `config` at rest at its start pose, no reference yet;
    /// creates the trajectory file if one is asked for.
    pub fn new(config: &'s Config, start_ns: u64) -> Result<Self, ServiceError> {
        let trajectory = match &config.trajectory {
            Some(path) => Some(
                TrajectoryWriter::create(path, config.trajectory_hz, start_ns).map_err(
                    |source| ServiceError::Trajectory {
                        path: path.clone(),
                        source,
                    },
                )?,
            ),
            None => None,
        };
        Ok(Self {
            dynamics: Dynamics::new(&config.scenario, config.reference_timeout, monotonic_ns()),
            measures: Measures {
                end_to_end: latency_histogram(),
                filter_to_dynamics: latency_histogram(),
                tick_interval: latency_histogram(),
                tick_rate: RateMeter::default(),
                states_published: 0,
                trajectory_rows: 0,
            },
            trajectory,
            trajectory_failed: false,
            non_finite: Tally::default(),
            last_cloud_seq: None,
            last_tick_ns: None,
            start_ns,
        })
    }

    /// The vehicle.
    pub fn dynamics(&self) -> &Dynamics<'s> {
        &self.dynamics
    }

    /// States published so far.
    pub fn states_published(&self) -> u64 {
        self.measures.states_published
    }

    /// Takes every queued reference into the dynamics (the newest applies
    /// at the next tick) and records the latencies.
    pub fn on_references(
        &mut self,
        references: &Subscriber<VelocityReference>,
    ) -> Result<(), TakeError> {
        references.for_each(|r| {
            let outcome = self.dynamics.on_reference(&r.msg, r.received_ns);
            if outcome == ReferenceOutcome::NonFinite {
                if self.non_finite.note() {
                    tracing::warn!(
                        "refused reference seq {}: non-finite v_ref {:?} / yaw rate {} (further ones only counted)",
                        r.msg.seq, r.msg.v_ref, r.msg.yaw_rate
                    );
                } else {
                    tracing::debug!("refused reference seq {}: non-finite", r.msg.seq);
                }
            }
            record_ns(
                &mut self.measures.filter_to_dynamics,
                r.received_ns.saturating_sub(r.msg.stamp_published_ns),
            );
            // End to end is per cloud: the filter also re-publishes on a
            // command change or a brake refresh with the same (older)
            // cloud's stamps, which would read as a long latency.
            if r.msg.cloud_seq != NO_SEQ
                && r.msg.cloud_stamp_taken_ns != 0
                && self.last_cloud_seq.replace(r.msg.cloud_seq) != Some(r.msg.cloud_seq)
            {
                record_ns(
                    &mut self.measures.end_to_end,
                    r.received_ns.saturating_sub(r.msg.cloud_stamp_taken_ns),
                );
            }
        })?;
        Ok(())
    }

    /// One tick at `now_ns`: integrates the vehicle, says what changed,
    /// publishes its state, writes a trajectory row when one is due.
    /// Returns whether the vehicle is braking (no fresh reference).
    pub fn on_tick(
        &mut self,
        states: &Publisher<VehicleState>,
        now_ns: u64,
    ) -> Result<bool, PublishError> {
        let m = &mut self.measures;
        m.tick_rate.record(now_ns);
        if let Some(last) = self.last_tick_ns.replace(now_ns) {
            record_ns(&mut m.tick_interval, now_ns.saturating_sub(last));
        }
        let events = self.dynamics.tick(now_ns);
        log_events(&events, &self.dynamics);
        states.publish(self.dynamics.state_message(now_ns))?;
        m.states_published += 1;
        if let Some(w) = self.trajectory.as_mut().filter(|_| !self.trajectory_failed) {
            if let Err(e) = w.maybe_write(&self.dynamics, now_ns, self.start_ns) {
                tracing::error!("trajectory: write failed, no more rows: {e}");
                self.trajectory_failed = true;
            }
        }
        Ok(self.dynamics.input().is_braking())
    }

    /// Flushes the trajectory file (a failure is said, the run still
    /// counts) and keeps its row count for the stats.
    fn finish_trajectory(&mut self) {
        if let Some(w) = self.trajectory.as_mut() {
            self.measures.trajectory_rows = w.rows();
            if let Err(e) = w.flush() {
                tracing::error!("trajectory: flush failed: {e}");
            }
        }
    }
}

/// Runs the service until SIGINT/SIGTERM; writes the stats file at a clean
/// exit. Never blocks outside the `EventLoop`.
pub fn run(config: &Config) -> Result<Report, ServiceError> {
    let start_ns = monotonic_ns();
    let identity = &config.identity;
    let Some(ctx) = open_node(&identity.domain, &identity.id).map_err(SetupError::Node)? else {
        return Ok(Report::terminated_during_setup(&identity.id, SERVICE));
    };
    let ports = DynamicsPorts::open(&ctx)?;
    let setup = SetupError::event_loop;
    let event_loop =
        EventLoop::with_heartbeat(&ctx, identity.heartbeat).map_err(setup("event loop"))?;
    event_loop.track(&ports.references);
    let reference_wake = event_loop
        .attach(&ports.references)
        .map_err(setup("attach filter/reference"))?;
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let tick = event_loop
        .attach_interval(period)
        .map_err(setup("attach interval"))?;
    let mut vehicle = DynamicsLoop::new(config, start_ns)?;

    event_loop.set_ready();
    log_start(config);
    tracing::info!("no reference yet: holding at rest (v_ref = 0)");

    let mut fatal: Option<ServiceError> = None;
    let exit = event_loop.run(|wake| {
        if wake.fired(&reference_wake) {
            if let Err(e) = vehicle.on_references(&ports.references) {
                fatal = Some(LoopFailure::receive(REFERENCES)(e).into());
                return Flow::Stop;
            }
        }
        if wake.fired(&tick) {
            match vehicle.on_tick(&ports.states, monotonic_ns()) {
                Ok(braking) => event_loop.set_degraded(braking),
                Err(e) => {
                    fatal = Some(LoopFailure::publish(STATES)(e).into());
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    });

    vehicle.finish_trajectory();
    if let Some(e) = fatal {
        return Err(e);
    }
    let exit = exit.map_err(LoopFailure::Loop)?;

    let duration_s = monotonic_ns().saturating_sub(start_ns) as f64 * 1e-9;
    let references = ports.references.stats();
    let stats = stats_json(config, &vehicle, &references, duration_s);
    let metrics = vehicle.dynamics.metrics();
    tracing::info!(
        "stopped ({exit:?}) after {duration_s:.1} s: {} ticks ({:.0} Hz), final position {:?}, \
         min clearance {:.3} m, collisions {}, references {} (lost {}), stale transitions {}, \
         end-to-end p50/p99/max {}/{}/{} us",
        metrics.ticks,
        vehicle.measures.tick_rate.rate_hz(),
        vehicle.dynamics.state().position.to_array(),
        metrics.min_clearance_m,
        metrics.collisions,
        references.received,
        references.lost,
        metrics.stale_transitions,
        stats["end_to_end_us"]["p50"],
        stats["end_to_end_us"]["p99"],
        stats["end_to_end_us"]["max"],
    );
    let stats_file = write_stats_into(config.stats_dir.as_deref(), &identity.id, &stats)?;
    Ok(Report {
        exit: Some(exit),
        stats,
        stats_file,
    })
}

/// The startup line: who, which scenario and model, at what rate.
fn log_start(config: &Config) {
    let scenario = &config.scenario;
    tracing::info!(
        "started: domain {} id {} scenario {} ({}) model {} start {:?} yaw {} deg, r_u {} m, \
         {} Hz ({} sub-step(s) of max {:.4} s), reference timeout {} ms, trajectory {}",
        config.identity.domain,
        config.identity.id,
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
}

/// One line per change a tick reports (they are rare: a reference coming
/// or going stale, a collision entered or left, a stall).
fn log_events(events: &TickEvents, dynamics: &Dynamics<'_>) {
    if let Some((before, after)) = events.input_change {
        match (before, after) {
            (_, InputState::Fresh) => tracing::info!(
                "reference {}: applying seq {} ({})",
                if before == InputState::NoReference {
                    "received"
                } else {
                    "fresh again"
                },
                dynamics.held_reference().map_or(NO_SEQ, |h| h.seq),
                dynamics.status_word(),
            ),
            (_, InputState::Stale) => tracing::warn!(
                "reference stale (last seq {}): braking to rest",
                dynamics.held_reference().map_or(NO_SEQ, |h| h.seq),
            ),
            (_, InputState::NoReference) => {}
        }
    }
    if events.collision_entered {
        tracing::error!(
            "COLLISION: clearance {:.3} m at {:?}",
            dynamics.clearance_m(),
            dynamics.state().position.to_array()
        );
    }
    if events.collision_left {
        tracing::info!(
            "clear of obstacles again: clearance {:.3} m",
            dynamics.clearance_m()
        );
    }
    if let Some(stall) = events.stalled_s {
        tracing::warn!(
            "stall: {:.0} ms since the last tick, integrated {:.0} ms",
            stall * 1e3,
            vehicle::MAX_TICK_DT_S * 1e3
        );
    }
}

/// The stats file's content (the fields the crate doc lists).
fn stats_json(
    config: &Config,
    vehicle: &DynamicsLoop<'_>,
    refs: &sepf_node::SeqStats,
    duration_s: f64,
) -> Value {
    let dynamics = &vehicle.dynamics;
    let m = &vehicle.measures;
    let metrics = dynamics.metrics();
    let topic = sepf_msgs::FILTER_REFERENCE.service;
    json!({
        "id": config.identity.id,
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
