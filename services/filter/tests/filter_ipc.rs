//! The real `sepf-filter` binary under a fresh iceoryx2 domain, fed by the
//! test (sensor, operator and dynamics in one peer). Timeouts are checked
//! functionally, with generous margins; nothing here measures performance.

mod common;

use std::collections::HashSet;
use std::time::Duration;

use common::{wall, FilterProcess, Got, Peer, TestDomain};
use glam::Vec3;
use sepf::{Filter, Params};
use sepf_msgs::{monotonic_ns, Point, ReferenceStatus, NO_SEQ, REFERENCE_FLAG_COMMAND_CLAMPED};

const READY: Duration = Duration::from_secs(10);
const MS: u64 = 1_000_000;

fn status(g: &Got) -> ReferenceStatus {
    g.r.status().expect("known status")
}

/// Stops the filter with SIGTERM, asserts exit 0, returns its stats.
fn stop(filter: &mut FilterProcess) -> serde_json::Value {
    let exit = filter.terminate();
    assert_eq!(exit.code(), Some(0), "{}", filter.stderr());
    filter.stats()
}

#[test]
fn brakes_before_a_wall_and_carries_the_cloud_then_exits_0_on_sigterm() {
    let domain = TestDomain::new("flt_wall");
    let mut peer = Peer::new(&domain);
    let mut filter = FilterProcess::spawn(&domain, "filter_a", &[]);
    peer.wait_ready(&mut filter, READY);
    let points = wall(1.5);
    let mut sent: HashSet<u64> = HashSet::new();
    peer.pump(Duration::from_millis(1500), |p, k| {
        p.state([1.0, 0.0, 0.0]);
        if k.is_multiple_of(2) {
            p.command([2.0, 0.0, 0.0], 0.0, true);
        }
        if k % 5 == 4 {
            sent.insert(p.cloud(&points));
        }
    });
    let ok: Vec<&Got> = peer
        .got
        .iter()
        .filter(|g| status(g) == ReferenceStatus::Ok)
        .collect();
    assert!(ok.len() >= 10, "references: {:?}", peer.got.len());
    let vs: Vec<Vec3> = points.iter().map(|p| p.to_vec3()).collect();
    let expected =
        Filter::new(Params::default())
            .unwrap()
            .step(&vs, Vec3::X, Vec3::new(2.0, 0.0, 0.0));
    for g in &ok {
        let r = &g.r;
        assert!(r.v_ref[0] <= 0.05, "brakes: {:?}", r.v_ref);
        for i in 0..3 {
            assert!((r.v_ref[i] - expected.v_ref[i]).abs() < 1e-4, "{r:?}");
        }
        assert!(sent.contains(&r.cloud_seq), "cloud seq {}", r.cloud_seq);
        assert!(r.cloud_stamp_taken_ns > 0);
        assert!(r.cloud_stamp_published_ns >= r.cloud_stamp_taken_ns);
        assert!(r.cloud_received_ns >= r.cloud_stamp_published_ns);
        assert!(r.stamp_taken_ns >= r.cloud_received_ns);
        assert!(r.stamp_published_ns >= r.stamp_taken_ns);
        assert!(g.at_ns >= r.stamp_published_ns);
        assert_ne!(r.command_seq, NO_SEQ);
        assert_ne!(r.state_seq, NO_SEQ);
        assert_eq!(r.points_used as usize, points.len());
        assert!((r.nearest_distance_m - 1.5).abs() < 1e-4);
        assert_eq!(r.v_in, [2.0, 0.0, 0.0]);
    }
    // Every cloud got its own reference (the peer sends at 20 Hz; the filter
    // is far faster, so latest-wins drops none here).
    let cloud_seqs: HashSet<u64> = ok.iter().map(|g| g.r.cloud_seq).collect();
    assert!(
        cloud_seqs.len() + 2 >= sent.len(),
        "{} of {}",
        cloud_seqs.len(),
        sent.len()
    );
    // Reference seqs are consecutive from 0: nothing lost on the way.
    for (i, g) in peer.got.iter().enumerate() {
        assert_eq!(g.r.seq, i as u64);
    }

    let stats = stop(&mut filter);
    assert_eq!(stats["id"], "filter_a");
    assert_eq!(stats["received"]["sensor/points"], sent.len() as u64);
    assert_eq!(stats["lost"]["sensor/points"], 0);
    assert!(stats["received"]["vehicle/state"].as_u64().unwrap() > 100);
    assert_eq!(
        stats["references_published"].as_u64().unwrap(),
        peer.got.len() as u64
    );
    assert_eq!(stats["statuses"]["ok"].as_u64().unwrap(), ok.len() as u64);
    assert!(stats["compute_us"]["p50"].as_f64().unwrap() > 0.0);
    assert!(
        stats["compute_us"]["max"].as_f64().unwrap()
            >= stats["compute_us"]["p99"].as_f64().unwrap()
    );
    let log = filter.stderr();
    assert!(log.contains("config"), "{log}");
    assert!(log.contains("status start -> no-cloud"), "{log}");
    drop(peer);
    domain.assert_clean_then_sweep();
}

#[test]
fn no_cloud_brakes_and_a_stopped_cloud_brakes_after_the_timeout() {
    let domain = TestDomain::new("flt_stale");
    let mut peer = Peer::new(&domain);
    let mut filter = FilterProcess::spawn(&domain, "filter_b", &["--cloud-timeout-ms", "300"]);
    peer.wait_ready(&mut filter, READY);
    let feed = |p: &Peer, k: u64| {
        p.state([0.0; 3]);
        if k.is_multiple_of(2) {
            p.command([1.0, 0.0, 0.0], 0.0, true);
        }
    };
    // No cloud yet: brake, NoCloud, and repeated while nothing changes.
    peer.pump(Duration::from_millis(700), feed);
    assert!(peer.got.len() >= 3, "start + refreshes: {}", peer.got.len());
    for g in &peer.got {
        assert_eq!(status(g), ReferenceStatus::NoCloud, "{:?}", g.r);
        assert_eq!(g.r.v_ref, [0.0; 3]);
        assert_eq!(g.r.cloud_seq, NO_SEQ);
        assert!(g.r.nearest_distance_m.is_nan());
    }
    // Clouds: fresh references.
    let far = wall(9.0);
    let mark = peer.got.len();
    let mut last_cloud = (0, 0);
    peer.pump(Duration::from_millis(600), |p, k| {
        feed(p, k);
        if k.is_multiple_of(3) {
            last_cloud = (p.cloud(&far), monotonic_ns());
        }
    });
    assert!(peer
        .since(mark)
        .iter()
        .any(|g| status(g) == ReferenceStatus::Ok && g.r.v_ref[0] > 0.5));
    // Clouds stop: a StaleCloud brake arrives on its own, then repeats.
    let mark = peer.got.len();
    peer.pump(Duration::from_millis(1500), feed);
    let stale: Vec<&Got> = peer
        .since(mark)
        .iter()
        .filter(|g| status(g) == ReferenceStatus::StaleCloud)
        .collect();
    assert!(stale.len() >= 3, "brake + refreshes: {}", stale.len());
    let first = stale[0];
    assert!(
        first.r.stamp_taken_ns - first.r.cloud_stamp_taken_ns > 300 * MS,
        "not before the timeout"
    );
    // Not late either, by the filter's own stamps rather than a wall-clock
    // margin: every reference made when its cloud was older than the
    // timeout is this brake.
    for g in peer.since(mark) {
        let age = g.r.stamp_taken_ns - g.r.cloud_stamp_taken_ns;
        if age > 300 * MS {
            assert_eq!(
                status(g),
                ReferenceStatus::StaleCloud,
                "age {age} ns: {:?}",
                g.r
            );
        }
    }
    for g in &stale {
        assert_eq!(g.r.v_ref, [0.0; 3]);
        assert_eq!(g.r.cloud_seq, last_cloud.0, "names the stale cloud");
    }
    // Nothing but StaleCloud after the first one.
    let after: Vec<_> = peer
        .since(mark)
        .iter()
        .skip_while(|g| status(g) != ReferenceStatus::StaleCloud)
        .map(status)
        .collect();
    assert!(
        after.iter().all(|s| *s == ReferenceStatus::StaleCloud),
        "{after:?}"
    );
    let stats = stop(&mut filter);
    assert!(stats["statuses"]["stale-cloud"].as_u64().unwrap() >= 3);
    assert!(stats["statuses"]["no-cloud"].as_u64().unwrap() >= 3);
    drop(peer);
    domain.assert_clean_then_sweep();
}

#[test]
fn a_stopped_or_released_command_is_treated_as_zero() {
    let domain = TestDomain::new("flt_cmd");
    let mut peer = Peer::new(&domain);
    let mut filter = FilterProcess::spawn(&domain, "filter_c", &["--command-timeout-ms", "300"]);
    peer.wait_ready(&mut filter, READY);
    let far = wall(9.0);
    let sensor = |p: &Peer, k: u64| {
        p.state([0.0; 3]);
        if k.is_multiple_of(3) {
            p.cloud(&far);
        }
    };
    let mut last_command_ns = 0;
    peer.pump(Duration::from_millis(800), |p, k| {
        sensor(p, k);
        if k.is_multiple_of(2) {
            p.command([1.0, 0.0, 0.0], 0.5, true);
            last_command_ns = monotonic_ns();
        }
    });
    let ok: Vec<&Got> = peer
        .got
        .iter()
        .filter(|g| status(g) == ReferenceStatus::Ok)
        .collect();
    assert!(ok.len() >= 5);
    assert!(ok
        .iter()
        .all(|g| g.r.v_in == [1.0, 0.0, 0.0] && g.r.yaw_rate == 0.5));
    // Commands stop.
    let mark = peer.got.len();
    peer.pump(Duration::from_millis(1000), sensor);
    let timed_out: Vec<&Got> = peer
        .since(mark)
        .iter()
        .skip_while(|g| status(g) == ReferenceStatus::Ok)
        .collect();
    assert!(timed_out.len() >= 5, "references on every cloud");
    let first = timed_out[0];
    assert!(first.r.stamp_taken_ns - last_command_ns > 300 * MS - 20 * MS);
    // Not late either, by the filter's own stamps rather than a wall-clock
    // margin: every reference made more than the timeout after the last
    // command (stamped just before `last_command_ns`) treats it as gone.
    for g in peer.since(mark) {
        if g.r.stamp_taken_ns > last_command_ns + 300 * MS {
            assert_eq!(status(g), ReferenceStatus::NoCommand, "{:?}", g.r);
        }
    }
    for g in &timed_out {
        assert_eq!(status(g), ReferenceStatus::NoCommand, "{:?}", g.r);
        assert_eq!(g.r.v_in, [0.0; 3]);
        assert_eq!(g.r.yaw_rate, 0.0);
        assert!(
            Vec3::from_array(g.r.v_ref).length() < 1e-3,
            "hover: {:?}",
            g.r.v_ref
        );
    }
    // Commands come back with the deadman released: still v_in = 0.
    let mark = peer.got.len();
    let mut released_seq = 0;
    peer.pump(Duration::from_millis(400), |p, k| {
        sensor(p, k);
        if k.is_multiple_of(2) {
            released_seq = p.command([1.0, 0.0, 0.0], 0.5, false);
        }
    });
    let later = peer.since(mark);
    assert!(!later.is_empty());
    for g in later {
        assert_eq!(status(g), ReferenceStatus::NoCommand);
        assert_eq!(g.r.v_in, [0.0; 3]);
    }
    assert_eq!(later.last().unwrap().r.command_seq, released_seq);
    let stats = stop(&mut filter);
    assert!(stats["statuses"]["no-command"].as_u64().unwrap() >= 5);
    drop(peer);
    domain.assert_clean_then_sweep();
}

#[test]
fn nonfinite_points_are_counted_and_long_clouds_truncated() {
    let domain = TestDomain::new("flt_pts");
    let mut peer = Peer::new(&domain);
    let mut filter = FilterProcess::spawn(&domain, "filter_d", &["--max-points", "500"]);
    peer.wait_ready(&mut filter, READY);
    let mut dirty: Vec<Point> = wall(3.0).into_iter().take(300).collect();
    dirty.extend([Point::new(f32::NAN, 0.0, 0.0); 7]);
    dirty.extend([Point::new(1.0, f32::INFINITY, 0.0); 3]);
    let long: Vec<Point> = wall(3.0).into_iter().take(800).collect();
    let mut dirty_seqs = Vec::new();
    let mut long_seqs = Vec::new();
    peer.pump(Duration::from_millis(800), |p, k| {
        p.state([0.0; 3]);
        if k.is_multiple_of(2) {
            p.command([0.5, 0.0, 0.0], 0.0, true);
        }
        if k % 5 == 2 {
            if k < 40 {
                dirty_seqs.push(p.cloud(&dirty));
            } else {
                long_seqs.push(p.cloud(&long));
            }
        }
    });
    let of = |seqs: &[u64]| -> Vec<VelocityRef> {
        peer.got
            .iter()
            .filter(|g| seqs.contains(&g.r.cloud_seq) && status(g) == ReferenceStatus::Ok)
            .map(|g| g.r)
            .collect()
    };
    type VelocityRef = sepf_msgs::VelocityReference;
    let d = of(&dirty_seqs);
    assert!(d.len() >= 3, "{d:?}");
    for r in &d {
        assert_eq!(r.skipped_nonfinite, 10, "{r:?}");
        assert_eq!(r.points_skipped, 10);
        assert_eq!(r.points_used, 300);
        assert_eq!(r.points_truncated, 0);
    }
    let l = of(&long_seqs);
    assert!(l.len() >= 3, "{l:?}");
    for r in &l {
        assert_eq!(r.points_truncated, 300, "{r:?}");
        assert_eq!(r.points_used + r.points_skipped, 500);
    }
    let stats = stop(&mut filter);
    let clouds_stepped_dirty = dirty_seqs.len() as u64;
    assert!(stats["points_nonfinite"].as_u64().unwrap() >= 10 * (clouds_stepped_dirty - 1));
    assert_eq!(stats["clouds_truncated"], long_seqs.len() as u64);
    assert!(stats["points_truncated"].as_u64().unwrap() >= 300 * l.len() as u64);
    let log = filter.stderr();
    assert!(log.contains("non-finite points skipped"), "{log}");
    assert!(log.contains("beyond --max-points 500"), "{log}");
    assert_eq!(
        log.matches("non-finite points skipped").count(),
        1,
        "logged once"
    );
    drop(peer);
    domain.assert_clean_then_sweep();
}

#[test]
fn a_fast_command_is_clamped_to_v_max_and_empty_clouds_are_valid() {
    let domain = TestDomain::new("flt_clamp");
    let mut peer = Peer::new(&domain);
    let mut filter = FilterProcess::spawn(&domain, "filter_e", &[]);
    peer.wait_ready(&mut filter, READY);
    let mut clouds = 0;
    peer.pump(Duration::from_millis(500), |p, k| {
        p.state([0.0; 3]);
        if k.is_multiple_of(2) {
            p.command([50.0, 0.0, 0.0], 0.0, true);
        }
        if k.is_multiple_of(5) {
            p.cloud(&[]);
            clouds += 1;
        }
    });
    let v_max = Params::default().v_max;
    let ok: Vec<&Got> = peer
        .got
        .iter()
        .filter(|g| status(g) == ReferenceStatus::Ok)
        .collect();
    assert!(ok.len() >= 5);
    for g in &ok {
        let r = &g.r;
        assert!(
            (Vec3::from_array(r.v_in).length() - v_max).abs() < 1e-5,
            "{r:?}"
        );
        assert!((r.v_ref[0] - v_max).abs() < 1e-5, "nothing in range: {r:?}");
        assert!(r.flags & REFERENCE_FLAG_COMMAND_CLAMPED != 0);
        assert_eq!(r.points_used, 0);
        assert!(r.nearest_distance_m.is_nan());
    }
    let stats = stop(&mut filter);
    assert_eq!(stats["empty_clouds"], clouds);
    drop(peer);
    domain.assert_clean_then_sweep();
}

#[test]
fn old_and_future_stamps_are_counted() {
    let domain = TestDomain::new("flt_stamps");
    let mut peer = Peer::new(&domain);
    let mut filter = FilterProcess::spawn(&domain, "filter_g", &[]);
    peer.wait_ready(&mut filter, READY);
    let points = wall(5.0);
    let mut old_seq = 0;
    let mut future_seq = 0;
    peer.pump(Duration::from_millis(400), |p, k| {
        p.state([0.0; 3]);
        p.command([0.5, 0.0, 0.0], 0.0, true);
        if k == 10 {
            old_seq = p.cloud_at(&points, monotonic_ns() - 2_000 * MS);
        }
        if k == 25 {
            future_seq = p.cloud_at(&points, monotonic_ns() + 5_000 * MS);
        }
    });
    let by_seq = |seq: u64| {
        peer.got
            .iter()
            .find(|g| g.r.cloud_seq == seq)
            .map(status)
            .expect("a reference for the cloud")
    };
    assert_eq!(by_seq(old_seq), ReferenceStatus::StaleCloud);
    assert_eq!(by_seq(future_seq), ReferenceStatus::Ok);
    let stats = stop(&mut filter);
    assert_eq!(stats["stale_stamps"]["sensor/points"], 1);
    assert_eq!(stats["future_stamps"]["sensor/points"], 1);
    drop(peer);
    domain.assert_clean_then_sweep();
}

fn run_bad(args: &[&str]) -> (Option<i32>, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sepf-filter"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_params_file_exits_2_naming_file_and_parameter() {
    let domain = TestDomain::new("flt_bad");
    let dir = tempfile::tempdir().unwrap();
    for (text, param) in [
        ("n = 1.5\n", "`n`"),
        ("r_s = 10.0\nnn = 3.0\n", "nn"),
        ("r_u = \"big\"\n", "`r_u`"),
    ] {
        let file = dir.path().join("bad_params.toml");
        std::fs::write(&file, text).unwrap();
        let file = file.to_str().unwrap();
        let (code, err) = run_bad(&["--domain", &domain.name, "--params", file]);
        assert_eq!(code, Some(2), "{err}");
        assert!(err.contains(file), "{err}");
        assert!(err.contains(param), "{err}");
    }
    let (code, err) = run_bad(&["--domain", &domain.name, "--scenario", "builtin:nope"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("nope"), "{err}");
    let (code, err) = run_bad(&["--domain", &domain.name, "--aggregate", "median"]);
    assert_eq!(code, Some(2), "{err}");
    let (code, err) = run_bad(&["--domain", "bad.domain"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("bad.domain"), "{err}");
    // Without --domain and SEPF_DOMAIN: a usage error.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sepf-filter"))
        .env_remove("SEPF_DOMAIN")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    domain.assert_clean_then_sweep();
}

#[test]
fn large_clouds_at_a_high_rate_are_stepped_in_place() {
    // 102 400 points (above the parallel crossover), one every 10 ms: the
    // filter holds the newest cloud while receiving the next (two borrowed
    // samples at most) and steps each one it gets.
    let domain = TestDomain::new("flt_big");
    let mut peer = Peer::new(&domain);
    let mut filter = FilterProcess::spawn(&domain, "filter_h", &[]);
    peer.wait_ready(&mut filter, READY);
    let points: Vec<Point> = (0..102_400)
        .map(|i| {
            Point::new(
                4.0 + (i % 7) as f32 * 0.01,
                (i % 320) as f32 * 0.01 - 1.6,
                (i / 320) as f32 * 0.01 - 1.6,
            )
        })
        .collect();
    // Until ten clouds are stepped (a loaded CI machine once stepped 2 in
    // the one second this test used to give), up to a deadline that only
    // a filter that stopped stepping reaches.
    let mut sent = 0;
    let ok_count = |got: &[Got]| {
        got.iter()
            .filter(|g| status(g) == ReferenceStatus::Ok)
            .count()
    };
    peer.pump_until(
        Duration::from_secs(30),
        |p, k| {
            p.state([0.5, 0.0, 0.0]);
            if k.is_multiple_of(2) {
                p.command([1.0, 0.0, 0.0], 0.0, true);
            }
            p.cloud(&points);
            sent += 1;
        },
        |got| ok_count(got) >= 10,
    );
    let ok: Vec<&Got> = peer
        .got
        .iter()
        .filter(|g| status(g) == ReferenceStatus::Ok)
        .collect();
    assert!(ok.len() >= 10, "{} of {sent} clouds", ok.len());
    for g in &ok {
        assert_eq!(g.r.points_used, 102_400);
        assert_eq!(g.r.points_truncated, 0);
    }
    let stats = stop(&mut filter);
    let received = stats["received"]["sensor/points"].as_u64().unwrap();
    let lost = stats["lost"]["sensor/points"].as_u64().unwrap();
    assert_eq!(
        received + lost,
        sent,
        "every cloud received or counted as lost"
    );
    drop(peer);
    domain.assert_clean_then_sweep();
}

/// A second sensor: its own node and `sensor/points` publisher, as a second
/// sensor process would have.
struct SensorPort {
    _ctx: sepf_node::NodeContext,
    clouds: sepf_node::CloudPublisher,
    id: u32,
}

impl SensorPort {
    fn new(domain: &TestDomain, name: &str, id: u32) -> Self {
        let ctx = sepf_node::NodeContext::new(&domain.name, name).unwrap();
        Self {
            clouds: ctx.cloud_publisher(4096).unwrap(),
            _ctx: ctx,
            id,
        }
    }

    fn cloud(&self, points: &[Point]) -> u64 {
        self.clouds
            .publish_from_slice(
                sepf_msgs::CloudHeader {
                    stamp_taken_ns: monotonic_ns(),
                    sensor_id: self.id,
                    ..Default::default()
                },
                points,
            )
            .unwrap()
    }
}

fn per_sensor(stats: &serde_json::Value, id: u32) -> &serde_json::Value {
    stats["sensors"]["per_sensor"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["id"] == id)
        .unwrap_or_else(|| panic!("sensor {id} in {stats}"))
}

#[test]
fn two_sensors_fly_on_their_union_and_a_silent_one_blocks_only_its_space() {
    use sepf_msgs::{
        REFERENCE_FLAG_SENSOR_MISSING, REFERENCE_FLAG_UNCOVERED, REFERENCE_FLAG_UNCOVERED_LIMITED,
    };
    let domain = TestDomain::new("flt_two");
    let mut peer = Peer::new(&domain);
    let front = SensorPort::new(&domain, "front", 1);
    let rear = SensorPort::new(&domain, "rear", 2);
    let mut filter = FilterProcess::spawn(
        &domain,
        "filter_two",
        &[
            "--sensor",
            "1,az=-90:90",
            "--sensor",
            "2,az=90:270",
            "--cloud-timeout-ms",
            "300",
            "--stray",
            "off",
        ],
    );
    peer.wait_ready(&mut filter, READY);
    let ahead = wall(8.0);
    let behind = wall(-8.0);
    let (mut sent_front, mut sent_rear) = (0u64, 0u64);
    // Both publish, back to back in the same tick: neither may wipe the
    // other's cloud.
    peer.pump(Duration::from_millis(1000), |p, k| {
        p.state([0.0; 3]);
        p.command([1.0, 0.0, 0.0], 0.0, true);
        if k % 5 == 0 {
            front.cloud(&ahead);
            rear.cloud(&behind);
            sent_front += 1;
            sent_rear += 1;
        }
    });
    let both: Vec<&Got> = peer
        .got
        .iter()
        .filter(|g| status(g) == ReferenceStatus::Ok)
        .skip(2)
        .collect();
    assert!(both.len() >= 5, "{:?}", peer.got.len());
    for g in &both {
        assert_eq!(
            g.r.points_used as usize,
            ahead.len() + behind.len(),
            "the union of both: {:?}",
            g.r
        );
        assert!(g.r.v_ref[0] > 0.5, "free ahead: {:?}", g.r.v_ref);
        assert_eq!(g.r.flags & REFERENCE_FLAG_UNCOVERED, 0);
    }
    // The front sensor goes silent: forward is blocked, the rest flies.
    let mark = peer.got.len();
    peer.pump(Duration::from_millis(1000), |p, k| {
        p.state([0.0; 3]);
        p.command([1.0, 0.0, 0.0], 0.0, true);
        if k % 5 == 0 {
            rear.cloud(&behind);
            sent_rear += 1;
        }
    });
    let missing: Vec<&Got> = peer
        .since(mark)
        .iter()
        .filter(|g| g.r.flags & REFERENCE_FLAG_SENSOR_MISSING != 0)
        .collect();
    assert!(missing.len() >= 3, "{:?}", peer.since(mark));
    for g in &missing {
        assert_eq!(status(g), ReferenceStatus::Ok, "not a brake: {:?}", g.r);
        assert!(
            g.r.stamp_taken_ns > g.r.cloud_stamp_taken_ns,
            "names the fresh cloud"
        );
        assert_eq!(g.r.points_used as usize, behind.len(), "the rear only");
        assert_eq!(g.r.v_ref, [0.0; 3], "forward is blocked: {:?}", g.r);
        assert_ne!(g.r.flags & REFERENCE_FLAG_UNCOVERED_LIMITED, 0);
    }
    // Backwards is still covered by the rear sensor.
    let mark = peer.got.len();
    peer.pump(Duration::from_millis(500), |p, k| {
        p.state([0.0; 3]);
        p.command([-1.0, 0.0, 0.0], 0.0, true);
        if k % 5 == 0 {
            rear.cloud(&behind);
            sent_rear += 1;
        }
    });
    let back: Vec<&Got> = peer
        .since(mark)
        .iter()
        .filter(|g| g.r.v_in == [-1.0, 0.0, 0.0])
        .collect();
    assert!(!back.is_empty());
    for g in &back {
        assert_eq!(status(g), ReferenceStatus::Ok);
        assert!(g.r.v_ref[0] < -0.5, "flies backwards: {:?}", g.r.v_ref);
        assert_eq!(g.r.flags & REFERENCE_FLAG_UNCOVERED, 0);
    }
    let stats = stop(&mut filter);
    let (f, r) = (per_sensor(&stats, 1), per_sensor(&stats, 2));
    assert_eq!(f["received"], sent_front, "{f}");
    assert_eq!(r["received"], sent_rear, "{r}");
    assert_eq!((f["lost"].as_u64(), r["lost"].as_u64()), (Some(0), Some(0)));
    assert_eq!(f["declared"], true);
    assert_eq!(
        stats["received"]["sensor/points"],
        sent_front + sent_rear,
        "the topic's count is the sensors' sum"
    );
    assert_eq!(stats["restarts"]["sensor/points"], 0);
    let log = filter.stderr();
    assert!(
        log.contains("declared sensors stale or missing: 0 -> 1"),
        "{log}"
    );
    drop((peer, front, rear));
    domain.assert_clean_then_sweep();
}

#[test]
fn an_undeclared_sensor_going_silent_brakes_the_whole_filter() {
    let domain = TestDomain::new("flt_undecl");
    let mut peer = Peer::new(&domain);
    let a = SensorPort::new(&domain, "sensor_a", 0);
    let b = SensorPort::new(&domain, "sensor_b", 5);
    let mut filter = FilterProcess::spawn(&domain, "filter_undecl", &["--cloud-timeout-ms", "300"]);
    peer.wait_ready(&mut filter, READY);
    let far = wall(9.0);
    let mut last_a = 0;
    peer.pump(Duration::from_millis(600), |p, k| {
        p.state([0.0; 3]);
        p.command([1.0, 0.0, 0.0], 0.0, true);
        if k % 5 == 0 {
            last_a = a.cloud(&far);
            b.cloud(&far);
        }
    });
    assert!(peer
        .got
        .iter()
        .any(|g| status(g) == ReferenceStatus::Ok && g.r.points_used as usize == 2 * far.len()));
    let mark = peer.got.len();
    peer.pump(Duration::from_millis(1000), |p, k| {
        p.state([0.0; 3]);
        p.command([1.0, 0.0, 0.0], 0.0, true);
        if k % 5 == 0 {
            b.cloud(&far);
        }
    });
    let stale: Vec<&Got> = peer
        .since(mark)
        .iter()
        .filter(|g| status(g) == ReferenceStatus::StaleCloud)
        .collect();
    assert!(stale.len() >= 3, "{:?}", peer.since(mark).len());
    for g in &stale {
        assert_eq!(g.r.v_ref, [0.0; 3]);
        assert_eq!(g.r.cloud_seq, last_a, "names sensor 0's stale cloud");
    }
    // Once stale, it stays a brake although sensor 5 keeps publishing.
    let after: Vec<_> = peer
        .since(mark)
        .iter()
        .skip_while(|g| status(g) != ReferenceStatus::StaleCloud)
        .map(status)
        .collect();
    assert!(
        after.iter().all(|s| *s == ReferenceStatus::StaleCloud),
        "{after:?}"
    );
    let stats = stop(&mut filter);
    assert_eq!(per_sensor(&stats, 0)["declared"], false);
    assert_eq!(per_sensor(&stats, 5)["lost"], 0);
    let log = filter.stderr();
    assert!(log.contains("sensor 5 first seen"), "{log}");
    drop((peer, a, b));
    domain.assert_clean_then_sweep();
}

/// The shared-memory cost of several sensors, measured on the files the
/// domain has in `/dev/shm`: each sensor publisher adds one data segment of
/// `3 * (1 + 2) + 0 + 1 = 10` clouds of its maximum length.
#[test]
fn shared_memory_grows_by_one_segment_per_sensor() {
    const POINTS: usize = 65_536;
    let domain = TestDomain::new("flt_shm");
    let shm_bytes = || -> u64 {
        sepf_node::domain_leftovers(&domain.name)
            .unwrap()
            .iter()
            .filter(|p| p.starts_with("/dev/shm"))
            .filter_map(|p| std::fs::metadata(p).ok())
            .filter(|m| m.is_file())
            .map(|m| m.len())
            .sum()
    };
    let ctx = sepf_node::NodeContext::new(&domain.name, "shm_probe").unwrap();
    let _subscriber = ctx.cloud_subscriber().unwrap();
    let base = shm_bytes();
    let mut sizes = Vec::new();
    let mut ports = Vec::new();
    for i in 0..3 {
        let node = sepf_node::NodeContext::new(&domain.name, &format!("shm_sensor_{i}")).unwrap();
        ports.push((node.cloud_publisher(POINTS).unwrap(), node));
        sizes.push(shm_bytes());
    }
    let cloud = (POINTS * std::mem::size_of::<Point>()) as f64;
    let steps: Vec<f64> = std::iter::once(base)
        .chain(sizes.iter().copied())
        .collect::<Vec<_>>()
        .windows(2)
        .map(|w| (w[1] - w[0]) as f64 / cloud)
        .collect();
    println!(
        "sensor/points /dev/shm: {base} B with the subscriber; per added {POINTS}-point sensor \
         publisher: {steps:.2?} clouds ({:.1?} MB)",
        steps.iter().map(|s| s * cloud / 1e6).collect::<Vec<_>>()
    );
    for s in &steps {
        assert!(
            (9.5..11.5).contains(s),
            "one segment of 10 clouds each: {steps:?}"
        );
    }
    drop(ports);
    drop(_subscriber);
    drop(ctx);
    domain.assert_clean_then_sweep();
}
