//! Sensors: points on surfaces, in the body frame, range limits, mounts,
//! noise and dropout determinism and statistics, depth camera geometry.

use std::path::Path;

use glam::{Quat, Vec3};
use proptest::prelude::*;
use sepf_sim::sensor::{Sensor, SensorKind, SensorSpec};
use sepf_sim::world::{ObstacleSpec, ShapeKind, World};

fn boxed(center: [f32; 3], he: [f32; 3], rpy: [f32; 3]) -> ObstacleSpec {
    ObstacleSpec {
        shape: ShapeKind::Box,
        center,
        half_extents: Some(he),
        radius: None,
        half_height: None,
        rotation_deg: rpy,
        file: None,
        scale: None,
    }
}

fn ball(center: [f32; 3], r: f32) -> ObstacleSpec {
    ObstacleSpec {
        shape: ShapeKind::Ball,
        half_extents: None,
        radius: Some(r),
        ..boxed(center, [1.0; 3], [0.0; 3])
    }
}

fn world_of(specs: &[ObstacleSpec]) -> World {
    World::from_specs(specs, Path::new(".")).unwrap()
}

/// A wall whose near face is the plane x = 6 (world), large in y and z.
fn wall_at_6() -> World {
    world_of(&[boxed([6.1, 0.0, 0.0], [0.1, 50.0, 50.0], [0.0; 3])])
}

fn yaw(deg: f32) -> Quat {
    Quat::from_rotation_z(deg.to_radians())
}

fn scan(spec: &SensorSpec, world: &World, pos: Vec3, q: Quat) -> Vec<Vec3> {
    let mut s = Sensor::from_spec(spec).unwrap();
    let mut out = Vec::new();
    s.scan(world, pos, q, &mut out);
    out
}

#[test]
fn wall_ahead_is_at_body_x6_at_yaw0_and_body_y_minus6_at_yaw90() {
    let w = wall_at_6();
    let spec = SensorSpec::lidar();
    let pts = scan(&spec, &w, Vec3::ZERO, Quat::IDENTITY);
    assert!(pts.len() > 100, "{}", pts.len());
    for p in &pts {
        assert!((p.x - 6.0).abs() < 1e-4, "{p}");
        assert!(p.length() <= spec.range_m + 1e-4);
    }
    let pts = scan(&spec, &w, Vec3::ZERO, yaw(90.0));
    assert!(pts.len() > 100);
    for p in &pts {
        assert!((p.y + 6.0).abs() < 1e-4, "{p}");
    }
    // Facing away (the lidar sees all around): the wall is behind, body x = -6.
    let pts = scan(&spec, &w, Vec3::ZERO, yaw(180.0));
    assert!(pts.len() > 100);
    assert!(pts.iter().all(|p| (p.x + 6.0).abs() < 1e-4));
}

#[test]
fn range_limit_drops_far_hits() {
    let w = wall_at_6();
    let mut spec = SensorSpec::lidar();
    spec.range_m = 5.9;
    assert!(scan(&spec, &w, Vec3::ZERO, Quat::IDENTITY).is_empty());
    spec.range_m = 6.5;
    let pts = scan(&spec, &w, Vec3::ZERO, Quat::IDENTITY);
    assert!(!pts.is_empty());
    // Only rays within acos(6 / 6.5) of +x reach the wall.
    let cone = (6.0f32 / 6.5).acos();
    for p in &pts {
        assert!(p.length() <= 6.5 + 1e-4);
        assert!(p.normalize().dot(Vec3::X) >= cone.cos() - 1e-4);
    }
    // Exactly the rays whose wall distance is within range hit.
    let s = Sensor::from_spec(&spec).unwrap();
    let expected = s
        .ray_directions()
        .iter()
        .filter(|d| d.x > 0.0 && 6.0 / d.x < 6.5)
        .count();
    assert_eq!(pts.len(), expected);
}

/// The yaw of the vehicle rotates the body-frame points by -yaw: with a yaw
/// that is a whole number of azimuth steps, ray (ring, i) at yaw ψ sees what
/// ray (ring, i + k) saw at yaw 0, rotated by -ψ.
#[test]
fn points_rotate_by_minus_yaw() {
    let w = world_of(&[
        boxed([4.0, 1.0, 0.0], [0.5, 0.3, 2.0], [0.0, 0.0, 20.0]),
        ball([-2.0, 3.0, 0.5], 0.7),
        boxed([0.0, -5.0, 0.0], [8.0, 0.2, 3.0], [0.0; 3]),
    ]);
    let spec = SensorSpec::lidar(); // 180 rays: 2° steps
    let pos = Vec3::new(0.3, -0.2, 0.1);
    let mut s = Sensor::from_spec(&spec).unwrap();
    let (mut r0, mut r1) = (Vec::new(), Vec::new());
    s.scan_ranges(&w, pos, Quat::IDENTITY, &mut r0);
    let psi = 90.0;
    let k = 45usize;
    s.scan_ranges(&w, pos, yaw(psi), &mut r1);
    let h = spec.h_rays as usize;
    let dirs = s.ray_directions().to_vec();
    let mut compared = 0;
    for ring in 0..spec.v_rays as usize {
        for i in 0..h {
            let a = r1[ring * h + i];
            let j = ring * h + (i + k) % h;
            let b = r0[j];
            assert_eq!(a.is_nan(), b.is_nan(), "ring {ring} ray {i}");
            if a.is_nan() {
                continue;
            }
            assert!((a - b).abs() < 1e-3, "ring {ring} ray {i}: {a} vs {b}");
            // The point itself: body point at yaw ψ = Rz(-ψ) · body point at yaw 0.
            let p1 = dirs[ring * h + i] * a;
            let p0 = dirs[j] * b;
            assert!((p1 - yaw(-psi) * p0).length() < 2e-3, "{p1} vs {p0}");
            compared += 1;
        }
    }
    assert!(compared > 200, "{compared}");
}

/// Scans the test world from `pos` with attitude `rpy` (degrees) and a
/// lidar mounted at `[mount.0, 0.1, 0.05]` with pitch `mount.1` and yaw
/// `mount.2`; every point, taken back to the world, must lie on a surface.
fn lidar_points_on_surfaces(
    pos: (f32, f32, f32),
    rpy: (f32, f32, f32),
    mount: (f32, f32, f32),
) -> Result<(), TestCaseError> {
    let w = world_of(&[
        boxed([4.0, 1.0, 0.0], [0.5, 0.3, 2.0], [10.0, 0.0, 20.0]),
        ball([-2.0, 3.0, 0.5], 0.7),
        boxed([0.0, -5.0, 0.0], [8.0, 0.2, 3.0], [0.0; 3]),
        ObstacleSpec {
            shape: ShapeKind::Cylinder,
            half_extents: None,
            radius: Some(0.4),
            half_height: Some(3.0),
            ..boxed([-3.0, -1.0, 0.0], [1.0; 3], [0.0, 15.0, 0.0])
        },
        boxed([0.0, 0.0, -3.0], [20.0, 20.0, 0.1], [0.0; 3]),
    ]);
    let spec = SensorSpec {
        h_rays: 90,
        v_rays: 9,
        mount_offset: [mount.0, 0.1, 0.05],
        mount_rpy_deg: [0.0, mount.1, mount.2],
        ..SensorSpec::lidar()
    };
    let position = Vec3::new(pos.0, pos.1, pos.2);
    let q = sepf_sim::world::rotation_from_rpy_deg([rpy.0, rpy.1, rpy.2]);
    let pts = scan(&spec, &w, position, q);
    prop_assert!(pts.len() > 100);
    let origin_body = Vec3::from_array(spec.mount_offset);
    for p in &pts {
        let world_p = position + q * *p;
        prop_assert!(
            w.clearance(world_p, 0.0).abs() < 1e-3,
            "{} off surface by {}",
            world_p,
            w.clearance(world_p, 0.0)
        );
        prop_assert!((*p - origin_body).length() <= spec.range_m + 1e-3);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Every lidar point, taken back to the world with the vehicle pose,
    /// lies on an obstacle surface, whatever the pose and mount.
    #[test]
    fn lidar_points_lie_on_surfaces(
        pos in (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0),
        rpy in (-30.0f32..30.0, -30.0f32..30.0, -180.0f32..180.0),
        mount in (-0.3f32..0.3, -20.0f32..20.0, -180.0f32..180.0),
    ) {
        lidar_points_on_surfaces(pos, rpy, mount)?;
    }
}

/// The case CI's run of the proptest above found: a ray by the rim of the
/// tilted cylinder's top cap, where parry's GJK ray cast stopped 2.4 mm
/// above the cap (the simulator now casts cylinders exactly).
#[test]
fn lidar_points_by_a_cylinder_rim_lie_on_its_surface() {
    lidar_points_on_surfaces(
        (0.998_989_3, -0.638_738_6, 0.668_812_2),
        (21.118_711, -1.645_184, 72.037_48),
        (0.252_946_44, -16.973_442, 34.149_96),
    )
    .unwrap();
}

/// The mount offset moves the ray origin; the mount rotation turns the
/// rays, but the output stays in the body frame.
#[test]
fn mount_transform_is_applied() {
    let w = wall_at_6();
    let spec = SensorSpec {
        mount_offset: [0.5, 0.2, 0.3],
        mount_rpy_deg: [0.0, 0.0, 90.0],
        ..SensorSpec::lidar()
    };
    let pts = scan(&spec, &w, Vec3::ZERO, Quat::IDENTITY);
    assert!(pts.len() > 100);
    for p in &pts {
        assert!((p.x - 6.0).abs() < 1e-4, "{p}");
    }
    // The sensor's azimuth-0 ray of the middle ring looks along body +y with
    // the yaw-90 mount; a ball there is seen 3 - 0.5 - 0.2 = 2.3 m away.
    let w = world_of(&[ball([0.5, 3.0, 0.3], 0.5)]);
    let spec = SensorSpec {
        v_rays: 1,
        v_fov_deg: [0.0, 0.0],
        ..spec
    };
    let mut s = Sensor::from_spec(&spec).unwrap();
    let mut ranges = Vec::new();
    s.scan_ranges(&w, Vec3::ZERO, Quat::IDENTITY, &mut ranges);
    assert!((ranges[0] - 2.3).abs() < 1e-4, "{}", ranges[0]);
    assert!(ranges[90].is_nan());
    // Vehicle translated and yawed: the same body-frame answer.
    let q = yaw(-90.0);
    let w2 = world_of(&[ball([3.0 + 0.3, -0.5 + 1.0, 2.3], 0.5)]);
    let mut s = Sensor::from_spec(&spec).unwrap();
    s.scan_ranges(&w2, Vec3::new(0.3, 1.0, 2.0), q, &mut ranges);
    assert!((ranges[0] - 2.3).abs() < 1e-4, "{}", ranges[0]);
}

fn noisy(seed: u64, noise: f32, dropout: f32) -> SensorSpec {
    SensorSpec {
        noise_std_m: noise,
        dropout,
        seed,
        ..SensorSpec::lidar()
    }
}

#[test]
fn same_seed_same_cloud_other_seed_other_cloud() {
    let w = wall_at_6();
    let a = scan(&noisy(7, 0.05, 0.1), &w, Vec3::ZERO, Quat::IDENTITY);
    let b = scan(&noisy(7, 0.05, 0.1), &w, Vec3::ZERO, Quat::IDENTITY);
    let c = scan(&noisy(8, 0.05, 0.1), &w, Vec3::ZERO, Quat::IDENTITY);
    assert_eq!(a, b);
    assert_ne!(a, c);
    // The RNG advances: the next scan of one sensor differs from its first,
    // and reseeding replays it.
    let mut s = Sensor::from_spec(&noisy(7, 0.05, 0.1)).unwrap();
    let (mut first, mut second) = (Vec::new(), Vec::new());
    s.scan(&w, Vec3::ZERO, Quat::IDENTITY, &mut first);
    s.scan(&w, Vec3::ZERO, Quat::IDENTITY, &mut second);
    assert_eq!(first, a);
    assert_ne!(first, second);
    s.reseed(7);
    s.scan(&w, Vec3::ZERO, Quat::IDENTITY, &mut second);
    assert_eq!(first, second);
}

#[test]
fn range_noise_has_the_configured_spread() {
    let w = wall_at_6();
    let sigma = 0.05f32;
    let mut exact = Sensor::from_spec(&SensorSpec::lidar()).unwrap();
    let mut noisy_s = Sensor::from_spec(&noisy(3, sigma, 0.0)).unwrap();
    let (mut e, mut n) = (Vec::new(), Vec::new());
    exact.scan_ranges(&w, Vec3::ZERO, Quat::IDENTITY, &mut e);
    let mut residuals = Vec::new();
    for _ in 0..4 {
        noisy_s.scan_ranges(&w, Vec3::ZERO, Quat::IDENTITY, &mut n);
        for (a, b) in e.iter().zip(&n) {
            assert_eq!(a.is_nan(), b.is_nan());
            if !a.is_nan() {
                residuals.push(f64::from(b - a));
            }
        }
    }
    let m = residuals.len() as f64;
    assert!(m > 1000.0);
    let mean = residuals.iter().sum::<f64>() / m;
    let std = (residuals.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / m).sqrt();
    // Mean within 5 standard errors, std within 10 %.
    assert!(
        mean.abs() < 5.0 * f64::from(sigma) / m.sqrt(),
        "mean {mean}"
    );
    assert!((std / f64::from(sigma) - 1.0).abs() < 0.1, "std {std}");
}

#[test]
fn dropout_fraction_within_statistical_bounds() {
    let w = wall_at_6();
    let hits = scan(&noisy(0, 0.0, 0.0), &w, Vec3::ZERO, Quat::IDENTITY).len();
    for (p, seed) in [(0.3f32, 1u64), (0.05, 2), (0.9, 3)] {
        let mut s = Sensor::from_spec(&noisy(seed, 0.0, p)).unwrap();
        let mut out = Vec::new();
        let mut kept = 0usize;
        let scans = 5;
        for _ in 0..scans {
            s.scan(&w, Vec3::ZERO, Quat::IDENTITY, &mut out);
            kept += out.len();
        }
        let n = (hits * scans) as f64;
        let p = f64::from(p);
        let dropped = n - kept as f64;
        let sd = (n * p * (1.0 - p)).sqrt();
        assert!(
            (dropped - n * p).abs() < 5.0 * sd,
            "p {p}: dropped {dropped} of {n}"
        );
    }
    // Dropout 1 drops everything; 0 nothing.
    assert!(scan(&noisy(0, 0.0, 1.0), &w, Vec3::ZERO, Quat::IDENTITY).is_empty());
}

#[test]
fn depth_camera_sees_the_wall_at_its_depth() {
    let w = wall_at_6();
    let spec = SensorSpec {
        kind: SensorKind::Depth,
        width: 64,
        height: 48,
        fov_deg: 87.0,
        ..SensorSpec::default()
    };
    let pts = scan(&spec, &w, Vec3::ZERO, Quat::IDENTITY);
    assert_eq!(pts.len(), 64 * 48);
    for p in &pts {
        assert!((p.x - 6.0).abs() < 1e-4, "{p}");
    }
    // Horizontal extent from the fov: the outermost pixel centres are half a
    // pixel inside ±fov/2.
    let focal = 32.0 / (43.5f32.to_radians()).tan();
    let y_max = 6.0 * 31.5 / focal;
    let z_max = 6.0 * 23.5 / focal;
    assert!(
        (pts[0].y - y_max).abs() < 1e-3 && (pts[0].z - z_max).abs() < 1e-3,
        "{}",
        pts[0]
    );
    assert!((pts[63].y + y_max).abs() < 1e-3, "{}", pts[63]);
    assert!((pts[pts.len() - 1].z + z_max).abs() < 1e-3);
    // Range limits depth, not ray length: all pixels see the wall with range
    // 6.1 although the corner rays are longer than that.
    let mut s = Sensor::from_spec(&SensorSpec {
        range_m: 6.1,
        ..spec.clone()
    })
    .unwrap();
    let mut depths = Vec::new();
    s.scan_ranges(&w, Vec3::ZERO, Quat::IDENTITY, &mut depths);
    assert!(depths.iter().all(|d| (d - 6.0).abs() < 1e-4));
    assert!(pts[0].length() > 6.1);
    let pts = scan(
        &SensorSpec {
            range_m: 5.9,
            ..spec.clone()
        },
        &w,
        Vec3::ZERO,
        Quat::IDENTITY,
    );
    assert!(pts.is_empty());
    // Yawed +90°: the camera looks north; only the right part of the image
    // sees the (long) wall, at body y = -6.
    let pts = scan(&spec, &w, Vec3::ZERO, yaw(90.0));
    assert!(!pts.is_empty() && pts.len() < 64 * 48 / 2, "{}", pts.len());
    assert!(pts.iter().all(|p| (p.y + 6.0).abs() < 1e-4));
}

#[test]
fn depth_noise_is_on_depth() {
    let w = wall_at_6();
    let spec = SensorSpec {
        kind: SensorKind::Depth,
        width: 80,
        height: 60,
        noise_std_m: 0.02,
        seed: 11,
        ..SensorSpec::default()
    };
    let pts = scan(&spec, &w, Vec3::ZERO, Quat::IDENTITY);
    let xs: Vec<f64> = pts.iter().map(|p| f64::from(p.x) - 6.0).collect();
    let m = xs.len() as f64;
    let std = (xs.iter().map(|x| x * x).sum::<f64>() / m).sqrt();
    assert!((std / 0.02 - 1.0).abs() < 0.1, "depth residual std {std}");
}

#[test]
fn scan_reuses_the_buffer_and_clears_it() {
    let w = wall_at_6();
    let mut s = Sensor::from_spec(&SensorSpec::lidar()).unwrap();
    let mut out = Vec::with_capacity(s.ray_count());
    out.push(Vec3::splat(99.0));
    let ptr = out.as_ptr();
    s.scan(&w, Vec3::ZERO, Quat::IDENTITY, &mut out);
    assert!(!out.contains(&Vec3::splat(99.0)));
    let n = out.len();
    s.scan(&w, Vec3::ZERO, Quat::IDENTITY, &mut out);
    assert_eq!(out.len(), n);
    assert_eq!(out.as_ptr(), ptr, "no reallocation within capacity");
    // A non-finite pose gives an empty cloud, never garbage.
    s.scan(&w, Vec3::NAN, Quat::IDENTITY, &mut out);
    assert!(out.is_empty());
}

#[test]
fn sensor_table_parses_with_defaults_and_refuses_bad_values() {
    let spec: SensorSpec =
        toml::from_str("kind = \"lidar\"\nh_rays = 360\nrange_m = 8.0\nseed = 5").unwrap();
    assert_eq!((spec.h_rays, spec.v_rays, spec.seed), (360, 15, 5));
    assert_eq!(Sensor::from_spec(&spec).unwrap().ray_count(), 360 * 15);
    let spec: SensorSpec = toml::from_str("kind = \"depth\"\nwidth = 0").unwrap();
    let e = Sensor::from_spec(&spec).unwrap_err();
    assert_eq!(e.field, "width");
    assert_eq!(e.to_string(), "`width`: must be >= 1");
    assert!(toml::from_str::<SensorSpec>("kind = \"sonar\"").is_err());
}

/// Scans big enough to be cast in parallel give, ray by ray and in order,
/// what `World::cast_ray` gives, and the same noisy cloud for the same seed.
#[test]
fn parallel_scans_match_per_ray_casts_in_order() {
    use sepf_sim::sensor::PARALLEL_MIN_RAYS;
    let w = world_of(&[
        boxed([4.0, 1.0, 0.0], [0.5, 0.3, 2.0], [10.0, 0.0, 20.0]),
        ball([-2.0, 3.0, 0.5], 0.7),
        boxed([0.0, 0.0, -3.0], [20.0, 20.0, 0.1], [0.0; 3]),
    ]);
    let spec = SensorSpec {
        h_rays: 512,
        v_rays: 40,
        mount_offset: [0.1, -0.05, 0.2],
        mount_rpy_deg: [0.0, 10.0, 30.0],
        ..SensorSpec::lidar()
    };
    let mut s = Sensor::from_spec(&spec).unwrap();
    assert!(s.ray_count() >= PARALLEL_MIN_RAYS);
    let pos = Vec3::new(0.2, -0.4, 0.3);
    let q = yaw(37.0);
    let mut ranges = Vec::new();
    s.scan_ranges(&w, pos, q, &mut ranges);
    let origin = pos + q * s.origin_body();
    let mut hits = 0;
    for (d, r) in s.ray_directions().iter().zip(&ranges) {
        match w.cast_ray(origin, q * *d, spec.range_m) {
            Some(t) => {
                assert!((t - r).abs() < 1e-4, "{t} vs {r}");
                hits += 1;
            }
            None => assert!(r.is_nan()),
        }
    }
    assert!(hits > 5000, "{hits}");
    let noisy_spec = SensorSpec {
        noise_std_m: 0.03,
        dropout: 0.2,
        seed: 42,
        ..spec
    };
    let a = scan(&noisy_spec, &w, pos, q);
    let b = scan(&noisy_spec, &w, pos, q);
    assert_eq!(a, b);
}
