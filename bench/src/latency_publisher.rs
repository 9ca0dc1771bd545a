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
    let clouds =
        latency_ipc::cloud_publisher(&ctx, SENSOR_POINTS.service, &SENSOR_POINTS, args.points)?;
    let cloud_event = latency_ipc::notifier(&ctx, SENSOR_POINTS.event_service, &SENSOR_POINTS)?;
    let commands = ctx
        .publisher::<OperatorCommand>()
        .map_err(|e| anyhow!("{e}"))?;
    let heartbeat = HeartbeatPublisher::new(&ctx).map_err(|e| anyhow!("{e}"))?;
    let points: Vec<Point> = crate::cloud::room_scan(args.points)
        .into_iter()
        .map(Point::from)
        .collect();

    let period_ns = (1e9 / args.rate_hz).round() as u64;
    let beat_ns = args.heartbeat_ms.max(1) * 1_000_000;
    let spin_ns = args.spin_us * 1_000;
    let command = OperatorCommand {
        v_in: [args.command_v, 0.0, 0.0],
        flags: COMMAND_FLAG_VALID,
        ..Default::default()
    };
    let publish_command = || {
        let now = monotonic_ns();
        commands.publish(OperatorCommand {
            stamp_taken_ns: now,
            ..command
        })
    };
    publish_command().map_err(|e| anyhow!("operator/command: {e}"))?;
    heartbeat.set_state(sepf_msgs::HeartbeatState::Ready);
    let mut loops = 0u64;
    heartbeat.beat_now(loops).map_err(|e| anyhow!("{e}"))?;
    let mut next_beat = monotonic_ns() + beat_ns;

    // Checks for SIGINT/SIGTERM (iceoryx2 remembers them) and beats while
    // waiting for `until`, in slices no longer than the heartbeat period.
    let mut wait = |until: u64, spin: u64, loops: u64| -> Result<bool> {
        loop {
            if let Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) =
                ctx.node().wait(Duration::ZERO)
            {
                return Ok(false);
            }
            let now = monotonic_ns();
            if now >= next_beat {
                heartbeat.beat(loops, now).map_err(|e| anyhow!("{e}"))?;
                next_beat = now + beat_ns;
            }
            if now >= until {
                return Ok(true);
            }
            if next_beat < until {
                sleep_until(next_beat, 0);
            } else {
                sleep_until(until, spin);
                if monotonic_ns() >= until {
                    return Ok(true);
                }
            }
        }
    };

    let mut late = ns_histogram();
    let mut sent = 0u64;
    let mut send_errors = 0u64;
    // Leave time to write the first cloud.
    let t0 = monotonic_ns() + 20_000_000;
    'run: for k in 0u64.. {
        let due = t0 + k * period_ns;
        let header = CloudHeader {
            seq: k,
            stamp_taken_ns: due,
            num_points: points.len() as u32,
            frame: FRAME_BODY_FLU,
            ..Default::default()
        };
        let sample = if args.write_at_schedule {
            if !wait(due, spin_ns, loops)? {
                break 'run;
            }
            None
        } else {
            // Fill the sample a little before it is due: half a period
            // ahead at most (never before the previous cloud went out).
            if !wait(due.saturating_sub(period_ns / 2), 0, loops)? {
                break 'run;
            }
            let mut s = clouds
                .loan_slice_uninit(points.len())
                .map_err(|e| anyhow!("loan: {e:?}"))?;
            *s.user_header_mut() = header;
            let s = s.write_from_slice(&points);
            if !wait(due, spin_ns, loops)? {
                break 'run;
            }
            Some(s)
        };
        let mut sample = match sample {
            Some(s) => s,
            None => {
                let mut s = clouds
                    .loan_slice_uninit(points.len())
                    .map_err(|e| anyhow!("loan: {e:?}"))?;
                *s.user_header_mut() = header;
                s.write_from_slice(&points)
            }
        };
        let now = monotonic_ns();
        sample.user_header_mut().stamp_published_ns = now;
        match sample.send() {
            Ok(_) => {
                if cloud_event.notify().is_err() {
                    send_errors += 1;
                }
                sent += 1;
                record_diff(&mut late, now, due);
            }
            Err(_) => send_errors += 1,
        }
        loops += 1;
        // The command goes out half a period later, between two clouds.
        if k % (args.rate_hz / 10.0).ceil().max(1.0) as u64 == 0 {
            if !wait(due + period_ns / 2, 0, loops)? {
                break 'run;
            }
            publish_command().map_err(|e| anyhow!("operator/command: {e}"))?;
        }
    }
    heartbeat.set_state(sepf_msgs::HeartbeatState::Stopping);
    let _ = heartbeat.beat_now(loops);
    let doc = json!({
        "id": id,
        "pid": std::process::id(),
        "service": "sepf-bench publish-clouds",
        "points": args.points,
        "rate_hz": args.rate_hz,
        "sent": sent,
        "send_errors": send_errors,
        "t0_ns": t0,
        "period_ns": period_ns,
        "write_at_schedule": args.write_at_schedule,
        "late_us": Summary::of_ns(&late),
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
