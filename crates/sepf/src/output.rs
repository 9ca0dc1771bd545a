//! What a step gives back, whichever path evaluated it: the reference and
//! the diagnostics. The bottom of the crate's step modules: `setup`, the
//! kernels, the reference and `step` all build on it.

use crate::geometry::SepfKind;
use glam::Vec3;
use serde::Serialize;

/// Which code evaluates the cloud. All give the same result to 1e-5 of the
/// larger SEPF magnitude (property-tested).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalPath {
    /// The plain scalar reference of `reference.rs` (`powf` everywhere).
    Reference,
    /// The fast formulas one point at a time (no batching).
    Scalar,
    /// Lanes of 16 (AVX-512F) or 8 (AVX2 + FMA, portable) points in
    /// structure-of-arrays form, chosen by runtime detection unless
    /// [`crate::Filter::with_lanes`] says otherwise; group skipping.
    Batched,
    /// The batched kernel over rayon blocks.
    Parallel,
    /// Batched below [`crate::PARALLEL_CROSSOVER_POINTS`], parallel at or above.
    Auto,
}

impl std::str::FromStr for EvalPath {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "reference" => EvalPath::Reference,
            "scalar" => EvalPath::Scalar,
            "batched" => EvalPath::Batched,
            "parallel" => EvalPath::Parallel,
            "auto" => EvalPath::Auto,
            _ => {
                return Err(format!(
                    "unknown evaluation path `{s}` (expected reference, scalar, batched, parallel or auto)"
                ))
            }
        })
    }
}

/// The obstacle point nearest to the vehicle centre.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NearestPoint {
    /// Index in the input slice.
    pub index: usize,
    /// The point, body frame, m.
    pub point: Vec3,
    /// Its distance from the vehicle centre, m.
    pub distance: f32,
    /// `distance - r_u`: the gap between vehicle sphere and point, m.
    pub clearance: f32,
}

/// What one step saw and did. Every count is over the points of this step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Diagnostics {
    /// Points that entered the computation (finite, not at the origin, not far).
    pub points_used: u64,
    /// Points left out: `skipped_nonfinite + skipped_origin + skipped_far`.
    pub points_skipped: u64,
    /// Points with a NaN or infinite coordinate.
    pub skipped_nonfinite: u64,
    /// Points within [`crate::ORIGIN_LIMIT_M`] of the centre.
    pub skipped_origin: u64,
    /// Points beyond [`crate::FAR_LIMIT_M`].
    pub skipped_far: u64,
    /// Points inside the outer surface of at least one SEPF (non-zero vector).
    pub points_active: u64,
    /// `a_fi` was limited to `a_fo - margin`: the vehicle is faster than this
    /// sensor range can protect.
    pub clamped: bool,
    /// `|v_in|` exceeded `v_max` and was scaled down.
    pub command_clamped: bool,
    /// `|v_in - v_ca|` exceeded `v_max` and `v_ref` was scaled down.
    pub reference_clamped: bool,
    /// `v` or `v_in` had a non-finite component: the step braked (`v_ref = 0`).
    pub invalid_input: bool,
    /// The command SEPF existed (`|v_in| > eps`).
    pub command_active: bool,
    /// The motion SEPF existed (`|v| > eps`).
    pub motion_active: bool,
    /// Braking distance at the current speed, m.
    pub d_min: f32,
    /// Nearest used point, if any.
    pub nearest: Option<NearestPoint>,
    /// Unit direction (body) of the point with the strongest vector relative
    /// to its SEPF's magnitude: what limits the motion most.
    pub limiting_direction: Option<Vec3>,
    /// That point's strength in [0, 1]: 0 on the outer surface, 1 inside the
    /// inner (forbidden) one.
    pub limiting_strength: f32,
    /// The SEPF whose vector was strongest.
    pub limiting_sepf: Option<SepfKind>,
    /// The path that evaluated the cloud (never `Auto`).
    pub path: EvalPath,
}

impl Diagnostics {
    /// How the cloud's points were accounted: `(used, skipped non-finite,
    /// skipped at the origin, skipped far)`. Exact on every path, so paths
    /// compare on it.
    pub fn point_accounting(&self) -> (u64, u64, u64, u64) {
        (
            self.points_used,
            self.skipped_nonfinite,
            self.skipped_origin,
            self.skipped_far,
        )
    }
}

/// The result of one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepOutput {
    /// The collision-avoidance vector, body frame, m/s.
    pub v_ca: Vec3,
    /// The safe reference `clamp_norm(v_in - v_ca, v_max)`, body frame, m/s.
    pub v_ref: Vec3,
    /// The command after clamping to `v_max`, m/s.
    pub v_in: Vec3,
    /// What the step saw and did: points used and skipped, SEPFs, clamps.
    pub diagnostics: Diagnostics,
}
