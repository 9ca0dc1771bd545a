//! The bridge's main loop: a WaitSet interval polls the Zenoh subscribers
//! and the local topics; Zenoh's own threads do the network I/O.
//!
//! Keys under the prefix `P` (`--key`):
//!
//! | key | from | payload |
//! |---|---|---|
//! | `P/command` | ground | [`LinkCommand`] |
//! | `P/<side>/ping` | `<side>` | [`Ping`] in its clock |
//! | `P/<side>/pong` | the other side | [`Pong`] of `<side>`'s ping |
//! | `P/telemetry/state` | vehicle | `VehicleState` |
//! | `P/telemetry/reference` | vehicle | [`LinkReference`] |
//! | `P/telemetry/cloud` | vehicle | the reduced cloud |
//! | `P/telemetry/health` | vehicle | each vehicle process's newest `stack/health` beat |
//!
//! Subscribers keep a bounded ring (oldest dropped), never blocking
//! Zenoh's receive thread; commands go out express at interactive
//! priority, the cloud at low priority, all with congestion control
//! `Drop`: on a bad link the newest data matters, so nothing queues.

use hdrhistogram::Histogram;
use serde_json::{json, Value};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher as ZPublisher, Subscriber as ZSubscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Wait;

use sepf_msgs::{
    monotonic_ns, CloudHeader, Heartbeat, OperatorCommand, Point, VehicleState, VelocityReference,
    FRAME_BODY_FLU, NO_SEQ,
};
use sepf_node::service::{open_node, write_stats_file_logged, Report, ServiceFailure};
use sepf_node::{
    exit_code, Attachment, CloudPublisher, CloudSubscriber, EventLoop, Flow, LoopError,
    NodeContext, NodeContextError, PortError, Publisher, Subscriber, Wake,
};

use crate::clock::ClockMap;
use crate::config::{BridgeConfig, Role};
use crate::gate::{CommandGate, Refusal};
use crate::health::{Change, HealthTable, Latest, FORWARD_EVERY_NS};
use crate::reduce::{Reducer, TokenBucket};
use crate::ros_end::RosEnd;
use crate::wire::{self, CloudHead, LinkCommand, LinkReference, Ping, Pong};

/// The bridge could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// iceoryx2 node creation failed.
    #[error("node setup: {0}")]
    Node(NodeContextError),
    /// A local port could not be opened.
    #[error("port setup: {0}")]
    Port(#[from] PortError),
    /// The Zenoh session or one of its ports could not be opened.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The main loop failed.
    #[error("main loop: {0}")]
    Loop(#[from] LoopError),
}

impl ServiceError {
    /// The process exit status: setup failures [`exit_code::SETUP`], loop
    /// failures [`exit_code::FAILURE`].
    pub fn exit_code(&self) -> i32 {
        match self {
            ServiceError::Node(_) | ServiceError::Port(_) | ServiceError::Zenoh(_) => {
                exit_code::SETUP
            }
            ServiceError::Loop(_) => exit_code::FAILURE,
        }
    }
}

impl ServiceFailure for ServiceError {
    fn exit_code(&self) -> i32 {
        ServiceError::exit_code(self)
    }
}

fn zerr(what: &str) -> impl Fn(zenoh::Error) -> ServiceError + '_ {
    move |e| ServiceError::Zenoh(format!("{what}: {e}"))
}

type Ring = ZSubscriber<RingChannelHandler<Sample>>;

/// A latency record in µs (1 µs .. 1 h, 3 significant digits).
fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 3_600_000_000, 3).expect("valid bounds")
}

fn quantiles_ms(h: &Histogram<u64>) -> Value {
    if h.is_empty() {
        return Value::Null;
    }
    let q = |p: f64| h.value_at_quantile(p) as f64 / 1e3;
    json!({"n": h.len(), "p50": q(0.5), "p99": q(0.99), "max": h.max() as f64 / 1e3})
}

/// Both ends: the session, the clock probes and the link state.
struct Link {
    session: zenoh::Session,
    key: String,
    role: Role,
    ping_out: ZPublisher<'static>,
    pong_out: ZPublisher<'static>,
    pings_in: Ring,
    pongs_in: Ring,
    clock: ClockMap,
    ping_period_ns: u64,
    link_timeout_ns: u64,
    next_ping_ns: u64,
    up: bool,
    downs: u64,
    round_trip: Histogram<u64>,
    decode_errors: u64,
    buf: Vec<u8>,
}

impl Link {
    fn open(config: &BridgeConfig) -> Result<Self, ServiceError> {
        let session = zenoh::open(config.zenoh.clone())
            .wait()
            .map_err(zerr("open session"))?;
        let me = config.role.as_str();
        let other = config.role.peer().as_str();
        let key = config.key.clone();
        let ping_out = session
            .declare_publisher(format!("{key}/{me}/ping"))
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .map_err(zerr("ping publisher"))?;
        let pong_out = session
            .declare_publisher(format!("{key}/{other}/pong"))
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .map_err(zerr("pong publisher"))?;
        let pings_in = session
            .declare_subscriber(format!("{key}/{other}/ping"))
            .with(RingChannel::new(16))
            .wait()
            .map_err(zerr("ping subscriber"))?;
        let pongs_in = session
            .declare_subscriber(format!("{key}/{me}/pong"))
            .with(RingChannel::new(16))
            .wait()
            .map_err(zerr("pong subscriber"))?;
        tracing::info!("zenoh session {} ({me} end), keys {key}/**", session.zid());
        Ok(Self {
            session,
            key,
            role: config.role,
            ping_out,
            pong_out,
            pings_in,
            pongs_in,
            clock: ClockMap::new(config.clock_window.as_nanos() as u64),
            ping_period_ns: config.ping.as_nanos() as u64,
            link_timeout_ns: config.link_timeout.as_nanos() as u64,
            next_ping_ns: 0,
            up: false,
            downs: 0,
            round_trip: histogram(),
            decode_errors: 0,
            buf: Vec::with_capacity(256),
        })
    }

    fn publisher(
        &self,
        leaf: &str,
        priority: Priority,
    ) -> Result<ZPublisher<'static>, ServiceError> {
        self.session
            .declare_publisher(format!("{}/{leaf}", self.key))
            .priority(priority)
            .congestion_control(CongestionControl::Drop)
            .express(priority == Priority::InteractiveHigh)
            .wait()
            .map_err(|e| ServiceError::Zenoh(format!("{leaf} publisher: {e}")))
    }

    fn subscriber(&self, leaf: &str, depth: usize) -> Result<Ring, ServiceError> {
        self.session
            .declare_subscriber(format!("{}/{leaf}", self.key))
            .with(RingChannel::new(depth))
            .wait()
            .map_err(|e| ServiceError::Zenoh(format!("{leaf} subscriber: {e}")))
    }

    /// Answers pings, takes pongs, pings when due, updates the link state;
    /// returns whether the link is up.
    fn probe(&mut self, now_ns: u64) -> bool {
        while let Ok(Some(s)) = self.pings_in.try_recv() {
            match Ping::decode(&s.payload().to_bytes()) {
                Ok(p) => {
                    Pong {
                        ping_sent_ns: p.sent_ns,
                        answered_ns: monotonic_ns(),
                    }
                    .encode(&mut self.buf);
                    let _ = self.pong_out.put(self.buf.as_slice()).wait();
                }
                Err(_) => self.decode_errors += 1,
            }
        }
        while let Ok(Some(s)) = self.pongs_in.try_recv() {
            match Pong::decode(&s.payload().to_bytes()) {
                Ok(p) => {
                    let t1 = monotonic_ns();
                    if self.clock.add(p.ping_sent_ns, p.answered_ns, t1) {
                        let rt_us = (t1 - p.ping_sent_ns) / 1_000;
                        let _ = self.round_trip.record(rt_us.max(1));
                    }
                }
                Err(_) => self.decode_errors += 1,
            }
        }
        if now_ns >= self.next_ping_ns {
            Ping { sent_ns: now_ns }.encode(&mut self.buf);
            let _ = self.ping_out.put(self.buf.as_slice()).wait();
            self.next_ping_ns = now_ns + self.ping_period_ns;
        }
        let up = self
            .clock
            .last_probe_ns()
            .is_some_and(|t| now_ns.saturating_sub(t) <= self.link_timeout_ns);
        if up != self.up {
            if up {
                tracing::info!(
                    "link up: {} end answering, round trip {:.1} ms",
                    self.role.peer().as_str(),
                    self.clock.last_round_trip_ns().unwrap_or(0) as f64 / 1e6
                );
            } else {
                self.downs += 1;
                tracing::warn!(
                    "link down: no answer from the {} end for {} ms",
                    self.role.peer().as_str(),
                    self.link_timeout_ns / 1_000_000
                );
            }
            self.up = up;
        }
        up
    }

    fn stats(&self) -> Value {
        json!({
            "up": self.up,
            "downs": self.downs,
            "probe_round_trip_ms": quantiles_ms(&self.round_trip),
            "decode_errors": self.decode_errors,
        })
    }
}

/// The vehicle end.
struct VehicleEnd {
    commands_in: Ring,
    command_out: Publisher<OperatorCommand>,
    gate: CommandGate,
    /// Local `operator/command` seq → (ground session, ground seq), so a
    /// reference names the ground command it used.
    sent: [(u64, u64, u64); 64],
    state_in: Subscriber<VehicleState>,
    reference_in: Subscriber<VelocityReference>,
    cloud_in: Option<CloudSubscriber>,
    health_in: Subscriber<Heartbeat>,
    health_latest: Latest,
    health_out: ZPublisher<'static>,
    next_health_ns: u64,
    state_out: ZPublisher<'static>,
    reference_out: ZPublisher<'static>,
    cloud_out: ZPublisher<'static>,
    reducer: Reducer,
    telemetry_period_ns: u64,
    cloud_period_ns: u64,
    cloud_bucket: TokenBucket,
    next_telemetry_ns: u64,
    next_cloud_ns: u64,
    received: u64,
    passed: u64,
    /// A passed command's age at arrival as judged (the pilot's stamp
    /// mapped into this clock: never less than the truth).
    command_age: Histogram<u64>,
    /// The same from the raw stamp, meaningful only when both ends share
    /// one clock (two stacks on one host, as in the suite).
    command_age_same_clock: Histogram<u64>,
    telemetry_sent: u64,
    cloud_frames: u64,
    cloud_bytes: u64,
    buf: Vec<u8>,
}

impl VehicleEnd {
    fn open(ctx: &NodeContext, link: &Link, config: &BridgeConfig) -> Result<Self, ServiceError> {
        let cloud = config.cloud.bytes_per_s > 0;
        Ok(Self {
            commands_in: link.subscriber("command", 64)?,
            command_out: ctx.publisher::<OperatorCommand>()?,
            gate: CommandGate::new(config.max_command_age.as_nanos() as u64),
            sent: [(NO_SEQ, 0, 0); 64],
            state_in: ctx.subscriber::<VehicleState>()?,
            reference_in: ctx.subscriber::<VelocityReference>()?,
            health_in: ctx.subscriber::<Heartbeat>()?,
            health_latest: Latest::default(),
            health_out: link.publisher("telemetry/health", Priority::DataHigh)?,
            next_health_ns: 0,
            cloud_in: if cloud {
                Some(ctx.cloud_subscriber()?)
            } else {
                None
            },
            state_out: link.publisher("telemetry/state", Priority::DataHigh)?,
            reference_out: link.publisher("telemetry/reference", Priority::DataHigh)?,
            cloud_out: link.publisher("telemetry/cloud", Priority::DataLow)?,
            reducer: Reducer::new(config.cloud),
            telemetry_period_ns: config.telemetry_period.as_nanos() as u64,
            cloud_period_ns: (1e9 / config.cloud.frames_per_s) as u64,
            cloud_bucket: TokenBucket::new(
                config.cloud.bytes_per_s,
                wire::cloud_frame_len(config.cloud.max_points()),
            ),
            next_telemetry_ns: 0,
            next_cloud_ns: 0,
            received: 0,
            passed: 0,
            command_age: histogram(),
            command_age_same_clock: histogram(),
            telemetry_sent: 0,
            cloud_frames: 0,
            cloud_bytes: 0,
            buf: Vec::with_capacity(1024),
        })
    }

    fn poll(&mut self, link: &mut Link, now_ns: u64) {
        while let Ok(Some(s)) = self.commands_in.try_recv() {
            self.received += 1;
            let Ok(cmd) = LinkCommand::decode(&s.payload().to_bytes()) else {
                link.decode_errors += 1;
                continue;
            };
            let arrived = monotonic_ns();
            let Ok(stamp) = self.gate.admit(&cmd, &link.clock, arrived) else {
                continue;
            };
            let _ = self.command_age.record(((arrived - stamp) / 1_000).max(1));
            let _ = self
                .command_age_same_clock
                .record((arrived.saturating_sub(cmd.stamp_taken_ns) / 1_000).max(1));
            let msg = OperatorCommand {
                seq: 0,
                stamp_taken_ns: stamp,
                stamp_published_ns: 0,
                v_in: cmd.v_in,
                yaw_rate: cmd.yaw_rate,
                flags: cmd.flags,
                _reserved: 0,
            };
            if let Ok(seq) = self.command_out.publish(msg) {
                self.passed += 1;
                self.sent[(seq % 64) as usize] = (seq, cmd.session, cmd.seq);
            }
        }
        if now_ns >= self.next_telemetry_ns {
            self.next_telemetry_ns = now_ns + self.telemetry_period_ns;
            if let Ok(Some(s)) = self.state_in.take_latest() {
                wire::encode_state(&s.msg, &mut self.buf);
                let _ = self.state_out.put(self.buf.as_slice()).wait();
                self.telemetry_sent += 1;
            }
            if let Ok(Some(r)) = self.reference_in.take_latest() {
                let (seq, session, ground_seq) = self.sent[(r.msg.command_seq % 64) as usize];
                let ours = seq == r.msg.command_seq;
                LinkReference {
                    command_session: if ours { session } else { 0 },
                    command_seq: if ours { ground_seq } else { NO_SEQ },
                    reference: r.msg,
                }
                .encode(&mut self.buf);
                let _ = self.reference_out.put(self.buf.as_slice()).wait();
                self.telemetry_sent += 1;
            }
        }
        let latest = &mut self.health_latest;
        let _ = self.health_in.for_each(|hb| latest.keep(hb.msg));
        if now_ns >= self.next_health_ns {
            self.next_health_ns = now_ns + FORWARD_EVERY_NS;
            let (buf, out) = (&mut self.buf, &self.health_out);
            self.health_latest.take_new(|hb| {
                wire::encode_health(hb, buf);
                let _ = out.put(buf.as_slice()).wait();
            });
        }
        self.cloud_bucket.refill(now_ns);
        let full_frame = wire::cloud_frame_len(self.reducer.budget().max_points());
        if now_ns >= self.next_cloud_ns && self.cloud_bucket.allows(full_frame) {
            if let Some(sub) = &self.cloud_in {
                self.next_cloud_ns = now_ns + self.cloud_period_ns;
                if let Ok(Some(c)) = sub.take_latest() {
                    let h = *c.header();
                    let points = self.reducer.reduce(c.points());
                    let head = CloudHead {
                        seq: h.seq,
                        stamp_taken_ns: h.stamp_taken_ns,
                        sensor_id: h.sensor_id,
                        source_points: c.points().len() as u32,
                    };
                    wire::encode_cloud(&head, points, &mut self.buf);
                    drop(c);
                    self.cloud_bucket.spend(self.buf.len());
                    let _ = self.cloud_out.put(self.buf.as_slice()).wait();
                    self.cloud_frames += 1;
                    self.cloud_bytes += self.buf.len() as u64;
                }
            }
        }
    }

    fn stats(&self, elapsed_s: f64) -> Value {
        let refused: serde_json::Map<String, Value> = Refusal::ALL
            .iter()
            .map(|r| (r.as_str().to_string(), json!(self.gate.refused(*r))))
            .collect();
        json!({
            "commands_received": self.received,
            "commands_passed": self.passed,
            "commands_refused": refused,
            "command_age_ms": quantiles_ms(&self.command_age),
            "command_age_same_clock_ms": quantiles_ms(&self.command_age_same_clock),
            "telemetry_sent": self.telemetry_sent,
            "cloud_frames": self.cloud_frames,
            "cloud_bytes": self.cloud_bytes,
            "cloud_bytes_per_s": if elapsed_s > 0.0 { self.cloud_bytes as f64 / elapsed_s } else { 0.0 },
            "cloud_max_points": self.reducer.budget().max_points(),
        })
    }
}

/// The ground end.
struct GroundEnd {
    session_id: u64,
    command_in: Subscriber<OperatorCommand>,
    command_out: ZPublisher<'static>,
    next_seq: u64,
    /// Ground seq → when it was sent (ground ns), for the round trip.
    sent_at: [(u64, u64); 256],
    state_in: Ring,
    reference_in: Ring,
    cloud_in: Ring,
    health_in: Ring,
    health: HealthTable,
    state_out: Publisher<VehicleState>,
    reference_out: Publisher<VelocityReference>,
    cloud_out: CloudPublisher,
    points: Vec<Point>,
    commands_sent: u64,
    telemetry_received: u64,
    telemetry_unmapped: u64,
    command_round_trip: Histogram<u64>,
    telemetry_age: Histogram<u64>,
    buf: Vec<u8>,
}

impl GroundEnd {
    fn open(ctx: &NodeContext, link: &Link) -> Result<Self, ServiceError> {
        // A fresh session per run: the vehicle then refuses anything a
        // previous run of this bridge sent.
        let session_id = (monotonic_ns() ^ (u64::from(std::process::id()) << 40))
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            | 1;
        Ok(Self {
            session_id,
            command_in: ctx.subscriber::<OperatorCommand>()?,
            command_out: link.publisher("command", Priority::InteractiveHigh)?,
            next_seq: 0,
            sent_at: [(NO_SEQ, 0); 256],
            state_in: link.subscriber("telemetry/state", 4)?,
            reference_in: link.subscriber("telemetry/reference", 4)?,
            cloud_in: link.subscriber("telemetry/cloud", 2)?,
            health_in: link.subscriber("telemetry/health", 64)?,
            health: HealthTable::new(2_000_000_000),
            state_out: ctx.publisher::<VehicleState>()?,
            reference_out: ctx.publisher::<VelocityReference>()?,
            cloud_out: ctx.cloud_publisher(8192)?,
            points: Vec::with_capacity(8192),
            commands_sent: 0,
            telemetry_received: 0,
            telemetry_unmapped: 0,
            command_round_trip: histogram(),
            telemetry_age: histogram(),
            buf: Vec::with_capacity(1024),
        })
    }

    fn poll(&mut self, link: &mut Link) {
        let session = self.session_id;
        let mut outgoing = 0u64;
        let _ = self.command_in.for_each(|c| {
            let seq = self.next_seq;
            self.next_seq += 1;
            LinkCommand::from_operator(session, seq, &c.msg).encode(&mut self.buf);
            let _ = self.command_out.put(self.buf.as_slice()).wait();
            self.sent_at[(seq % 256) as usize] = (seq, monotonic_ns());
            outgoing += 1;
        });
        self.commands_sent += outgoing;
        let now = monotonic_ns();
        let map = |clock: &ClockMap, t: u64| clock.to_local(t, now);
        while let Ok(Some(s)) = self.state_in.try_recv() {
            let Ok(mut state) = wire::decode_state(&s.payload().to_bytes()) else {
                link.decode_errors += 1;
                continue;
            };
            self.telemetry_received += 1;
            let Some(taken) = map(&link.clock, state.stamp_taken_ns) else {
                self.telemetry_unmapped += 1;
                continue;
            };
            let _ = self.telemetry_age.record(((now - taken) / 1_000).max(1));
            state.stamp_taken_ns = taken;
            let _ = self.state_out.publish(state);
        }
        while let Ok(Some(s)) = self.reference_in.try_recv() {
            let Ok(r) = LinkReference::decode(&s.payload().to_bytes()) else {
                link.decode_errors += 1;
                continue;
            };
            self.telemetry_received += 1;
            if r.command_session == session && r.command_seq != NO_SEQ {
                let (seq, at) = self.sent_at[(r.command_seq % 256) as usize];
                if seq == r.command_seq {
                    let _ = self
                        .command_round_trip
                        .record(((now.saturating_sub(at)) / 1_000).max(1));
                }
            }
            let mut reference = r.reference;
            let Some(taken) = map(&link.clock, reference.stamp_taken_ns) else {
                self.telemetry_unmapped += 1;
                continue;
            };
            reference.stamp_taken_ns = taken;
            for t in [
                &mut reference.cloud_stamp_taken_ns,
                &mut reference.cloud_stamp_published_ns,
                &mut reference.cloud_received_ns,
            ] {
                *t = map(&link.clock, *t).unwrap_or(0);
            }
            let _ = self.reference_out.publish(reference);
        }
        while let Ok(Some(s)) = self.health_in.try_recv() {
            let Ok(hb) = wire::decode_health(&s.payload().to_bytes()) else {
                link.decode_errors += 1;
                continue;
            };
            self.health.beat(&hb, now, log_health_change);
        }
        self.health.sweep(now, log_health_change);
        while let Ok(Some(s)) = self.cloud_in.try_recv() {
            let Ok(head) = wire::decode_cloud(&s.payload().to_bytes(), &mut self.points) else {
                link.decode_errors += 1;
                continue;
            };
            self.telemetry_received += 1;
            let Some(taken) = map(&link.clock, head.stamp_taken_ns) else {
                self.telemetry_unmapped += 1;
                continue;
            };
            let header = CloudHeader {
                seq: 0,
                stamp_taken_ns: taken,
                stamp_published_ns: 0,
                num_points: 0,
                sensor_id: head.sensor_id,
                frame: FRAME_BODY_FLU,
                flags: 0,
            };
            let _ = self.cloud_out.publish_from_slice(header, &self.points);
        }
    }

    fn status_line(&self, link: &Link) -> String {
        let p50 = |h: &Histogram<u64>| {
            if h.is_empty() {
                "-".to_string()
            } else {
                format!("{:.1} ms", h.value_at_quantile(0.5) as f64 / 1e3)
            }
        };
        let (processes, degraded, silent) = self.health.counts();
        format!(
            "link {}: probe round trip {}, command round trip p50 {}, telemetry age p50 {}, {} commands sent; vehicle: {processes} processes, {degraded} degraded, {silent} silent",
            if link.up { "up" } else { "DOWN" },
            link.clock
                .last_round_trip_ns()
                .map_or("-".to_string(), |r| format!("{:.1} ms", r as f64 / 1e6)),
            p50(&self.command_round_trip),
            p50(&self.telemetry_age),
            self.commands_sent
        )
    }

    fn stats(&self) -> Value {
        json!({
            "session": format!("{:016x}", self.session_id),
            "commands_sent": self.commands_sent,
            "telemetry_received": self.telemetry_received,
            "telemetry_unmapped": self.telemetry_unmapped,
            "command_round_trip_ms": quantiles_ms(&self.command_round_trip),
            "telemetry_age_ms": quantiles_ms(&self.telemetry_age),
            "vehicle_health": self.health.to_json(monotonic_ns()),
        })
    }
}

/// One log line per change of a vehicle process's health.
fn log_health_change(process: &str, change: Change) {
    match change {
        Change::Appeared => tracing::info!("vehicle process {process}: beating"),
        Change::Recovered => tracing::info!("vehicle process {process}: no longer degraded"),
        Change::Back => tracing::info!("vehicle process {process}: beating again"),
        Change::Degraded => tracing::warn!("vehicle process {process}: degraded"),
        Change::Stopping => tracing::warn!("vehicle process {process}: stopping"),
        Change::Silent => tracing::warn!("vehicle process {process}: silent (no beat for 2 s)"),
    }
}

enum End {
    Vehicle(Box<VehicleEnd>),
    Ground(Box<GroundEnd>),
}

/// Period of the ground's status line.
const STATUS_EVERY_NS: u64 = 5_000_000_000;

/// Runs the bridge until SIGINT/SIGTERM, then writes the stats file (when
/// `SEPF_STATS_DIR` is set) and returns the summary.
pub fn run(config: BridgeConfig) -> Result<Report, ServiceError> {
    tracing::info!(
        "sepf-bridge {}: config {}",
        env!("CARGO_PKG_VERSION"),
        config.to_json()
    );
    let id = config.identity.id.clone();
    let Some(ctx) = open_node(&config.identity.domain, &id).map_err(ServiceError::Node)? else {
        return Ok(Report::terminated_during_setup(&id, "sepf-bridge"));
    };
    if config.role == Role::Ros2 {
        return run_ros2(config, ctx);
    }
    let mut link = Link::open(&config)?;
    let mut end = match config.role {
        Role::Vehicle => End::Vehicle(Box::new(VehicleEnd::open(&ctx, &link, &config)?)),
        Role::Ground | Role::Ros2 => End::Ground(Box::new(GroundEnd::open(&ctx, &link)?)),
    };
    let event_loop = EventLoop::with_heartbeat(&ctx, config.identity.heartbeat)?;
    let tick = event_loop.attach_interval(config.poll)?;
    event_loop.set_ready();
    let start_ns = monotonic_ns();
    let mut next_status_ns = start_ns + STATUS_EVERY_NS;
    let exit = event_loop.run(|wake: &Wake<'_>| {
        on_wake(
            wake,
            &tick,
            &mut link,
            &mut end,
            &event_loop,
            &mut next_status_ns,
        )
    });
    let elapsed_s = (monotonic_ns() - start_ns) as f64 / 1e9;
    let end_stats = match &end {
        End::Vehicle(v) => v.stats(elapsed_s),
        End::Ground(g) => g.stats(),
    };
    let doc = json!({
        "id": id,
        "pid": std::process::id(),
        "service": "sepf-bridge",
        "role": config.role.as_str(),
        "link": link.stats(),
        config.role.as_str(): end_stats,
        "elapsed_s": elapsed_s,
        "loop_count": event_loop.loop_count(),
        "config": config.to_json(),
    });
    tracing::info!("stopping after {elapsed_s:.1} s: {}", doc["link"]);
    // Dropped before the process exits: zenoh's runtime must not be waited
    // on from exit handlers.
    drop(end);
    let Link { session, .. } = link;
    let _ = session.close().wait();
    let stats_file = write_stats_file_logged(&id, &doc);
    Ok(Report {
        exit: Some(exit?),
        stats: doc,
        stats_file,
    })
}

/// The ROS 2 gateway's run: one Zenoh session (towards `rmw_zenoh`), no
/// clock probes (the ROS side shares this machine's wall clock).
fn run_ros2(config: BridgeConfig, ctx: NodeContext) -> Result<Report, ServiceError> {
    let id = config.identity.id.clone();
    let session = zenoh::open(config.zenoh.clone())
        .wait()
        .map_err(zerr("open session"))?;
    let mut end = RosEnd::open(&ctx, &session, &config)?;
    let event_loop = EventLoop::with_heartbeat(&ctx, config.identity.heartbeat)?;
    let tick = event_loop.attach_interval(config.poll)?;
    event_loop.set_ready();
    let start_ns = monotonic_ns();
    let exit = event_loop.run(|wake: &Wake<'_>| {
        if wake.fired(&tick) {
            end.poll();
        }
        Flow::Continue
    });
    let elapsed_s = (monotonic_ns() - start_ns) as f64 / 1e9;
    let doc = json!({
        "id": id,
        "pid": std::process::id(),
        "service": "sepf-bridge",
        "role": "ros2",
        "ros2": end.stats(),
        "elapsed_s": elapsed_s,
        "loop_count": event_loop.loop_count(),
        "config": config.to_json(),
    });
    tracing::info!("stopping after {elapsed_s:.1} s: {}", doc["ros2"]);
    drop(end);
    let _ = session.close().wait();
    let stats_file = write_stats_file_logged(&id, &doc);
    Ok(Report {
        exit: Some(exit?),
        stats: doc,
        stats_file,
    })
}

fn on_wake(
    wake: &Wake<'_>,
    tick: &Attachment<'_, '_>,
    link: &mut Link,
    end: &mut End,
    event_loop: &EventLoop,
    next_status_ns: &mut u64,
) -> Flow {
    if !wake.fired(tick) {
        return Flow::Continue;
    }
    let now = monotonic_ns();
    let up = link.probe(now);
    event_loop.set_degraded(!up);
    match end {
        End::Vehicle(v) => v.poll(link, now),
        End::Ground(g) => {
            g.poll(link);
            if now >= *next_status_ns {
                *next_status_ns = now + STATUS_EVERY_NS;
                tracing::info!("{}", g.status_line(link));
            }
        }
    }
    Flow::Continue
}
