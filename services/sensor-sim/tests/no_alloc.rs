//! The sensor's steady-state cycle allocates nothing of its own: the real
//! loop body ([`SensorLoop::on_state`] and [`SensorLoop::on_tick`]) on real
//! iceoryx2 ports, in this process, with a counting global allocator. Only
//! the loop body is counted (not the test's own publishing of states or
//! reading of clouds).
//!
//! The one allocation left per tick is iceoryx2's: its
//! `Publisher::loan_slice_uninit` (0.10) boxes the sample's shared state (an
//! `Rc` of 48 bytes) for every loan, freed when the cloud is sent. Taking
//! the state, the scan (into the buffer sized once), writing the points into
//! the loaned sample, the latency histograms and the counters allocate
//! nothing.

use clap::Parser;
use sepf_msgs::{monotonic_ns, VehicleState};
use sepf_node::alloc_counter::{allocations_in, assert_installed, CountingAllocator};
use sepf_node::testing::TestDomain;
use sepf_node::NodeContext;
use sepf_sensor_sim_service::{Args, Config, SensorLoop, SensorPorts};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Counted cycles.
const CYCLES: u64 = 200;

/// The sensor of `scenario` over `CYCLES` counted cycles (after a warm-up):
/// a new state arrives, then a tick scans and publishes. Returns the
/// allocations counted and the smallest and largest cloud published.
fn count_cycles(scenario: &str, positions: impl Fn(u64) -> [f64; 3]) -> (u64, usize, usize) {
    let domain = TestDomain::new("sensalloc");
    let args = Args::try_parse_from([
        "sepf-sensor-sim",
        "--domain",
        &domain.name,
        "--scenario",
        scenario,
    ])
    .unwrap();
    let config = Config::resolve(args, |_| None).unwrap();
    let ctx = NodeContext::new(&domain.name, "sensor").unwrap();
    let ports = SensorPorts::open(&ctx, config.max_points).unwrap();
    let peer = NodeContext::new(&domain.name, "peer").unwrap();
    let states = peer.publisher::<VehicleState>().unwrap();
    let clouds = peer.cloud_subscriber().unwrap();

    let mut sensor = SensorLoop::new(&config).unwrap();
    let mut k = 0;
    let mut cycle = |sensor: &mut SensorLoop<'_>, counted: bool| {
        k += 1;
        states
            .publish(VehicleState {
                stamp_taken_ns: monotonic_ns(),
                position: positions(k),
                orientation: [0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            })
            .unwrap();
        let body = |sensor: &mut SensorLoop<'_>| {
            sensor.on_state(&ports.states).unwrap();
            sensor.on_tick(&ports).unwrap();
        };
        let n = if counted {
            allocations_in(|| body(sensor)).1
        } else {
            body(sensor);
            0
        };
        let cloud = clouds.take_latest().unwrap().expect("one cloud per tick");
        (n, cloud.points().len())
    };
    // Warm-up: the first state logs, the histograms see their first values.
    for _ in 0..20 {
        cycle(&mut sensor, false);
    }
    let published_before = sensor.clouds_published();
    let (mut total, mut fewest, mut most) = (0, usize::MAX, 0);
    for _ in 0..CYCLES {
        let (n, points) = cycle(&mut sensor, true);
        total += n;
        fewest = fewest.min(points);
        most = most.max(points);
    }
    assert_eq!(
        sensor.clouds_published() - published_before,
        CYCLES,
        "one cloud per tick"
    );
    (total, fewest, most)
}

#[test]
fn a_steady_state_cycle_allocates_nothing_but_the_iceoryx2_loan() {
    assert_installed();
    // The demo's room, flying along it: every cloud differs in size.
    let (total, fewest, most) = count_cycles("builtin:demo_room", |k| [k as f64 * 0.05, 0.5, 1.5]);
    assert!(
        fewest > 0 && fewest < most,
        "clouds of {fewest}..={most} points"
    );
    assert_eq!(
        total, CYCLES,
        "allocations in {CYCLES} steady-state cycles: only iceoryx2's one per loan"
    );
}

#[test]
fn spurious_returns_do_not_grow_the_scan_buffer() {
    assert_installed();
    // A lidar with spurious returns (up to 64 more points than rays) in
    // free flight: the buffer is sized for them from the start.
    let (total, _, most) = count_cycles("builtin:spurious_free_flight", |k| {
        [k as f64 * 0.05, 0.0, 1.5]
    });
    assert!(most > 0, "spurious points and the ground are seen");
    assert_eq!(
        total, CYCLES,
        "allocations in {CYCLES} steady-state cycles: only iceoryx2's one per loan"
    );
}
