//! What the latency harness's own processes share: raw iceoryx2 ports with
//! the contract's QoS (the harness needs control the `sepf_node` wrappers do
//! not give: loan and write a cloud *before* its scheduled time, subscribe
//! without a listener; the QoS itself comes from the same
//! `sepf_node::with_pubsub_qos` / `with_event_qos` the wrappers use), precise
//! sleeping, and percentile summaries.

use anyhow::{anyhow, Result};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{AllocationStrategy, EventId, ServiceName};
use sepf_msgs::{monotonic_ns, CloudHeader, Point, Topic, EVENT_ID_SAMPLE};
use sepf_node::{with_event_qos, with_pubsub_qos, Ipc, NodeContext};
use serde::Serialize;

/// The cloud publisher port type (slice of points, cloud header).
pub type CloudPort = Publisher<Ipc, [Point], CloudHeader>;
/// The cloud subscriber port type.
pub type CloudSubPort = Subscriber<Ipc, [Point], CloudHeader>;
/// A loaned cloud sample, written, not yet sent.
pub type CloudSample = iceoryx2::sample_mut::SampleMut<Ipc, [Point], CloudHeader>;

fn name(s: &str) -> Result<ServiceName> {
    ServiceName::new(s).map_err(|e| anyhow!("service name {s:?}: {e:?}"))
}

/// The twin event service of `topic` under `service` (the contract's event
/// QoS), for a notifier or a listener.
fn event_service(
    ctx: &NodeContext,
    service: &str,
    topic: &Topic,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
    with_event_qos(
        ctx.node().service_builder(&name(service)?).event(),
        topic.event,
    )
    .open_or_create()
    .map_err(|e| anyhow!("event service {service}: {e:?}"))
}

/// A notifier on `service` (event id [`EVENT_ID_SAMPLE`]).
pub fn notifier(ctx: &NodeContext, service: &str, topic: &Topic) -> Result<Notifier<Ipc>> {
    event_service(ctx, service, topic)?
        .notifier_builder()
        .default_event_id(EventId::new(EVENT_ID_SAMPLE))
        .create()
        .map_err(|e| anyhow!("notifier on {service}: {e:?}"))
}

/// A listener on `service`.
pub fn listener(ctx: &NodeContext, service: &str, topic: &Topic) -> Result<Listener<Ipc>> {
    event_service(ctx, service, topic)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("listener on {service}: {e:?}"))
}

fn cloud_service(
    ctx: &NodeContext,
    service: &str,
    topic: &Topic,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [Point], CloudHeader>,
> {
    let builder = ctx
        .node()
        .service_builder(&name(service)?)
        .publish_subscribe::<[Point]>()
        .user_header::<CloudHeader>();
    with_pubsub_qos(builder, topic.pubsub)
        .open_or_create()
        .map_err(|e| anyhow!("service {service}: {e:?}"))
}

/// A cloud publisher on `service` with `topic`'s QoS (the contract's
/// `sensor/points` settings when `topic` is `SENSOR_POINTS`), its segment
/// sized for `max_points`.
pub fn cloud_publisher(
    ctx: &NodeContext,
    service: &str,
    topic: &Topic,
    max_points: usize,
) -> Result<CloudPort> {
    cloud_service(ctx, service, topic)?
        .publisher_builder()
        .initial_max_slice_len(max_points.max(1))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .max_loaned_samples(topic.pubsub.publisher_max_loaned_samples)
        .create()
        .map_err(|e| anyhow!("publisher on {service}: {e:?}"))
}

/// A cloud subscriber on `service` with `topic`'s QoS.
pub fn cloud_subscriber(ctx: &NodeContext, service: &str, topic: &Topic) -> Result<CloudSubPort> {
    cloud_service(ctx, service, topic)?
        .subscriber_builder()
        .buffer_size(topic.pubsub.subscriber_max_buffer_size)
        .create()
        .map_err(|e| anyhow!("subscriber on {service}: {e:?}"))
}

/// Sets this thread's timer slack to 1 ns (Linux default: 50 µs, which a
/// fixed-rate publisher would otherwise add to every scheduled send).
pub fn tight_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes a plain integer; no memory involved.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
}

/// Sleeps until the monotonic instant `deadline_ns` (absolute, so no drift);
/// the last `spin_ns` before it are busy-waited. Returns early on a signal.
pub fn sleep_until(deadline_ns: u64, spin_ns: u64) {
    let sleep_to = deadline_ns.saturating_sub(spin_ns);
    if monotonic_ns() < sleep_to {
        let ts = libc::timespec {
            tv_sec: (sleep_to / 1_000_000_000) as libc::time_t,
            tv_nsec: (sleep_to % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be
        // null with TIMER_ABSTIME. EINTR just ends the sleep early.
        unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            );
        }
    }
    while spin_ns > 0 && monotonic_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

/// A histogram of nanoseconds, 100 ns .. 100 s, 3 significant digits.
pub fn ns_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(100, 100_000_000_000, 3).expect("constant bounds are valid")
}

/// Percentiles of one latency, µs.
#[derive(Debug, Clone, Copy, Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub count: u64,
}

impl Summary {
    /// The summary of a histogram of nanoseconds; `None` when empty.
    pub fn of_ns(h: &Histogram<u64>) -> Option<Summary> {
        if h.is_empty() {
            return None;
        }
        let us = |ns: u64| (ns as f64 / 100.0).round() / 10.0;
        Some(Summary {
            p50: us(h.value_at_quantile(0.50)),
            p90: us(h.value_at_quantile(0.90)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
            count: h.len(),
        })
    }

    /// The summary in a service's stats file (`{p50, ..., count}` in µs,
    /// `null`s when it recorded nothing).
    pub fn of_stats_json(v: &serde_json::Value) -> Option<Summary> {
        let f = |k: &str| v.get(k).and_then(serde_json::Value::as_f64);
        Some(Summary {
            p50: f("p50")?,
            p90: f("p90")?,
            p99: f("p99")?,
            p999: f("p999")?,
            max: f("max")?,
            count: v.get("count").and_then(serde_json::Value::as_u64)?,
        })
    }

    /// The five values in table order.
    pub fn values(&self) -> [f64; 5] {
        [self.p50, self.p90, self.p99, self.p999, self.max]
    }
}

/// Records a difference of two monotonic stamps (saturating at 0).
pub fn record_diff(h: &mut Histogram<u64>, later_ns: u64, earlier_ns: u64) {
    h.saturating_record(later_ns.saturating_sub(earlier_ns));
}

/// Asks the kernel to SIGKILL this process when its parent dies, and exits
/// at once if the parent is already gone (`expected_parent` no longer ours).
pub fn die_with_parent() {
    // SAFETY: prctl with integer arguments; getppid has no preconditions.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        );
        if libc::getppid() == 1 {
            libc::_exit(1);
        }
    }
}

/// Makes thread/process `pid` (0: the calling thread) SCHED_FIFO at `prio`,
/// or SCHED_OTHER when `prio` is 0. Needs CAP_SYS_NICE.
pub fn set_fifo(pid: u32, prio: i32) -> Result<()> {
    let param = libc::sched_param {
        sched_priority: prio,
    };
    let policy = if prio == 0 {
        libc::SCHED_OTHER
    } else {
        libc::SCHED_FIFO
    };
    // SAFETY: a valid sched_param; pid is 0 (this thread) or our child.
    let rc = unsafe { libc::sched_setscheduler(pid as libc::pid_t, policy, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(anyhow!(
            "sched_setscheduler(pid {pid}, prio {prio}): {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Pins thread `tid` (a process's main thread when `tid` is its pid) to
/// `cpu`; threads it made before keep their own affinity.
pub fn pin_thread(tid: u32, cpu: usize) -> Result<()> {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes inside it;
    // sched_setaffinity reads `size_of::<cpu_set_t>()` bytes of it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(
            tid as libc::pid_t,
            std::mem::size_of::<libc::cpu_set_t>(),
            &set,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(anyhow!(
            "sched_setaffinity(tid {tid}, cpu {cpu}): {}",
            std::io::Error::last_os_error()
        ))
    }
}
