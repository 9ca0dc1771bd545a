//! The `sepf-sensor-sim` binary over real iceoryx2 under a fresh domain: the
//! test plays the dynamics (publishes vehicle states) and the filter
//! (receives clouds) and compares every cloud with a direct scan.

use std::path::Path;
use std::time::{Duration, Instant};

use glam::{EulerRot, Quat, Vec3};
use sepf_msgs::{monotonic_ns, VehicleState, FRAME_BODY_FLU};
use sepf_node::testing::{poll, ServiceProcess, TestDomain};
use sepf_node::{CloudSample, CloudSubscriber, NodeContext};
use sepf_sim::{Scenario, Sensor};

const BIN: &str = env!("CARGO_BIN_EXE_sepf-sensor-sim");

/// Obstacles all around the start pose, so both poses see many points; the
/// file's rate (10 Hz) is overridden on the command line.
const SCENARIO: &str = include_str!("fixtures/sensor_ipc.toml");

fn write_scenario(dir: &Path) -> (String, Scenario) {
    let path = dir.join("sensor_ipc.toml");
    std::fs::write(&path, SCENARIO).unwrap();
    let scenario = Scenario::load(&path).unwrap();
    (path.to_str().unwrap().to_owned(), scenario)
}

/// The scan the service should have sent from this pose.
fn direct_scan(scenario: &Scenario, position: Vec3, orientation: Quat) -> Vec<Vec3> {
    let mut sensor = Sensor::from_spec(&scenario.sensor).unwrap();
    let mut out = Vec::new();
    sensor.scan(&scenario.world, position, orientation, &mut out);
    out
}

fn assert_cloud_matches(cloud: &CloudSample, expect: &[Vec3]) {
    let h = cloud.header();
    assert_eq!(
        h.num_points as usize,
        cloud.points().len(),
        "num_points = slice length"
    );
    assert_eq!(h.frame, FRAME_BODY_FLU);
    assert_eq!(h.sensor_id, 0);
    assert!(h.stamp_published_ns >= h.stamp_taken_ns);
    assert_eq!(cloud.points().len(), expect.len(), "point count");
    for (i, (got, want)) in cloud.points().iter().zip(expect).enumerate() {
        assert!(
            got.to_vec3().abs_diff_eq(*want, 1e-5),
            "point {i}: {got:?} vs {want}"
        );
    }
}

/// Waits for a cloud that satisfies `pred`.
fn cloud_where(
    clouds: &CloudSubscriber,
    service: &ServiceProcess,
    pred: impl Fn(&CloudSample) -> bool,
) -> CloudSample {
    poll(Duration::from_secs(10), || {
        clouds.take_latest().unwrap().filter(|c| pred(c))
    })
    .unwrap_or_else(|| panic!("no matching cloud; log:\n{}", service.log()))
}

#[test]
fn clouds_match_a_direct_scan_of_the_start_pose_then_of_the_published_state() {
    let domain = TestDomain::new("sens");
    let dir = tempfile::tempdir().unwrap();
    let (file, scenario) = write_scenario(dir.path());
    let mut service = ServiceProcess::spawn(
        BIN,
        &[
            "--domain",
            &domain.name,
            "--id",
            "sensor",
            "--scenario",
            &file,
            "--rate-hz",
            "40",
        ],
        &[("SEPF_STATS_DIR", dir.path().to_str().unwrap())],
    );
    let ctx = NodeContext::new(&domain.name, "test").unwrap();
    let clouds = ctx.cloud_subscriber().unwrap();
    let states = ctx.publisher::<VehicleState>().unwrap();

    // Before any state: the scenario's start pose, stamped with scan time.
    let before = monotonic_ns();
    let first = cloud_where(&clouds, &service, |_| true);
    let start_q = Quat::from_rotation_z(30f32.to_radians());
    assert_cloud_matches(
        &first,
        &direct_scan(&scenario, scenario.vehicle.start, start_q),
    );
    assert!(
        first.points().len() > 50,
        "obstacles in view: {}",
        first.points().len()
    );
    assert!(first.header().stamp_taken_ns <= first.received_ns());
    service.wait_for_log("start pose", Duration::from_secs(1));
    drop(first);

    // A tilted, turned, moved vehicle: clouds from exactly that pose, stamped
    // with the state's time.
    let position = [1.0f64, -0.5, 1.2];
    let orientation = Quat::from_euler(EulerRot::ZYX, 0.7, 0.1, -0.05);
    let stamp = monotonic_ns();
    assert!(stamp > before);
    states
        .publish(VehicleState {
            stamp_taken_ns: stamp,
            position,
            orientation: orientation.to_array(),
            ..Default::default()
        })
        .unwrap();
    let cloud = cloud_where(&clouds, &service, |c| c.header().stamp_taken_ns == stamp);
    let pos32 = Vec3::new(position[0] as f32, position[1] as f32, position[2] as f32);
    let expect = direct_scan(&scenario, pos32, orientation);
    assert_ne!(
        expect.len(),
        direct_scan(&scenario, scenario.vehicle.start, start_q).len(),
        "the two poses see different clouds"
    );
    assert_cloud_matches(&cloud, &expect);
    let seq0 = cloud.header().seq;
    drop(cloud);

    // The clouds as they come (not how many fit in a second of wall clock):
    // ten more, each newer than the one before, all from the state's pose.
    let mut last_seq = seq0;
    let mut received = 0u32;
    let give_up = Instant::now() + Duration::from_secs(30);
    while received < 10 {
        assert!(Instant::now() < give_up, "{received} clouds in 30 s");
        if let Some(c) = clouds.take_latest().unwrap() {
            assert!(c.header().seq > last_seq);
            assert_eq!(c.header().stamp_taken_ns, stamp);
            assert_eq!(c.points().len(), expect.len());
            last_seq = c.header().seq;
            received += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }

    service.signal(libc::SIGTERM);
    let status = service.wait(Duration::from_secs(10));
    let log = service.log();
    assert_eq!(status.code(), Some(0), "log:\n{log}");
    assert!(log.contains("started: domain"), "{log}");
    let path = dir.path().join(format!("sensor.{}.json", service.pid()));
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("stats file {}: {e}; log:\n{log}", path.display())),
    )
    .unwrap();
    assert_eq!(stats["id"], "sensor");
    assert_eq!(stats["pid"], service.pid());
    assert_eq!(stats["received"]["vehicle/state"], 1);
    assert_eq!(stats["lost"]["vehicle/state"], 0);
    assert_eq!(stats["max_points"], 90 * 9);
    assert_eq!(stats["rate_hz"], 40.0);
    let published = stats["clouds_published"].as_u64().unwrap();
    assert!(published > last_seq, "{published} > last seq {last_seq}");
    assert_eq!(stats["scan_us"]["count"], published);
    assert!(stats["scans_from_start_pose"].as_u64().unwrap() >= 1);
    assert!(stats["points_per_cloud"]["max"].as_u64().unwrap() >= expect.len() as u64);
    assert_eq!(stats["points_truncated"], 0);
    // The measured rate is reported; how close it came to 40 Hz depends on
    // the machine's load, so it is not a pass criterion.
    let rate = stats["rate_hz_measured"].as_f64().unwrap();
    assert!(rate.is_finite() && rate > 0.0, "{stats}");

    drop((clouds, states, ctx));
    domain.assert_clean_then_sweep();
}

#[test]
fn max_points_cuts_clouds_and_bad_arguments_exit_2() {
    let domain = TestDomain::new("senscut");
    let dir = tempfile::tempdir().unwrap();
    let (file, scenario) = write_scenario(dir.path());
    let mut service = ServiceProcess::spawn(
        BIN,
        &[
            "--domain",
            &domain.name,
            "--scenario",
            &file,
            "--max-points",
            "50",
        ],
        &[],
    );
    let ctx = NodeContext::new(&domain.name, "test").unwrap();
    let clouds = ctx.cloud_subscriber().unwrap();
    let cloud = cloud_where(&clouds, &service, |_| true);
    let full = direct_scan(
        &scenario,
        scenario.vehicle.start,
        Quat::from_rotation_z(30f32.to_radians()),
    );
    assert!(full.len() > 50);
    assert_cloud_matches(&cloud, &full[..50]);
    drop(cloud);
    service.signal(libc::SIGINT);
    assert_eq!(
        service.wait(Duration::from_secs(10)).code(),
        Some(0),
        "{}",
        service.log()
    );
    assert!(
        service.log().contains("--max-points 50"),
        "{}",
        service.log()
    );
    drop((clouds, ctx));
    domain.assert_clean_then_sweep();

    for (args, needle) in [
        (vec!["--scenario", file.as_str()], "--domain"),
        (
            vec!["--domain", "d", "--scenario", "/nonexistent.toml"],
            "/nonexistent.toml",
        ),
        (
            vec!["--domain", "d", "--scenario", &file, "--rate-hz=0"],
            "--rate-hz",
        ),
    ] {
        let mut s = ServiceProcess::spawn(BIN, &args, &[]);
        assert_eq!(
            s.wait(Duration::from_secs(10)).code(),
            Some(2),
            "{args:?}: {}",
            s.log()
        );
        assert!(s.log().contains(needle), "{args:?}: {}", s.log());
    }
}
