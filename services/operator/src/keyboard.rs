//! Keyboard teleop: the key map, the "held" logic for terminals that only
//! send key repeats (no key-up), and the [`KeyboardSource`].
//!
//! A plain terminal reports a key once when pressed and then, after the
//! keyboard's initial repeat delay (typically 250-660 ms), again at its repeat
//! rate (typically 25-33 Hz); it never reports the release. So a key counts
//! as **held** while its events keep coming: until `hold` after its first
//! event (covers the initial repeat delay), then until `repeat_hold` after
//! each later one (covers a repeat interval plus SSH jitter). A tap therefore
//! moves the vehicle for at most `hold`; letting go of a held key stops it
//! within `repeat_hold`. Terminals that speak the kitty keyboard protocol
//! (kitty, foot, WezTerm, ghostty, recent Alacritty) report real releases;
//! the source asks for them and then releases at once.
//!
//! No key held: the source publishes [`PilotCommand::RELEASED`] (`v_in = 0`,
//! deadman released). Any motion or yaw key held: the deadman is held.

use core::time::Duration;

use glam::{Vec2, Vec3};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

use crate::command::{CommandSource, InputError, InputFlow, PilotCommand};

/// One motion key's meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Motion {
    /// +x (body forward).
    Forward,
    /// -x.
    Back,
    /// +y (body left).
    Left,
    /// -y.
    Right,
    /// +z.
    Up,
    /// -z.
    Down,
    /// Counter-clockwise seen from above (positive yaw rate).
    YawLeft,
    /// Clockwise.
    YawRight,
}

impl Motion {
    /// Every motion, in display order.
    pub const ALL: [Motion; 8] = [
        Motion::Forward,
        Motion::Back,
        Motion::Left,
        Motion::Right,
        Motion::Up,
        Motion::Down,
        Motion::YawLeft,
        Motion::YawRight,
    ];

    /// The main key, for the status line.
    pub fn key_label(self) -> &'static str {
        match self {
            Motion::Forward => "W",
            Motion::Back => "S",
            Motion::Left => "A",
            Motion::Right => "D",
            Motion::Up => "R",
            Motion::Down => "F",
            Motion::YawLeft => "Q",
            Motion::YawRight => "E",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// What a key does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyAction {
    /// A motion key (held while its events keep coming).
    Move(Motion),
    /// Speed one step up.
    Faster,
    /// Speed one step down.
    Slower,
    /// Release every key now (Space).
    Stop,
    /// Leave the teleop (Esc, Ctrl-C).
    Quit,
}

/// The key map (case-insensitive letters):
///
/// | key | action |
/// |---|---|
/// | W / ↑ | forward |
/// | S / ↓ | back |
/// | A / ← | left |
/// | D / → | right |
/// | R / PageUp | up |
/// | F / PageDown | down |
/// | Q | yaw left (counter-clockwise) |
/// | E | yaw right (clockwise) |
/// | + / = | speed +0.25 m/s |
/// | - / _ | speed -0.25 m/s |
/// | Space | stop (release all keys now) |
/// | Esc / Ctrl-C | quit |
pub fn key_action(key: &KeyEvent) -> Option<KeyAction> {
    if key.modifiers.contains(KeyModifiers::CONTROL) {
        return match key.code {
            KeyCode::Char('c') | KeyCode::Char('C') => Some(KeyAction::Quit),
            _ => None,
        };
    }
    Some(match key.code {
        KeyCode::Esc => KeyAction::Quit,
        KeyCode::Up => KeyAction::Move(Motion::Forward),
        KeyCode::Down => KeyAction::Move(Motion::Back),
        KeyCode::Left => KeyAction::Move(Motion::Left),
        KeyCode::Right => KeyAction::Move(Motion::Right),
        KeyCode::PageUp => KeyAction::Move(Motion::Up),
        KeyCode::PageDown => KeyAction::Move(Motion::Down),
        KeyCode::Char(c) => match c.to_ascii_lowercase() {
            'w' => KeyAction::Move(Motion::Forward),
            's' => KeyAction::Move(Motion::Back),
            'a' => KeyAction::Move(Motion::Left),
            'd' => KeyAction::Move(Motion::Right),
            'r' => KeyAction::Move(Motion::Up),
            'f' => KeyAction::Move(Motion::Down),
            'q' => KeyAction::Move(Motion::YawLeft),
            'e' => KeyAction::Move(Motion::YawRight),
            '+' | '=' => KeyAction::Faster,
            '-' | '_' => KeyAction::Slower,
            ' ' => KeyAction::Stop,
            _ => return None,
        },
        _ => return None,
    })
}

/// The keyboard source's settings (`--v-max`, `--speed`, `--yaw-rate-dps`,
/// `--key-hold-ms`, `--key-repeat-ms`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyboardOptions {
    /// Largest speed the steps reach, m/s.
    pub v_max: f32,
    /// Starting speed, m/s (0 < speed <= v_max).
    pub speed: f32,
    /// Yaw rate while Q or E is held, rad/s.
    pub yaw_rate: f32,
    /// A newly pressed key is held this long without another event.
    pub hold: Duration,
    /// Once it repeats, it is held this long after each event.
    pub repeat_hold: Duration,
}

/// How long a new key is held, at least, on a terminal that reports
/// releases (its release usually ends the hold much earlier).
pub const RELEASE_HOLD: Duration = Duration::from_millis(1000);

/// Speed step of `+` / `-`, m/s.
pub const SPEED_STEP: f32 = 0.25;

impl Default for KeyboardOptions {
    fn default() -> Self {
        Self {
            v_max: 2.0,
            speed: 1.0,
            yaw_rate: 45f32.to_radians(),
            hold: Duration::from_millis(450),
            repeat_hold: Duration::from_millis(150),
        }
    }
}

impl KeyboardOptions {
    /// Checks the settings; the error names the option and the rule.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.v_max.is_finite() && self.v_max >= SPEED_STEP) {
            return Err(format!(
                "--v-max {}: must be finite and >= 0.25",
                self.v_max
            ));
        }
        if !(self.speed.is_finite() && self.speed > 0.0 && self.speed <= self.v_max) {
            return Err(format!(
                "--speed {}: must be > 0 and <= --v-max ({})",
                self.speed, self.v_max
            ));
        }
        if !(self.yaw_rate.is_finite() && self.yaw_rate >= 0.0) {
            return Err("--yaw-rate-dps: must be finite and >= 0".into());
        }
        if self.repeat_hold.is_zero() || self.hold < self.repeat_hold {
            return Err(format!(
                "--key-hold-ms {} / --key-repeat-ms {}: need 0 < repeat <= hold",
                self.hold.as_millis(),
                self.repeat_hold.as_millis()
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct KeyTrack {
    /// Time of the last event of this key (press or repeat).
    last: Option<Duration>,
    /// Events since it was pressed.
    repeats: u32,
}

/// The pure keyboard state: which keys are held at `t`, the speed step, and
/// the command that follows. Time is the operator's clock (since ready).
#[derive(Debug, Clone, PartialEq)]
pub struct KeyboardState {
    options: KeyboardOptions,
    speed: f32,
    keys: [KeyTrack; 8],
    /// The terminal reports releases (kitty protocol).
    releases: bool,
}

impl KeyboardState {
    /// No key held, speed at `options.speed`.
    pub fn new(options: KeyboardOptions) -> Self {
        Self {
            speed: options.speed,
            options,
            keys: [KeyTrack::default(); 8],
            releases: false,
        }
    }

    /// The terminal reports key releases (set by the first release seen):
    /// a new key is then held for at least [`RELEASE_HOLD`] (any initial
    /// repeat delay) unless its release comes first; repeats as before.
    pub fn set_reports_releases(&mut self, releases: bool) {
        self.releases = releases;
    }

    /// The current speed step, m/s.
    pub fn speed(&self) -> f32 {
        self.speed
    }

    /// The settings.
    pub fn options(&self) -> &KeyboardOptions {
        &self.options
    }

    /// Whether `m` counts as held at `t`.
    pub fn is_held(&self, m: Motion, t: Duration) -> bool {
        let k = &self.keys[m.index()];
        let Some(last) = k.last else { return false };
        let window = if k.repeats == 0 {
            if self.releases {
                self.options.hold.max(RELEASE_HOLD)
            } else {
                self.options.hold
            }
        } else {
            self.options.repeat_hold
        };
        t.saturating_sub(last) <= window
    }

    /// The motions held at `t`.
    pub fn held(&self, t: Duration) -> Vec<Motion> {
        Motion::ALL
            .into_iter()
            .filter(|m| self.is_held(*m, t))
            .collect()
    }

    /// A key event at `t` (press, repeat or release). Returns the action,
    /// if the key has one.
    pub fn on_key(&mut self, key: &KeyEvent, t: Duration) -> Option<KeyAction> {
        let action = key_action(key)?;
        let kind = key.kind;
        match action {
            KeyAction::Move(m) => {
                if kind == KeyEventKind::Release {
                    self.releases = true;
                    self.keys[m.index()] = KeyTrack::default();
                } else if self.is_held(m, t) {
                    let k = &mut self.keys[m.index()];
                    k.last = Some(t);
                    k.repeats = k.repeats.saturating_add(1);
                } else {
                    self.keys[m.index()] = KeyTrack {
                        last: Some(t),
                        repeats: 0,
                    };
                }
            }
            _ if kind == KeyEventKind::Release => {}
            KeyAction::Faster => {
                self.speed = (self.speed + SPEED_STEP).min(self.options.v_max);
            }
            KeyAction::Slower => {
                self.speed = (self.speed - SPEED_STEP).max(SPEED_STEP.min(self.options.v_max));
            }
            KeyAction::Stop => self.keys = [KeyTrack::default(); 8],
            KeyAction::Quit => {}
        }
        Some(action)
    }

    /// The command at `t`: the held keys' directions at the current speed
    /// (horizontal direction normalised, so a diagonal is as fast as a
    /// straight line), yaw at the yaw rate; nothing held →
    /// [`PilotCommand::RELEASED`].
    pub fn command(&self, t: Duration) -> PilotCommand {
        let h = |m| if self.is_held(m, t) { 1.0f32 } else { 0.0 };
        let any = Motion::ALL.into_iter().any(|m| self.is_held(m, t));
        if !any {
            return PilotCommand::RELEASED;
        }
        let horizontal = Vec2::new(
            h(Motion::Forward) - h(Motion::Back),
            h(Motion::Left) - h(Motion::Right),
        )
        .normalize_or_zero()
            * self.speed;
        let vz = (h(Motion::Up) - h(Motion::Down)) * self.speed;
        PilotCommand {
            v_in: Vec3::new(horizontal.x, horizontal.y, vz),
            yaw_rate: (h(Motion::YawLeft) - h(Motion::YawRight)) * self.options.yaw_rate,
            deadman: true,
        }
    }
}

/// Reads the terminal's key events (non-blocking, `event::poll(ZERO)`) and
/// turns them into commands. Build it only with a terminal on stdin/stdout
/// (the service checks and sets the terminal up).
#[derive(Debug)]
pub struct KeyboardSource {
    state: KeyboardState,
    last_t: Duration,
    events: u64,
}

impl KeyboardSource {
    /// A source with `options` (already validated).
    pub fn new(options: KeyboardOptions) -> Self {
        Self {
            state: KeyboardState::new(options),
            last_t: Duration::ZERO,
            events: 0,
        }
    }

    /// The pure state (for the view).
    pub fn state(&self) -> &KeyboardState {
        &self.state
    }

    /// Key events read so far.
    pub fn events(&self) -> u64 {
        self.events
    }
}

impl CommandSource for KeyboardSource {
    fn name(&self) -> &'static str {
        "keyboard"
    }

    fn describe(&self) -> String {
        let o = self.state.options();
        format!(
            "keyboard: speed {:.2} m/s (steps of {SPEED_STEP}, up to {:.2}), yaw {:.1} deg/s, \
             key hold {} ms, then {} ms per repeat",
            o.speed,
            o.v_max,
            o.yaw_rate.to_degrees(),
            o.hold.as_millis(),
            o.repeat_hold.as_millis()
        )
    }

    fn poll_input(&mut self, t: Duration) -> Result<InputFlow, InputError> {
        use ratatui::crossterm::event::{self, Event};
        self.last_t = t;
        let mut flow = InputFlow::Continue;
        while event::poll(Duration::ZERO)? {
            // Resizes and the rest are picked up by the next draw.
            if let Event::Key(key) = event::read()? {
                self.events += 1;
                if self.state.on_key(&key, t) == Some(KeyAction::Quit) {
                    flow = InputFlow::Quit;
                }
            }
        }
        Ok(flow)
    }

    fn command(&mut self, t: Duration) -> Option<PilotCommand> {
        Some(self.state.command(t))
    }

    fn status(&self) -> String {
        let held: Vec<&str> = self
            .state
            .held(self.last_t)
            .into_iter()
            .map(Motion::key_label)
            .collect();
        format!(
            "speed {:.2} m/s | keys {}",
            self.state.speed(),
            if held.is_empty() {
                "-".to_string()
            } else {
                held.join(" ")
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    fn ch(c: char) -> KeyEvent {
        key(KeyCode::Char(c))
    }

    fn state() -> KeyboardState {
        KeyboardState::new(KeyboardOptions::default())
    }

    #[test]
    fn key_map() {
        for (k, m) in [
            (ch('w'), Motion::Forward),
            (ch('W'), Motion::Forward),
            (key(KeyCode::Up), Motion::Forward),
            (ch('s'), Motion::Back),
            (key(KeyCode::Down), Motion::Back),
            (ch('a'), Motion::Left),
            (key(KeyCode::Left), Motion::Left),
            (ch('d'), Motion::Right),
            (key(KeyCode::Right), Motion::Right),
            (ch('r'), Motion::Up),
            (key(KeyCode::PageUp), Motion::Up),
            (ch('f'), Motion::Down),
            (key(KeyCode::PageDown), Motion::Down),
            (ch('q'), Motion::YawLeft),
            (ch('e'), Motion::YawRight),
        ] {
            assert_eq!(key_action(&k), Some(KeyAction::Move(m)), "{k:?}");
        }
        assert_eq!(key_action(&ch('+')), Some(KeyAction::Faster));
        assert_eq!(key_action(&ch('=')), Some(KeyAction::Faster));
        assert_eq!(key_action(&ch('-')), Some(KeyAction::Slower));
        assert_eq!(key_action(&ch(' ')), Some(KeyAction::Stop));
        assert_eq!(key_action(&key(KeyCode::Esc)), Some(KeyAction::Quit));
        let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
        assert_eq!(key_action(&ctrl_c), Some(KeyAction::Quit));
        let ctrl_w = KeyEvent::new(KeyCode::Char('w'), KeyModifiers::CONTROL);
        assert_eq!(key_action(&ctrl_w), None);
        assert_eq!(key_action(&ch('x')), None);
    }

    #[test]
    fn a_press_holds_for_the_initial_window_then_repeats_keep_it() {
        let mut s = state();
        assert_eq!(s.command(ms(0)), PilotCommand::RELEASED);
        s.on_key(&ch('w'), ms(1000));
        assert_eq!(s.command(ms(1000)).v_in, Vec3::new(1.0, 0.0, 0.0));
        assert!(s.command(ms(1000)).deadman);
        // The initial repeat delay is covered...
        assert!(s.is_held(Motion::Forward, ms(1450)));
        // ...a tap ends after it.
        assert_eq!(s.command(ms(1451)), PilotCommand::RELEASED);

        // Press, first repeat after 400 ms, then every 33 ms.
        s.on_key(&ch('w'), ms(2000));
        let mut t = 2400;
        while t < 3000 {
            s.on_key(&ch('w'), ms(t));
            assert!(s.command(ms(t + 30)).deadman, "t = {t}");
            t += 33;
        }
        let last = t - 33;
        // Let go: released within the repeat window, well inside the
        // filter's 0.5 s command timeout.
        assert!(s.is_held(Motion::Forward, ms(last + 150)));
        assert_eq!(s.command(ms(last + 151)), PilotCommand::RELEASED);
    }

    #[test]
    fn real_releases_end_the_hold_at_once() {
        let mut s = state();
        s.set_reports_releases(true);
        s.on_key(&ch('d'), ms(0));
        assert_eq!(s.command(ms(10)).v_in, Vec3::new(0.0, -1.0, 0.0));
        let mut up = ch('d');
        up.kind = KeyEventKind::Release;
        s.on_key(&up, ms(20));
        assert_eq!(s.command(ms(21)), PilotCommand::RELEASED);
        // A release seen: a new press survives a long initial repeat delay.
        let mut s = state();
        s.on_key(&up, ms(0));
        s.on_key(&ch('d'), ms(100));
        assert!(s.command(ms(1000)).deadman);
        s.on_key(&up, ms(1001));
        assert_eq!(s.command(ms(1001)), PilotCommand::RELEASED);
    }

    #[test]
    fn combinations_speed_steps_and_stop() {
        let mut s = state();
        s.on_key(&ch('w'), ms(0));
        s.on_key(&ch('a'), ms(0));
        s.on_key(&ch('r'), ms(0));
        s.on_key(&ch('q'), ms(0));
        let c = s.command(ms(1));
        let d = core::f32::consts::FRAC_1_SQRT_2;
        assert!((c.v_in - Vec3::new(d, d, 1.0)).length() < 1e-6, "{c:?}");
        assert!((c.yaw_rate - 45f32.to_radians()).abs() < 1e-6);
        // Opposite keys cancel, the deadman stays held.
        s.on_key(&ch('s'), ms(1));
        s.on_key(&ch('d'), ms(1));
        s.on_key(&ch('f'), ms(1));
        s.on_key(&ch('e'), ms(1));
        let c = s.command(ms(2));
        assert_eq!((c.v_in, c.yaw_rate, c.deadman), (Vec3::ZERO, 0.0, true));
        s.on_key(&ch(' '), ms(3));
        assert_eq!(s.command(ms(4)), PilotCommand::RELEASED);

        for _ in 0..10 {
            s.on_key(&ch('+'), ms(5));
        }
        assert_eq!(s.speed(), 2.0);
        for _ in 0..3 {
            s.on_key(&ch('-'), ms(5));
        }
        assert_eq!(s.speed(), 1.25);
        for _ in 0..10 {
            s.on_key(&ch('-'), ms(5));
        }
        assert_eq!(s.speed(), 0.25);
        s.on_key(&key(KeyCode::Down), ms(6));
        assert_eq!(s.command(ms(6)).v_in, Vec3::new(-0.25, 0.0, 0.0));
    }

    #[test]
    fn options_are_checked() {
        assert!(KeyboardOptions::default().validate().is_ok());
        let bad = [
            KeyboardOptions {
                speed: 3.0,
                ..Default::default()
            },
            KeyboardOptions {
                v_max: f32::NAN,
                ..Default::default()
            },
            KeyboardOptions {
                hold: ms(100),
                repeat_hold: ms(200),
                ..Default::default()
            },
        ];
        for o in bad {
            assert!(o.validate().is_err(), "{o:?}");
        }
    }
}
