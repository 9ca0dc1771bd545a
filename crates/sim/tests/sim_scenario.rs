//! Scenario files: golden validation cases. Each asserts the file, the field
//! path and the rule of the error, and that the Display names all three.

use std::path::Path;

use sepf_sim::scenario::ModelKind;
use sepf_sim::{builtin_suite, Scenario, ScenarioError, VehicleModel};

const FILE: &str = "scenarios/x.toml";

const BASE: &str = include_str!("fixtures/golden_base.toml");

fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml_str(text, FILE, Path::new("."))
}

/// `BASE` with the first occurrence of `from` replaced by `to`.
fn edit(from: &str, to: &str) -> String {
    assert!(BASE.contains(from), "test bug: `{from}` not in BASE");
    BASE.replacen(from, to, 1)
}

#[track_caller]
fn assert_error(text: &str, field: &str, rule_part: &str) {
    let e = match parse(text) {
        Ok(_) => panic!("expected an error at `{field}`, got Ok"),
        Err(e) => e,
    };
    assert_eq!(e.file, FILE, "{e}");
    assert_eq!(e.field, field, "{e}");
    assert!(
        e.rule.contains(rule_part),
        "rule `{}` lacks `{rule_part}`",
        e.rule
    );
    let shown = e.to_string();
    assert!(
        shown.starts_with(&format!("{FILE}: {field}: ")),
        "display: {shown}"
    );
    assert!(shown.contains(rule_part), "display: {shown}");
}

#[test]
fn base_is_valid() {
    let s = parse(BASE).unwrap();
    assert_eq!(s.name, "golden");
    assert_eq!(s.obstacles.len(), 3);
    assert_eq!(s.world.len(), 3);
    assert_eq!(s.commands.len(), 2);
    assert_eq!(s.file, FILE);
    let (v, yr) = s.command_at(5.0);
    assert_eq!(v, glam::Vec3::ZERO);
    assert!((yr - 10f32.to_radians()).abs() < 1e-7);
    assert_eq!(s.command_at(3.99).0, glam::Vec3::X);
    assert!(matches!(s.vehicle.model, VehicleModel::PointMass(_)));
    // Defaults: lockstep 200 Hz, no delay.
    assert_eq!(s.lockstep.dt_s, 0.005);
    assert_eq!(s.lockstep.sensor_delay_s, 0.0);
}

#[test]
fn obstacle_field_rules() {
    // Third obstacle is index 2.
    let t = edit("radius = 1.0", "radius = -1.0");
    assert_error(&t, "obstacle[2].radius", "must be finite and > 0");
    let t = edit(
        "half_extents = [20.0, 0.1, 10.0]",
        "half_extents = [20.0, 0.0, 10.0]",
    );
    assert_error(
        &t,
        "obstacle[1].half_extents",
        "all three must be finite and > 0",
    );
    let t = edit(
        "radius = 1.0",
        "radius = 1.0\nhalf_extents = [1.0, 1.0, 1.0]",
    );
    assert_error(&t, "obstacle[2].half_extents", "not used by shape");
}

#[test]
fn command_rules() {
    let t = edit("from_s = 4.0", "from_s = 0.0");
    assert_error(
        &t,
        "command[1].from_s",
        "must be greater than command[0].from_s",
    );
    let t = edit("from_s = 0.0\nv = [1.0", "from_s = 0.5\nv = [1.0");
    assert_error(&t, "command[0].from_s", "the first command must start at 0");
    let t = edit("from_s = 4.0", "from_s = 10.0");
    assert_error(&t, "command[1].from_s", "must be < duration_s");
    let t = edit("v = [1.0, 0.0, 0.0]", "v = [1.0, nan, 0.0]");
    assert_error(&t, "command[0].v", "all three must be finite");
    // No command at all.
    let cut = BASE.find("[[command]]").unwrap();
    let end = BASE.find("[expect]").unwrap();
    let t = format!("{}{}", &BASE[..cut], &BASE[end..]);
    assert_error(&t, "command", "missing field `command`");
}

#[test]
fn filter_params_are_validated_by_sepf() {
    let t = edit("aggregate = \"axial\"", "aggregate = \"axial\"\nn = 1.5");
    assert_error(&t, "filter.n", "must be >= 2");
    let t = edit("aggregate = \"axial\"", "aggregate = \"axial\"\nb_o = 0.8");
    assert_error(&t, "filter.b_i", "must be < b_o");
    // Unknown parameter names are refused by serde, located by line.
    let t = edit(
        "aggregate = \"axial\"",
        "aggregate = \"axial\"\nbogus = 1.0",
    );
    assert_error(&t, "filter.bogus", "unknown field `bogus`");
    let t = edit("aggregate = \"axial\"", "aggregate = \"fancy\"");
    assert_error(&t, "filter.aggregate", "unknown variant `fancy`");
}

#[test]
fn sensor_vehicle_lockstep_expect_rules() {
    let t = edit("rate_hz = 20.0", "rate_hz = 20.0\nrange_m = -1.0");
    let e = parse(&t).unwrap_err();
    assert_eq!(e.field, "sensor.range_m", "{e}");
    // Sensor faster than the dynamics.
    let t = edit("rate_hz = 20.0", "rate_hz = 400.0");
    assert_error(&t, "sensor.rate_hz", "must be <= the dynamics rate");
    let t = edit("model = \"point_mass\"", "model = \"helicopter\"");
    assert_error(&t, "vehicle.model", "unknown variant `helicopter`");
    let t = edit(
        "model = \"point_mass\"",
        "model = \"quadrotor\"\n[vehicle.quadrotor]\ntilt_limit_deg = 95.0",
    );
    assert_error(
        &t,
        "vehicle.quadrotor.tilt_limit_deg",
        "must be > 0 and < 80",
    );
    let t = edit(
        "model = \"point_mass\"",
        "model = \"quadrotor\"\n[vehicle.point_mass]\ngain = 2.0",
    );
    assert_error(
        &t,
        "vehicle.point_mass",
        "not used by model = \"quadrotor\"",
    );
    let t = format!("{BASE}\n[lockstep]\ndt_s = 0.02\n");
    assert_error(&t, "lockstep.dt_s", "must be > 0 and <=");
    let t = format!("{BASE}\n[lockstep]\nsensor_delay_s = -0.1\n");
    assert_error(&t, "lockstep.sensor_delay_s", "must be finite, >= 0");
    let t = format!(
        "{BASE}\n[[expect.speed_window]]\nfrom_s = 5.0\nto_s = 4.0\nmin = 0.0\nmax = 1.0\n"
    );
    assert_error(&t, "expect.speed_window[0].to_s", "must be > from_s");
    let t = edit("min_clearance_m = 0.3", "min_clearance_m = 0.3\nfinal_position_within = { min = [1.0, 0.0, 0.0], max = [0.0, 1.0, 1.0] }");
    assert_error(&t, "expect.final_position_within", "min must be <= max");
    let t = edit("min_clearance_m = 0.3", "min_clearance = 0.3");
    assert_error(&t, "expect.min_clearance", "unknown field `min_clearance`");
    let t = edit("duration_s = 10.0", "duration_s = 0.0");
    assert_error(&t, "duration_s", "must be finite, > 0");
    let t = edit("name = \"golden\"", "name = \" \"");
    assert_error(&t, "name", "must not be empty");
}

#[test]
fn start_inside_an_obstacle_is_refused() {
    // Vehicle sphere (r_u = 0.5) overlapping the ball at x = -6 (radius 1).
    let t = edit("start = [0.0, 0.0, 1.5]", "start = [-4.6, 0.0, 1.5]");
    assert_error(&t, "vehicle.start", "must start clear of every obstacle");
}

#[test]
fn syntax_and_type_errors_name_file_field_line_and_column() {
    // Type error: a string where an array belongs (line 23 of BASE).
    let t = edit("center = [0.0, 6.0, 1.5]", "center = \"north\"");
    let e = parse(&t).unwrap_err();
    assert_eq!(e.file, FILE);
    assert_eq!(e.field, "obstacle[1].center", "{e}");
    let line = 1 + t[..t.find("\"north\"").unwrap()].matches('\n').count();
    assert!(e.rule.contains(&format!("(line {line}, column 10)")), "{e}");
    // Syntax error: unterminated array.
    let t = edit("v = [1.0, 0.0, 0.0]", "v = [1.0, 0.0, 0.0");
    let e = parse(&t).unwrap_err();
    assert_eq!(e.file, FILE);
    assert!(e.rule.contains("line "), "{e}");
    assert!(e.to_string().starts_with(FILE), "{e}");
    // Unknown top-level key.
    let t = format!("colour = \"red\"\n{BASE}");
    assert_error(&t, "colour", "unknown field `colour`");
}

#[test]
fn unreadable_file_names_the_file() {
    let e = Scenario::load(Path::new("/nonexistent/dir/s.toml")).unwrap_err();
    assert_eq!(e.file, "/nonexistent/dir/s.toml");
    assert!(
        e.to_string()
            .starts_with("/nonexistent/dir/s.toml: cannot be read"),
        "{e}"
    );
}

#[test]
fn builtin_suite_is_self_contained_and_valid() {
    let suite = builtin_suite();
    assert!(suite.len() >= 10);
    let mut names = std::collections::HashSet::new();
    let mut quads = 0;
    for (file, text) in suite {
        let s = Scenario::from_toml_str(text, file, Path::new("/nonexistent"))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(names.insert(s.name.clone()), "duplicate name {}", s.name);
        assert!(!s.description.is_empty(), "{file}: describe it");
        assert!(
            s.obstacles.iter().all(|o| o.file.is_none()),
            "{file}: self-contained"
        );
        let x = &s.expect;
        let checks = usize::from(x.min_clearance_m.is_some())
            + usize::from(x.final_speed_below_mps.is_some())
            + usize::from(x.final_position_within.is_some())
            + usize::from(x.progress_along.is_some())
            + usize::from(x.max_displacement_m.is_some())
            + usize::from(x.max_ref_deviation_mps.is_some())
            + usize::from(x.max_vertical_drift_m.is_some())
            + x.speed_window.len()
            + x.clearance_window.len();
        assert!(
            x.no_collision && checks >= 2,
            "{file}: meaningful expectations"
        );
        if matches!(s.vehicle.model, VehicleModel::Quadrotor(_)) {
            quads += 1;
        }
    }
    assert!(quads >= 2);
    let _ = ModelKind::Quadrotor;
}

#[test]
fn missing_fields_name_their_table() {
    let t = edit(
        "shape = \"ball\"\ncenter = [-6.0, 0.0, 1.5]\n",
        "shape = \"ball\"\n",
    );
    assert_error(&t, "obstacle[2].center", "missing field `center`");
    let t = edit("duration_s = 10.0\n", "");
    assert_error(&t, "duration_s", "missing field `duration_s`");
    let t = edit(
        "min_clearance_m = 0.3",
        "min_clearance_m = 0.3\nfinal_position_within = { min = [0.0, 0.0, 0.0] }",
    );
    assert_error(
        &t,
        "expect.final_position_within.max",
        "missing field `max`",
    );
}

/// `[fail_safe]`: the filter service's defaults when absent; each field
/// parsed with the service's syntax, a bad value refused naming
/// `fail_safe.<field>` and the rule.
#[test]
fn fail_safe_section_defaults_and_rules() {
    use sepf_failsafe::sensors::UncoveredPolicy;
    use sepf_failsafe::stray::StrayRule;
    let s = parse(BASE).unwrap();
    assert_eq!(s.fail_safe.uncovered, UncoveredPolicy::Block);
    assert_eq!(s.fail_safe.stray, Some(StrayRule::default()));
    assert!(s.fail_safe.body_box.is_none());

    let with = |table: &str| format!("{BASE}\n[fail_safe]\n{table}\n");
    let s = parse(&with(
        "uncovered = \"slow:0.3\"\nbody_box = [-0.3, -0.3, -0.35, 0.3, 0.3, 0.1]\nstray = \"off\"",
    ))
    .unwrap();
    assert_eq!(
        s.fail_safe.uncovered,
        UncoveredPolicy::Slow { speed_mps: 0.3 }
    );
    assert_eq!(s.fail_safe.stray, None);
    let b = s.fail_safe.body_box.unwrap();
    assert_eq!((b.min_m, b.max_m), ([-0.3, -0.3, -0.35], [0.3, 0.3, 0.1]));

    assert_error(
        &with("uncovered = \"fast\""),
        "fail_safe.uncovered",
        "block, allow or slow:SPEED",
    );
    assert_error(
        &with("uncovered = \"slow:-1\""),
        "fail_safe.uncovered",
        "must be a number > 0",
    );
    assert_error(
        &with("body_box = [0.3, -0.3, -0.35, -0.3, 0.3, 0.1]"),
        "fail_safe.body_box",
        "x: max",
    );
    assert_error(
        &with("stray = \"0.1:0.05\""),
        "fail_safe.stray",
        "RADIUS_M:PER_M:NEAR_M",
    );
    assert_error(
        &with("stray = \"0.1:-0.05:10\""),
        "fail_safe.stray",
        "must be finite and >= 0",
    );
    assert_error(&with("flavour = 1"), "fail_safe.flavour", "unknown field");
}
