//! The `sepf-dynamics` binary over real iceoryx2 under a fresh domain: the
//! test plays the filter (publishes references) and the observers (reads
//! vehicle states and heartbeats).

use std::time::{Duration, Instant};

use sepf_msgs::{
    monotonic_ns, Heartbeat, HeartbeatState, TopicId, VehicleState, VelocityReference, NO_SEQ,
    STATE_FLAG_COLLIDED, STATE_FLAG_SIMULATED,
};
use sepf_node::testing::{poll, ServiceProcess, TestDomain};
use sepf_node::{NodeContext, Subscriber};

const BIN: &str = env!("CARGO_BIN_EXE_sepf-dynamics");
/// `builtin:head_on`: start (0, 0, 1.5), wall face at x = 16 spanning y ±20,
/// z 1.5 ± 10, so the gap to the wall is exactly `16 - x - r_u`.
const WALL_FACE_X: f64 = 16.0;
/// How old the test's fake clouds are when a reference is sent, ns.
const CLOUD_AGE_NS: u64 = 2_000_000;

fn r_u() -> f64 {
    let scenario = sepf_sim::resolve::load_scenario_arg("builtin:head_on").unwrap();
    f64::from(scenario.filter.r_u)
}

/// Drains `states`, returns them in order.
fn drain(states: &Subscriber<VehicleState>) -> Vec<VehicleState> {
    let mut out = Vec::new();
    states.for_each(|r| out.push(r.msg)).unwrap();
    out
}

fn assert_clearance_is_wall_gap(s: &VehicleState) {
    let expect = WALL_FACE_X - s.position[0] - r_u();
    assert!(
        (f64::from(s.clearance_m) - expect).abs() < 1e-3,
        "clearance {} at x = {}, expected {expect}",
        s.clearance_m,
        s.position[0]
    );
}

#[test]
fn follows_forward_references_brakes_when_they_stop_and_exits_cleanly() {
    let domain = TestDomain::new("dyn");
    let dir = tempfile::tempdir().unwrap();
    let traj = dir.path().join("trajectory.csv");
    let mut service = ServiceProcess::spawn(
        BIN,
        &[
            "--domain",
            &domain.name,
            "--id",
            "dyn",
            "--scenario",
            "builtin:head_on",
            "--trajectory",
            traj.to_str().unwrap(),
        ],
        &[("SEPF_STATS_DIR", dir.path().to_str().unwrap())],
    );

    let ctx = NodeContext::new(&domain.name, "test").unwrap();
    let references = ctx.publisher::<VelocityReference>().unwrap();
    let states = ctx.subscriber::<VehicleState>().unwrap();
    let beats = ctx.subscriber::<Heartbeat>().unwrap();

    // At rest at the start pose, no reference applied, ground truth set.
    let first = poll(Duration::from_secs(10), || {
        drain(&states).into_iter().next()
    })
    .unwrap_or_else(|| panic!("no vehicle/state; log:\n{}", service.log()));
    assert_eq!(first.position, [0.0, 0.0, 1.5]);
    assert_eq!(first.velocity_body, [0.0; 3]);
    assert_eq!(first.reference_seq, NO_SEQ);
    assert_eq!(first.flags & STATE_FLAG_SIMULATED, STATE_FLAG_SIMULATED);
    assert_eq!(first.flags & STATE_FLAG_COLLIDED, 0);
    assert_clearance_is_wall_gap(&first);

    // Forward at 1 m/s, 50 Hz, for 2.5 s.
    let mut published = 0u64;
    let mut seen: Vec<VehicleState> = Vec::new();
    let until = Instant::now() + Duration::from_millis(2500);
    while Instant::now() < until {
        let now = monotonic_ns();
        references
            .publish(VelocityReference {
                stamp_taken_ns: now,
                cloud_seq: published,
                cloud_stamp_taken_ns: now - CLOUD_AGE_NS,
                command_seq: NO_SEQ,
                state_seq: NO_SEQ,
                v_ref: [1.0, 0.0, 0.0],
                ..Default::default()
            })
            .unwrap();
        published += 1;
        std::thread::sleep(Duration::from_millis(20));
        seen.extend(drain(&states));
    }
    let moving = *seen.last().expect("states while moving");
    assert!(
        seen.windows(2)
            .all(|w| w[1].position[0] >= w[0].position[0]),
        "x never decreases"
    );
    assert!(
        seen.windows(2).all(|w| w[1].seq == w[0].seq + 1),
        "no state lost at 200 Hz into a buffer of 8 drained every 20 ms"
    );
    assert!(moving.position[0] > 1.0, "{:?}", moving.position);
    assert!(
        (moving.velocity_body[0] - 1.0).abs() < 0.05 && moving.velocity_body[1].abs() < 1e-3,
        "{:?}",
        moving.velocity_body
    );
    assert!(
        moving.reference_seq != NO_SEQ && moving.reference_seq + 3 >= published,
        "applies the newest reference: {} of {published}",
        moving.reference_seq
    );
    assert_clearance_is_wall_gap(&moving);
    let beat = poll(Duration::from_secs(2), || {
        let mut last = None;
        beats
            .for_each(|b| {
                if b.msg.process_id_str() == Some("dyn") {
                    last = Some(b.msg);
                }
            })
            .unwrap();
        last
    })
    .expect("heartbeats of dyn");
    assert_eq!(beat.state(), Ok(HeartbeatState::Ready));
    assert!(beat.received[TopicId::FilterReference.index()] > 0);

    // No more references: stale after 200 ms, brakes to rest.
    std::thread::sleep(Duration::from_millis(2500));
    let _ = drain(&states);
    let a = poll(Duration::from_secs(1), || drain(&states).pop()).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let b = poll(Duration::from_secs(1), || drain(&states).pop()).unwrap();
    let speed = glam::Vec3::from_array(b.velocity_body).length();
    assert!(speed < 0.02, "at rest: {speed} m/s");
    assert!(
        (b.position[0] - a.position[0]).abs() < 1e-3,
        "stopped: {:?} then {:?}",
        a.position,
        b.position
    );
    assert!(
        b.position[0] > moving.position[0],
        "braking takes some distance"
    );
    assert_eq!(b.reference_seq, NO_SEQ);
    assert_clearance_is_wall_gap(&b);
    service.wait_for_log("reference stale", Duration::from_secs(1));

    service.signal(libc::SIGTERM);
    let status = service.wait(Duration::from_secs(10));
    let log = service.log();
    assert_eq!(status.code(), Some(0), "log:\n{log}");
    assert!(log.contains("started: domain"), "startup line: {log}");

    let path = dir.path().join(format!("dyn.{}.json", service.pid()));
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("stats file {}: {e}; log:\n{log}", path.display())),
    )
    .unwrap();
    assert_eq!(stats["id"], "dyn");
    assert_eq!(stats["received"]["filter/reference"], published, "{stats}");
    assert_eq!(stats["lost"]["filter/reference"], 0);
    assert_eq!(stats["collisions"], 0);
    assert_eq!(stats["stale_transitions"], 1);
    let final_x = stats["final_position"][0].as_f64().unwrap();
    assert!(
        (final_x - b.position[0]).abs() < 0.01,
        "{final_x} vs {:?}",
        b.position
    );
    let min_clearance = stats["min_clearance_m"].as_f64().unwrap();
    assert!(
        (min_clearance - (WALL_FACE_X - final_x - r_u())).abs() < 0.01,
        "{min_clearance}"
    );
    assert!((stats["distance_m"].as_f64().unwrap() - final_x).abs() < 0.01);
    let e2e = &stats["end_to_end_us"];
    assert_eq!(e2e["count"], published);
    // Every fake cloud was taken 2 ms before its reference was sent.
    assert!(e2e["p50"].as_u64().unwrap() >= CLOUD_AGE_NS / 1000, "{e2e}");
    assert!(e2e["max"].as_u64().unwrap() >= e2e["p50"].as_u64().unwrap());
    let hop = &stats["filter_to_dynamics_us"];
    assert_eq!(hop["count"], published);
    assert!(
        hop["p50"].as_u64().unwrap() < e2e["p50"].as_u64().unwrap(),
        "{hop} {e2e}"
    );
    // How fast the 200 Hz timer ran on this machine is a measurement, not a
    // pass criterion (a loaded runner is slower). What must hold whatever
    // the load: one state per tick, one interval between each two ticks, a
    // measured rate reported.
    let ticks = stats["ticks"].as_u64().unwrap();
    assert!(ticks > 1, "{stats}");
    assert_eq!(stats["states_published"], ticks, "{stats}");
    assert_eq!(stats["tick_interval_us"]["count"], ticks - 1, "{stats}");
    let rate = stats["rate_hz_measured"].as_f64().unwrap();
    assert!(rate.is_finite() && rate > 0.0, "{stats}");

    // Trajectory: header, at most one row per 50 ms slot (20 Hz, on the
    // first tick at or after each slot's start), the same final position.
    let text = std::fs::read_to_string(&traj).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("t_s,x,y,z,vx,vy,vz,yaw,clearance_m,vref_x,vref_y,vref_z,status")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(stats["trajectory_rows"], rows.len());
    let times: Vec<f64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    // Two neighbours may be closer than 50 ms (a late tick, then an early
    // one), but one row per slot puts every second row more than a slot
    // later (t_s is printed to 0.1 ms).
    assert!(
        times.windows(3).all(|w| w[2] - w[0] > 0.05 - 2e-4),
        "two rows in one 50 ms slot: {times:?}"
    );
    assert!(rows.iter().any(|r| r[12] == "ok" && r[9] == "1.00000"));
    assert!(rows.iter().any(|r| r[12] == "stale"));
    let last_x: f64 = rows.last().unwrap()[1].parse().unwrap();
    assert!((last_x - final_x).abs() < 0.01);

    drop((references, states, beats, ctx));
    domain.assert_clean_then_sweep();
}

#[test]
fn bad_arguments_exit_with_status_2_and_name_the_culprit() {
    let cases: [(&[&str], &str); 4] = [
        (&["--scenario", "builtin:head_on"], "--domain"),
        (
            &["--domain", "sepft_x", "--scenario", "/nonexistent/s.toml"],
            "/nonexistent/s.toml",
        ),
        (
            &[
                "--domain",
                "sepft_x",
                "--scenario",
                "builtin:head_on",
                "--rate-hz",
                "50",
            ],
            "--rate-hz",
        ),
        (
            &["--domain", "bad.domain", "--scenario", "builtin:head_on"],
            "--domain",
        ),
    ];
    for (args, needle) in cases {
        let mut service = ServiceProcess::spawn(BIN, args, &[]);
        let status = service.wait(Duration::from_secs(10));
        let log = service.log();
        assert_eq!(status.code(), Some(2), "{args:?}: {log}");
        assert!(log.contains(needle), "{args:?} should name {needle}: {log}");
    }
}
