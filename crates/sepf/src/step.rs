//! One filter step: choosing an evaluation path for a cloud and running it
//! from the step's [`StepSetup`].

use crate::kernel::{self, LaneImpl};
use crate::output::{EvalPath, StepOutput};
use crate::params::{ParamError, Params};
use crate::reference;
use crate::setup::StepSetup;
use glam::Vec3;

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

    /// The parameters this filter runs with (validated at construction).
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
            EvalPath::Scalar => kernel::scalar(&setup, points).output(&setup, points, path),
            EvalPath::Batched => {
                kernel::batched(&setup, points, self.lanes).output(&setup, points, path)
            }
            EvalPath::Parallel | EvalPath::Auto => kernel::parallel(&setup, points, self.lanes)
                .output(&setup, points, EvalPath::Parallel),
        }
    }
}
