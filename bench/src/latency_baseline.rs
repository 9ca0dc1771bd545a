//! The baseline: a raw iceoryx2 ping-pong between two processes with the
//! stack's payload (an N-point slice with a `CloudHeader`, the
//! `sensor/points` QoS) and the stack's wake-up mechanism (publisher +
//! event notify; the other side waits in a `WaitSet`), at the stack's rate.
//!
//! The pinger is the bench process itself, the echo a `sepf-bench
//! pingpong-echo` child. Each side fills its sample before sending (as the
//! harness's sensor does), so what is measured is send → notify → wake-up →
//! receive. One-way latency comes from the monotonic stamps (both
//! directions), and from half the round trip.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{anyhow, Result};
use hdrhistogram::Histogram;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::waitset::{WaitSet, WaitSetRunResult};
use sepf_msgs::{monotonic_ns, CloudHeader, Point, SENSOR_POINTS};
use sepf_node::{Ipc, NodeContext};
use serde::Serialize;

use crate::latency_ipc::{self, ns_histogram, record_diff, sleep_until, Summary};

const PING: &str = "bench/ping";
const PING_EVENT: &str = "bench/ping/event";
const PONG: &str = "bench/pong";
const PONG_EVENT: &str = "bench/pong/event";
/// `CloudHeader::flags` of the handshake pings (not measured).
const HANDSHAKE: u32 = 1;

#[derive(Debug, Clone, clap::Args)]
pub struct EchoArgs {
    /// iceoryx2 domain.
    #[arg(long)]
    pub domain: String,
    /// Points per reply.
    #[arg(long)]
    pub points: usize,
    /// The ping rate: the next reply is written half a period after a send
    /// (not right after it, which would compete with the pinger's wake-up).
    #[arg(long)]
    pub rate_hz: f64,
    /// Run SCHED_FIFO at this priority.
    #[arg(long)]
    pub rt_prio: Option<i32>,
}

/// The baseline's figures.
#[derive(Debug, Clone, Serialize)]
pub struct BaselineReport {
    /// One-way latency from stamps, both directions (send → receive).
    pub one_way_us: Option<Summary>,
    /// Half the round trip (includes the echo's turnaround).
    pub rtt_half_us: Option<Summary>,
    /// Ping → echo alone: the echo slept a whole period (as the filter
    /// does between clouds).
    pub ping_to_echo_us: Option<Summary>,
    /// Echo → ping alone: the pinger had just started to wait.
    pub echo_to_ping_us: Option<Summary>,
    pub rounds: u64,
    pub lost: u64,
    pub points: usize,
    pub rate_hz: f64,
}

type Outgoing = SampleMut<Ipc, [Point], CloudHeader>;

fn prefill(port: &latency_ipc::CloudPort, points: &[Point]) -> Result<Outgoing> {
    let s = port
        .loan_slice_uninit(points.len())
        .map_err(|e| anyhow!("loan: {e:?}"))?;
    Ok(s.write_from_slice(points))
}

fn stamp_and_send(
    mut s: Outgoing,
    header: CloudHeader,
    notifier: &iceoryx2::port::notifier::Notifier<Ipc>,
) -> Result<u64> {
    let now = monotonic_ns();
    *s.user_header_mut() = CloudHeader {
        stamp_published_ns: now,
        ..header
    };
    s.send().map_err(|e| anyhow!("send: {e:?}"))?;
    notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
    Ok(now)
}

/// The echo side (`sepf-bench pingpong-echo`): answers every ping with a
/// pong of the same size until SIGTERM.
pub fn echo(args: &EchoArgs) -> Result<()> {
    latency_ipc::die_with_parent();
    if let Some(prio) = args.rt_prio {
        latency_ipc::set_fifo(0, prio)?;
    }
    let half_period_ns = (0.5e9 / args.rate_hz.max(0.1)) as u64;
    let ctx = NodeContext::new(&args.domain, "bench-echo").map_err(|e| anyhow!("{e}"))?;
    let pings = latency_ipc::cloud_subscriber(&ctx, PING, &SENSOR_POINTS)?;
    let ping_listener = latency_ipc::listener(&ctx, PING_EVENT, &SENSOR_POINTS)?;
    let pongs = latency_ipc::cloud_publisher(&ctx, PONG, &SENSOR_POINTS, args.points)?;
    let pong_event = latency_ipc::notifier(&ctx, PONG_EVENT, &SENSOR_POINTS)?;
    let points: Vec<Point> = crate::cloud::room_scan(args.points)
        .into_iter()
        .map(Point::from)
        .collect();
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    let _guard = waitset
        .attach_notification(&ping_listener)
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    let mut ready = Some(prefill(&pongs, &points)?);
    let mut prefill_at: Option<u64> = None;
    loop {
        let timeout = prefill_at.map_or(Duration::MAX, |t| {
            Duration::from_nanos(t.saturating_sub(monotonic_ns()))
        });
        let r = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
            .map_err(|e| anyhow!("wait: {e:?}"))?;
        if r == WaitSetRunResult::TerminationRequest {
            return Ok(());
        }
        if prefill_at.is_some_and(|t| monotonic_ns() >= t) {
            ready = Some(prefill(&pongs, &points)?);
            prefill_at = None;
        }
        let _ = ping_listener.try_wait(|_| {});
        while let Some(ping) = pings.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
            let received = monotonic_ns();
            let h = *ping.user_header();
            drop(ping);
            let out = match ready.take() {
                Some(s) => s,
                None => prefill(&pongs, &points)?,
            };
            stamp_and_send(
                out,
                CloudHeader {
                    seq: h.seq,
                    stamp_taken_ns: received,
                    num_points: points.len() as u32,
                    flags: h.flags,
                    ..Default::default()
                },
                &pong_event,
            )?;
            prefill_at = Some(monotonic_ns() + half_period_ns);
        }
    }
}

struct EchoChild(Child);

impl Drop for EchoChild {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM);
        }
        for _ in 0..100 {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs the ping side for `seconds` at `rate_hz` against an echo child.
pub fn run(
    exe: &Path,
    domain: &str,
    points: usize,
    rate_hz: f64,
    seconds: f64,
    rt_prio: Option<i32>,
) -> Result<BaselineReport> {
    latency_ipc::tight_timer_slack();
    let ctx = NodeContext::new(domain, "bench-ping").map_err(|e| anyhow!("{e}"))?;
    let ports = PingPorts {
        pongs: latency_ipc::cloud_subscriber(&ctx, PONG, &SENSOR_POINTS)?,
        pong_listener: latency_ipc::listener(&ctx, PONG_EVENT, &SENSOR_POINTS)?,
        pings: latency_ipc::cloud_publisher(&ctx, PING, &SENSOR_POINTS, points)?,
        ping_event: latency_ipc::notifier(&ctx, PING_EVENT, &SENSOR_POINTS)?,
        cloud: crate::cloud::room_scan(points)
            .into_iter()
            .map(Point::from)
            .collect(),
    };
    let _echo = spawn_echo(exe, domain, points, rate_hz, rt_prio)?;
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    let _guard = waitset
        .attach_notification(&ports.pong_listener)
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    handshake(&waitset, &ports)?;
    let rounds = ((seconds * rate_hz).ceil() as u64).max(1);
    let timed = timed_rounds(&waitset, &ports, rate_hz, rounds)?;
    Ok(BaselineReport {
        one_way_us: Summary::of_ns(&timed.one_way),
        rtt_half_us: Summary::of_ns(&timed.rtt_half),
        ping_to_echo_us: Summary::of_ns(&timed.there),
        echo_to_ping_us: Summary::of_ns(&timed.back),
        rounds,
        lost: timed.lost,
        points,
        rate_hz,
    })
}

/// The ping side's ports and the cloud it sends.
struct PingPorts {
    pongs: latency_ipc::CloudSubPort,
    pong_listener: iceoryx2::port::listener::Listener<Ipc>,
    pings: latency_ipc::CloudPort,
    ping_event: iceoryx2::port::notifier::Notifier<Ipc>,
    cloud: Vec<Point>,
}

/// The echo process (`sepf-bench pingpong-echo`), killed on drop.
fn spawn_echo(
    exe: &Path,
    domain: &str,
    points: usize,
    rate_hz: f64,
    rt_prio: Option<i32>,
) -> Result<EchoChild> {
    let mut echo = Command::new(exe);
    echo.args(["pingpong-echo", "--domain", domain, "--points"])
        .arg(points.to_string())
        .arg("--rate-hz")
        .arg(rate_hz.to_string());
    if let Some(prio) = rt_prio {
        echo.arg("--rt-prio").arg(prio.to_string());
    }
    Ok(EchoChild(echo.stdin(Stdio::null()).spawn().map_err(
        |e| anyhow!("cannot start the echo process: {e}"),
    )?))
}

/// Waits up to `timeout` for the pong of `seq`; its header and receive time.
fn await_pong(
    waitset: &WaitSet<Ipc>,
    ports: &PingPorts,
    seq: u64,
    timeout: Duration,
) -> Result<Option<(CloudHeader, u64)>> {
    let until = monotonic_ns() + timeout.as_nanos() as u64;
    loop {
        let left = until.saturating_sub(monotonic_ns());
        if left == 0 {
            return Ok(None);
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Stop,
                Duration::from_nanos(left),
            )
            .map_err(|e| anyhow!("wait: {e:?}"))?;
        let _ = ports.pong_listener.try_wait(|_| {});
        while let Some(s) = ports
            .pongs
            .receive()
            .map_err(|e| anyhow!("receive: {e:?}"))?
        {
            let received = monotonic_ns();
            let h = *s.user_header();
            if h.seq == seq {
                return Ok(Some((h, received)));
            }
        }
    }
}

/// Pings until the echo answers (it connects after it started): 200 tries
/// of 50 ms.
fn handshake(waitset: &WaitSet<Ipc>, ports: &PingPorts) -> Result<()> {
    for i in 0..200u64 {
        let s = prefill(&ports.pings, &ports.cloud)?;
        let header = CloudHeader {
            seq: u64::MAX - i,
            flags: HANDSHAKE,
            num_points: ports.cloud.len() as u32,
            ..Default::default()
        };
        stamp_and_send(s, header, &ports.ping_event)?;
        if await_pong(waitset, ports, u64::MAX - i, Duration::from_millis(50))?.is_some() {
            return Ok(());
        }
    }
    Err(anyhow!("baseline: the echo process did not answer in 10 s"))
}

/// What the timed rounds measured, ns.
struct Timed {
    /// Both one-way hops of every round.
    one_way: Histogram<u64>,
    /// Half of every round trip.
    rtt_half: Histogram<u64>,
    /// Ping sent → echo received.
    there: Histogram<u64>,
    /// Echo sent → pong received.
    back: Histogram<u64>,
    /// Rounds without a pong in time.
    lost: u64,
}

/// `rounds` pings at `rate_hz`, each written half a period before it is
/// due and sent at its due time, each waiting for its pong.
fn timed_rounds(
    waitset: &WaitSet<Ipc>,
    ports: &PingPorts,
    rate_hz: f64,
    rounds: u64,
) -> Result<Timed> {
    let period_ns = (1e9 / rate_hz).round() as u64;
    let mut t = Timed {
        one_way: ns_histogram(),
        rtt_half: ns_histogram(),
        there: ns_histogram(),
        back: ns_histogram(),
        lost: 0,
    };
    let t0 = monotonic_ns() + 10_000_000;
    for k in 0..rounds {
        let due = t0 + k * period_ns;
        sleep_until(due.saturating_sub(period_ns / 2), 0);
        let s = prefill(&ports.pings, &ports.cloud)?;
        sleep_until(due, 0);
        let header = CloudHeader {
            seq: k,
            stamp_taken_ns: due,
            num_points: ports.cloud.len() as u32,
            ..Default::default()
        };
        let sent = stamp_and_send(s, header, &ports.ping_event)?;
        let timeout = Duration::from_nanos(period_ns.max(100_000_000));
        match await_pong(waitset, ports, k, timeout)? {
            Some((pong, received)) => {
                record_diff(&mut t.one_way, pong.stamp_taken_ns, sent);
                record_diff(&mut t.one_way, received, pong.stamp_published_ns);
                record_diff(&mut t.there, pong.stamp_taken_ns, sent);
                record_diff(&mut t.back, received, pong.stamp_published_ns);
                t.rtt_half
                    .saturating_record(received.saturating_sub(sent) / 2);
            }
            None => t.lost += 1,
        }
    }
    Ok(t)
}
