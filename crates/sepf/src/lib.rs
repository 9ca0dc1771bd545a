//! # sepf: the super-ellipsoidal potential function filter
//!
//! Turns an obstacle point cloud, the vehicle's current velocity `v` and the
//! operator's velocity command `v_in` into a safe velocity reference
//! `v_ref = clamp(v_in - v_ca, v_max)`. Pure math: no IPC, no I/O, no
//! allocation per step. The specification is `SEPF.md` of the design docs.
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
/// Not a measured optimum. `sepf-bench kernel --variants batched,parallel`
/// (bench/README.md, "PARALLEL_CROSSOVER_POINTS") on the 2-vCPU dev VM with
/// the 16-lane kernel found parallel 1.10-1.16x *slower* than batched at
/// every size from 16k to 150k points at n = 4 while another process held
/// the second vCPU (never quiet in that session), and 0.53-0.67x at five of
/// seven sizes from 16k to 150k points at n = 3.3 in the one stretch where
/// that vCPU was mostly free. Below
/// one rayon block (8192 points) parallel runs a single task, so it is never
/// faster. Kept at 32768 until a quiet re-measure at n = 4 says otherwise.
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
