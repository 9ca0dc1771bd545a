//! The plain scalar reference: docs/specification.md transcribed line by line, `powf` for
//! every power, one point at a time, one rule at a time. Written to be read;
//! the tests trust it and hold the fast paths to it. It is also the `naive`
//! variant of `sepf-bench kernel`: what a direct port of the paper gives.

use crate::geometry::{pass_distance2, pinch_weight, PassGate, Sepf, SepfKind};
use crate::output::{Diagnostics, EvalPath, NearestPoint, StepOutput};
use crate::params::Aggregate;
use crate::setup::StepSetup;
use glam::Vec3;

/// Points farther than this from the vehicle (m) are garbage from any real
/// sensor: skipped and counted as `skipped_far`.
pub const FAR_LIMIT_M: f32 = 1.0e6;

/// Points closer than this to the vehicle centre (m) have no direction:
/// skipped and counted as `skipped_origin`.
pub const ORIGIN_LIMIT_M: f32 = 1.0e-6;

/// Why a point was left out of the step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Skip {
    /// A coordinate is NaN or infinite (`skipped_nonfinite`).
    NonFinite,
    /// Within [`ORIGIN_LIMIT_M`] of the vehicle centre: no direction
    /// (`skipped_origin`).
    Origin,
    /// Outside every outer super-ellipsoid: it cannot contribute
    /// (`skipped_far`).
    Far,
}

/// Classifies a point: `Ok(r)` with its distance when it is used.
pub fn classify(p: Vec3) -> Result<f32, Skip> {
    if !p.is_finite() {
        return Err(Skip::NonFinite);
    }
    let r = p.length();
    if !r.is_finite() || r > FAR_LIMIT_M {
        return Err(Skip::Far);
    }
    if r < ORIGIN_LIMIT_M {
        return Err(Skip::Origin);
    }
    Ok(r)
}

/// The strength in [0, 1] of point `p` (at distance `r`) in `sepf`:
/// 0 outside the outer surface, 1 inside the inner one, linear between.
pub fn strength(sepf: &Sepf, n: f32, p: Vec3, r: f32) -> f32 {
    strength_and_inner_radius(sepf, n, p, r).0
}

/// The strength (see [`strength`]) and the inner radius `R_i` along `p`,
/// which the step needs again for the inner depth `(r / R_i)^n`.
fn strength_and_inner_radius(sepf: &Sepf, n: f32, p: Vec3, r: f32) -> (f32, f32) {
    let u = p / r;
    let local = sepf.frame.to_local(u);
    let r_o = sepf.outer.radius(n, local);
    let r_i = sepf.inner.radius(n, local);
    let k = if r >= r_o {
        0.0
    } else if r <= r_i {
        1.0
    } else {
        (r_o - r) / (r_o - r_i)
    };
    (k, r_i)
}

/// The vector `w` of point `p` in `sepf` (docs/specification.md, "The vector
/// of one point").
pub fn point_vector(sepf: &Sepf, n: f32, p: Vec3) -> Vec3 {
    match classify(p) {
        Ok(r) => sepf.magnitude * strength(sepf, n, p, r) * (p / r),
        Err(_) => Vec3::ZERO,
    }
}

/// One step evaluated the plain way.
pub fn step(setup: &StepSetup, points: &[Vec3]) -> StepOutput {
    let n = setup.params.n;
    let sepfs: Vec<&Sepf> = setup.sepfs().collect();
    let mut diag = setup.diagnostics(EvalPath::Reference);
    let gate = PassGate::new(setup.params.r_u, setup.params.d_s);
    let axial_weights = setup.params.aggregate == Aggregate::Axial;

    // Every used point gives one vector per existing SEPF.
    let mut vectors: Vec<PointVector> = Vec::new();
    let mut nearest: Option<(f32, usize)> = None;
    let mut limiting: Option<(f32, usize, SepfKind)> = None;
    for (index, &p) in points.iter().enumerate() {
        let r = match classify(p) {
            Ok(r) => r,
            Err(Skip::NonFinite) => {
                diag.skipped_nonfinite += 1;
                continue;
            }
            Err(Skip::Origin) => {
                diag.skipped_origin += 1;
                continue;
            }
            Err(Skip::Far) => {
                diag.skipped_far += 1;
                continue;
            }
        };
        diag.points_used += 1;
        if nearest.is_none_or(|(best, _)| r < best) {
            nearest = Some((r, index));
        }
        let mut active = false;
        for (s, sepf) in sepfs.iter().enumerate() {
            let (k, r_i) = strength_and_inner_radius(sepf, n, p, r);
            if k > 0.0 {
                active = true;
                if limiting.is_none_or(|(best, _, _)| k > best) {
                    limiting = Some((k, index, sepf.kind));
                }
            }
            // What only `axial` reads, and only of a vector that is not
            // zero (a zero `w` adds nothing whatever its weights): the
            // inner depth S_i = (r / R_i)^n, below 1 inside the inner
            // surface, for the pinch weight (0 for any S_i >= 1, so the
            // power is taken only inside), and the pass weight. Worked out
            // for every point and rule, they made this path 25-40 % slower.
            let (s_i, pass) = if axial_weights && k > 0.0 {
                let s_i = if r < r_i { (r / r_i).powf(n) } else { 1.0 };
                (
                    s_i,
                    gate.weight(pass_distance2(sepf.frame.to_local(p), r * r)),
                )
            } else {
                (1.0, 1.0)
            };
            vectors.push(PointVector {
                sepf: s,
                w: sepf.magnitude * k * (p / r),
                s_i,
                pass,
            });
        }
        if active {
            diag.points_active += 1;
        }
    }
    finish_diagnostics(&mut diag, setup, points, nearest, limiting);

    let v_ca = if setup.invalid_input {
        Vec3::ZERO
    } else {
        aggregate(setup, &sepfs, &vectors)
    };
    let (v_ref, reference_clamped) = setup.reference(v_ca);
    diag.reference_clamped = reference_clamped;
    StepOutput {
        v_ca,
        v_ref,
        v_in: setup.v_in,
        diagnostics: diag,
    }
}

/// The rule's combination of every point vector (`v_ca`, m/s).
fn aggregate(setup: &StepSetup, sepfs: &[&Sepf], vectors: &[PointVector]) -> Vec3 {
    match setup.params.aggregate {
        Aggregate::Axial => axial(setup, sepfs, vectors),
        Aggregate::Extremal => extremal(vectors.iter().map(|v| v.w)),
        Aggregate::Sum => vectors.iter().map(|v| v.w).sum(),
        Aggregate::Mean => {
            let nonzero: Vec<Vec3> = vectors
                .iter()
                .map(|v| v.w)
                .filter(|w| *w != Vec3::ZERO)
                .collect();
            if nonzero.is_empty() {
                Vec3::ZERO
            } else {
                nonzero.iter().sum::<Vec3>() / nonzero.len() as f32
            }
        }
    }
}

/// The skip total, the nearest point and the limiting point (strength,
/// point index, SEPF) into `diag`.
fn finish_diagnostics(
    diag: &mut Diagnostics,
    setup: &StepSetup,
    points: &[Vec3],
    nearest: Option<(f32, usize)>,
    limiting: Option<(f32, usize, SepfKind)>,
) {
    diag.points_skipped = diag.skipped_nonfinite + diag.skipped_origin + diag.skipped_far;
    diag.nearest = nearest.map(|(distance, index)| NearestPoint {
        index,
        point: points[index],
        distance,
        clearance: distance - setup.params.r_u,
    });
    if let Some((k, index, kind)) = limiting {
        diag.limiting_strength = k;
        diag.limiting_direction = Some(points[index].normalize());
        diag.limiting_sepf = Some(kind);
    }
}

/// The vector of one used point in one SEPF, with what the `axial`
/// amendments read.
struct PointVector {
    /// Index of the SEPF in the step's list.
    sepf: usize,
    /// `w = m k u`, m/s.
    w: Vec3,
    /// The inner depth `S_i = (r / R_i)^n` (1 outside the inner surface).
    s_i: f32,
    /// The pass weight in [0, 1] (`geometry::PassGate`).
    pass: f32,
}

/// Per component: the largest positive and the most negative value (0 when
/// there is none of that sign).
fn extremes(vectors: impl Iterator<Item = Vec3>) -> (Vec3, Vec3) {
    let mut hi = Vec3::ZERO;
    let mut lo = Vec3::ZERO;
    for w in vectors {
        hi = hi.max(w);
        lo = lo.min(w);
    }
    (hi, lo)
}

/// Per component: the largest positive plus the most negative value.
fn extremal(vectors: impl Iterator<Item = Vec3>) -> Vec3 {
    let (hi, lo) = extremes(vectors);
    hi + lo
}

/// The `axial` rule: in each SEPF's own frame, braking along the axis (never
/// pushing forward) plus the lateral extremes; then the SEPFs combined with
/// the extremal rule per axis of the command SEPF's frame.
///
/// Amended by the **pinch** (docs/specification.md, "The pinch"): points inside the
/// inner surface and ahead that squeeze from both sides of a lateral axis
/// (weighted by `geometry::pinch_weight`) brake by the squeeze `P` and take
/// `P` off that axis's lateral push.
///
/// And by the **pass distance** (docs/specification.md, "The pass
/// distance"): each vector counts times its pass weight, so the points of a
/// surface the path runs parallel to, beyond `r_u + d_s + PASS_RAMP_M`,
/// count for nothing.
fn axial(setup: &StepSetup, sepfs: &[&Sepf], vectors: &[PointVector]) -> Vec3 {
    let Some(frame) = setup.combination_frame() else {
        return Vec3::ZERO;
    };
    let per_sepf = sepfs.iter().enumerate().map(|(s, sepf)| {
        let f = sepf.frame;
        // (w, the point's direction u, both in the SEPF's frame, and its
        // pinch weight) of every point, worked out once.
        let mine: Vec<(Vec3, Vec3, f32)> = vectors
            .iter()
            .filter(|v| v.sepf == s)
            .map(|v| {
                let w = v.pass * v.w;
                let u = f.to_local(w.normalize_or_zero());
                (f.to_local(w), u, pinch_weight(v.s_i, u.x))
            })
            .collect();
        let along = mine.iter().map(|(w, _, _)| w.x).fold(0.0f32, f32::max);
        let lateral = extremal(mine.iter().map(|(w, _, _)| Vec3::new(0.0, w.y, w.z)));
        // Each point squeezes along e_j by g w_j |u_j|: by how much it
        // points along that axis, so a wall beside the vehicle that spans
        // its height hardly squeezes vertically.
        let (hi, lo) = extremes(
            mine.iter()
                .map(|(w, u, g)| Vec3::new(0.0, g * w.y * u.y.abs(), g * w.z * u.z.abs())),
        );
        // The squeeze per lateral axis: the weaker of the two sides.
        let squeeze = hi.min(-lo);
        let p = squeeze.y.max(squeeze.z);
        let along = if p > 0.0 {
            (along + p).min(sepf.magnitude)
        } else {
            along
        };
        let ease = |l: f32, p: f32| {
            if p > 0.0 {
                (l.abs() - p).max(0.0).copysign(l)
            } else {
                l
            }
        };
        let v_sepf =
            along * f.d + ease(lateral.y, squeeze.y) * f.e1 + ease(lateral.z, squeeze.z) * f.e2;
        frame.to_local(v_sepf)
    });
    frame.to_body(extremal(per_sepf))
}
