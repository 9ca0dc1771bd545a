//! Ground, ceiling and overhangs: ray casts and clearance against the
//! analytic surfaces (explicit inputs, metres and degrees), their scenario
//! syntax and its errors, and the sensor mounts, coverage, spurious and self
//! returns that see them.

use std::path::Path;

use glam::{Quat, Vec2, Vec3};
use proptest::prelude::*;
use sepf_sim::sensor::{Sensor, SensorKind, SensorSpec, MAX_SPURIOUS_PER_FRAME};
use sepf_sim::terrain::{CeilingSpec, GroundKind, GroundSpec, OverhangSpec, StepSpec, Terrain};
use sepf_sim::world::World;
use sepf_sim::{Scenario, ScenarioError};

fn world_of(t: &Terrain) -> World {
    t.validate().unwrap();
    let specs: Vec<_> = t.to_obstacles().into_iter().map(|(_, o)| o).collect();
    World::from_specs(&specs, Path::new(".")).unwrap()
}

fn ground(g: GroundSpec) -> Terrain {
    Terrain {
        ground: Some(g),
        ..Terrain::default()
    }
}

fn slope(height_m: f32, direction_deg: f32, slope_deg: f32) -> GroundSpec {
    GroundSpec {
        kind: GroundKind::Slope,
        direction_deg,
        slope_deg: Some(slope_deg),
        ..GroundSpec::flat(height_m)
    }
}

fn steps(height_m: f32, direction_deg: f32, step: Vec<StepSpec>) -> GroundSpec {
    GroundSpec {
        kind: GroundKind::Steps,
        direction_deg,
        step,
        ..GroundSpec::flat(height_m)
    }
}

#[test]
fn flat_ground_is_hit_straight_below_and_clearance_is_the_height_minus_r_u() {
    let w = world_of(&ground(GroundSpec::flat(-0.5)));
    let p = Vec3::new(3.0, -2.0, 1.5);
    let t = w.cast_ray(p, -Vec3::Z, 10.0).unwrap();
    assert!((t - 2.0).abs() < 1e-5, "{t}");
    assert!((w.clearance(p, 0.5) - 1.5).abs() < 1e-5);
    // Level rays never hit a flat ground; rays up neither.
    assert_eq!(w.cast_ray(p, Vec3::X, 50.0), None);
    assert_eq!(w.cast_ray(p, Vec3::Z, 50.0), None);
    // Below the surface: inside the solid slab, negative clearance.
    assert!(w.clearance(Vec3::new(0.0, 0.0, -0.7), 0.0) < 0.0);
}

#[test]
fn a_slope_rises_towards_its_direction() {
    // 30 deg up towards +y (direction 90 deg), 0 at the origin.
    let g = slope(0.0, 90.0, 30.0);
    let w = world_of(&ground(g.clone()));
    let h = g.height_at(Vec2::new(5.0, 2.0)).unwrap();
    assert!((h - 2.0 * 30f32.to_radians().tan()).abs() < 1e-5);
    let t = w
        .cast_ray(Vec3::new(5.0, 2.0, 4.0), -Vec3::Z, 20.0)
        .unwrap();
    assert!((4.0 - t - h).abs() < 1e-4, "hit at {} vs {h}", 4.0 - t);
    // Clearance is the perpendicular distance: vertical gap times cos(slope).
    let c = w.clearance(Vec3::new(5.0, 2.0, 4.0), 0.0);
    assert!(
        (c - (4.0 - h) * 30f32.to_radians().cos()).abs() < 1e-4,
        "{c}"
    );
}

#[test]
fn steps_change_level_at_their_edges() {
    let g = steps(
        0.0,
        0.0,
        vec![
            StepSpec {
                at_m: 5.0,
                height_m: 1.0,
            },
            StepSpec {
                at_m: 8.0,
                height_m: -0.5,
            },
        ],
    );
    let w = world_of(&ground(g.clone()));
    for (x, want) in [
        (0.0, 0.0),
        (4.9, 0.0),
        (5.1, 1.0),
        (7.9, 1.0),
        (8.1, -0.5),
        (30.0, -0.5),
    ] {
        assert_eq!(g.height_at(Vec2::new(x, 3.0)), Some(want));
        let t = w.cast_ray(Vec3::new(x, 3.0, 3.0), -Vec3::Z, 10.0).unwrap();
        assert!((3.0 - t - want).abs() < 1e-5, "x = {x}: hit {}", 3.0 - t);
    }
    // The riser of the first step faces a level ray from x = 0, 0.5 m up.
    let t = w.cast_ray(Vec3::new(0.0, 0.0, 0.5), Vec3::X, 10.0).unwrap();
    assert!((t - 5.0).abs() < 1e-5, "{t}");
}

#[test]
fn ceiling_and_overhang_are_hit_from_below_and_leave_room_under_them() {
    let t = Terrain {
        ground: Some(GroundSpec::flat(0.0)),
        ceiling: Some(CeilingSpec::at(6.0)),
        overhangs: vec![OverhangSpec {
            center: [10.0, 0.0],
            half_size: [2.0, 4.0],
            bottom_m: 3.0,
            top_m: 3.5,
            yaw_deg: 0.0,
        }],
    };
    let w = world_of(&t);
    // Under the deck: up to its underside; beside it, up to the ceiling.
    let up = w
        .cast_ray(Vec3::new(10.0, 0.0, 1.5), Vec3::Z, 10.0)
        .unwrap();
    assert!((up - 1.5).abs() < 1e-5, "{up}");
    let up = w.cast_ray(Vec3::new(0.0, 0.0, 1.5), Vec3::Z, 10.0).unwrap();
    assert!((up - 4.5).abs() < 1e-5, "{up}");
    // Flying under it at 1.5 m: 1.5 m to the deck and to the ground.
    assert!((w.clearance(Vec3::new(10.0, 0.0, 1.5), 0.0) - 1.5).abs() < 1e-5);
    // A level ray at the deck's height hits its side face.
    let side = w.cast_ray(Vec3::new(0.0, 0.0, 3.2), Vec3::X, 20.0).unwrap();
    assert!((side - 8.0).abs() < 1e-5, "{side}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Any point above a slope: a ray straight down lands on the analytic
    /// surface, and clearance is the perpendicular distance to it.
    #[test]
    fn slope_ray_and_clearance_match_the_plane(
        h in -2.0f32..2.0,
        dir in -180.0f32..180.0,
        s in -40.0f32..40.0,
        x in -20.0f32..20.0,
        y in -20.0f32..20.0,
        above in 0.2f32..8.0,
    ) {
        let g = slope(h, dir, s);
        let w = world_of(&ground(g.clone()));
        let surface = g.height_at(Vec2::new(x, y)).unwrap();
        let p = Vec3::new(x, y, surface + above);
        let t = w.cast_ray(p, -Vec3::Z, 100.0).unwrap();
        prop_assert!((t - above).abs() < 2e-3 * (1.0 + above), "t {} vs {}", t, above);
        let c = w.clearance(p, 0.0);
        let want = above * s.to_radians().cos();
        prop_assert!((c - want).abs() < 2e-3 * (1.0 + above), "clearance {} vs {}", c, want);
    }

    /// Between a flat ground and a ceiling, clearance is the nearer of the
    /// two gaps, and a vertical ray hits the surface it points at.
    #[test]
    fn between_floor_and_ceiling_the_nearer_counts(
        floor in -3.0f32..1.0,
        room in 1.0f32..6.0,
        f in 0.01f32..0.99,
        r in 0.0f32..0.4,
    ) {
        let ceiling = floor + room;
        let t = Terrain {
            ground: Some(GroundSpec::flat(floor)),
            ceiling: Some(CeilingSpec::at(ceiling)),
            overhangs: Vec::new(),
        };
        let w = world_of(&t);
        let z = floor + f * room;
        let p = Vec3::new(1.0, 2.0, z);
        let want = (z - floor).min(ceiling - z) - r;
        prop_assert!((w.clearance(p, r) - want).abs() < 1e-4);
        prop_assert!((w.cast_ray(p, Vec3::Z, 50.0).unwrap() - (ceiling - z)).abs() < 1e-4);
        prop_assert!((w.cast_ray(p, -Vec3::Z, 50.0).unwrap() - (z - floor)).abs() < 1e-4);
    }
}

/// Free space (`fixtures/free_flight.toml`), the tables under test added.
const BASE: &str = include_str!("fixtures/free_flight.toml");

fn parse(extra: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml_str(&format!("{BASE}{extra}"), "x.toml", Path::new("."))
}

#[track_caller]
fn assert_error(extra: &str, field: &str, rule_part: &str) {
    let e = parse(extra)
        .err()
        .unwrap_or_else(|| panic!("`{extra}` was accepted"));
    assert_eq!(
        (e.file.as_str(), e.field.as_str()),
        ("x.toml", field),
        "{e}"
    );
    assert!(e.rule.contains(rule_part), "{e}");
}

#[test]
fn terrain_tables_name_file_field_and_rule() {
    assert_error(
        "[ground]\nkind = \"slope\"\n",
        "ground.slope_deg",
        "required",
    );
    assert_error(
        "[ground]\nkind = \"slope\"\nslope_deg = 75.0\n",
        "ground.slope_deg",
        "within (-60, 60)",
    );
    assert_error(
        "[ground]\nslope_deg = 5.0\n",
        "ground.slope_deg",
        "not used by kind = \"flat\"",
    );
    assert_error(
        "[ground]\nkind = \"steps\"\n",
        "ground.step",
        "at least one",
    );
    assert_error(
        "[ground]\nkind = \"steps\"\n[[ground.step]]\nat_m = 3.0\nheight_m = 1.0\n[[ground.step]]\nat_m = 2.0\nheight_m = 0.0\n",
        "ground.step[1].at_m",
        "greater than step[0].at_m",
    );
    assert_error("[ground]\nkind = \"mesh\"\n", "ground.file", "required");
    assert_error(
        "[ground]\nkind = \"mesh\"\nfile = \"nope.obj\"\n",
        "ground.file",
        "nope.obj",
    );
    assert_error("[ground]\nextent_m = -1.0\n", "ground.extent_m", "> 0");
    assert_error(
        "[ceiling]\nheight_m = 4.0\nthickness_m = 0.0\n",
        "ceiling.thickness_m",
        "> 0",
    );
    assert_error(
        "[[overhang]]\ncenter = [5.0, 0.0]\nhalf_size = [1.0, 1.0]\nbottom_m = 3.0\ntop_m = 2.0\n",
        "overhang[0].top_m",
        "> bottom_m",
    );
    // The vehicle must start clear of the ground too.
    assert_error(
        "[ground]\nheight_m = 1.2\n",
        "vehicle.start",
        "clear of every obstacle",
    );
    // Unknown fields are refused, not ignored.
    assert!(parse("[ground]\nheigth_m = 0.0\n").is_err());
}

#[test]
fn terrain_parts_come_after_the_clutter_in_the_world() {
    let s = parse(
        "[ground]\nheight_m = 0.0\n[ceiling]\nheight_m = 4.0\n[[obstacle]]\nshape = \"ball\"\ncenter = [5.0, 0.0, 1.5]\nradius = 0.5\n",
    )
    .unwrap();
    assert_eq!(s.obstacles.len(), 1);
    assert_eq!(s.world.len(), 3);
    // Obstacle 0 is still the ball (Monte Carlo aims at obstacles by index).
    let (i, gap) = s.world.nearest(Vec3::new(5.0, 0.0, 2.5), 0.0).unwrap();
    assert_eq!(i, 0);
    assert!((gap - 0.5).abs() < 1e-5);
}

#[test]
fn several_sensors_and_their_errors() {
    let two = "name = \"t\"\nduration_s = 5.0\n[vehicle]\nstart = [0.0, 0.0, 1.5]\n[[sensors]]\nkind = \"depth\"\n[[sensors]]\nkind = \"range\"\nmount_rpy_deg = [0.0, 90.0, 0.0]\nrate_hz = 200.0\n[[command]]\nfrom_s = 0.0\nv = [1.0, 0.0, 0.0]\n";
    let s = Scenario::from_toml_str(two, "x.toml", Path::new(".")).unwrap();
    assert_eq!(s.sensors.len(), 2);
    assert_eq!(s.sensor, s.sensors[0]);
    assert_eq!(s.sensors[1].kind, SensorKind::Range);
    let e = Scenario::from_toml_str(
        &two.replace("rate_hz = 200.0", "rate_hz = 500.0"),
        "x.toml",
        Path::new("."),
    )
    .unwrap_err();
    assert_eq!(e.field, "sensors[1].rate_hz", "{e}");
    let e = Scenario::from_toml_str(
        &two.replace("kind = \"depth\"", "kind = \"depth\"\nfov_deg = 190.0"),
        "x.toml",
        Path::new("."),
    )
    .unwrap_err();
    assert_eq!(e.field, "sensors[0].fov_deg", "{e}");
    let both = format!("{two}[sensor]\nkind = \"lidar\"\n");
    let e = Scenario::from_toml_str(&both, "x.toml", Path::new(".")).unwrap_err();
    assert_eq!(e.field, "sensors", "{e}");
    let none = two.replace("[[sensors]]\nkind = \"depth\"\n[[sensors]]\nkind = \"range\"\nmount_rpy_deg = [0.0, 90.0, 0.0]\nrate_hz = 200.0\n", "");
    let e = Scenario::from_toml_str(&none, "x.toml", Path::new(".")).unwrap_err();
    assert_eq!(e.field, "sensor", "{e}");
}

fn scan(spec: &SensorSpec, world: &World, pos: Vec3) -> Vec<Vec3> {
    let mut s = Sensor::from_spec(spec).unwrap();
    let mut out = Vec::with_capacity(s.max_points());
    s.scan(world, pos, Quat::IDENTITY, &mut out);
    out
}

#[test]
fn a_downward_rangefinder_measures_the_height_above_ground() {
    let w = world_of(&ground(GroundSpec::flat(0.0)));
    let pts = scan(
        &SensorSpec::downward_rangefinder(),
        &w,
        Vec3::new(2.0, 1.0, 3.25),
    );
    assert_eq!(pts.len(), 1);
    assert!(
        pts[0].distance(Vec3::new(0.0, 0.0, -3.25)) < 1e-5,
        "{}",
        pts[0]
    );
    // Out of range: no point.
    assert!(scan(
        &SensorSpec::downward_rangefinder(),
        &w,
        Vec3::new(0.0, 0.0, 9.0)
    )
    .is_empty());
}

#[test]
fn a_mounted_camera_sees_only_its_side_and_reports_body_frame_points() {
    // Walls 4 m ahead and 4 m behind; a camera looking back (yaw 180).
    let mut specs = Vec::new();
    for x in [4.1f32, -4.1] {
        specs.push(sepf_sim::world::ObstacleSpec {
            shape: sepf_sim::world::ShapeKind::Box,
            center: [x, 0.0, 0.0],
            half_extents: Some([0.1, 20.0, 20.0]),
            radius: None,
            half_height: None,
            rotation_deg: [0.0; 3],
            file: None,
            scale: None,
        });
    }
    let w = World::from_specs(&specs, Path::new(".")).unwrap();
    let rear = SensorSpec {
        width: 16,
        height: 12,
        mount_offset: [-0.1, 0.0, 0.0],
        mount_rpy_deg: [0.0, 0.0, 180.0],
        ..SensorSpec::depth()
    };
    let pts = scan(&rear, &w, Vec3::ZERO);
    assert_eq!(pts.len(), 16 * 12);
    assert!(
        pts.iter().all(|p| (p.x + 4.0).abs() < 1e-3),
        "{:?}",
        &pts[..3]
    );
    let c = rear.coverage();
    assert_eq!((c.az_min_deg, c.az_max_deg), (-43.5, 43.5));
    assert!((c.el_max_deg - (43.5f32.to_radians().tan() * 0.75).atan().to_degrees()).abs() < 1e-4);
    assert_eq!(
        (c.mount.roll_deg, c.mount.pitch_deg, c.mount.yaw_deg),
        (0.0, 0.0, 180.0)
    );
    assert_eq!(c.mount.position_m, [-0.1, 0.0, 0.0]);
}

#[test]
fn partial_azimuth_lidar_spans_its_range_with_both_ends() {
    let spec = SensorSpec {
        h_rays: 5,
        v_rays: 1,
        v_fov_deg: [0.0, 0.0],
        az_min_deg: -60.0,
        az_max_deg: 60.0,
        ..SensorSpec::lidar()
    };
    let s = Sensor::from_spec(&spec).unwrap();
    let az: Vec<f32> = s
        .ray_directions()
        .iter()
        .map(|d| d.y.atan2(d.x).to_degrees())
        .collect();
    for (a, want) in az.iter().zip([-60.0, -30.0, 0.0, 30.0, 60.0]) {
        assert!((a - want).abs() < 1e-3, "{az:?}");
    }
    let e = SensorSpec {
        az_min_deg: 10.0,
        az_max_deg: -10.0,
        ..SensorSpec::lidar()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "az_max_deg");
}

#[test]
fn self_returns_are_reported_every_scan_and_the_blind_zone_hides_near_hits() {
    let legs = vec![[0.2, 0.2, -0.25], [-0.2, -0.2, -0.25]];
    let spec = SensorSpec {
        self_returns_m: legs.clone(),
        ..SensorSpec::lidar()
    };
    let empty = World::default();
    let pts = scan(&spec, &empty, Vec3::new(0.0, 0.0, 2.0));
    assert_eq!(
        pts,
        legs.iter()
            .map(|p| Vec3::from_array(*p))
            .collect::<Vec<_>>()
    );
    // A ceiling 1 m up: hits at 1 m are kept with range_min 0.5, not with 1.5.
    let w = world_of(&Terrain {
        ceiling: Some(CeilingSpec::at(1.0)),
        ..Terrain::default()
    });
    let near = |range_min_m| {
        scan(
            &SensorSpec {
                range_min_m,
                v_fov_deg: [89.0, 90.0],
                v_rays: 1,
                ..SensorSpec::lidar()
            },
            &w,
            Vec3::ZERO,
        )
        .len()
    };
    assert_eq!(near(0.5), 180);
    assert_eq!(near(1.5), 0);
}

#[test]
fn spurious_returns_lie_in_front_of_surfaces_and_leave_the_other_draws_alone() {
    let w = world_of(&ground(GroundSpec::flat(0.0)));
    let base = SensorSpec {
        noise_std_m: 0.01,
        dropout: 0.1,
        seed: 7,
        ..SensorSpec::lidar()
    };
    let noisy = SensorSpec {
        spurious_per_frame: 8.0,
        ..base.clone()
    };
    let pos = Vec3::new(0.0, 0.0, 2.0);
    let (mut a, mut b) = (
        Sensor::from_spec(&base).unwrap(),
        Sensor::from_spec(&noisy).unwrap(),
    );
    let (mut pa, mut pb) = (Vec::new(), Vec::with_capacity(b.max_points()));
    let mut extra_total = 0;
    for _ in 0..20 {
        a.scan(&w, pos, Quat::IDENTITY, &mut pa);
        b.scan(&w, pos, Quat::IDENTITY, &mut pb);
        // The ray returns are the same draws; the stray points come after.
        assert_eq!(&pb[..pa.len()], &pa[..]);
        let extra = &pb[pa.len()..];
        assert!(extra.len() <= MAX_SPURIOUS_PER_FRAME);
        extra_total += extra.len();
        for p in extra {
            // Above the ground (never behind a surface) and within range.
            assert!(pos.z + p.z >= -1e-4, "{p}");
            assert!(p.length() <= base.range_m + 1e-4, "{p}");
        }
    }
    // A Poisson mean of 8 per scan over 20 scans: 160 expected.
    assert!((100..=230).contains(&extra_total), "{extra_total}");
    let e = SensorSpec {
        spurious_per_frame: 20.0,
        ..SensorSpec::lidar()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "spurious_per_frame");
}
