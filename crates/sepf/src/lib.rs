//! # sepf: the super-ellipsoidal potential function filter
//!
//! Turns an obstacle point cloud, the vehicle's current velocity `v` and the
//! operator's velocity command `v_in` into a safe velocity reference
//! `v_ref = clamp(v_in - v_ca, v_max)`. Pure math: no IPC, no I/O, no
//! allocation per step. The specification is `docs/specification.md` of
//! this repository (the math, the rules, the amendments, the tests).
//!
//! All vectors are in the vehicle body frame, FLU (x forward, y left, z up),
//! in SI units (m, m/s).
//!
//! ```
//! use sepf::{Filter, Params};
//! use glam::Vec3;
//! let filter = Filter::new(Params::default()).unwrap();
//! // A wall 1.2 m ahead, the vehicle flying at it at 1 m/s, the pilot pushing on.
//! let wall: Vec<Vec3> = (-20..=20)
//!     .flat_map(|i| (-20..=20).map(move |j| Vec3::new(1.2, i as f32 * 0.1, j as f32 * 0.1)))
//!     .collect();
//! let out = filter.step(&wall, Vec3::new(1.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0));
//! assert!(out.v_ref.x <= 0.0, "brakes: {:?}", out.v_ref);
//! assert!(out.v_ref.y.abs() < 1e-6, "symmetric wall: no lateral push");
//! ```

mod fastmath;
pub mod geometry;
mod kernel;
pub mod params;
pub mod reference;
mod simd;
mod step;

pub use geometry::{Frame, Sepf, SepfKind, SuperEllipsoid, EPS_SPEED};
pub use glam::Vec3;
pub use kernel::{has_avx2_fma, LaneImpl};
pub use params::{Aggregate, ParamError, Params};
pub use step::{Diagnostics, EvalPath, Filter, NearestPoint, StepOutput, StepSetup};

/// Points farther than this from the vehicle (m) are garbage from any real
/// sensor: skipped and counted as `skipped_far`.
pub const FAR_LIMIT_M: f32 = 1.0e6;

/// Points closer than this to the vehicle centre (m) have no direction:
/// skipped and counted as `skipped_origin`.
pub const ORIGIN_LIMIT_M: f32 = 1.0e-6;

/// `EvalPath::Auto` uses the batched kernel below this many points and the
/// parallel one at or above it.
///
/// Measured on the 2-vCPU dev VM with both vCPUs free (load average 1.4,
/// 16-lane kernel): `sepf-bench kernel --points P --n N --seconds 2
/// --rounds 5 --variants batched,parallel`, three invocations per size,
/// median of the per-invocation ratios parallel / batched:
///
/// | points | n = 4 | n = 3.3 |
/// |---|---|---|
/// | 8192 (one rayon block) | 1.00 | 1.00 |
/// | 16384 | 1.27 | 0.87 |
/// | 32768 | 0.70 | 0.74 |
/// | 65536 | 0.75 | 0.64 |
/// | 131072 | 0.68 | 0.58 |
/// | 300000 | 0.65 | 0.56 |
///
/// From 32768 points the second core pays at both exponents; at 16384 it
/// depends on `n` (and under load, when the second vCPU is busy, parallel
/// is up to 1.16x slower at any size: bench/README.md).
pub const PARALLEL_CROSSOVER_POINTS: usize = 32_768;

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
