//! What the multi-sensor layer costs per cloud, beside the single-cloud
//! filter it wraps, measured in one run (medians of interleaved rounds, and
//! their ratios):
//!
//! - `single`: `FailSafeFilter::compute` on the cloud in place (today's
//!   lockstep path);
//! - `multi`: `MultiSensorFilter::receive` (copy into the sensor's slot) +
//!   `compute` (union, step), no body box, no debounce;
//! - `multi+stray`: the same with the default stray debounce;
//! - `two sensors`: the cloud split over two sensors (two receives, one
//!   union).
//!
//! `cargo run -p sepf-failsafe --example sensors_cost [POINTS] [ROUNDS]
//! [room|lidar|wall]` (the dev profile is optimised). `room` (the default)
//! is a room scan: a box 8 x 6 x 3 m around the vehicle, points on its
//! walls, floor and ceiling in no particular order. `lidar` is the same room
//! in a spinning lidar's order (32 rings, azimuth major: consecutive points
//! are neighbours). `wall` is a wall 4 m ahead scanned at 1 cm, 320 points
//! a row (a depth camera close up: the densest cloud the debounce meets).

use std::time::Instant;

use glam::Vec3;
use sepf::{Filter, Params};
use sepf_failsafe::filter::{CloudInfo, FailSafeFilter, Timed, Timeouts};
use sepf_failsafe::sensors::{MultiSensorFilter, SensorsConfig};
use sepf_failsafe::stray::StrayRule;
use sepf_msgs::{OperatorCommand, VehicleState, COMMAND_FLAG_VALID, FRAME_BODY_FLU};

fn room(n: usize) -> Vec<Vec3> {
    // Deterministic: a low-discrepancy walk over the six faces.
    let half = Vec3::new(4.0, 3.0, 1.5);
    (0..n)
        .map(|i| {
            let u = (i as f32 * 0.618_034) % 1.0;
            let v = (i as f32 * 0.414_213_5) % 1.0;
            let (a, b) = (u * 2.0 - 1.0, v * 2.0 - 1.0);
            match i % 6 {
                0 => Vec3::new(half.x, a * half.y, b * half.z),
                1 => Vec3::new(-half.x, a * half.y, b * half.z),
                2 => Vec3::new(a * half.x, half.y, b * half.z),
                3 => Vec3::new(a * half.x, -half.y, b * half.z),
                4 => Vec3::new(a * half.x, b * half.y, half.z),
                _ => Vec3::new(a * half.x, b * half.y, -half.z),
            }
        })
        .collect()
}

fn wall(n: usize) -> Vec<Vec3> {
    (0..n)
        .map(|i| {
            Vec3::new(
                4.0 + (i % 7) as f32 * 0.01,
                (i % 320) as f32 * 0.01 - 1.6,
                (i / 320) as f32 * 0.01 - 1.6,
            )
        })
        .collect()
}

/// The same room as `room`, as a spinning lidar at its centre returns it:
/// 32 rings over [-45, 45] deg, azimuth major, so consecutive points are
/// neighbours on the walls (the order real scans arrive in).
fn lidar(n: usize) -> Vec<Vec3> {
    const RINGS: usize = 32;
    let half = Vec3::new(4.0, 3.0, 1.5);
    let columns = n.div_ceil(RINGS);
    (0..n)
        .map(|i| {
            let az = (i / RINGS) as f32 / columns as f32 * std::f32::consts::TAU;
            let el = (-45.0 + 90.0 * (i % RINGS) as f32 / (RINGS - 1) as f32).to_radians();
            let ray = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            // The nearest face along the ray (the centre is inside).
            let t = (half / ray.abs()).min_element();
            ray * t
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let mut args = std::env::args().skip(1);
    let points: usize = args.next().map_or(300_000, |s| s.parse().expect("POINTS"));
    let rounds: usize = args.next().map_or(15, |s| s.parse().expect("ROUNDS"));
    let cloud = match args.next().as_deref() {
        None | Some("room") => room(points),
        Some("wall") => wall(points),
        Some("lidar") => lidar(points),
        Some(other) => panic!("scene {other}: expected room, lidar or wall"),
    };
    let now = 1_000_000_000;
    let state = Timed {
        msg: VehicleState {
            stamp_taken_ns: now,
            velocity_body: [0.5, 0.0, 0.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
            ..Default::default()
        },
        received_ns: now,
    };
    let command = Timed {
        msg: OperatorCommand {
            stamp_taken_ns: now,
            v_in: [1.0, 0.0, 0.0],
            flags: COMMAND_FLAG_VALID,
            ..Default::default()
        },
        received_ns: now,
    };
    let info = |seq: u64, len: usize| CloudInfo {
        seq,
        stamp_taken_ns: now,
        stamp_published_ns: now,
        received_ns: now,
        len,
        frame: FRAME_BODY_FLU,
    };
    let filter = Filter::new(Params::default()).unwrap();
    let mut single = FailSafeFilter::new(filter.clone(), Timeouts::default(), points);
    single.inputs.state = Some(state);
    single.inputs.command = Some(command);
    single.inputs.cloud = Some(info(0, points));
    let multi = |stray: Option<StrayRule>| {
        let config = SensorsConfig {
            stray,
            ..SensorsConfig::default()
        };
        let mut m =
            MultiSensorFilter::new(filter.clone(), Timeouts::default(), points, &config).unwrap();
        m.set_state(state);
        m.set_command(command);
        m
    };
    let mut plain = multi(None);
    let mut debounced = multi(Some(StrayRule::default()));
    let mut two = multi(None);
    let (first, second) = cloud.split_at(points / 2);
    let mut times: [Vec<f64>; 4] = Default::default();
    let mut check = 0.0f32;
    for round in 0..rounds as u64 {
        let t = Instant::now();
        check += single.compute(now, Some(&cloud)).reference.v_ref[0];
        times[0].push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        plain.receive(0, info(round, points), &cloud);
        check += plain.compute(now).computed.reference.v_ref[0];
        times[1].push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        debounced.receive(0, info(round, points), &cloud);
        check += debounced.compute(now).computed.reference.v_ref[0];
        times[2].push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        two.receive(0, info(round, first.len()), first);
        two.receive(1, info(round, second.len()), second);
        check += two.compute(now).computed.reference.v_ref[0];
        times[3].push(t.elapsed().as_secs_f64());
    }
    let m: Vec<f64> = times.into_iter().map(median).collect();
    let c = debounced.sensors()[0].counters;
    println!(
        "debounce: {} near points dropped, {} passed unchecked (over the capacity) in {rounds} clouds",
        c.stray_points, c.stray_unchecked
    );
    println!("{points} points, {rounds} interleaved rounds, medians (checksum {check:.3}):");
    for (name, t) in ["single", "multi", "multi+stray", "two sensors"]
        .iter()
        .zip(&m)
    {
        println!(
            "  {name:12} {:8.3} ms  {:5.2} ns/point  x{:.3} of single",
            t * 1e3,
            t * 1e9 / points as f64,
            t / m[0]
        );
    }
}
