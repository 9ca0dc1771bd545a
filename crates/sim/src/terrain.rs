//! The parts of a world that are not clutter: the **ground** (`[ground]`:
//! flat at a height, a sloped plane, steps, or a triangle mesh from OBJ), an
//! optional **ceiling** (`[ceiling]`) and **overhangs** (`[[overhang]]`: a
//! slab with free space below it, such as a bridge deck or a balcony).
//!
//! Each part becomes ordinary obstacles ([`ObstacleSpec`]) appended to the
//! world after the file's `[[obstacle]]` tables, so ray casts (what the
//! sensors see) and ground-truth clearance (what the runner scores) include
//! them with no second code path. Flat, sloped and stepped grounds and the
//! ceiling are solid slabs `thickness_m` thick and `2 · extent_m` wide,
//! centred on `origin`: far larger than any sensor range, so their edges are
//! never seen from the flight area. A mesh ground is the file's surface
//! (usually open, hence a thin surface: clearance never negative, contact
//! when the vehicle sphere touches it).
//!
//! Units: metres and degrees; world ENU (x east, y north, z up).
//! `direction_deg` is a heading in the horizontal plane, 0 = +x (east),
//! counter-clockwise positive, like `vehicle.yaw_deg`.

use std::path::PathBuf;

use glam::{Vec2, Vec3};
use serde::Deserialize;

use crate::world::{rotation_from_rpy_deg, ObstacleSpec, Scale, ShapeKind, SpecError};

/// Default half width of a ground or ceiling slab around its origin, m.
pub const DEFAULT_EXTENT_M: f32 = 200.0;

/// Default thickness of a ground or ceiling slab, m.
pub const DEFAULT_THICKNESS_M: f32 = 1.0;

/// `kind = "flat" | "slope" | "steps" | "mesh"` of `[ground]`.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum GroundKind {
    /// A horizontal plane at `height_m`.
    #[default]
    Flat,
    /// A plane through `(origin, height_m)` rising at `slope_deg` towards
    /// `direction_deg`.
    Slope,
    /// Flat at `height_m`, then level changes at the distances of
    /// `[[ground.step]]` along `direction_deg`.
    Steps,
    /// The surface of an OBJ `file` (scaled, placed at `origin`, `height_m`).
    Mesh,
}

/// One `[[ground.step]]`: from `at_m` along the ground's direction (measured
/// from `origin`) the ground's top is at `height_m`.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StepSpec {
    /// Where the step's edge is, m along `direction_deg` from `origin`.
    pub at_m: f32,
    /// Top of the ground beyond the edge, world z, m.
    pub height_m: f32,
}

/// The `[ground]` table.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GroundSpec {
    /// Which surface.
    #[serde(default)]
    pub kind: GroundKind,
    /// Top of the ground at `origin`, world z, m (mesh: where the file's
    /// z = 0 goes).
    #[serde(default)]
    pub height_m: f32,
    /// Horizontal reference point `[x, y]`, world ENU, m.
    #[serde(default)]
    pub origin: [f32; 2],
    /// Slope and steps: horizontal heading the ground rises (or steps)
    /// towards, degrees (0 = +x, counter-clockwise positive).
    #[serde(default)]
    pub direction_deg: f32,
    /// Slope: rise angle above the horizontal, degrees, in (-60, 60).
    #[serde(default)]
    pub slope_deg: Option<f32>,
    /// Steps: level changes, in increasing `at_m`.
    #[serde(default)]
    pub step: Vec<StepSpec>,
    /// Mesh: OBJ file, relative to the scenario file's directory.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Mesh: scale of the file's coordinates.
    #[serde(default)]
    pub scale: Option<Scale>,
    /// Half width of the slab around `origin`, m (not for a mesh).
    #[serde(default)]
    pub extent_m: Option<f32>,
    /// Thickness of the slab below its top, m (not for a mesh).
    #[serde(default)]
    pub thickness_m: Option<f32>,
}

/// The `[ceiling]` table: a horizontal slab whose underside is at
/// `height_m`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CeilingSpec {
    /// Underside of the ceiling, world z, m.
    pub height_m: f32,
    /// Horizontal centre `[x, y]`, world ENU, m.
    #[serde(default)]
    pub origin: [f32; 2],
    /// Half width around `origin`, m.
    #[serde(default)]
    pub extent_m: Option<f32>,
    /// Thickness above the underside, m.
    #[serde(default)]
    pub thickness_m: Option<f32>,
}

/// One `[[overhang]]`: a horizontal slab from `bottom_m` to `top_m` with free
/// space below it (a bridge deck, a balcony, a low roof).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OverhangSpec {
    /// Horizontal centre `[x, y]`, world ENU, m.
    pub center: [f32; 2],
    /// Half sizes along the slab's own x and y, m.
    pub half_size: [f32; 2],
    /// Underside, world z, m.
    pub bottom_m: f32,
    /// Top, world z, m (> `bottom_m`).
    pub top_m: f32,
    /// Heading of the slab's own x, degrees (0 = +x, counter-clockwise).
    #[serde(default)]
    pub yaw_deg: f32,
}

fn finite(x: f32) -> bool {
    x.is_finite()
}

fn positive_or_default(v: Option<f32>, field: &str, default: f32) -> Result<f32, SpecError> {
    match v {
        None => Ok(default),
        Some(x) if x.is_finite() && x > 0.0 => Ok(x),
        Some(_) => Err(SpecError::new(field, "must be finite and > 0")),
    }
}

fn slab(center: Vec3, half: Vec3, rpy_deg: [f32; 3]) -> ObstacleSpec {
    ObstacleSpec {
        shape: ShapeKind::Box,
        center: center.to_array(),
        half_extents: Some(half.to_array()),
        radius: None,
        half_height: None,
        rotation_deg: rpy_deg,
        file: None,
        scale: None,
    }
}

impl GroundSpec {
    /// A flat ground with its top at `height_m` (world z, m).
    pub fn flat(height_m: f32) -> GroundSpec {
        GroundSpec {
            kind: GroundKind::Flat,
            height_m,
            origin: [0.0; 2],
            direction_deg: 0.0,
            slope_deg: None,
            step: Vec::new(),
            file: None,
            scale: None,
            extent_m: None,
            thickness_m: None,
        }
    }

    /// Checks every field against its rule (fields of another kind are
    /// refused, not ignored); the first violation names the field.
    pub fn validate(&self) -> Result<(), SpecError> {
        let kind = self.kind;
        let name = match kind {
            GroundKind::Flat => "flat",
            GroundKind::Slope => "slope",
            GroundKind::Steps => "steps",
            GroundKind::Mesh => "mesh",
        };
        if !finite(self.height_m) {
            return Err(SpecError::new("height_m", "must be finite"));
        }
        if !self.origin.iter().all(|x| x.is_finite()) {
            return Err(SpecError::new("origin", "both must be finite"));
        }
        if !finite(self.direction_deg) {
            return Err(SpecError::new("direction_deg", "must be finite"));
        }
        self.refuse_fields_of_other_kinds(name)?;
        self.validate_fields_of_kind()
    }

    /// The fields only another kind reads are refused (and the box of a
    /// generated ground checked).
    fn refuse_fields_of_other_kinds(&self, name: &str) -> Result<(), SpecError> {
        let kind = self.kind;
        let unused = |field: &str| {
            Err(SpecError::new(
                field,
                format!("not used by kind = \"{name}\""),
            ))
        };
        if kind != GroundKind::Slope && self.slope_deg.is_some() {
            return unused("slope_deg");
        }
        if kind != GroundKind::Steps && !self.step.is_empty() {
            return unused("step");
        }
        if kind != GroundKind::Mesh {
            if self.file.is_some() {
                return unused("file");
            }
            if self.scale.is_some() {
                return unused("scale");
            }
            positive_or_default(self.extent_m, "extent_m", DEFAULT_EXTENT_M)?;
            positive_or_default(self.thickness_m, "thickness_m", DEFAULT_THICKNESS_M)?;
        } else {
            if self.extent_m.is_some() {
                return unused("extent_m");
            }
            if self.thickness_m.is_some() {
                return unused("thickness_m");
            }
        }
        Ok(())
    }

    /// The fields `kind` itself requires.
    fn validate_fields_of_kind(&self) -> Result<(), SpecError> {
        match self.kind {
            GroundKind::Flat => {}
            GroundKind::Slope => {
                let s = self
                    .slope_deg
                    .ok_or_else(|| SpecError::new("slope_deg", "required for kind = \"slope\""))?;
                if !(s.is_finite() && s.abs() < 60.0) {
                    return Err(SpecError::new(
                        "slope_deg",
                        "must be finite and within (-60, 60) degrees",
                    ));
                }
            }
            GroundKind::Steps => {
                if self.step.is_empty() {
                    return Err(SpecError::new(
                        "step",
                        "at least one [[ground.step]] is required for kind = \"steps\"",
                    ));
                }
                let extent = self.extent_m.unwrap_or(DEFAULT_EXTENT_M);
                for (i, s) in self.step.iter().enumerate() {
                    if !(s.at_m.is_finite() && s.at_m.abs() < extent) {
                        return Err(SpecError::new(
                            format!("step[{i}].at_m"),
                            "must be finite and within (-extent_m, extent_m)",
                        ));
                    }
                    if i > 0 && s.at_m <= self.step[i - 1].at_m {
                        return Err(SpecError::new(
                            format!("step[{i}].at_m"),
                            format!("must be greater than step[{}].at_m", i - 1),
                        ));
                    }
                    if !s.height_m.is_finite() {
                        return Err(SpecError::new(
                            format!("step[{i}].height_m"),
                            "must be finite",
                        ));
                    }
                }
            }
            GroundKind::Mesh => {
                let file = self
                    .file
                    .as_ref()
                    .ok_or_else(|| SpecError::new("file", "required for kind = \"mesh\""))?;
                if file.as_os_str().is_empty() {
                    return Err(SpecError::new("file", "must not be empty"));
                }
            }
        }
        Ok(())
    }

    /// The ground as obstacle specs (call after [`validate`](Self::validate)).
    pub fn to_obstacles(&self) -> Vec<ObstacleSpec> {
        let extent = self.extent_m.unwrap_or(DEFAULT_EXTENT_M);
        let thick = self.thickness_m.unwrap_or(DEFAULT_THICKNESS_M);
        let o = Vec2::from_array(self.origin);
        match self.kind {
            GroundKind::Flat => vec![slab(
                o.extend(self.height_m - 0.5 * thick),
                Vec3::new(extent, extent, 0.5 * thick),
                [0.0; 3],
            )],
            GroundKind::Slope => {
                let slope = self.slope_deg.unwrap_or(0.0);
                // Ry(-slope) tilts the slab's +x up by `slope`; then yaw.
                let rpy = [0.0, -slope, self.direction_deg];
                let up = rotation_from_rpy_deg(rpy) * Vec3::Z;
                let top_point = o.extend(self.height_m);
                vec![slab(
                    top_point - up * (0.5 * thick),
                    Vec3::new(extent, extent, 0.5 * thick),
                    rpy,
                )]
            }
            GroundKind::Steps => {
                // One solid box per level, along the direction; each reaches
                // down to `thickness_m` below the lowest level so the boxes
                // are steps of one block, not floating plates.
                let dir = Vec2::from_angle(self.direction_deg.to_radians());
                let lowest = self
                    .step
                    .iter()
                    .map(|s| s.height_m)
                    .fold(self.height_m, f32::min);
                let bottom = lowest - thick;
                let mut edges = vec![-extent];
                edges.extend(self.step.iter().map(|s| s.at_m));
                edges.push(extent);
                let heights =
                    std::iter::once(self.height_m).chain(self.step.iter().map(|s| s.height_m));
                edges
                    .windows(2)
                    .zip(heights)
                    .map(|(w, top)| {
                        let (a, b) = (w[0], w[1]);
                        let mid = o + dir * (0.5 * (a + b));
                        slab(
                            mid.extend(0.5 * (top + bottom)),
                            Vec3::new(0.5 * (b - a), extent, 0.5 * (top - bottom)),
                            [0.0, 0.0, self.direction_deg],
                        )
                    })
                    .collect()
            }
            GroundKind::Mesh => vec![ObstacleSpec {
                shape: ShapeKind::Mesh,
                center: o.extend(self.height_m).to_array(),
                half_extents: None,
                radius: None,
                half_height: None,
                rotation_deg: [0.0, 0.0, self.direction_deg],
                file: self.file.clone(),
                scale: self.scale,
            }],
        }
    }

    /// Height of the ground's top at horizontal point `xy` (world, m), for
    /// flat, sloped and stepped grounds; `None` for a mesh (ask the world).
    /// This is the analytic surface the slabs are built from: the tests
    /// check ray casts and clearance against it.
    pub fn height_at(&self, xy: Vec2) -> Option<f32> {
        let o = Vec2::from_array(self.origin);
        let dir = Vec2::from_angle(self.direction_deg.to_radians());
        let along = (xy - o).dot(dir);
        match self.kind {
            GroundKind::Flat => Some(self.height_m),
            GroundKind::Slope => {
                Some(self.height_m + along * self.slope_deg.unwrap_or(0.0).to_radians().tan())
            }
            GroundKind::Steps => Some(
                self.step
                    .iter()
                    .rev()
                    .find(|s| along >= s.at_m)
                    .map_or(self.height_m, |s| s.height_m),
            ),
            GroundKind::Mesh => None,
        }
    }
}

impl CeilingSpec {
    /// A ceiling with its underside at `height_m` (world z, m).
    pub fn at(height_m: f32) -> CeilingSpec {
        CeilingSpec {
            height_m,
            origin: [0.0; 2],
            extent_m: None,
            thickness_m: None,
        }
    }

    /// Checks every field; the first violation names the field.
    pub fn validate(&self) -> Result<(), SpecError> {
        if !self.height_m.is_finite() {
            return Err(SpecError::new("height_m", "must be finite"));
        }
        if !self.origin.iter().all(|x| x.is_finite()) {
            return Err(SpecError::new("origin", "both must be finite"));
        }
        positive_or_default(self.extent_m, "extent_m", DEFAULT_EXTENT_M)?;
        positive_or_default(self.thickness_m, "thickness_m", DEFAULT_THICKNESS_M)?;
        Ok(())
    }

    /// The ceiling as an obstacle spec.
    pub fn to_obstacle(&self) -> ObstacleSpec {
        let extent = self.extent_m.unwrap_or(DEFAULT_EXTENT_M);
        let thick = self.thickness_m.unwrap_or(DEFAULT_THICKNESS_M);
        slab(
            Vec2::from_array(self.origin).extend(self.height_m + 0.5 * thick),
            Vec3::new(extent, extent, 0.5 * thick),
            [0.0; 3],
        )
    }
}

impl OverhangSpec {
    /// Checks every field; the first violation names the field.
    pub fn validate(&self) -> Result<(), SpecError> {
        if !self.center.iter().all(|x| x.is_finite()) {
            return Err(SpecError::new("center", "both must be finite"));
        }
        if !self.half_size.iter().all(|x| x.is_finite() && *x > 0.0) {
            return Err(SpecError::new("half_size", "both must be finite and > 0"));
        }
        if !self.bottom_m.is_finite() {
            return Err(SpecError::new("bottom_m", "must be finite"));
        }
        if !(self.top_m.is_finite() && self.top_m > self.bottom_m) {
            return Err(SpecError::new("top_m", "must be finite and > bottom_m"));
        }
        if !self.yaw_deg.is_finite() {
            return Err(SpecError::new("yaw_deg", "must be finite"));
        }
        Ok(())
    }

    /// The overhang as an obstacle spec.
    pub fn to_obstacle(&self) -> ObstacleSpec {
        let [hx, hy] = self.half_size;
        slab(
            Vec2::from_array(self.center).extend(0.5 * (self.bottom_m + self.top_m)),
            Vec3::new(hx, hy, 0.5 * (self.top_m - self.bottom_m)),
            [0.0, 0.0, self.yaw_deg],
        )
    }
}

/// The ground, ceiling and overhangs of a world, as read from a file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Terrain {
    /// `[ground]`.
    pub ground: Option<GroundSpec>,
    /// `[ceiling]`.
    pub ceiling: Option<CeilingSpec>,
    /// `[[overhang]]`, in file order.
    pub overhangs: Vec<OverhangSpec>,
}

impl Terrain {
    /// Validates every part; the error's field is prefixed with its table
    /// (`ground.slope_deg`, `overhang[1].top_m`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let within = |table: String| {
            move |e: SpecError| SpecError::new(format!("{table}.{}", e.field), e.rule)
        };
        if let Some(g) = &self.ground {
            g.validate().map_err(within("ground".into()))?;
        }
        if let Some(c) = &self.ceiling {
            c.validate().map_err(within("ceiling".into()))?;
        }
        for (i, o) in self.overhangs.iter().enumerate() {
            o.validate().map_err(within(format!("overhang[{i}]")))?;
        }
        Ok(())
    }

    /// Every part as obstacle specs, each with the table it came from (for
    /// error messages): ground first, then ceiling, then overhangs.
    pub fn to_obstacles(&self) -> Vec<(String, ObstacleSpec)> {
        let mut out = Vec::new();
        if let Some(g) = &self.ground {
            out.extend(
                g.to_obstacles()
                    .into_iter()
                    .map(|o| ("ground".to_string(), o)),
            );
        }
        if let Some(c) = &self.ceiling {
            out.push(("ceiling".to_string(), c.to_obstacle()));
        }
        for (i, o) in self.overhangs.iter().enumerate() {
            out.push((format!("overhang[{i}]"), o.to_obstacle()));
        }
        out
    }

    /// True when the world has no ground, ceiling or overhang.
    pub fn is_empty(&self) -> bool {
        self.ground.is_none() && self.ceiling.is_none() && self.overhangs.is_empty()
    }
}
