//! Lanes of f32 for the batched kernel: one small trait, written against by
//! the kernel once, and three implementations of it:
//!
//! * [`f32`]: one lane, the scalar path;
//! * [`Portable`]: `[f32; 8]` with plain loops, for every target (SSE2
//!   x86-64, aarch64, ...): correct everywhere, vectorised where LLVM manages;
//! * [`Avx2`] (x86-64 only): `__m256` with AVX2 + FMA intrinsics. Its methods
//!   may only run inside a function compiled with
//!   `#[target_feature(enable = "avx2,fma")]` that is reached after
//!   [`crate::has_avx2_fma`] returned true; the kernel's entry guarantees it.
//! * [`Avx512`] (x86-64 only): sixteen lanes in a `__m512` with AVX-512F
//!   intrinsics and `__mmask16` masks, under the same rule for
//!   `#[target_feature(enable = "avx512f")]` after detecting `avx512f`.
//!
//! Every method is `#[inline(always)]` so that the whole kernel becomes one
//! function with its accumulators in registers.
//!
//! `log2`/`exp2` follow `fastmath.rs`'s algorithm (the AVX2 and AVX-512 ones
//! with FMA and a Newton-refined reciprocal instead of the division). The
//! AVX-512 estimates (`rsqrt14`, `rcp14`) start from 14 bits, not 12, so its
//! lanes are not bit-identical to the AVX2 ones, only as close to exact.

use glam::Vec3;

/// A group of `N` f32 lanes with the operations the kernel needs.
pub(crate) trait Lanes: Copy {
    /// Lanes per value.
    const N: usize;
    /// All lanes set in [`Lanes::bits`].
    const FULL: u32 = if Self::N == 32 {
        u32::MAX
    } else {
        (1u32 << Self::N) - 1
    };
    /// A per-lane boolean.
    type M: Copy;

    fn splat(v: f32) -> Self;
    /// `N` points (exactly) deinterleaved into x, y, z lanes.
    fn load_xyz(p: &[Vec3]) -> [Self; 3];
    /// The lanes, first `N` entries of `out`.
    fn store(self, out: &mut [f32]);

    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    /// `self * b + c` (fused where the target has it).
    fn mul_add(self, b: Self, c: Self) -> Self;
    fn abs(self) -> Self;
    fn sqrt(self) -> Self;
    /// `1 / sqrt(self)` to about 3e-7 relative.
    fn rsqrt(self) -> Self;
    /// `1 / self` to about 3e-7 relative.
    fn recip(self) -> Self;
    /// `max(self, w)`, keeping `self` when `w` is NaN.
    fn max_keep(self, w: Self) -> Self;
    /// `min(self, w)`, keeping `self` when `w` is NaN.
    fn min_keep(self, w: Self) -> Self;

    /// Ordered comparisons: false when either side is NaN.
    fn lt(self, o: Self) -> Self::M;
    fn le(self, o: Self) -> Self::M;
    fn ge(self, o: Self) -> Self::M;
    fn gt(self, o: Self) -> Self::M;
    /// `m ? a : b` per lane.
    fn select(m: Self::M, a: Self, b: Self) -> Self;
    fn and(a: Self::M, b: Self::M) -> Self::M;
    /// Bit `l` set when lane `l` is true.
    fn bits(m: Self::M) -> u32;
    fn from_bits(b: u32) -> Self::M;

    /// `fastmath::log2` per lane.
    fn log2(self) -> Self;
    /// `fastmath::exp2` per lane.
    fn exp2(self) -> Self;
}

// ---------------------------------------------------------------- one lane

impl Lanes for f32 {
    const N: usize = 1;
    type M = bool;
    #[inline(always)]
    fn splat(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn load_xyz(p: &[Vec3]) -> [Self; 3] {
        [p[0].x, p[0].y, p[0].z]
    }
    #[inline(always)]
    fn store(self, out: &mut [f32]) {
        out[0] = self;
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        self + o
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        self - o
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        self * o
    }
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        self / o
    }
    #[inline(always)]
    fn mul_add(self, b: Self, c: Self) -> Self {
        // Not `f32::mul_add`: without hardware FMA that is a libm call.
        self * b + c
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn rsqrt(self) -> Self {
        1.0 / f32::sqrt(self)
    }
    #[inline(always)]
    fn recip(self) -> Self {
        1.0 / self
    }
    #[inline(always)]
    fn max_keep(self, w: Self) -> Self {
        if w > self {
            w
        } else {
            self
        }
    }
    #[inline(always)]
    fn min_keep(self, w: Self) -> Self {
        if w < self {
            w
        } else {
            self
        }
    }
    #[inline(always)]
    fn lt(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn le(self, o: Self) -> bool {
        self <= o
    }
    #[inline(always)]
    fn ge(self, o: Self) -> bool {
        self >= o
    }
    #[inline(always)]
    fn gt(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        if m {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    fn and(a: bool, b: bool) -> bool {
        a & b
    }
    #[inline(always)]
    fn bits(m: bool) -> u32 {
        m as u32
    }
    #[inline(always)]
    fn from_bits(b: u32) -> bool {
        b & 1 != 0
    }
    #[inline(always)]
    fn log2(self) -> Self {
        crate::fastmath::log2(self)
    }
    #[inline(always)]
    fn exp2(self) -> Self {
        crate::fastmath::exp2(self)
    }
}

// ---------------------------------------------------------------- portable

/// Eight lanes as a plain array: the fallback for every target.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Portable(pub [f32; 8]);

macro_rules! map2 {
    ($a:expr, $b:expr, |$x:ident, $y:ident| $e:expr) => {{
        let (a, b) = ($a.0, $b.0);
        let mut out = [0.0f32; 8];
        for l in 0..8 {
            let ($x, $y) = (a[l], b[l]);
            out[l] = $e;
        }
        Portable(out)
    }};
}

macro_rules! cmp {
    ($a:expr, $b:expr, $op:tt) => {{
        let (a, b) = ($a.0, $b.0);
        let mut out = [false; 8];
        for l in 0..8 {
            out[l] = a[l] $op b[l];
        }
        out
    }};
}

impl Lanes for Portable {
    const N: usize = 8;
    type M = [bool; 8];
    #[inline(always)]
    fn splat(v: f32) -> Self {
        Portable([v; 8])
    }
    #[inline(always)]
    fn load_xyz(p: &[Vec3]) -> [Self; 3] {
        let p: &[Vec3; 8] = p.try_into().expect("8 points");
        [
            Portable(p.map(|p| p.x)),
            Portable(p.map(|p| p.y)),
            Portable(p.map(|p| p.z)),
        ]
    }
    #[inline(always)]
    fn store(self, out: &mut [f32]) {
        out[..8].copy_from_slice(&self.0);
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        map2!(self, o, |a, b| a + b)
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        map2!(self, o, |a, b| a - b)
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        map2!(self, o, |a, b| a * b)
    }
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        map2!(self, o, |a, b| a / b)
    }
    #[inline(always)]
    fn mul_add(self, b: Self, c: Self) -> Self {
        self.mul(b).add(c)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Portable(self.0.map(f32::abs))
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Portable(self.0.map(f32::sqrt))
    }
    #[inline(always)]
    fn rsqrt(self) -> Self {
        Portable(self.0.map(|x| 1.0 / x.sqrt()))
    }
    #[inline(always)]
    fn recip(self) -> Self {
        Portable(self.0.map(|x| 1.0 / x))
    }
    #[inline(always)]
    fn max_keep(self, w: Self) -> Self {
        map2!(self, w, |a, w| if w > a { w } else { a })
    }
    #[inline(always)]
    fn min_keep(self, w: Self) -> Self {
        map2!(self, w, |a, w| if w < a { w } else { a })
    }
    #[inline(always)]
    fn lt(self, o: Self) -> [bool; 8] {
        cmp!(self, o, <)
    }
    #[inline(always)]
    fn le(self, o: Self) -> [bool; 8] {
        cmp!(self, o, <=)
    }
    #[inline(always)]
    fn ge(self, o: Self) -> [bool; 8] {
        cmp!(self, o, >=)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> [bool; 8] {
        cmp!(self, o, >)
    }
    #[inline(always)]
    fn select(m: [bool; 8], a: Self, b: Self) -> Self {
        let mut out = [0.0f32; 8];
        for l in 0..8 {
            out[l] = if m[l] { a.0[l] } else { b.0[l] };
        }
        Portable(out)
    }
    #[inline(always)]
    fn and(a: [bool; 8], b: [bool; 8]) -> [bool; 8] {
        let mut out = [false; 8];
        for l in 0..8 {
            out[l] = a[l] & b[l];
        }
        out
    }
    #[inline(always)]
    fn bits(m: [bool; 8]) -> u32 {
        let mut b = 0;
        for (l, m) in m.iter().enumerate() {
            b |= (*m as u32) << l;
        }
        b
    }
    #[inline(always)]
    fn from_bits(b: u32) -> [bool; 8] {
        std::array::from_fn(|l| (b >> l) & 1 != 0)
    }
    #[inline(always)]
    fn log2(self) -> Self {
        Portable(self.0.map(crate::fastmath::log2))
    }
    #[inline(always)]
    fn exp2(self) -> Self {
        Portable(self.0.map(crate::fastmath::exp2))
    }
}

// ------------------------------------------------- fastmath on SIMD lanes

/// The two bit-field steps `fastmath`'s log2 and exp2 take outside float
/// arithmetic; with them, [`log2_lanes`] and [`exp2_lanes`] are written once
/// for every SIMD impl (all of them x86-64 for now).
#[cfg(target_arch = "x86_64")]
pub(crate) trait FloatBits: Lanes {
    /// For positive normal lanes: (unbiased exponent as f32, mantissa with
    /// the exponent field set to 0, in [1, 2)), read from the bits.
    fn exponent_mantissa(self) -> (Self, Self);
    /// `2^i` for lanes holding integers `i` in [-126, 127], built in the
    /// exponent field.
    fn pow2_int(self) -> Self;
    /// `m ? a : 0` per lane: one `and` (AVX2) or zero-masking move
    /// (AVX-512), cheaper than a blend.
    fn zero_unless(m: Self::M, a: Self) -> Self;
}

/// `fastmath::log2`'s algorithm on lanes: the division by a reciprocal with
/// a Newton step ([`Lanes::recip`]) and the polynomial in FMA Horner form
/// (within 4e-7 of fastmath, see the tests); below 1e-37 it gives -1000.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn log2_lanes<L: FloatBits>(x: L) -> L {
    let one = L::splat(1.0);
    let (e, m) = x.exponent_mantissa();
    let big = m.gt(L::splat(std::f32::consts::SQRT_2));
    let m = L::select(big, m.mul(L::splat(0.5)), m);
    let e = e.add(L::zero_unless(big, one));
    let s = m.sub(one).mul(m.add(one).recip());
    let s2 = s.mul(s);
    let mut p = L::splat(1.0 / 9.0);
    for c in [1.0 / 7.0, 1.0 / 5.0, 1.0 / 3.0, 1.0] {
        p = p.mul_add(s2, L::splat(c));
    }
    let r = L::splat(2.0 * std::f32::consts::LOG2_E)
        .mul(s)
        .mul_add(p, e);
    L::select(x.lt(L::splat(1e-37)), L::splat(-1000.0), r)
}

/// `fastmath::exp2`'s algorithm on lanes, the polynomial in FMA Horner form;
/// 0 below -126, and NaN gives 0 (the clamp's `max_keep` turns it into -127;
/// the kernel never passes one).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn exp2_lanes<L: FloatBits>(x: L) -> L {
    let y = L::splat(-127.0).max_keep(x).min_keep(L::splat(127.0));
    // Round to the nearest integer by the 1.5·2^23 trick.
    let magic = L::splat(12_582_912.0);
    let i = y.add(magic).sub(magic);
    let f = y.sub(i).mul(L::splat(std::f32::consts::LN_2));
    let mut p = L::splat(1.0 / 5040.0);
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p.mul_add(f, L::splat(c));
    }
    let r = p.mul(i.pow2_int());
    L::zero_unless(y.ge(L::splat(-126.0)), r)
}

// ---------------------------------------------------------------- AVX2

#[cfg(target_arch = "x86_64")]
pub(crate) use avx2::Avx2;

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Lanes;
    use core::arch::x86_64::*;
    use glam::Vec3;

    /// Eight lanes in one AVX register. Only constructed and used inside
    /// functions compiled with `avx2,fma` after runtime detection (see the
    /// module docs); every `unsafe` below relies on that alone.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Avx2(pub(super) __m256);

    /// `_MM_SHUFFLE` (not const-stable yet).
    const fn shuf(z: i32, y: i32, x: i32, w: i32) -> i32 {
        (z << 6) | (y << 4) | (x << 2) | w
    }

    macro_rules! avx {
        ($e:expr) => {
            // SAFETY: the CPU has AVX2 and FMA: `Avx2` values exist only in
            // code reached after `has_avx2_fma()` (module docs).
            unsafe { $e }
        };
    }

    impl Avx2 {
        #[inline(always)]
        fn c(v: f32) -> Avx2 {
            Avx2(avx!(_mm256_set1_ps(v)))
        }
    }

    impl Lanes for Avx2 {
        const N: usize = 8;
        type M = __m256;
        #[inline(always)]
        fn splat(v: f32) -> Self {
            Avx2::c(v)
        }
        #[inline(always)]
        fn load_xyz(p: &[Vec3]) -> [Self; 3] {
            assert!(p.len() == 8);
            let f = p.as_ptr() as *const f32;
            // SAFETY: 8 `Vec3` are 24 contiguous f32 (glam's Vec3 is three
            // f32, size 12, align 4); every load below stays inside them.
            // AVX is present (module docs).
            unsafe {
                // Points 0..3 in the low halves, 4..7 in the high halves.
                let m03 = _mm256_castps128_ps256(_mm_loadu_ps(f)); // x0 y0 z0 x1
                let m14 = _mm256_castps128_ps256(_mm_loadu_ps(f.add(4))); // y1 z1 x2 y2
                let m25 = _mm256_castps128_ps256(_mm_loadu_ps(f.add(8))); // z2 x3 y3 z3
                let m03 = _mm256_insertf128_ps::<1>(m03, _mm_loadu_ps(f.add(12)));
                let m14 = _mm256_insertf128_ps::<1>(m14, _mm_loadu_ps(f.add(16)));
                let m25 = _mm256_insertf128_ps::<1>(m25, _mm_loadu_ps(f.add(20)));
                let xy = _mm256_shuffle_ps::<{ shuf(2, 1, 3, 2) }>(m14, m25); // x2 y2 x3 y3
                let yz = _mm256_shuffle_ps::<{ shuf(1, 0, 2, 1) }>(m03, m14); // y0 z0 y1 z1
                let x = _mm256_shuffle_ps::<{ shuf(2, 0, 3, 0) }>(m03, xy);
                let y = _mm256_shuffle_ps::<{ shuf(3, 1, 2, 0) }>(yz, xy);
                let z = _mm256_shuffle_ps::<{ shuf(3, 0, 3, 1) }>(yz, m25);
                [Avx2(x), Avx2(y), Avx2(z)]
            }
        }
        #[inline(always)]
        fn store(self, out: &mut [f32]) {
            assert!(out.len() >= 8);
            // SAFETY: `out` holds at least 8 f32 (checked); AVX is present.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            Avx2(avx!(_mm256_add_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            Avx2(avx!(_mm256_sub_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            Avx2(avx!(_mm256_mul_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            Avx2(avx!(_mm256_div_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn mul_add(self, b: Self, c: Self) -> Self {
            Avx2(avx!(_mm256_fmadd_ps(self.0, b.0, c.0)))
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Avx2(avx!(_mm256_andnot_ps(_mm256_set1_ps(-0.0), self.0)))
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            Avx2(avx!(_mm256_sqrt_ps(self.0)))
        }
        #[inline(always)]
        fn rsqrt(self) -> Self {
            // 12-bit estimate and one Newton step: y (3 - x y²) / 2.
            avx!({
                let y = _mm256_rsqrt_ps(self.0);
                let xy = _mm256_mul_ps(self.0, y);
                let t = _mm256_fnmadd_ps(xy, y, _mm256_set1_ps(3.0));
                _mm256_mul_ps(_mm256_mul_ps(y, _mm256_set1_ps(0.5)), t)
            })
            .into()
        }
        #[inline(always)]
        fn recip(self) -> Self {
            // 12-bit estimate and one Newton step: y (2 - x y).
            avx!({
                let y = _mm256_rcp_ps(self.0);
                let t = _mm256_fnmadd_ps(self.0, y, _mm256_set1_ps(2.0));
                _mm256_mul_ps(y, t)
            })
            .into()
        }
        #[inline(always)]
        fn max_keep(self, w: Self) -> Self {
            // maxps returns its second operand when either is NaN.
            Avx2(avx!(_mm256_max_ps(w.0, self.0)))
        }
        #[inline(always)]
        fn min_keep(self, w: Self) -> Self {
            Avx2(avx!(_mm256_min_ps(w.0, self.0)))
        }
        #[inline(always)]
        fn lt(self, o: Self) -> __m256 {
            avx!(_mm256_cmp_ps::<_CMP_LT_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn le(self, o: Self) -> __m256 {
            avx!(_mm256_cmp_ps::<_CMP_LE_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn ge(self, o: Self) -> __m256 {
            avx!(_mm256_cmp_ps::<_CMP_GE_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn gt(self, o: Self) -> __m256 {
            avx!(_mm256_cmp_ps::<_CMP_GT_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn select(m: __m256, a: Self, b: Self) -> Self {
            Avx2(avx!(_mm256_blendv_ps(b.0, a.0, m)))
        }
        #[inline(always)]
        fn and(a: __m256, b: __m256) -> __m256 {
            avx!(_mm256_and_ps(a, b))
        }
        #[inline(always)]
        fn bits(m: __m256) -> u32 {
            avx!(_mm256_movemask_ps(m)) as u32
        }
        #[inline(always)]
        fn from_bits(b: u32) -> __m256 {
            avx!({
                let lane = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
                let hit = _mm256_and_si256(_mm256_set1_epi32(b as i32), lane);
                _mm256_castsi256_ps(_mm256_cmpeq_epi32(hit, lane))
            })
        }
        #[inline(always)]
        fn log2(self) -> Self {
            super::log2_lanes(self)
        }
        #[inline(always)]
        fn exp2(self) -> Self {
            super::exp2_lanes(self)
        }
    }

    impl super::FloatBits for Avx2 {
        #[inline(always)]
        fn exponent_mantissa(self) -> (Self, Self) {
            avx!({
                let bits = _mm256_castps_si256(self.0);
                let e = _mm256_sub_epi32(
                    _mm256_srli_epi32::<23>(_mm256_and_si256(bits, _mm256_set1_epi32(0x7f80_0000))),
                    _mm256_set1_epi32(127),
                );
                let m = _mm256_castsi256_ps(_mm256_or_si256(
                    _mm256_and_si256(bits, _mm256_set1_epi32(0x007f_ffff)),
                    _mm256_set1_epi32(0x3f80_0000),
                ));
                (Avx2(_mm256_cvtepi32_ps(e)), Avx2(m))
            })
        }
        #[inline(always)]
        fn pow2_int(self) -> Self {
            avx!({
                let i = _mm256_cvtps_epi32(self.0);
                Avx2(_mm256_castsi256_ps(_mm256_slli_epi32::<23>(
                    _mm256_add_epi32(i, _mm256_set1_epi32(127)),
                )))
            })
        }
        #[inline(always)]
        fn zero_unless(m: __m256, a: Self) -> Self {
            Avx2(avx!(_mm256_and_ps(m, a.0)))
        }
    }

    impl From<__m256> for Avx2 {
        #[inline(always)]
        fn from(v: __m256) -> Avx2 {
            Avx2(v)
        }
    }
}

// ---------------------------------------------------------------- AVX-512F

#[cfg(target_arch = "x86_64")]
pub(crate) use avx512::Avx512;

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Lanes;
    use core::arch::x86_64::*;
    use glam::Vec3;

    /// Sixteen lanes in one ZMM register, `__mmask16` masks. Only
    /// constructed and used inside functions compiled with `avx512f` after
    /// runtime detection ([`crate::kernel`]'s entry checks
    /// `is_x86_feature_detected!("avx512f")`); every `unsafe` below relies on
    /// that alone. Only AVX-512F instructions are used (no DQ/VL/BW).
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Avx512(pub(super) __m512);

    macro_rules! avx512 {
        ($e:expr) => {
            // SAFETY: the CPU has AVX-512F: `Avx512` values exist only in
            // code reached after detecting it (type docs).
            unsafe { $e }
        };
    }

    /// `vpermt2ps` indices gathering coordinate `c` of 16 interleaved points
    /// (f32 `3 j + c`, `j < 16`, of 48): `first` takes those among f32
    /// 0..32 from the first two registers into lanes `0..k`; `second` keeps
    /// lanes `0..k` of that and takes the rest from the third register.
    const fn gather_idx(c: usize) -> ([i32; 16], [i32; 16]) {
        let mut first = [0i32; 16];
        let mut second = [0i32; 16];
        let mut j = 0;
        while j < 16 {
            let f = 3 * j + c;
            if f < 32 {
                first[j] = f as i32; // 0..16 the first register, 16..32 the second
                second[j] = j as i32; // keep
            } else {
                second[j] = 16 + (f - 32) as i32; // from the third register
            }
            j += 1;
        }
        (first, second)
    }
    const IDX: [([i32; 16], [i32; 16]); 3] = [gather_idx(0), gather_idx(1), gather_idx(2)];

    impl Avx512 {
        #[inline(always)]
        fn c(v: f32) -> Avx512 {
            Avx512(avx512!(_mm512_set1_ps(v)))
        }
    }

    #[inline(always)]
    fn epi32(v: [i32; 16]) -> __m512i {
        // SAFETY: AVX-512F is present (type docs); 16 i32 are read.
        unsafe { _mm512_loadu_epi32(v.as_ptr()) }
    }

    impl Lanes for Avx512 {
        const N: usize = 16;
        type M = __mmask16;
        #[inline(always)]
        fn splat(v: f32) -> Self {
            Avx512::c(v)
        }
        #[inline(always)]
        fn load_xyz(p: &[Vec3]) -> [Self; 3] {
            assert!(p.len() == 16);
            let f = p.as_ptr() as *const f32;
            // SAFETY: 16 `Vec3` are 48 contiguous f32 (glam's Vec3 is three
            // f32, size 12, align 4); the three loads read exactly those.
            // AVX-512F is present (type docs).
            unsafe {
                let v0 = _mm512_loadu_ps(f);
                let v1 = _mm512_loadu_ps(f.add(16));
                let v2 = _mm512_loadu_ps(f.add(32));
                // No closure: it would not inherit the caller's features.
                let x = _mm512_permutex2var_ps(v0, epi32(IDX[0].0), v1);
                let y = _mm512_permutex2var_ps(v0, epi32(IDX[1].0), v1);
                let z = _mm512_permutex2var_ps(v0, epi32(IDX[2].0), v1);
                [
                    Avx512(_mm512_permutex2var_ps(x, epi32(IDX[0].1), v2)),
                    Avx512(_mm512_permutex2var_ps(y, epi32(IDX[1].1), v2)),
                    Avx512(_mm512_permutex2var_ps(z, epi32(IDX[2].1), v2)),
                ]
            }
        }
        #[inline(always)]
        fn store(self, out: &mut [f32]) {
            assert!(out.len() >= 16);
            // SAFETY: `out` holds at least 16 f32 (checked); AVX-512F present.
            unsafe { _mm512_storeu_ps(out.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            Avx512(avx512!(_mm512_add_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            Avx512(avx512!(_mm512_sub_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            Avx512(avx512!(_mm512_mul_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            Avx512(avx512!(_mm512_div_ps(self.0, o.0)))
        }
        #[inline(always)]
        fn mul_add(self, b: Self, c: Self) -> Self {
            Avx512(avx512!(_mm512_fmadd_ps(self.0, b.0, c.0)))
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Avx512(avx512!(_mm512_abs_ps(self.0)))
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            Avx512(avx512!(_mm512_sqrt_ps(self.0)))
        }
        #[inline(always)]
        fn rsqrt(self) -> Self {
            // 14-bit estimate and one Newton step: y (3 - x y²) / 2.
            Avx512(avx512!({
                let y = _mm512_rsqrt14_ps(self.0);
                let xy = _mm512_mul_ps(self.0, y);
                let t = _mm512_fnmadd_ps(xy, y, _mm512_set1_ps(3.0));
                _mm512_mul_ps(_mm512_mul_ps(y, _mm512_set1_ps(0.5)), t)
            }))
        }
        #[inline(always)]
        fn recip(self) -> Self {
            // 14-bit estimate and one Newton step: y (2 - x y).
            Avx512(avx512!({
                let y = _mm512_rcp14_ps(self.0);
                let t = _mm512_fnmadd_ps(self.0, y, _mm512_set1_ps(2.0));
                _mm512_mul_ps(y, t)
            }))
        }
        #[inline(always)]
        fn max_keep(self, w: Self) -> Self {
            // vmaxps returns its second operand when either is NaN.
            Avx512(avx512!(_mm512_max_ps(w.0, self.0)))
        }
        #[inline(always)]
        fn min_keep(self, w: Self) -> Self {
            Avx512(avx512!(_mm512_min_ps(w.0, self.0)))
        }
        #[inline(always)]
        fn lt(self, o: Self) -> __mmask16 {
            avx512!(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn le(self, o: Self) -> __mmask16 {
            avx512!(_mm512_cmp_ps_mask::<_CMP_LE_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn ge(self, o: Self) -> __mmask16 {
            avx512!(_mm512_cmp_ps_mask::<_CMP_GE_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn gt(self, o: Self) -> __mmask16 {
            avx512!(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(self.0, o.0))
        }
        #[inline(always)]
        fn select(m: __mmask16, a: Self, b: Self) -> Self {
            // mask_blend takes its second operand where the mask is set.
            Avx512(avx512!(_mm512_mask_blend_ps(m, b.0, a.0)))
        }
        #[inline(always)]
        fn and(a: __mmask16, b: __mmask16) -> __mmask16 {
            a & b
        }
        #[inline(always)]
        fn bits(m: __mmask16) -> u32 {
            u32::from(m)
        }
        #[inline(always)]
        fn from_bits(b: u32) -> __mmask16 {
            b as __mmask16
        }
        #[inline(always)]
        fn log2(self) -> Self {
            super::log2_lanes(self)
        }
        #[inline(always)]
        fn exp2(self) -> Self {
            super::exp2_lanes(self)
        }
    }

    impl super::FloatBits for Avx512 {
        #[inline(always)]
        fn exponent_mantissa(self) -> (Self, Self) {
            avx512!({
                let bits = _mm512_castps_si512(self.0);
                let e = _mm512_sub_epi32(
                    _mm512_srli_epi32::<23>(_mm512_and_si512(bits, _mm512_set1_epi32(0x7f80_0000))),
                    _mm512_set1_epi32(127),
                );
                let m = _mm512_castsi512_ps(_mm512_or_si512(
                    _mm512_and_si512(bits, _mm512_set1_epi32(0x007f_ffff)),
                    _mm512_set1_epi32(0x3f80_0000),
                ));
                (Avx512(_mm512_cvtepi32_ps(e)), Avx512(m))
            })
        }
        #[inline(always)]
        fn pow2_int(self) -> Self {
            avx512!({
                let i = _mm512_cvtps_epi32(self.0);
                Avx512(_mm512_castsi512_ps(_mm512_slli_epi32::<23>(
                    _mm512_add_epi32(i, _mm512_set1_epi32(127)),
                )))
            })
        }
        #[inline(always)]
        fn zero_unless(m: __mmask16, a: Self) -> Self {
            Avx512(avx512!(_mm512_maskz_mov_ps(m, a.0)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<Vec3> {
        (0..16)
            .map(|i| Vec3::new(i as f32, 100.0 + i as f32, 200.0 + i as f32))
            .collect()
    }

    fn check<L: Lanes>(lanes: [L; 3]) {
        let mut out = [[0.0f32; 16]; 3];
        for (o, l) in out.iter_mut().zip(lanes) {
            l.store(o);
        }
        for (j, o) in out.iter().enumerate() {
            for (l, v) in o.iter().take(L::N).enumerate() {
                assert_eq!(*v, 100.0 * j as f32 + l as f32);
            }
        }
    }

    /// The lanes of `L` holding `v` (first `L::N` of them), by way of
    /// `load_xyz`.
    #[inline(always)]
    fn lanes<L: Lanes>(v: &[f32; 16]) -> L {
        let p = v.map(|x| Vec3::new(x, 0.0, 0.0));
        L::load_xyz(&p[..L::N])[0]
    }

    #[inline(always)]
    fn out<L: Lanes>(v: L) -> [f32; 16] {
        let mut o = [0.0; 16];
        v.store(&mut o);
        o
    }

    /// log2/exp2/rsqrt/recip against the scalar versions; masks, selects
    /// and the NaN rules of `max_keep`/`min_keep` and the comparisons.
    #[inline(always)]
    fn lane_checks<L: Lanes>() {
        let n = L::N;
        let mut x = 1e-30f32;
        while x < 1e30 {
            let xs: [f32; 16] = std::array::from_fn(|l| match l % 8 {
                6 => 0.0,
                7 => 1.0,
                k => x * (1.0 + 0.2 * k as f32 + 0.01 * (l / 8) as f32),
            });
            let v = out(lanes::<L>(&xs).log2());
            for l in 0..n {
                let want = crate::fastmath::log2(xs[l]);
                assert!(
                    (v[l] - want).abs() <= 4e-7 * want.abs().max(1.0),
                    "log2 {}",
                    xs[l]
                );
            }
            let v = out(lanes::<L>(&xs).rsqrt());
            for l in (0..n).filter(|l| l % 8 < 6) {
                let want = 1.0 / (xs[l] as f64).sqrt();
                assert!(
                    ((v[l] as f64 - want) / want).abs() < 4e-7,
                    "rsqrt {}",
                    xs[l]
                );
            }
            let v = out(lanes::<L>(&xs).recip());
            for l in (0..n).filter(|l| l % 8 < 6) {
                if xs[l] < 1e37 && xs[l] > 1e-37 {
                    let want = 1.0 / xs[l] as f64;
                    assert!(
                        ((v[l] as f64 - want) / want).abs() < 4e-7,
                        "recip {}",
                        xs[l]
                    );
                }
            }
            x *= 1.37;
        }
        let mut y = -200.0f32;
        while y < 200.0 {
            let ys: [f32; 16] = std::array::from_fn(|l| y + 0.1 * l as f32);
            let v = out(lanes::<L>(&ys).exp2());
            for l in 0..n {
                let want = crate::fastmath::exp2(ys[l]);
                assert!((v[l] - want).abs() <= 1e-6 * want, "exp2 {}", ys[l]);
            }
            y += 0.77;
        }
        let nan = f32::NAN;
        let a: [f32; 16] = std::array::from_fn(|l| l as f32);
        let w: [f32; 16] = std::array::from_fn(|l| match l % 4 {
            0 => nan,
            1 => 100.0,
            2 => -100.0,
            _ => l as f32,
        });
        let (va, vw) = (lanes::<L>(&a), lanes::<L>(&w));
        let (mx, mn) = (out(va.max_keep(vw)), out(va.min_keep(vw)));
        let lt = L::bits(va.lt(vw));
        let ge = L::bits(va.ge(vw));
        let sel = out(L::select(L::from_bits(0b1010_0101_1100_0011), va, vw));
        for l in 0..n {
            let (a, w) = (a[l], w[l]);
            assert_eq!(mx[l], if w > a { w } else { a }, "max_keep {l}");
            assert_eq!(mn[l], if w < a { w } else { a }, "min_keep {l}");
            assert_eq!(lt >> l & 1 == 1, a < w, "lt {l}");
            assert_eq!(ge >> l & 1 == 1, a >= w, "ge {l}");
            let want = if 0b1010_0101_1100_0011u32 >> l & 1 == 1 {
                a
            } else {
                w
            };
            assert!(sel[l] == want || (sel[l].is_nan() && want.is_nan()), "{l}");
        }
        assert_eq!(L::bits(L::from_bits(u32::MAX)), L::FULL);
        assert_eq!(
            L::bits(L::and(L::from_bits(0b0110), L::from_bits(0b1100))),
            0b0100 & L::FULL
        );
    }

    #[test]
    fn deinterleave_keeps_lane_order() {
        let pts = cloud();
        check(Portable::load_xyz(&pts[..8]));
        check(<f32 as Lanes>::load_xyz(&pts[..1]));
        #[cfg(target_arch = "x86_64")]
        {
            if crate::has_avx2_fma() {
                // SAFETY: AVX2 and FMA were detected just above.
                unsafe { avx2_checks(&pts[..8]) }
            }
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: AVX-512F was detected just above.
                unsafe { avx512_checks(&pts) }
            }
        }
    }

    #[test]
    fn portable_and_scalar_lane_ops() {
        lane_checks::<Portable>();
        lane_checks::<f32>();
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn avx2_checks(pts: &[Vec3]) {
        check(Avx2::load_xyz(pts));
        lane_checks::<Avx2>();
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn avx512_checks(pts: &[Vec3]) {
        check(Avx512::load_xyz(pts));
        lane_checks::<Avx512>();
    }
}
