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
pub mod frames;
pub mod geometry;
mod kernel;
mod output;
pub mod params;
pub mod reference;
mod setup;
mod simd;
mod step;

pub use geometry::{clamp_norm, Frame, Sepf, SepfKind, SuperEllipsoid, EPS_SPEED};
pub use glam::Vec3;
pub use kernel::{has_avx2_fma, LaneImpl};
pub use output::{Diagnostics, EvalPath, NearestPoint, StepOutput};
pub use params::{Aggregate, ParamError, Params};
pub use reference::{FAR_LIMIT_M, ORIGIN_LIMIT_M};
pub use setup::StepSetup;
pub use step::{Filter, PARALLEL_CROSSOVER_POINTS};
