//! The stray-return debounce measured with the simulator's real lidar
//! (`sepf_sim::Sensor` ray casting against a `sepf_sim::World`): a vehicle
//! flies at 1.5 m/s through the multi-sensor filter towards a 5 cm pole or
//! a 2 cm cable across its path, and through free space with spurious
//! returns injected. The figures (printed with `--nocapture`) are what the
//! defaults of `StrayRule` were chosen from (docs/specification.md,
//! "Several sensors, field of view, self and stray returns"):
//!
//! - the pole and the cable still stop the vehicle with the debounce on,
//!   with a clearance no worse than without it (to within a frame's travel);
//! - in free flight with strays the debounce keeps the commanded speed,
//!   where without it a near stray brakes the vehicle.
//!
//! The closed loop is a point mass on the simulated clock (velocity
//! follows `v_ref` at up to `a_max`), at the lidar's frame rate; no wall
//! clock anywhere.

use std::path::Path;

use glam::{Quat, Vec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sepf::{Filter, Params};
use sepf_failsafe::filter::{CloudInfo, Timed, Timeouts};
use sepf_failsafe::sensors::{MultiSensorFilter, SensorsConfig};
use sepf_failsafe::stray::StrayRule;
use sepf_msgs::{OperatorCommand, VehicleState, COMMAND_FLAG_VALID, FRAME_BODY_FLU};
use sepf_sim::world::ShapeKind;
use sepf_sim::{ObstacleSpec, Sensor, SensorSpec, World};

const V_CMD: f32 = 1.5;
const RATE_HZ: f32 = 20.0;
const ALTITUDE_M: f32 = 1.5;
const DURATION_S: f32 = 12.0;

/// The lidar: 360 x 16 rays over +-15 degrees, 30 m.
fn lidar_16() -> SensorSpec {
    SensorSpec {
        h_rays: 360,
        v_rays: 16,
        v_fov_deg: [-15.0, 15.0],
        range_m: 30.0,
        rate_hz: RATE_HZ,
        ..SensorSpec::lidar()
    }
}

/// The simulator's default lidar: 180 x 15 over +-45 degrees (rays 2 and
/// 6.4 degrees apart: a 5 cm pole is hit by one ray per ring), 10 m, with
/// 2 cm range noise.
fn lidar_sparse() -> SensorSpec {
    SensorSpec {
        rate_hz: RATE_HZ,
        noise_std_m: 0.02,
        ..SensorSpec::lidar()
    }
}

fn cylinder(center: [f32; 3], radius: f32, half_height: f32, rotation_deg: [f32; 3]) -> World {
    let spec = ObstacleSpec {
        shape: ShapeKind::Cylinder,
        center,
        half_extents: None,
        radius: Some(radius),
        half_height: Some(half_height),
        rotation_deg,
        file: None,
        scale: None,
    };
    World::from_specs(&[spec], Path::new(".")).unwrap()
}

/// A 5 cm pole, 4 m tall, 6 m ahead on the path.
fn pole() -> World {
    cylinder([6.0, 0.0, 2.0], 0.025, 2.0, [0.0; 3])
}

/// A 2 cm cable across the path (along y), 6 m ahead, `dz` above the
/// vehicle centre (inside the vehicle sphere's sweep for `|dz| < r_u`).
fn cable(dz: f32) -> World {
    cylinder([6.0, 0.0, ALTITUDE_M + dz], 0.01, 10.0, [90.0, 0.0, 0.0])
}

/// Spurious returns per frame: `rate` points uniform in the lidar's range
/// ball, and every `near_every`-th frame one point in the corridor ahead
/// (0.9-2.5 m, within 0.3 m of the path), the worst place for a stray.
#[derive(Debug, Clone, Copy)]
struct Strays {
    rate: u32,
    near_every: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Flight {
    min_clearance_m: f32,
    collided: bool,
    distance_m: f32,
    min_speed_cruise: f32,
    /// Frames (from 2 s on) whose reference asked for less than half the
    /// commanded speed: the filter braking.
    brake_frames: u32,
    dropped: u64,
}

fn fly(
    lidar: &SensorSpec,
    world: &World,
    stray: Option<StrayRule>,
    strays: Option<Strays>,
    seed: u64,
) -> Flight {
    let params = Params::default();
    let config = SensorsConfig {
        stray,
        ..SensorsConfig::default()
    };
    let mut filter = MultiSensorFilter::new(
        Filter::new(params).unwrap(),
        Timeouts::default(),
        1 << 20,
        &config,
    )
    .unwrap();
    let mut sensor = Sensor::from_spec(lidar).unwrap();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut cloud = Vec::new();
    let dt = 1.0 / RATE_HZ;
    let frame_ns = (1e9 / RATE_HZ) as u64;
    let mut position = Vec3::new(0.0, 0.0, ALTITUDE_M);
    let mut velocity = Vec3::ZERO;
    let mut out = Flight {
        min_clearance_m: f32::INFINITY,
        min_speed_cruise: f32::INFINITY,
        ..Flight::default()
    };
    let frames = (DURATION_S * RATE_HZ) as u64;
    for k in 0..frames {
        let now_ns = 1_000_000_000 + k * frame_ns;
        sensor.scan(world, position, Quat::IDENTITY, &mut cloud);
        if let Some(s) = strays {
            for _ in 0..s.rate {
                let d = Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                if d.length() <= 1.0 && d.length() > 1e-3 {
                    cloud.push(d * 30.0);
                }
            }
            if s.near_every > 0 && k % s.near_every == 0 {
                cloud.push(Vec3::new(
                    rng.random_range(0.9..2.5),
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.3..0.3),
                ));
            }
        }
        filter.set_state(Timed {
            msg: VehicleState {
                seq: k,
                stamp_taken_ns: now_ns,
                velocity_body: velocity.to_array(),
                orientation: [0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            },
            received_ns: now_ns,
        });
        filter.set_command(Timed {
            msg: OperatorCommand {
                seq: k,
                stamp_taken_ns: now_ns,
                v_in: [V_CMD, 0.0, 0.0],
                flags: COMMAND_FLAG_VALID,
                ..Default::default()
            },
            received_ns: now_ns,
        });
        let info = CloudInfo {
            seq: k,
            stamp_taken_ns: now_ns,
            stamp_published_ns: now_ns,
            received_ns: now_ns,
            len: cloud.len(),
            frame: FRAME_BODY_FLU,
        };
        filter.receive(0, info, &cloud);
        let v_ref = Vec3::from_array(filter.compute(now_ns).computed.reference.v_ref);
        // The point mass follows v_ref at up to a_max over the frame, in
        // ten sub-steps.
        for _ in 0..10 {
            let h = dt / 10.0;
            velocity += (v_ref - velocity).clamp_length_max(params.a_max * h);
            position += velocity * h;
            let c = world.clearance(position, params.r_u);
            out.min_clearance_m = out.min_clearance_m.min(c);
            out.collided |= c <= 0.0;
        }
        // Cruise: from 2 s on (1.5 m/s is reached after 1.5 s at a_max).
        if k as f32 * dt >= 2.0 {
            out.min_speed_cruise = out.min_speed_cruise.min(velocity.length());
            if v_ref.length() < 0.5 * V_CMD {
                out.brake_frames += 1;
            }
        }
    }
    out.distance_m = position.x;
    out.dropped = filter.sensors()[0].counters.stray_points;
    out
}

fn rules() -> [(&'static str, Option<StrayRule>); 4] {
    let d = StrayRule::default();
    [
        ("off", None),
        (
            "wide 0.15+0.1r",
            Some(StrayRule {
                radius_m: 0.15,
                radius_per_m: 0.1,
                ..d
            }),
        ),
        ("default 0.1+0.05r", Some(d)),
        (
            "tight 0.05+0.03r",
            Some(StrayRule {
                radius_m: 0.05,
                radius_per_m: 0.03,
                ..d
            }),
        ),
    ]
}

#[test]
fn thin_obstacles_still_stop_the_vehicle_and_strays_do_not() {
    let (dense, sparse) = (lidar_16(), lidar_sparse());
    let worlds = [
        ("pole 5 cm", &dense, pole()),
        ("cable 2 cm, 0.2 m up", &dense, cable(0.2)),
        ("cable 2 cm, 0.4 m up", &dense, cable(0.4)),
        ("cable 2 cm, 0.3 m down", &dense, cable(-0.3)),
        ("cable 2 cm, at sensor height", &dense, cable(0.0)),
        ("pole 5 cm, sparse lidar", &sparse, pole()),
        ("cable 2 cm, 0.2 m up, sparse lidar", &sparse, cable(0.2)),
        ("cable 2 cm, 0.3 m down, sparse lidar", &sparse, cable(-0.3)),
    ];
    println!("obstacle | rule | collided | min clearance m | stopped at x m | strays dropped");
    for (name, lidar, world) in &worlds {
        let mut by_rule = Vec::new();
        for (rule_name, rule) in rules() {
            let f = fly(lidar, world, rule, None, 1);
            println!(
                "{name} | {rule_name} | {} | {:.3} | {:.2} | {}",
                f.collided, f.min_clearance_m, f.distance_m, f.dropped
            );
            by_rule.push(f);
        }
        let (off, default) = (by_rule[0], by_rule[2]);
        // Between the +-1 deg rings a cable at the sensor's own height is
        // hit only within about 1 m: too late with or without the debounce
        // (a limit of that lidar, in docs/specification.md). Every cable the
        // lidar does hit in time must still keep the vehicle off it.
        if !off.collided {
            assert!(
                !default.collided,
                "{name}: debounce lets it through: {default:?}"
            );
        }
        // No worse than without the debounce by more than one frame's travel.
        assert!(
            default.min_clearance_m >= off.min_clearance_m - V_CMD / RATE_HZ,
            "{name}: {default:?} vs {off:?}"
        );
    }

    let free = World::new(Vec::new());
    println!(
        "strays | rule | braking frames of {} | min speed from 2 s on, m/s | distance in \
         {DURATION_S} s m | dropped",
        ((DURATION_S - 2.0) * RATE_HZ) as u32
    );
    for strays in [
        Strays {
            rate: 10,
            near_every: 0,
        },
        Strays {
            rate: 10,
            near_every: 5,
        },
        Strays {
            rate: 1,
            near_every: 1,
        },
    ] {
        let mut by_rule = Vec::new();
        for (rule_name, rule) in rules() {
            let f = fly(&dense, &free, rule, Some(strays), 7);
            println!(
                "{} per frame, near every {} | {rule_name} | {} | {:.3} | {:.2} | {}",
                strays.rate,
                strays.near_every,
                f.brake_frames,
                f.min_speed_cruise,
                f.distance_m,
                f.dropped
            );
            by_rule.push(f);
        }
        let (off, default) = (by_rule[0], by_rule[2]);
        if strays.near_every >= 5 {
            // Lone strays: the debounce drops every one.
            assert_eq!(default.brake_frames, 0, "{strays:?}: {default:?}");
            assert!(
                default.min_speed_cruise > 0.9 * V_CMD,
                "{strays:?}: strays still slow the vehicle: {default:?}"
            );
        }
        if strays.near_every > 0 {
            assert!(
                off.brake_frames > 0,
                "{strays:?}: without the debounce a near stray should brake (else this \
                 measures nothing): {off:?}"
            );
        }
    }
}
