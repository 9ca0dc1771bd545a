//! The filter's steady-state cycle allocates nothing of its own: the real
//! loop body ([`FilterLoop::cycle`]) on real iceoryx2 ports, in this
//! process, with a counting global allocator. Only the cycle is counted (not
//! the test's own publishing).
//!
//! The one allocation left per published reference is iceoryx2's: its
//! `Publisher::loan_uninit` (0.10) boxes the sample's shared state (an `Rc`
//! of 48 bytes) for every loan, freed when the sample is sent. Receiving,
//! the rules, the filter step and building the reference allocate nothing.

use clap::Parser;
use sepf_filter_service::stats::PerInput;
use sepf_filter_service::{Args, FilterLoop, FilterPorts};
use sepf_msgs::{
    monotonic_ns, CloudHeader, OperatorCommand, Point, ReferenceStatus, VehicleState,
    COMMAND_FLAG_VALID,
};
use sepf_node::alloc_counter::{allocations_in, CountingAllocator};
use sepf_node::testing::TestDomain;
use sepf_node::NodeContext;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// A wall of points 1.5 m ahead.
fn wall() -> Vec<Point> {
    (-20..=20)
        .flat_map(|i| (-20..=20).map(move |j| Point::new(1.5, i as f32 * 0.1, j as f32 * 0.1)))
        .collect()
}

#[test]
fn a_steady_state_cycle_allocates_nothing_but_the_iceoryx2_loan() {
    let domain = TestDomain::new("noalloc");
    let args = Args::try_parse_from(["sepf-filter", "--domain", &domain.name]).unwrap();
    let config = args.resolve().unwrap();
    let ctx = NodeContext::new(&domain.name, "filter").unwrap();
    let ports = FilterPorts::open(&ctx).unwrap();
    let peer = NodeContext::new(&domain.name, "peer").unwrap();
    let clouds = peer.cloud_publisher(10_000).unwrap();
    let commands = peer.publisher::<OperatorCommand>().unwrap();
    let states = peer.publisher::<VehicleState>().unwrap();
    let references = peer.subscriber::<sepf_msgs::VelocityReference>().unwrap();
    let points = wall();
    let all = PerInput {
        cloud: true,
        command: true,
        state: true,
    };

    let mut filter = FilterLoop::new(&config).unwrap();
    let cycle = |filter: &mut FilterLoop, counted: bool| {
        let now = monotonic_ns();
        let header = CloudHeader {
            stamp_taken_ns: now,
            ..Default::default()
        };
        clouds.publish_from_slice(header, &points).unwrap();
        commands
            .publish(OperatorCommand {
                stamp_taken_ns: now,
                v_in: [1.0, 0.0, 0.0],
                flags: COMMAND_FLAG_VALID,
                ..Default::default()
            })
            .unwrap();
        states
            .publish(VehicleState {
                stamp_taken_ns: now,
                orientation: [0.0, 0.0, 0.0, 1.0],
                velocity_body: [0.5, 0.0, 0.0],
                ..Default::default()
            })
            .unwrap();
        let (status, n) = if counted {
            allocations_in(|| filter.cycle(&ctx, &ports, all))
        } else {
            (filter.cycle(&ctx, &ports, all), 0)
        };
        // Drain the references so the subscriber's buffer never fills.
        references.for_each(|_| {}).unwrap();
        (status.unwrap(), n)
    };
    // Warm-up: the first samples log (first sample, status change) and
    // buffers grow to their size.
    for _ in 0..20 {
        cycle(&mut filter, false);
    }
    let published_before = filter.stats().references_published;
    let mut total = 0;
    for _ in 0..200 {
        let (status, n) = cycle(&mut filter, true);
        assert_eq!(status, ReferenceStatus::Ok);
        total += n;
    }
    let published = filter.stats().references_published - published_before;
    assert_eq!(published, 200, "one reference per new cloud");
    assert_eq!(
        total, published,
        "allocations in 200 steady-state cycles: only iceoryx2's one per loan"
    );
}
