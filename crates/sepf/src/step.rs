//! One filter step: setting up the SEPFs, choosing an evaluation path,
//! combining the reductions into `v_ca` and `v_ref`.

use crate::geometry::{Frame, Sepf, SepfKind, SuperEllipsoid, EPS_SPEED};
use crate::kernel::{self, Accum, LaneImpl};
use crate::params::{Aggregate, ParamError, Params};
use crate::{clamp_norm, reference, PARALLEL_CROSSOVER_POINTS};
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
    /// [`Filter::with_lanes`] says otherwise; group skipping.
    Batched,
    /// The batched kernel over rayon blocks.
    Parallel,
    /// Batched below [`PARALLEL_CROSSOVER_POINTS`], parallel at or above.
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
    pub diagnostics: Diagnostics,
}

/// Everything about a step that does not depend on the points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSetup {
    pub params: Params,
    /// Current velocity, body frame.
    pub v: Vec3,
    /// Command after clamping to `v_max`.
    pub v_in: Vec3,
    pub command_clamped: bool,
    pub invalid_input: bool,
    pub d_min: f32,
    pub command: Option<Sepf>,
    pub motion: Option<Sepf>,
}

impl StepSetup {
    /// Sets up the command and motion SEPFs for velocity `v` and command `v_in`.
    /// `params` must be valid (see [`Params::validate`]).
    pub fn new(params: &Params, v: Vec3, v_in: Vec3) -> StepSetup {
        // A finite vector whose length overflows (|v| ~ 1e36) is as unusable
        // as a NaN one (found by fuzzing: it made the reference return NaN).
        let invalid_input = !(v.is_finite()
            && v_in.is_finite()
            && v.length().is_finite()
            && v_in.length().is_finite());
        let (v, v_in_raw) = if invalid_input {
            (Vec3::ZERO, Vec3::ZERO)
        } else {
            (v, v_in)
        };
        let v_in = clamp_norm(v_in_raw, params.v_max);
        let command_clamped = v_in != v_in_raw;
        let speed = v.length();
        let d_min = params.braking_distance(speed);
        let cmd_speed = v_in.length();
        let has_command = cmd_speed > EPS_SPEED;

        let b_i = params.inner_width();
        let c_i = params.inner_height();
        let make = |kind, axis: Vec3, magnitude: f32, a_fo: f32| {
            let wanted = params.r_u + params.d_s + d_min;
            let limit = a_fo - params.margin;
            Sepf {
                kind,
                frame: Frame::from_axis(axis),
                magnitude,
                outer: SuperEllipsoid {
                    a_front: a_fo,
                    a_back: params.b_o,
                    b: params.b_o,
                    c: params.c_o,
                },
                inner: SuperEllipsoid {
                    a_front: wanted.min(limit),
                    a_back: b_i,
                    b: b_i,
                    c: c_i,
                },
                clamped: wanted > limit,
            }
        };
        let command =
            has_command.then(|| make(SepfKind::Command, v_in / cmd_speed, cmd_speed, params.r_s));
        let motion = (speed > EPS_SPEED).then(|| {
            let a_fo = if has_command { params.r_s } else { params.b_o };
            make(SepfKind::Motion, v / speed, speed, a_fo)
        });
        StepSetup {
            params: *params,
            v,
            v_in,
            command_clamped,
            invalid_input,
            d_min,
            command,
            motion,
        }
    }

    /// The SEPFs that exist this step, command first.
    pub fn sepfs(&self) -> impl Iterator<Item = &Sepf> {
        self.command.iter().chain(self.motion.iter())
    }

    /// The frame `axial` combines the two SEPFs in: the command SEPF's, else
    /// the motion SEPF's.
    pub fn combination_frame(&self) -> Option<Frame> {
        self.command.or(self.motion).map(|s| s.frame)
    }

    /// `v_ref` from `v_ca`, with the clamp flag.
    pub fn reference(&self, v_ca: Vec3) -> (Vec3, bool) {
        if self.invalid_input {
            return (Vec3::ZERO, false);
        }
        let raw = self.v_in - v_ca;
        let v_ref = clamp_norm(raw, self.params.v_max);
        (v_ref, v_ref != raw)
    }

    pub(crate) fn diagnostics(&self, path: EvalPath) -> Diagnostics {
        Diagnostics {
            points_used: 0,
            points_skipped: 0,
            skipped_nonfinite: 0,
            skipped_origin: 0,
            skipped_far: 0,
            points_active: 0,
            clamped: self.sepfs().any(|s| s.clamped),
            command_clamped: self.command_clamped,
            reference_clamped: false,
            invalid_input: self.invalid_input,
            command_active: self.command.is_some(),
            motion_active: self.motion.is_some(),
            d_min: self.d_min,
            nearest: None,
            limiting_direction: None,
            limiting_strength: 0.0,
            limiting_sepf: None,
            path,
        }
    }

    /// Combines the kernels' reductions into `v_ca` (docs/specification.md,
    /// "Aggregation").
    pub(crate) fn combine(&self, acc: &Accum) -> Vec3 {
        match self.params.aggregate {
            Aggregate::Axial => {
                let Some(frame) = self.combination_frame() else {
                    return Vec3::ZERO;
                };
                let mut hi = Vec3::ZERO;
                let mut lo = Vec3::ZERO;
                for (slot, sepf) in [self.command, self.motion].iter().enumerate() {
                    let Some(sepf) = sepf else { continue };
                    let local = acc.axial[slot].local(sepf.magnitude);
                    let in_frame = frame.to_local(sepf.frame.to_body(local));
                    hi = hi.max(in_frame);
                    lo = lo.min(in_frame);
                }
                frame.to_body(hi + lo)
            }
            Aggregate::Extremal => acc.body_max + acc.body_min,
            Aggregate::Sum => acc.sum,
            Aggregate::Mean => {
                if acc.nonzero > 0 {
                    acc.sum / acc.nonzero as f32
                } else {
                    Vec3::ZERO
                }
            }
        }
    }

    /// The step's output from the kernels' reductions.
    pub(crate) fn finish(&self, points: &[Vec3], acc: &Accum, path: EvalPath) -> StepOutput {
        let v_ca = if self.invalid_input {
            Vec3::ZERO
        } else {
            self.combine(acc)
        };
        let (v_ref, reference_clamped) = self.reference(v_ca);
        let mut d = self.diagnostics(path);
        d.reference_clamped = reference_clamped;
        d.skipped_nonfinite = acc.skipped_nonfinite;
        d.skipped_origin = acc.skipped_origin;
        d.skipped_far = acc.skipped_far;
        d.points_skipped = acc.skipped_nonfinite + acc.skipped_origin + acc.skipped_far;
        d.points_used = points.len() as u64 - d.points_skipped;
        d.points_active = acc.active;
        if let Some((r2, index)) = acc.nearest {
            let distance = r2.sqrt();
            d.nearest = Some(NearestPoint {
                index,
                point: points[index],
                distance,
                clearance: distance - self.params.r_u,
            });
        }
        if let Some((strength, index, slot)) = acc.limiting {
            d.limiting_strength = strength;
            d.limiting_direction = Some(points[index].normalize());
            d.limiting_sepf = Some(if slot == 0 {
                SepfKind::Command
            } else {
                SepfKind::Motion
            });
        }
        StepOutput {
            v_ca,
            v_ref,
            v_in: self.v_in,
            diagnostics: d,
        }
    }
}

/// A validated parameter set, ready to run steps.
#[derive(Debug, Clone)]
pub struct Filter {
    params: Params,
    parallel_min_points: usize,
    lanes: LaneImpl,
}

impl Filter {
    /// Validates `params`; refuses them with the rule broken.
    pub fn new(params: Params) -> Result<Filter, ParamError> {
        params.validate()?;
        Ok(Filter {
            params,
            parallel_min_points: PARALLEL_CROSSOVER_POINTS,
            lanes: LaneImpl::Auto,
        })
    }

    /// Runs the batched and parallel paths on `lanes` instead of the widest
    /// impl this CPU has (for tests and benchmarks); `None` when this CPU
    /// cannot run it ([`LaneImpl::is_available`]).
    pub fn with_lanes(mut self, lanes: LaneImpl) -> Option<Filter> {
        lanes.is_available().then(|| {
            self.lanes = lanes;
            self
        })
    }

    /// The lane impl the batched and parallel paths run (never `Auto`).
    pub fn lanes(&self) -> LaneImpl {
        self.lanes.resolve()
    }

    /// Overrides the size at which `EvalPath::Auto` goes parallel.
    pub fn with_parallel_min_points(mut self, points: usize) -> Filter {
        self.parallel_min_points = points.max(1);
        self
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// One step on the fastest path for this cloud size.
    pub fn step(&self, points: &[Vec3], v: Vec3, v_in: Vec3) -> StepOutput {
        self.step_with(EvalPath::Auto, points, v, v_in)
    }

    /// One step on a chosen path.
    pub fn step_with(&self, path: EvalPath, points: &[Vec3], v: Vec3, v_in: Vec3) -> StepOutput {
        let setup = StepSetup::new(&self.params, v, v_in);
        let path = match path {
            EvalPath::Auto if points.len() >= self.parallel_min_points => EvalPath::Parallel,
            EvalPath::Auto => EvalPath::Batched,
            p => p,
        };
        match path {
            EvalPath::Reference => reference::step(&setup, points),
            EvalPath::Scalar => setup.finish(points, &kernel::scalar(&setup, points), path),
            EvalPath::Batched => {
                setup.finish(points, &kernel::batched(&setup, points, self.lanes), path)
            }
            EvalPath::Parallel | EvalPath::Auto => setup.finish(
                points,
                &kernel::parallel(&setup, points, self.lanes),
                EvalPath::Parallel,
            ),
        }
    }
}
