//! Gamepad teleop: the mapping from raw axis and button values to a
//! [`PilotCommand`] (pure, tested without hardware), its TOML file
//! (`--gamepad-map FILE`), and the device source (gilrs, behind the
//! `gamepad` build feature because gilrs links libudev).
//!
//! The default mapping is the Xbox 360 pad the SEPF paper flew with:
//!
//! | control | does |
//! |---|---|
//! | left stick | horizontal velocity (up = forward, left = left) |
//! | right stick x | yaw rate (left = counter-clockwise) |
//! | right trigger / left trigger | up / down |
//! | LB, held | deadman: released → `v_in = 0`, command invalid |
//!
//! Each channel: dead zone (`|x| <= dead_zone` → 0, the rest rescaled to
//! 0..1 so there is no jump), then expo (`(1 - expo) x + expo x³`: finer
//! control near the centre), then scale. The horizontal pair is limited to
//! `v_max` together (a stick's corner does not give `√2 v_max`).
//!
//! File format (every key optional; the defaults are the table above):
//! ```toml
//! dead_zone = 0.12          # fraction of full deflection, 0 <= dz < 1
//! expo = 0.3                # 0 (linear) ..= 1 (cubic)
//! v_max = 2.0               # m/s at full horizontal deflection
//! v_z_max = 1.0             # m/s at full vertical deflection
//! yaw_rate_max_dps = 60.0   # deg/s at full yaw deflection
//! deadman = "lb"            # a button name; "none" = always held (no deadman)
//! [axes]                    # each: { axis = NAME, invert = bool } or
//!                           #       { positive = BUTTON, negative = BUTTON }
//! forward = { axis = "left_y" }
//! left    = { axis = "left_x", invert = true }
//! up      = { positive = "rt", negative = "lt" }   # or { axis = "right_y" }
//! yaw     = { axis = "right_x", invert = true }
//! ```
//! Axis names: `left_x`, `left_y`, `right_x`, `right_y`, `left_z`, `right_z`,
//! `dpad_x`, `dpad_y` (raw values -1..1, y up positive, x right positive).
//! Button names: `a`, `b`, `x`, `y`, `lb`, `rb`, `lt`, `rt`, `back`, `start`,
//! `guide`, `left_stick`, `right_stick`, `dpad_up`, `dpad_down`, `dpad_left`,
//! `dpad_right` (values 0..1; triggers are analog).

use core::time::Duration;
use std::path::Path;
use std::rc::Rc;

use glam::{Vec2, Vec3};
use serde::Deserialize;

use crate::command::{CommandSource, PilotCommand};

/// A gamepad axis (raw value -1..=1; sticks: x right, y up positive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PadAxis {
    /// Left stick, x (right positive).
    LeftX,
    /// Left stick, y (up positive).
    LeftY,
    /// Right stick, x (right positive).
    RightX,
    /// Right stick, y (up positive).
    RightY,
    /// Left analog trigger as an axis (on pads that report it so).
    LeftZ,
    /// Right analog trigger as an axis (on pads that report it so).
    RightZ,
    /// D-pad as an axis, x (right positive).
    DpadX,
    /// D-pad as an axis, y (up positive).
    DpadY,
}

impl PadAxis {
    /// Every axis with its file name.
    pub const NAMES: [(&'static str, PadAxis); 8] = [
        ("left_x", PadAxis::LeftX),
        ("left_y", PadAxis::LeftY),
        ("right_x", PadAxis::RightX),
        ("right_y", PadAxis::RightY),
        ("left_z", PadAxis::LeftZ),
        ("right_z", PadAxis::RightZ),
        ("dpad_x", PadAxis::DpadX),
        ("dpad_y", PadAxis::DpadY),
    ];
    /// How many.
    pub const COUNT: usize = 8;

    /// The index into [`PadInput::axes`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// A gamepad button (value 0..=1; analog triggers in between).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PadButton {
    /// Face button A (bottom).
    A,
    /// Face button B (right).
    B,
    /// Face button X (left).
    X,
    /// Face button Y (top).
    Y,
    /// Left bumper (the default deadman).
    Lb,
    /// Right bumper.
    Rb,
    /// Left trigger (analog 0..=1).
    Lt,
    /// Right trigger (analog 0..=1).
    Rt,
    /// Back / select.
    Back,
    /// Start.
    Start,
    /// Guide (the logo button).
    Guide,
    /// Left stick pressed.
    LeftStick,
    /// Right stick pressed.
    RightStick,
    /// D-pad up.
    DpadUp,
    /// D-pad down.
    DpadDown,
    /// D-pad left.
    DpadLeft,
    /// D-pad right.
    DpadRight,
}

impl PadButton {
    /// Every button with its file name (Xbox labels).
    pub const NAMES: [(&'static str, PadButton); 17] = [
        ("a", PadButton::A),
        ("b", PadButton::B),
        ("x", PadButton::X),
        ("y", PadButton::Y),
        ("lb", PadButton::Lb),
        ("rb", PadButton::Rb),
        ("lt", PadButton::Lt),
        ("rt", PadButton::Rt),
        ("back", PadButton::Back),
        ("start", PadButton::Start),
        ("guide", PadButton::Guide),
        ("left_stick", PadButton::LeftStick),
        ("right_stick", PadButton::RightStick),
        ("dpad_up", PadButton::DpadUp),
        ("dpad_down", PadButton::DpadDown),
        ("dpad_left", PadButton::DpadLeft),
        ("dpad_right", PadButton::DpadRight),
    ];
    /// How many.
    pub const COUNT: usize = 17;

    /// The index into [`PadInput::buttons`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// A button's value at or above this counts as pressed (deadman).
pub const PRESSED: f32 = 0.5;

/// Raw values of one pad at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PadInput {
    /// By [`PadAxis::index`], -1..=1.
    pub axes: [f32; PadAxis::COUNT],
    /// By [`PadButton::index`], 0..=1.
    pub buttons: [f32; PadButton::COUNT],
}

impl PadInput {
    /// The value of `axis` (non-finite → 0, clamped to -1..=1).
    pub fn axis(&self, axis: PadAxis) -> f32 {
        sane(self.axes[axis.index()], -1.0)
    }

    /// The value of `button` (non-finite → 0, clamped to 0..=1).
    pub fn button(&self, button: PadButton) -> f32 {
        sane(self.buttons[button.index()], 0.0)
    }

    /// Sets an axis (tests, device).
    pub fn with_axis(mut self, axis: PadAxis, v: f32) -> Self {
        self.axes[axis.index()] = v;
        self
    }

    /// Sets a button (tests, device).
    pub fn with_button(mut self, button: PadButton, v: f32) -> Self {
        self.buttons[button.index()] = v;
        self
    }
}

fn sane(v: f32, lo: f32) -> f32 {
    if v.is_finite() {
        v.clamp(lo, 1.0)
    } else {
        0.0
    }
}

/// Where one command channel comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Channel {
    /// An axis, optionally inverted.
    Axis {
        /// The axis read.
        axis: PadAxis,
        /// Negate its value (e.g. a stick whose x grows to the right
        /// driving `left`).
        invert: bool,
    },
    /// Two (analog) buttons: `positive - negative`.
    Buttons {
        /// Pushes the channel towards +1; `None`: nothing does.
        positive: Option<PadButton>,
        /// Pushes the channel towards -1; `None`: nothing does.
        negative: Option<PadButton>,
    },
}

impl Channel {
    /// The raw channel value, -1..=1.
    pub fn raw(&self, input: &PadInput) -> f32 {
        match *self {
            Channel::Axis { axis, invert } => {
                let v = input.axis(axis);
                if invert {
                    -v
                } else {
                    v
                }
            }
            Channel::Buttons { positive, negative } => {
                positive.map_or(0.0, |b| input.button(b))
                    - negative.map_or(0.0, |b| input.button(b))
            }
        }
    }
}

/// The dead zone: `|x| <= dz` → 0; beyond, rescaled so the output starts at
/// 0 and reaches ±1 at full deflection.
pub fn apply_dead_zone(x: f32, dz: f32) -> f32 {
    let a = x.abs();
    if a <= dz {
        0.0
    } else {
        x.signum() * ((a - dz) / (1.0 - dz)).min(1.0)
    }
}

/// Expo: `(1 - e) x + e x³` (same sign, same end points, flatter centre).
pub fn apply_expo(x: f32, e: f32) -> f32 {
    (1.0 - e) * x + e * x * x * x
}

/// A validated mapping.
#[derive(Debug, Clone, PartialEq)]
pub struct GamepadMap {
    /// Fraction of full deflection read as 0 (`0 <= dead_zone < 1`); the
    /// rest is rescaled to 0..1 so there is no jump.
    pub dead_zone: f32,
    /// Cubic share of the response (`0` linear ..= `1` cubic).
    pub expo: f32,
    /// m/s at full horizontal deflection.
    pub v_max: f32,
    /// m/s at full vertical deflection.
    pub v_z_max: f32,
    /// rad/s at full yaw deflection.
    pub yaw_rate_max: f32,
    /// `None`: no deadman (always valid).
    pub deadman: Option<PadButton>,
    /// Body-frame forward velocity (x, FLU).
    pub forward: Channel,
    /// Body-frame leftward velocity (y, FLU).
    pub left: Channel,
    /// Upward velocity (z, FLU).
    pub up: Channel,
    /// Yaw rate, counter-clockwise positive.
    pub yaw: Channel,
    /// Where it came from (for the startup line).
    pub origin: String,
}

impl Default for GamepadMap {
    /// The Xbox 360 mapping of the module docs.
    fn default() -> Self {
        Self {
            dead_zone: 0.12,
            expo: 0.3,
            v_max: 2.0,
            v_z_max: 1.0,
            yaw_rate_max: 60f32.to_radians(),
            deadman: Some(PadButton::Lb),
            forward: Channel::Axis {
                axis: PadAxis::LeftY,
                invert: false,
            },
            left: Channel::Axis {
                axis: PadAxis::LeftX,
                invert: true,
            },
            up: Channel::Buttons {
                positive: Some(PadButton::Rt),
                negative: Some(PadButton::Lt),
            },
            yaw: Channel::Axis {
                axis: PadAxis::RightX,
                invert: true,
            },
            origin: "built-in Xbox 360 mapping".into(),
        }
    }
}

impl GamepadMap {
    fn shape(&self, raw: f32) -> f32 {
        apply_expo(apply_dead_zone(raw, self.dead_zone), self.expo)
    }

    /// The command for `input`: deadman released → [`PilotCommand::RELEASED`];
    /// held → the shaped channels, horizontal limited to `v_max` together.
    pub fn command(&self, input: &PadInput) -> PilotCommand {
        if let Some(b) = self.deadman {
            if input.button(b) < PRESSED {
                return PilotCommand::RELEASED;
            }
        }
        let mut h = Vec2::new(
            self.shape(self.forward.raw(input)),
            self.shape(self.left.raw(input)),
        );
        if h.length() > 1.0 {
            h = h.normalize();
        }
        let h = h * self.v_max;
        PilotCommand {
            v_in: Vec3::new(h.x, h.y, self.shape(self.up.raw(input)) * self.v_z_max),
            yaw_rate: self.shape(self.yaw.raw(input)) * self.yaw_rate_max,
            deadman: true,
        }
    }

    /// One line for the startup log.
    pub fn describe(&self) -> String {
        format!(
            "gamepad ({}): dead zone {}, expo {}, v_max {} m/s, v_z_max {} m/s, yaw {:.1} deg/s, \
             deadman {}",
            self.origin,
            self.dead_zone,
            self.expo,
            self.v_max,
            self.v_z_max,
            self.yaw_rate_max.to_degrees(),
            self.deadman
                .map(button_name)
                .unwrap_or("none (always held)")
        )
    }

    /// Reads and validates a mapping file.
    pub fn load(path: &Path) -> Result<Self, MapError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| MapError {
            file: file.clone(),
            field: "(file)".into(),
            rule: format!("cannot be read: {e}"),
        })?;
        Self::from_toml_str(&text, &file)
    }

    /// Parses and validates a mapping; errors name `file`, the field and
    /// the rule.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, MapError> {
        let err = |field: &str, rule: String| MapError {
            file: file.to_string(),
            field: field.to_string(),
            rule,
        };
        let raw: RawMap = toml::from_str(text).map_err(|e| {
            let field = match e.span() {
                Some(span) => {
                    let before = &text[..span.start.min(text.len())];
                    format!("line {}", before.matches('\n').count() + 1)
                }
                None => "toml".into(),
            };
            err(&field, e.message().trim().to_string())
        })?;
        let mut map = GamepadMap {
            origin: file.to_string(),
            ..GamepadMap::default()
        };
        let number = |name: &str, v: Option<f64>, lo: f64, hi: f64, hi_open: bool| match v {
            None => Ok(None),
            Some(v) if v.is_finite() && v >= lo && (v < hi || (!hi_open && v == hi)) => {
                Ok(Some(v as f32))
            }
            Some(v) => Err(err(
                name,
                format!(
                    "{v} must be >= {lo} and {} {hi}",
                    if hi_open { "<" } else { "<=" }
                ),
            )),
        };
        if let Some(v) = number("dead_zone", raw.dead_zone, 0.0, 1.0, true)? {
            map.dead_zone = v;
        }
        if let Some(v) = number("expo", raw.expo, 0.0, 1.0, false)? {
            map.expo = v;
        }
        if let Some(v) = number("v_max", raw.v_max, 0.0, 100.0, false)? {
            map.v_max = v;
        }
        if let Some(v) = number("v_z_max", raw.v_z_max, 0.0, 100.0, false)? {
            map.v_z_max = v;
        }
        if let Some(v) = number("yaw_rate_max_dps", raw.yaw_rate_max_dps, 0.0, 3600.0, false)? {
            map.yaw_rate_max = v.to_radians();
        }
        if let Some(d) = &raw.deadman {
            map.deadman = if d == "none" {
                None
            } else {
                Some(parse_button(d).map_err(|rule| err("deadman", rule))?)
            };
        }
        let axes = raw.axes.unwrap_or_default();
        for (name, slot, raw) in [
            ("axes.forward", &mut map.forward, axes.forward),
            ("axes.left", &mut map.left, axes.left),
            ("axes.up", &mut map.up, axes.up),
            ("axes.yaw", &mut map.yaw, axes.yaw),
        ] {
            if let Some(raw) = raw {
                *slot = raw.resolve().map_err(|(sub, rule)| {
                    err(
                        &if sub.is_empty() {
                            name.to_string()
                        } else {
                            format!("{name}.{sub}")
                        },
                        rule,
                    )
                })?;
            }
        }
        Ok(map)
    }
}

/// A mapping file refused: where, which field, which rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {field}: {rule}")]
pub struct MapError {
    /// The mapping file as given on the command line.
    pub file: String,
    /// The key, dotted for nested tables (`axes.forward`); `(file)` when
    /// the file itself cannot be read.
    pub field: String,
    /// The rule the value breaks.
    pub rule: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMap {
    dead_zone: Option<f64>,
    expo: Option<f64>,
    v_max: Option<f64>,
    v_z_max: Option<f64>,
    yaw_rate_max_dps: Option<f64>,
    deadman: Option<String>,
    axes: Option<RawAxes>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAxes {
    forward: Option<RawChannel>,
    left: Option<RawChannel>,
    up: Option<RawChannel>,
    yaw: Option<RawChannel>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChannel {
    axis: Option<String>,
    invert: Option<bool>,
    positive: Option<String>,
    negative: Option<String>,
}

impl RawChannel {
    fn resolve(self) -> Result<Channel, (&'static str, String)> {
        match (
            self.axis,
            self.positive.is_some() || self.negative.is_some(),
        ) {
            (Some(_), true) => Err((
                "",
                "give either `axis` (and `invert`) or `positive`/`negative` buttons, not both"
                    .into(),
            )),
            (Some(a), false) => Ok(Channel::Axis {
                axis: parse_axis(&a).map_err(|r| ("axis", r))?,
                invert: self.invert.unwrap_or(false),
            }),
            (None, true) => {
                if self.invert.is_some() {
                    return Err((
                        "invert",
                        "only for an `axis` (swap positive and negative instead)".into(),
                    ));
                }
                let b = |v: Option<String>, f: &'static str| {
                    v.map(|v| parse_button(&v).map_err(|r| (f, r))).transpose()
                };
                Ok(Channel::Buttons {
                    positive: b(self.positive, "positive")?,
                    negative: b(self.negative, "negative")?,
                })
            }
            (None, false) => Err((
                "",
                "needs `axis = NAME` or `positive`/`negative` = BUTTON".into(),
            )),
        }
    }
}

fn parse_axis(name: &str) -> Result<PadAxis, String> {
    PadAxis::NAMES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, a)| *a)
        .ok_or_else(|| {
            let names: Vec<&str> = PadAxis::NAMES.iter().map(|(n, _)| *n).collect();
            format!("`{name}` is not an axis (one of {})", names.join(", "))
        })
}

fn parse_button(name: &str) -> Result<PadButton, String> {
    PadButton::NAMES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .ok_or_else(|| {
            let names: Vec<&str> = PadButton::NAMES.iter().map(|(n, _)| *n).collect();
            format!("`{name}` is not a button (one of {})", names.join(", "))
        })
}

/// The file name of a button.
pub fn button_name(b: PadButton) -> &'static str {
    PadButton::NAMES
        .iter()
        .find(|(_, x)| *x == b)
        .map(|(n, _)| *n)
        .unwrap_or("?")
}

/// What the device side reports each tick.
#[derive(Debug, Clone, PartialEq)]
pub enum PadReading {
    /// No pad connected.
    Disconnected,
    /// A pad, its name and its raw values.
    Connected {
        /// The device's name, as the driver reports it (shared: a reader
        /// hands out the same name every tick without allocating it again).
        name: Rc<str>,
        /// Its raw axis and button values.
        input: PadInput,
    },
}

/// A gamepad source over some device reader (gilrs in the real build, a
/// fake in tests): publishes the mapping's command while a pad is
/// connected, and [`PilotCommand::RELEASED`] (`v_in = 0`, deadman released)
/// while none is, saying so once on stderr at each change.
pub struct GamepadSource<D: FnMut() -> PadReading> {
    map: GamepadMap,
    device: D,
    connected: Option<Rc<str>>,
    told: bool,
    last: PilotCommand,
}

impl<D: FnMut() -> PadReading> GamepadSource<D> {
    /// A source with `map` reading `device` once per tick.
    pub fn new(map: GamepadMap, device: D) -> Self {
        Self {
            map,
            device,
            connected: None,
            told: false,
            last: PilotCommand::RELEASED,
        }
    }

    /// The connected pad's name, if any (after the last poll).
    pub fn connected(&self) -> Option<&str> {
        self.connected.as_deref()
    }
}

impl<D: FnMut() -> PadReading> CommandSource for GamepadSource<D> {
    fn name(&self) -> &'static str {
        "gamepad"
    }

    fn describe(&self) -> String {
        self.map.describe()
    }

    fn command(&mut self, _t: Duration) -> Option<PilotCommand> {
        let reading = (self.device)();
        let (name, command) = match reading {
            PadReading::Disconnected => (None, PilotCommand::RELEASED),
            PadReading::Connected { name, input } => (Some(name), self.map.command(&input)),
        };
        if name != self.connected || !self.told {
            self.told = true;
            match &name {
                Some(n) => tracing::info!("gamepad connected: {n}"),
                None => tracing::warn!(
                    "no gamepad connected: publishing v_in = 0 with the deadman released until \
                     one appears (plug one in; on Linux the user needs read access to \
                     /dev/input/event*)"
                ),
            }
            self.connected = name;
        }
        self.last = command;
        Some(command)
    }

    fn status(&self) -> String {
        match &self.connected {
            Some(n) => format!(
                "gamepad {n} | deadman {}",
                if self.last.deadman {
                    "held"
                } else {
                    "released"
                }
            ),
            None => "no gamepad connected".into(),
        }
    }
}

/// Opens the gamepad source on the real device.
#[cfg(feature = "gamepad")]
pub fn open_source(map: GamepadMap) -> Result<Box<dyn CommandSource>, String> {
    Ok(Box::new(GamepadSource::new(map, device::open()?)))
}

/// Without the `gamepad` feature there is no device support.
#[cfg(not(feature = "gamepad"))]
pub fn open_source(_map: GamepadMap) -> Result<Box<dyn CommandSource>, String> {
    Err(
        "this build has no gamepad support: rebuild with the `gamepad` feature \
         (`cargo build -p sepf-operator --features gamepad`, or for the `sepf` binary \
         `--features sepf-operator/gamepad`; it needs `apt-get install libudev-dev pkg-config`)"
            .into(),
    )
}

#[cfg(feature = "gamepad")]
mod device {
    use std::rc::Rc;

    use super::{PadAxis, PadButton, PadInput, PadReading};
    use gilrs::{Axis, Button, Gilrs};

    fn axis(a: PadAxis) -> Axis {
        match a {
            PadAxis::LeftX => Axis::LeftStickX,
            PadAxis::LeftY => Axis::LeftStickY,
            PadAxis::RightX => Axis::RightStickX,
            PadAxis::RightY => Axis::RightStickY,
            PadAxis::LeftZ => Axis::LeftZ,
            PadAxis::RightZ => Axis::RightZ,
            PadAxis::DpadX => Axis::DPadX,
            PadAxis::DpadY => Axis::DPadY,
        }
    }

    fn button(b: PadButton) -> Button {
        match b {
            PadButton::A => Button::South,
            PadButton::B => Button::East,
            PadButton::X => Button::West,
            PadButton::Y => Button::North,
            PadButton::Lb => Button::LeftTrigger,
            PadButton::Rb => Button::RightTrigger,
            PadButton::Lt => Button::LeftTrigger2,
            PadButton::Rt => Button::RightTrigger2,
            PadButton::Back => Button::Select,
            PadButton::Start => Button::Start,
            PadButton::Guide => Button::Mode,
            PadButton::LeftStick => Button::LeftThumb,
            PadButton::RightStick => Button::RightThumb,
            PadButton::DpadUp => Button::DPadUp,
            PadButton::DpadDown => Button::DPadDown,
            PadButton::DpadLeft => Button::DPadLeft,
            PadButton::DpadRight => Button::DPadRight,
        }
    }

    /// A reader over gilrs: drains its events (non-blocking) and reads the
    /// first connected pad's state.
    pub fn open() -> Result<impl FnMut() -> PadReading, String> {
        let mut gilrs = match Gilrs::new() {
            Ok(g) => g,
            Err(gilrs::Error::NotImplemented(g)) => {
                tracing::warn!("gamepad: no gamepad backend on this platform: no pad will appear");
                g
            }
            Err(e) => return Err(format!("cannot open the gamepad subsystem: {e}")),
        };
        // The last pad's name, allocated again only when it changes.
        let mut name: Rc<str> = Rc::from("");
        Ok(move || {
            while gilrs.next_event().is_some() {}
            let Some((_, pad)) = gilrs.gamepads().find(|(_, g)| g.is_connected()) else {
                return PadReading::Disconnected;
            };
            if *name != *pad.name() {
                name = Rc::from(pad.name());
            }
            let mut input = PadInput::default();
            for (_, a) in PadAxis::NAMES {
                input.axes[a.index()] = pad.value(axis(a));
            }
            for (_, b) in PadButton::NAMES {
                input.buttons[b.index()] = pad.button_data(button(b)).map_or(0.0, |d| d.value());
            }
            PadReading::Connected {
                name: Rc::clone(&name),
                input,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn held() -> PadInput {
        PadInput::default().with_button(PadButton::Lb, 1.0)
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).length() < 1e-5
    }

    #[test]
    fn dead_zone_and_expo_are_continuous_and_keep_the_ends() {
        assert_eq!(apply_dead_zone(0.1, 0.12), 0.0);
        assert_eq!(apply_dead_zone(-0.12, 0.12), 0.0);
        assert!(apply_dead_zone(0.1201, 0.12) < 1e-3);
        assert_eq!(apply_dead_zone(1.0, 0.12), 1.0);
        assert_eq!(apply_dead_zone(-1.0, 0.12), -1.0);
        assert!((apply_dead_zone(0.56, 0.12) - 0.5).abs() < 1e-6);
        assert_eq!(apply_expo(1.0, 0.3), 1.0);
        assert_eq!(apply_expo(-1.0, 0.3), -1.0);
        assert!((apply_expo(0.5, 0.3) - (0.35 + 0.0375)).abs() < 1e-6);
        assert_eq!(apply_expo(0.5, 0.0), 0.5);
        // Monotonic.
        let mut prev = -2.0;
        for i in -100..=100 {
            let v = apply_expo(apply_dead_zone(i as f32 / 100.0, 0.12), 0.3);
            assert!(v >= prev, "{i}");
            prev = v;
        }
    }

    #[test]
    fn xbox_default_mapping() {
        let m = GamepadMap::default();
        // Deadman released: whatever the sticks say.
        let c = m.command(&PadInput::default().with_axis(PadAxis::LeftY, 1.0));
        assert_eq!(c, PilotCommand::RELEASED);
        // Centred (inside the dead zone) with the deadman: hover, valid.
        let c = m.command(&held().with_axis(PadAxis::LeftX, 0.05));
        assert_eq!((c.v_in, c.yaw_rate, c.deadman), (Vec3::ZERO, 0.0, true));
        // Left stick up: forward at v_max.
        let c = m.command(&held().with_axis(PadAxis::LeftY, 1.0));
        assert!(close(c.v_in, Vec3::new(2.0, 0.0, 0.0)), "{c:?}");
        // Left stick left (x = -1): +y (left).
        let c = m.command(&held().with_axis(PadAxis::LeftX, -1.0));
        assert!(close(c.v_in, Vec3::new(0.0, 2.0, 0.0)), "{c:?}");
        // The corner is limited to v_max.
        let c = m.command(
            &held()
                .with_axis(PadAxis::LeftX, 1.0)
                .with_axis(PadAxis::LeftY, 1.0),
        );
        assert!((c.v_in.length() - 2.0).abs() < 1e-5, "{c:?}");
        assert!(c.v_in.x > 0.0 && c.v_in.y < 0.0);
        // Triggers: up minus down.
        let c = m.command(&held().with_button(PadButton::Rt, 1.0));
        assert!(close(c.v_in, Vec3::new(0.0, 0.0, 1.0)), "{c:?}");
        let c = m.command(
            &held()
                .with_button(PadButton::Rt, 1.0)
                .with_button(PadButton::Lt, 1.0),
        );
        assert_eq!(c.v_in, Vec3::ZERO);
        let c = m.command(&held().with_button(PadButton::Lt, 1.0));
        assert!(close(c.v_in, Vec3::new(0.0, 0.0, -1.0)), "{c:?}");
        // Right stick right: clockwise (negative yaw rate).
        let c = m.command(&held().with_axis(PadAxis::RightX, 1.0));
        assert!((c.yaw_rate + 60f32.to_radians()).abs() < 1e-6, "{c:?}");
        // Half deflection: dead zone then expo.
        let c = m.command(&held().with_axis(PadAxis::LeftY, 0.56));
        assert!(
            (c.v_in.x - 2.0 * apply_expo(0.5, 0.3)).abs() < 1e-5,
            "{c:?}"
        );
        // Garbage from a device is neutral, over-range is clamped.
        let c = m.command(
            &held()
                .with_axis(PadAxis::LeftY, f32::NAN)
                .with_axis(PadAxis::RightX, -7.0),
        );
        assert_eq!(c.v_in, Vec3::ZERO);
        assert!((c.yaw_rate - 60f32.to_radians()).abs() < 1e-6);
        // A half-pressed deadman does not count.
        let c = m.command(
            &PadInput::default()
                .with_button(PadButton::Lb, 0.4)
                .with_axis(PadAxis::LeftY, 1.0),
        );
        assert_eq!(c, PilotCommand::RELEASED);
    }

    #[test]
    fn a_file_maps_right_stick_y_to_up_and_a_to_the_deadman() {
        let m = GamepadMap::from_toml_str(
            r#"
dead_zone = 0.0
expo = 0.0
v_max = 1.0
v_z_max = 0.5
yaw_rate_max_dps = 90.0
deadman = "a"
[axes]
up = { axis = "right_y" }
yaw = { axis = "right_x" }
"#,
            "pad.toml",
        )
        .unwrap();
        assert_eq!(m.deadman, Some(PadButton::A));
        let input = PadInput::default()
            .with_button(PadButton::A, 1.0)
            .with_axis(PadAxis::RightY, -0.5)
            .with_axis(PadAxis::RightX, 0.5)
            .with_axis(PadAxis::LeftY, 0.25);
        let c = m.command(&input);
        assert!(close(c.v_in, Vec3::new(0.25, 0.0, -0.25)), "{c:?}");
        assert!((c.yaw_rate - 45f32.to_radians()).abs() < 1e-6);
        // No deadman at all.
        let m = GamepadMap::from_toml_str("deadman = \"none\"", "p.toml").unwrap();
        assert!(m.command(&PadInput::default()).deadman);
    }

    #[test]
    fn bad_files_name_file_field_and_rule() {
        let cases = [
            ("dead_zone = 1.0", "dead_zone", "< 1"),
            ("expo = -0.1", "expo", ">= 0"),
            ("deadman = \"lbb\"", "deadman", "not a button"),
            (
                "[axes]\nup = { axis = \"middle\" }",
                "axes.up.axis",
                "not an axis",
            ),
            (
                "[axes]\nup = { axis = \"right_y\", positive = \"rt\" }",
                "axes.up",
                "not both",
            ),
            ("[axes]\nyaw = {}", "axes.yaw", "needs"),
            (
                "[axes]\nup = { positive = \"rt\", invert = true }",
                "axes.up.invert",
                "only for",
            ),
            (
                "[axes]\nup = { negative = \"zz\" }",
                "axes.up.negative",
                "not a button",
            ),
            ("speed = 3", "line 1", "unknown field"),
            ("v_max = \"fast\"", "line 1", "invalid type"),
        ];
        for (text, field, rule) in cases {
            let e = GamepadMap::from_toml_str(text, "pad.toml").unwrap_err();
            assert_eq!(e.file, "pad.toml", "{text}");
            assert_eq!(e.field, field, "{text}: {e}");
            assert!(e.rule.contains(rule), "{text}: {e}");
        }
        let e = GamepadMap::load(Path::new("/nonexistent/pad.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/pad.toml"), "{e}");
    }

    #[test]
    fn the_source_publishes_released_until_a_pad_appears() {
        let mut readings = vec![
            PadReading::Disconnected,
            PadReading::Disconnected,
            PadReading::Connected {
                name: "Xbox 360 Controller".into(),
                input: held().with_axis(PadAxis::LeftY, 1.0),
            },
            PadReading::Disconnected,
        ]
        .into_iter();
        let mut src = GamepadSource::new(GamepadMap::default(), move || {
            readings.next().unwrap_or(PadReading::Disconnected)
        });
        let t = Duration::ZERO;
        assert_eq!(src.command(t), Some(PilotCommand::RELEASED));
        assert_eq!(src.status(), "no gamepad connected");
        assert_eq!(src.command(t), Some(PilotCommand::RELEASED));
        let c = src.command(t).unwrap();
        assert!(c.deadman && close(c.v_in, Vec3::new(2.0, 0.0, 0.0)));
        assert_eq!(src.connected(), Some("Xbox 360 Controller"));
        // Unplugged mid-flight: released at once.
        assert_eq!(src.command(t), Some(PilotCommand::RELEASED));
        assert_eq!(src.connected(), None);
    }

    #[test]
    fn every_name_round_trips() {
        for (n, b) in PadButton::NAMES {
            assert_eq!(parse_button(n), Ok(b));
            assert_eq!(button_name(b), n);
            assert_eq!(PadButton::NAMES[b.index()].1, b);
        }
        for (n, a) in PadAxis::NAMES {
            assert_eq!(parse_axis(n), Ok(a));
            assert_eq!(PadAxis::NAMES[a.index()].1, a);
        }
    }
}
