//! One filter step at a time: each behaviour of docs/specification.md that
//! a single step shows, on every evaluation path.

use sepf::{
    Aggregate, EvalPath, Filter, Frame, LaneImpl, Params, StepOutput, SuperEllipsoid, Vec3,
};

/// An evaluation path, and for the batched and parallel ones the lane impl.
#[derive(Clone, Copy)]
struct Path {
    eval: EvalPath,
    lanes: LaneImpl,
}

impl std::fmt::Debug for Path {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}/{}", self.eval, self.lanes)
    }
}

impl Path {
    fn step(self, f: &Filter, points: &[Vec3], v: Vec3, v_in: Vec3) -> StepOutput {
        let f = f.clone().with_lanes(self.lanes).expect("available");
        f.step_with(self.eval, points, v, v_in)
    }
}

/// Every path; the batched and parallel ones on every lane impl this CPU has.
fn paths() -> Vec<Path> {
    let mut out = vec![
        Path {
            eval: EvalPath::Reference,
            lanes: LaneImpl::Auto,
        },
        Path {
            eval: EvalPath::Scalar,
            lanes: LaneImpl::Auto,
        },
    ];
    for eval in [EvalPath::Batched, EvalPath::Parallel] {
        for lanes in LaneImpl::ALL.into_iter().filter(|l| l.is_available()) {
            out.push(Path { eval, lanes });
        }
    }
    out
}

fn filter(aggregate: Aggregate) -> Filter {
    Filter::new(Params {
        aggregate,
        ..Params::default()
    })
    .unwrap()
}

/// A wall across the x axis at `x`, symmetric in y and z, spacing 0.1 m.
fn wall_ahead(x: f32, half: i32) -> Vec<Vec3> {
    let mut pts = Vec::new();
    for i in -half..=half {
        for j in -half..=half {
            pts.push(Vec3::new(x, i as f32 * 0.1, j as f32 * 0.1));
        }
    }
    pts
}

fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
    (a - b).abs().max_element() <= tol
}

#[test]
fn symmetric_wall_ahead_cancels_laterally_exactly() {
    let pts = wall_ahead(2.5, 25);
    for rule in [
        Aggregate::Axial,
        Aggregate::Extremal,
        Aggregate::Sum,
        Aggregate::Mean,
    ] {
        let f = filter(rule);
        for path in paths() {
            let out = path.step(&f, &pts, Vec3::new(1.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0));
            assert!(out.v_ca.x > 0.0, "{rule} {path:?}: brakes {:?}", out.v_ca);
            if matches!(rule, Aggregate::Axial | Aggregate::Extremal) {
                assert_eq!(out.v_ca.y, 0.0, "{rule} {path:?}");
                assert_eq!(out.v_ca.z, 0.0, "{rule} {path:?}");
            } else {
                // Sums cancel up to rounding of the additions.
                assert!(
                    out.v_ca.y.abs() < 1e-4 && out.v_ca.z.abs() < 1e-4,
                    "{rule} {path:?}"
                );
            }
        }
    }
}

#[test]
fn no_command_and_no_motion_gives_zero_however_close_the_obstacle() {
    let mut pts = wall_ahead(0.6, 10);
    pts.extend(wall_ahead(-0.6, 10));
    for rule in Aggregate::ALL {
        let f = filter(rule);
        for path in paths() {
            let out = path.step(&f, &pts, Vec3::ZERO, Vec3::ZERO);
            assert_eq!(out.v_ca, Vec3::ZERO, "{rule} {path:?}");
            assert_eq!(out.v_ref, Vec3::ZERO, "{rule} {path:?}");
            assert!(!out.diagnostics.command_active && !out.diagnostics.motion_active);
            assert_eq!(out.diagnostics.points_used, pts.len() as u64);
            assert_eq!(out.diagnostics.points_active, 0);
        }
    }
}

#[test]
fn command_away_from_the_obstacle_passes_unchanged() {
    // Wall 3 m behind, inside the back half of the outer SEPF (b_o = 5 m).
    let pts = wall_ahead(-3.0, 20);
    let f = filter(Aggregate::Axial);
    let v_in = Vec3::new(1.5, 0.0, 0.0);
    for v in [Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0)] {
        for path in paths() {
            let out = path.step(&f, &pts, v, v_in);
            assert!(out.diagnostics.points_active > 0, "the wall is seen");
            assert_eq!(out.v_ca, Vec3::ZERO, "{path:?}");
            assert_eq!(out.v_ref, v_in, "{path:?}");
        }
    }
}

#[test]
fn literal_extremal_rule_lets_a_wall_behind_push_forward() {
    // The flaw the specification documents: the body-axis rule turns an obstacle behind
    // into a push forward (v_ca.x < 0 means v_ref.x > v_in.x).
    let pts = wall_ahead(-3.0, 20);
    let f = filter(Aggregate::Extremal);
    let out = f.step_with(
        EvalPath::Reference,
        &pts,
        Vec3::ZERO,
        Vec3::new(1.0, 0.0, 0.0),
    );
    assert!(out.v_ca.x < 0.0, "{:?}", out.v_ca);
    assert!(out.v_ref.x > 1.0);
}

#[test]
fn linear_ramp_between_inner_and_outer_surfaces() {
    // At rest, command 1 m/s along x: outer front = r_s = 10, inner front =
    // r_u + d_s = 1. A point on the axis at 5.5 m is half way: w = 0.5 m/s.
    let f = filter(Aggregate::Axial);
    let v_in = Vec3::new(1.0, 0.0, 0.0);
    for path in paths() {
        let half = path.step(&f, &[Vec3::new(5.5, 0.0, 0.0)], Vec3::ZERO, v_in);
        assert!(
            close(half.v_ca, Vec3::new(0.5, 0.0, 0.0), 1e-5),
            "{path:?} {:?}",
            half.v_ca
        );
        assert!(close(half.v_ref, Vec3::new(0.5, 0.0, 0.0), 1e-5));
        assert!((half.diagnostics.limiting_strength - 0.5).abs() < 1e-5);
        let inside = path.step(&f, &[Vec3::new(0.9, 0.0, 0.0)], Vec3::ZERO, v_in);
        assert!(
            close(inside.v_ca, v_in, 1e-6),
            "{path:?} full strength inside the inner SEPF"
        );
        assert!(close(inside.v_ref, Vec3::ZERO, 1e-6));
        let outside = path.step(&f, &[Vec3::new(10.01, 0.0, 0.0)], Vec3::ZERO, v_in);
        assert_eq!(outside.v_ca, Vec3::ZERO, "{path:?}");
        assert_eq!(outside.diagnostics.points_active, 0);
    }
}

#[test]
fn braking_distance_grows_the_inner_surface() {
    // At 2 m/s, d_min = 4 / 2 = 2 m: inner front = 3 m. A point at 2.9 m on
    // the axis is inside it; at rest it would be on the ramp.
    let f = filter(Aggregate::Axial);
    let v = Vec3::new(2.0, 0.0, 0.0);
    for path in paths() {
        let out = path.step(&f, &[Vec3::new(2.9, 0.0, 0.0)], v, v);
        assert!(
            close(out.v_ref, Vec3::ZERO, 1e-5),
            "{path:?} {:?}",
            out.v_ref
        );
        assert!((out.diagnostics.d_min - 2.0).abs() < 1e-6);
    }
}

#[test]
fn motion_sepf_shrinks_to_the_width_when_the_pilot_lets_go() {
    // Moving at 1 m/s with no command: motion SEPF front = b_o = 5 m.
    let f = filter(Aggregate::Axial);
    let v = Vec3::new(1.0, 0.0, 0.0);
    for path in paths() {
        let near = path.step(&f, &[Vec3::new(4.0, 0.0, 0.0)], v, Vec3::ZERO);
        assert!(
            near.v_ca.x > 0.0 && near.v_ref.x < 0.0,
            "{path:?}: decelerates"
        );
        assert!(near.diagnostics.motion_active && !near.diagnostics.command_active);
        let far = path.step(&f, &[Vec3::new(5.5, 0.0, 0.0)], v, Vec3::ZERO);
        assert_eq!(far.v_ca, Vec3::ZERO, "{path:?}: beyond b_o");
        // With a command the same point is inside (front = r_s).
        let cmd = path.step(&f, &[Vec3::new(5.5, 0.0, 0.0)], v, v);
        assert!(cmd.v_ca.x > 0.0);
    }
}

#[test]
fn oblique_wall_pushes_away_from_the_wall_and_keeps_the_tangential_part() {
    // A wall along x at y = -1.8 (to the right), command forward: the lateral
    // push is to the left (away from the wall is +y; v_ca points towards the
    // obstacle, so v_ca.y < 0 and v_ref.y > 0) and forward motion stays.
    let pts: Vec<Vec3> = (0..200)
        .flat_map(|i| (-5..=5).map(move |k| Vec3::new(-5.0 + i as f32 * 0.1, -1.8, k as f32 * 0.2)))
        .collect();
    let f = filter(Aggregate::Axial);
    for path in paths() {
        let out = path.step(
            &f,
            &pts,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.0, -0.5, 0.0),
        );
        assert!(
            out.v_ref.y > -0.5,
            "{path:?}: the push towards the wall is reduced {:?}",
            out.v_ref
        );
        // Only the wall points the command's path passes within
        // r_u + d_s + 0.2 m push since the pass amendment: v_ref = (0.32,
        // 0.24, 0), where the whole wall within 5 m gave (0.51, 0.62, 0).
        assert!(
            out.v_ref.x > 0.25,
            "{path:?}: keeps going along the wall {:?}",
            out.v_ref
        );
        assert!(
            out.v_ref.y > 0.0,
            "{path:?}: pushed off the wall {:?}",
            out.v_ref
        );
    }
}

#[test]
fn command_is_clamped_to_v_max_and_so_is_the_reference() {
    let f = filter(Aggregate::Axial);
    let out = f.step(&[], Vec3::ZERO, Vec3::new(10.0, 0.0, 0.0));
    assert!(out.diagnostics.command_clamped);
    assert!(close(out.v_in, Vec3::new(2.0, 0.0, 0.0), 1e-6));
    assert!(close(out.v_ref, Vec3::new(2.0, 0.0, 0.0), 1e-6));
    // A wall behind with the extremal rule would push v_ref past v_max.
    let f = filter(Aggregate::Extremal);
    let out = f.step(&wall_ahead(-1.2, 10), Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0));
    assert!(out.diagnostics.reference_clamped);
    assert!(out.v_ref.length() <= 2.0 + 1e-5);
}

#[test]
fn inner_front_is_clamped_below_the_outer_front_and_says_so() {
    let f = filter(Aggregate::Axial);
    // 5 m/s: d_min = 12.5 m > r_s - margin.
    let out = f.step(&[], Vec3::new(5.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
    assert!(out.diagnostics.clamped);
    let out = f.step(&[], Vec3::new(1.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
    assert!(!out.diagnostics.clamped);
}

#[test]
fn bad_points_are_skipped_counted_and_harmless() {
    let good = Vec3::new(1.5, 0.3, 0.0);
    let pts = vec![
        Vec3::new(f32::NAN, 0.0, 0.0),
        Vec3::new(0.0, f32::INFINITY, 0.0),
        Vec3::new(0.0, 0.0, f32::NEG_INFINITY),
        Vec3::ZERO,
        Vec3::new(1e-9, 0.0, 0.0),
        Vec3::new(1e30, 0.0, 0.0),
        Vec3::new(-2e6, 0.0, 0.0),
        good,
    ];
    for rule in Aggregate::ALL {
        let f = filter(rule);
        let clean = f.step_with(EvalPath::Reference, &[good], Vec3::ZERO, Vec3::X);
        for path in paths() {
            let out = path.step(&f, &pts, Vec3::ZERO, Vec3::X);
            let d = out.diagnostics;
            assert_eq!(
                (
                    d.skipped_nonfinite,
                    d.skipped_origin,
                    d.skipped_far,
                    d.points_used
                ),
                (3, 2, 2, 1),
                "{rule} {path:?}"
            );
            assert_eq!(d.points_skipped, 7);
            assert!(out.v_ca.is_finite() && out.v_ref.is_finite());
            assert!(close(out.v_ca, clean.v_ca, 1e-6), "{rule} {path:?}");
            assert_eq!(d.nearest.unwrap().index, 7);
        }
    }
}

#[test]
fn non_finite_velocity_or_command_brakes() {
    let f = filter(Aggregate::Axial);
    for (v, v_in) in [
        (Vec3::new(f32::NAN, 0.0, 0.0), Vec3::X),
        (Vec3::X, Vec3::new(0.0, f32::INFINITY, 0.0)),
    ] {
        for path in paths() {
            let out = path.step(&f, &wall_ahead(3.0, 3), v, v_in);
            assert!(out.diagnostics.invalid_input);
            assert_eq!(out.v_ref, Vec3::ZERO);
        }
    }
}

#[test]
fn mean_and_sum_rules() {
    // Two points on the axis: strengths 0.5 and 1 (inside the inner SEPF).
    let pts = [
        Vec3::new(5.5, 0.0, 0.0),
        Vec3::new(0.8, 0.0, 0.0),
        Vec3::new(20.0, 0.0, 0.0),
    ];
    for path in paths() {
        let sum = path.step(&filter(Aggregate::Sum), &pts, Vec3::ZERO, Vec3::X);
        assert!(
            close(sum.v_ca, Vec3::new(1.5, 0.0, 0.0), 1e-5),
            "{path:?} {:?}",
            sum.v_ca
        );
        let mean = path.step(&filter(Aggregate::Mean), &pts, Vec3::ZERO, Vec3::X);
        assert!(
            close(mean.v_ca, Vec3::new(0.75, 0.0, 0.0), 1e-5),
            "{path:?} {:?}",
            mean.v_ca
        );
    }
}

#[test]
fn nearest_point_and_limiting_direction_are_reported() {
    let pts = [
        Vec3::new(3.0, 4.0, 0.0),
        Vec3::new(0.0, -2.0, 0.0),
        Vec3::new(1.5, 0.0, 0.0),
    ];
    let f = filter(Aggregate::Axial);
    for path in paths() {
        let d = path.step(&f, &pts, Vec3::ZERO, Vec3::X).diagnostics;
        let n = d.nearest.unwrap();
        assert_eq!(n.index, 2, "{path:?}");
        assert!((n.distance - 1.5).abs() < 1e-6 && (n.clearance - 1.0).abs() < 1e-6);
        // The point straight ahead is the strongest (1.5 m on a 1..10 m ramp).
        assert!(
            close(d.limiting_direction.unwrap(), Vec3::X, 1e-6),
            "{path:?}"
        );
        assert_eq!(d.limiting_sepf, Some(sepf::SepfKind::Command));
    }
}

#[test]
fn frames_are_right_handed_and_match_body_axes_along_x() {
    let f = Frame::from_axis(Vec3::X);
    assert_eq!((f.d, f.e1, f.e2), (Vec3::X, Vec3::Y, Vec3::Z));
    let up = Frame::from_axis(Vec3::Z);
    assert!(close(up.e2, Vec3::X, 1e-6) && close(up.e1, -Vec3::Y, 1e-6));
    for d in [
        Vec3::new(1.0, 2.0, 3.0),
        Vec3::new(-1.0, 0.1, -5.0),
        Vec3::new(0.0, 1e-8, -1.0),
    ] {
        let d = d.normalize();
        let f = Frame::from_axis(d);
        assert!((f.e1.length() - 1.0).abs() < 1e-6 && (f.e2.length() - 1.0).abs() < 1e-6);
        assert!(
            f.d.dot(f.e1).abs() < 1e-6 && f.d.dot(f.e2).abs() < 1e-6 && f.e1.dot(f.e2).abs() < 1e-6
        );
        assert!(close(f.d.cross(f.e1), f.e2, 1e-5), "right-handed");
        let v = Vec3::new(0.3, -0.7, 1.1);
        assert!(close(f.to_body(f.to_local(v)), v, 1e-5));
    }
}

#[test]
fn frames_stay_orthonormal_next_to_the_vertical() {
    // Axes from 1e-6 to 2e-3 rad off straight down and up: e2 comes from a
    // tiny horizontal remainder there, and f32 rounding of d once left it
    // 4e-4 (and at 1e-6 rad 0.1) from orthogonal.
    for i in 1..=2000 {
        let t = i as f32 * 1e-6;
        for d in [Vec3::new(-t, -0.7 * t, -1.0), Vec3::new(0.3 * t, t, 1.0)] {
            let d = d.normalize();
            let f = Frame::from_axis(d);
            let worst = [f.d.dot(f.e1), f.d.dot(f.e2), f.e1.dot(f.e2)]
                .map(f32::abs)
                .into_iter()
                .fold(0.0, f32::max);
            assert!(worst < 1e-6, "d {d:?}: {f:?} off orthogonal by {worst}");
            assert!((f.e1.length() - 1.0).abs() < 1e-6 && (f.e2.length() - 1.0).abs() < 1e-6);
        }
    }
}

#[test]
fn super_ellipsoid_radius_along_axes_and_as_a_sphere() {
    let se = SuperEllipsoid {
        a_front: 10.0,
        a_back: 5.0,
        b: 4.0,
        c: 3.0,
    };
    for n in [2.0, 3.3, 4.0, 7.5] {
        assert!((se.radius(n, Vec3::X) - 10.0).abs() < 1e-5);
        assert!((se.radius(n, -Vec3::X) - 5.0).abs() < 1e-5);
        assert!((se.radius(n, Vec3::Y) - 4.0).abs() < 1e-5);
        assert!((se.radius(n, -Vec3::Z) - 3.0).abs() < 1e-5);
    }
    let sphere = SuperEllipsoid {
        a_front: 2.0,
        a_back: 2.0,
        b: 2.0,
        c: 2.0,
    };
    let u = Vec3::new(1.0, -2.0, 0.5).normalize();
    assert!((sphere.radius(2.0, u) - 2.0).abs() < 1e-5);
    // Flatter tips (larger n) reach farther along a diagonal.
    let diag = Vec3::new(1.0, 1.0, 0.0).normalize();
    assert!(sphere.radius(4.0, diag) > sphere.radius(2.0, diag) + 0.1);
}

#[test]
fn auto_path_goes_parallel_only_above_the_crossover() {
    let f = filter(Aggregate::Axial).with_parallel_min_points(100);
    let small = f.step(&wall_ahead(3.0, 2), Vec3::X, Vec3::X);
    assert_eq!(small.diagnostics.path, EvalPath::Batched);
    let big = f.step(&wall_ahead(3.0, 10), Vec3::X, Vec3::X);
    assert_eq!(big.diagnostics.path, EvalPath::Parallel);
}

#[test]
fn a_finite_velocity_whose_length_overflows_brakes() {
    // Found by fuzzing: |v| overflowed to infinity and the reference gave NaN.
    let f = filter(Aggregate::Axial);
    for path in paths() {
        let v = Vec3::new(-1.3e36, -3.3e34, 0.0);
        let out = path.step(&f, &wall_ahead(3.0, 3), v, Vec3::X);
        assert!(out.diagnostics.invalid_input, "{path:?}");
        assert_eq!(out.v_ref, Vec3::ZERO);
        assert!(out.v_ca.is_finite());
    }
}

/// A post (a short vertical line of points) at `(x, y)`, from z = -0.4 to 0.4.
fn post(x: f32, y: f32) -> Vec<Vec3> {
    (-4..=4).map(|k| Vec3::new(x, y, k as f32 * 0.1)).collect()
}

#[test]
fn a_gap_narrower_than_the_inner_width_is_a_pinch_and_holds_the_vehicle() {
    // Defaults: inner width r_u + d_s = 1 m; at 0.3 m/s the inner front is
    // 1.05 m. Two posts 0.6 m ahead, 0.7 m either side: both inside the
    // inner surface, ahead, one on each side. Plain axial would brake only
    // by cos(49 deg) of the command and let the lateral pushes cancel, so
    // the vehicle would creep into a 1.4 m gap with 1 m of vehicle.
    let mut pts = post(0.6, 0.7);
    pts.extend(post(0.6, -0.75));
    let f = filter(Aggregate::Axial);
    let v = Vec3::new(0.3, 0.0, 0.0);
    let v_in = Vec3::new(2.0, 0.0, 0.0);
    for path in paths() {
        let out = path.step(&f, &pts, v, v_in);
        assert!(
            close(out.v_ref, Vec3::ZERO, 1e-5),
            "{path:?}: a pinch holds the vehicle {:?}",
            out.v_ref
        );
    }
    // The same posts 1.6 m either side (a 3.2 m gap): outside the inner
    // surface, no pinch, the vehicle goes on.
    let mut wide = post(0.6, 1.6);
    wide.extend(post(0.6, -1.6));
    for path in paths() {
        let out = path.step(&f, &wide, v, v_in);
        assert!(
            out.v_ref.x > 0.1,
            "{path:?}: a wide gap is no pinch {:?}",
            out.v_ref
        );
    }
}

#[test]
fn a_pinch_lets_the_vehicle_back_out() {
    // Held between the posts, the pilot reverses: they are behind the
    // command SEPF now, no pinch, and the reference follows the command.
    let mut pts = post(0.6, 0.7);
    pts.extend(post(0.6, -0.75));
    let f = filter(Aggregate::Axial);
    for path in paths() {
        let out = path.step(&f, &pts, Vec3::ZERO, Vec3::new(-1.0, 0.0, 0.0));
        assert!(
            out.v_ref.x < -0.9,
            "{path:?}: backs out of the pinch {:?}",
            out.v_ref
        );
    }
}

#[test]
fn one_post_inside_the_inner_surface_is_no_pinch_and_pushes_aside() {
    // One post ahead to the left, inside the inner surface: it brakes by its
    // component along the command and pushes right; nothing holds.
    let pts = post(0.6, 0.7);
    let f = filter(Aggregate::Axial);
    for path in paths() {
        let out = path.step(&f, &pts, Vec3::new(0.3, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0));
        assert!(out.v_ref.y < -0.5, "{path:?}: pushed right {:?}", out.v_ref);
        assert!(out.v_ref.x > 0.1, "{path:?}: not held {:?}", out.v_ref);
    }
}

/// Flat ground (or a ceiling) at height `z` (negative: below), a grid
/// 0.25 m apart over 20 m x 20 m centred under the vehicle.
fn plane_at(z: f32) -> Vec<Vec3> {
    (0..81)
        .flat_map(|i| {
            (0..81).map(move |j| Vec3::new(-10.0 + i as f32 * 0.25, -10.0 + j as f32 * 0.25, z))
        })
        .collect()
}

#[test]
fn level_flight_over_flat_ground_keeps_the_command_exactly() {
    // The reproduction of issue #12: ground 1.5 m below, v = (0.5, 0, 0),
    // v_in = (1, 0, 0) gave v_ref = (0.33, 0, 0.875) before the pass
    // amendment. From r_u + d_s + PASS_RAMP_M = 1.2 m up, no ground point is
    // passed within 1.2 m: the command passes unchanged, at any speed, on
    // every path; so does a ceiling, and both at once (under a bridge).
    let f = filter(Aggregate::Axial);
    for h in [1.2, 1.5, 4.0] {
        let mut bridge = plane_at(-h);
        bridge.extend(plane_at(h));
        for pts in [plane_at(-h), plane_at(h), bridge] {
            for (v, v_in) in [
                (Vec3::new(0.5, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0)),
                (Vec3::new(2.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0)),
                (Vec3::new(1.0, 1.0, 0.0), Vec3::new(0.0, 1.5, 0.0)),
            ] {
                for path in paths() {
                    let out = path.step(&f, &pts, v, v_in);
                    assert_eq!(out.v_ca, Vec3::ZERO, "{path:?} h = {h}: {:?}", out.v_ref);
                    assert_eq!(out.v_ref, out.v_in, "{path:?} h = {h}");
                    // The shape still sees the ground: the diagnostics say so.
                    assert!(out.diagnostics.points_active > 0);
                }
            }
        }
    }
}

#[test]
fn ground_passed_closer_than_the_safety_tube_still_counts() {
    // At 1.1 m (between r_u + d_s = 1 m and 1.2 m) the ground is partly
    // weighed and pushes up a little; at 0.9 m it is a full obstacle, as
    // unamended: brakes and pushes up.
    let f = filter(Aggregate::Axial);
    let (v, v_in) = (Vec3::new(1.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
    for path in paths() {
        let partly = path.step(&f, &plane_at(-1.1), v, v_in);
        let fully = path.step(&f, &plane_at(-0.9), v, v_in);
        assert!(partly.v_ref.z > 0.0, "{path:?}: {:?}", partly.v_ref);
        assert!(
            fully.v_ref.z > partly.v_ref.z,
            "{path:?}: {:?}",
            fully.v_ref
        );
        assert!(
            fully.v_ref.x < partly.v_ref.x,
            "{path:?}: {:?}",
            fully.v_ref
        );
    }
}

#[test]
fn descending_onto_the_ground_brakes_as_unamended() {
    // Straight down at 1 m/s, ground 1.05 m below: the point below is on
    // the path, inside the inner front (1 m + d_min 0.5 m): full braking.
    // The ground far to the side is passed beyond 1.2 m and has no weight,
    // which does not change the braking (the point below is the strongest).
    let f = filter(Aggregate::Axial);
    let v = Vec3::new(0.0, 0.0, -1.0);
    for path in paths() {
        let out = path.step(&f, &plane_at(-1.05), v, v);
        assert!(out.v_ref.z.abs() < 1e-4, "{path:?}: stops {:?}", out.v_ref);
        assert!(
            out.v_ref.truncate().length() < 1e-4,
            "{path:?}: {:?}",
            out.v_ref
        );
    }
    // A shallow descent (10 deg) over ground 1.5 m below: the path meets
    // the ground 8.5 m ahead, so the ground ahead counts and slows it.
    let d = Vec3::new(10f32.to_radians().cos(), 0.0, -(10f32.to_radians().sin()));
    for path in paths() {
        let out = path.step(&f, &plane_at(-1.5), 2.0 * d, 2.0 * d);
        assert!(out.v_ref.dot(d) < 1.9, "{path:?}: slows {:?}", out.v_ref);
        assert!(
            out.v_ref.z > out.v_in.z,
            "{path:?}: sinks less {:?}",
            out.v_ref
        );
    }
}

#[test]
fn a_step_or_a_slope_ahead_over_ground_still_brakes() {
    // Ground 1.5 m below, and ahead at 3 m a step up to 0.5 m below the
    // vehicle (its face and top): the path passes the step within r_u + d_s,
    // so the step brakes the vehicle and pushes it up, while the flat
    // ground before it has no weight.
    let mut pts: Vec<Vec3> = plane_at(-1.5).into_iter().filter(|p| p.x < 3.0).collect();
    for i in 0..=40 {
        for j in -20..=20 {
            pts.push(Vec3::new(3.0 + i as f32 * 0.25, j as f32 * 0.25, -0.5));
        }
        for k in 0..=4 {
            pts.push(Vec3::new(
                3.0,
                (i - 20) as f32 * 0.25,
                -1.5 + k as f32 * 0.25,
            ));
        }
    }
    let f = filter(Aggregate::Axial);
    let v = Vec3::new(1.0, 0.0, 0.0);
    let flat = filter(Aggregate::Axial).step(&plane_at(-1.5), v, v);
    assert_eq!(flat.v_ref, v);
    for path in paths() {
        let out = path.step(&f, &pts, v, v);
        assert!(out.v_ref.x < 0.9, "{path:?}: brakes {:?}", out.v_ref);
        assert!(out.v_ref.z > 0.05, "{path:?}: pushed up {:?}", out.v_ref);
    }
}

#[test]
fn a_post_beside_the_path_acts_only_within_the_safety_tube() {
    // A post 3 m ahead, passed at 1.3 m: no weight, the command passes; at
    // 0.8 m it brakes and pushes aside (away from the post: v_ref.y < 0).
    let f = filter(Aggregate::Axial);
    let v = Vec3::new(1.0, 0.0, 0.0);
    for path in paths() {
        let clear = path.step(&f, &post(3.0, 1.3), v, v);
        assert_eq!(clear.v_ref, v, "{path:?}");
        let near = path.step(&f, &post(3.0, 0.8), v, v);
        assert!(near.v_ref.x < 0.95, "{path:?}: {:?}", near.v_ref);
        assert!(near.v_ref.y < -0.05, "{path:?}: {:?}", near.v_ref);
    }
}

#[test]
fn pass_weight_is_one_in_the_tube_zero_beyond_the_ramp_and_linear_in_the_square() {
    use sepf::geometry::{pass_distance2, PassGate, PASS_RAMP_M};
    let gate = PassGate::new(0.5, 0.5);
    assert_eq!(gate.weight(0.0), 1.0);
    assert_eq!(gate.weight(0.99 * 0.99), 1.0);
    assert_eq!(gate.weight(1.0), 1.0);
    let far = 1.0 + PASS_RAMP_M;
    assert_eq!(gate.weight(far * far), 0.0);
    assert_eq!(gate.weight(4.0), 0.0);
    let mid = (1.0 + far * far) / 2.0;
    assert!((gate.weight(mid) - 0.5).abs() < 1e-5);
    // Ahead: the lateral offset; behind: the distance now; equal at x = 0.
    assert_eq!(pass_distance2(Vec3::new(3.0, 1.0, 2.0), 14.0), 5.0);
    assert_eq!(pass_distance2(Vec3::new(-3.0, 1.0, 2.0), 14.0), 14.0);
    assert_eq!(pass_distance2(Vec3::new(0.0, 1.0, 2.0), 5.0), 5.0);
}
