//! One SEPF: an axis, its lateral frame, and the outer and inner
//! super-ellipsoids made of a front and a back half (docs/specification.md,
//! "One super-ellipsoid made of two halves").

use glam::Vec3;

/// Speeds (m/s) at or below this are "no command" / "not moving".
pub const EPS_SPEED: f32 = 1e-3;

/// How deep inside the inner surface a point counts fully for a pinch, as
/// `S_i = (r / R_i)^n`: the weight ramps from 0 on the inner surface
/// (`S_i = 1`) to 1 at `S_i = 0.5` (`r = 0.84 R_i` for `n = 4`). See
/// [`pinch_weight`].
pub const PINCH_DEPTH: f32 = 0.5;

/// The cosine to the SEPF axis below which a point fades out of a pinch
/// (the weight ramps from 0 beside the vehicle to 1 at this cosine ahead).
pub const PINCH_AHEAD_COS: f32 = 0.1;

/// How much a point takes part in a pinch (the `axial` amendment:
/// docs/specification.md, "The pinch"; evidence in docs/sepf-amendments.md),
/// from its inner depth `s_i = (r / R_i)^n` and the cosine of its direction
/// to the SEPF axis: 1 for a point well inside the inner surface and ahead,
/// 0 for one outside the inner surface or beside or behind the vehicle,
/// linear between. Continuous, so that every
/// evaluation path gives the same answer near the edges (a hard "inside and
/// ahead" test flipped on points on the axis, found by fuzzing).
pub fn pinch_weight(s_i: f32, ahead_cos: f32) -> f32 {
    let q = ((1.0 - s_i) * (1.0 / (1.0 - PINCH_DEPTH))).clamp(0.0, 1.0);
    let h = (ahead_cos * (1.0 / PINCH_AHEAD_COS)).clamp(0.0, 1.0);
    q * h
}

/// Width of the ramp of [`PassGate::weight`], m: a point's weight goes from
/// 1 where the path along an SEPF axis passes it at `r_u + d_s` (or closer)
/// to 0 where it passes this much farther. So a surface the vehicle moves
/// parallel to at `r_u + d_s + PASS_RAMP_M` or more (ground in level
/// flight, a ceiling, a wall beside) has no weight at all (the pass
/// amendment of `axial`: docs/specification.md, "The pass distance").
pub const PASS_RAMP_M: f32 = 0.2;

/// The squared distance at which the path from the vehicle along an SEPF
/// axis passes a point, m²: `y² + z²` of the point's local coordinates
/// `local` when it is ahead (`x > 0`), else its squared distance `r2` now
/// (the path only moves away from it). Continuous at `x = 0`.
#[inline]
pub fn pass_distance2(local: Vec3, r2: f32) -> f32 {
    if local.x > 0.0 {
        local.y * local.y + local.z * local.z
    } else {
        r2
    }
}

/// The pass amendment of `axial` (docs/specification.md, "The pass
/// distance"; evidence in docs/sepf-amendments.md): a point counts by how
/// closely the path along an SEPF axis passes it. Fully when the path runs
/// within `r_u + d_s` of it (the vehicle sphere would come closer than the
/// safety distance), not at all from `r_u + d_s + PASS_RAMP_M` on. A
/// surface the vehicle moves parallel to, or away from, is passed no closer
/// than it is now; one the path runs into has points passed at 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassGate {
    /// The squared pass distance at and beyond which the weight is 0, m².
    pub far2: f32,
    /// `1 / (far² - full²)` with `full = r_u + d_s`, the pass distance at
    /// and within which the weight is 1, 1/m².
    pub inv_span: f32,
}

impl PassGate {
    /// The gate of vehicle radius `r_u` and safety distance `d_s` (m).
    pub fn new(r_u: f32, d_s: f32) -> PassGate {
        let full = f64::from(r_u) + f64::from(d_s);
        let far = full + f64::from(PASS_RAMP_M);
        PassGate {
            far2: (far * far) as f32,
            inv_span: (1.0 / (far * far - full * full)) as f32,
        }
    }

    /// The weight in [0, 1] of a point the path passes at squared distance
    /// `pass2` ([`pass_distance2`]): 1 within `r_u + d_s`, 0 at and beyond
    /// `r_u + d_s + PASS_RAMP_M`, linear in `pass2` between (no root).
    /// Exactly 1 inside, so where every point lies on the path the rule is
    /// the unamended one bit for bit.
    #[inline]
    pub fn weight(&self, pass2: f32) -> f32 {
        ((self.far2 - pass2) * self.inv_span).clamp(0.0, 1.0)
    }
}

/// An orthonormal, right-handed frame `(d, e1, e2)` around an axis `d`:
/// `e2` is body `z` made orthogonal to `d` (body `x` when `d` is within 1e-6 of
/// vertical) and `e1 = e2 × d`. Equals body `(x, y, z)` when `d` is body `x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// The axis (unit), the SEPF's forward direction.
    pub d: Vec3,
    /// The lateral unit vector, `e2 × d`.
    pub e1: Vec3,
    /// The "up" unit vector: body `z` made orthogonal to `d`.
    pub e2: Vec3,
}

impl Frame {
    /// The frame of axis `d` (must be a unit vector).
    ///
    /// In f64, from `d` normalised again: near the vertical `z - (z·d) d`
    /// is tiny, and `d`'s own f32 rounding (`|d|² = 1 ± 1e-7`) then left
    /// `e2` far from orthogonal to `d` (4e-4 at 2e-3 rad from vertical, 0.1
    /// at 1e-6), so local coordinates were no rotation of body ones (found
    /// while chasing fuzz finding F8).
    pub fn from_axis(d: Vec3) -> Frame {
        let d64 = d.as_dvec3().normalize();
        let mut e2 = glam::DVec3::Z - d64 * d64.z;
        if e2.length() < 1e-6 {
            e2 = glam::DVec3::X - d64 * d64.x;
        }
        let e2 = e2.normalize();
        let e1 = e2.cross(d64);
        Frame {
            d,
            e1: e1.as_vec3(),
            e2: e2.as_vec3(),
        }
    }

    /// Components of a body vector in this frame.
    #[inline]
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.d), v.dot(self.e1), v.dot(self.e2))
    }

    /// The body vector with these local components.
    #[inline]
    pub fn to_body(&self, l: Vec3) -> Vec3 {
        self.d * l.x + self.e1 * l.y + self.e2 * l.z
    }
}

/// The half-lengths of one super-ellipsoid made of two halves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuperEllipsoid {
    /// Length of the half in front (`x >= 0` in the SEPF frame).
    pub a_front: f32,
    /// Length of the half behind.
    pub a_back: f32,
    /// Width, along `e1`.
    pub b: f32,
    /// Height, along `e2`.
    pub c: f32,
}

impl SuperEllipsoid {
    /// Distance from the centre to the surface along the unit direction whose
    /// local coordinates are `(x, y, z)`:
    /// `R(u) = (|x/a|^n + |y/b|^n + |z/c|^n)^(-1/n)`. Written to be read.
    pub fn radius(&self, n: f32, local_unit: Vec3) -> f32 {
        let a = if local_unit.x >= 0.0 {
            self.a_front
        } else {
            self.a_back
        };
        let s = (local_unit.x / a).abs().powf(n)
            + (local_unit.y / self.b).abs().powf(n)
            + (local_unit.z / self.c).abs().powf(n);
        s.powf(-1.0 / n)
    }
}

/// Which of the (at most two) SEPFs of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SepfKind {
    /// Along the operator's command; magnitude `|v_in|`.
    Command,
    /// Along the current velocity; magnitude `|v|`.
    Motion,
}

/// One SEPF, fully set up for a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sepf {
    /// Which SEPF this is (command or motion).
    pub kind: SepfKind,
    /// Its frame, axis along the command or the velocity.
    pub frame: Frame,
    /// Maximum magnitude of a point's vector (`|v_in|` or `|v|`), m/s.
    pub magnitude: f32,
    /// The outer super-ellipsoid: where a point starts to count, m.
    pub outer: SuperEllipsoid,
    /// The inner super-ellipsoid: where a point counts in full, m.
    pub inner: SuperEllipsoid,
    /// True when `a_fi` was limited to `a_fo - margin`.
    pub clamped: bool,
}

/// `v` scaled down to length `max` when longer; unchanged otherwise.
#[inline]
pub fn clamp_norm(v: Vec3, max: f32) -> Vec3 {
    let l = v.length();
    if l > max {
        v * (max / l)
    } else {
        v
    }
}
