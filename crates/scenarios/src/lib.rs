//! sepf-scenarios: scenario files as text, without the simulator.
//!
//! A scenario (format: `sepf_sim::scenario`) describes a whole run: world,
//! sensor, vehicle, the filter's `[filter]` parameters and the pilot's
//! `[[command]]` script. The simulator (`sepf-sim`, with parry3d) reads all
//! of it. The flight services need one table each: the filter its
//! parameters, the operator its script. This crate gives them those tables
//! from the same files (`builtin:NAME` or a path) without linking the
//! simulator, so no flight binary carries a geometry engine for a table of
//! numbers. The other tables are not checked here: the simulator's loader
//! checks every field when the scenario is flown.

use std::borrow::Cow;
use std::fmt;
use std::path::{Path, PathBuf};

use sepf::Params;
use serde::{Deserialize, Serialize};

/// The prefix that selects the embedded suite.
pub const BUILTIN_PREFIX: &str = "builtin:";

/// A scenario file that cannot be used: which file, which field, which rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct ScenarioError {
    /// The file as given by the caller (for built-ins, `scenarios/<name>.toml`).
    pub file: String,
    /// Path of the field inside the file, e.g. `obstacle[2].half_extents`,
    /// `command[1].from_s`, `filter.n`; empty when the whole file is at fault
    /// (e.g. it cannot be read).
    pub field: String,
    /// The rule broken, in words (for parse errors: toml's message followed by
    /// `(line L, column C)`).
    pub rule: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}: {}", self.file, self.rule)
        } else {
            write!(f, "{}: {}: {}", self.file, self.field, self.rule)
        }
    }
}

/// The built-in scenario suite: `(file name, TOML text)`, embedded at
/// compile time. No file names a mesh, so every file is self-contained.
pub fn builtin_suite() -> Vec<(&'static str, &'static str)> {
    macro_rules! s {
        ($($f:literal),* $(,)?) => {
            vec![$(($f, include_str!(concat!("../builtin/", $f)))),*]
        };
    }
    s![
        "head_on.toml",
        "oblique_30.toml",
        "oblique_45.toml",
        "oblique_60.toml",
        "corner_diagonal.toml",
        "corridor_end.toml",
        "funnel_4m.toml",
        "funnel_3m.toml",
        "funnel_vertical.toml",
        "hover_near_wall.toml",
        "away_from_wall.toml",
        "quad_head_on.toml",
        "quad_corner.toml",
        "quad_oblique_45.toml",
        "delayed_head_on.toml",
        "depth_head_on.toml",
        "demo_room.toml",
        "open_field_1_2m.toml",
        "open_field_1_5m.toml",
        "open_field_4m.toml",
        "field_with_tree.toml",
        "descend_onto_ground.toml",
        "descend_blind.toml",
        "slope_ahead.toml",
        "step_ahead.toml",
        "under_bridge.toml",
        "room_floor_ceiling.toml",
        "camera_backwards.toml",
        "camera_pair_backwards.toml",
        "spurious_free_flight.toml",
        "pole_5cm.toml",
        "cable_2cm.toml",
        // Traps the pass amendment must not open: a U-shaped pocket and a
        // ceiling sloping down ahead.
        "u_trap.toml",
        "sloped_ceiling.toml",
    ]
}

/// Names of the embedded scenarios (file names without `.toml`).
pub fn builtin_names() -> Vec<&'static str> {
    builtin_suite()
        .into_iter()
        .map(|(f, _)| f.trim_end_matches(".toml"))
        .collect()
}

/// The text of a scenario named on a command line, and where it is from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScenarioText {
    /// The file as errors and results name it (`scenarios/<name>.toml` for
    /// a built-in).
    pub file: String,
    /// Directory relative paths in the file (meshes) resolve against.
    pub base_dir: PathBuf,
    /// The TOML text.
    pub text: Cow<'static, str>,
}

/// Reads the scenario named by `arg`: `builtin:NAME` (the embedded suite)
/// or a file path.
pub fn read_scenario_arg(arg: &str) -> Result<ScenarioText, ScenarioError> {
    match arg.strip_prefix(BUILTIN_PREFIX) {
        Some(name) => {
            let file = format!("{name}.toml");
            match builtin_suite().into_iter().find(|(f, _)| *f == file) {
                Some((f, text)) => Ok(ScenarioText {
                    file: format!("scenarios/{f}"),
                    base_dir: PathBuf::from("."),
                    text: Cow::Borrowed(text),
                }),
                None => Err(ScenarioError {
                    file: arg.to_string(),
                    field: String::new(),
                    rule: format!(
                        "no built-in scenario `{name}` (have: {})",
                        builtin_names().join(", ")
                    ),
                }),
            }
        }
        None => read_scenario_file(Path::new(arg)),
    }
}

/// Reads a scenario file; relative paths in it resolve against its
/// directory.
pub fn read_scenario_file(path: &Path) -> Result<ScenarioText, ScenarioError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
        file: file.clone(),
        field: String::new(),
        rule: format!("cannot be read: {e}"),
    })?;
    Ok(ScenarioText {
        file,
        base_dir: path.parent().unwrap_or(Path::new(".")).to_path_buf(),
        text: Cow::Owned(text),
    })
}

/// One `[[command]]`: the operator's command from `from_s` until the next
/// segment starts (or the run ends).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandSegment {
    /// Start time, s from the start of the run.
    pub from_s: f64,
    /// Velocity command `v_in`, heading frame FLU (x forward, y left, z up), m/s.
    pub v: [f32; 3],
    /// Yaw rate, deg/s (counter-clockwise positive).
    #[serde(default)]
    pub yaw_rate_dps: f32,
}

/// The segment in force at `t` s: the last one starting at or before `t`
/// (the first one before it starts). `commands` must not be empty.
pub fn segment_at(commands: &[CommandSegment], t: f64) -> &CommandSegment {
    commands
        .iter()
        .rev()
        .find(|c| c.from_s <= t)
        .unwrap_or(&commands[0])
}

/// What the operator plays from a scenario: its name, length and script.
/// The segments' order and values are checked by the player.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandScript {
    /// The scenario's `name`.
    pub name: String,
    /// `duration_s`: the script's length, s.
    pub duration_s: f64,
    /// `[[command]]`, in file order.
    pub commands: Vec<CommandSegment>,
}

fn parse_error(s: &ScenarioText, e: &toml::de::Error) -> ScenarioError {
    ScenarioError {
        file: s.file.clone(),
        field: String::new(),
        rule: e.to_string().trim_end().replace('\n', " "),
    }
}

impl ScenarioText {
    /// The `[filter]` table: the file's filter parameters over the defaults
    /// (the defaults when the file has none), validated.
    pub fn filter_params(&self) -> Result<Params, ScenarioError> {
        #[derive(Deserialize)]
        struct FilterTable {
            #[serde(default)]
            filter: Params,
        }
        let table: FilterTable = toml::from_str(&self.text).map_err(|e| parse_error(self, &e))?;
        table.filter.validate().map_err(|e| ScenarioError {
            file: self.file.clone(),
            field: format!("filter.{}", e.param),
            rule: format!("{} (got {})", e.rule, e.value),
        })?;
        Ok(table.filter)
    }

    /// The `name`, `duration_s` and `[[command]]` script.
    pub fn command_script(&self) -> Result<CommandScript, ScenarioError> {
        #[derive(Deserialize)]
        struct ScriptTables {
            name: String,
            duration_s: f64,
            #[serde(default)]
            command: Vec<CommandSegment>,
        }
        let t: ScriptTables = toml::from_str(&self.text).map_err(|e| parse_error(self, &e))?;
        Ok(CommandScript {
            name: t.name,
            duration_s: t.duration_s,
            commands: t.command,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_and_unknown_names() {
        let s = read_scenario_arg("builtin:head_on").unwrap();
        assert_eq!(s.file, "scenarios/head_on.toml");
        assert!(s.text.contains("[[command]]"));
        let e = read_scenario_arg("builtin:nope").unwrap_err();
        assert!(e.to_string().contains("head_on"), "{e}");
        let e = read_scenario_arg("/nonexistent/x.toml").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"), "{e}");
    }

    fn text(t: &str) -> ScenarioText {
        ScenarioText {
            file: "t.toml".into(),
            base_dir: PathBuf::from("."),
            text: Cow::Owned(t.to_string()),
        }
    }

    #[test]
    fn the_filter_table_is_read_and_checked() {
        let p = text("name = \"x\"\n[filter]\nn = 3.0\n[sensor]\nkind = \"lidar\"\n")
            .filter_params()
            .unwrap();
        assert_eq!(p.n, 3.0);
        assert_eq!(
            text("name = \"x\"\n").filter_params().unwrap(),
            Params::default()
        );
        let e = text("[filter]\nn = -1.0\n").filter_params().unwrap_err();
        assert_eq!((e.file.as_str(), e.field.as_str()), ("t.toml", "filter.n"));
        let e = text("[filter]\nnope = 1\n").filter_params().unwrap_err();
        assert!(e.rule.contains("nope"), "{e}");
    }

    #[test]
    fn the_script_is_read() {
        let s = read_scenario_arg("builtin:head_on")
            .unwrap()
            .command_script()
            .unwrap();
        assert!(!s.name.is_empty() && s.duration_s > 0.0);
        assert_eq!(s.commands[0].from_s, 0.0);
        let e = text("name = \"x\"\n").command_script().unwrap_err();
        assert!(e.rule.contains("duration_s"), "{e}");
    }
}
