//! The fast paths agree with the plain reference to 1e-5 relative, on random
//! clouds full of awkward values, for every rule and several exponents; and
//! the `axial` rule is yaw-equivariant.

use proptest::prelude::*;
use sepf::{Aggregate, EvalPath, Filter, LaneImpl, Params, StepOutput, Vec3};

/// Every lane impl this CPU has, `Auto` (the widest) first.
fn lane_impls() -> Vec<LaneImpl> {
    LaneImpl::ALL
        .into_iter()
        .filter(|l| l.is_available())
        .collect()
}

/// `f` on every lane impl this CPU has.
fn on_every_impl(f: &Filter) -> Vec<Filter> {
    lane_impls()
        .into_iter()
        .map(|l| f.clone().with_lanes(l).unwrap())
        .collect()
}

fn coord() -> impl Strategy<Value = f32> {
    prop_oneof![
        20 => -12.0f32..12.0,
        4 => -3.0f32..3.0,
        1 => Just(0.0f32),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(1e30f32),
        1 => Just(-3e38f32),
        1 => Just(1e-9f32),
    ]
}

fn point() -> impl Strategy<Value = Vec3> {
    prop_oneof![
        30 => (-12.0f32..12.0, -12.0f32..12.0, -6.0f32..6.0).prop_map(|(x, y, z)| Vec3::new(x, y, z)),
        3 => (coord(), coord(), coord()).prop_map(|(x, y, z)| Vec3::new(x, y, z)),
        1 => Just(Vec3::ZERO),
    ]
}

fn velocity() -> impl Strategy<Value = Vec3> {
    prop_oneof![
        6 => (-2.0f32..2.0, -2.0f32..2.0, -1.0f32..1.0).prop_map(|(x, y, z)| Vec3::new(x, y, z)),
        1 => Just(Vec3::ZERO),
        1 => (0.0f32..3.0).prop_map(|x| Vec3::new(x, 0.0, 0.0)),
        1 => (-2.0f32..2.0).prop_map(|z| Vec3::new(0.0, 0.0, z)),
    ]
}

fn rule() -> impl Strategy<Value = Aggregate> {
    prop_oneof![
        Just(Aggregate::Axial),
        Just(Aggregate::Extremal),
        Just(Aggregate::Sum),
        Just(Aggregate::Mean)
    ]
}

fn exponent() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(2.0f32),
        Just(3.3),
        Just(4.0),
        Just(7.5),
        Just(6.0),
        Just(8.0),
        Just(11.7),
        Just(12.0)
    ]
}

/// The scale an error is relative to: the largest SEPF magnitude (every
/// vector is at most that long); for `sum`, that times the vectors summed.
fn scale(out: &StepOutput, v: Vec3, rule: Aggregate) -> f32 {
    let m = out.v_in.length().max(v.length()).max(1e-3);
    match rule {
        Aggregate::Sum => m * (2 * out.diagnostics.points_active).max(1) as f32,
        _ => m,
    }
}

fn assert_agree(reference: &StepOutput, other: &StepOutput, v: Vec3, rule: Aggregate) {
    let tol = 1e-5 * scale(reference, v, rule);
    let d = (reference.v_ca - other.v_ca).abs().max_element();
    assert!(
        d <= tol,
        "{:?} v_ca {:?} vs reference {:?} (diff {d}, tol {tol})",
        other.diagnostics.path,
        other.v_ca,
        reference.v_ca
    );
    let dr = (reference.v_ref - other.v_ref).abs().max_element();
    assert!(
        dr <= tol,
        "{:?} v_ref {:?} vs {:?}",
        other.diagnostics.path,
        other.v_ref,
        reference.v_ref
    );
    let (a, b) = (&reference.diagnostics, &other.diagnostics);
    assert_eq!(a.point_accounting(), b.point_accounting());
    // Points within rounding of an outer surface may count on one path only.
    assert!(a.points_active.abs_diff(b.points_active) <= 1 + a.points_active / 100);
    assert_eq!(
        (a.clamped, a.command_active, a.motion_active),
        (b.clamped, b.command_active, b.motion_active)
    );
    match (a.nearest, b.nearest) {
        (Some(x), Some(y)) => assert!((x.distance - y.distance).abs() <= 1e-5 * x.distance),
        (x, y) => assert_eq!(x.is_none(), y.is_none()),
    }
    assert!((a.limiting_strength - b.limiting_strength).abs() <= 1e-4);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn all_paths_agree_with_the_reference(
        points in prop::collection::vec(point(), 0..300),
        v in velocity(),
        v_in in velocity(),
        n in exponent(),
        rule in rule(),
    ) {
        let f = Filter::new(Params { n, aggregate: rule, ..Params::default() }).unwrap();
        let reference = f.step_with(EvalPath::Reference, &points, v, v_in);
        assert_agree(&reference, &f.step_with(EvalPath::Scalar, &points, v, v_in), v, rule);
        for f in on_every_impl(&f) {
            for path in [EvalPath::Batched, EvalPath::Parallel] {
                let out = f.step_with(path, &points, v, v_in);
                assert_agree(&reference, &out, v, rule);
            }
        }
    }

    /// The 16-lane AVX-512 path and the 8-lane ones give the same outputs
    /// (to the rounding of their reciprocal estimates), tails that are not
    /// a multiple of 16 and NaN/inf points included.
    #[test]
    fn sixteen_and_eight_lanes_agree(
        points in prop::collection::vec(point(), 0..200),
        v in velocity(),
        v_in in velocity(),
        n in exponent(),
        rule in rule(),
    ) {
        let f = Filter::new(Params { n, aggregate: rule, ..Params::default() }).unwrap();
        assert_lanes_agree(&f, &points, v, v_in, rule);
    }

    #[test]
    fn axial_is_yaw_equivariant(
        points in prop::collection::vec(
            (-10.0f32..10.0, -10.0f32..10.0, -3.0f32..3.0).prop_map(|(x, y, z)| Vec3::new(x, y, z)), 1..200),
        v in velocity(),
        v_in in velocity(),
        yaw in -std::f32::consts::PI..std::f32::consts::PI,
    ) {
        // The specification takes the lateral frame of a vertical axis from body x, which
        // does not turn with the problem: with n != 2 the lateral section is a
        // squircle, so equivariance cannot hold there (found by this test).
        let vertical = |w: Vec3| w.length() > 1e-3 && w.truncate().length() < 1e-3 * w.length();
        prop_assume!(!vertical(v) && !vertical(v_in));
        let f = Filter::new(Params::default()).unwrap();
        let rot = glam::Quat::from_rotation_z(yaw);
        let out = f.step_with(EvalPath::Reference, &points, v, v_in);
        let rotated: Vec<Vec3> = points.iter().map(|p| rot * *p).collect();
        let out_r = f.step_with(EvalPath::Batched, &rotated, rot * v, rot * v_in);
        let tol = 1e-4 * v.length().max(v_in.length()).max(1e-3);
        prop_assert!((rot * out.v_ca - out_r.v_ca).abs().max_element() <= tol,
            "v_ca {:?} rotated {:?} vs {:?}", out.v_ca, rot * out.v_ca, out_r.v_ca);
        prop_assert!((rot * out.v_ref - out_r.v_ref).abs().max_element() <= tol);
    }
}

/// Points of a plane `z = h` (ground below, ceiling above) whose height and
/// tilt put many of its points inside the pass ramp (`r_u + d_s` = 1 m to
/// 1.2 m off the path): where the pass weight is between 0 and 1, and on
/// both sides of `x = 0` where the pass distance changes formula.
fn surface() -> impl Strategy<Value = Vec<Vec3>> {
    (
        prop_oneof![0.8f32..1.3, -1.3f32..-0.8, Just(1.0f32), Just(-1.2f32)],
        -0.3f32..0.3,
        prop::collection::vec((-8.0f32..8.0, -8.0f32..8.0), 1..250),
    )
        .prop_map(|(h, slope, xy)| {
            xy.into_iter()
                .map(|(x, y)| Vec3::new(x, y, h + slope * x))
                .collect()
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// The pass amendment on every path: ground and ceiling planes, level
    /// or tilted, many of their points inside the pass ramp, any velocity
    /// and command (level flight, descents, climbs, sideways).
    #[test]
    fn all_paths_agree_on_ground_and_ceiling_in_the_pass_ramp(
        planes in prop::collection::vec(surface(), 1..3),
        v in velocity(),
        v_in in velocity(),
        n in exponent(),
    ) {
        let points: Vec<Vec3> = planes.into_iter().flatten().collect();
        let rule = Aggregate::Axial;
        let f = Filter::new(Params { n, aggregate: rule, ..Params::default() }).unwrap();
        let reference = f.step_with(EvalPath::Reference, &points, v, v_in);
        assert_agree(&reference, &f.step_with(EvalPath::Scalar, &points, v, v_in), v, rule);
        for f in on_every_impl(&f) {
            for path in [EvalPath::Batched, EvalPath::Parallel] {
                assert_agree(&reference, &f.step_with(path, &points, v, v_in), v, rule);
            }
        }
        assert_lanes_agree(&f, &points, v, v_in, rule);
    }
}

/// Clouds bigger than one rayon block, so the parallel merge is exercised.
#[test]
fn parallel_merge_agrees_on_large_clouds() {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let points: Vec<Vec3> = (0..70_000)
        .map(|i| {
            if i % 997 == 0 {
                Vec3::new(f32::NAN, 1.0, 1.0)
            } else {
                Vec3::new(
                    next() * 24.0 - 12.0,
                    next() * 24.0 - 12.0,
                    next() * 12.0 - 6.0,
                )
            }
        })
        .collect();
    for rule in Aggregate::ALL {
        for n in [4.0, 3.3] {
            let f = Filter::new(Params {
                n,
                aggregate: rule,
                ..Params::default()
            })
            .unwrap();
            let v = Vec3::new(1.2, 0.4, -0.1);
            let v_in = Vec3::new(1.5, -0.5, 0.2);
            let reference = f.step_with(EvalPath::Reference, &points, v, v_in);
            for f in on_every_impl(&f) {
                for path in [EvalPath::Batched, EvalPath::Parallel] {
                    assert_agree(&reference, &f.step_with(path, &points, v, v_in), v, rule);
                }
            }
            assert_eq!(reference.diagnostics.skipped_nonfinite, 71);
        }
    }
}

/// The widest lane impl against every other one on the same input: the
/// same counts, nearest point and flags, `v_ca`/`v_ref` within 2e-6 of the
/// scale (the impls differ only in their 12- vs 14-bit reciprocal
/// estimates, refined by Newton steps, and in fused vs unfused products).
fn assert_lanes_agree(f: &Filter, points: &[Vec3], v: Vec3, v_in: Vec3, rule: Aggregate) {
    let wide = f.clone().with_lanes(LaneImpl::Auto).unwrap();
    let want = wide.step_with(EvalPath::Batched, points, v, v_in);
    for other in lane_impls() {
        let g = f.clone().with_lanes(other).unwrap();
        for path in [EvalPath::Batched, EvalPath::Parallel] {
            let got = g.step_with(path, points, v, v_in);
            let tol = 2e-6 * scale(&want, v, rule);
            let d = (want.v_ca - got.v_ca)
                .abs()
                .max_element()
                .max((want.v_ref - got.v_ref).abs().max_element());
            let what = format!(
                "{} vs {other} {path:?}, {} points",
                wide.lanes(),
                points.len()
            );
            assert!(
                d <= tol,
                "{what}: {:?} vs {:?} (diff {d}, tol {tol})",
                want.v_ca,
                got.v_ca
            );
            let (a, b) = (&want.diagnostics, &got.diagnostics);
            assert_eq!(a.point_accounting(), b.point_accounting(), "{what}");
            assert!(
                a.points_active.abs_diff(b.points_active) <= 1 + a.points_active / 1000,
                "{what}"
            );
            assert_eq!(
                (a.clamped, a.command_active, a.motion_active),
                (b.clamped, b.command_active, b.motion_active),
                "{what}"
            );
            match (a.nearest, b.nearest) {
                (Some(x), Some(y)) => {
                    assert!(
                        (x.distance - y.distance).abs() <= 1e-6 * x.distance,
                        "{what}"
                    )
                }
                (x, y) => assert_eq!(x.is_none(), y.is_none(), "{what}"),
            }
            assert!(
                (a.limiting_strength - b.limiting_strength).abs() <= 2e-6,
                "{what}"
            );
        }
    }
}

/// Every length from 0 to 100 (every tail of a 16-lane and an 8-lane
/// group, several groups), NaN/inf/far/origin points at varying lanes.
#[test]
fn sixteen_and_eight_lanes_agree_on_every_tail() {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let cloud: Vec<Vec3> = (0..100)
        .map(|i| match i % 23 {
            5 => Vec3::new(f32::NAN, 1.0, 0.0),
            11 => Vec3::new(0.5, f32::INFINITY, 0.0),
            17 => Vec3::new(0.0, 0.0, f32::NEG_INFINITY),
            19 => Vec3::ZERO,
            21 => Vec3::new(3e30, 1.0, 1.0),
            _ => Vec3::new(next() * 8.0 - 2.0, next() * 8.0 - 4.0, next() * 4.0 - 2.0),
        })
        .collect();
    let v = Vec3::new(1.2, 0.4, -0.1);
    let v_in = Vec3::new(1.5, -0.5, 0.2);
    for rule in Aggregate::ALL {
        for n in [4.0, 3.3, 6.0] {
            let f = Filter::new(Params {
                n,
                aggregate: rule,
                ..Params::default()
            })
            .unwrap();
            for len in 0..=cloud.len() {
                // Both the start and the end of the cloud, so the bad
                // points fall in different lanes.
                assert_lanes_agree(&f, &cloud[..len], v, v_in, rule);
                assert_lanes_agree(&f, &cloud[cloud.len() - len..], v, v_in, rule);
            }
        }
    }
}
