//! What a domain leaves on disk: nothing but iceoryx2's persistent counter
//! after a clean shutdown; a killed process's resources go away when the
//! next node of the domain is created; the sweep removes the rest.

use std::time::Duration;

use sepf_msgs::{CloudHeader, Heartbeat, OperatorCommand, Point, VehicleState, VelocityReference};
use sepf_node::testing::{ChildProcess, TestDomain, CHILD_ENV};
use sepf_node::{remove_domain_leftovers, EventLoop, Flow, NodeContext, SHM_DIR};

#[test]
fn dropping_everything_leaves_only_the_persistent_counter() {
    let domain = TestDomain::new("drop");
    {
        let a = NodeContext::new(&domain.name, "a").unwrap();
        let b = NodeContext::new(&domain.name, "b").unwrap();
        let cloud_pub = a.cloud_publisher(1000).unwrap();
        let cloud_sub = b.cloud_subscriber().unwrap();
        let cmd_pub = a.publisher::<OperatorCommand>().unwrap();
        let cmd_sub = b.subscriber::<OperatorCommand>().unwrap();
        let state_pub = a.publisher::<VehicleState>().unwrap();
        let state_sub = b.subscriber::<VehicleState>().unwrap();
        let ref_pub = a.publisher::<VelocityReference>().unwrap();
        let ref_sub = b.subscriber::<VelocityReference>().unwrap();
        let beat_sub = b.subscriber::<Heartbeat>().unwrap();
        cloud_pub
            .publish_from_fn(CloudHeader::default(), 1000, |_| Point::default())
            .unwrap();
        cmd_pub.publish(OperatorCommand::default()).unwrap();
        state_pub.publish(VehicleState::default()).unwrap();
        ref_pub.publish(VelocityReference::default()).unwrap();
        let held_cloud = cloud_sub.take_latest().unwrap().unwrap();
        assert!(cmd_sub.take_latest().unwrap().is_some());
        assert!(state_sub.take_latest().unwrap().is_some());
        assert!(ref_sub.take_latest().unwrap().is_some());

        let event_loop = EventLoop::with_heartbeat(&a, Duration::from_millis(5)).unwrap();
        let _wake = event_loop.attach(&cmd_sub).unwrap();
        let tick = event_loop
            .attach_interval(Duration::from_millis(20))
            .unwrap();
        event_loop
            .run(|w| {
                if w.fired(&tick) {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            })
            .unwrap();
        assert!(beat_sub.take_latest().unwrap().is_some());

        let alive = domain.leftovers();
        eprintln!("files of a live domain: {alive:#?}");
        assert!(
            alive.iter().any(|p| p.starts_with(SHM_DIR)),
            "shared memory in /dev/shm while running: {alive:#?}"
        );
        assert!(
            alive.iter().any(|p| !p.starts_with(SHM_DIR)),
            "static service/node files under iceoryx2's root while running: {alive:#?}"
        );
        drop(held_cloud);
    }
    domain.assert_clean_then_sweep();
}

#[test]
fn the_sweep_removes_what_a_leaked_node_left() {
    let domain = TestDomain::new("leak");
    let ctx = NodeContext::new(&domain.name, "leaky").unwrap();
    let publisher = ctx.cloud_publisher(100).unwrap();
    let subscriber = ctx.subscriber::<VehicleState>().unwrap();
    // Simulate a process that never ran its destructors.
    std::mem::forget(publisher);
    std::mem::forget(subscriber);
    std::mem::forget(ctx);
    let leaked = domain.unexpected_leftovers();
    assert!(!leaked.is_empty());
    // iceoryx2 names node directories by node id, without the prefix.
    let node_dirs: Vec<_> = leaked
        .iter()
        .filter(|p| p.to_string_lossy().contains("/nodes/"))
        .filter_map(|p| p.parent().map(|d| d.to_path_buf()))
        .filter(|d| !d.ends_with("nodes"))
        .collect();
    assert!(!node_dirs.is_empty(), "{leaked:#?}");
    let removed = remove_domain_leftovers(&domain.name).unwrap();
    assert!(removed >= leaked.len());
    assert_eq!(domain.leftovers(), Vec::<std::path::PathBuf>::new());
    for dir in node_dirs {
        assert!(!dir.exists(), "emptied node directory {dir:?} left behind");
    }
}

/// Not a test on its own: a publisher process the parent SIGKILLs.
#[test]
#[ignore = "child process body of the dead-node test"]
fn child_publishes_until_killed() {
    let Ok(domain) = std::env::var(CHILD_ENV) else {
        return;
    };
    let ctx = NodeContext::new(&domain, "victim").unwrap();
    let clouds = ctx.cloud_publisher(2000).unwrap();
    let states = ctx.publisher::<VehicleState>().unwrap();
    clouds
        .publish_from_fn(CloudHeader::default(), 2000, |_| Point::default())
        .unwrap();
    states.publish(VehicleState::default()).unwrap();
    println!("CHILD READY");
    let event_loop = EventLoop::new().unwrap();
    let _tick = event_loop.attach_interval(Duration::from_secs(60)).unwrap();
    let _ = event_loop.run(|_| Flow::Continue);
}

#[test]
fn a_killed_process_is_cleaned_up_when_the_next_node_starts() {
    let domain = TestDomain::new("kill");
    let child = ChildProcess::spawn("child_publishes_until_killed", &domain);
    child.wait_for_line("CHILD READY");
    child.signal(libc::SIGKILL);
    let (status, _) = child.wait();
    assert!(!status.success());
    let stale = domain.unexpected_leftovers();
    assert!(
        !stale.is_empty(),
        "SIGKILL skips all destructors: its files must still be there"
    );
    {
        // Creating a node of the domain runs dead-node cleanup.
        let ctx = NodeContext::new(&domain.name, "restarted").unwrap();
        assert_eq!(ctx.cleanup_dead_nodes().cleanups, 0, "already cleaned");
        // The restarted publisher can take over the service.
        let clouds = ctx.cloud_publisher(2000).unwrap();
        clouds
            .publish_from_fn(CloudHeader::default(), 10, |_| Point::default())
            .unwrap();
    }
    domain.assert_clean_then_sweep();
}

/// The iceoryx2 config shipped in deploy/ is one iceoryx2 accepts, and it
/// keeps the dead-node cleanup sepf relies on.
#[test]
fn shipped_iceoryx2_config_is_valid() {
    use iceoryx2::prelude::SemanticString;
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/iceoryx2/iceoryx2.toml"
    );
    let file = iceoryx2::prelude::FilePath::new(path.as_bytes()).unwrap();
    let config =
        iceoryx2::config::Config::from_file(&file).expect("deploy/iceoryx2/iceoryx2.toml parses");
    assert!(config.global.node.cleanup_dead_nodes_on_creation);
    assert!(config.global.service.cleanup_dead_nodes_on_open);
    assert_eq!(config.defaults.publish_subscribe.max_subscribers, 8);
}
