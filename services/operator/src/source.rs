//! Where the pilot's input comes from: the implementations of
//! [`CommandSource`] (defined in `command`, re-exported here): a scenario's
//! script ([`ScriptSource`]), the terminal's keyboard
//! ([`crate::keyboard::KeyboardSource`], with the live view) and a gamepad
//! ([`crate::gamepad`]). A new source is one more implementation, one
//! more [`SourceKind`] variant and one more arm in [`SourceKind::build`].

use core::time::Duration;

use glam::Vec3;
use sepf_scenarios::{segment_at, CommandScript, CommandSegment};

pub use crate::command::{CommandSource, InputError, InputFlow, PilotCommand};
use crate::gamepad::GamepadMap;
use crate::keyboard::{KeyboardOptions, KeyboardSource};

/// The sources `--source` can select.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceKind {
    /// Play a scenario's `[[command]]` script.
    Script,
    /// Teleop from the terminal's keyboard with a live top-down view (needs
    /// a terminal on stdin and stdout).
    Keyboard,
    /// A gamepad (Xbox-style mapping, `--gamepad-map FILE`; needs the
    /// `gamepad` build feature).
    Gamepad,
}

/// What the sources may need from the command line.
#[derive(Debug, Clone, Default)]
pub struct SourceOptions {
    /// `--scenario`: `builtin:NAME` or a path.
    pub scenario: Option<String>,
    /// `--loop`: repeat the script.
    pub looping: bool,
    /// The keyboard source's settings.
    pub keyboard: KeyboardOptions,
    /// `--gamepad-map`: the gamepad mapping file (default: the built-in
    /// Xbox 360 mapping).
    pub gamepad_map: Option<std::path::PathBuf>,
}

/// A source cannot be built from the options (exit status 2).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SourceError {
    /// A required option is missing.
    #[error("--source {name}: {what} is required")]
    Missing {
        /// The source's name.
        name: &'static str,
        /// The option.
        what: &'static str,
    },
    /// The scenario cannot be loaded (names the file and field).
    #[error("--scenario {0}")]
    Scenario(String),
    /// The script is unusable (names the field).
    #[error("{0}")]
    Script(#[from] ScriptError),
    /// An option is out of range (names the option and the rule).
    #[error("--source {name}: {rule}")]
    Option {
        /// The source's name.
        name: &'static str,
        /// The option and the rule broken.
        rule: String,
    },
    /// The gamepad mapping file is unusable (names the file, field, rule).
    #[error("--gamepad-map {0}")]
    GamepadMap(#[from] crate::gamepad::MapError),
    /// The source cannot work here (no terminal, no gamepad support).
    #[error("--source {name}: {reason}")]
    Unavailable {
        /// The source's name.
        name: &'static str,
        /// Why, and what to do.
        reason: String,
    },
}

impl SourceKind {
    /// The name `--source` takes.
    pub fn name(self) -> &'static str {
        match self {
            SourceKind::Script => "script",
            SourceKind::Keyboard => "keyboard",
            SourceKind::Gamepad => "gamepad",
        }
    }

    /// Builds the source.
    pub fn build(self, options: &SourceOptions) -> Result<Box<dyn CommandSource>, SourceError> {
        match self {
            SourceKind::Script => {
                let arg = options.scenario.as_deref().ok_or(SourceError::Missing {
                    name: "script",
                    what: "--scenario",
                })?;
                let text = sepf_scenarios::read_scenario_arg(arg)
                    .map_err(|e| SourceError::Scenario(e.to_string()))?;
                let script = text
                    .command_script()
                    .map_err(|e| SourceError::Scenario(e.to_string()))?;
                Ok(Box::new(ScriptSource::from_script(
                    &script,
                    &text.file,
                    options.looping,
                )?))
            }
            SourceKind::Keyboard => {
                options
                    .keyboard
                    .validate()
                    .map_err(|rule| SourceError::Option {
                        name: "keyboard",
                        rule,
                    })?;
                crate::tui::check_terminal().map_err(|reason| SourceError::Unavailable {
                    name: "keyboard",
                    reason,
                })?;
                Ok(Box::new(KeyboardSource::new(options.keyboard)))
            }
            SourceKind::Gamepad => {
                let map = match &options.gamepad_map {
                    Some(path) => GamepadMap::load(path)?,
                    None => GamepadMap::default(),
                };
                crate::gamepad::open_source(map).map_err(|reason| SourceError::Unavailable {
                    name: "gamepad",
                    reason,
                })
            }
        }
    }
}

/// A script that cannot be played.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {rule}")]
pub struct ScriptError {
    /// The field, e.g. `command[1].from_s`, `duration_s`.
    pub field: String,
    /// The rule broken.
    pub rule: String,
}

/// Plays a scenario's `[[command]]` script: piecewise constant, each
/// segment from its `from_s` until the next one starts; after `duration_s`
/// hands off ([`PilotCommand::RELEASED`]), or starts over with `--loop`.
///
/// The file gives yaw rates in deg/s; the wire carries rad/s. The script's
/// velocities are in the heading frame (FLU); the operator publishes them as
/// body FLU, which is the same frame for a level vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptSource {
    segments: Vec<CommandSegment>,
    duration: Duration,
    looping: bool,
    label: String,
}

impl ScriptSource {
    /// A script of `segments` (first at 0 s, strictly increasing `from_s`,
    /// finite values) lasting `duration_s` (> 0) seconds.
    pub fn new(
        segments: Vec<CommandSegment>,
        duration_s: f64,
        looping: bool,
    ) -> Result<Self, ScriptError> {
        let bad = |field: String, rule: &str| {
            Err(ScriptError {
                field,
                rule: rule.to_string(),
            })
        };
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return bad("duration_s".into(), "must be finite and > 0");
        }
        if segments.is_empty() {
            return bad("command".into(), "at least one [[command]] is required");
        }
        for (i, s) in segments.iter().enumerate() {
            let field = |name: &str| format!("command[{i}].{name}");
            if !s.from_s.is_finite() || s.from_s < 0.0 {
                return bad(field("from_s"), "must be finite and >= 0");
            }
            if i == 0 && s.from_s != 0.0 {
                return bad(field("from_s"), "the first command must start at 0");
            }
            if i > 0 && s.from_s <= segments[i - 1].from_s {
                return bad(field("from_s"), "must be greater than the previous from_s");
            }
            if !s.v.iter().all(|v| v.is_finite()) {
                return bad(field("v"), "must be finite");
            }
            if !s.yaw_rate_dps.is_finite() {
                return bad(field("yaw_rate_dps"), "must be finite");
            }
        }
        Ok(Self {
            label: format!("{} segments", segments.len()),
            segments,
            duration: Duration::from_secs_f64(duration_s),
            looping,
        })
    }

    /// The script of a scenario read from `file`.
    pub fn from_script(
        script: &CommandScript,
        file: &str,
        looping: bool,
    ) -> Result<Self, ScriptError> {
        let mut s = Self::new(script.commands.clone(), script.duration_s, looping)?;
        s.label = format!(
            "scenario {:?} ({file}), {} segments",
            script.name,
            s.segments.len()
        );
        Ok(s)
    }

    /// The script's length.
    pub fn duration(&self) -> Duration {
        self.duration
    }

    /// Whether it repeats.
    pub fn looping(&self) -> bool {
        self.looping
    }

    /// Completed plays of the script at `t`.
    pub fn loops_completed(&self, t: Duration) -> u64 {
        let n = (t.as_secs_f64() / self.duration.as_secs_f64()).floor() as u64;
        if self.looping {
            n
        } else {
            n.min(1)
        }
    }

    /// The command at `t` after the start (pure: the same `t` always gives
    /// the same command).
    pub fn at(&self, t: Duration) -> PilotCommand {
        let total = self.duration.as_secs_f64();
        let mut ts = t.as_secs_f64();
        if ts >= total {
            if !self.looping {
                return PilotCommand::RELEASED;
            }
            ts %= total;
        }
        // The lookup the lockstep runner's script uses too.
        let seg = segment_at(&self.segments, ts);
        PilotCommand {
            v_in: Vec3::from_array(seg.v),
            yaw_rate: seg.yaw_rate_dps.to_radians(),
            deadman: true,
        }
    }
}

impl CommandSource for ScriptSource {
    fn name(&self) -> &'static str {
        "script"
    }

    fn describe(&self) -> String {
        format!(
            "{}, {:.3} s{}",
            self.label,
            self.duration.as_secs_f64(),
            if self.looping { ", looping" } else { "" }
        )
    }

    fn command(&mut self, t: Duration) -> Option<PilotCommand> {
        Some(self.at(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scenario with a three-segment script and yaw rates.
    pub(crate) const SCRIPTED: &str = r#"
name = "scripted"
duration_s = 4.0
[vehicle]
start = [0.0, 0.0, 1.5]
[sensor]
kind = "lidar"
h_rays = 8
v_rays = 2
v_fov_deg = [-10.0, 10.0]
range_m = 10.0
rate_hz = 10.0
[[command]]
from_s = 0.0
v = [1.0, 0.0, 0.0]
[[command]]
from_s = 1.25
v = [0.0, 0.5, 0.0]
yaw_rate_dps = 30.0
[[command]]
from_s = 3.0
v = [-0.5, 0.0, 0.25]
yaw_rate_dps = -90.0
"#;

    fn seg(from_s: f64, v: [f32; 3], yaw_rate_dps: f32) -> CommandSegment {
        CommandSegment {
            from_s,
            v,
            yaw_rate_dps,
        }
    }

    fn script(looping: bool) -> ScriptSource {
        ScriptSource::new(
            vec![
                seg(0.0, [1.0, 0.0, 0.0], 0.0),
                seg(2.0, [0.0, 1.0, 0.0], 90.0),
                seg(3.5, [0.0, 0.0, -0.5], -45.0),
            ],
            5.0,
            looping,
        )
        .unwrap()
    }

    fn secs(s: f64) -> Duration {
        Duration::from_secs_f64(s)
    }

    #[test]
    fn piecewise_constant_from_each_from_s() {
        let s = script(false);
        let at = |t: f64| s.at(secs(t));
        assert_eq!(at(0.0).v_in, Vec3::X);
        assert_eq!(at(1.999).v_in, Vec3::X);
        assert_eq!(at(2.0).v_in, Vec3::Y);
        assert!((at(2.0).yaw_rate - core::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((at(3.6).yaw_rate + core::f32::consts::FRAC_PI_4).abs() < 1e-6);
        assert_eq!(at(4.999).v_in, Vec3::new(0.0, 0.0, -0.5));
        assert!(at(4.999).deadman);
    }

    #[test]
    fn after_the_duration_it_hands_off() {
        let s = script(false);
        for t in [5.0, 5.001, 100.0] {
            assert_eq!(s.at(secs(t)), PilotCommand::RELEASED, "t = {t}");
        }
        assert_eq!(s.loops_completed(secs(100.0)), 1);
    }

    #[test]
    fn looping_starts_over() {
        let s = script(true);
        assert_eq!(s.at(secs(5.0)).v_in, Vec3::X);
        assert_eq!(s.at(secs(7.5)).v_in, Vec3::Y);
        assert_eq!(s.at(secs(13.9)).v_in, Vec3::new(0.0, 0.0, -0.5));
        assert!(s.at(secs(1000.1)).deadman);
        assert_eq!(s.loops_completed(secs(12.0)), 2);
    }

    #[test]
    fn plays_a_scenario_file_script() {
        let text = sepf_scenarios::ScenarioText {
            file: "scripted.toml".into(),
            base_dir: ".".into(),
            text: SCRIPTED.into(),
        };
        let script = text.command_script().unwrap();
        assert_eq!(script.commands.len(), 3);
        let mut src = ScriptSource::from_script(&script, &text.file, false).unwrap();
        assert!(
            src.describe().contains("scripted.toml"),
            "{}",
            src.describe()
        );
        for ms in (0..4000).step_by(5) {
            let t = ms as f64 / 1000.0;
            let seg = segment_at(&script.commands, t);
            let c = src.command(Duration::from_millis(ms)).unwrap();
            assert_eq!(
                (c.v_in, c.yaw_rate, c.deadman),
                (Vec3::from_array(seg.v), seg.yaw_rate_dps.to_radians(), true),
                "t = {ms} ms"
            );
        }
        assert_eq!(
            src.command(secs(script.duration_s)),
            Some(PilotCommand::RELEASED)
        );
    }

    #[test]
    fn bad_scripts_name_the_field() {
        let cases = [
            (vec![], 1.0, "command"),
            (vec![seg(0.5, [0.0; 3], 0.0)], 1.0, "command[0].from_s"),
            (
                vec![seg(0.0, [0.0; 3], 0.0), seg(0.0, [0.0; 3], 0.0)],
                1.0,
                "command[1].from_s",
            ),
            (
                vec![seg(0.0, [f32::NAN, 0.0, 0.0], 0.0)],
                1.0,
                "command[0].v",
            ),
            (vec![seg(0.0, [0.0; 3], 0.0)], 0.0, "duration_s"),
        ];
        for (segments, duration, field) in cases {
            let e = ScriptSource::new(segments, duration, false).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        }
    }

    #[test]
    fn script_source_needs_a_scenario() {
        let e = SourceKind::Script
            .build(&SourceOptions::default())
            .err()
            .unwrap();
        assert!(e.to_string().contains("--scenario"), "{e}");
        let e = SourceKind::Script
            .build(&SourceOptions {
                scenario: Some("builtin:nope".into()),
                ..Default::default()
            })
            .err()
            .unwrap();
        assert!(e.to_string().contains("nope"), "{e}");
    }
}
