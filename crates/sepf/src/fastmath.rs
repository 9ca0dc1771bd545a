//! Branch-free `log2`/`exp2` for f32, written so the compiler vectorises them
//! across lanes (no table, no libm call, selects instead of branches). Used
//! for real exponents `n` (e.g. 3.3), where `powf` per point per term would
//! dominate the step. Accuracy: a few ulp over the ranges the kernel uses
//! (checked against `f32::log2`/`f32::exp2` in the tests below); `|t|^n` errs
//! by about `1e-6 (1 + |n log2 t|)` relative, which matters only for terms far
//! below 1 that the sum `S` does not feel.

const SQRT_2: f32 = std::f32::consts::SQRT_2;
const LOG2_E: f32 = std::f32::consts::LOG2_E;
const LN_2: f32 = std::f32::consts::LN_2;

/// `log2(x)` for `x > 0`; `x` below 1e-37 (zero, subnormals) gives -1000 so
/// that `exp2(n * log2(x))` is 0.
#[inline(always)]
pub fn log2(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    let big = m > SQRT_2;
    let m = if big { m * 0.5 } else { m }; // [0.707, 1.414)
    let e = e + big as i32;
    // ln m = 2 atanh(s), s = (m - 1) / (m + 1), |s| <= 0.172: five odd terms
    // leave an error below 1e-9.
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let p = 1.0 + s2 * (1.0 / 3.0 + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0))));
    let r = e as f32 + (2.0 * LOG2_E) * s * p;
    if x < 1e-37 {
        -1000.0
    } else {
        r
    }
}

/// `2^y`; 0 below -126, saturates at 2^127.
#[inline(always)]
pub fn exp2(y: f32) -> f32 {
    let y = y.clamp(-127.0, 127.0);
    // Round to nearest with the 1.5 * 2^23 trick: vectorises on every target
    // (`round`/`floor` become libm calls without SSE4.1).
    let i = (y + 12_582_912.0) - 12_582_912.0;
    let f = y - i; // [-0.5, 0.5]
    let x = f * LN_2; // |x| <= 0.347: Taylor to x^7 errs below 6e-9
    let p = 1.0
        + x * (1.0
            + x * (0.5
                + x * (1.0 / 6.0
                    + x * (1.0 / 24.0
                        + x * (1.0 / 120.0 + x * (1.0 / 720.0 + x * (1.0 / 5040.0)))))));
    let scale = f32::from_bits(((i as i32 + 127) as u32) << 23);
    if y < -126.0 {
        0.0
    } else {
        p * scale
    }
}

/// `|t|^n` for real `n >= 2` (the kernel does this lane-wise with
/// `n log2 |t|` shared between its outer and inner terms).
#[cfg(test)]
pub fn pow_abs(t: f32, n: f32) -> f32 {
    exp2(n * log2(t.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f32, b: f32) -> f32 {
        (a - b).abs() / b.abs().max(1e-30)
    }

    #[test]
    fn log2_matches_std() {
        let mut x = 1e-30f32;
        while x < 1e30 {
            let got = log2(x);
            let want = x.log2();
            assert!(
                (got - want).abs() <= 4e-7 * want.abs().max(1.0),
                "{x}: {got} vs {want}"
            );
            x *= 1.0173;
        }
        assert_eq!(log2(0.0), -1000.0);
    }

    #[test]
    fn exp2_matches_std() {
        let mut y = -125.9f32;
        while y < 126.0 {
            assert!(rel(exp2(y), y.exp2()) < 1e-6, "{y}");
            y += 0.0137;
        }
        assert_eq!(exp2(-200.0), 0.0);
        assert_eq!(exp2(-1000.0 * 3.3), 0.0);
    }

    #[test]
    fn pow_abs_matches_powf() {
        for &n in &[2.0f32, 3.3, 4.0, 7.5, 12.0] {
            let mut t = 1e-4f32;
            while t < 50.0 {
                let want = t.powf(n);
                if want < 1e37 {
                    // f32 exp/log: the error grows with the exponent's size.
                    let tol = 1e-6 * (1.0 + (n * t.log2()).abs());
                    let e = rel(pow_abs(-t, n), want);
                    assert!(e < tol, "{t}^{n}: {e} > {tol}");
                }
                t *= 1.031;
            }
            assert_eq!(pow_abs(0.0, n), 0.0);
        }
    }
}
