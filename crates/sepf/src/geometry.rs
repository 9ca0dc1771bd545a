//! One SEPF: an axis, its lateral frame, and the outer and inner
//! super-ellipsoids made of a front and a back half (SEPF.md, "One
//! super-ellipsoid made of two halves").

use glam::Vec3;

/// Speeds (m/s) at or below this are "no command" / "not moving".
pub const EPS_SPEED: f32 = 1e-3;

/// An orthonormal, right-handed frame `(d, e1, e2)` around an axis `d`:
/// `e2` is body `z` made orthogonal to `d` (body `x` when `d` is within 1e-6 of
/// vertical) and `e1 = e2 × d`. Equals body `(x, y, z)` when `d` is body `x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub d: Vec3,
    pub e1: Vec3,
    pub e2: Vec3,
}

impl Frame {
    /// The frame of axis `d` (must be a unit vector).
    pub fn from_axis(d: Vec3) -> Frame {
        let mut e2 = Vec3::Z - d * d.z;
        if e2.length() < 1e-6 {
            e2 = Vec3::X - d * d.x;
        }
        let e2 = e2.normalize();
        let e1 = e2.cross(d);
        Frame { d, e1, e2 }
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
    pub kind: SepfKind,
    pub frame: Frame,
    /// Maximum magnitude of a point's vector (`|v_in|` or `|v|`), m/s.
    pub magnitude: f32,
    pub outer: SuperEllipsoid,
    pub inner: SuperEllipsoid,
    /// True when `a_fi` was limited to `a_fo - margin`.
    pub clamped: bool,
}
