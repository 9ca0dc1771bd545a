//! The dynamics' steady-state cycle allocates nothing of its own: the real
//! loop body ([`DynamicsLoop::on_references`] and
//! [`DynamicsLoop::on_tick`]) on real iceoryx2 ports, in this process, with
//! a counting global allocator. Only the loop body is counted (not the
//! test's own publishing of references).
//!
//! The one allocation left per tick is iceoryx2's: its
//! `Publisher::loan_uninit` (0.10) boxes the sample's shared state (an `Rc`
//! of 48 bytes) for every loan, freed when the sample is sent. Receiving,
//! the vehicle model, the clearance and the latency histograms allocate
//! nothing.

use clap::Parser;
use sepf_dynamics_service::{Args, Config, DynamicsLoop, DynamicsPorts};
use sepf_msgs::{monotonic_ns, ReferenceStatus, VehicleState, VelocityReference};
use sepf_node::alloc_counter::{allocations_in, assert_installed, CountingAllocator};
use sepf_node::testing::TestDomain;
use sepf_node::NodeContext;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn a_steady_state_cycle_allocates_nothing_but_the_iceoryx2_loan() {
    assert_installed();

    let domain = TestDomain::new("dynalloc");
    let args = Args::try_parse_from([
        "sepf-dynamics",
        "--domain",
        &domain.name,
        "--scenario",
        "builtin:head_on",
    ])
    .unwrap();
    let config = Config::resolve(args, |_| None).unwrap();
    let ctx = NodeContext::new(&domain.name, "dynamics").unwrap();
    let ports = DynamicsPorts::open(&ctx).unwrap();
    let peer = NodeContext::new(&domain.name, "peer").unwrap();
    let references = peer.publisher::<VelocityReference>().unwrap();
    let states = peer.subscriber::<VehicleState>().unwrap();

    let mut vehicle = DynamicsLoop::new(&config, monotonic_ns()).unwrap();
    // One cycle as the loop runs it: a reference arrives (a new cloud each
    // time, so the end-to-end latency is recorded too), then a tick.
    let mut cloud_seq = 0;
    let mut cycle = |vehicle: &mut DynamicsLoop<'_>, counted: bool| {
        let now = monotonic_ns();
        cloud_seq += 1;
        references
            .publish(VelocityReference {
                stamp_taken_ns: now,
                stamp_published_ns: now,
                cloud_seq,
                cloud_stamp_taken_ns: now.saturating_sub(2_000_000),
                v_ref: [0.5, 0.0, 0.0],
                status: ReferenceStatus::Ok.into(),
                ..Default::default()
            })
            .unwrap();
        let body = |vehicle: &mut DynamicsLoop<'_>| {
            vehicle.on_references(&ports.references).unwrap();
            vehicle.on_tick(&ports.states, monotonic_ns()).unwrap()
        };
        let (braking, n) = if counted {
            allocations_in(|| body(vehicle))
        } else {
            (body(vehicle), 0)
        };
        // Drain the states so the subscriber's buffer never fills.
        states.for_each(|_| {}).unwrap();
        (braking, n)
    };
    // Warm-up: the first reference logs (received, applying) and the
    // histograms see their first values.
    for _ in 0..20 {
        cycle(&mut vehicle, false);
    }
    let published_before = vehicle.states_published();
    let mut total = 0;
    for _ in 0..200 {
        let (braking, n) = cycle(&mut vehicle, true);
        assert!(!braking, "a fresh reference every tick: flying");
        total += n;
    }
    let published = vehicle.states_published() - published_before;
    assert_eq!(published, 200, "one state per tick");
    assert_eq!(
        total, published,
        "allocations in 200 steady-state cycles: only iceoryx2's one per loan"
    );
}
