//! The replay's steady-state cycle allocates nothing of its own: the real
//! loop body ([`ReplayLoop::on_tick`]) on a real iceoryx2 cloud port, in
//! this process, with a counting global allocator. Only the loop body is
//! counted (not the test's own reading of the clouds).
//!
//! The one allocation left per published frame is iceoryx2's: its
//! `Publisher::loan_slice_uninit` (0.10) boxes the sample's shared state (an
//! `Rc` of 48 bytes) for every loan, freed when the cloud is sent. The
//! schedule and copying the frame (held in memory since the start) into
//! the loaned sample allocate nothing; a tick with no frame due allocates
//! nothing at all.

use std::path::Path;

use clap::Parser;
use sepf_ingest::pcd::{write_pcd, PcdData};
use sepf_ingest::Vec3;
use sepf_node::alloc_counter::{allocations_in, assert_installed, CountingAllocator};
use sepf_node::testing::TestDomain;
use sepf_node::{Flow, NodeContext};
use sepf_replay::service::ReplayLoop;
use sepf_replay::{plan, Args};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Frame `i` has `100 * (i + 1)` points, all with x = i.
fn write_frames(dir: &Path, count: usize) {
    for i in 0..count {
        let points: Vec<Vec3> = (0..100 * (i + 1))
            .map(|k| Vec3::new(i as f32, k as f32 * 0.01, 0.0))
            .collect();
        std::fs::write(
            dir.join(format!("scan_{i}.pcd")),
            write_pcd(&points, PcdData::Binary, None),
        )
        .unwrap();
    }
}

#[test]
fn a_steady_state_cycle_allocates_nothing_but_the_iceoryx2_loan() {
    assert_installed();

    let domain = TestDomain::new("repalloc");
    let dir = tempfile::tempdir().unwrap();
    write_frames(dir.path(), 3);
    let args = Args::try_parse_from([
        "sepf-replay",
        dir.path().to_str().unwrap(),
        "--domain",
        &domain.name,
        "--rate-hz",
        "50",
    ])
    .unwrap();
    let plan = plan(&args).unwrap();
    let gap_ns = plan.gaps_ns[0];
    let ctx = NodeContext::new(&domain.name, "replay").unwrap();
    let clouds = ctx.cloud_publisher(plan.max_points).unwrap();
    let peer = NodeContext::new(&domain.name, "peer").unwrap();
    let received = peer.cloud_subscriber().unwrap();

    // An injected clock: each cycle is one tick just before the next frame
    // is due (nothing to send) and one when it is due (a frame goes out).
    let start_ns = 1_000_000_000;
    let mut replay = ReplayLoop::new(&plan, start_ns);
    let mut k = 0;
    let mut cycle = |replay: &mut ReplayLoop<'_>, counted: bool| {
        let due_ns = start_ns + k * gap_ns;
        k += 1;
        let body = |replay: &mut ReplayLoop<'_>| {
            let early = replay.on_tick(&clouds, due_ns.saturating_sub(1)).unwrap();
            let due = replay.on_tick(&clouds, due_ns).unwrap();
            (early, due)
        };
        let (flows, n) = if counted {
            allocations_in(|| body(replay))
        } else {
            (body(replay), 0)
        };
        assert_eq!(flows, (Flow::Continue, Flow::Continue));
        let cloud = received
            .take_latest()
            .unwrap()
            .expect("one frame per cycle");
        (n, cloud.points().len())
    };
    // Warm-up: every frame goes out once.
    for _ in 0..6 {
        cycle(&mut replay, false);
    }
    let sent_before = replay.sent();
    let mut total = 0;
    let mut sizes = std::collections::BTreeSet::new();
    for _ in 0..300 {
        let (n, points) = cycle(&mut replay, true);
        total += n;
        sizes.insert(points);
    }
    assert_eq!(
        sizes.into_iter().collect::<Vec<_>>(),
        [100, 200, 300],
        "every frame, looped"
    );
    let sent = replay.sent() - sent_before;
    assert_eq!(sent, 300, "one frame per cycle, none for the early tick");
    assert_eq!(
        total, sent,
        "allocations in 300 steady-state cycles: only iceoryx2's one per loan"
    );
}
