//! The lockstep runner brakes by the stack's own fail-safe rules
//! (`sepf_failsafe`): no cloud yet → `NoCloud`, a cloud older than the
//! timeout → `StaleCloud`, both `v_ref = 0`, and braking references repeated
//! every refresh period, exactly as the filter service publishes them.

use std::path::Path;

use glam::Vec3;
use sepf_failsafe::filter::Timeouts;
use sepf_sim::{simulate, RunOptions, Scenario};

/// Free space, 1 m/s forward commanded from 0 s, a 10 Hz sensor.
fn free_flight() -> Scenario {
    let text = include_str!("fixtures/free_flight.toml");
    Scenario::from_toml_str(text, "free_flight.toml", Path::new(".")).unwrap()
}

fn outage(from: f64, to: f64) -> RunOptions {
    RunOptions {
        sensor_outage_s: Some((from, to)),
        ..Default::default()
    }
}

#[test]
fn no_cloud_yet_holds_the_vehicle_at_rest() {
    let s = free_flight();
    let run = simulate(&s, &outage(0.0, 1.0));
    // Before the first cloud every reference brakes although the pilot asks
    // for 1 m/s, and the vehicle has not moved.
    let before: Vec<_> = run.trajectory.iter().filter(|x| x.t < 1.0).collect();
    assert!(!before.is_empty());
    for x in &before {
        assert_eq!(x.v_in, Vec3::X, "t {}", x.t);
        assert_eq!(x.v_ref, Vec3::ZERO, "t {}: NoCloud brakes", x.t);
        assert_eq!(x.position, s.vehicle.start, "t {}", x.t);
        assert_eq!(x.points, 0);
    }
    // Braking references repeat every refresh period (half the shortest
    // timeout) while nothing else changes; the filter wakes at the scan
    // instants (every 0.1 s), so at the first one a period after the last:
    // 0, 0.3, 0.6, 0.9 s.
    let refresh = Timeouts::default().refresh_period().as_secs_f64();
    let gap = (refresh / 0.1).ceil() * 0.1;
    let times: Vec<f64> = before.iter().map(|x| x.t).collect();
    assert_eq!(times.len(), 4, "{times:?}");
    for (k, t) in times.iter().enumerate() {
        assert!((t - k as f64 * gap).abs() < 1e-6, "{times:?}");
    }
    // From the first cloud on it flies.
    let first = run.trajectory.iter().find(|x| x.t >= 1.0).unwrap();
    assert_eq!(first.v_ref, Vec3::X);
    assert!(run.metrics.final_position.x > s.vehicle.start.x + 2.0);
}

#[test]
fn a_stale_cloud_brakes_the_vehicle_until_clouds_return() {
    let s = free_flight();
    let base = simulate(&s, &RunOptions::default());
    let run = simulate(&s, &outage(1.0, 2.5));
    let timeout = Timeouts::default().cloud.as_secs_f64();
    // The last cloud before the outage was taken at 0.9 s: it goes stale
    // after the cloud timeout, and the filter publishes brakes from then on.
    let stale_from = 0.9 + timeout;
    let braking: Vec<_> = run
        .trajectory
        .iter()
        .filter(|x| x.t > 1.0 && x.t < 2.5)
        .collect();
    assert!(!braking.is_empty());
    for x in &braking {
        assert!(
            x.t >= stale_from - 1e-9,
            "no reference due before {stale_from}: {}",
            x.t
        );
        assert_eq!(x.v_ref, Vec3::ZERO, "t {}: StaleCloud brakes", x.t);
    }
    // The vehicle came to rest during the outage and flew on after it.
    let at_rest = run
        .trajectory
        .iter()
        .find(|x| x.t >= 2.4)
        .expect("a sample after the outage");
    assert!(at_rest.velocity.length() < 0.05, "{}", at_rest.velocity);
    assert!(run.metrics.final_position.x < base.metrics.final_position.x - 0.5);
    let after = run.trajectory.iter().find(|x| x.t >= 2.5).unwrap();
    assert_eq!(after.v_ref, Vec3::X);
}
