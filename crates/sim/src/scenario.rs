//! Scenario files (TOML, docs/architecture.md "Scenario files"): parsing with
//! serde (`deny_unknown_fields` everywhere), validation of every field, and
//! the built-in suite.
//!
//! Every error names **the file, the field and the rule**:
//! `scenarios/x.toml: obstacle[2].half_extents: all three must be finite and > 0`.
//! Field paths use the TOML names; arrays of tables are indexed from 0 in
//! file order (`obstacle[0]` is the first `[[obstacle]]`). TOML syntax and
//! type errors name the field found at the error's position and end with the
//! line and column.
//!
//! # Format
//! ```toml
//! name = "head-on"                 # required, non-empty
//! description = "..."              # optional
//! duration_s = 12.0                # simulated seconds, > 0
//! [vehicle]
//! start = [0.0, 0.0, 1.5]          # world ENU, m
//! yaw_deg = 0.0                    # heading, deg (0 = east, CCW positive)
//! model = "point_mass"             # point_mass | quadrotor
//! # [vehicle.point_mass] / [vehicle.quadrotor]: optional model parameters
//! [filter]                         # sepf Params overrides (docs/specification.md names)
//! aggregate = "axial"
//! [sensor]                         # crate::sensor::SensorSpec (one sensor), or
//! # [[sensors]]                    # several, sensor id = position in the list
//! [ground]                         # optional, crate::terrain::GroundSpec
//! [ceiling]                        # optional, crate::terrain::CeilingSpec
//! [[overhang]]                     # crate::terrain::OverhangSpec
//! [[obstacle]]                     # crate::world::ObstacleSpec
//! [[command]]                      # operator script, piecewise constant
//! from_s = 0.0                     # first must be 0, strictly increasing
//! v = [2.0, 0.0, 0.0]              # heading frame FLU, m/s
//! yaw_rate_dps = 0.0               # deg/s, CCW positive
//! [expect]                         # see `Expectations`
//! [lockstep]                       # see `LockstepSpec`
//! [fail_safe]                      # optional, see `FailSafeSpec`
//! [expected_failure]               # optional, see `ExpectedFailure`
//! ```

use std::path::{Path, PathBuf};

use glam::Vec3;
use sepf::Params;
use serde::{Deserialize, Serialize};

use sepf_failsafe::sensors::{BodyBox, UncoveredPolicy};
use sepf_failsafe::stray::StrayRule;

use crate::dynamics::{PointMassParams, QuadrotorParams, VehicleModel};
use crate::sensor::SensorSpec;
use crate::terrain::{CeilingSpec, GroundSpec, OverhangSpec, Terrain};
use crate::world::{ObstacleSpec, World, WorldError};

/// Scenario errors, command segments and the embedded suite are shared with
/// the flight services, which read their own tables without the simulator.
pub use sepf_scenarios::{builtin_suite, CommandSegment, ScenarioError};

/// Which vehicle model a file asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// [`VehicleModel::PointMass`].
    #[default]
    PointMass,
    /// [`VehicleModel::Quadrotor`].
    Quadrotor,
}

/// `[vehicle]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    start: [f32; 3],
    #[serde(default)]
    yaw_deg: f32,
    #[serde(default)]
    model: ModelKind,
    #[serde(default)]
    point_mass: Option<PointMassParams>,
    #[serde(default)]
    quadrotor: Option<QuadrotorParams>,
}

/// The vehicle at the start of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VehicleSpec {
    /// Start position, world ENU, m.
    pub start: Vec3,
    /// Start heading, deg (0 = east, counter-clockwise positive).
    pub yaw_deg: f32,
    /// Dynamics model with its parameters.
    pub model: VehicleModel,
}

/// An axis-aligned box in the world, for `final_position_within`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    /// Lowest corner, world ENU, m.
    pub min: [f32; 3],
    /// Highest corner, world ENU, m.
    pub max: [f32; 3],
}

/// `progress_along`: the final displacement from the start, projected on a
/// world direction, must be at least `at_least_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProgressSpec {
    /// World ENU direction (any non-zero length; normalised).
    pub direction: [f32; 3],
    /// Minimum distance travelled along it, m.
    pub at_least_m: f32,
}

/// A quantity that must stay within `[min, max]` during `[from_s, to_s]`
/// (checked on the trajectory samples, i.e. at the filter rate).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowRange {
    /// Window start, s.
    pub from_s: f64,
    /// Window end, s.
    pub to_s: f64,
    /// Lowest allowed value (units of the quantity).
    pub min: f32,
    /// Highest allowed value (units of the quantity).
    pub max: f32,
}

/// `[expect]`: what a run must show. Every check given is evaluated; absent
/// ones are not (except `no_collision`, which defaults to `true`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Expectations {
    /// The vehicle sphere (radius `r_u`) never touches an obstacle
    /// (ground-truth clearance > 0 at every dynamics step). Default true.
    pub no_collision: bool,
    /// Smallest ground-truth gap over the run must be at least this, m.
    pub min_clearance_m: Option<f32>,
    /// Speed at the end of the run must be below this, m/s.
    pub final_speed_below_mps: Option<f32>,
    /// The final position must lie in this world box.
    pub final_position_within: Option<BoxSpec>,
    /// Distance travelled along a direction.
    pub progress_along: Option<ProgressSpec>,
    /// `[[expect.speed_window]]`: speed ranges (m/s) over time windows, e.g.
    /// how fast the vehicle slides along a wall, or that it stays at rest.
    pub speed_window: Vec<WindowRange>,
    /// `[[expect.clearance_window]]`: clearance ranges (m) over time windows,
    /// e.g. how far off a wall the vehicle slides.
    pub clearance_window: Vec<WindowRange>,
    /// The vehicle never moves farther than this from its start, m.
    pub max_displacement_m: Option<f32>,
    /// Speed never exceeds this, m/s.
    pub max_speed_mps: Option<f32>,
    /// Command-tracking fidelity over the filter steps with no obstacle
    /// inside any outer SEPF must be at least this (1 = perfect).
    pub min_tracking_free: Option<f32>,
    /// `|v_ref - v_in|` never exceeds this over the run, m/s (the command is
    /// passed through unchanged).
    pub max_ref_deviation_mps: Option<f32>,
    /// Uncommanded vertical drift (the vertical distance flown while the
    /// command has no vertical component, [`crate::metrics::Metrics::vertical_drift_m`])
    /// must not exceed this, m.
    pub max_vertical_drift_m: Option<f32>,
}

impl Default for Expectations {
    fn default() -> Self {
        Expectations {
            no_collision: true,
            min_clearance_m: None,
            final_speed_below_mps: None,
            final_position_within: None,
            progress_along: None,
            speed_window: Vec::new(),
            clearance_window: Vec::new(),
            max_displacement_m: None,
            max_speed_mps: None,
            min_tracking_free: None,
            max_ref_deviation_mps: None,
            max_vertical_drift_m: None,
        }
    }
}

/// `[lockstep]`: the simulated clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LockstepSpec {
    /// Dynamics step, s: at most 0.01 (100 Hz) and at most the model's
    /// [`VehicleModel::max_dt`].
    pub dt_s: f64,
    /// Fixed delay from a sensor scan to the actuation of the reference
    /// computed from it, s (a FIFO of references). 0 = applied at once.
    pub sensor_delay_s: f64,
}

impl Default for LockstepSpec {
    fn default() -> Self {
        LockstepSpec {
            dt_s: 0.005,
            sensor_delay_s: 0.0,
        }
    }
}

/// `[fail_safe]` as written: the multi-sensor rules of the filter service
/// (`sepf-filter --uncovered`, `--body-box`, `--stray`), same syntax.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFailSafe {
    uncovered: Option<String>,
    body_box: Option<[f32; 6]>,
    stray: Option<String>,
}

/// `[fail_safe]`: the rules the filter applies to the sensors' clouds
/// before the SEPF sees them, as the filter service does. Every sensor of
/// the scenario is declared to the filter with its coverage (the simulator
/// knows what each one sees).
///
/// ```toml
/// [fail_safe]
/// uncovered = "block"          # block | slow:SPEED (m/s) | allow; default block
/// body_box = [-0.3, -0.3, -0.3, 0.3, 0.3, 0.1]   # self returns (body FLU, m); default none
/// stray = "0.1:0.05:10"         # RADIUS_M:PER_M:NEAR_M or off; default the service's
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailSafeSpec {
    /// Commanded motion into space no fresh sensor covers.
    pub uncovered: UncoveredPolicy,
    /// Points inside are the vehicle's own (ignored and counted).
    pub body_box: Option<BodyBox>,
    /// The stray-return debounce, or none.
    pub stray: Option<StrayRule>,
}

impl Default for FailSafeSpec {
    /// The filter service's defaults.
    fn default() -> Self {
        Self {
            uncovered: UncoveredPolicy::default(),
            body_box: None,
            stray: Some(StrayRule::default()),
        }
    }
}

impl RawFailSafe {
    fn into_spec(self) -> Result<FailSafeSpec, FieldError> {
        let mut spec = FailSafeSpec::default();
        if let Some(u) = &self.uncovered {
            spec.uncovered = u
                .parse()
                .map_err(|e: String| field_error("fail_safe.uncovered", e))?;
        }
        if let Some(b) = self.body_box {
            let text = b.map(|x| x.to_string()).join(":");
            spec.body_box = Some(BodyBox::parse(&text).map_err(|e| {
                field_error(
                    "fail_safe.body_box",
                    format!("[xmin, ymin, zmin, xmax, ymax, zmax]: {e}"),
                )
            })?);
        }
        if let Some(r) = &self.stray {
            spec.stray =
                StrayRule::parse_or_off(r).map_err(|e| field_error("fail_safe.stray", e))?;
        }
        Ok(spec)
    }
}

/// `[expected_failure]`: the `[expect]` checks describe the *desired*
/// behaviour, which today's filter is known not to achieve. The suite runs
/// the scenario, reports it as an expected failure with `reason`, and treats
/// it as a failure if it passes (so the mark is removed when the fix lands)
/// or if a check outside `checks` fails (a new failure, not the known one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpectedFailure {
    /// Why it fails and what fixes it (shown in the suite's output).
    pub reason: String,
    /// The `[expect]` check names known to fail (e.g. `max_vertical_drift_m`,
    /// `speed_window[0]`); at least one.
    pub checks: Vec<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default)]
    description: String,
    duration_s: f64,
    vehicle: RawVehicle,
    #[serde(default)]
    filter: Params,
    #[serde(default)]
    sensor: Option<SensorSpec>,
    #[serde(default)]
    sensors: Vec<SensorSpec>,
    #[serde(default)]
    ground: Option<GroundSpec>,
    #[serde(default)]
    ceiling: Option<CeilingSpec>,
    #[serde(default)]
    overhang: Vec<OverhangSpec>,
    #[serde(default)]
    obstacle: Vec<ObstacleSpec>,
    command: Vec<CommandSegment>,
    #[serde(default)]
    expect: Expectations,
    #[serde(default)]
    lockstep: LockstepSpec,
    #[serde(default)]
    fail_safe: RawFailSafe,
    #[serde(default)]
    expected_failure: Option<ExpectedFailure>,
}

/// A parsed and validated scenario, with its world built.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// `name`.
    pub name: String,
    /// `description` (may be empty).
    pub description: String,
    /// The file it came from, as given (errors and results name it).
    pub file: String,
    /// Directory relative mesh paths were resolved against.
    pub base_dir: PathBuf,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// `[vehicle]`.
    pub vehicle: VehicleSpec,
    /// `[filter]`: the file's parameters (defaults where not given).
    pub filter: Params,
    /// The first sensor (`[sensor]`, or `[[sensors]]` #0): what a
    /// single-sensor consumer such as the sensor-sim service publishes.
    pub sensor: SensorSpec,
    /// Every sensor of the vehicle, `[sensor]` alone or the `[[sensors]]`
    /// list; the sensor id of each is its position here.
    pub sensors: Vec<SensorSpec>,
    /// `[ground]`, `[ceiling]`, `[[overhang]]`.
    pub terrain: Terrain,
    /// `[[obstacle]]`, in file order.
    pub obstacles: Vec<ObstacleSpec>,
    /// The world: `obstacles` (indices `0..obstacles.len()`), then the
    /// terrain's parts (ground, ceiling, overhangs).
    pub world: World,
    /// `[[command]]`, validated: first at 0, strictly increasing.
    pub commands: Vec<CommandSegment>,
    /// `[expect]`.
    pub expect: Expectations,
    /// `[lockstep]`.
    pub lockstep: LockstepSpec,
    /// `[fail_safe]`.
    pub fail_safe: FailSafeSpec,
    /// `[expected_failure]`.
    pub expected_failure: Option<ExpectedFailure>,
}

impl Scenario {
    /// Reads, parses and validates `path`; mesh paths resolve against its
    /// directory.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let read = sepf_scenarios::read_scenario_file(path)?;
        Scenario::from_toml_str(&read.text, &read.file, &read.base_dir)
    }

    /// Parses and validates scenario text; `file` names it in errors and
    /// results, `base_dir` resolves relative mesh paths.
    pub fn from_toml_str(
        text: &str,
        file: &str,
        base_dir: &Path,
    ) -> Result<Scenario, ScenarioError> {
        let in_file = |(field, rule): FieldError| ScenarioError {
            file: file.to_string(),
            field,
            rule,
        };
        let raw: RawScenario =
            toml::from_str(text).map_err(|e| in_file(describe_toml_error(text, &e)))?;
        raw.into_scenario(file, base_dir).map_err(in_file)
    }

    /// The operator's command at time `t` (s): `(v_in heading FLU m/s,
    /// yaw rate rad/s)` of the last segment with `from_s <= t`.
    pub fn command_at(&self, t: f64) -> (Vec3, f32) {
        let seg = sepf_scenarios::segment_at(&self.commands, t);
        (Vec3::from_array(seg.v), seg.yaw_rate_dps.to_radians())
    }
}

/// A refusal before the file is named: `(field, rule)`.
type FieldError = (String, String);

fn field_error(field: impl Into<String>, rule: impl Into<String>) -> FieldError {
    (field.into(), rule.into())
}

impl RawScenario {
    /// Every section checked in file order (the first broken rule is the
    /// one reported), then the world built and the start checked clear.
    fn into_scenario(self, file: &str, base_dir: &Path) -> Result<Scenario, FieldError> {
        let RawScenario {
            name,
            description,
            duration_s: duration,
            vehicle,
            filter,
            sensor,
            sensors,
            ground,
            ceiling,
            overhang,
            obstacle,
            command,
            expect,
            lockstep,
            fail_safe,
            expected_failure,
        } = self;
        check_name_and_duration(&name, duration)?;
        let model = vehicle.model()?;
        check_filter(&filter)?;
        let sensors = SensorList::new(sensor, sensors)?;
        let terrain = Terrain {
            ground,
            ceiling,
            overhangs: overhang,
        };
        terrain
            .validate()
            .map_err(|se| field_error(se.field, se.rule))?;
        for (i, o) in obstacle.iter().enumerate() {
            o.validate()
                .map_err(|se| field_error(format!("obstacle[{i}].{}", se.field), se.rule))?;
        }
        check_commands(&command, duration)?;
        sensors.check_lockstep(&lockstep, &model, duration)?;
        validate_expect(&expect, duration)
            .map_err(|(field, rule)| field_error(format!("expect.{field}"), rule))?;
        let fail_safe = fail_safe.into_spec()?;
        check_expected_failure(expected_failure.as_ref())?;
        let world = build_world(&obstacle, &terrain, base_dir)?;
        let start = Vec3::from_array(vehicle.start);
        check_start_clear(&world, start, filter.r_u)?;
        Ok(Scenario {
            name,
            description,
            file: file.to_string(),
            base_dir: base_dir.to_path_buf(),
            duration_s: duration,
            vehicle: VehicleSpec {
                start,
                yaw_deg: vehicle.yaw_deg,
                model,
            },
            filter,
            sensor: sensors.specs[0].clone(),
            sensors: sensors.specs,
            terrain,
            obstacles: obstacle,
            world,
            commands: command,
            expect,
            lockstep,
            fail_safe,
            expected_failure,
        })
    }
}

/// `name` not blank; `duration_s` finite, > 0 and at most an hour.
fn check_name_and_duration(name: &str, duration: f64) -> Result<(), FieldError> {
    if name.trim().is_empty() {
        return Err(field_error("name", "must not be empty"));
    }
    if !(duration.is_finite() && duration > 0.0 && duration <= 3600.0) {
        return Err(field_error("duration_s", "must be finite, > 0 and <= 3600"));
    }
    Ok(())
}

/// `[filter]`: the filter's own rules, the parameter named as
/// `filter.NAME`.
fn check_filter(filter: &Params) -> Result<(), FieldError> {
    filter.validate().map_err(|pe| {
        field_error(
            format!("filter.{}", pe.param),
            format!("{} (got {})", pe.rule, pe.value),
        )
    })
}

/// The vehicle's sensors, each checked, and which table gave them: one
/// `[sensor]` or a `[[sensors]]` list, never both, at least one.
struct SensorList {
    specs: Vec<SensorSpec>,
    /// `[sensor]` (fields named `sensor.F`), else `[[sensors]]`
    /// (`sensors[i].F`).
    single: bool,
}

impl SensorList {
    /// The sensors of `sensor` or `sensors`, each validated.
    fn new(sensor: Option<SensorSpec>, sensors: Vec<SensorSpec>) -> Result<Self, FieldError> {
        let list = match (sensor, sensors.is_empty()) {
            (Some(one), true) => Self {
                specs: vec![one],
                single: true,
            },
            (None, false) => Self {
                specs: sensors,
                single: false,
            },
            (Some(_), false) => {
                return Err(field_error(
                    "sensors",
                    "give either one [sensor] or a [[sensors]] list, not both",
                ))
            }
            (None, true) => {
                return Err(field_error(
                    "sensor",
                    "missing: one [sensor] table or at least one [[sensors]] is required",
                ))
            }
        };
        for (i, s) in list.specs.iter().enumerate() {
            s.validate()
                .map_err(|se| field_error(list.field(i, &se.field), se.rule))?;
        }
        Ok(list)
    }

    /// Field `f` of sensor `i`, as the file names it.
    fn field(&self, i: usize, f: &str) -> String {
        if self.single {
            format!("sensor.{f}")
        } else {
            format!("sensors[{i}].{f}")
        }
    }

    /// `[lockstep]` against every sensor's rate (a `sensor.` field in the
    /// rule's error is renamed to the sensor's own).
    fn check_lockstep(
        &self,
        lockstep: &LockstepSpec,
        model: &VehicleModel,
        duration: f64,
    ) -> Result<(), FieldError> {
        for (i, s) in self.specs.iter().enumerate() {
            check_lockstep(lockstep, model, s.rate_hz as f64, duration)
                .map_err(|(f, r)| (f.replace("sensor.", &self.field(i, "")), r))?;
        }
        Ok(())
    }
}

/// `[expected_failure]`, when given: a reason, and at least one check.
fn check_expected_failure(x: Option<&ExpectedFailure>) -> Result<(), FieldError> {
    if let Some(x) = x {
        if x.reason.trim().is_empty() {
            return Err(field_error("expected_failure.reason", "must not be empty"));
        }
        if x.checks.is_empty() {
            return Err(field_error(
                "expected_failure.checks",
                "name at least one [expect] check that is known to fail",
            ));
        }
    }
    Ok(())
}

/// The vehicle's sphere (radius `r_u`) at `start` is clear of the world.
fn check_start_clear(world: &World, start: Vec3, r_u: f32) -> Result<(), FieldError> {
    let gap = world.clearance(start, r_u);
    if gap <= 0.0 {
        return Err(field_error(
            "vehicle.start",
            format!(
                "the vehicle sphere (radius filter.r_u = {r_u} m) must start clear of every obstacle (gap {gap:.3} m)"
            ),
        ));
    }
    Ok(())
}

impl RawVehicle {
    /// `[vehicle]`: a finite start and yaw, and the model's parameters
    /// (only the table of the chosen model may be given).
    fn model(&self) -> Result<VehicleModel, FieldError> {
        if !self.start.iter().all(|x| x.is_finite()) {
            return Err(field_error("vehicle.start", "all three must be finite"));
        }
        if !self.yaw_deg.is_finite() {
            return Err(field_error("vehicle.yaw_deg", "must be finite"));
        }
        let model = match self.model {
            ModelKind::PointMass => {
                if self.quadrotor.is_some() {
                    return Err(field_error(
                        "vehicle.quadrotor",
                        "not used by model = \"point_mass\"",
                    ));
                }
                VehicleModel::PointMass(self.point_mass.unwrap_or_default())
            }
            ModelKind::Quadrotor => {
                if self.point_mass.is_some() {
                    return Err(field_error(
                        "vehicle.point_mass",
                        "not used by model = \"quadrotor\"",
                    ));
                }
                VehicleModel::Quadrotor(self.quadrotor.unwrap_or_default())
            }
        };
        model.validate().map_err(|(field, rule)| {
            field_error(format!("vehicle.{}.{field}", model.name()), rule)
        })?;
        Ok(model)
    }
}

/// `[[command]]`: at least one; starts strictly increasing from 0 and
/// within the duration; finite values.
fn check_commands(commands: &[CommandSegment], duration: f64) -> Result<(), FieldError> {
    if commands.is_empty() {
        return Err(field_error(
            "command",
            "at least one [[command]] is required",
        ));
    }
    for (i, c) in commands.iter().enumerate() {
        let f = |name: &str| format!("command[{i}].{name}");
        if !c.from_s.is_finite() {
            return Err(field_error(f("from_s"), "must be finite"));
        }
        if i == 0 && c.from_s != 0.0 {
            return Err(field_error(
                f("from_s"),
                "the first command must start at 0",
            ));
        }
        if i > 0 && c.from_s <= commands[i - 1].from_s {
            return Err(field_error(
                f("from_s"),
                format!(
                    "must be greater than command[{}].from_s ({})",
                    i - 1,
                    commands[i - 1].from_s
                ),
            ));
        }
        if c.from_s >= duration {
            return Err(field_error(
                f("from_s"),
                format!("must be < duration_s ({duration})"),
            ));
        }
        if !c.v.iter().all(|x| x.is_finite()) {
            return Err(field_error(f("v"), "all three must be finite"));
        }
        if !c.yaw_rate_dps.is_finite() {
            return Err(field_error(f("yaw_rate_dps"), "must be finite"));
        }
    }
    Ok(())
}

/// `[lockstep]`: a dynamics step the model integrates accurately (100 Hz
/// or more), a sensor no faster than the dynamics, a delay within the run.
fn check_lockstep(
    ls: &LockstepSpec,
    model: &VehicleModel,
    sensor_rate_hz: f64,
    duration: f64,
) -> Result<(), FieldError> {
    let max_dt = (model.max_dt() as f64).min(0.01);
    if !(ls.dt_s.is_finite() && ls.dt_s > 0.0 && ls.dt_s <= max_dt + 1e-12) {
        return Err(field_error(
            "lockstep.dt_s",
            format!(
                "must be > 0 and <= {max_dt} s (dynamics at 100 Hz or more, within what model = \"{}\" integrates accurately)",
                model.name()
            ),
        ));
    }
    let period = 1.0 / sensor_rate_hz;
    if period < ls.dt_s {
        return Err(field_error(
            "sensor.rate_hz",
            format!(
                "must be <= the dynamics rate 1 / lockstep.dt_s ({} Hz)",
                1.0 / ls.dt_s
            ),
        ));
    }
    if !(ls.sensor_delay_s.is_finite() && ls.sensor_delay_s >= 0.0 && ls.sensor_delay_s < duration)
    {
        return Err(field_error(
            "lockstep.sensor_delay_s",
            "must be finite, >= 0 and < duration_s",
        ));
    }
    Ok(())
}

/// The world of the `[[obstacle]]` specs followed by the terrain's parts,
/// mesh files resolved against `base_dir`; a failure names the table's
/// field (`obstacle[2].file`, `ground.file`).
fn build_world(
    obstacles: &[ObstacleSpec],
    terrain: &Terrain,
    base_dir: &Path,
) -> Result<World, FieldError> {
    let parts = terrain.to_obstacles();
    let mut specs = obstacles.to_vec();
    specs.extend(parts.iter().map(|(_, o)| o.clone()));
    let table = |index: usize| match index.checked_sub(obstacles.len()) {
        None => format!("obstacle[{index}]"),
        Some(k) => parts[k].0.clone(),
    };
    World::from_specs(&specs, base_dir).map_err(|we| match we {
        WorldError::Spec { index, source } => {
            field_error(format!("{}.{}", table(index), source.field), source.rule)
        }
        WorldError::Obj { index, source } => {
            field_error(format!("{}.file", table(index)), source.to_string())
        }
        WorldError::Mesh {
            index,
            file,
            message,
        } => field_error(
            format!("{}.file", table(index)),
            format!("{}: {message}", file.display()),
        ),
    })
}

fn validate_expect(x: &Expectations, duration: f64) -> Result<(), (String, String)> {
    let bad = |f: &str, r: &str| Err((f.to_string(), r.to_string()));
    let finite_nonneg = |v: Option<f32>| v.is_none_or(|v| v.is_finite() && v >= 0.0);
    if x.min_clearance_m.is_some_and(|v| !v.is_finite()) {
        return bad("min_clearance_m", "must be finite");
    }
    if x.final_speed_below_mps
        .is_some_and(|v| !(v.is_finite() && v > 0.0))
    {
        return bad("final_speed_below_mps", "must be finite and > 0");
    }
    if let Some(b) = &x.final_position_within {
        if !b.min.iter().chain(b.max.iter()).all(|v| v.is_finite()) {
            return bad("final_position_within", "min and max must be finite");
        }
        if (0..3).any(|k| b.min[k] > b.max[k]) {
            return bad("final_position_within", "min must be <= max on every axis");
        }
    }
    if let Some(p) = &x.progress_along {
        let d = Vec3::from_array(p.direction);
        if !(d.is_finite() && d.length() > 1e-6) {
            return bad("progress_along.direction", "must be finite and non-zero");
        }
        if !p.at_least_m.is_finite() {
            return bad("progress_along.at_least_m", "must be finite");
        }
    }
    for (name, list) in [
        ("speed_window", &x.speed_window),
        ("clearance_window", &x.clearance_window),
    ] {
        for (i, w) in list.iter().enumerate() {
            if !(w.from_s.is_finite() && 0.0 <= w.from_s && w.from_s < duration) {
                return Err((
                    format!("{name}[{i}].from_s"),
                    format!("must be >= 0 and < duration_s ({duration})"),
                ));
            }
            if !(w.to_s.is_finite() && w.from_s < w.to_s && w.to_s <= duration) {
                return Err((
                    format!("{name}[{i}].to_s"),
                    format!("must be > from_s and <= duration_s ({duration})"),
                ));
            }
            if !w.min.is_finite() {
                return Err((format!("{name}[{i}].min"), "must be finite".into()));
            }
            if !(w.max.is_finite() && w.min <= w.max) {
                return Err((
                    format!("{name}[{i}].max"),
                    "must be finite and >= min".into(),
                ));
            }
        }
    }
    if !finite_nonneg(x.max_displacement_m) {
        return bad("max_displacement_m", "must be finite and >= 0");
    }
    if !finite_nonneg(x.max_speed_mps) {
        return bad("max_speed_mps", "must be finite and >= 0");
    }
    if !finite_nonneg(x.max_ref_deviation_mps) {
        return bad("max_ref_deviation_mps", "must be finite and >= 0");
    }
    if !finite_nonneg(x.max_vertical_drift_m) {
        return bad("max_vertical_drift_m", "must be finite and >= 0");
    }
    if x.min_tracking_free.is_some_and(|v| !v.is_finite()) {
        return bad("min_tracking_free", "must be finite");
    }
    Ok(())
}

/// Turns a toml error into `(field path, rule with line and column)`.
fn describe_toml_error(text: &str, e: &toml::de::Error) -> (String, String) {
    let message = e.message().trim().to_string();
    match e.span() {
        Some(span) => {
            let (line, col) = line_col(text, span.start);
            let missing = message
                .strip_prefix("missing field `")
                .and_then(|m| m.split_once('`'))
                .map(|(name, _)| name.to_string());
            let field = match missing {
                // The span is the table missing the field: a header, the
                // whole document, or an inline table after its key.
                Some(name) => {
                    let inline = text.get(span.start..).is_some_and(|t| t.starts_with('{'));
                    let table = field_at(text, span.start, inline);
                    if table.is_empty() {
                        name
                    } else {
                        format!("{table}.{name}")
                    }
                }
                None => field_at(text, span.start, true),
            };
            (field, format!("{message} (line {line}, column {col})"))
        }
        None => (String::new(), message),
    }
}

/// 1-based line and column (in characters) of byte `offset`.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..floor_char_boundary(text, offset)];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn floor_char_boundary(text: &str, mut i: usize) -> usize {
    while i > 0 && !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// The dotted path of the key at byte `offset` (e.g. `obstacle[1].center`),
/// found by replaying the table headers before it; with `with_key` false,
/// only the table's path (`obstacle[1]`). Good for the files this
/// format uses (one key per line, `[table]` and `[[array]]` headers);
/// returns the best prefix it can otherwise.
fn field_at(text: &str, offset: usize, with_key: bool) -> String {
    let offset = floor_char_boundary(text, offset.min(text.len()));
    let mut counts: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    // The current table path, with array indices ("obstacle[2]").
    let mut table = String::new();
    // The last key seen at the start of a line in the current table.
    let mut last_key: Option<String> = None;
    let mut pos = 0usize;
    for line in text.split_inclusive('\n') {
        pos += line.len();
        let t = strip_comment(line).trim();
        let is_error_line = offset < pos || pos >= text.len();
        if let Some(name) = t.strip_prefix("[[").and_then(|s| s.strip_suffix("]]")) {
            let name = unquote_path(name);
            let n = counts.entry(name.clone()).or_insert(0);
            table = format!("{name}[{n}]");
            *n += 1;
            last_key = None;
        } else if let Some(name) = t.strip_prefix('[').and_then(|s| s.strip_suffix(']')) {
            let name = unquote_path(name);
            // A sub-table of the latest array element: `[obstacle.x]` after
            // `[[obstacle]]`.
            table = match name.split_once('.') {
                Some((head, rest)) if counts.contains_key(head) => {
                    format!("{head}[{}].{rest}", counts[head] - 1)
                }
                _ => name,
            };
            last_key = None;
        } else if let Some((k, _)) = t.split_once('=') {
            if !t.starts_with('"') || k.trim().ends_with('"') {
                last_key = Some(unquote_path(k));
            }
        }
        if is_error_line {
            if !with_key {
                return table;
            }
            return match (&last_key, table.is_empty()) {
                (Some(k), true) => k.clone(),
                (Some(k), false) => format!("{table}.{k}"),
                (None, _) => table,
            };
        }
    }
    table
}

fn strip_comment(line: &str) -> &str {
    // Good enough for keys and headers: a '#' before any quote starts a comment.
    match (line.find('#'), line.find('"')) {
        (Some(h), Some(q)) if h < q => &line[..h],
        (Some(h), None) => &line[..h],
        _ => line,
    }
}

fn unquote_path(s: &str) -> String {
    s.split('.')
        .map(|p| p.trim().trim_matches('"').trim_matches('\'').to_string())
        .collect::<Vec<_>>()
        .join(".")
}

/// Parses every built-in scenario (file names `scenarios/<file>`).
pub fn builtin_scenarios() -> Result<Vec<Scenario>, ScenarioError> {
    builtin_suite()
        .into_iter()
        .map(|(f, text)| Scenario::from_toml_str(text, &format!("scenarios/{f}"), Path::new(".")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_at_replays_headers() {
        let t = "name = \"x\"\n[vehicle]\nstart = [0,0,0]\n[[obstacle]]\nshape = \"box\"\n[[obstacle]]\ncenter = [1,2]\n";
        let at = |needle: &str| field_at(t, t.find(needle).unwrap(), true);
        assert_eq!(at("\"x\""), "name");
        assert_eq!(at("[0,0,0]"), "vehicle.start");
        assert_eq!(at("\"box\""), "obstacle[0].shape");
        assert_eq!(at("[1,2]"), "obstacle[1].center");
        assert_eq!(line_col(t, t.find("[1,2]").unwrap()), (7, 10));
    }
}
