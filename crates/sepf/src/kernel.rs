//! The fast evaluation paths: the same math as `reference.rs`, rearranged.
//!
//! * No angles and no `R(u)`: with `S(p) = |x/a|^n + |y/b|^n + |z/c|^n` on the
//!   *unnormalised* local coordinates, `r / R(u) = S(p)^(1/n) =: rho`, so
//!   "outside the outer surface" is `S_o >= 1`, "inside the inner one" is
//!   `S_i <= 1` (no root needed), and the linear ramp
//!   `(R_o - r) / (R_o - R_i) = rho_i (1 - rho_o) / (rho_i - rho_o)`.
//! * `n = 4` and other even integers: `|l|^n` by multiplications (on the
//!   local coordinates `l`, times `(1/len)^n`), so `S_o` itself is the
//!   cheap group test; `n = 4` takes its roots by reciprocal square roots
//!   and the ramp in a form without cancellation (see [`Four`]). Real `n`:
//!   vectorised `exp2(n log2 |t|)`, the group test `sum (t^2)^k` with
//!   `2k >= n`, which is a lower bound of `S_o` wherever it matters.
//! * Points in lane groups (structure of arrays, [`Lanes`]), the impl chosen
//!   at run time ([`LaneImpl`]): AVX-512F `__m512` (16 lanes) where present,
//!   else AVX2 + FMA `__m256` (8 lanes; with the AVX-512VL encoding where
//!   present: 32 registers), portable `[f32; 8]` elsewhere, `f32` for the
//!   scalar path. A group is skipped when no lane passes the test of any SEPF
//!   (no root, no log), and an SEPF's phase 2 when no lane passes its test.
//! * Reductions are per-lane max/min/sums, merged at the end: associative and
//!   commutative, so the same code serves the rayon blocks.

use crate::geometry::{PassGate, Sepf, SepfKind, PINCH_AHEAD_COS, PINCH_DEPTH};
use crate::output::{EvalPath, NearestPoint, StepOutput};
use crate::params::Aggregate;
use crate::reference::{classify, Skip, FAR_LIMIT_M, ORIGIN_LIMIT_M};
use crate::setup::StepSetup;
#[cfg(target_arch = "x86_64")]
use crate::simd::{Avx2, Avx512};
use crate::simd::{Lanes, Portable};
use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

/// The widest lane group of any [`Lanes`] impl (AVX-512: 16 f32): the size
/// of the tail's NaN padding and of the horizontal reductions' buffers.
const MAX_LANES: usize = 16;

/// Points per rayon block: big enough to amortise a task, small enough to
/// balance two to a few dozen cores; a multiple of every lane count, so only
/// the last block has a tail.
pub const PARALLEL_BLOCK: usize = 8_192;
const _: () = assert!(PARALLEL_BLOCK.is_multiple_of(MAX_LANES));

/// Sequential kernels track group numbers in f32 (exact below 2^24, and a
/// block has at most 2^24 / N groups of N lanes); longer slices go in blocks.
const MAX_SEQUENTIAL_BLOCK: usize = 1 << 24;

/// The axial reduction of one SEPF, in its own frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct AxialAcc {
    pub along_max: f32,
    pub e1_max: f32,
    pub e1_min: f32,
    pub e2_max: f32,
    pub e2_min: f32,
    /// The lateral extremes of `pinch_weight · w_j |u_j|`: points inside the inner
    /// surface and ahead, on both sides of an axis, make a pinch (the
    /// `axial` amendment, docs/specification.md, "The pinch").
    pub pinch_e1_max: f32,
    pub pinch_e1_min: f32,
    pub pinch_e2_max: f32,
    pub pinch_e2_min: f32,
}

impl AxialAcc {
    /// `V_sepf` in the SEPF's own frame `(d, e1, e2)`, for magnitude `m`.
    ///
    /// Unamended (docs/specification.md, "Aggregation"): `A = along_max`,
    /// `L_j = e_j_max + e_j_min`. Amendment ("The pinch"): the
    /// pinch on axis `j`, `P_j = min(pinch_max, -pinch_min)` (how strongly
    /// inner points ahead squeeze from both sides), adds to the braking,
    /// `A = min(m, A + max(P_1, P_2))`, and takes away from the lateral
    /// push, `|L_j| -> max(0, |L_j| - P_j)`, which otherwise follows the
    /// stronger side rather than the nearer one. With no pinch (`P = 0`)
    /// this is the unamended rule exactly.
    pub fn local(&self, m: f32) -> Vec3 {
        let p1 = self.pinch_e1_max.min(-self.pinch_e1_min).max(0.0);
        let p2 = self.pinch_e2_max.min(-self.pinch_e2_min).max(0.0);
        let shrink = |l: f32, p: f32| {
            if p > 0.0 {
                l.signum() * (l.abs() - p).max(0.0)
            } else {
                l
            }
        };
        let along = if p1 > 0.0 || p2 > 0.0 {
            (self.along_max + p1.max(p2)).min(m)
        } else {
            self.along_max
        };
        Vec3::new(
            along,
            shrink(self.e1_max + self.e1_min, p1),
            shrink(self.e2_max + self.e2_min, p2),
        )
    }
}

/// Everything a kernel reduces a cloud to. Slot 0 is the command SEPF, slot 1
/// the motion SEPF.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Accum {
    pub axial: [AxialAcc; 2],
    pub body_max: Vec3,
    pub body_min: Vec3,
    pub sum: Vec3,
    pub nonzero: u64,
    pub active: u64,
    pub skipped_nonfinite: u64,
    pub skipped_origin: u64,
    pub skipped_far: u64,
    /// (squared distance, index) of the nearest used point.
    pub nearest: Option<(f32, usize)>,
    /// (strength, index, slot) of the strongest vector.
    pub limiting: Option<(f32, usize, usize)>,
}

impl Accum {
    pub(crate) fn merge(mut self, o: Accum) -> Accum {
        for (a, b) in self.axial.iter_mut().zip(o.axial) {
            a.along_max = a.along_max.max(b.along_max);
            a.e1_max = a.e1_max.max(b.e1_max);
            a.e1_min = a.e1_min.min(b.e1_min);
            a.e2_max = a.e2_max.max(b.e2_max);
            a.e2_min = a.e2_min.min(b.e2_min);
            a.pinch_e1_max = a.pinch_e1_max.max(b.pinch_e1_max);
            a.pinch_e1_min = a.pinch_e1_min.min(b.pinch_e1_min);
            a.pinch_e2_max = a.pinch_e2_max.max(b.pinch_e2_max);
            a.pinch_e2_min = a.pinch_e2_min.min(b.pinch_e2_min);
        }
        self.body_max = self.body_max.max(o.body_max);
        self.body_min = self.body_min.min(o.body_min);
        self.sum += o.sum;
        self.nonzero += o.nonzero;
        self.active += o.active;
        self.skipped_nonfinite += o.skipped_nonfinite;
        self.skipped_origin += o.skipped_origin;
        self.skipped_far += o.skipped_far;
        self.nearest = match (self.nearest, o.nearest) {
            (Some(a), Some(b)) => Some(if (b.0, b.1) < (a.0, a.1) { b } else { a }),
            (a, b) => a.or(b),
        };
        self.limiting = match (self.limiting, o.limiting) {
            (Some(a), Some(b)) => {
                // Strongest wins; ties go to the earliest point, then command.
                let better = b.0 > a.0 || (b.0 == a.0 && (b.1, b.2) < (a.1, a.2));
                Some(if better { b } else { a })
            }
            (a, b) => a.or(b),
        };
        self
    }

    /// Combines the reductions into `v_ca` by `setup`'s aggregation rule
    /// (docs/specification.md, "Aggregation").
    pub(crate) fn v_ca(&self, setup: &StepSetup) -> Vec3 {
        match setup.params.aggregate {
            Aggregate::Axial => {
                let Some(frame) = setup.combination_frame() else {
                    return Vec3::ZERO;
                };
                let mut hi = Vec3::ZERO;
                let mut lo = Vec3::ZERO;
                for (slot, sepf) in [setup.command, setup.motion].iter().enumerate() {
                    let Some(sepf) = sepf else { continue };
                    let local = self.axial[slot].local(sepf.magnitude);
                    let in_frame = frame.to_local(sepf.frame.to_body(local));
                    hi = hi.max(in_frame);
                    lo = lo.min(in_frame);
                }
                frame.to_body(hi + lo)
            }
            Aggregate::Extremal => self.body_max + self.body_min,
            Aggregate::Sum => self.sum,
            Aggregate::Mean => {
                if self.nonzero > 0 {
                    self.sum / self.nonzero as f32
                } else {
                    Vec3::ZERO
                }
            }
        }
    }

    /// The step's output from these reductions of `points` under `setup`,
    /// evaluated on `path`.
    pub(crate) fn output(&self, setup: &StepSetup, points: &[Vec3], path: EvalPath) -> StepOutput {
        let v_ca = if setup.invalid_input {
            Vec3::ZERO
        } else {
            self.v_ca(setup)
        };
        let (v_ref, reference_clamped) = setup.reference(v_ca);
        let mut d = setup.diagnostics(path);
        d.reference_clamped = reference_clamped;
        d.skipped_nonfinite = self.skipped_nonfinite;
        d.skipped_origin = self.skipped_origin;
        d.skipped_far = self.skipped_far;
        d.points_skipped = self.skipped_nonfinite + self.skipped_origin + self.skipped_far;
        d.points_used = points.len() as u64 - d.points_skipped;
        d.points_active = self.active;
        if let Some((r2, index)) = self.nearest {
            let distance = r2.sqrt();
            d.nearest = Some(NearestPoint {
                index,
                point: points[index],
                distance,
                clearance: distance - setup.params.r_u,
            });
        }
        if let Some((strength, index, slot)) = self.limiting {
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
            v_in: setup.v_in,
            diagnostics: d,
        }
    }
}

/// One SEPF's constants for the kernel, prepared once per step (f64 where it
/// buys accuracy).
#[derive(Debug, Clone, Copy)]
struct SepfK {
    slot: usize,
    m: f32,
    /// `d`, `e1`, `e2`.
    axes: [Vec3; 3],
    /// `(1/len)^n` of the outer half-lengths `[a_front, a_back, b, c]`.
    co: [f32; 4],
    /// The same for the inner ones.
    ci: [f32; 4],
    /// `ci - co` (all > 0: the inner surface is inside the outer one).
    dc: [f32; 4],
    /// `1/len` of the outer half-lengths.
    inv_o: [f32; 4],
    /// `(len_o / len_i)^n`: `|t_i|^n = |t_o|^n lc`.
    lc: [f32; 4],
    /// The pass gate (`axial` only; [`PassGate`]).
    gate: PassGate,
}

impl SepfK {
    fn placeholder() -> SepfK {
        SepfK {
            slot: 0,
            m: 0.0,
            axes: [Vec3::X, Vec3::Y, Vec3::Z],
            co: [0.0; 4],
            ci: [0.0; 4],
            dc: [0.0; 4],
            inv_o: [0.0; 4],
            lc: [0.0; 4],
            gate: PassGate {
                far2: 0.0,
                inv_span: 0.0,
            },
        }
    }

    fn new(slot: usize, s: &Sepf, n: f32, gate: PassGate) -> SepfK {
        let o = [s.outer.a_front, s.outer.a_back, s.outer.b, s.outer.c].map(f64::from);
        let i = [s.inner.a_front, s.inner.a_back, s.inner.b, s.inner.c].map(f64::from);
        let n64 = f64::from(n);
        let co = o.map(|l| l.recip().powf(n64));
        let ci = i.map(|l| l.recip().powf(n64));
        SepfK {
            slot,
            m: s.magnitude,
            axes: [s.frame.d, s.frame.e1, s.frame.e2],
            co: co.map(|c| c as f32),
            ci: ci.map(|c| c as f32),
            dc: std::array::from_fn(|j| (ci[j] - co[j]) as f32),
            inv_o: o.map(|l| l.recip() as f32),
            lc: std::array::from_fn(|j| (o[j] / i[j]).powf(n64) as f32),
            gate,
        }
    }
}

/// [`SepfK`] splatted into lanes.
#[derive(Clone, Copy)]
struct SepfC<L: Lanes> {
    m: L,
    axes: [[L; 3]; 3],
    co: [L; 4],
    ci: [L; 4],
    dc: [L; 4],
    inv_o: [L; 4],
    lc: [L; 4],
    /// [`PassGate::far2`], [`PassGate::inv_span`].
    gate_far2: L,
    gate_inv_span: L,
}

impl<L: Lanes> SepfC<L> {
    // No closures: they would not inherit the caller's target features.
    #[inline(always)]
    fn new(k: &SepfK) -> Self {
        #[inline(always)]
        fn s3<L: Lanes>(a: Vec3) -> [L; 3] {
            [L::splat(a.x), L::splat(a.y), L::splat(a.z)]
        }
        #[inline(always)]
        fn s4<L: Lanes>(a: [f32; 4]) -> [L; 4] {
            [
                L::splat(a[0]),
                L::splat(a[1]),
                L::splat(a[2]),
                L::splat(a[3]),
            ]
        }
        SepfC {
            m: L::splat(k.m),
            axes: [s3(k.axes[0]), s3(k.axes[1]), s3(k.axes[2])],
            co: s4(k.co),
            ci: s4(k.ci),
            dc: s4(k.dc),
            inv_o: s4(k.inv_o),
            lc: s4(k.lc),
            gate_far2: L::splat(k.gate.far2),
            gate_inv_span: L::splat(k.gate.inv_span),
        }
    }
}

/// `c[0]` in front (`x >= 0`), `c[1]` behind.
#[inline(always)]
fn fb<L: Lanes>(front: L::M, c: &[L; 4]) -> L {
    L::select(front, c[0], c[1])
}

/// `a . c` with the front/back choice on x.
#[inline(always)]
fn dot_fb<L: Lanes>(p: &[L; 3], front: L::M, c: &[L; 4]) -> L {
    p[0].mul_add(fb(front, c), p[1].mul_add(c[2], p[2].mul(c[3])))
}

/// The generic ramp `rho_i (1 - rho_o) / (rho_i - rho_o)`.
#[inline(always)]
fn ramp_generic<L: Lanes>(rho_o: L, rho_i: L) -> L {
    let one = L::splat(1.0);
    rho_i.mul(one.sub(rho_o)).div(rho_i.sub(rho_o))
}

/// How `S_o`, `S_i` and the ramp are computed for one exponent `n`, chosen
/// once per step. Phase 1 is the cheap bound (no root, no log): a group
/// whose lanes all have `bound >= 1` lies outside the outer SEPF.
trait Exponent: Copy {
    /// Whether the bound is `S_o` itself.
    const EXACT: bool;
    /// `(bound, saved)`: `bound <= S_o` where it matters (see the impls).
    fn bound<L: Lanes>(&self, k: &SepfC<L>, l: &[L; 3], front: L::M) -> (L, [L; 3]);
    /// `(S_o, S_i, ramp)`; `ramp` is only read where `S_o < 1 < S_i`.
    fn ramp<L: Lanes>(
        &self,
        k: &SepfC<L>,
        l: &[L; 3],
        front: L::M,
        bound: L,
        saved: [L; 3],
    ) -> (L, L, L);
}

/// `n = 4`, the default: `S` from `l^4` by two squarings, the fourth roots
/// by two reciprocal square roots, and the ramp in a form that never
/// subtracts two roots (so their rounding is not amplified where `R_o` and
/// `R_i` are close): with `a^4 - b^4 = (a - b)(a + b)(a^2 + b^2)`,
///
/// `ramp = rho_i (1 - S_o)(rho_i + rho_o)(rho_i^2 + rho_o^2)
///         / ((S_i - S_o)(1 + rho_o)(1 + rho_o^2))`
///
/// and `S_i - S_o = sum l^4 (ci - co)` has no cancellation either.
#[derive(Clone, Copy)]
struct Four;
impl Exponent for Four {
    const EXACT: bool = true;
    #[inline(always)]
    fn bound<L: Lanes>(&self, k: &SepfC<L>, l: &[L; 3], front: L::M) -> (L, [L; 3]) {
        let l2 = [l[0].mul(l[0]), l[1].mul(l[1]), l[2].mul(l[2])];
        let l4 = [l2[0].mul(l2[0]), l2[1].mul(l2[1]), l2[2].mul(l2[2])];
        (dot_fb(&l4, front, &k.co), l4)
    }
    #[inline(always)]
    fn ramp<L: Lanes>(
        &self,
        k: &SepfC<L>,
        _l: &[L; 3],
        front: L::M,
        so: L,
        l4: [L; 3],
    ) -> (L, L, L) {
        let one = L::splat(1.0);
        let si = dot_fb(&l4, front, &k.ci);
        let d = dot_fb(&l4, front, &k.dc);
        let qo = so.rsqrt(); // S_o^(-1/2)
        let qi = si.rsqrt();
        let ro = qo.rsqrt(); // S_o^(1/4)
        let ri = qi.rsqrt();
        let ro2 = so.mul(qo); // S_o^(1/2)
        let ri2 = si.mul(qi);
        let num = ri.mul(one.sub(so)).mul(ri.add(ro)).mul(ri2.add(ro2));
        let den = d.mul(one.add(ro)).mul(one.add(ro2));
        (so, si, num.mul(den.recip()))
    }
}

/// Any even integer `n = 2k`: `|l|^n` by multiplications (exact bound); the
/// roots by square roots where `n` is a power of two, `fastmath` otherwise.
#[derive(Clone, Copy)]
struct EvenInt {
    k: u32,
    sqrt_steps: Option<u32>,
    inv_n: f32,
}
impl EvenInt {
    #[inline(always)]
    fn root<L: Lanes>(&self, mut s: L) -> L {
        match self.sqrt_steps {
            Some(j) => {
                for _ in 0..j {
                    s = s.sqrt();
                }
                s
            }
            None => s.log2().mul(L::splat(self.inv_n)).exp2(),
        }
    }
}
impl Exponent for EvenInt {
    const EXACT: bool = true;
    #[inline(always)]
    fn bound<L: Lanes>(&self, k: &SepfC<L>, l: &[L; 3], front: L::M) -> (L, [L; 3]) {
        let l2 = [l[0].mul(l[0]), l[1].mul(l[1]), l[2].mul(l[2])];
        let mut p = l2;
        for _ in 1..self.k {
            p = [p[0].mul(l2[0]), p[1].mul(l2[1]), p[2].mul(l2[2])];
        }
        (dot_fb(&p, front, &k.co), p)
    }
    #[inline(always)]
    fn ramp<L: Lanes>(
        &self,
        k: &SepfC<L>,
        _l: &[L; 3],
        front: L::M,
        so: L,
        p: [L; 3],
    ) -> (L, L, L) {
        let si = dot_fb(&p, front, &k.ci);
        (so, si, ramp_generic(self.root(so), self.root(si)))
    }
}

/// Any real `n >= 2`: `|t|^n = exp2(n log2 |t|)` on `t = l / len`, vectorised;
/// the inner terms from the same powers (times `(len_o / len_i)^n`). The bound is
/// `sum (t^2)^k` with `2k >= n` the next even integer: for `|t| <= 1` each
/// term is at most `|t|^n`, and any `|t| > 1` puts the point outside anyway,
/// so `bound >= 1` implies `S_o >= 1`.
#[derive(Clone, Copy)]
struct Real {
    n: f32,
    inv_n: f32,
    half_m: u32,
}
impl Exponent for Real {
    const EXACT: bool = false;
    #[inline(always)]
    fn bound<L: Lanes>(&self, k: &SepfC<L>, l: &[L; 3], front: L::M) -> (L, [L; 3]) {
        let t = [
            l[0].mul(fb(front, &k.inv_o)),
            l[1].mul(k.inv_o[2]),
            l[2].mul(k.inv_o[3]),
        ];
        let t2 = [t[0].mul(t[0]), t[1].mul(t[1]), t[2].mul(t[2])];
        let mut b = t2;
        for _ in 1..self.half_m {
            b = [b[0].mul(t2[0]), b[1].mul(t2[1]), b[2].mul(t2[2])];
        }
        (b[0].add(b[1]).add(b[2]), t)
    }
    #[inline(always)]
    fn ramp<L: Lanes>(
        &self,
        k: &SepfC<L>,
        _l: &[L; 3],
        front: L::M,
        _bound: L,
        t: [L; 3],
    ) -> (L, L, L) {
        let n = L::splat(self.n);
        let y = [
            n.mul(t[0].abs().log2()),
            n.mul(t[1].abs().log2()),
            n.mul(t[2].abs().log2()),
        ];
        let p = [y[0].exp2(), y[1].exp2(), y[2].exp2()];
        let so = p[0].add(p[1]).add(p[2]);
        let si = dot_fb(&p, front, &k.lc);
        let inv_n = L::splat(self.inv_n);
        let ro = so.log2().mul(inv_n).exp2();
        let ri = si.log2().mul(inv_n).exp2();
        (so, si, ramp_generic(ro, ri))
    }
}

/// `$body` for `$s` = 0 and 1 below `$ns` (at most two SEPFs), with the
/// index a constant: the per-SEPF state then lives in registers (a loop
/// over `s` kept it in memory, with masked stores).
macro_rules! unroll {
    ($ns:expr, |$s:ident| $body:block) => {{
        const { assert!($ns <= 2) };
        if $ns > 0 {
            let $s = 0;
            $body
        }
        if $ns > 1 {
            let $s = 1;
            $body
        }
    }};
}

/// Which accumulation an aggregation rule needs (`Aggregate` as the kernel
/// sees it: sum and mean share their sums).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum RuleKind {
    /// Per-SEPF axial extremes.
    Axial,
    /// Per-axis extremes of the weighted directions.
    Extremal,
    /// Sums of the weighted directions and the non-zero count (sum, mean).
    Sum,
}

/// The aggregation rule of a monomorphised kernel, chosen once per step
/// like [`Exponent`]: a marker type whose [`Rule::KIND`] is a constant, so
/// each kernel has only its own rule's branch.
trait Rule: Copy {
    /// The accumulation this rule needs.
    const KIND: RuleKind;
}

/// [`RuleKind::Axial`].
#[derive(Clone, Copy)]
struct AxialRule;
impl Rule for AxialRule {
    const KIND: RuleKind = RuleKind::Axial;
}

/// [`RuleKind::Extremal`].
#[derive(Clone, Copy)]
struct ExtremalRule;
impl Rule for ExtremalRule {
    const KIND: RuleKind = RuleKind::Extremal;
}

/// [`RuleKind::Sum`] (sum and mean).
#[derive(Clone, Copy)]
struct SumRule;
impl Rule for SumRule {
    const KIND: RuleKind = RuleKind::Sum;
}

/// Per-lane state of a sequential run (registers, once inlined).
struct State<L: Lanes, const NS: usize> {
    /// Per SEPF (in `sepfs` order): along_max, e1_max, e1_min, e2_max,
    /// e2_min, then the same four lateral extremes over inner points ahead.
    ax: [[L; 9]; NS],
    bmax: [L; 3],
    bmin: [L; 3],
    sum: [L; 3],
    near_r2: L,
    /// Group number (exact in f32 below 2^24, see [`MAX_SEQUENTIAL_BLOCK`])
    /// of the nearest point; -1: none.
    near_g: L,
    lim_k: [L; NS],
    lim_g: [L; NS],
    nonzero: u64,
    active: u64,
    skipped: [u64; 3],
}

/// `max(acc, w)` per lane keeping `acc` for NaN `w`, etc.: see [`Lanes`].
#[inline(always)]
fn group<L: Lanes, E: Exponent, const NS: usize, R: Rule>(
    e: &E,
    kc: &[SepfC<L>; NS],
    pts: &[Vec3],
    count: usize,
    g: usize,
    st: &mut State<L, NS>,
) {
    let zero = L::splat(0.0);
    let one = L::splat(1.0);
    let [mut x, mut y, mut z] = L::load_xyz(pts);
    let r2 = x.mul_add(x, y.mul_add(y, z.mul(z)));
    let lim_lo = ORIGIN_LIMIT_M * ORIGIN_LIMIT_M;
    let lim_hi = FAR_LIMIT_M * FAR_LIMIT_M;
    // NaN and overflow fail both comparisons.
    let mut valid = L::and(r2.ge(L::splat(lim_lo)), r2.le(L::splat(lim_hi)));
    if L::bits(valid) != L::FULL {
        valid = fix_invalid::<L>(valid, pts, count, &mut st.skipped);
        // Invalid lanes become the origin: finite, and masked below.
        x = L::select(valid, x, zero);
        y = L::select(valid, y, zero);
        z = L::select(valid, z, zero);
    }
    let gv = L::splat(g as f32);
    let r2m = L::select(valid, r2, L::splat(f32::INFINITY));
    let closer = r2m.lt(st.near_r2);
    st.near_r2 = L::select(closer, r2m, st.near_r2);
    st.near_g = L::select(closer, gv, st.near_g);

    // Phase 1: local coordinates and the cheap bound for every SEPF.
    let mut loc = [[zero; 3]; NS];
    let mut front = [L::lt(zero, one); NS];
    let mut bound = [zero; NS];
    let mut saved = [[zero; 3]; NS];
    let mut cand = [valid; NS];
    let mut any = 0u32;
    unroll!(NS, |s| {
        let k = &kc[s];
        let a = &k.axes;
        let l = [
            x.mul_add(a[0][0], y.mul_add(a[0][1], z.mul(a[0][2]))),
            x.mul_add(a[1][0], y.mul_add(a[1][1], z.mul(a[1][2]))),
            x.mul_add(a[2][0], y.mul_add(a[2][1], z.mul(a[2][2]))),
        ];
        front[s] = l[0].ge(zero);
        let (b, sv) = e.bound(k, &l, front[s]);
        cand[s] = L::and(valid, b.lt(one));
        any |= L::bits(cand[s]);
        loc[s] = l;
        bound[s] = b;
        saved[s] = sv;
    });
    if any == 0 {
        return;
    }

    // Phase 2: the SEPFs some lane of this group is (maybe) inside of.
    let inv_r = r2.rsqrt();
    let mut act = 0u32;
    unroll!(NS, |s| {
        if L::bits(cand[s]) != 0 {
            let k = &kc[s];
            let l = &loc[s];
            let (so, si, ramp) = e.ramp(k, l, front[s], bound[s], saved[s]);
            let inside_o = if E::EXACT {
                cand[s]
            } else {
                L::and(cand[s], so.lt(one))
            };
            let inside_i = si.le(one);
            let strength = L::select(inside_o, L::select(inside_i, one, ramp), zero);
            let kk = L::select(inside_o, strength.mul(k.m.mul(inv_r)), zero);
            let ob = L::bits(inside_o);
            act |= ob;
            let stronger = strength.gt(st.lim_k[s]);
            st.lim_k[s] = L::select(stronger, strength, st.lim_k[s]);
            st.lim_g[s] = L::select(stronger, gv, st.lim_g[s]);
            match R::KIND {
                RuleKind::Axial => {
                    // The pass weight (geometry::PassGate): the squared
                    // pass distance is y² + z² ahead, r² behind.
                    let pass2 = L::select(l[0].gt(zero), l[1].mul_add(l[1], l[2].mul(l[2])), r2);
                    let pass = k.gate_far2.sub(pass2).mul(k.gate_inv_span);
                    let kk = kk.mul(one.min_keep(zero.max_keep(pass)));
                    let a = &mut st.ax[s];
                    let wa = kk.mul(l[0]);
                    let w1 = kk.mul(l[1]);
                    let w2 = kk.mul(l[2]);
                    a[0] = a[0].max_keep(wa);
                    a[1] = a[1].max_keep(w1);
                    a[2] = a[2].min_keep(w1);
                    a[3] = a[3].max_keep(w2);
                    a[4] = a[4].min_keep(w2);
                    // geometry::pinch_weight, per lane; 0 unless inside the
                    // inner surface, so a group with no lane there (most
                    // of them) skips it exactly.
                    if L::bits(L::and(inside_o, inside_i)) != 0 {
                        let depth = one.sub(si).mul(L::splat(1.0 / (1.0 - PINCH_DEPTH)));
                        let q = L::select(inside_o, one.min_keep(zero.max_keep(depth)), zero);
                        let ahead = l[0].mul(inv_r).mul(L::splat(1.0 / PINCH_AHEAD_COS));
                        // Weighted once more by |u·e_j|: a squeeze counts by
                        // how much it points along that axis.
                        let g = q.mul(one.min_keep(zero.max_keep(ahead))).mul(inv_r);
                        let p1 = g.mul(w1).mul(l[1].abs());
                        let p2 = g.mul(w2).mul(l[2].abs());
                        a[5] = a[5].max_keep(p1);
                        a[6] = a[6].min_keep(p1);
                        a[7] = a[7].max_keep(p2);
                        a[8] = a[8].min_keep(p2);
                    }
                }
                RuleKind::Extremal => {
                    for (j, c) in [x, y, z].into_iter().enumerate() {
                        let w = kk.mul(c);
                        st.bmax[j] = st.bmax[j].max_keep(w);
                        st.bmin[j] = st.bmin[j].min_keep(w);
                    }
                }
                RuleKind::Sum => {
                    // kk is 0 for lanes outside; x, y, z are finite.
                    for (j, c) in [x, y, z].into_iter().enumerate() {
                        st.sum[j] = kk.mul_add(c, st.sum[j]);
                    }
                    st.nonzero += L::bits(kk.gt(zero)).count_ones() as u64;
                }
            }
        }
    });
    st.active += act.count_ones() as u64;
}

/// Rare: some lane failed the quick validity test (or is tail padding,
/// lanes `count..`). Classifies the real ones with the reference's rules so
/// the counts match exactly; returns the corrected mask.
#[cold]
#[inline(never)]
fn fix_invalid<L: Lanes>(valid: L::M, pts: &[Vec3], count: usize, skipped: &mut [u64; 3]) -> L::M {
    let mut vb = L::bits(valid);
    for (l, p) in pts.iter().enumerate().take(count) {
        if vb >> l & 1 == 0 {
            match classify(*p) {
                Err(Skip::NonFinite) => skipped[0] += 1,
                Err(Skip::Origin) => skipped[1] += 1,
                Err(Skip::Far) => skipped[2] += 1,
                // Rounding at the very limit: the reference keeps it; so do
                // we (it is far outside every SEPF anyway).
                Ok(_) => vb |= 1 << l,
            }
        }
    }
    vb &= L::FULL >> (L::N - count);
    L::from_bits(vb)
}

/// The kernel proper: lanes `L`, `NS` SEPFs, one rule, one exponent.
#[inline(always)]
fn run<L: Lanes, E: Exponent, const NS: usize, R: Rule>(
    e: E,
    ks: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    const { assert!(L::N <= MAX_LANES) };
    debug_assert!(points.len() <= MAX_SEQUENTIAL_BLOCK);
    let mut kc = [SepfC::<L>::new(&SepfK::placeholder()); NS];
    for s in 0..NS {
        kc[s] = SepfC::new(&ks[s]);
    }
    let zero = L::splat(0.0);
    let none = L::splat(-1.0);
    let mut st = State::<L, NS> {
        ax: [[zero; 9]; NS],
        bmax: [zero; 3],
        bmin: [zero; 3],
        sum: [zero; 3],
        near_r2: L::splat(f32::INFINITY),
        near_g: none,
        lim_k: [zero; NS],
        lim_g: [none; NS],
        nonzero: 0,
        active: 0,
        skipped: [0; 3],
    };
    let mut chunks = points.chunks_exact(L::N);
    let mut g = 0usize;
    for c in &mut chunks {
        group::<L, E, NS, R>(&e, &kc, c, L::N, g, &mut st);
        g += 1;
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        // NaN padding: invalid, not counted (lanes past `count`).
        let mut buf = [Vec3::NAN; MAX_LANES];
        buf[..rest.len()].copy_from_slice(rest);
        group::<L, E, NS, R>(&e, &kc, &buf[..L::N], rest.len(), g, &mut st);
    }
    finish(&st, ks, base)
}

/// Horizontal reduction of the lanes into an [`Accum`].
fn finish<L: Lanes, const NS: usize>(st: &State<L, NS>, ks: &[SepfK; NS], base: usize) -> Accum {
    let lanes = |v: L| {
        let mut a = [0.0f32; MAX_LANES];
        v.store(&mut a);
        a
    };
    let hmax = |v: L| lanes(v)[..L::N].iter().copied().fold(0.0, f32::max);
    let hmin = |v: L| lanes(v)[..L::N].iter().copied().fold(0.0, f32::min);
    let hsum = |v: L| lanes(v)[..L::N].iter().sum::<f32>();
    let idx = |g: f32, l: usize| base + g as usize * L::N + l;
    let mut acc = Accum {
        skipped_nonfinite: st.skipped[0],
        skipped_origin: st.skipped[1],
        skipped_far: st.skipped[2],
        nonzero: st.nonzero,
        active: st.active,
        ..Accum::default()
    };
    for (s, k) in ks.iter().enumerate() {
        let a = &st.ax[s];
        acc.axial[k.slot] = AxialAcc {
            along_max: hmax(a[0]),
            e1_max: hmax(a[1]),
            e1_min: hmin(a[2]),
            e2_max: hmax(a[3]),
            e2_min: hmin(a[4]),
            pinch_e1_max: hmax(a[5]),
            pinch_e1_min: hmin(a[6]),
            pinch_e2_max: hmax(a[7]),
            pinch_e2_min: hmin(a[8]),
        };
        let (lk, lg) = (lanes(st.lim_k[s]), lanes(st.lim_g[s]));
        for l in 0..L::N {
            if lg[l] >= 0.0 {
                let cand = Accum {
                    limiting: Some((lk[l], idx(lg[l], l), k.slot)),
                    ..Accum::default()
                };
                acc = acc.merge(cand);
            }
        }
    }
    acc.body_max = Vec3::from_array(st.bmax.map(hmax));
    acc.body_min = Vec3::from_array(st.bmin.map(hmin));
    acc.sum = Vec3::from_array(st.sum.map(hsum));
    let (nr, ng) = (lanes(st.near_r2), lanes(st.near_g));
    for l in 0..L::N {
        if ng[l] >= 0.0 {
            let cand = (nr[l], idx(ng[l], l));
            acc.nearest = Some(match acc.nearest {
                Some(a) if (a.0, a.1) <= cand => a,
                _ => cand,
            });
        }
    }
    acc
}

/// A step's kernel configuration: which SEPFs, which exponent, which rule.
#[derive(Clone, Copy)]
struct Plan {
    sepfs: [Option<SepfK>; 2],
    n: f32,
    rule: RuleKind,
}

impl Plan {
    fn new(setup: &StepSetup) -> Plan {
        let n = setup.params.n;
        let gate = PassGate::new(setup.params.r_u, setup.params.d_s);
        let mut sepfs = [None, None];
        let mut i = 0;
        for (slot, s) in [setup.command, setup.motion].iter().enumerate() {
            if let Some(s) = s {
                sepfs[i] = Some(SepfK::new(slot, s, n, gate));
                i += 1;
            }
        }
        let rule = match setup.params.aggregate {
            Aggregate::Axial => RuleKind::Axial,
            Aggregate::Extremal => RuleKind::Extremal,
            Aggregate::Sum | Aggregate::Mean => RuleKind::Sum,
        };
        Plan { sepfs, n, rule }
    }
}

/// Picks the monomorphised kernel for a plan. `$f` receives the exponent,
/// the SEPF array, the points and the base index; the SEPF count is a const
/// generic and the rule a [`Rule`] marker type.
macro_rules! dispatch {
    ($plan:expr, $points:expr, $base:expr, $f:ident) => {{
        let plan: &Plan = $plan;
        let n = plan.n;
        let k2 = (n * 0.5) as u32;
        if n == 4.0 {
            dispatch!(@ns plan, Four, $points, $base, $f)
        } else if n == (2 * k2) as f32 && (1..=32).contains(&k2) {
            let e = EvenInt {
                k: k2,
                sqrt_steps: (2 * k2).is_power_of_two().then(|| (2 * k2).trailing_zeros()),
                inv_n: 1.0 / n,
            };
            dispatch!(@ns plan, e, $points, $base, $f)
        } else {
            let e = Real { n, inv_n: 1.0 / n, half_m: ((n * 0.5).ceil() as u32).max(1) };
            dispatch!(@ns plan, e, $points, $base, $f)
        }
    }};
    (@ns $plan:ident, $e:expr, $points:expr, $base:expr, $f:ident) => {{
        match $plan.sepfs {
            [Some(a), Some(b)] => dispatch!(@rule $plan, $e, [a, b], 2, $points, $base, $f),
            [Some(a), None] => dispatch!(@rule $plan, $e, [a], 1, $points, $base, $f),
            _ => dispatch!(@rule $plan, $e, [], 0, $points, $base, $f),
        }
    }};
    (@rule $plan:ident, $e:expr, $s:expr, $ns:literal, $points:expr, $base:expr, $f:ident) => {{
        let s: [SepfK; $ns] = $s;
        match $plan.rule {
            RuleKind::Axial => $f::<_, $ns, AxialRule>($e, &s, $points, $base),
            RuleKind::Extremal => $f::<_, $ns, ExtremalRule>($e, &s, $points, $base),
            RuleKind::Sum => $f::<_, $ns, SumRule>($e, &s, $points, $base),
        }
    }};
}

#[inline(never)]
fn run_scalar<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    run::<f32, E, NS, R>(e, sepfs, points, base)
}

#[inline(never)]
fn run_portable<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    run::<Portable, E, NS, R>(e, sepfs, points, base)
}

/// The kernel on `__m256` lanes, compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU must have AVX2 and FMA ([`has_avx2_fma`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    run::<Avx2, E, NS, R>(e, sepfs, points, base)
}

/// The same `__m256` kernel where AVX-512VL is present too: the encoding
/// then has 32 vector registers (and mask registers for the selects), which
/// keeps the accumulators out of memory.
///
/// # Safety
/// The CPU must have AVX2, FMA, AVX-512F and AVX-512VL.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
unsafe fn run_avx512vl<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    run::<Avx2, E, NS, R>(e, sepfs, points, base)
}

/// The kernel on `__m512` lanes (16 points a group), compiled for AVX-512F.
///
/// # Safety
/// The CPU must have AVX-512F ([`LaneImpl::Avx512`]`.is_available()`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    run::<Avx512, E, NS, R>(e, sepfs, points, base)
}

// The `*_checked` wrappers are the only callers of the `unsafe fn`s above:
// each asserts the features its callee needs (a cached flag load, never
// failing: `batched_block` only picks an available impl).

#[cfg(target_arch = "x86_64")]
fn run_avx2_checked<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    assert!(LaneImpl::Avx2.is_available());
    // SAFETY: AVX2 and FMA are present (asserted).
    unsafe { run_avx2::<E, NS, R>(e, sepfs, points, base) }
}

#[cfg(target_arch = "x86_64")]
fn run_avx512vl_checked<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    assert!(LaneImpl::Avx2Vl.is_available());
    // SAFETY: AVX2, FMA, AVX-512F and AVX-512VL are present (asserted).
    unsafe { run_avx512vl::<E, NS, R>(e, sepfs, points, base) }
}

#[cfg(target_arch = "x86_64")]
fn run_avx512_checked<E: Exponent, const NS: usize, R: Rule>(
    e: E,
    sepfs: &[SepfK; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    assert!(LaneImpl::Avx512.is_available());
    // SAFETY: AVX-512F is present (asserted).
    unsafe { run_avx512::<E, NS, R>(e, sepfs, points, base) }
}

/// Whether this CPU runs the AVX2 + FMA build of the kernel.
pub fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Which lane implementation (the crate-private `Lanes` trait) the batched and parallel paths run
/// ([`crate::Filter::with_lanes`]). All give the same results to rounding
/// (the agreement tests run each one this CPU has).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LaneImpl {
    /// The first available of `Avx512`, `Avx2Vl`, `Avx2`, `Portable`.
    #[default]
    Auto,
    /// 16 lanes, `__m512` with AVX-512F (x86-64).
    Avx512,
    /// 8 lanes, `__m256` with AVX2 + FMA, compiled with AVX-512VL enabled
    /// (the EVEX encoding: 32 registers, mask registers) (x86-64).
    Avx2Vl,
    /// 8 lanes, `__m256` with AVX2 + FMA, VEX encoding only (x86-64).
    Avx2,
    /// 8 lanes, `[f32; 8]` with plain loops: every target.
    Portable,
}

impl LaneImpl {
    /// Every impl, `Auto` first, then widest first.
    pub const ALL: [LaneImpl; 5] = [
        LaneImpl::Auto,
        LaneImpl::Avx512,
        LaneImpl::Avx2Vl,
        LaneImpl::Avx2,
        LaneImpl::Portable,
    ];

    /// Whether this CPU can run it (`Auto` and `Portable` always).
    pub fn is_available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        let avx512f = || std::is_x86_feature_detected!("avx512f");
        match self {
            LaneImpl::Auto | LaneImpl::Portable => true,
            #[cfg(target_arch = "x86_64")]
            LaneImpl::Avx512 => avx512f(),
            #[cfg(target_arch = "x86_64")]
            LaneImpl::Avx2Vl => {
                has_avx2_fma() && avx512f() && std::is_x86_feature_detected!("avx512vl")
            }
            #[cfg(target_arch = "x86_64")]
            LaneImpl::Avx2 => has_avx2_fma(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The impl that runs: `self` if available and not `Auto`, else the
    /// first available of `Avx512`, `Avx2Vl`, `Avx2`, `Portable`.
    pub fn resolve(self) -> LaneImpl {
        if self != LaneImpl::Auto && self.is_available() {
            return self;
        }
        LaneImpl::ALL[1..]
            .iter()
            .copied()
            .find(|l| l.is_available())
            .unwrap_or(LaneImpl::Portable)
    }

    /// Points per lane group (`Auto`: of what it resolves to).
    pub fn lanes(self) -> usize {
        match self.resolve() {
            LaneImpl::Avx512 => 16,
            _ => 8,
        }
    }

    /// The name `FromStr` takes (`auto`, `avx512`, `avx2-vl`, `avx2`, `portable`).
    pub fn name(self) -> &'static str {
        match self {
            LaneImpl::Auto => "auto",
            LaneImpl::Avx512 => "avx512",
            LaneImpl::Avx2Vl => "avx2-vl",
            LaneImpl::Avx2 => "avx2",
            LaneImpl::Portable => "portable",
        }
    }
}

impl std::fmt::Display for LaneImpl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for LaneImpl {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        LaneImpl::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown lane impl `{s}` (expected auto, avx512, avx2-vl, avx2 or portable)"
                )
            })
    }
}

fn batched_block(plan: &Plan, points: &[Vec3], base: usize, lanes: LaneImpl) -> Accum {
    match lanes.resolve() {
        #[cfg(target_arch = "x86_64")]
        LaneImpl::Avx512 => dispatch!(plan, points, base, run_avx512_checked),
        #[cfg(target_arch = "x86_64")]
        LaneImpl::Avx2Vl => dispatch!(plan, points, base, run_avx512vl_checked),
        #[cfg(target_arch = "x86_64")]
        LaneImpl::Avx2 => dispatch!(plan, points, base, run_avx2_checked),
        _ => dispatch!(plan, points, base, run_portable),
    }
}

fn in_blocks(points: &[Vec3], f: impl Fn(&[Vec3], usize) -> Accum) -> Accum {
    points
        .chunks(MAX_SEQUENTIAL_BLOCK)
        .enumerate()
        .map(|(i, c)| f(c, i * MAX_SEQUENTIAL_BLOCK))
        .fold(Accum::default(), Accum::merge)
}

/// The fast formulas one point at a time.
pub(crate) fn scalar(setup: &StepSetup, points: &[Vec3]) -> Accum {
    let plan = Plan::new(setup);
    in_blocks(points, |c, base| dispatch!(&plan, c, base, run_scalar))
}

/// Lane groups of the points, on `lanes` ([`LaneImpl::resolve`]).
pub(crate) fn batched(setup: &StepSetup, points: &[Vec3], lanes: LaneImpl) -> Accum {
    let plan = Plan::new(setup);
    in_blocks(points, |c, base| batched_block(&plan, c, base, lanes))
}

/// The batched kernel over rayon blocks of [`PARALLEL_BLOCK`] points.
pub(crate) fn parallel(setup: &StepSetup, points: &[Vec3], lanes: LaneImpl) -> Accum {
    let plan = Plan::new(setup);
    points
        .par_chunks(PARALLEL_BLOCK)
        .enumerate()
        .fold(Accum::default, |acc, (i, c)| {
            acc.merge(batched_block(&plan, c, i * PARALLEL_BLOCK, lanes))
        })
        .reduce(Accum::default, Accum::merge)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use crate::reference;

    fn cloud(n: usize, seed: u64) -> Vec<Vec3> {
        let mut state = seed;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n)
            .map(|i| match i % 101 {
                0 => Vec3::new(f32::NAN, 1.0, 0.0),
                1 => Vec3::ZERO,
                2 => Vec3::new(1e30, 0.0, 0.0),
                _ => Vec3::new(
                    next() * 24.0 - 12.0,
                    next() * 24.0 - 12.0,
                    next() * 12.0 - 6.0,
                ),
            })
            .collect()
    }

    /// Every lane impl this CPU has (`Auto` resolves to one of them).
    fn impls() -> Vec<LaneImpl> {
        LaneImpl::ALL[1..]
            .iter()
            .copied()
            .filter(|l| l.is_available())
            .collect()
    }

    #[test]
    fn lane_impls_resolve_and_parse() {
        assert!(LaneImpl::Portable.is_available());
        let best = LaneImpl::Auto.resolve();
        assert_eq!(best, impls()[0]);
        for l in LaneImpl::ALL {
            assert_eq!(l.name().parse::<LaneImpl>(), Ok(l));
            assert!(l.resolve().is_available());
            assert_ne!(l.resolve(), LaneImpl::Auto);
        }
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx512f") {
            assert_eq!(best, LaneImpl::Avx512);
            assert_eq!(LaneImpl::Auto.lanes(), 16);
        }
        assert_eq!(LaneImpl::Portable.lanes(), 8);
    }

    /// Every lane impl this CPU has (the portable one too, which the
    /// integration tests reach only through `Filter::with_lanes`) agrees
    /// with the reference like the other paths.
    #[test]
    fn every_lane_impl_agrees_with_the_reference() {
        let setups = [
            (Vec3::new(1.2, 0.4, -0.1), Vec3::new(1.5, -0.5, 0.2)),
            (Vec3::new(2.9, 0.0, 0.0), Vec3::ZERO),
            (Vec3::ZERO, Vec3::new(0.0, 1.0, 0.0)),
            (Vec3::ZERO, Vec3::ZERO),
        ];
        for rule in Aggregate::ALL {
            for n in [2.0, 3.3, 4.0, 6.0, 7.5, 8.0] {
                for (i, &(v, v_in)) in setups.iter().enumerate() {
                    let params = Params {
                        n,
                        aggregate: rule,
                        ..Params::default()
                    };
                    let setup = StepSetup::new(&params, v, v_in);
                    let pts = cloud(2_000 + i, 0x1234_5678 + i as u64);
                    let want = reference::step(&setup, &pts);
                    let mut runs = vec![("scalar".to_string(), scalar(&setup, &pts))];
                    for l in impls() {
                        runs.push((l.to_string(), batched(&setup, &pts, l)));
                    }
                    for (name, acc) in runs {
                        let got = acc.output(&setup, &pts, EvalPath::Batched);
                        let m = v.length().max(v_in.length()).max(1e-3);
                        let tol = 1e-5
                            * m
                            * if rule == Aggregate::Sum {
                                (2 * want.diagnostics.points_active).max(1) as f32
                            } else {
                                1.0
                            };
                        let d = (want.v_ca - got.v_ca).abs().max_element();
                        assert!(
                            d <= tol,
                            "{name} {rule:?} n={n} {i}: {:?} vs {:?}",
                            got.v_ca,
                            want.v_ca
                        );
                        let (a, b) = (&want.diagnostics, &got.diagnostics);
                        assert_eq!(
                            (a.skipped_nonfinite, a.skipped_origin, a.skipped_far),
                            (b.skipped_nonfinite, b.skipped_origin, b.skipped_far),
                            "{name}"
                        );
                        assert!(
                            a.points_active.abs_diff(b.points_active) <= 1 + a.points_active / 100
                        );
                        assert!(
                            (a.limiting_strength - b.limiting_strength).abs() <= 1e-4,
                            "{name}"
                        );
                        assert_eq!(a.limiting_sepf.is_some(), b.limiting_sepf.is_some());
                        let (x, y) = (a.nearest.unwrap(), b.nearest.unwrap());
                        assert!(
                            (x.distance - y.distance).abs() <= 1e-5 * x.distance,
                            "{name}"
                        );
                    }
                }
            }
        }
    }

    /// Tail groups of every length, indices of nearest and limiting points.
    #[test]
    fn tails_and_indices() {
        let params = Params::default();
        let setup = StepSetup::new(&params, Vec3::new(1.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
        for len in 0..80 {
            let mut pts: Vec<Vec3> = (0..len)
                .map(|i| Vec3::new(20.0 + i as f32, 0.0, 0.0))
                .collect();
            if len > 0 {
                pts[len - 1] = Vec3::new(1.5, 0.1, 0.0);
            }
            let mut accs = vec![scalar(&setup, &pts)];
            accs.extend(impls().into_iter().map(|l| batched(&setup, &pts, l)));
            for acc in accs {
                assert_eq!(
                    acc.skipped_nonfinite + acc.skipped_origin + acc.skipped_far,
                    0
                );
                if len > 0 {
                    assert_eq!(acc.nearest.unwrap().1, len - 1);
                    assert_eq!(acc.limiting.unwrap().1, len - 1);
                    assert_eq!(acc.active, 1);
                } else {
                    assert!(acc.nearest.is_none() && acc.limiting.is_none());
                }
            }
        }
    }
}
