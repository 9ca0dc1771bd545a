//! The filter's main loop over iceoryx2: receive, apply the fail-safe rules
//! of `sepf_failsafe::filter`, publish. Everything waits in the node crate's
//! `EventLoop`, so SIGINT/SIGTERM end it cleanly.
//!
//! A reference is published when the rules say one is due
//! (`sepf_failsafe::filter::PublishSchedule`: at start, on every new cloud
//! (the newest of those queued: latest wins), on a change of status or
//! command, and while braking every refresh period). Deadlines on the three
//! inputs wake the loop the moment one goes quiet; the refresh interval
//! catches inputs that age by stamp.

use std::time::Duration;

use sepf_msgs::{
    monotonic_ns, OperatorCommand, ReferenceStatus, VehicleState, VelocityReference, FRAME_BODY_FLU,
};
use sepf_node::logging::Tally;
use sepf_node::service::{open_node, write_stats_file_logged, Report, ServiceFailure};
use sepf_node::{
    age_ns, exit_code, CloudSubscriber, EventLoop, Flow, LoopError, NodeContext, NodeContextError,
    PortError, Publisher, Received, SeqEvent, Subscriber, TakeError,
};
use serde_json::{json, Value};

use sepf_failsafe::filter::{
    check_stamp, effective_stamp, points_as_vec3, CloudInfo, PublishSchedule, StampCheck, Timed,
};
use sepf_failsafe::sensors::{MultiSensorFilter, Receipt, SeqNote};

use crate::config::FilterConfig;
use crate::producers::{
    excess, Excess, ProducerAction, ProducerGuard, ProducerLimits, PublisherCounts,
};
use crate::stats::{self, FilterStats, Input, PerInput};

/// The service could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The parameters were refused by the filter (cannot happen after
    /// [`crate::config::Args::resolve`]).
    #[error("filter parameters: {0}")]
    Params(#[from] sepf::ParamError),
    /// The sensor declarations were refused (cannot happen after
    /// [`crate::config::Args::resolve`]).
    #[error("sensors: {0}")]
    Sensors(String),
    /// iceoryx2 node creation failed.
    #[error("node setup: {0}")]
    Node(NodeContextError),
    /// A port could not be opened (e.g. a peer with another contract).
    #[error("port setup: {0}")]
    Port(#[from] PortError),
    /// The main loop failed.
    #[error("main loop: {0}")]
    Loop(#[from] LoopError),
    /// Receiving failed in the loop.
    #[error("receive: {0}")]
    Receive(#[from] TakeError),
}

impl ServiceError {
    /// The process exit status for this error: setup failures are
    /// [`exit_code::SETUP`], failures while running [`exit_code::FAILURE`].
    pub fn exit_code(&self) -> i32 {
        match self {
            ServiceError::Params(_) | ServiceError::Sensors(_) => exit_code::USAGE,
            ServiceError::Node(_) | ServiceError::Port(_) => exit_code::SETUP,
            ServiceError::Loop(_) | ServiceError::Receive(_) => exit_code::FAILURE,
        }
    }
}

impl ServiceFailure for ServiceError {
    fn exit_code(&self) -> i32 {
        ServiceError::exit_code(self)
    }
}

/// One line per kind of event: the first at its level, the later ones at
/// `debug` (their counts are in the stats file).
#[derive(Debug, Default)]
struct Logged {
    first: PerInput<bool>,
    stale: PerInput<Tally>,
    future: PerInput<Tally>,
    restarts: PerInput<Tally>,
    truncated: Tally,
    nonfinite: Tally,
    mismatch: Tally,
    frame: Tally,
    publish_error: Tally,
    no_slot: Tally,
    /// Declared sensors stale or missing at the last reference.
    sensors_missing: u32,
}

/// The filter's input and output ports.
pub struct FilterPorts {
    /// `sensor/points`.
    pub clouds: CloudSubscriber,
    /// `operator/command`.
    pub commands: Subscriber<OperatorCommand>,
    /// `vehicle/state`.
    pub states: Subscriber<VehicleState>,
    /// `filter/reference`.
    pub references: Publisher<VelocityReference>,
}

impl FilterPorts {
    /// The live publishers of the single-producer topics now (no
    /// allocation: iceoryx2's own counts).
    pub fn publisher_counts(&self) -> PublisherCounts {
        PublisherCounts {
            state: self.states.publisher_count(),
            command: self.commands.publisher_count(),
            reference: self.references.publisher_count(),
        }
    }

    /// Opens the four ports on `ctx`.
    pub fn open(ctx: &NodeContext) -> Result<Self, PortError> {
        Ok(Self {
            clouds: ctx.cloud_subscriber()?,
            commands: ctx.subscriber::<OperatorCommand>()?,
            states: ctx.subscriber::<VehicleState>()?,
            references: ctx.publisher::<VelocityReference>()?,
        })
    }
}

/// The filter between wake-ups: the fail-safe filter over every sensor
/// (each sensor's newest cloud copied out of shared memory on receipt), the
/// counters. [`FilterLoop::cycle`] is the loop body [`run`] calls on every
/// wake-up.
pub struct FilterLoop {
    core: MultiSensorFilter,
    stats: FilterStats,
    schedule: PublishSchedule,
    logged: Logged,
    /// The single-producer rule ([`crate::producers`]).
    producers: ProducerGuard,
    producer_limits: ProducerLimits,
    /// A second live producer, while there is one: every reference brakes.
    second_producer: Option<Excess>,
}

/// How often a lasting second producer is re-confirmed through a dead-node
/// cleanup (its process may have died without removing its port).
const PRODUCER_RECHECK_NS: u64 = 1_000_000_000;

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

impl FilterConfig {
    /// The fail-safe layer this configuration runs, nothing received yet:
    /// built here only, for the service and for `sepf flight replay`, so a
    /// replay re-runs the live filter's layer.
    pub fn fail_safe_layer(&self) -> Result<MultiSensorFilter, ServiceError> {
        let filter = sepf::Filter::new(self.params)?;
        MultiSensorFilter::new(filter, self.timeouts, self.max_points, &self.sensors)
            .map_err(ServiceError::Sensors)
    }
}

impl FilterLoop {
    /// The loop of `config`, nothing received yet.
    pub fn new(config: &FilterConfig) -> Result<Self, ServiceError> {
        Ok(Self {
            core: config.fail_safe_layer()?,
            stats: FilterStats::new(),
            schedule: PublishSchedule::new(config.refresh_period()),
            logged: Logged::default(),
            producers: ProducerGuard::new(PRODUCER_RECHECK_NS),
            producer_limits: ProducerLimits::with_command_publishers(config.command_publishers),
            second_producer: None,
        })
    }

    /// One wake-up: takes what the `fired` inputs have queued, applies the
    /// rules at the current time and publishes a reference when one is due;
    /// returns the status in force. Missed deadlines and the refresh tick
    /// need no handling of their own: every wake-up re-applies the rules.
    ///
    /// `ctx` is the node the ports belong to: a topic with more live
    /// publishers than it allows is re-counted after its dead-node cleanup
    /// ([`crate::producers`]).
    pub fn cycle(
        &mut self,
        ctx: &NodeContext,
        ports: &FilterPorts,
        fired: PerInput<bool>,
    ) -> Result<ReferenceStatus, TakeError> {
        let new_cloud = fired.cloud && self.receive_clouds(&ports.clouds)?;
        if fired.command {
            self.receive_commands(&ports.commands)?;
        }
        if fired.state {
            self.receive_states(&ports.states)?;
        }
        self.check_producers(ctx, ports);
        Ok(self.update(&ports.references, new_cloud))
    }

    /// The counters so far.
    pub fn stats(&self) -> &FilterStats {
        &self.stats
    }

    /// The sensors and their counters so far.
    pub fn sensors(&self) -> &MultiSensorFilter {
        &self.core
    }

    fn note_stamp(&mut self, input: Input, taken_ns: u64, received_ns: u64, timeout: Duration) {
        let topic = input.topic();
        match check_stamp(taken_ns, received_ns, timeout) {
            StampCheck::Ok => {}
            StampCheck::Stale => {
                self.stats.stale_stamps[input] += 1;
                let age_ms = ms(age_ns(received_ns, taken_ns));
                if self.logged.stale[input].note() {
                    tracing::warn!(
                        "{topic}: sample already {age_ms:.1} ms old on arrival (timeout {} ms): \
                         stale (further ones counted in stale_stamps)",
                        timeout.as_millis()
                    );
                } else {
                    tracing::debug!("{topic}: stale sample, {age_ms:.1} ms old on arrival");
                }
            }
            StampCheck::Future => {
                self.stats.future_stamps[input] += 1;
                let ahead_ms = ms(taken_ns - received_ns);
                if self.logged.future[input].note() {
                    tracing::warn!(
                        "{topic}: stamp {ahead_ms:.1} ms ahead of arrival: used, aged from its \
                         arrival (further ones counted in future_stamps)"
                    );
                } else {
                    tracing::debug!("{topic}: stamp {ahead_ms:.1} ms ahead of arrival");
                }
            }
        }
    }

    fn note_seq(&mut self, input: Input, seq: u64, event: SeqEvent) {
        let topic = input.topic();
        match event {
            SeqEvent::First if !std::mem::replace(&mut self.logged.first[input], true) => {
                tracing::info!("{topic}: first sample, seq {seq}");
            }
            SeqEvent::First => {}
            // Two publishers taking turns (a second producer, or two
            // sensors on `sensor/points`) restart the stream on every
            // sample: said once, the rest at debug and in `restarts`.
            SeqEvent::Restart if self.logged.restarts[input].note() => tracing::warn!(
                "{topic}: publisher restarted or replaced (seq {seq}; further ones counted in \
                 restarts)"
            ),
            SeqEvent::Restart => {
                tracing::debug!("{topic}: publisher restarted or replaced (seq {seq})");
            }
            SeqEvent::InOrder | SeqEvent::Gap { .. } | SeqEvent::OutOfOrder => {}
        }
    }

    /// Takes every queued cloud, keeping the newest of each sensor; whether
    /// one was accepted.
    fn receive_clouds(&mut self, clouds: &CloudSubscriber) -> Result<bool, TakeError> {
        let mut got = false;
        // One at a time, each copied into its sensor's slot and released
        // (at most two samples are ever held: the contract's max borrowed).
        while let Some(sample) = clouds.receive()? {
            let header = *sample.header();
            let received_ns = sample.received_ns();
            let len = sample.points().len();
            self.note_seq(Input::Cloud, header.seq, sample.seq_event());
            self.note_stamp(
                Input::Cloud,
                header.stamp_taken_ns,
                received_ns,
                self.core.core().timeouts().cloud,
            );
            if header.num_points as usize != len {
                self.stats.header_mismatch += 1;
                if self.logged.mismatch.note() {
                    tracing::warn!(
                        "sensor/points seq {}: header num_points {} but {len} points: using the \
                         slice (further ones counted in header_mismatch)",
                        header.seq,
                        header.num_points
                    );
                } else {
                    tracing::debug!(
                        "sensor/points seq {}: header num_points {} but {len} points",
                        header.seq,
                        header.num_points
                    );
                }
            }
            if header.frame != FRAME_BODY_FLU {
                self.stats.unknown_frame += 1;
                if self.logged.frame.note() {
                    tracing::warn!(
                        "sensor/points seq {}: unknown frame {}: refused, braking \
                         (further ones counted in unknown_frame)",
                        header.seq,
                        header.frame
                    );
                } else {
                    tracing::debug!(
                        "sensor/points seq {}: unknown frame {}: refused",
                        header.seq,
                        header.frame
                    );
                }
            }
            if len == 0 {
                self.stats.empty_clouds += 1;
            }
            if len > self.core.core().max_points() {
                self.stats.clouds_truncated += 1;
            }
            let info = CloudInfo {
                seq: header.seq,
                stamp_taken_ns: header.stamp_taken_ns,
                stamp_published_ns: header.stamp_published_ns,
                received_ns,
                len,
                frame: header.frame,
            };
            // Copied into the sensor's slot; the sample goes back to the
            // publisher at the end of this iteration.
            let receipt =
                self.core
                    .receive(header.sensor_id, info, points_as_vec3(sample.points()));
            self.note_receipt(header.sensor_id, header.seq, receipt);
            got |= matches!(receipt, Receipt::Accepted { .. });
        }
        Ok(got)
    }

    fn note_receipt(&mut self, sensor_id: u32, seq: u64, receipt: Receipt) {
        match receipt {
            Receipt::Accepted {
                new_sensor,
                seq: note,
            } => {
                if new_sensor {
                    tracing::warn!(
                        "sensor/points: sensor {sensor_id} first seen (seq {seq}), not declared: \
                         taken as all round, its staleness brakes the filter"
                    );
                }
                match note {
                    SeqNote::Restart => {
                        tracing::warn!("sensor/points: sensor {sensor_id} restarted (seq {seq})");
                    }
                    SeqNote::First if !new_sensor => {
                        tracing::info!("sensor/points: sensor {sensor_id} first cloud, seq {seq}");
                    }
                    _ => {}
                }
            }
            Receipt::Ignored => {}
            Receipt::NoSlot => {
                if self.logged.no_slot.note() {
                    tracing::warn!(
                        "sensor/points: sensor {sensor_id}: no free slot ({} sensors at most): \
                         its clouds are not used (counted in no_slot_clouds)",
                        sepf_msgs::MAX_SENSORS
                    );
                } else {
                    tracing::debug!("sensor/points: sensor {sensor_id} seq {seq}: no free slot");
                }
            }
        }
    }

    fn receive_commands(
        &mut self,
        commands: &Subscriber<OperatorCommand>,
    ) -> Result<(), TakeError> {
        let timeout = self.core.core().timeouts().command;
        let mut newest: Option<Received<OperatorCommand>> = None;
        commands.for_each(|r| {
            self.note_seq(Input::Command, r.msg.seq, r.seq_event);
            self.note_stamp(Input::Command, r.msg.stamp_taken_ns, r.received_ns, timeout);
            newest = Some(r);
        })?;
        if let Some(r) = newest {
            self.core.set_command(Timed {
                msg: r.msg,
                received_ns: r.received_ns,
            });
        }
        Ok(())
    }

    fn receive_states(&mut self, states: &Subscriber<VehicleState>) -> Result<(), TakeError> {
        let timeout = self.core.core().timeouts().state;
        let mut newest: Option<Received<VehicleState>> = None;
        states.for_each(|r| {
            self.note_seq(Input::State, r.msg.seq, r.seq_event);
            self.note_stamp(Input::State, r.msg.stamp_taken_ns, r.received_ns, timeout);
            newest = Some(r);
        })?;
        if let Some(r) = newest {
            self.core.set_state(Timed {
                msg: r.msg,
                received_ns: r.received_ns,
            });
        }
        Ok(())
    }

    /// Applies the single-producer rule to the topics' publisher counts now
    /// (`count` reads them without allocating; a dead-node cleanup and a
    /// recount only when a topic is over its limit).
    fn check_producers(&mut self, ctx: &NodeContext, ports: &FilterPorts) {
        let count = || ports.publisher_counts();
        let now_ns = monotonic_ns();
        let action = match self
            .producers
            .decide(excess(count(), self.producer_limits), now_ns)
        {
            ProducerAction::CleanUpAndRecount => {
                let _ = ctx.cleanup_dead_nodes();
                self.producers
                    .confirm(excess(count(), self.producer_limits), now_ns)
            }
            action => action,
        };
        let now = match action {
            ProducerAction::Brake(e) => Some(e),
            ProducerAction::Fly | ProducerAction::CleanUpAndRecount => None,
        };
        match (self.second_producer, now) {
            (None, Some(e)) => tracing::warn!("second producer: {e}: braking until it leaves"),
            (Some(e), None) => tracing::info!("second producer gone ({} back to one)", e.topic),
            _ => {}
        }
        self.second_producer = now;
    }

    fn describe(&self, now_ns: u64) -> String {
        let i = &self.core.core().inputs;
        let age = |stamp: u64, received: u64| {
            format!(
                "{:.0} ms",
                ms(age_ns(now_ns, effective_stamp(stamp, received)))
            )
        };
        let cloud = i.cloud.map_or("none".into(), |c| {
            format!("seq {} age {}", c.seq, age(c.stamp_taken_ns, c.received_ns))
        });
        let state = i.state.map_or("none".into(), |s| {
            format!(
                "seq {} age {}",
                s.msg.seq,
                age(s.msg.stamp_taken_ns, s.received_ns)
            )
        });
        let command = i.command.map_or("none".into(), |c| {
            format!(
                "seq {} age {}{}",
                c.msg.seq,
                age(c.msg.stamp_taken_ns, c.received_ns),
                if c.msg.is_valid() {
                    ""
                } else {
                    " deadman released"
                }
            )
        });
        format!("cloud {cloud}; state {state}; command {command}")
    }

    /// Publishes a reference when one is due; returns the status in force.
    fn update(
        &mut self,
        references: &Publisher<VelocityReference>,
        new_cloud: bool,
    ) -> ReferenceStatus {
        let now_ns = monotonic_ns();
        let mut a = self.core.assess(now_ns);
        if self.second_producer.is_some() {
            a.status = ReferenceStatus::SecondProducer;
        }
        if !self.schedule.is_due(&a, now_ns, new_cloud) {
            return a.status;
        }
        let multi = self.core.compute(now_ns);
        let mut computed = multi.computed;
        let (before, now) = (self.logged.sensors_missing, multi.sensors_missing);
        if now > before {
            tracing::warn!(
                "declared sensors stale or missing: {before} -> {now} (their space is \
                 uncovered: policy {})",
                self.core.uncovered_policy()
            );
        } else if now < before {
            tracing::info!(
                "declared sensors stale or missing: {before} -> {now} (their space is \
                 uncovered: policy {})",
                self.core.uncovered_policy()
            );
        }
        self.logged.sensors_missing = now;
        if self.second_producer.is_some() {
            // The inputs may be another vehicle's: a full stop, as for every
            // brake (see `sepf_failsafe::filter`), diagnostics kept.
            computed.assessment.status = ReferenceStatus::SecondProducer;
            computed.reference.status = ReferenceStatus::SecondProducer.into();
            computed.reference.v_ref = [0.0; 3];
            computed.reference.yaw_rate = 0.0;
        }
        let status = computed.assessment.status;
        let r = computed.reference;
        self.stats.record_compute(computed.compute_ns);
        if new_cloud && computed.assessment.cloud_usable {
            self.note_cloud_step(&r);
        }
        let previous = self.schedule.last().map(|l| l.status);
        if previous != Some(status) {
            tracing::info!(
                "status {} -> {} ({})",
                previous.map_or("start", ReferenceStatus::as_str),
                status.as_str(),
                self.describe(now_ns)
            );
        }
        match references.publish(r) {
            Ok(_) => {
                self.stats.references_published += 1;
                self.stats.count_status(status);
            }
            Err(e) => {
                self.stats.publish_errors += 1;
                if self.logged.publish_error.note() {
                    tracing::error!(
                        "filter/reference: publish failed: {e} (further ones counted in \
                         publish_errors)"
                    );
                } else {
                    tracing::debug!("filter/reference: publish failed: {e}");
                }
            }
        }
        self.schedule.published(&computed.assessment, now_ns);
        status
    }

    fn note_cloud_step(&mut self, r: &VelocityReference) {
        self.stats.points_truncated += u64::from(r.points_truncated);
        self.stats.points_nonfinite += u64::from(r.skipped_nonfinite);
        if r.points_truncated > 0 {
            if self.logged.truncated.note() {
                tracing::warn!(
                    "sensor/points seq {}: {} points beyond --max-points {} ignored (further \
                     ones counted in points_truncated)",
                    r.cloud_seq,
                    r.points_truncated,
                    self.core.core().max_points()
                );
            } else {
                tracing::debug!(
                    "sensor/points seq {}: {} points beyond --max-points ignored",
                    r.cloud_seq,
                    r.points_truncated
                );
            }
        }
        if r.skipped_nonfinite > 0 {
            if self.logged.nonfinite.note() {
                tracing::warn!(
                    "sensor/points seq {}: {} non-finite points skipped (further ones counted \
                     in points_nonfinite)",
                    r.cloud_seq,
                    r.skipped_nonfinite
                );
            } else {
                tracing::debug!(
                    "sensor/points seq {}: {} non-finite points skipped",
                    r.cloud_seq,
                    r.skipped_nonfinite
                );
            }
        }
    }
}

/// Runs the filter service until SIGINT/SIGTERM (or a failure), then writes
/// the stats file (when `SEPF_STATS_DIR` is set) and returns the summary.
pub fn run(config: &FilterConfig) -> Result<Report, ServiceError> {
    let mut svc = FilterLoop::new(config)?;
    tracing::info!(
        "sepf-filter {}: config {}",
        env!("CARGO_PKG_VERSION"),
        config.to_json()
    );
    let Some(ctx) = open_node(&config.domain, &config.id).map_err(ServiceError::Node)? else {
        tracing::info!("termination requested during setup");
        return Ok(Report::setup_interrupted(Value::Null));
    };
    let ports = FilterPorts::open(&ctx)?;
    let FilterPorts {
        clouds,
        commands,
        states,
        references,
    } = &ports;

    let event_loop = EventLoop::with_heartbeat(&ctx, config.heartbeat)?;
    event_loop.track_cloud(clouds);
    event_loop.track(commands);
    event_loop.track(states);
    let t = config.timeouts;
    let cloud_wake = event_loop.attach_deadline(clouds, t.cloud)?;
    let command_wake = event_loop.attach_deadline(commands, t.command)?;
    let state_wake = event_loop.attach_deadline(states, t.state)?;
    let _refresh_tick = event_loop.attach_interval(config.refresh_period())?;

    event_loop.set_ready();
    tracing::info!("ready");
    svc.check_producers(&ctx, &ports);
    let status = svc.update(references, false);
    event_loop.set_degraded(status != ReferenceStatus::Ok);

    let mut failure: Option<ServiceError> = None;
    let exit = event_loop.run(|wake| {
        let fired = PerInput {
            cloud: wake.fired(&cloud_wake),
            command: wake.fired(&command_wake),
            state: wake.fired(&state_wake),
        };
        match svc.cycle(&ctx, &ports, fired) {
            Ok(status) => {
                event_loop.set_degraded(status != ReferenceStatus::Ok);
                Flow::Continue
            }
            Err(e) => {
                failure = Some(e.into());
                Flow::Stop
            }
        }
    });

    let doc = stats_document(config, &svc, &ports, event_loop.loop_count());
    log_summary(&svc, &doc);
    let stats_file = write_stats_file_logged(&config.id, &doc);
    if let Some(e) = failure {
        return Err(e);
    }
    let exit = exit?;
    Ok(Report {
        exit: Some(exit),
        stats: doc,
        stats_file,
    })
}

/// The stats file's document at exit.
fn stats_document(
    config: &FilterConfig,
    svc: &FilterLoop,
    ports: &FilterPorts,
    loop_count: u64,
) -> Value {
    // Per sensor, not per port: the port's counter takes every switch
    // between two sensors' publishers for a restart.
    let seq = PerInput {
        cloud: stats::sensors_seq_total(&svc.core),
        command: ports.commands.stats(),
        state: ports.states.stats(),
    };
    stats::stats_json(
        &config.id,
        seq,
        &svc.stats,
        json!({
            "loop_count": loop_count,
            "config": config.to_json(),
            "sensors": stats::sensors_json(&svc.core),
        }),
    )
}

/// The exit summary: references by status, and per sensor what it sent and
/// what the fail-safe layer took out.
fn log_summary(svc: &FilterLoop, doc: &Value) {
    tracing::info!(
        "stopping: {} references ({}), received {}",
        svc.stats.references_published,
        compact_statuses(&svc.stats),
        doc["received"]
    );
    for s in svc.core.sensors() {
        let c = &s.counters;
        tracing::info!(
            "sensor {}{}: received {}, lost {}, restarts {}, body box {}, strays {}",
            s.id,
            if s.declared { "" } else { " (not declared)" },
            c.received,
            c.lost,
            c.restarts,
            c.body_box_points,
            c.stray_points
        );
    }
}

fn compact_statuses(stats: &FilterStats) -> String {
    stats::STATUSES
        .iter()
        .filter(|s| stats.statuses[**s as usize] > 0)
        .map(|s| format!("{} {}", s.as_str(), stats.statuses[*s as usize]))
        .collect::<Vec<_>>()
        .join(", ")
}
