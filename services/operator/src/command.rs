//! What every pilot input source gives and how the operator's loop polls
//! it: [`PilotCommand`] and the [`CommandSource`] trait. The sources
//! (`source`, `keyboard`, `gamepad`) build on it.

use core::time::Duration;

use glam::Vec3;

/// What the pilot asks for at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PilotCommand {
    /// Commanded velocity, body FLU (x forward, y left, z up), m/s.
    pub v_in: Vec3,
    /// Commanded yaw rate about body z, rad/s, counter-clockwise positive.
    pub yaw_rate: f32,
    /// The deadman is held: the command is valid. Released, the filter
    /// treats the command as `v_in = 0` whatever it says.
    pub deadman: bool,
}

impl PilotCommand {
    /// Hands off: zero velocity and yaw rate, deadman released.
    pub const RELEASED: PilotCommand = PilotCommand {
        v_in: Vec3::ZERO,
        yaw_rate: 0.0,
        deadman: false,
    };
}

/// A source of pilot input, polled by the operator's loop at its fixed
/// rate. Implementations must not block (the loop must stay in its
/// `WaitSet` so SIGINT/SIGTERM end the process cleanly): read what the
/// device has and return.
pub trait CommandSource {
    /// Short name for logs and stats, e.g. `script`.
    fn name(&self) -> &'static str;

    /// One line describing the source's configuration (startup log).
    fn describe(&self) -> String;

    /// Reads what the device has (called before [`Self::command`] on every
    /// tick, `t` as there), without blocking. `Quit`: the pilot asked to
    /// leave (the operator stops as on SIGTERM). `Err`: the device failed.
    fn poll_input(&mut self, _t: Duration) -> Result<InputFlow, InputError> {
        Ok(InputFlow::Continue)
    }

    /// The pilot's input `t` after the operator became ready. `None`: no
    /// input at this instant; nothing is published and the filter's command
    /// timeout takes over.
    fn command(&mut self, t: Duration) -> Option<PilotCommand>;

    /// One short line about the source's live state, for the live view
    /// (e.g. the speed step and the keys held); empty by default.
    fn status(&self) -> String {
        String::new()
    }
}

/// Why a source's device failed while the operator ran (the operator
/// stops, exit 1).
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// Reading the terminal's key events failed.
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
}

/// What the pilot wants after [`CommandSource::poll_input`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputFlow {
    /// Keep going.
    Continue,
    /// Leave (Esc, Ctrl-C in the terminal).
    Quit,
}
