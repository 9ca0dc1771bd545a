//! The simulated world: static obstacles as parry3d shapes in the world ENU
//! frame (x east, y north, z up; metres), with a bounding-volume hierarchy
//! (parry's [`Bvh`] over the obstacles' world AABBs) for ray casts and
//! clearance queries.
//!
//! # Conventions
//! - **Placement**: every obstacle is placed by `center` (world ENU, m) and
//!   `rotation_deg = [roll, pitch, yaw]` in degrees, applied as *intrinsic
//!   Z-Y-X*: yaw about z, then pitch about the new y, then roll about the
//!   newest x. As a matrix acting on local coordinates:
//!   `R = Rz(yaw) · Ry(pitch) · Rx(roll)`, see [`rotation_from_rpy_deg`]. The
//!   same convention is used for sensor mounts.
//! - **Cylinder axis**: along the obstacle's *local z* (so an unrotated
//!   cylinder stands upright, like a pole). parry's cylinder axis is its
//!   local y, so the shape is pre-rotated by +90° about x (`y → z`) before the
//!   obstacle's own rotation.
//! - **Meshes**: OBJ files ([`crate::obj`]) in the file's units, multiplied by
//!   `scale`, then rotated and placed like the primitives (`center` is where the
//!   file's origin goes). A mesh that is closed and consistently wound is
//!   treated as a solid (points inside have negative distance; inward winding
//!   is fixed automatically); any other mesh is a thin surface (distances are
//!   never negative, a sphere is in collision when it touches the surface).

use std::collections::HashMap;
use std::f32::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use glam::{DVec3, Quat, Vec3};
use parry3d::bounding_volume::Aabb;
use parry3d::partitioning::{Bvh, BvhBuildStrategy, BvhNode};
use parry3d::query::Ray;
use parry3d::shape::TriMeshFlags;
use serde::Deserialize;

pub use parry3d::math::Pose;
pub use parry3d::shape::SharedShape;

use crate::obj::{load_obj, ObjError, ObjMesh};

/// A configuration value that breaks a rule: names the field and the rule.
///
/// Shared by [`ObstacleSpec::validate`] and the sensor spec, so callers can
/// prefix it with the file and table they read it from.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{field}`: {rule}")]
pub struct SpecError {
    /// The offending field, as spelled in the file (e.g. `half_extents`).
    pub field: String,
    /// The rule it breaks, in words (e.g. `all three must be finite and > 0`).
    pub rule: String,
}

impl SpecError {
    /// Builds an error for `field` breaking `rule`.
    pub fn new(field: impl Into<String>, rule: impl Into<String>) -> Self {
        SpecError {
            field: field.into(),
            rule: rule.into(),
        }
    }
}

/// The kind of an obstacle, `shape = "..."` in a scenario file.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ShapeKind {
    /// A cuboid with `half_extents`.
    Box,
    /// A sphere with `radius`.
    Ball,
    /// An upright (local z) cylinder with `radius` and `half_height`.
    Cylinder,
    /// A triangle mesh from an OBJ `file`, optionally scaled.
    Mesh,
}

impl ShapeKind {
    fn name(self) -> &'static str {
        match self {
            ShapeKind::Box => "box",
            ShapeKind::Ball => "ball",
            ShapeKind::Cylinder => "cylinder",
            ShapeKind::Mesh => "mesh",
        }
    }
}

/// Mesh scale: one factor for all axes, or one per local axis.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum Scale {
    /// `scale = 2.0`
    Uniform(f32),
    /// `scale = [1.0, 2.0, 1.0]` (local x, y, z)
    PerAxis([f32; 3]),
}

impl Scale {
    /// The per-axis factors.
    pub fn as_vec3(self) -> Vec3 {
        match self {
            Scale::Uniform(s) => Vec3::splat(s),
            Scale::PerAxis(a) => Vec3::from_array(a),
        }
    }
}

/// One `[[obstacle]]` table of a scenario file.
///
/// Only the fields of its `shape` may be given (a `radius` on a box is an
/// error, not silently ignored); [`validate`](Self::validate) checks that.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// `box | ball | cylinder | mesh`.
    pub shape: ShapeKind,
    /// Position of the shape's centre (mesh: of the file's origin), world ENU, m.
    pub center: [f32; 3],
    /// Box half sizes along its local x, y, z, m.
    #[serde(default)]
    pub half_extents: Option<[f32; 3]>,
    /// Ball or cylinder radius, m.
    #[serde(default)]
    pub radius: Option<f32>,
    /// Cylinder half length along its local z, m.
    #[serde(default)]
    pub half_height: Option<f32>,
    /// `[roll, pitch, yaw]`, degrees, intrinsic Z-Y-X (see module docs).
    #[serde(default)]
    pub rotation_deg: [f32; 3],
    /// Mesh OBJ file; a relative path is resolved against the scenario
    /// file's directory (`base_dir` of [`World::from_specs`]).
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Mesh scale applied to the file's coordinates before placement.
    #[serde(default)]
    pub scale: Option<Scale>,
}

fn all_finite(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn positive(x: f32) -> bool {
    x.is_finite() && x > 0.0
}

impl ObstacleSpec {
    /// Checks every field against its rule; the first violation is returned.
    pub fn validate(&self) -> Result<(), SpecError> {
        let kind = self.shape;
        let required = || format!("required for shape = \"{}\"", kind.name());
        let unused = || format!("not used by shape = \"{}\"", kind.name());

        if !all_finite(&self.center) {
            return Err(SpecError::new("center", "all three must be finite"));
        }
        if !all_finite(&self.rotation_deg) {
            return Err(SpecError::new("rotation_deg", "all three must be finite"));
        }
        let uses = |field: &str| -> bool {
            matches!(
                (kind, field),
                (ShapeKind::Box, "half_extents")
                    | (ShapeKind::Ball, "radius")
                    | (ShapeKind::Cylinder, "radius" | "half_height")
                    | (ShapeKind::Mesh, "file" | "scale")
            )
        };
        let present = [
            ("half_extents", self.half_extents.is_some()),
            ("radius", self.radius.is_some()),
            ("half_height", self.half_height.is_some()),
            ("file", self.file.is_some()),
            ("scale", self.scale.is_some()),
        ];
        for (field, given) in present {
            if given && !uses(field) {
                return Err(SpecError::new(field, unused()));
            }
        }
        match kind {
            ShapeKind::Box => {
                let he = self
                    .half_extents
                    .ok_or_else(|| SpecError::new("half_extents", required()))?;
                if !he.iter().all(|&x| positive(x)) {
                    return Err(SpecError::new(
                        "half_extents",
                        "all three must be finite and > 0",
                    ));
                }
            }
            ShapeKind::Ball | ShapeKind::Cylinder => {
                let r = self
                    .radius
                    .ok_or_else(|| SpecError::new("radius", required()))?;
                if !positive(r) {
                    return Err(SpecError::new("radius", "must be finite and > 0"));
                }
                if kind == ShapeKind::Cylinder {
                    let h = self
                        .half_height
                        .ok_or_else(|| SpecError::new("half_height", required()))?;
                    if !positive(h) {
                        return Err(SpecError::new("half_height", "must be finite and > 0"));
                    }
                }
            }
            ShapeKind::Mesh => {
                let file = self
                    .file
                    .as_ref()
                    .ok_or_else(|| SpecError::new("file", required()))?;
                if file.as_os_str().is_empty() {
                    return Err(SpecError::new("file", "must not be empty"));
                }
                if let Some(scale) = self.scale {
                    let s = scale.as_vec3();
                    if !all_finite(&s.to_array()) || s.cmpeq(Vec3::ZERO).any() {
                        return Err(SpecError::new(
                            "scale",
                            "must be finite and non-zero (one number or three)",
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The obstacle's pose in the world (ENU): `center` and `rotation_deg`.
    /// For a cylinder this is the obstacle's frame (axis = local z), not
    /// parry's shape frame; see [`to_shape`](Self::to_shape).
    pub fn pose(&self) -> Pose {
        Pose::from_parts(
            Vec3::from_array(self.center),
            rotation_from_rpy_deg(self.rotation_deg),
        )
    }

    /// Validates the spec and builds its parry shape and the pose to place it
    /// with. Mesh files are read relative to `base_dir`. `index` only labels
    /// errors.
    pub fn to_shape(
        &self,
        base_dir: &Path,
        index: usize,
    ) -> Result<(SharedShape, Pose), WorldError> {
        self.validate()
            .map_err(|source| WorldError::Spec { index, source })?;
        let pose = self.pose();
        // `validate` guarantees the fields below are present.
        let missing = |field: &str| WorldError::Spec {
            index,
            source: SpecError::new(field, "required"),
        };
        Ok(match self.shape {
            ShapeKind::Box => {
                let he = self.half_extents.ok_or_else(|| missing("half_extents"))?;
                (SharedShape::cuboid(he[0], he[1], he[2]), pose)
            }
            ShapeKind::Ball => {
                let r = self.radius.ok_or_else(|| missing("radius"))?;
                (SharedShape::ball(r), pose)
            }
            ShapeKind::Cylinder => {
                let r = self.radius.ok_or_else(|| missing("radius"))?;
                let h = self.half_height.ok_or_else(|| missing("half_height"))?;
                (SharedShape::cylinder(h, r), cylinder_pose(pose))
            }
            ShapeKind::Mesh => {
                let rel = self.file.as_ref().ok_or_else(|| missing("file"))?;
                let file = base_dir.join(rel);
                let obj = load_obj(&file).map_err(|source| WorldError::Obj { index, source })?;
                let scale = self.scale.map_or(Vec3::ONE, Scale::as_vec3);
                let (shape, _) =
                    trimesh_from_obj(&obj, scale).map_err(|message| WorldError::Mesh {
                        index,
                        file: file.clone(),
                        message,
                    })?;
                (shape, pose)
            }
        })
    }
}

/// Why a world could not be built from obstacle specs. `index` is the
/// obstacle's 0-based position in the list (displayed 1-based, as
/// `[[obstacle]] #n`, the way one counts tables in a file).
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A field breaks its rule.
    #[error("[[obstacle]] #{}: {source}", index + 1)]
    Spec {
        /// 0-based obstacle index.
        index: usize,
        /// The field and rule.
        source: SpecError,
    },
    /// The mesh file could not be read or parsed (names file and line).
    #[error("[[obstacle]] #{}: {source}", index + 1)]
    Obj {
        /// 0-based obstacle index.
        index: usize,
        /// The OBJ error.
        source: ObjError,
    },
    /// The mesh was read but is unusable (e.g. no faces).
    #[error("[[obstacle]] #{}: {}: {message}", index + 1, file.display())]
    Mesh {
        /// 0-based obstacle index.
        index: usize,
        /// The resolved mesh file.
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// Rotation for `[roll, pitch, yaw]` in degrees, intrinsic Z-Y-X:
/// `Rz(yaw) · Ry(pitch) · Rx(roll)` (yaw first about z, then pitch about the
/// rotated y, then roll about the twice-rotated x). Maps local (body, sensor
/// or obstacle) coordinates to the parent frame.
pub fn rotation_from_rpy_deg(rpy_deg: [f32; 3]) -> Quat {
    let [roll, pitch, yaw] = rpy_deg.map(f32::to_radians);
    Quat::from_rotation_z(yaw) * Quat::from_rotation_y(pitch) * Quat::from_rotation_x(roll)
}

/// The parry pose of a cylinder whose axis is the obstacle's local z, given
/// the obstacle's pose: parry's cylinder axis is y, so rotate +90° about x
/// first (`y → z`).
pub fn cylinder_pose(obstacle_pose: Pose) -> Pose {
    Pose::from_parts(
        obstacle_pose.translation,
        obstacle_pose.rotation * Quat::from_rotation_x(FRAC_PI_2),
    )
}

/// Exact ray cast against a finite solid cylinder in its own frame (parry's
/// convention: axis along local y, `|y| <= half_height`, `x² + z² <= radius²`;
/// metres). `dir` need not be unit: the result is in units of `|dir|`, i.e.
/// the parameter `t` of `origin + t·dir`. Returns the smallest
/// `t ∈ [0, max_toi]` at which the ray is on the surface (side or cap), so a
/// ray from outside gets its entry point and a ray from inside its exit
/// point; `None` if there is none. Computed in f64: the caller's f32 inputs
/// are hit to f64 precision even for rays grazing the rim.
pub fn cylinder_ray_toi(
    origin: DVec3,
    dir: DVec3,
    half_height: f64,
    radius: f64,
    max_toi: f64,
) -> Option<f64> {
    // A hit exactly on the rim is on both the side and the cap; a few ulps
    // of slack keep rounding from failing both tests (and reporting the far
    // side instead).
    let (h_ok, r2_ok) = (half_height * (1.0 + 1e-12), radius * radius * (1.0 + 1e-12));
    let mut best: Option<f64> = None;
    let mut offer = |t: f64| {
        if (0.0..=max_toi).contains(&t) && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    };
    // Side: (ox + t dx)² + (oz + t dz)² = r², with |y(t)| <= h.
    let a = dir.x * dir.x + dir.z * dir.z;
    if a > 0.0 {
        let b = origin.x * dir.x + origin.z * dir.z;
        let c = origin.x * origin.x + origin.z * origin.z - radius * radius;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            // The cancellation-free pair of roots: q / a and c / q.
            let q = -(b + disc.sqrt().copysign(b));
            let mut side = |t: f64| {
                if (origin.y + t * dir.y).abs() <= h_ok {
                    offer(t);
                }
            };
            side(q / a);
            if q != 0.0 {
                side(c / q);
            }
        }
    }
    // Caps: y(t) = ±h, with x² + z² <= r² there.
    if dir.y != 0.0 {
        for cap in [-half_height, half_height] {
            let t = (cap - origin.y) / dir.y;
            let (x, z) = (origin.x + t * dir.x, origin.z + t * dir.z);
            if x * x + z * z <= r2_ok {
                offer(t);
            }
        }
    }
    best
}

/// Builds a parry triangle mesh from an OBJ mesh with `scale` applied per
/// local axis. Exactly coincident vertices are merged and degenerate
/// triangles dropped. Returns the shape and whether it is a *closed*,
/// consistently wound surface: then it is built as an oriented solid
/// (winding flipped if it faced inwards), so points inside report negative
/// distance; otherwise it is a two-sided thin surface.
pub fn trimesh_from_obj(mesh: &ObjMesh, scale: Vec3) -> Result<(SharedShape, bool), String> {
    if mesh.triangles.is_empty() {
        return Err("mesh has no faces".into());
    }
    // Merge identical vertices (exports often duplicate them per face), so
    // closedness can be judged from the index topology.
    let mut remap = Vec::with_capacity(mesh.vertices.len());
    let mut vertices: Vec<Vec3> = Vec::with_capacity(mesh.vertices.len());
    let mut seen: HashMap<[u32; 3], u32> = HashMap::with_capacity(mesh.vertices.len());
    for v in &mesh.vertices {
        // `+ 0.0` turns -0.0 into 0.0 so both hash alike.
        let p = *v * scale + Vec3::ZERO;
        let key = p.to_array().map(f32::to_bits);
        let id = *seen.entry(key).or_insert_with(|| {
            vertices.push(p);
            (vertices.len() - 1) as u32
        });
        remap.push(id);
    }
    let mut triangles: Vec<[u32; 3]> = Vec::with_capacity(mesh.triangles.len());
    for t in &mesh.triangles {
        let t = t.map(|i| remap[i as usize]);
        let [a, b, c] = t.map(|i| vertices[i as usize]);
        if (b - a).cross(c - a).length_squared() > 0.0 {
            triangles.push(t);
        }
    }
    if triangles.is_empty() {
        return Err("mesh has only degenerate (zero-area) faces".into());
    }
    let closed = is_closed_and_consistent(&triangles);
    let mut flags = TriMeshFlags::empty();
    if closed {
        let volume6: f32 = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                a.dot(b.cross(c))
            })
            .sum();
        if volume6 < 0.0 {
            for t in &mut triangles {
                t.swap(1, 2);
            }
        }
        flags |= TriMeshFlags::ORIENTED;
    }
    let shape = SharedShape::trimesh_with_flags(vertices, triangles, flags)
        .map_err(|e| format!("cannot build triangle mesh: {e}"))?;
    Ok((shape, closed))
}

/// True when every directed edge occurs exactly once and its reverse exactly
/// once: a closed 2-manifold-like surface with consistent winding.
fn is_closed_and_consistent(triangles: &[[u32; 3]]) -> bool {
    let mut edges: HashMap<(u32, u32), u32> = HashMap::with_capacity(triangles.len() * 3);
    for t in triangles {
        for k in 0..3 {
            *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
        }
    }
    edges
        .iter()
        .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1))
}

/// One placed obstacle.
#[derive(Clone)]
struct Obstacle {
    shape: SharedShape,
    pose: Pose,
}

impl Obstacle {
    /// Distance along the unit ray `ray` (world) to this obstacle's surface,
    /// within `max_toi`; from inside a solid, to the inner surface.
    fn cast_ray(&self, ray: &Ray, max_toi: f32) -> Option<f32> {
        // parry casts cylinder rays with GJK, whose stopping tolerance left
        // hits next to the rim up to mm off the surface (a proptest found a
        // lidar point 2.4 mm above a cap); the cylinder has an exact answer.
        if let Some(c) = self.shape.as_cylinder() {
            // Into the cylinder's frame in f64 too: in f32 the rotation
            // alone would cost ~1e-7 of the distance to the centre.
            let inv = self.pose.rotation.as_dquat().inverse();
            let origin = inv * (ray.origin.as_dvec3() - self.pose.translation.as_dvec3());
            let dir = inv * ray.dir.as_dvec3();
            return cylinder_ray_toi(
                origin,
                dir,
                f64::from(c.half_height),
                f64::from(c.radius),
                f64::from(max_toi),
            )
            .map(|t| t as f32);
        }
        self.shape.cast_ray(&self.pose, ray, max_toi, false)
    }

    /// Distance from `p` to the surface, negative inside a solid, m.
    fn signed_distance(&self, p: Vec3) -> f32 {
        let proj = self.shape.project_point(&self.pose, p, false);
        let d = proj.point.distance(p);
        if proj.is_inside {
            -d
        } else {
            d
        }
    }
}

/// Static obstacles in world ENU, with a BVH over their world AABBs.
///
/// Queries are pure functions of their explicit inputs (`&self`), so a world
/// can be shared between threads.
#[derive(Clone)]
pub struct World {
    obstacles: Vec<Obstacle>,
    aabbs: Vec<Aabb>,
    bvh: Bvh,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("obstacles", &self.obstacles.len())
            .field("aabbs", &self.aabbs)
            .finish()
    }
}

impl Default for World {
    fn default() -> Self {
        World::new(Vec::new())
    }
}

/// Signed distance from `p` to an AABB (negative inside): a lower bound of
/// the signed distance to any shape contained in it, which is what lets the
/// best-first BVH search prune safely even for penetrating queries.
fn signed_distance_to_aabb(mins: Vec3, maxs: Vec3, p: Vec3) -> f32 {
    let center = (mins + maxs) * 0.5;
    let half = (maxs - mins) * 0.5;
    let q = (p - center).abs() - half;
    let outside = q.max(Vec3::ZERO).length();
    let inside = q.max_element().min(0.0);
    outside + inside
}

impl World {
    /// A world of already-built parry shapes, each with its world pose. The
    /// BVH is built once here.
    pub fn new(obstacles: Vec<(SharedShape, Pose)>) -> World {
        let obstacles: Vec<Obstacle> = obstacles
            .into_iter()
            .map(|(shape, pose)| Obstacle { shape, pose })
            .collect();
        let aabbs: Vec<Aabb> = obstacles
            .iter()
            .map(|o| o.shape.compute_aabb(&o.pose))
            .collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::default(), &aabbs);
        World {
            obstacles,
            aabbs,
            bvh,
        }
    }

    /// Builds the world from scenario `[[obstacle]]` tables; relative mesh
    /// paths are resolved against `base_dir` (the scenario file's directory).
    /// Stops at the first invalid obstacle.
    pub fn from_specs(specs: &[ObstacleSpec], base_dir: &Path) -> Result<World, WorldError> {
        let shapes = specs
            .iter()
            .enumerate()
            .map(|(i, s)| s.to_shape(base_dir, i))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(World::new(shapes))
    }

    /// Number of obstacles.
    pub fn len(&self) -> usize {
        self.obstacles.len()
    }

    /// True when there are no obstacles.
    pub fn is_empty(&self) -> bool {
        self.obstacles.is_empty()
    }

    /// Every obstacle as triangles in the world frame, for drawing (the
    /// recorded scenario's scene): vertices, m, and index triples. Balls
    /// and cylinders are tessellated (16 segments); a shape parry cannot
    /// tessellate is drawn as its bounding box.
    pub fn triangles(&self) -> Vec<(Vec<Vec3>, Vec<[u32; 3]>)> {
        self.obstacles
            .iter()
            .zip(&self.aabbs)
            .map(|(o, aabb)| {
                let shape = o.shape.as_ref();
                let (vertices, indices) = if let Some(c) = shape.as_cuboid() {
                    c.to_trimesh()
                } else if let Some(b) = shape.as_ball() {
                    b.to_trimesh(16, 8)
                } else if let Some(c) = shape.as_cylinder() {
                    c.to_trimesh(16)
                } else if let Some(m) = shape.as_trimesh() {
                    (m.vertices().to_vec(), m.indices().to_vec())
                } else if let Some(h) = shape.as_heightfield() {
                    h.to_trimesh()
                } else if let Some(c) = shape.as_convex_polyhedron() {
                    c.to_trimesh()
                } else {
                    // Already in the world frame: no pose to apply.
                    let (v, i) = parry3d::shape::Cuboid::new(aabb.half_extents()).to_trimesh();
                    let center = aabb.center();
                    return (v.into_iter().map(|p| p + center).collect(), i);
                };
                let world = vertices
                    .into_iter()
                    .map(|p| o.pose.transform_point(p))
                    .collect();
                (world, indices)
            })
            .collect()
    }

    /// Obstacle `i`'s shape and parry pose (for a cylinder, the pre-rotated
    /// parry pose).
    pub fn obstacle(&self, i: usize) -> Option<(&SharedShape, &Pose)> {
        self.obstacles.get(i).map(|o| (&o.shape, &o.pose))
    }

    /// Obstacle `i`'s world AABB.
    pub fn obstacle_aabb(&self, i: usize) -> Option<Aabb> {
        self.aabbs.get(i).copied()
    }

    /// The AABB of all obstacles, `None` for an empty world.
    pub fn bounds(&self) -> Option<Aabb> {
        let first = *self.aabbs.first()?;
        Some(self.aabbs.iter().fold(first, |acc, a| {
            Aabb::new(acc.mins.min(a.mins), acc.maxs.max(a.maxs))
        }))
    }

    /// Gap in metres between the sphere (`center` world ENU, m; `radius` m,
    /// ≥ 0) and the nearest obstacle surface: `distance(center, surface) -
    /// radius`.
    ///
    /// `> 0`: free by that much; `≤ 0`: collision. Inside a solid obstacle
    /// (primitives, closed meshes) the distance to the surface counts negative,
    /// so the value is minus the penetration depth minus the radius; for
    /// open (thin) meshes it never goes below `-radius`. With overlapping
    /// obstacles the deepest one counts. An empty world gives `+∞`; a
    /// non-finite `center` gives NaN (never a reassuring value).
    pub fn clearance(&self, center: Vec3, radius: f32) -> f32 {
        if !center.is_finite() {
            return f32::NAN;
        }
        self.nearest(center, radius)
            .map_or(f32::INFINITY, |(_, gap)| gap)
    }

    /// Like [`clearance`](Self::clearance) but also says which obstacle is
    /// nearest: `(index, gap_m)`; `None` for an empty world or a non-finite
    /// `center`.
    ///
    /// Best-first search in the BVH: parry's `Bvh::find_best` with the signed
    /// distance to each node's AABB as the lower bound, so only obstacles whose
    /// boxes could be nearer than the best found so far are measured.
    pub fn nearest(&self, center: Vec3, radius: f32) -> Option<(usize, f32)> {
        if !center.is_finite() {
            return None;
        }
        let (leaf, sd) = self.bvh.find_best(
            f32::MAX,
            |node: &BvhNode, _best| signed_distance_to_aabb(node.mins(), node.maxs(), center),
            |leaf, _best| {
                self.obstacles
                    .get(leaf as usize)
                    .map(|o| o.signed_distance(center))
            },
        )?;
        Some((leaf as usize, sd - radius))
    }

    /// Distance in metres from `origin` (world ENU, m) along `dir` (world,
    /// any non-zero length; normalised here) to the first obstacle surface
    /// within `max_toi` metres; `None` if nothing is hit. A ray starting
    /// inside an obstacle hits that obstacle's inner surface (as a range
    /// sensor would), not `0`.
    pub fn cast_ray(&self, origin: Vec3, dir: Vec3, max_toi: f32) -> Option<f32> {
        self.cast_ray_indexed(origin, dir, max_toi).map(|(_, t)| t)
    }

    /// [`cast_ray`](Self::cast_ray) that also returns the index of the
    /// obstacle hit: `(index, distance_m)`.
    pub fn cast_ray_indexed(&self, origin: Vec3, dir: Vec3, max_toi: f32) -> Option<(usize, f32)> {
        let len = dir.length();
        if !(len.is_finite() && len > 0.0 && origin.is_finite() && max_toi >= 0.0) {
            return None;
        }
        self.cast_unit_ray(&Ray::new(origin, dir / len), max_toi)
    }

    /// Ray cast with an already unit-length direction (the sensors' hot path).
    pub(crate) fn cast_unit_ray(&self, ray: &Ray, max_toi: f32) -> Option<(usize, f32)> {
        self.bvh
            .cast_ray(ray, max_toi, |leaf, best| {
                let o = self.obstacles.get(leaf as usize)?;
                o.cast_ray(ray, best)
            })
            .map(|(leaf, t)| (leaf as usize, t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangles_sit_on_the_obstacles_in_the_world_frame() {
        let boxed = (
            SharedShape::cuboid(1.0, 2.0, 0.5),
            Pose::from_parts(Vec3::new(5.0, 0.0, 1.0), Quat::IDENTITY),
        );
        let pole = (
            SharedShape::cylinder(2.0, 0.25),
            cylinder_pose(Pose::from_parts(Vec3::new(0.0, -3.0, 2.0), Quat::IDENTITY)),
        );
        let world = World::new(vec![boxed, pole]);
        let tris = world.triangles();
        assert_eq!(tris.len(), 2);
        let (v, i) = &tris[0];
        assert_eq!(i.len(), 12, "a box: 6 faces, 2 triangles each");
        for p in v {
            assert_eq!((p.x - 5.0).abs(), 1.0, "{p}");
            assert_eq!(p.y.abs(), 2.0, "{p}");
            assert_eq!((p.z - 1.0).abs(), 0.5, "{p}");
        }
        // The pole stands upright: z from 0 to 4, within 0.25 of its axis.
        let (v, i) = &tris[1];
        assert!(!i.is_empty());
        assert!(i.iter().flatten().all(|&k| (k as usize) < v.len()));
        for p in v {
            assert!((-1e-5..=4.0 + 1e-5).contains(&p.z), "{p}");
            assert!(
                Vec3::new(p.x, p.y + 3.0, 0.0).length() <= 0.25 + 1e-5,
                "{p}"
            );
        }
    }

    /// The cylinder of the exact ray cast: axis y, h = 2, r = 0.5.
    fn toi(o: [f64; 3], d: [f64; 3], max: f64) -> Option<f64> {
        cylinder_ray_toi(DVec3::from_array(o), DVec3::from_array(d), 2.0, 0.5, max)
    }

    #[test]
    fn cylinder_ray_hits_side_caps_and_inner_surface() {
        // Side, head on; and with a non-unit direction (t in units of |dir|).
        assert_eq!(toi([-3.0, 0.0, 0.0], [1.0, 0.0, 0.0], 10.0), Some(2.5));
        assert_eq!(toi([-3.0, 0.0, 0.0], [2.0, 0.0, 0.0], 10.0), Some(1.25));
        // Caps, along the axis from either end.
        assert_eq!(toi([0.1, 5.0, 0.0], [0.0, -1.0, 0.0], 10.0), Some(3.0));
        assert_eq!(toi([0.1, -5.0, 0.2], [0.0, 1.0, 0.0], 10.0), Some(3.0));
        // From inside: the exit, through the side or through a cap.
        assert_eq!(toi([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 10.0), Some(0.5));
        assert_eq!(toi([0.0, 1.0, 0.0], [0.0, 1.0, 0.0], 10.0), Some(1.0));
        // Above the cap's height the side is not there: a miss.
        assert_eq!(toi([-3.0, 2.1, 0.0], [1.0, 0.0, 0.0], 10.0), None);
        // Parallel to the axis but outside the radius: a miss.
        assert_eq!(toi([0.6, 5.0, 0.0], [0.0, -1.0, 0.0], 10.0), None);
        // Pointing away, or out of range: a miss.
        assert_eq!(toi([-3.0, 0.0, 0.0], [-1.0, 0.0, 0.0], 10.0), None);
        assert_eq!(toi([-3.0, 0.0, 0.0], [1.0, 0.0, 0.0], 2.4), None);
    }

    /// A ray grazing the rim, where the GJK cast parry uses for cylinders
    /// stopped mm short: the exact cast lands on the rim circle.
    #[test]
    fn cylinder_ray_through_the_rim_lands_on_it() {
        let rim = DVec3::new(0.5 * 0.6, 2.0, 0.5 * 0.8);
        let origin = DVec3::new(-4.0, 2.0 + 1e-9, 3.0);
        let dir = (rim - origin).normalize();
        let t = cylinder_ray_toi(origin, dir, 2.0, 0.5, 20.0).unwrap();
        let p = origin + dir * t;
        assert!((p.y - 2.0).abs() < 1e-9, "{p}");
        assert!(((p.x * p.x + p.z * p.z).sqrt() - 0.5).abs() < 1e-9, "{p}");
    }

    fn spec(toml_text: &str) -> ObstacleSpec {
        toml::from_str(toml_text).unwrap()
    }

    #[test]
    fn validate_names_field_and_rule() {
        let s = spec("shape = \"box\"\ncenter = [0, 0, 0]\nhalf_extents = [1, 0, 1]");
        assert_eq!(
            s.validate(),
            Err(SpecError::new(
                "half_extents",
                "all three must be finite and > 0"
            ))
        );
        let s = spec("shape = \"ball\"\ncenter = [0, 0, 0]");
        assert_eq!(
            s.validate(),
            Err(SpecError::new("radius", "required for shape = \"ball\""))
        );
        let s = spec("shape = \"ball\"\ncenter = [0, 0, 0]\nradius = 1\nhalf_extents = [1,1,1]");
        assert_eq!(
            s.validate(),
            Err(SpecError::new(
                "half_extents",
                "not used by shape = \"ball\""
            ))
        );
        let s = spec("shape = \"cylinder\"\ncenter = [0, 0, 0]\nradius = 1");
        assert_eq!(s.validate().unwrap_err().field, "half_height");
        let s = spec("shape = \"mesh\"\ncenter = [0, 0, 0]\nfile = \"a.obj\"\nscale = 0");
        assert_eq!(s.validate().unwrap_err().field, "scale");
        let s = spec("shape = \"mesh\"\ncenter = [0, 0, 0]\nfile = \"a.obj\"\nscale = [1, 2, 3]");
        assert_eq!(s.validate(), Ok(()));
    }

    #[test]
    fn unknown_fields_and_shapes_are_refused() {
        assert!(toml::from_str::<ObstacleSpec>(
            "shape = \"box\"\ncenter = [0,0,0]\nhalf_extent = [1,1,1]"
        )
        .is_err());
        assert!(toml::from_str::<ObstacleSpec>("shape = \"cone\"\ncenter = [0,0,0]").is_err());
    }

    #[test]
    fn aabb_signed_distance_is_negative_inside() {
        let (mn, mx) = (Vec3::splat(-1.0), Vec3::splat(1.0));
        assert!((signed_distance_to_aabb(mn, mx, Vec3::new(0.5, 0.0, 0.0)) + 0.5).abs() < 1e-6);
        assert!((signed_distance_to_aabb(mn, mx, Vec3::new(4.0, 5.0, 0.0)) - 5.0).abs() < 1e-6);
    }

    #[test]
    fn closedness_detects_open_and_flipped_faces() {
        // Tetrahedron, outward winding.
        let tet = vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];
        assert!(is_closed_and_consistent(&tet));
        assert!(!is_closed_and_consistent(&tet[..3]));
        let mut flipped_one = tet.clone();
        flipped_one[0].swap(1, 2);
        assert!(!is_closed_and_consistent(&flipped_one));
    }
}
