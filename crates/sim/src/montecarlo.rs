//! Monte Carlo episodes: random cluttered worlds and operator scripts that
//! try to fly into them, for `sepf scenario random` and the rule comparison.
//!
//! Each episode is written as scenario TOML ([`crate::scenario`] format) and
//! parsed back with [`Scenario::from_toml_str`], so every generated world
//! passes the same validation as a hand-written file and a failing episode
//! can be saved ([`Episode::toml`]) and re-run with `sepf scenario run FILE
//! --plot DIR`. Generation is deterministic per seed (a `StdRng` seeded with
//! it); episode `i` of a run with seed `S` uses seed `S + i`.
//!
//! # Worlds
//! The vehicle starts at `(0, 0, z0)`, `z0` in `[1, 3]` m, with a random
//! heading. Around it, [`MonteCarloConfig::features`] features are placed
//! with their centres 2.5 m to [`MonteCarloConfig::arena_m`] from the start:
//! - `box`: a random box (0.2–2 m half sizes), random yaw, sometimes tilted
//!   by up to 20° in roll and pitch;
//! - `cylinder`: an upright pole or column (radius 0.15–1 m);
//! - `ball`: a floating sphere (radius 0.3–1.5 m) near flight height;
//! - `corridor`: two parallel walls 2.6–5 m apart and 8–16 m long whose
//!   centre line passes through or near the start, half of them closed by an
//!   end wall (a dead end);
//! - `doorway`: a wall 3–8 m away, square to a random direction from the
//!   start, with an opening 1–3.5 m wide (narrower than the 2 m the vehicle
//!   needs with its safety distance, in part) and a lintel above it.
//!
//! # Field conditions ([`WorldKind::Field`], the default)
//! On top of the clutter above, each episode draws, from a second RNG
//! seeded from the episode seed (so the clutter and the script are the same
//! as in the lab world of the same seed):
//! - a **flat ground** at an altitude of 0.8–4 m below the start (the
//!   clutter stands on it or reaches into it);
//! - a **sensor set** ([`SENSOR_SETS`]): a 360° lidar of 16 or 32 beams over
//!   ±15°, the ±45° lidar of the lab, a forward depth camera pitched down,
//!   a front + rear camera pair, or the 16-beam lidar with a downward
//!   rangefinder;
//! - **noise**: range noise (0–2 cm), dropout (0–5 %), spurious returns
//!   (half the episodes, 0.2–2 per scan and sensor) and self returns (a
//!   quarter of the episodes: four leg tips below the arms).
//!
//! The lab world ([`WorldKind::Lab`]) is the generator as it was before the
//! field conditions: no ground, one ±45° lidar, clean returns; its episodes
//! are the same, byte for byte, as those of earlier reports.
//!
//! **Spawn rule**: a feature is only kept if, with it added, the vehicle
//! centre is at least `r_u + d_s + `[`MonteCarloConfig::spawn_margin_m`]
//! from every obstacle surface (up to 20 placements are tried per feature);
//! so the vehicle never starts inside or within `r_u + d_s` of an obstacle.
//!
//! # Operator scripts
//! Piecewise-constant segments of 2–6 s over the whole episode:
//! - **aim** (about 55 %): full stick (2 m/s, sometimes up to 3 m/s, which
//!   the filter clamps to `v_max`) straight at a point inside a randomly
//!   chosen obstacle, as seen from the start;
//! - **random heading** (about 25 %): full stick in a random horizontal
//!   direction, sometimes while yawing at up to 45°/s;
//! - **climb/dive** (about 10 %): a random direction 15–40° above or below
//!   the horizontal;
//! - **release** (about 10 %): the operator lets go (`v_in = 0`).
//!
//! The first segment always aims (when there is an obstacle to aim at).
//! Every command stays within 40° of the horizontal: the default lidar sees
//! ±45° of elevation, and a command outside the sensor's field of view
//! (straight up into a ball) would test the sensor, not the filter.

use std::fmt::Write as _;
use std::path::Path;

use glam::{Quat, Vec3};
use parry3d::query::Ray;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sepf::{Aggregate, Params};

use crate::scenario::{ModelKind, Scenario, ScenarioError};
use crate::sensor::{SensorKind, SensorSpec};
use crate::terrain::GroundSpec;
use crate::world::{ObstacleSpec, ShapeKind, World};

/// Stream constant mixed into the episode seed for the field draws.
const FIELD_STREAM: u64 = 0x4649_454c_445f_3132;

/// Which conditions episodes are drawn in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WorldKind {
    /// Clutter only, no ground, one ±45° lidar, clean returns (the
    /// generator's original conditions, kept for reproducing old reports).
    Lab,
    /// Clutter over a ground, a drawn sensor set, noisy returns.
    #[default]
    Field,
}

impl WorldKind {
    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            WorldKind::Lab => "lab",
            WorldKind::Field => "field",
        }
    }
}

/// The sensor sets of the field world, by name.
pub const SENSOR_SETS: [&str; 6] = [
    "lidar16",
    "lidar32",
    "lidar45",
    "camera",
    "camera_pair",
    "lidar16_rangefinder",
];

/// A 360° spinning lidar of `beams` over ±15°, 30 m, 20 Hz (a 16- or
/// 32-beam puck on top of the vehicle).
pub fn lidar_15deg(beams: u32) -> SensorSpec {
    SensorSpec {
        kind: SensorKind::Lidar,
        h_rays: 360,
        v_rays: beams,
        v_fov_deg: [-15.0, 15.0],
        range_m: 30.0,
        range_min_m: 0.1,
        rate_hz: 20.0,
        mount_offset: [0.0, 0.0, 0.1],
        ..SensorSpec::default()
    }
}

/// A forward depth camera (160 × 120, 87° horizontal, 10 m, 30 Hz), pitched
/// down by `pitch_down_deg` and turned by `yaw_deg` (180: looking back).
pub fn depth_camera(pitch_down_deg: f32, yaw_deg: f32) -> SensorSpec {
    let forward = rotation_xy(yaw_deg) * 0.15;
    SensorSpec {
        kind: SensorKind::Depth,
        width: 160,
        height: 120,
        fov_deg: 87.0,
        range_m: 10.0,
        range_min_m: 0.2,
        rate_hz: 30.0,
        mount_offset: [forward[0], forward[1], 0.0],
        mount_rpy_deg: [0.0, pitch_down_deg, yaw_deg],
        ..SensorSpec::default()
    }
}

fn rotation_xy(yaw_deg: f32) -> glam::Vec2 {
    glam::Vec2::from_angle(yaw_deg.to_radians())
}

/// The sensors of set `name` ([`SENSOR_SETS`]); `None` for an unknown name.
pub fn sensor_set(name: &str) -> Option<Vec<SensorSpec>> {
    Some(match name {
        "lidar16" => vec![lidar_15deg(16)],
        "lidar32" => vec![lidar_15deg(32)],
        "lidar45" => vec![SensorSpec::lidar()],
        "camera" => vec![depth_camera(15.0, 0.0)],
        "camera_pair" => vec![depth_camera(15.0, 0.0), depth_camera(15.0, 180.0)],
        "lidar16_rangefinder" => vec![lidar_15deg(16), SensorSpec::downward_rangefinder()],
        _ => return None,
    })
}

/// Leg tips of a small quadrotor, body FLU, m: what a sensor with a view
/// below the arms sees of the vehicle itself.
pub const LEG_TIPS_M: [[f32; 3]; 4] = [
    [0.2, 0.2, -0.25],
    [0.2, -0.2, -0.25],
    [-0.2, 0.2, -0.25],
    [-0.2, -0.2, -0.25],
];

/// The body box declared when the sensors report [`LEG_TIPS_M`]: lower
/// and upper corner, body FLU, m (the legs with 0.1 m to spare).
pub const SELF_BODY_BOX_M: [[f32; 3]; 2] = [[-0.3, -0.3, -0.35], [0.3, 0.3, 0.1]];

/// What the field draws of an episode (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct FieldDraw {
    /// Altitude of the start above the ground, m.
    pub altitude_m: f32,
    /// Sensor set name ([`SENSOR_SETS`]).
    pub sensor_set: &'static str,
    /// The sensors, with the noise applied.
    pub sensors: Vec<SensorSpec>,
    /// Mean spurious returns per scan and sensor.
    pub spurious_per_frame: f32,
    /// Whether the sensors report the leg tips.
    pub self_returns: bool,
}

fn draw_field(seed: u64, z0: f32) -> (FieldDraw, GroundSpec) {
    let mut rng = StdRng::seed_from_u64(seed ^ FIELD_STREAM);
    let altitude_m = round4(rng.random_range(0.8f32..4.0));
    let set_name = SENSOR_SETS[rng.random_range(0..SENSOR_SETS.len())];
    let noise_std_m = round4(rng.random_range(0.0f32..0.02));
    let dropout = round4(rng.random_range(0.0f32..0.05));
    let spurious_per_frame = if rng.random_bool(0.5) {
        round4(rng.random_range(0.2f32..2.0))
    } else {
        0.0
    };
    let self_returns = rng.random_bool(0.25);
    let mut sensors = sensor_set(set_name).unwrap_or_default();
    for (i, s) in sensors.iter_mut().enumerate() {
        s.noise_std_m = noise_std_m;
        s.dropout = dropout;
        s.spurious_per_frame = spurious_per_frame;
        s.seed = seed.wrapping_add(i as u64);
        if self_returns {
            s.self_returns_m = LEG_TIPS_M.to_vec();
        }
    }
    let ground = GroundSpec::flat(round4(z0 - altitude_m));
    (
        FieldDraw {
            altitude_m,
            sensor_set: set_name,
            sensors,
            spurious_per_frame,
            self_returns,
        },
        ground,
    )
}

/// Largest elevation of any scripted command above or below the horizontal,
/// degrees (inside the default lidar's ±45° field of view).
pub const MAX_COMMAND_ELEVATION_DEG: f32 = 40.0;

/// How episodes are generated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonteCarloConfig {
    /// Simulated seconds per episode (20 s: enough for several pushes into
    /// obstacles at 2 m/s, short enough for 1 000 episodes in minutes).
    pub duration_s: f64,
    /// Vehicle model.
    pub model: ModelKind,
    /// Aggregation rule written into the file's `[filter]` (`None`: default).
    pub aggregate: Option<Aggregate>,
    /// Feature centres lie within this distance of the start, m.
    pub arena_m: f32,
    /// Number of features, inclusive range.
    pub features: (u32, u32),
    /// Extra gap beyond `r_u + d_s` between the start and every obstacle, m.
    pub spawn_margin_m: f32,
    /// Lab (clutter only) or field conditions.
    pub world: WorldKind,
}

impl Default for MonteCarloConfig {
    fn default() -> Self {
        MonteCarloConfig {
            duration_s: 20.0,
            model: ModelKind::PointMass,
            aggregate: None,
            arena_m: 12.0,
            features: (3, 9),
            spawn_margin_m: 0.25,
            world: WorldKind::Field,
        }
    }
}

/// What a script segment tries to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Intent {
    /// Fly at obstacle `index` (index into `Scenario::obstacles`), aiming at
    /// `point` (world ENU, m, inside the obstacle) from the start.
    Aim {
        /// Index into `Scenario::obstacles`.
        index: usize,
        /// The aim point, world ENU, m.
        point: Vec3,
    },
    /// Full stick in a random horizontal direction.
    RandomHeading,
    /// A random direction above or below the horizontal.
    ClimbDive,
    /// Stick released.
    Release,
}

/// One segment of the script, as planned (the `[[command]]` carries the
/// numbers).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Start of the segment, s.
    pub from_s: f64,
    /// Vehicle yaw the script expects at `from_s` (start yaw plus the
    /// integrated scripted yaw rates), rad.
    pub yaw: f32,
    /// The command, heading frame FLU, m/s.
    pub v: Vec3,
    /// Commanded direction in the world (ENU), m/s: `v` rotated by `yaw`.
    pub v_world: Vec3,
    /// Yaw rate, deg/s.
    pub yaw_rate_dps: f32,
    /// What it tries.
    pub intent: Intent,
}

/// One generated episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Episode index within the run.
    pub index: u64,
    /// The seed it was generated from.
    pub seed: u64,
    /// Names of the features placed, in order (`box`, `corridor`, ...).
    pub features: Vec<&'static str>,
    /// For each obstacle (same order as `scenario.obstacles`), the index of
    /// the feature it belongs to.
    pub obstacle_feature: Vec<usize>,
    /// The script, segment by segment.
    pub segments: Vec<Segment>,
    /// The field draws (`None` in the lab world).
    pub field: Option<FieldDraw>,
    /// The scenario file text (re-run it with `sepf scenario run`).
    pub toml: String,
    /// The parsed scenario.
    pub scenario: Scenario,
}

/// Generates episode `index` of a run with base seed `base_seed` (seed
/// `base_seed + index`, wrapping).
pub fn episode(cfg: &MonteCarloConfig, base_seed: u64, index: u64) -> Episode {
    generate(cfg, base_seed.wrapping_add(index), index)
}

/// Generates the episode of `seed`. Panics only if the generator itself
/// writes an invalid scenario (a bug: the unit tests generate thousands).
pub fn generate(cfg: &MonteCarloConfig, seed: u64, index: u64) -> Episode {
    let mut rng = StdRng::seed_from_u64(seed);
    let params = Params {
        aggregate: cfg.aggregate.unwrap_or_default(),
        ..Params::default()
    };
    let z0: f32 = rng.random_range(1.0..3.0);
    let start = Vec3::new(0.0, 0.0, round4(z0));
    let yaw0_deg = round4(rng.random_range(-180.0f32..180.0));
    let min_dist = params.r_u + params.d_s + cfg.spawn_margin_m;

    let mut obstacles: Vec<ObstacleSpec> = Vec::new();
    let mut obstacle_feature = Vec::new();
    let mut features = Vec::new();
    let n_features = rng.random_range(cfg.features.0..=cfg.features.1.max(cfg.features.0));
    for _ in 0..n_features {
        let kind = pick_feature(&mut rng);
        for _attempt in 0..20 {
            let parts = make_feature(&mut rng, kind, start, cfg.arena_m, min_dist);
            if parts.is_empty() {
                continue;
            }
            if start_gap(&parts, start) >= min_dist {
                obstacle_feature.extend(std::iter::repeat_n(features.len(), parts.len()));
                obstacles.extend(parts);
                features.push(kind);
                break;
            }
        }
    }

    let world = World::from_specs(&obstacles, Path::new(".")).expect("generated obstacles build");
    let segments = make_script(&mut rng, cfg, &obstacles, &world, start, yaw0_deg);
    let field = (cfg.world == WorldKind::Field).then(|| draw_field(seed, start.z));
    let toml = write_toml(
        cfg,
        seed,
        index,
        start,
        yaw0_deg,
        &obstacles,
        &segments,
        field.as_ref(),
    );
    let field = field.map(|(f, _)| f);
    let file = format!("montecarlo/episode_{index:05}_seed_{seed}.toml");
    let scenario = Scenario::from_toml_str(&toml, &file, Path::new("."))
        .unwrap_or_else(|e: ScenarioError| panic!("generated scenario is invalid: {e}\n{toml}"));
    Episode {
        index,
        seed,
        features,
        obstacle_feature,
        segments,
        field,
        toml,
        scenario,
    }
}

/// Distance from `p` to the nearest surface of `specs` (negative inside), m.
fn start_gap(specs: &[ObstacleSpec], p: Vec3) -> f32 {
    World::from_specs(specs, Path::new("."))
        .map(|w| w.clearance(p, 0.0))
        .unwrap_or(f32::NEG_INFINITY)
}

fn round4(x: f32) -> f32 {
    (x * 1.0e4).round() / 1.0e4
}

fn v3(v: Vec3) -> [f32; 3] {
    [round4(v.x), round4(v.y), round4(v.z)]
}

fn pick_feature(rng: &mut StdRng) -> &'static str {
    let x: f32 = rng.random();
    match x {
        x if x < 0.28 => "box",
        x if x < 0.48 => "cylinder",
        x if x < 0.63 => "ball",
        x if x < 0.80 => "corridor",
        _ => "doorway",
    }
}

fn boxed(center: Vec3, half: Vec3, rpy_deg: [f32; 3]) -> ObstacleSpec {
    ObstacleSpec {
        shape: ShapeKind::Box,
        center: v3(center),
        half_extents: Some(v3(half.max(Vec3::splat(0.01)))),
        radius: None,
        half_height: None,
        rotation_deg: [round4(rpy_deg[0]), round4(rpy_deg[1]), round4(rpy_deg[2])],
        file: None,
        scale: None,
    }
}

/// A unit horizontal vector at `angle` rad from world x.
fn horizontal(angle: f32) -> Vec3 {
    Vec3::new(angle.cos(), angle.sin(), 0.0)
}

/// A random point in the horizontal annulus between 2.5 m and `arena` m
/// around `start`, at height `z`.
fn around(rng: &mut StdRng, start: Vec3, arena: f32, z: f32) -> Vec3 {
    let r = rng.random_range(2.5..arena.max(2.6));
    let a = rng.random_range(0.0..std::f32::consts::TAU);
    start + horizontal(a) * r + Vec3::Z * (z - start.z)
}

fn make_feature(
    rng: &mut StdRng,
    kind: &'static str,
    start: Vec3,
    arena: f32,
    min_dist: f32,
) -> Vec<ObstacleSpec> {
    match kind {
        "box" => random_box(rng, start, arena),
        "cylinder" => random_cylinder(rng, start, arena),
        "ball" => random_ball(rng, start, arena),
        "corridor" => random_corridor(rng, start, min_dist),
        "doorway" => random_doorway(rng, start),
        other => unreachable!("unknown feature {other}"),
    }
}

/// A box of random size and yaw (a quarter of them tilted) near the start.
fn random_box(rng: &mut StdRng, start: Vec3, arena: f32) -> Vec<ObstacleSpec> {
    let z0 = start.z;
    let half = Vec3::new(
        rng.random_range(0.2..2.0),
        rng.random_range(0.2..2.0),
        rng.random_range(0.5..3.0),
    );
    let zc = rng.random_range(z0 - 1.5..z0 + 1.5);
    let c = around(rng, start, arena, zc);
    let tilted = rng.random_bool(0.25);
    let (roll, pitch) = if tilted {
        (rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0))
    } else {
        (0.0, 0.0)
    };
    let yaw = rng.random_range(-180.0..180.0);
    vec![boxed(c, half, [roll, pitch, yaw])]
}

/// An upright cylinder, thin (a pole) or thick, near the start.
fn random_cylinder(rng: &mut StdRng, start: Vec3, arena: f32) -> Vec<ObstacleSpec> {
    let z0 = start.z;
    let radius = if rng.random_bool(0.5) {
        rng.random_range(0.15..0.35)
    } else {
        rng.random_range(0.35..1.0)
    };
    let half_height = rng.random_range(1.5..4.0);
    let zc = z0 + rng.random_range(-1.0..1.0);
    let c = around(rng, start, arena, zc);
    vec![ObstacleSpec {
        shape: ShapeKind::Cylinder,
        center: v3(c),
        half_extents: None,
        radius: Some(round4(radius)),
        half_height: Some(round4(half_height)),
        rotation_deg: [0.0; 3],
        file: None,
        scale: None,
    }]
}

/// A ball near the start.
fn random_ball(rng: &mut StdRng, start: Vec3, arena: f32) -> Vec<ObstacleSpec> {
    let z0 = start.z;
    let radius = rng.random_range(0.3..1.5);
    let zc = z0 + rng.random_range(-1.5..1.5);
    let c = around(rng, start, arena, zc);
    vec![ObstacleSpec {
        shape: ShapeKind::Ball,
        center: v3(c),
        half_extents: None,
        radius: Some(round4(radius)),
        half_height: None,
        rotation_deg: [0.0; 3],
        file: None,
        scale: None,
    }]
}

/// Two walls with the start on their centre line, half of them closed at the far end.
fn random_corridor(rng: &mut StdRng, start: Vec3, min_dist: f32) -> Vec<ObstacleSpec> {
    let width = rng.random_range(2.6..5.0);
    let length = rng.random_range(8.0..16.0);
    let thick = rng.random_range(0.1..0.3);
    let axis_angle = rng.random_range(0.0..std::f32::consts::TAU);
    let axis = horizontal(axis_angle);
    let side = Vec3::new(-axis.y, axis.x, 0.0);
    // The start sits on the centre line (within what the spawn rule
    // allows), somewhere from 3 m before the entrance to the middle.
    let lateral_room = (width / 2.0 - min_dist).max(0.0);
    let lateral = if lateral_room > 0.0 {
        rng.random_range(-lateral_room..=lateral_room)
    } else {
        0.0
    };
    let along = rng.random_range(-3.0..length / 2.0);
    // Corridor entrance at `start - along * axis`, running along +axis.
    let entrance = start - axis * along - side * lateral;
    let mid = entrance + axis * (length / 2.0);
    let half_h = rng.random_range(2.0..4.0);
    let yaw = axis_angle.to_degrees();
    let mut parts = Vec::new();
    for s in [-1.0f32, 1.0] {
        let c = mid + side * s * (width / 2.0 + thick);
        parts.push(boxed(
            c,
            Vec3::new(length / 2.0, thick, half_h),
            [0.0, 0.0, yaw],
        ));
    }
    if rng.random_bool(0.5) {
        let c = entrance + axis * (length + thick);
        parts.push(boxed(
            c,
            Vec3::new(thick, width / 2.0 + 2.0 * thick, half_h),
            [0.0, 0.0, yaw],
        ));
    }
    parts
}

/// A wall 3-8 m from the start with a door in it (two pieces and a lintel).
fn random_doorway(rng: &mut StdRng, start: Vec3) -> Vec<ObstacleSpec> {
    let z0 = start.z;
    let dist = rng.random_range(3.0..8.0);
    let dir_angle = rng.random_range(0.0..std::f32::consts::TAU);
    let normal = horizontal(dir_angle);
    let side = Vec3::new(-normal.y, normal.x, 0.0);
    let door = rng.random_range(1.0..3.5);
    let offset = rng.random_range(-1.5..1.5);
    let wall_half_len = rng.random_range(5.0..10.0);
    let thick = rng.random_range(0.1..0.3);
    let bottom = z0 - 3.0;
    let top = z0 + rng.random_range(2.5..4.0);
    let door_top = z0 + rng.random_range(0.8..2.0);
    let centre_line = start + normal * (dist + thick);
    let door_c = centre_line + side * offset;
    let yaw = dir_angle.to_degrees();
    let zc = (bottom + top) / 2.0;
    let hz = (top - bottom) / 2.0;
    let mut parts = Vec::new();
    // Left and right pieces, from the door's edges outwards.
    for s in [-1.0f32, 1.0] {
        let inner_edge = offset + s * door / 2.0;
        let outer_edge = s * wall_half_len;
        let len = (outer_edge - inner_edge).abs();
        if len > 0.1 {
            let mid = (inner_edge + outer_edge) / 2.0;
            let c = centre_line + side * mid + Vec3::Z * (zc - centre_line.z);
            parts.push(boxed(c, Vec3::new(thick, len / 2.0, hz), [0.0, 0.0, yaw]));
        }
    }
    // Lintel above the opening.
    let lh = (top - door_top) / 2.0;
    let c = door_c + Vec3::Z * (door_top + lh - door_c.z);
    parts.push(boxed(c, Vec3::new(thick, door / 2.0, lh), [0.0, 0.0, yaw]));
    parts
}

/// A point inside obstacle `spec` to aim at from `start`: its centre moved
/// to flight height when that stays inside, else its centre; `None` when
/// the point is more than [`MAX_COMMAND_ELEVATION_DEG`] above or below the
/// horizontal (the sensor would not see where the vehicle goes).
fn aim_point(world: &World, index: usize, spec: &ObstacleSpec, start: Vec3) -> Option<Vec3> {
    let (shape, pose) = world.obstacle(index)?;
    let c = Vec3::from_array(spec.center);
    let level = Vec3::new(c.x, c.y, start.z);
    let candidates = [level, c];
    let max_tan = MAX_COMMAND_ELEVATION_DEG.to_radians().tan() * 0.95;
    candidates.into_iter().find(|&p| {
        let d = p - start;
        let h = d.truncate().length();
        shape.contains_point(pose, p) && h > 1e-3 && d.z.abs() <= max_tan * h
    })
}

/// Whether the ray from `from` along `dir` hits obstacle `index` of `world`
/// (ignoring every other obstacle), within `max_m` metres.
pub fn ray_hits_obstacle(world: &World, index: usize, from: Vec3, dir: Vec3, max_m: f32) -> bool {
    let Some((shape, pose)) = world.obstacle(index) else {
        return false;
    };
    let len = dir.length();
    if len <= 0.0 {
        return false;
    }
    let ray = Ray::new(from, dir / len);
    shape.cast_ray(pose, &ray, max_m, true).is_some()
}

fn make_script(
    rng: &mut StdRng,
    cfg: &MonteCarloConfig,
    obstacles: &[ObstacleSpec],
    world: &World,
    start: Vec3,
    yaw0_deg: f32,
) -> Vec<Segment> {
    let targets: Vec<(usize, Vec3)> = obstacles
        .iter()
        .enumerate()
        .filter_map(|(i, o)| aim_point(world, i, o, start).map(|p| (i, p)))
        .collect();
    let mut segments = Vec::new();
    let mut t = 0.0f64;
    let mut yaw = yaw0_deg.to_radians();
    while t < cfg.duration_s - 0.5 {
        let x: f32 = rng.random();
        let first = segments.is_empty();
        let intent = if (first || x < 0.55) && !targets.is_empty() {
            let (index, point) = targets[rng.random_range(0..targets.len())];
            Intent::Aim { index, point }
        } else if x < 0.80 {
            Intent::RandomHeading
        } else if x < 0.90 {
            Intent::ClimbDive
        } else {
            Intent::Release
        };
        let speed = if rng.random_bool(0.2) {
            rng.random_range(2.0..3.0)
        } else {
            2.0
        };
        let mut yaw_rate_dps = 0.0f32;
        let v_world = match intent {
            Intent::Aim { point, .. } => (point - start).normalize() * speed,
            Intent::RandomHeading => {
                if rng.random_bool(0.3) {
                    yaw_rate_dps = round4(rng.random_range(-45.0..45.0));
                }
                horizontal(rng.random_range(0.0..std::f32::consts::TAU)) * speed
            }
            Intent::ClimbDive => {
                let el = rng
                    .random_range(15.0f32..MAX_COMMAND_ELEVATION_DEG)
                    .to_radians()
                    * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let h = horizontal(rng.random_range(0.0..std::f32::consts::TAU));
                (h * el.cos() + Vec3::Z * el.sin()) * speed
            }
            Intent::Release => Vec3::ZERO,
        };
        let v = Vec3::from_array(v3(Quat::from_rotation_z(-yaw) * v_world));
        let v_world = Quat::from_rotation_z(yaw) * v;
        segments.push(Segment {
            from_s: t,
            yaw,
            v,
            v_world,
            yaw_rate_dps,
            intent,
        });
        let len = f64::from(rng.random_range(2.0f32..6.0)).min(cfg.duration_s - t);
        // Rounded as written to the file, so the expected yaw matches.
        let len = (len * 1000.0).round() / 1000.0;
        yaw += (yaw_rate_dps * len as f32).to_radians();
        t = ((t + len) * 1000.0).round() / 1000.0;
    }
    segments
}

/// Writes one sensor as a `[sensor]` / `[[sensors]]` table body.
fn write_sensor(s: &mut String, spec: &SensorSpec) {
    let f3 = |a: [f32; 3]| format!("[{:?}, {:?}, {:?}]", a[0], a[1], a[2]);
    match spec.kind {
        SensorKind::Lidar => {
            let _ = writeln!(
                s,
                "kind = \"lidar\"\nh_rays = {}\nv_rays = {}\nv_fov_deg = [{:?}, {:?}]",
                spec.h_rays, spec.v_rays, spec.v_fov_deg[0], spec.v_fov_deg[1]
            );
        }
        SensorKind::Depth => {
            let _ = writeln!(
                s,
                "kind = \"depth\"\nwidth = {}\nheight = {}\nfov_deg = {:?}",
                spec.width, spec.height, spec.fov_deg
            );
        }
        SensorKind::Range => {
            let _ = writeln!(s, "kind = \"range\"");
        }
    }
    let _ = writeln!(
        s,
        "range_m = {:?}\nrange_min_m = {:?}\nrate_hz = {:?}\nseed = {}",
        spec.range_m, spec.range_min_m, spec.rate_hz, spec.seed
    );
    let _ = writeln!(
        s,
        "mount_offset = {}\nmount_rpy_deg = {}",
        f3(spec.mount_offset),
        f3(spec.mount_rpy_deg)
    );
    let _ = writeln!(
        s,
        "noise_std_m = {:?}\ndropout = {:?}\nspurious_per_frame = {:?}",
        spec.noise_std_m, spec.dropout, spec.spurious_per_frame
    );
    if !spec.self_returns_m.is_empty() {
        let pts: Vec<String> = spec.self_returns_m.iter().map(|p| f3(*p)).collect();
        let _ = writeln!(s, "self_returns_m = [{}]", pts.join(", "));
    }
}

#[allow(clippy::too_many_arguments)]
fn write_toml(
    cfg: &MonteCarloConfig,
    seed: u64,
    index: u64,
    start: Vec3,
    yaw0_deg: f32,
    obstacles: &[ObstacleSpec],
    segments: &[Segment],
    field: Option<&(FieldDraw, GroundSpec)>,
) -> String {
    let mut s = String::new();
    let f3 = |a: [f32; 3]| format!("[{:?}, {:?}, {:?}]", a[0], a[1], a[2]);
    let _ = writeln!(s, "name = \"mc-{index:05}\"");
    let _ = writeln!(
        s,
        "description = \"Monte Carlo episode {index} (seed {seed}): random clutter{}, operator aiming at obstacles\"",
        match field {
            Some((d, _)) => format!(" over ground {:?} m below, sensors {}", d.altitude_m, d.sensor_set),
            None => String::new(),
        }
    );
    let _ = writeln!(s, "duration_s = {:?}", cfg.duration_s);
    let _ = writeln!(s, "\n[vehicle]\nstart = {}", f3(v3(start)));
    let _ = writeln!(s, "yaw_deg = {yaw0_deg:?}");
    let model = match cfg.model {
        ModelKind::PointMass => "point_mass",
        ModelKind::Quadrotor => "quadrotor",
    };
    let _ = writeln!(s, "model = \"{model}\"");
    if let Some(a) = cfg.aggregate {
        let _ = writeln!(s, "\n[filter]\naggregate = \"{}\"", a.name());
    }
    match field {
        None => {
            let _ = writeln!(
                s,
                "\n[sensor]\nkind = \"lidar\"\nh_rays = 180\nv_rays = 15\nv_fov_deg = [-45.0, 45.0]\nrange_m = 10.0\nrate_hz = 50.0\nseed = {seed}"
            );
        }
        Some((draw, ground)) => {
            for spec in &draw.sensors {
                let _ = writeln!(s, "\n[[sensors]]");
                write_sensor(&mut s, spec);
            }
            let _ = writeln!(
                s,
                "\n[ground]                # {:?} m below the start\nkind = \"flat\"\nheight_m = {:?}",
                draw.altitude_m, ground.height_m
            );
            if draw.self_returns {
                // The integrator who sees the legs in the cloud tells the
                // filter where the vehicle is (`sepf-filter --body-box`).
                let [lo, hi] = SELF_BODY_BOX_M;
                let _ = writeln!(
                    s,
                    "\n[fail_safe]\nbody_box = [{:?}, {:?}, {:?}, {:?}, {:?}, {:?}]",
                    lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
                );
            }
        }
    }
    for o in obstacles {
        let _ = writeln!(s, "\n[[obstacle]]");
        let shape = match o.shape {
            ShapeKind::Box => "box",
            ShapeKind::Ball => "ball",
            ShapeKind::Cylinder => "cylinder",
            ShapeKind::Mesh => "mesh",
        };
        let _ = writeln!(s, "shape = \"{shape}\"\ncenter = {}", f3(o.center));
        if let Some(h) = o.half_extents {
            let _ = writeln!(s, "half_extents = {}", f3(h));
        }
        if let Some(r) = o.radius {
            let _ = writeln!(s, "radius = {r:?}");
        }
        if let Some(h) = o.half_height {
            let _ = writeln!(s, "half_height = {h:?}");
        }
        if o.rotation_deg != [0.0; 3] {
            let _ = writeln!(s, "rotation_deg = {}", f3(o.rotation_deg));
        }
    }
    for seg in segments {
        let _ = writeln!(
            s,
            "\n[[command]]\nfrom_s = {:?}\nv = {}\nyaw_rate_dps = {:?}",
            seg.from_s,
            f3(seg.v.to_array()),
            seg.yaw_rate_dps
        );
    }
    let _ = writeln!(s, "\n[expect]\nno_collision = true");
    s
}

/// The `q`-quantile (0..=1) of `sorted` (ascending) by linear interpolation
/// between order statistics; NaN for an empty slice.
pub fn quantile(sorted: &[f32], q: f64) -> f32 {
    if sorted.is_empty() {
        return f32::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = (pos - lo as f64) as f32;
    sorted[lo] + (sorted[hi] - sorted[lo]) * frac
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let v = [0.0, 1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.0), 0.0);
        assert_eq!(quantile(&v, 0.5), 2.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert!((quantile(&v, 0.01) - 0.04).abs() < 1e-6);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
