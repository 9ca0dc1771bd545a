//! The fast evaluation paths: the same math as `reference.rs`, rearranged.
//!
//! * No angles and no `R(u)`: with `S(p) = |x/a|^n + |y/b|^n + |z/c|^n` on the
//!   *unnormalised* local coordinates, `r / R(u) = S(p)^(1/n) =: rho`, so
//!   "outside the outer surface" is `S_o >= 1`, "inside the inner one" is
//!   `S_i <= 1` (no root needed), and the linear ramp
//!   `(R_o - r) / (R_o - R_i) = rho_i (1 - rho_o) / (rho_i - rho_o)`.
//! * `n = 4` and other even integers: powers by multiplication, roots by
//!   square roots where `n` is a power of two (`fastmath` otherwise).
//! * Points in lane groups (structure of arrays); a whole group is skipped
//!   when no point of it lies inside the bounding box of any outer SEPF — a
//!   test of three products per SEPF, no square root, which the exact
//!   super-ellipsoid is always inside of for `n >= 2`.
//! * Reductions are per-lane max/min/sums, merged at the end: associative and
//!   commutative, so the same code serves the rayon blocks.

use crate::fastmath;
use crate::geometry::Sepf;
use crate::params::Aggregate;
use crate::reference::{classify, Skip};
use crate::step::StepSetup;
use glam::Vec3;
use rayon::prelude::*;

/// Points per lane group of the batched kernel (one AVX2 register of f32).
pub const LANES: usize = 8;

/// Points per rayon block: big enough to amortise a task, small enough to
/// balance two to a few dozen cores.
pub const PARALLEL_BLOCK: usize = 8_192;

/// Sequential kernels index lanes with u32; longer slices go in blocks.
const MAX_SEQUENTIAL_BLOCK: usize = 1 << 30;

/// The axial reduction of one SEPF, in its own frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct AxialAcc {
    pub along_max: f32,
    pub e1_max: f32,
    pub e1_min: f32,
    pub e2_max: f32,
    pub e2_min: f32,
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
}

/// One SEPF as the kernel wants it: axis frame and inverse half-lengths.
#[derive(Debug, Clone, Copy)]
struct SepfLanes {
    slot: usize,
    m: f32,
    d: Vec3,
    e1: Vec3,
    e2: Vec3,
    // outer: 1/a_front, 1/a_back, 1/b, 1/c
    o: [f32; 4],
    // inner
    i: [f32; 4],
}

impl SepfLanes {
    fn new(slot: usize, s: &Sepf) -> SepfLanes {
        SepfLanes {
            slot,
            m: s.magnitude,
            d: s.frame.d,
            e1: s.frame.e1,
            e2: s.frame.e2,
            o: [
                1.0 / s.outer.a_front,
                1.0 / s.outer.a_back,
                1.0 / s.outer.b,
                1.0 / s.outer.c,
            ],
            i: [
                1.0 / s.inner.a_front,
                1.0 / s.inner.a_back,
                1.0 / s.inner.b,
                1.0 / s.inner.c,
            ],
        }
    }
}

/// How `|t|^n` and `s^(1/n)` are computed, chosen once per step.
trait Exponent: Copy {
    fn pow<const L: usize>(&self, t: [f32; L]) -> [f32; L];
    fn root<const L: usize>(&self, s: [f32; L]) -> [f32; L];
}

/// `n = 4`, the default: two squarings, two square roots.
#[derive(Clone, Copy)]
struct Four;
impl Exponent for Four {
    #[inline(always)]
    fn pow<const L: usize>(&self, t: [f32; L]) -> [f32; L] {
        t.map(|t| {
            let t2 = t * t;
            t2 * t2
        })
    }
    #[inline(always)]
    fn root<const L: usize>(&self, s: [f32; L]) -> [f32; L] {
        s.map(|s| s.sqrt().sqrt())
    }
}

/// Any even integer `n = 2k`: `k` multiplications of `t²`; the root by `j`
/// square roots when `n = 2^j`, by `fastmath` otherwise.
#[derive(Clone, Copy)]
struct EvenInt {
    k: u32,
    sqrt_steps: Option<u32>,
    inv_n: f32,
}
impl Exponent for EvenInt {
    #[inline(always)]
    fn pow<const L: usize>(&self, t: [f32; L]) -> [f32; L] {
        let t2 = t.map(|t| t * t);
        let mut acc = t2;
        for _ in 1..self.k {
            for l in 0..L {
                acc[l] *= t2[l];
            }
        }
        acc
    }
    #[inline(always)]
    fn root<const L: usize>(&self, mut s: [f32; L]) -> [f32; L] {
        match self.sqrt_steps {
            Some(j) => {
                for _ in 0..j {
                    s = s.map(f32::sqrt);
                }
                s
            }
            None => s.map(|s| fastmath::exp2(fastmath::log2(s) * self.inv_n)),
        }
    }
}

/// Any real `n >= 2`: `exp2(n log2 |t|)`, vectorised.
#[derive(Clone, Copy)]
struct Real {
    n: f32,
    inv_n: f32,
}
impl Exponent for Real {
    #[inline(always)]
    fn pow<const L: usize>(&self, t: [f32; L]) -> [f32; L] {
        t.map(|t| fastmath::pow_abs(t, self.n))
    }
    #[inline(always)]
    fn root<const L: usize>(&self, s: [f32; L]) -> [f32; L] {
        s.map(|s| fastmath::exp2(fastmath::log2(s) * self.inv_n))
    }
}

const AXIAL: u8 = 0;
const EXTREMAL: u8 = 1;
const SUM: u8 = 2; // also mean: same sums, plus the non-zero count

/// Per-lane state of a sequential run.
struct LaneAcc<const L: usize> {
    along_max: [[f32; L]; 2],
    e1_max: [[f32; L]; 2],
    e1_min: [[f32; L]; 2],
    e2_max: [[f32; L]; 2],
    e2_min: [[f32; L]; 2],
    bmax: [[f32; L]; 3],
    bmin: [[f32; L]; 3],
    sum: [[f32; L]; 3],
    nonzero: [u32; L],
    active: [u32; L],
    near_r2: [f32; L],
    near_idx: [u32; L],
    lim_k: [[f32; L]; 2],
    lim_idx: [[u32; L]; 2],
}

impl<const L: usize> LaneAcc<L> {
    fn new() -> Self {
        LaneAcc {
            along_max: [[0.0; L]; 2],
            e1_max: [[0.0; L]; 2],
            e1_min: [[0.0; L]; 2],
            e2_max: [[0.0; L]; 2],
            e2_min: [[0.0; L]; 2],
            bmax: [[0.0; L]; 3],
            bmin: [[0.0; L]; 3],
            sum: [[0.0; L]; 3],
            nonzero: [0; L],
            active: [0; L],
            near_r2: [f32::INFINITY; L],
            near_idx: [u32::MAX; L],
            lim_k: [[0.0; L]; 2],
            lim_idx: [[u32::MAX; L]; 2],
        }
    }
}

/// `max` that keeps `acc` when `w` is NaN: one `maxps`, no NaN fix-up.
#[inline(always)]
fn fmax(acc: f32, w: f32) -> f32 {
    if w > acc {
        w
    } else {
        acc
    }
}
/// `min` that keeps `acc` when `w` is NaN.
#[inline(always)]
fn fmin(acc: f32, w: f32) -> f32 {
    if w < acc {
        w
    } else {
        acc
    }
}

#[inline(always)]
fn hmax<const L: usize>(a: &[f32; L]) -> f32 {
    a.iter().copied().fold(0.0, f32::max)
}
#[inline(always)]
fn hmin<const L: usize>(a: &[f32; L]) -> f32 {
    a.iter().copied().fold(0.0, f32::min)
}

/// The kernel proper: `L` lanes, `NS` SEPFs, one rule, one exponent strategy.
#[inline(always)]
fn run<E: Exponent, const L: usize, const NS: usize, const RULE: u8>(
    e: E,
    sepfs: &[SepfLanes; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    let mut st = LaneAcc::<L>::new();
    let mut skipped = [0u64; 3];
    let groups = points.len().div_ceil(L);

    for g in 0..groups {
        let start = g * L;
        let end = (start + L).min(points.len());
        let chunk = &points[start..end];
        // Structure of arrays; the tail is padded with NaN (outside of every
        // SEPF, not counted: we count invalid lanes only below `end`).
        let mut x = [f32::NAN; L];
        let mut y = [f32::NAN; L];
        let mut z = [f32::NAN; L];
        for (l, p) in chunk.iter().enumerate() {
            x[l] = p.x;
            y[l] = p.y;
            z[l] = p.z;
        }
        let mut r2 = [0.0f32; L];
        let mut valid = [false; L];
        let lim_lo = crate::ORIGIN_LIMIT_M * crate::ORIGIN_LIMIT_M;
        let lim_hi = crate::FAR_LIMIT_M * crate::FAR_LIMIT_M;
        for l in 0..L {
            r2[l] = x[l] * x[l] + y[l] * y[l] + z[l] * z[l];
            // NaN and overflow fail both comparisons.
            valid[l] = r2[l] >= lim_lo && r2[l] <= lim_hi;
        }
        let n_valid = valid.iter().filter(|v| **v).count();
        if n_valid != L {
            // Rare: classify the bad points one by one (same rules as the
            // reference, so the counts match exactly).
            for (l, p) in chunk.iter().enumerate() {
                if !valid[l] {
                    match classify(*p) {
                        Err(Skip::NonFinite) => skipped[0] += 1,
                        Err(Skip::Origin) => skipped[1] += 1,
                        Err(Skip::Far) => skipped[2] += 1,
                        // Rounding at the very limit: the reference keeps it;
                        // so do we (it is far outside every SEPF anyway).
                        Ok(_) => valid[l] = true,
                    }
                }
            }
        }
        let idx0 = start as u32;
        for l in 0..L {
            let r2m = if valid[l] { r2[l] } else { f32::INFINITY };
            if r2m < st.near_r2[l] {
                st.near_r2[l] = r2m;
                st.near_idx[l] = idx0 + l as u32;
            }
        }

        // Local coordinates and the cheap box test against each outer SEPF.
        let mut lx = [[0.0f32; L]; NS];
        let mut ly = [[0.0f32; L]; NS];
        let mut lz = [[0.0f32; L]; NS];
        let mut in_box = [[false; L]; NS];
        let mut any = false;
        for s in 0..NS {
            let k = &sepfs[s];
            for l in 0..L {
                lx[s][l] = x[l] * k.d.x + y[l] * k.d.y + z[l] * k.d.z;
                ly[s][l] = x[l] * k.e1.x + y[l] * k.e1.y + z[l] * k.e1.z;
                lz[s][l] = x[l] * k.e2.x + y[l] * k.e2.y + z[l] * k.e2.z;
                let ia = if lx[s][l] >= 0.0 { k.o[0] } else { k.o[1] };
                let b = (lx[s][l] * ia).abs() < 1.0
                    && (ly[s][l] * k.o[2]).abs() < 1.0
                    && (lz[s][l] * k.o[3]).abs() < 1.0;
                in_box[s][l] = b && valid[l];
            }
            any |= in_box[s].iter().any(|b| *b);
        }
        if !any {
            continue;
        }

        let mut inv_r = [0.0f32; L];
        for l in 0..L {
            inv_r[l] = 1.0 / r2[l].sqrt();
        }
        let mut act = [false; L];
        for s in 0..NS {
            let k = &sepfs[s];
            let mut to = [[0.0f32; L]; 3];
            let mut ti = [[0.0f32; L]; 3];
            for l in 0..L {
                let front = lx[s][l] >= 0.0;
                to[0][l] = lx[s][l] * if front { k.o[0] } else { k.o[1] };
                to[1][l] = ly[s][l] * k.o[2];
                to[2][l] = lz[s][l] * k.o[3];
                ti[0][l] = lx[s][l] * if front { k.i[0] } else { k.i[1] };
                ti[1][l] = ly[s][l] * k.i[2];
                ti[2][l] = lz[s][l] * k.i[3];
            }
            let po = [e.pow(to[0]), e.pow(to[1]), e.pow(to[2])];
            let pi = [e.pow(ti[0]), e.pow(ti[1]), e.pow(ti[2])];
            let mut so = [0.0f32; L];
            let mut si = [0.0f32; L];
            for l in 0..L {
                so[l] = po[0][l] + po[1][l] + po[2][l];
                si[l] = pi[0][l] + pi[1][l] + pi[2][l];
            }
            let rho_o = e.root(so);
            let rho_i = e.root(si);
            let mut kk = [0.0f32; L];
            let mut strength = [0.0f32; L];
            for l in 0..L {
                let inside_outer = in_box[s][l] && so[l] < 1.0;
                let inside_inner = si[l] <= 1.0;
                let ramp = rho_i[l] * (1.0 - rho_o[l]) / (rho_i[l] - rho_o[l]);
                let st_l = if inside_inner { 1.0 } else { ramp };
                strength[l] = if inside_outer { st_l } else { 0.0 };
                kk[l] = if inside_outer { k.m * st_l * inv_r[l] } else { 0.0 };
                act[l] |= inside_outer;
            }
            let slot = k.slot;
            for l in 0..L {
                if strength[l] > st.lim_k[slot][l] {
                    st.lim_k[slot][l] = strength[l];
                    st.lim_idx[slot][l] = idx0 + l as u32;
                }
            }
            match RULE {
                AXIAL => {
                    for l in 0..L {
                        let wa = kk[l] * lx[s][l];
                        let w1 = kk[l] * ly[s][l];
                        let w2 = kk[l] * lz[s][l];
                        st.along_max[slot][l] = fmax(st.along_max[slot][l], wa);
                        st.e1_max[slot][l] = fmax(st.e1_max[slot][l], w1);
                        st.e1_min[slot][l] = fmin(st.e1_min[slot][l], w1);
                        st.e2_max[slot][l] = fmax(st.e2_max[slot][l], w2);
                        st.e2_min[slot][l] = fmin(st.e2_min[slot][l], w2);
                    }
                }
                EXTREMAL => {
                    for l in 0..L {
                        let w = [kk[l] * x[l], kk[l] * y[l], kk[l] * z[l]];
                        for j in 0..3 {
                            st.bmax[j][l] = fmax(st.bmax[j][l], w[j]);
                            st.bmin[j][l] = fmin(st.bmin[j][l], w[j]);
                        }
                    }
                }
                _ => {
                    for l in 0..L {
                        // kk is 0 for the padding and skipped lanes.
                        st.sum[0][l] += kk[l] * if kk[l] != 0.0 { x[l] } else { 0.0 };
                        st.sum[1][l] += kk[l] * if kk[l] != 0.0 { y[l] } else { 0.0 };
                        st.sum[2][l] += kk[l] * if kk[l] != 0.0 { z[l] } else { 0.0 };
                        st.nonzero[l] += (kk[l] > 0.0) as u32;
                    }
                }
            }
        }
        for l in 0..L {
            st.active[l] += act[l] as u32;
        }
    }

    // Horizontal reduction of the lanes.
    let mut acc = Accum {
        skipped_nonfinite: skipped[0],
        skipped_origin: skipped[1],
        skipped_far: skipped[2],
        ..Accum::default()
    };
    for s in sepfs.iter() {
        let slot = s.slot;
        acc.axial[slot] = AxialAcc {
            along_max: hmax(&st.along_max[slot]),
            e1_max: hmax(&st.e1_max[slot]),
            e1_min: hmin(&st.e1_min[slot]),
            e2_max: hmax(&st.e2_max[slot]),
            e2_min: hmin(&st.e2_min[slot]),
        };
        for l in 0..L {
            if st.lim_idx[slot][l] != u32::MAX {
                let cand = Accum {
                    limiting: Some((st.lim_k[slot][l], base + st.lim_idx[slot][l] as usize, slot)),
                    ..Accum::default()
                };
                acc = acc.merge(cand);
            }
        }
    }
    acc.body_max = Vec3::new(hmax(&st.bmax[0]), hmax(&st.bmax[1]), hmax(&st.bmax[2]));
    acc.body_min = Vec3::new(hmin(&st.bmin[0]), hmin(&st.bmin[1]), hmin(&st.bmin[2]));
    acc.sum = Vec3::new(
        st.sum[0].iter().sum(),
        st.sum[1].iter().sum(),
        st.sum[2].iter().sum(),
    );
    acc.nonzero = st.nonzero.iter().map(|c| *c as u64).sum();
    acc.active = st.active.iter().map(|c| *c as u64).sum();
    for l in 0..L {
        if st.near_idx[l] != u32::MAX {
            let cand = (st.near_r2[l], base + st.near_idx[l] as usize);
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
    sepfs: [Option<SepfLanes>; 2],
    n: f32,
    rule: u8,
}

impl Plan {
    fn new(setup: &StepSetup) -> Plan {
        let mut sepfs = [None, None];
        let mut i = 0;
        for (slot, s) in [setup.command, setup.motion].iter().enumerate() {
            if let Some(s) = s {
                sepfs[i] = Some(SepfLanes::new(slot, s));
                i += 1;
            }
        }
        let rule = match setup.params.aggregate {
            Aggregate::Axial => AXIAL,
            Aggregate::Extremal => EXTREMAL,
            Aggregate::Sum | Aggregate::Mean => SUM,
        };
        Plan {
            sepfs,
            n: setup.params.n,
            rule,
        }
    }
}

/// Picks the monomorphised kernel for a plan. `$call` receives the
/// exponent, the SEPF array and the rule as generics.
macro_rules! dispatch {
    ($plan:expr, $points:expr, $base:expr, $f:ident, $lanes:tt) => {{
        let plan: &Plan = $plan;
        let n = plan.n;
        let k2 = (n * 0.5) as u32;
        if n == 4.0 {
            dispatch!(@ns plan, Four, $points, $base, $f, $lanes)
        } else if n == (2 * k2) as f32 && (1..=32).contains(&k2) {
            let e = EvenInt {
                k: k2,
                sqrt_steps: (2 * k2).is_power_of_two().then(|| (2 * k2).trailing_zeros()),
                inv_n: 1.0 / n,
            };
            dispatch!(@ns plan, e, $points, $base, $f, $lanes)
        } else {
            dispatch!(@ns plan, Real { n, inv_n: 1.0 / n }, $points, $base, $f, $lanes)
        }
    }};
    (@ns $plan:ident, $e:expr, $points:expr, $base:expr, $f:ident, $lanes:tt) => {{
        match $plan.sepfs {
            [Some(a), Some(b)] => dispatch!(@rule $plan, $e, [a, b], 2, $points, $base, $f, $lanes),
            [Some(a), None] => dispatch!(@rule $plan, $e, [a], 1, $points, $base, $f, $lanes),
            _ => dispatch!(@rule $plan, $e, [], 0, $points, $base, $f, $lanes),
        }
    }};
    (@rule $plan:ident, $e:expr, $s:expr, $ns:literal, $points:expr, $base:expr, $f:ident, $lanes:tt) => {{
        let s: [SepfLanes; $ns] = $s;
        match $plan.rule {
            AXIAL => $f::<_, $lanes, $ns, AXIAL>($e, &s, $points, $base),
            EXTREMAL => $f::<_, $lanes, $ns, EXTREMAL>($e, &s, $points, $base),
            _ => $f::<_, $lanes, $ns, SUM>($e, &s, $points, $base),
        }
    }};
}

#[inline(never)]
fn run_plain<E: Exponent, const L: usize, const NS: usize, const RULE: u8>(
    e: E,
    sepfs: &[SepfLanes; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    run::<E, L, NS, RULE>(e, sepfs, points, base)
}

/// The same kernel compiled for AVX2 + FMA (chosen at run time).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_avx2<E: Exponent, const L: usize, const NS: usize, const RULE: u8>(
    e: E,
    sepfs: &[SepfLanes; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    run::<E, L, NS, RULE>(e, sepfs, points, base)
}

#[cfg(target_arch = "x86_64")]
fn run_avx2_safe<E: Exponent, const L: usize, const NS: usize, const RULE: u8>(
    e: E,
    sepfs: &[SepfLanes; NS],
    points: &[Vec3],
    base: usize,
) -> Accum {
    // SAFETY: only called after `has_avx2_fma()` returned true.
    unsafe { run_avx2::<E, L, NS, RULE>(e, sepfs, points, base) }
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

fn batched_block(plan: &Plan, points: &[Vec3], base: usize) -> Accum {
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx2_fma() {
            return dispatch!(plan, points, base, run_avx2_safe, LANES);
        }
    }
    dispatch!(plan, points, base, run_plain, LANES)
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
    in_blocks(points, |c, base| dispatch!(&plan, c, base, run_plain, 1))
}

/// Lane groups of [`LANES`] points, AVX2 + FMA when available.
pub(crate) fn batched(setup: &StepSetup, points: &[Vec3]) -> Accum {
    let plan = Plan::new(setup);
    in_blocks(points, |c, base| batched_block(&plan, c, base))
}

/// The batched kernel over rayon blocks of [`PARALLEL_BLOCK`] points.
pub(crate) fn parallel(setup: &StepSetup, points: &[Vec3]) -> Accum {
    let plan = Plan::new(setup);
    points
        .par_chunks(PARALLEL_BLOCK)
        .enumerate()
        .map(|(i, c)| batched_block(&plan, c, i * PARALLEL_BLOCK))
        .reduce(Accum::default, Accum::merge)
}
