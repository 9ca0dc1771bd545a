//! Range sensors by ray casting against a [`World`]: a spinning lidar, a
//! pinhole depth camera and a single-beam rangefinder, each with its mount
//! on the vehicle and its coverage ([`Coverage`], the fail-safe layer's shape), plus the returns a
//! real sensor gives that are not obstacles: spurious points (dust, rain,
//! multipath) and self returns (the vehicle's own arms and legs).
//!
//! # Frames
//! Output points are in the vehicle **body FLU** frame (x forward, y left,
//! z up; metres), i.e. *after* the sensor's mounting transform, which is what
//! the filter consumes. The vehicle pose is given in world ENU: `position`
//! (m) and `orientation` (unit quaternion, body → world). The mount is
//! sensor → body: `p_body = mount_offset + R(mount_rpy_deg) · p_sensor`, with
//! `mount_rpy_deg` in the same intrinsic Z-Y-X convention as obstacles
//! ([`rotation_from_rpy_deg`]). Rays start at the sensor origin
//! (`mount_offset` in the body frame).
//!
//! # Ray order
//! - **Lidar**: *elevation-major*: rings from the lowest elevation
//!   (`v_fov_deg[0]`) to the highest; within a ring, azimuth from 0 (sensor +x)
//!   counter-clockwise (towards +y) in `h_rays` equal steps of `360/h_rays`
//!   degrees, never repeating 360. Elevations are evenly spaced with both ends
//!   of `v_fov_deg` included (`v_rays = 1`: their mean). Sensor-frame direction
//!   of azimuth `a`, elevation `e`: `(cos e cos a, cos e sin a, sin e)`.
//!   With a partial azimuth range (`[az_min_deg, az_max_deg]` narrower than
//!   360°) the `h_rays` are evenly spaced over it with both ends included.
//! - **Rangefinder** (`kind = "range"`): one ray along sensor +x (mount it
//!   with `mount_rpy_deg = [0, 90, 0]` to look straight down).
//! - **Depth camera**: row-major image order, row 0 at the top, column 0 at
//!   the left (+y side), looking along sensor +x. Pinhole with the horizontal
//!   field of view `fov_deg` over `width` pixels through pixel centres; the
//!   vertical field of view follows from the aspect ratio (square pixels).
//!
//! Rays that hit nothing within range, and dropped-out returns, produce no
//! point, so consecutive output points are spatial neighbours but the cloud
//! is not a dense grid; [`Sensor::scan_ranges`] gives the per-ray values.
//!
//! # Range, noise and dropout
//! The lidar measures range along the ray; the depth camera measures depth
//! along its optical axis (sensor x). `range_m` limits that measured quantity
//! (for the camera: depth, so the corner rays reach further). Noise is
//! Gaussian with standard deviation `noise_std_m` on the measured quantity;
//! a noisy measurement ≤ 0 gives no point. Each hit is dropped with
//! probability `dropout`. Random draws come from a `StdRng` seeded with
//! `seed`, in ray order, so a given seed gives the same sequence of clouds
//! (the RNG advances from scan to scan). Returns nearer than `range_min_m`
//! are not reported (a real sensor's blind zone).
//!
//! # Spurious and self returns
//! After the ray returns (in ray order) come, in this order:
//! - **spurious returns**: a Poisson-distributed number per scan with mean
//!   `spurious_per_frame` (at most [`MAX_SPURIOUS_PER_FRAME`]), each on a
//!   ray drawn uniformly from the sensor's rays, at a range drawn uniformly
//!   between `range_min_m` and the ray's true hit (or `range_m` when it hits
//!   nothing): a stray point in free space, never behind a surface. Drawn
//!   from a second RNG seeded from `seed`, so adding them leaves the noise
//!   and dropout draws of the same seed unchanged, and a rate of 0 draws
//!   nothing.
//! - **self returns**: the body-frame points `self_returns_m`, every scan,
//!   unchanged (the parts of the vehicle this sensor sees).

use glam::{Quat, Vec3};
use parry3d::query::Ray;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal, Poisson};
use rayon::prelude::*;
use sepf_failsafe::coverage::{Coverage, Mount};
use serde::Deserialize;

use crate::world::{rotation_from_rpy_deg, SpecError, World};

/// Upper bound on rays per scan, so a typo cannot allocate gigabytes.
pub const MAX_RAYS: u64 = 1 << 22;

/// Scans with at least this many rays cast them on rayon's pool. Measured
/// here (2 vCPU, 40 obstacles) at ≈ 100 ns per ray: a default 2 700-ray
/// lidar scan takes ≈ 0.3 ms, where splitting gains nothing, while a
/// 640 × 480 depth image takes ≈ 32 ms on one core. Only the casting is
/// parallel; noise and dropout are applied afterwards in ray order, so the
/// cloud for a seed does not depend on the thread count.
pub const PARALLEL_MIN_RAYS: usize = 16_384;

/// Most spurious returns one scan can give (the Poisson draw is capped), so
/// clouds can be sized up front.
pub const MAX_SPURIOUS_PER_FRAME: usize = 64;

/// Largest `spurious_per_frame` accepted: a mean well inside the cap.
pub const MAX_SPURIOUS_RATE: f32 = 16.0;

/// Stream constant mixed into `seed` for the spurious-return RNG.
const SPURIOUS_STREAM: u64 = 0x5350_5552_494f_5553;

/// `kind = "lidar" | "depth" | "range"`.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum SensorKind {
    /// Spinning multi-beam lidar: `h_rays × v_rays` over 360° × `v_fov_deg`.
    #[default]
    Lidar,
    /// Pinhole depth camera: `width × height` pixels within `fov_deg`.
    Depth,
    /// Single-beam rangefinder along sensor +x.
    Range,
}

/// The `[sensor]` table of a scenario file. Every field has a default
/// (lidar 180 × 15 over `[-45, 45]`°, 10 m, 50 Hz; camera 160 × 120, 87°);
/// fields of the other kind are accepted and ignored, unknown fields refused.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSpec {
    /// `lidar` or `depth`.
    pub kind: SensorKind,
    /// Lidar: rays per ring over 360° of azimuth.
    pub h_rays: u32,
    /// Lidar: number of rings (elevations).
    pub v_rays: u32,
    /// Lidar: `[min, max]` elevation in degrees, both ends included.
    pub v_fov_deg: [f32; 2],
    /// Maximum measured range (lidar) or depth (camera), m.
    pub range_m: f32,
    /// Scan rate, Hz (used by the scheduler, not by [`Sensor::scan`]).
    pub rate_hz: f32,
    /// Depth camera: image width, pixels.
    pub width: u32,
    /// Depth camera: image height, pixels.
    pub height: u32,
    /// Depth camera: horizontal field of view, degrees.
    pub fov_deg: f32,
    /// Standard deviation of Gaussian noise on the measured range/depth, m.
    pub noise_std_m: f32,
    /// Probability in `[0, 1]` that a hit is dropped.
    pub dropout: f32,
    /// Seed of the noise and dropout RNG.
    pub seed: u64,
    /// Sensor origin in the body frame (FLU), m.
    pub mount_offset: [f32; 3],
    /// Sensor → body rotation `[roll, pitch, yaw]`, degrees, intrinsic Z-Y-X.
    pub mount_rpy_deg: [f32; 3],
    /// Lidar: lowest azimuth, degrees (sensor frame, 0 = +x, CCW positive).
    pub az_min_deg: f32,
    /// Lidar: highest azimuth, degrees; `[-180, 180]` = all round.
    pub az_max_deg: f32,
    /// Nearest reported return, m (the blind zone; 0 = none).
    pub range_min_m: f32,
    /// Mean number of spurious returns per scan (Poisson), in `[0, 16]`.
    pub spurious_per_frame: f32,
    /// Self returns: body-FLU points (m) on the vehicle itself that this
    /// sensor reports every scan.
    pub self_returns_m: Vec<[f32; 3]>,
}

/// Half-width of a rangefinder's beam, degrees, as its coverage: the ray
/// is simulated as one line, but a real single-beam rangefinder (1-3 deg
/// full angle) covers a narrow cone, and a zero-width cone would make
/// "straight down" uncovered by rounding alone.
pub const RANGEFINDER_BEAM_HALF_DEG: f32 = 1.0;

impl Default for SensorSpec {
    fn default() -> Self {
        SensorSpec {
            kind: SensorKind::Lidar,
            h_rays: 180,
            v_rays: 15,
            v_fov_deg: [-45.0, 45.0],
            range_m: 10.0,
            rate_hz: 50.0,
            width: 160,
            height: 120,
            fov_deg: 87.0,
            noise_std_m: 0.0,
            dropout: 0.0,
            seed: 0,
            mount_offset: [0.0; 3],
            mount_rpy_deg: [0.0; 3],
            az_min_deg: -180.0,
            az_max_deg: 180.0,
            range_min_m: 0.0,
            spurious_per_frame: 0.0,
            self_returns_m: Vec::new(),
        }
    }
}

impl SensorSpec {
    /// A default lidar spec (180 × 15, `[-45, 45]`°, 10 m, 50 Hz).
    pub fn lidar() -> Self {
        SensorSpec::default()
    }

    /// A default depth-camera spec (160 × 120 pixels, 87° horizontal, 10 m).
    pub fn depth() -> Self {
        SensorSpec {
            kind: SensorKind::Depth,
            ..SensorSpec::default()
        }
    }

    /// A single-beam rangefinder looking straight down (mount pitched 90°),
    /// 8 m, 50 Hz.
    pub fn downward_rangefinder() -> Self {
        SensorSpec {
            kind: SensorKind::Range,
            range_m: 8.0,
            mount_rpy_deg: [0.0, 90.0, 0.0],
            ..SensorSpec::default()
        }
    }

    /// Number of rays per scan.
    pub fn ray_count(&self) -> u64 {
        match self.kind {
            SensorKind::Lidar => u64::from(self.h_rays) * u64::from(self.v_rays),
            SensorKind::Depth => u64::from(self.width) * u64::from(self.height),
            SensorKind::Range => 1,
        }
    }

    /// The largest number of points one scan can give: every ray, the
    /// spurious cap and the self returns (size clouds with it).
    pub fn max_points(&self) -> usize {
        let spurious = if self.spurious_per_frame > 0.0 {
            MAX_SPURIOUS_PER_FRAME
        } else {
            0
        };
        self.ray_count() as usize + spurious + self.self_returns_m.len()
    }

    /// True when the lidar's azimuth range is the whole circle.
    fn all_round(&self) -> bool {
        self.az_max_deg - self.az_min_deg >= 360.0
    }

    /// What this sensor covers (mount, azimuth, elevation, range), in the
    /// shape the fail-safe layer's field-of-view rule reads.
    pub fn coverage(&self) -> Coverage {
        let (az, el) = match self.kind {
            SensorKind::Lidar => (
                [self.az_min_deg, self.az_max_deg],
                [self.v_fov_deg[0], self.v_fov_deg[1]],
            ),
            SensorKind::Depth => {
                let half_h = 0.5 * self.fov_deg.to_radians();
                let aspect = self.height as f32 / self.width.max(1) as f32;
                let half_v = (half_h.tan() * aspect).atan().to_degrees();
                let half_h = half_h.to_degrees();
                ([-half_h, half_h], [-half_v, half_v])
            }
            SensorKind::Range => {
                let b = RANGEFINDER_BEAM_HALF_DEG;
                ([-b, b], [-b, b])
            }
        };
        let [roll_deg, pitch_deg, yaw_deg] = self.mount_rpy_deg;
        Coverage {
            mount: Mount {
                position_m: self.mount_offset,
                roll_deg,
                pitch_deg,
                yaw_deg,
            },
            az_min_deg: az[0],
            az_max_deg: az[1],
            el_min_deg: el[0],
            el_max_deg: el[1],
            range_min_m: self.range_min_m,
            range_max_m: self.range_m,
        }
    }

    /// Checks every field used by `kind` (and the shared ones); the first
    /// violation is returned, naming the field and the rule.
    pub fn validate(&self) -> Result<(), SpecError> {
        let err = |f: &str, r: &str| Err(SpecError::new(f, r));
        if !(self.range_m.is_finite() && self.range_m > 0.0) {
            return err("range_m", "must be finite and > 0");
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return err("rate_hz", "must be finite and > 0");
        }
        if !(self.noise_std_m.is_finite() && self.noise_std_m >= 0.0) {
            return err("noise_std_m", "must be finite and >= 0");
        }
        if !(0.0..=1.0).contains(&self.dropout) {
            return err("dropout", "must be within [0, 1]");
        }
        if !self.mount_offset.iter().all(|x| x.is_finite()) {
            return err("mount_offset", "all three must be finite");
        }
        if !self.mount_rpy_deg.iter().all(|x| x.is_finite()) {
            return err("mount_rpy_deg", "all three must be finite");
        }
        if !(self.range_min_m.is_finite()
            && self.range_min_m >= 0.0
            && self.range_min_m < self.range_m)
        {
            return err("range_min_m", "must be finite, >= 0 and < range_m");
        }
        if !(0.0..=MAX_SPURIOUS_RATE).contains(&self.spurious_per_frame) {
            return err(
                "spurious_per_frame",
                "must be within [0, 16] returns per scan",
            );
        }
        for (i, p) in self.self_returns_m.iter().enumerate() {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(SpecError::new(
                    format!("self_returns_m[{i}]"),
                    "all three must be finite",
                ));
            }
        }
        if self.kind != SensorKind::Lidar && (self.az_min_deg != -180.0 || self.az_max_deg != 180.0)
        {
            return err(
                "az_min_deg",
                "only a lidar has an azimuth range (a camera's follows from fov_deg)",
            );
        }
        match self.kind {
            SensorKind::Lidar => {
                if self.h_rays == 0 {
                    return err("h_rays", "must be >= 1");
                }
                if self.v_rays == 0 {
                    return err("v_rays", "must be >= 1");
                }
                let [lo, hi] = self.v_fov_deg;
                if !(lo.is_finite() && hi.is_finite()) {
                    return err("v_fov_deg", "both must be finite");
                }
                if !(-90.0..=90.0).contains(&lo) || !(-90.0..=90.0).contains(&hi) {
                    return err("v_fov_deg", "both must be within [-90, 90] degrees");
                }
                if lo > hi {
                    return err("v_fov_deg", "must be [min, max] with min <= max");
                }
                if self.ray_count() > MAX_RAYS {
                    return err("h_rays", "h_rays * v_rays must be <= 4194304");
                }
                let (a, b) = (self.az_min_deg, self.az_max_deg);
                if !(a.is_finite() && (-180.0..=180.0).contains(&a)) {
                    return err("az_min_deg", "must be within [-180, 180] degrees");
                }
                if !(b.is_finite() && (-180.0..=180.0).contains(&b) && a <= b) {
                    return err(
                        "az_max_deg",
                        "must be within [-180, 180] degrees and >= az_min_deg",
                    );
                }
            }
            SensorKind::Depth => {
                if self.width == 0 {
                    return err("width", "must be >= 1");
                }
                if self.height == 0 {
                    return err("height", "must be >= 1");
                }
                if !(self.fov_deg.is_finite() && self.fov_deg > 0.0 && self.fov_deg < 180.0) {
                    return err("fov_deg", "must be finite, > 0 and < 180 degrees");
                }
                if self.ray_count() > MAX_RAYS {
                    return err("width", "width * height must be <= 4194304");
                }
            }
            SensorKind::Range => {}
        }
        Ok(())
    }
}

/// A ready-to-scan sensor: ray directions precomputed in the body frame,
/// its RNG and its scratch buffer.
#[derive(Clone, Debug)]
pub struct Sensor {
    spec: SensorSpec,
    /// Unit ray directions in the body frame (mount rotation applied).
    dirs: Vec<Vec3>,
    /// Per ray: ray length per metre of measured quantity (1 for the lidar,
    /// `1 / cos(angle to the optical axis)` for the camera).
    stretch: Vec<f32>,
    /// Sensor origin in the body frame.
    offset: Vec3,
    noise: Option<Normal<f32>>,
    rng: StdRng,
    /// Count of spurious returns per scan (`None`: rate 0, nothing drawn).
    spurious: Option<Poisson<f64>>,
    /// The spurious returns' own RNG (see the module docs).
    spurious_rng: StdRng,
    /// Self returns, body FLU, m.
    self_returns: Vec<Vec3>,
    /// Per-ray ray lengths of the last scan (NaN: no hit), reused.
    hits: Vec<f32>,
}

impl Sensor {
    /// Validates `spec` and precomputes the rays.
    pub fn from_spec(spec: &SensorSpec) -> Result<Sensor, SpecError> {
        spec.validate()?;
        let mount = rotation_from_rpy_deg(spec.mount_rpy_deg);
        let n = spec.ray_count() as usize;
        let mut dirs = Vec::with_capacity(n);
        let mut stretch = Vec::with_capacity(n);
        match spec.kind {
            SensorKind::Lidar => {
                let [lo, hi] = spec.v_fov_deg.map(f32::to_radians);
                for j in 0..spec.v_rays {
                    let el = if spec.v_rays == 1 {
                        0.5 * (lo + hi)
                    } else {
                        lo + (hi - lo) * j as f32 / (spec.v_rays - 1) as f32
                    };
                    let (se, ce) = el.sin_cos();
                    for i in 0..spec.h_rays {
                        // f64 for the angle so large h_rays stay evenly spaced.
                        let az = if spec.all_round() {
                            (std::f64::consts::TAU * f64::from(i) / f64::from(spec.h_rays)) as f32
                        } else {
                            let (a, b) = (
                                f64::from(spec.az_min_deg.to_radians()),
                                f64::from(spec.az_max_deg.to_radians()),
                            );
                            let f = if spec.h_rays == 1 {
                                0.5
                            } else {
                                f64::from(i) / f64::from(spec.h_rays - 1)
                            };
                            (a + (b - a) * f) as f32
                        };
                        let (sa, ca) = az.sin_cos();
                        let d = Vec3::new(ce * ca, ce * sa, se);
                        dirs.push((mount * d).normalize());
                        stretch.push(1.0);
                    }
                }
            }
            SensorKind::Depth => {
                let (w, h) = (spec.width as f32, spec.height as f32);
                let focal = 0.5 * w / (0.5 * spec.fov_deg.to_radians()).tan();
                for v in 0..spec.height {
                    for u in 0..spec.width {
                        let y = -((u as f32 + 0.5) - 0.5 * w) / focal;
                        let z = -((v as f32 + 0.5) - 0.5 * h) / focal;
                        let d = Vec3::new(1.0, y, z);
                        let len = d.length();
                        dirs.push((mount * (d / len)).normalize());
                        stretch.push(len);
                    }
                }
            }
            SensorKind::Range => {
                dirs.push((mount * Vec3::X).normalize());
                stretch.push(1.0);
            }
        }
        let spurious = if spec.spurious_per_frame > 0.0 {
            Some(
                Poisson::new(f64::from(spec.spurious_per_frame))
                    .map_err(|_| SpecError::new("spurious_per_frame", "must be > 0"))?,
            )
        } else {
            None
        };
        let noise = if spec.noise_std_m > 0.0 {
            Some(
                Normal::new(0.0, spec.noise_std_m)
                    .map_err(|_| SpecError::new("noise_std_m", "must be finite and >= 0"))?,
            )
        } else {
            None
        };
        Ok(Sensor {
            spec: spec.clone(),
            dirs,
            stretch,
            offset: Vec3::from_array(spec.mount_offset),
            noise,
            rng: StdRng::seed_from_u64(spec.seed),
            spurious,
            spurious_rng: StdRng::seed_from_u64(spec.seed ^ SPURIOUS_STREAM),
            self_returns: spec
                .self_returns_m
                .iter()
                .map(|p| Vec3::from_array(*p))
                .collect(),
            hits: vec![f32::NAN; n],
        })
    }

    /// The spec this sensor was built from.
    pub fn spec(&self) -> &SensorSpec {
        &self.spec
    }

    /// Rays per scan, the largest number of points a scan can give (size
    /// message buffers with it).
    pub fn ray_count(&self) -> usize {
        self.dirs.len()
    }

    /// Unit ray directions in the body frame, in scan order.
    pub fn ray_directions(&self) -> &[Vec3] {
        &self.dirs
    }

    /// Sensor origin in the body frame, m.
    pub fn origin_body(&self) -> Vec3 {
        self.offset
    }

    /// The sensor's coverage (see [`SensorSpec::coverage`]).
    pub fn coverage(&self) -> Coverage {
        self.spec.coverage()
    }

    /// The largest number of points one scan can give.
    pub fn max_points(&self) -> usize {
        self.spec.max_points()
    }

    /// Restarts the noise/dropout RNG (and the spurious returns' RNG) from
    /// `seed`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = StdRng::seed_from_u64(seed);
        self.spurious_rng = StdRng::seed_from_u64(seed ^ SPURIOUS_STREAM);
    }

    /// Casts every ray from the vehicle pose (`position` world ENU, m;
    /// `orientation` body → world) and fills `out` (cleared first) with the
    /// returns as body-FLU points, m, in ray order. `out` keeps its capacity
    /// across scans; nothing else is allocated. A non-finite pose gives an
    /// empty cloud.
    pub fn scan(&mut self, world: &World, position: Vec3, orientation: Quat, out: &mut Vec<Vec3>) {
        out.clear();
        if !self.cast_all(world, position, orientation) {
            return;
        }
        for i in 0..self.hits.len() {
            if let Some(t) = self.measure(i) {
                out.push(self.offset + self.dirs[i] * t);
            }
        }
        self.add_spurious(out);
        out.extend_from_slice(&self.self_returns);
    }

    /// Appends this scan's spurious returns (see the module docs).
    fn add_spurious(&mut self, out: &mut Vec<Vec3>) {
        let Some(poisson) = &self.spurious else {
            return;
        };
        let count = (poisson.sample(&mut self.spurious_rng) as usize).min(MAX_SPURIOUS_PER_FRAME);
        let near = self.spec.range_min_m;
        for _ in 0..count {
            let i = self.spurious_rng.random_range(0..self.dirs.len());
            let hit = self.hits[i];
            let far = if hit.is_nan() {
                self.spec.range_m * self.stretch[i]
            } else {
                hit
            };
            let near = near * self.stretch[i];
            if far > near {
                let t = self.spurious_rng.random_range(near..far);
                out.push(self.offset + self.dirs[i] * t);
            }
        }
    }

    /// Like [`scan`](Self::scan) but reports one value per ray, in ray order:
    /// the measured range (lidar) or depth (camera) in metres, after noise
    /// and dropout, or NaN for no return. Consumes the RNG like `scan`.
    pub fn scan_ranges(
        &mut self,
        world: &World,
        position: Vec3,
        orientation: Quat,
        out: &mut Vec<f32>,
    ) {
        out.clear();
        if !self.cast_all(world, position, orientation) {
            out.resize(self.dirs.len(), f32::NAN);
            return;
        }
        for i in 0..self.hits.len() {
            let m = self.measure(i).map_or(f32::NAN, |t| t / self.stretch[i]);
            out.push(m);
        }
    }

    /// Fills `self.hits` with exact ray lengths (NaN: no hit). False if the
    /// pose is not finite.
    fn cast_all(&mut self, world: &World, position: Vec3, orientation: Quat) -> bool {
        if !(position.is_finite() && orientation.is_finite()) || orientation.length() == 0.0 {
            self.hits.fill(f32::NAN);
            return false;
        }
        let q = orientation.normalize();
        let origin = position + q * self.offset;
        let range = self.spec.range_m;
        let cast = |(hit, (d, s)): (&mut f32, (&Vec3, &f32))| {
            let ray = Ray::new(origin, q * *d);
            *hit = world
                .cast_unit_ray(&ray, range * *s)
                .map_or(f32::NAN, |(_, t)| t);
        };
        if self.hits.len() >= PARALLEL_MIN_RAYS {
            self.hits
                .par_iter_mut()
                .zip(self.dirs.par_iter().zip(self.stretch.par_iter()))
                .with_min_len(1024)
                .for_each(cast);
        } else {
            self.hits
                .iter_mut()
                .zip(self.dirs.iter().zip(self.stretch.iter()))
                .for_each(cast);
        }
        true
    }

    /// Applies dropout and noise to ray `i`'s exact hit; the ray length of
    /// the return, or `None`. Draws from the RNG only for rays that hit.
    fn measure(&mut self, i: usize) -> Option<f32> {
        let t = self.hits[i];
        if t.is_nan() {
            return None;
        }
        if self.spec.dropout > 0.0 && self.rng.random_bool(f64::from(self.spec.dropout)) {
            return None;
        }
        let t = match &self.noise {
            Some(normal) => t + normal.sample(&mut self.rng) * self.stretch[i],
            None => t,
        };
        // The blind zone is in the measured quantity (depth for a camera).
        (t > 0.0 && t >= self.spec.range_min_m * self.stretch[i]).then_some(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_the_architecture() {
        let s: SensorSpec = toml::from_str("").unwrap();
        assert_eq!(s.kind, SensorKind::Lidar);
        assert_eq!((s.h_rays, s.v_rays), (180, 15));
        assert_eq!(s.v_fov_deg, [-45.0, 45.0]);
        assert_eq!((s.range_m, s.rate_hz), (10.0, 50.0));
        assert!(toml::from_str::<SensorSpec>("h_ray = 3").is_err());
    }

    #[test]
    fn validate_names_field_and_rule() {
        let bad = |f: fn(&mut SensorSpec)| {
            let mut s = SensorSpec::default();
            f(&mut s);
            s.validate().unwrap_err()
        };
        assert_eq!(
            bad(|s| s.h_rays = 0),
            SpecError::new("h_rays", "must be >= 1")
        );
        assert_eq!(bad(|s| s.v_fov_deg = [10.0, -10.0]).field, "v_fov_deg");
        assert_eq!(bad(|s| s.range_m = f32::NAN).field, "range_m");
        assert_eq!(
            bad(|s| s.dropout = 1.5),
            SpecError::new("dropout", "must be within [0, 1]")
        );
        assert_eq!(bad(|s| s.noise_std_m = -1.0).field, "noise_std_m");
        assert_eq!(
            bad(|s| {
                s.kind = SensorKind::Depth;
                s.fov_deg = 180.0
            })
            .field,
            "fov_deg"
        );
        assert_eq!(bad(|s| s.h_rays = 1 << 20).field, "h_rays");
        // Lidar fields are not checked for a depth camera.
        let mut s = SensorSpec::depth();
        s.h_rays = 0;
        assert_eq!(s.validate(), Ok(()));
    }

    #[test]
    fn lidar_rays_cover_azimuth_without_repeating_and_include_fov_ends() {
        let spec = SensorSpec {
            h_rays: 4,
            v_rays: 3,
            v_fov_deg: [-30.0, 30.0],
            ..SensorSpec::default()
        };
        let s = Sensor::from_spec(&spec).unwrap();
        let d = s.ray_directions();
        assert_eq!(d.len(), 12);
        let el = |v: Vec3| v.z.asin().to_degrees();
        assert!((el(d[0]) + 30.0).abs() < 1e-4);
        assert!(el(d[4]).abs() < 1e-4);
        assert!((el(d[8]) - 30.0).abs() < 1e-4);
        // Ring 1 (elevation 0): +x, +y, -x, -y.
        let ring: Vec<Vec3> = d[4..8].to_vec();
        let want = [Vec3::X, Vec3::Y, -Vec3::X, -Vec3::Y];
        for (a, b) in ring.iter().zip(want) {
            assert!(a.distance(b) < 1e-5, "{a} vs {b}");
        }
        let one = Sensor::from_spec(&SensorSpec {
            v_rays: 1,
            v_fov_deg: [-10.0, 30.0],
            ..SensorSpec::default()
        })
        .unwrap();
        assert!((el(one.ray_directions()[0]) - 10.0).abs() < 1e-4);
    }

    #[test]
    fn depth_rays_span_the_horizontal_fov_left_to_right_top_to_bottom() {
        let spec = SensorSpec {
            kind: SensorKind::Depth,
            width: 100,
            height: 50,
            fov_deg: 90.0,
            ..SensorSpec::default()
        };
        let s = Sensor::from_spec(&spec).unwrap();
        let d = s.ray_directions();
        let az = |v: Vec3| v.y.atan2(v.x).to_degrees();
        // Pixel centres: the outer ones lie half a pixel inside ±45°.
        let half_pixel = (0.5f32 / 50.0).atan().to_degrees();
        assert!(az(d[0]) > 0.0 && (az(d[0]) - 45.0).abs() < half_pixel + 0.01);
        assert!(az(d[99]) < 0.0 && (az(d[99]) + 45.0).abs() < half_pixel + 0.01);
        assert!(d[0].z > 0.0 && d[d.len() - 1].z < 0.0);
    }
}
