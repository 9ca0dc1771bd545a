//! World geometry: placement conventions, clearance and ray casts against
//! analytic answers, the BVH against brute force, specs and meshes.

use std::f32::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use proptest::prelude::*;
use sepf_sim::world::{
    rotation_from_rpy_deg, ObstacleSpec, Pose, ShapeKind, SharedShape, World, WorldError,
};
use serde::Deserialize;

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/assets")
}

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

fn world_of(specs: &[ObstacleSpec]) -> World {
    World::from_specs(specs, Path::new(".")).unwrap()
}

fn v3() -> impl Strategy<Value = Vec3> {
    (-10.0f32..10.0, -10.0f32..10.0, -10.0f32..10.0).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

fn unit() -> impl Strategy<Value = Vec3> {
    v3().prop_filter("non-zero", |v| v.length() > 0.1)
        .prop_map(|v| v.normalize())
}

#[derive(Deserialize)]
struct Scenario {
    obstacle: Vec<ObstacleSpec>,
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Sphere vs ball: exactly |c1 - c2| - r1 - r2, also when they overlap
    /// (negative) as long as the sphere centre is outside the ball or inside.
    #[test]
    fn clearance_to_ball_is_centre_distance_minus_radii(
        c1 in v3(), c2 in v3(), r1 in 0.0f32..2.0, r2 in 0.05f32..3.0,
    ) {
        let w = World::new(vec![(SharedShape::ball(r2), Pose::from_translation(c2))]);
        let want = c1.distance(c2) - r1 - r2;
        let got = w.clearance(c1, r1);
        prop_assert!((got - want).abs() < 1e-4, "got {got}, want {want}");
    }

    /// A ray towards an axis-aligned face of a box hits at the analytic
    /// distance, and rotating the whole setup (box via rotation_deg, ray
    /// with the same rotation) does not change it.
    #[test]
    fn ray_hits_box_face_at_analytic_distance(
        he in (0.1f32..3.0, 0.1f32..3.0, 0.1f32..3.0),
        gap in 0.01f32..8.0, fy in -0.95f32..0.95, fz in -0.95f32..0.95,
        center in v3(), rpy in (-180.0f32..180.0, -89.0f32..89.0, -180.0f32..180.0),
    ) {
        let he = [he.0, he.1, he.2];
        let rpy = [rpy.0, rpy.1, rpy.2];
        let w = world_of(&[boxed(center.to_array(), he, rpy)]);
        let r = rotation_from_rpy_deg(rpy);
        // In the box frame: start `gap` before the -x face, aim along +x.
        let local = Vec3::new(-he[0] - gap, fy * he[1], fz * he[2]);
        let origin = center + r * local;
        let dir = r * Vec3::X;
        let t = w.cast_ray(origin, dir * 3.0, 100.0);
        prop_assert!(t.is_some());
        prop_assert!((t.unwrap() - gap).abs() < 1e-3, "t {:?} gap {gap}", t);
        // Too short: no hit. Pointing away: no hit.
        prop_assert_eq!(w.cast_ray(origin, dir, gap * 0.99 - 1e-3), None);
        prop_assert_eq!(w.cast_ray(origin, -dir, 100.0), None);
    }

    /// A ray at a cylinder, from any pose and any direction near it: a hit
    /// lies on the surface, and no point of the ray before the hit (or of the
    /// whole ray, on a miss) is inside the cylinder. The oracle is the point
    /// projection, an independent query. Rays are aimed at points around the
    /// rim on purpose: that is where parry's GJK ray cast was mm off.
    #[test]
    fn ray_cast_on_cylinder_agrees_with_point_projection(
        center in v3(), rpy in (-180.0f32..180.0, -89.0f32..89.0, -180.0f32..180.0),
        radius in 0.05f32..2.0, half_height in 0.05f32..3.0,
        from in unit(), from_dist in 0.5f32..8.0,
        aim in (-1.2f32..1.2, -1.2f32..1.2, -1.2f32..1.2),
    ) {
        let rpy = [rpy.0, rpy.1, rpy.2];
        let spec = ObstacleSpec {
            shape: ShapeKind::Cylinder,
            half_extents: None,
            radius: Some(radius),
            half_height: Some(half_height),
            ..boxed(center.to_array(), [1.0; 3], rpy)
        };
        let w = world_of(&[spec]);
        let r = rotation_from_rpy_deg(rpy);
        // Target near the surface, in the obstacle frame (axis local z).
        let target = center + r * Vec3::new(aim.0 * radius, aim.1 * radius, aim.2 * half_height);
        let scale = radius.max(half_height);
        let origin = target + from * (from_dist * scale);
        let dir = (target - origin).normalize();
        let reach = 3.0 * from_dist * scale;
        let tol = 2e-5 * (1.0 + center.length() + reach);
        let hit = w.cast_ray(origin, dir, reach);
        let clear_to = hit.unwrap_or(reach);
        if w.clearance(origin, 0.0) > tol {
            for k in 0..200 {
                let p = origin + dir * (clear_to * k as f32 / 200.0);
                prop_assert!(w.clearance(p, 0.0) > -tol, "inside at {p} before t {clear_to}");
            }
        }
        if let Some(t) = hit {
            let p = origin + dir * t;
            prop_assert!(w.clearance(p, 0.0).abs() < tol, "hit {p} is {} off", w.clearance(p, 0.0));
        }
    }

    /// The BVH queries give what a plain loop over all obstacles gives.
    #[test]
    fn bvh_queries_equal_brute_force(
        balls in prop::collection::vec((v3(), 0.1f32..2.0), 1..12),
        boxes in prop::collection::vec((v3(), 0.1f32..2.0, -180.0f32..180.0), 0..12),
        probes in prop::collection::vec((v3(), unit(), 0.0f32..1.0), 1..16),
    ) {
        let mut specs = Vec::new();
        for (c, r) in &balls {
            specs.push(ObstacleSpec { shape: ShapeKind::Ball, radius: Some(*r),
                half_extents: None, ..boxed(c.to_array(), [1.0; 3], [0.0; 3]) });
        }
        for (c, h, yaw) in &boxes {
            specs.push(boxed(c.to_array(), [*h, h * 0.5, h * 2.0], [10.0, 20.0, *yaw]));
        }
        let w = world_of(&specs);
        let singles: Vec<World> = specs.iter().map(|s| world_of(std::slice::from_ref(s))).collect();
        for (p, d, r) in probes {
            let want_c = singles.iter().map(|s| s.clearance(p, r)).fold(f32::INFINITY, f32::min);
            prop_assert!((w.clearance(p, r) - want_c).abs() < 1e-4);
            let want_t = singles.iter().filter_map(|s| s.cast_ray(p, d, 30.0))
                .fold(f32::INFINITY, f32::min);
            match w.cast_ray(p, d, 30.0) {
                Some(t) => prop_assert!((t - want_t).abs() < 1e-4),
                None => prop_assert!(want_t.is_infinite()),
            }
        }
    }

    /// A closed OBJ cube (quads, negative indices) scaled and rotated gives
    /// the same clearance as the equivalent box, inside (negative) and out.
    #[test]
    fn closed_mesh_clearance_matches_equivalent_box(
        p in v3(), yaw in -180.0f32..180.0, pitch in -80.0f32..80.0,
    ) {
        let rpy = [15.0, pitch, yaw];
        let scale = [2.0, 1.0, 0.5];
        let mesh = |file: &str| ObstacleSpec {
            shape: ShapeKind::Mesh,
            half_extents: None,
            file: Some(file.into()),
            scale: Some(sepf_sim::world::Scale::PerAxis(scale)),
            ..boxed([1.0, -2.0, 0.5], [1.0; 3], rpy)
        };
        let reference = world_of(&[boxed([1.0, -2.0, 0.5], scale, rpy)]);
        let want = reference.clearance(p * 0.4, 0.0);
        // The inward-wound file and a mirrored (negative) scale flip the
        // winding; both must still be read as the same outward solid.
        let mirrored = ObstacleSpec {
            scale: Some(sepf_sim::world::Scale::PerAxis([-2.0, 1.0, 0.5])),
            ..mesh("cube.obj")
        };
        for (file, spec) in [
            ("cube.obj", mesh("cube.obj")),
            ("cube_inward.obj", mesh("cube_inward.obj")),
            ("cube.obj mirrored", mirrored),
        ] {
            let w = World::from_specs(&[spec], &assets()).unwrap();
            let got = w.clearance(p * 0.4, 0.0);
            prop_assert!((got - want).abs() < 1e-4, "{file}: got {got} want {want} at {}", p * 0.4);
        }
    }
}

#[test]
fn clearance_inside_box_is_minus_depth_minus_radius() {
    let w = world_of(&[boxed([0.0; 3], [1.0, 2.0, 3.0], [0.0; 3])]);
    // 0.25 m inside the +x face, deeper from all others.
    let c = w.clearance(Vec3::new(0.75, 0.0, 0.0), 0.5);
    assert!((c - (-0.25 - 0.5)).abs() < 1e-5, "{c}");
    // Outside along x: plain gap.
    let c = w.clearance(Vec3::new(3.0, 0.0, 0.0), 0.5);
    assert!((c - 1.5).abs() < 1e-5, "{c}");
    // Outside a corner: Euclidean distance to the corner.
    let c = w.clearance(Vec3::new(2.0, 3.0, 3.0), 0.0);
    assert!((c - 2f32.sqrt()).abs() < 1e-5, "{c}");
}

#[test]
fn empty_world_and_bad_inputs() {
    let w = World::default();
    assert!(w.is_empty());
    assert_eq!(w.clearance(Vec3::ZERO, 0.5), f32::INFINITY);
    assert_eq!(w.cast_ray(Vec3::ZERO, Vec3::X, 10.0), None);
    let w = world_of(&[boxed([0.0; 3], [1.0; 3], [0.0; 3])]);
    assert!(w.clearance(Vec3::NAN, 0.5).is_nan());
    assert_eq!(
        w.cast_ray(Vec3::new(-5.0, 0.0, 0.0), Vec3::ZERO, 10.0),
        None
    );
    // A ray from inside meets the inner surface, not 0.
    let t = w.cast_ray(Vec3::new(0.5, 0.0, 0.0), Vec3::X, 10.0).unwrap();
    assert!((t - 0.5).abs() < 1e-5, "{t}");
}

#[test]
fn nearest_and_indexed_ray_name_the_obstacle() {
    let w = world_of(&[
        boxed([5.0, 0.0, 0.0], [0.5; 3], [0.0; 3]),
        boxed([-3.0, 0.0, 0.0], [0.5; 3], [0.0; 3]),
    ]);
    let (i, gap) = w.nearest(Vec3::ZERO, 0.0).unwrap();
    assert_eq!(i, 1);
    assert!((gap - 2.5).abs() < 1e-5);
    assert_eq!(
        w.cast_ray_indexed(Vec3::ZERO, Vec3::X, 10.0).map(|h| h.0),
        Some(0)
    );
    let b = w.bounds().unwrap();
    assert_eq!(b.mins, Vec3::new(-3.5, -0.5, -0.5));
    assert_eq!(b.maxs, Vec3::new(5.5, 0.5, 0.5));
}

/// `rotation_deg = [roll, pitch, yaw]` is intrinsic Z-Y-X:
/// R = Rz(yaw) Ry(pitch) Rx(roll).
#[test]
fn rotation_deg_convention_is_intrinsic_zyx() {
    let long = |he: [f32; 3], rpy: [f32; 3], probe: Vec3| {
        world_of(&[boxed([0.0; 3], he, rpy)]).clearance(probe, 0.0) < 0.0
    };
    // Yaw +90: local x (long) points to world +y (counter-clockwise from above).
    assert!(long(
        [2.0, 0.1, 0.1],
        [0.0, 0.0, 90.0],
        Vec3::new(0.0, 1.5, 0.0)
    ));
    assert!(!long(
        [2.0, 0.1, 0.1],
        [0.0, 0.0, 90.0],
        Vec3::new(1.5, 0.0, 0.0)
    ));
    // Pitch +90: local x goes to world -z (right hand about +y).
    assert!(long(
        [2.0, 0.1, 0.1],
        [0.0, 90.0, 0.0],
        Vec3::new(0.0, 0.0, -1.5)
    ));
    // Roll +90: local y goes to world +z.
    assert!(long(
        [0.1, 2.0, 0.1],
        [90.0, 0.0, 0.0],
        Vec3::new(0.0, 0.0, 1.5)
    ));
    // Order: pitch 90 then yaw 90 (intrinsic ZYX = Rz·Ry) sends local y to
    // world -x; the extrinsic order (Ry·Rz) would send it to +z.
    assert!(long(
        [0.1, 2.0, 0.1],
        [0.0, 90.0, 90.0],
        Vec3::new(-1.5, 0.0, 0.0)
    ));
    assert!(!long(
        [0.1, 2.0, 0.1],
        [0.0, 90.0, 90.0],
        Vec3::new(0.0, 0.0, 1.5)
    ));
    let q = rotation_from_rpy_deg([30.0, 20.0, 10.0]);
    let want = Quat::from_rotation_z(10f32.to_radians())
        * Quat::from_rotation_y(20f32.to_radians())
        * Quat::from_rotation_x(30f32.to_radians());
    assert!(q.angle_between(want) < 1e-5);
    // glam names the same thing EulerRot::ZYX.
    let g = Quat::from_euler(
        glam::EulerRot::ZYX,
        10f32.to_radians(),
        20f32.to_radians(),
        30f32.to_radians(),
    );
    assert!(q.angle_between(g) < 1e-5);
}

/// The cylinder axis is the obstacle's local z (parry's is y).
#[test]
fn cylinder_axis_is_local_z() {
    let cyl = |rpy: [f32; 3]| ObstacleSpec {
        shape: ShapeKind::Cylinder,
        half_extents: None,
        radius: Some(0.5),
        half_height: Some(2.0),
        ..boxed([0.0; 3], [1.0; 3], rpy)
    };
    let w = world_of(&[cyl([0.0; 3])]);
    assert!(w.clearance(Vec3::new(0.0, 0.0, 1.9), 0.0) < 0.0);
    let c = w.clearance(Vec3::new(0.0, 1.9, 0.0), 0.0);
    assert!((c - 1.4).abs() < 1e-5, "{c}");
    let c = w.clearance(Vec3::new(0.0, 0.0, 3.0), 0.0);
    assert!((c - 1.0).abs() < 1e-5, "{c}");
    // Rolled by 90°: local z points to world -y.
    let w = world_of(&[cyl([90.0, 0.0, 0.0])]);
    assert!(w.clearance(Vec3::new(0.0, -1.9, 0.0), 0.0) < 0.0);
    assert!(w.clearance(Vec3::new(0.0, 0.0, 1.9), 0.0) > 1.0);
    // A horizontal ray at the axis height hits the mantle at r.
    let w = world_of(&[cyl([0.0; 3])]);
    let t = w
        .cast_ray(Vec3::new(-3.0, 0.0, 1.0), Vec3::X, 10.0)
        .unwrap();
    assert!((t - 2.5).abs() < 1e-5, "{t}");
    // SharedShape::cylinder's own axis is y: the pose must rotate it.
    let raw = World::new(vec![(SharedShape::cylinder(2.0, 0.5), Pose::IDENTITY)]);
    assert!(raw.clearance(Vec3::new(0.0, 1.9, 0.0), 0.0) < 0.0);
    let fixed = World::new(vec![(
        SharedShape::cylinder(2.0, 0.5),
        Pose::from_rotation(Quat::from_rotation_x(FRAC_PI_2)),
    )]);
    assert!(fixed.clearance(Vec3::new(0.0, 0.0, 1.9), 0.0) < 0.0);
}

#[test]
fn scenario_obstacle_tables_parse_and_validate() {
    let text = r#"
        [[obstacle]]
        shape = "box"
        center = [6.0, 0.0, 1.5]
        half_extents = [0.1, 20.0, 10.0]
        rotation_deg = [0.0, 0.0, 0.0]
        [[obstacle]]
        shape = "ball"
        center = [0, 4, 1]
        radius = 0.5
        [[obstacle]]
        shape = "cylinder"
        center = [-4.0, 0.0, 0.0]
        radius = 0.3
        half_height = 3.0
        [[obstacle]]
        shape = "mesh"
        center = [0.0, -6.0, 1.0]
        file = "cube.obj"
        scale = 0.5
    "#;
    let s: Scenario = toml::from_str(text).unwrap();
    let w = World::from_specs(&s.obstacle, &assets()).unwrap();
    assert_eq!(w.len(), 4);
    let (i, gap) = w.nearest(Vec3::new(0.0, 0.0, 1.5), 0.0).unwrap();
    assert_eq!(i, 1);
    assert!((gap - (16.25f32.sqrt() - 0.5)).abs() < 1e-4, "{gap}");
    assert!((w.clearance(Vec3::new(4.0, 0.0, 1.5), 0.0) - 1.9).abs() < 1e-4);
    assert!((w.clearance(Vec3::new(-4.0, 0.0, 2.9), 0.1) + 0.2).abs() < 1e-4);
    assert!((w.clearance(Vec3::new(0.0, -4.0, 1.0), 0.0) - 1.5).abs() < 1e-4);

    // Errors name the obstacle (1-based), the field and the rule.
    let bad = r#"
        [[obstacle]]
        shape = "box"
        center = [0, 0, 0]
        half_extents = [1, 1, 1]
        [[obstacle]]
        shape = "ball"
        center = [0, 0, 0]
    "#;
    let s: Scenario = toml::from_str(bad).unwrap();
    let e = World::from_specs(&s.obstacle, &assets()).unwrap_err();
    assert!(matches!(&e, WorldError::Spec { index: 1, source } if source.field == "radius"));
    assert_eq!(
        e.to_string(),
        "[[obstacle]] #2: `radius`: required for shape = \"ball\""
    );
    let typo = "[[obstacle]]\nshape = \"box\"\ncenter = [0,0,0]\nhalf_extents = [1,1,1]\nrotation = [0,0,0]";
    assert!(toml::from_str::<Scenario>(typo).is_err());
}

#[test]
fn mesh_errors_name_the_file_and_line() {
    let spec = |file: &str| ObstacleSpec {
        shape: ShapeKind::Mesh,
        half_extents: None,
        file: Some(file.into()),
        ..boxed([0.0; 3], [1.0; 3], [0.0; 3])
    };
    let e = World::from_specs(&[spec("bad_index.obj")], &assets()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, WorldError::Obj { index: 0, .. }));
    assert!(msg.contains("bad_index.obj:5:"), "{msg}");
    assert!(msg.contains("out of range"), "{msg}");
    let e = World::from_specs(&[spec("missing.obj")], &assets()).unwrap_err();
    assert!(e.to_string().contains("missing.obj"), "{e}");
    // The base directory is where relative paths are resolved.
    assert!(World::from_specs(&[spec("cube.obj")], Path::new("/nonexistent")).is_err());
}

/// An open mesh is a thin surface: never negative beyond the sphere radius,
/// hit from both sides.
#[test]
fn open_mesh_is_a_two_sided_surface() {
    let spec = ObstacleSpec {
        shape: ShapeKind::Mesh,
        half_extents: None,
        file: Some("quad.obj".into()),
        ..boxed([0.0; 3], [1.0; 3], [0.0; 3])
    };
    let w = World::from_specs(&[spec], &assets()).unwrap();
    for z in [-0.5f32, 0.5] {
        let c = w.clearance(Vec3::new(0.2, -0.3, z), 0.0);
        assert!((c - 0.5).abs() < 1e-5, "z {z}: {c}");
    }
    assert!((w.clearance(Vec3::new(0.0, 0.0, 0.1), 0.3) + 0.2).abs() < 1e-5);
    let up = w
        .cast_ray(Vec3::new(0.0, 0.0, -2.0), Vec3::Z, 10.0)
        .unwrap();
    let down = w
        .cast_ray(Vec3::new(0.0, 0.0, 2.0), -Vec3::Z, 10.0)
        .unwrap();
    assert!((up - 2.0).abs() < 1e-5 && (down - 2.0).abs() < 1e-5);
}
