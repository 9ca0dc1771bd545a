//! `sepf-bench publish-clouds`: the latency harness's sensor, run by the
//! supervisor as the stack's `sensor` process.
//!
//! Open loop: cloud `k` is due at `t0 + k / rate`, and its `stamp_taken_ns`
//! is that scheduled instant whatever happens, so a late send (a stall, a
//! busy core) shows as latency instead of shifting the schedule. The points
//! are written into the loaned shared-memory sample *before* the due time
//! (as a sensor driver fills its buffer while the scan is taken), then the
//! process sleeps until the due time and sends; `--write-at-schedule` writes
//! them after the due time instead, so the copy counts as latency.
//!
//! Also publishes a constant, valid operator command (so the filter runs
//! both SEPFs on every cloud) half a period after each cloud, beats on
//! `stack/health`, and at exit writes `$SEPF_STATS_DIR/<id>.<pid>.json`:
//! `{"sent", "t0_ns", "period_ns", "late_us": {...}}`.

use std::time::Duration;

use anyhow::{anyhow, Context, Result};
use sepf_msgs::{
    monotonic_ns, CloudHeader, OperatorCommand, Point, COMMAND_FLAG_VALID, FRAME_BODY_FLU,
    SENSOR_POINTS,
};
use sepf_node::{HeartbeatPublisher, NodeContext};
use serde_json::json;

use crate::latency_ipc::{self, ns_histogram, record_diff, sleep_until, Summary};

#[derive(Debug, Clone, clap::Args)]
pub struct PublishArgs {
    /// Points per cloud.
    #[arg(long)]
    pub points: usize,
    /// Clouds per second.
    #[arg(long)]
    pub rate_hz: f64,
    /// Forward speed commanded (body x), m/s.
    #[arg(long, default_value_t = 1.0)]
    pub command_v: f32,
    /// Write the points after the due time (the copy counts as latency).
    #[arg(long)]
    pub write_at_schedule: bool,
    /// Busy-wait the last µs before each due time (0: sleep only).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Heartbeat period, ms.
    #[arg(long, default_value_t = 100)]
    pub heartbeat_ms: u64,
    /// Send N different scans in turn (same walls, other jitter) instead of
    /// one cloud again and again (which a compressor, e.g. the recorder's
    /// zstd, stores almost for free).
    #[arg(long, default_value_t = 1)]
    pub distinct_clouds: usize,
}

fn env(key: &str) -> Result<String> {
    std::env::var(key).map_err(|_| anyhow!("{key} is not set (run under the supervisor)"))
}

/// Runs until SIGINT/SIGTERM.
pub fn run(args: &PublishArgs) -> Result<()> {
    if args.points == 0 || !(args.rate_hz.is_finite() && args.rate_hz > 0.0) {
        return Err(anyhow!("--points must be ≥ 1 and --rate-hz > 0"));
    }
    latency_ipc::die_with_parent();
    latency_ipc::tight_timer_slack();
    let domain = env("SEPF_DOMAIN")?;
    let id = std::env::var("SEPF_PROCESS_ID").unwrap_or_else(|_| "sensor".into());
    let ctx = NodeContext::new(&domain, &id).map_err(|e| anyhow!("node: {e}"))?;
    let mut publisher = CloudSchedule::open(&ctx, args)?;
    publisher.publish_command()?;
    publisher
        .heartbeat
        .set_state(sepf_msgs::HeartbeatState::Ready);
    publisher
        .heartbeat
        .beat_now(publisher.loops)
        .map_err(|e| anyhow!("{e}"))?;
    publisher.next_beat = monotonic_ns() + publisher.beat_ns;

    // Leave time to write the first cloud.
    let t0 = monotonic_ns() + 20_000_000;
    let command_every = (args.rate_hz / 10.0).ceil().max(1.0) as u64;
    for k in 0u64.. {
        let due = t0 + k * publisher.period_ns;
        if !publisher.send_cloud(k, due)? {
            break;
        }
        // The command goes out half a period later, between two clouds.
        if k % command_every == 0 {
            if !publisher.wait(due + publisher.period_ns / 2, 0)? {
                break;
            }
            publisher.publish_command()?;
        }
    }
    publisher
        .heartbeat
        .set_state(sepf_msgs::HeartbeatState::Stopping);
    let _ = publisher.heartbeat.beat_now(publisher.loops);
    publisher.write_stats(&id, t0)
}

/// The publisher's ports and the cloud it sends on a fixed schedule, with
/// what it counted.
struct CloudSchedule<'c, 'a> {
    ctx: &'c NodeContext,
    args: &'a PublishArgs,
    clouds: latency_ipc::CloudPort,
    cloud_event: iceoryx2::port::notifier::Notifier<sepf_node::Ipc>,
    commands: sepf_node::Publisher<OperatorCommand>,
    heartbeat: HeartbeatPublisher,
    /// The scans sent in turn (`--distinct-clouds`), all of `--points`.
    clouds_to_send: Vec<Vec<Point>>,
    command: OperatorCommand,
    period_ns: u64,
    beat_ns: u64,
    spin_ns: u64,
    next_beat: u64,
    loops: u64,
    late: hdrhistogram::Histogram<u64>,
    sent: u64,
    send_errors: u64,
}

impl<'c, 'a> CloudSchedule<'c, 'a> {
    /// The ports on `ctx` and the cloud (a room scan of `--points`).
    fn open(ctx: &'c NodeContext, args: &'a PublishArgs) -> Result<Self> {
        let clouds =
            latency_ipc::cloud_publisher(ctx, SENSOR_POINTS.service, &SENSOR_POINTS, args.points)?;
        let cloud_event = latency_ipc::notifier(ctx, SENSOR_POINTS.event_service, &SENSOR_POINTS)?;
        let commands = ctx
            .publisher::<OperatorCommand>()
            .map_err(|e| anyhow!("{e}"))?;
        let heartbeat = HeartbeatPublisher::new(ctx).map_err(|e| anyhow!("{e}"))?;
        let clouds_to_send = (0..args.distinct_clouds.max(1) as u64)
            .map(|seed| {
                crate::cloud::room_scan_seeded(args.points, seed)
                    .into_iter()
                    .map(Point::from)
                    .collect()
            })
            .collect();
        Ok(Self {
            ctx,
            args,
            clouds,
            cloud_event,
            commands,
            heartbeat,
            clouds_to_send,
            command: OperatorCommand {
                v_in: [args.command_v, 0.0, 0.0],
                flags: COMMAND_FLAG_VALID,
                ..Default::default()
            },
            period_ns: (1e9 / args.rate_hz).round() as u64,
            beat_ns: args.heartbeat_ms.max(1) * 1_000_000,
            spin_ns: args.spin_us * 1_000,
            next_beat: 0,
            loops: 0,
            late: ns_histogram(),
            sent: 0,
            send_errors: 0,
        })
    }

    /// The command, stamped now.
    fn publish_command(&self) -> Result<()> {
        let now = monotonic_ns();
        self.commands
            .publish(OperatorCommand {
                stamp_taken_ns: now,
                ..self.command
            })
            .map(|_| ())
            .map_err(|e| anyhow!("operator/command: {e}"))
    }

    /// Waits for `until` (busy the last `spin` ns), beating in slices no
    /// longer than the heartbeat period and checking for SIGINT/SIGTERM
    /// (iceoryx2 remembers them): `false` once one came.
    fn wait(&mut self, until: u64, spin: u64) -> Result<bool> {
        loop {
            if let Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) =
                self.ctx.node().wait(Duration::ZERO)
            {
                return Ok(false);
            }
            let now = monotonic_ns();
            if now >= self.next_beat {
                self.heartbeat
                    .beat(self.loops, now)
                    .map_err(|e| anyhow!("{e}"))?;
                self.next_beat = now + self.beat_ns;
            }
            if now >= until {
                return Ok(true);
            }
            if self.next_beat < until {
                sleep_until(self.next_beat, 0);
            } else {
                sleep_until(until, spin);
                if monotonic_ns() >= until {
                    return Ok(true);
                }
            }
        }
    }

    /// Cloud `k`, due at `due`: written a little before it is due (half a
    /// period ahead at most, never before the previous cloud went out), or
    /// with --write-at-schedule after, then sent at `due`; `false` once a
    /// stop was requested.
    fn send_cloud(&mut self, k: u64, due: u64) -> Result<bool> {
        let header = CloudHeader {
            seq: k,
            stamp_taken_ns: due,
            num_points: self.args.points as u32,
            frame: FRAME_BODY_FLU,
            ..Default::default()
        };
        let early = if self.args.write_at_schedule {
            if !self.wait(due, self.spin_ns)? {
                return Ok(false);
            }
            None
        } else {
            if !self.wait(due.saturating_sub(self.period_ns / 2), 0)? {
                return Ok(false);
            }
            let sample = self.write_cloud(header)?;
            if !self.wait(due, self.spin_ns)? {
                return Ok(false);
            }
            Some(sample)
        };
        let mut sample = match early {
            Some(s) => s,
            None => self.write_cloud(header)?,
        };
        let now = monotonic_ns();
        sample.user_header_mut().stamp_published_ns = now;
        match sample.send() {
            Ok(_) => {
                if self.cloud_event.notify().is_err() {
                    self.send_errors += 1;
                }
                self.sent += 1;
                record_diff(&mut self.late, now, due);
            }
            Err(_) => self.send_errors += 1,
        }
        self.loops += 1;
        Ok(true)
    }

    /// A loaned sample with `header` and the cloud written into it.
    fn write_cloud(&self, header: CloudHeader) -> Result<latency_ipc::CloudSample> {
        let points = &self.clouds_to_send[header.seq as usize % self.clouds_to_send.len()];
        let mut s = self
            .clouds
            .loan_slice_uninit(points.len())
            .map_err(|e| anyhow!("loan: {e:?}"))?;
        *s.user_header_mut() = header;
        Ok(s.write_from_slice(points))
    }

    /// The stats file (`$SEPF_STATS_DIR/<id>.<pid>.json`) the bench reads
    /// the schedule and the send delays from.
    fn write_stats(&self, id: &str, t0: u64) -> Result<()> {
        let (sent, send_errors) = (self.sent, self.send_errors);
        let doc = json!({
            "id": id,
            "pid": std::process::id(),
            "service": "sepf-bench publish-clouds",
            "points": self.args.points,
            "rate_hz": self.args.rate_hz,
            "sent": sent,
            "send_errors": send_errors,
            "t0_ns": t0,
            "period_ns": self.period_ns,
            "write_at_schedule": self.args.write_at_schedule,
            "distinct_clouds": self.clouds_to_send.len(),
            "late_us": Summary::of_ns(&self.late),
        });
        tracing::info!("stopping: {sent} clouds sent, {send_errors} send errors");
        if let Ok(dir) = std::env::var("SEPF_STATS_DIR") {
            let path = std::path::Path::new(&dir).join(format!("{id}.{}.json", std::process::id()));
            let tmp = path.with_extension("tmp");
            std::fs::write(&tmp, serde_json::to_vec_pretty(&doc)?)
                .and_then(|()| std::fs::rename(&tmp, &path))
                .with_context(|| format!("stats file {}", path.display()))?;
        }
        Ok(())
    }
}
