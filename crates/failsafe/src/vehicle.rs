//! The vehicle side's fail-safe rule, without IPC: hold the latest valid
//! reference (zero-order hold) while it is fresh; before the first one and
//! once it is older than the timeout, command `v_ref = 0`, yaw rate 0 (brake
//! to rest and hover). The dynamics service applies it to what arrives on
//! `filter/reference`; the lockstep simulator to the references its filter
//! steps produce.
//!
//! Freshness is by *receive* time (the holder's own clock), not by the
//! publisher's stamp, so a peer whose stamps are off cannot keep a
//! reference alive.

use std::time::Duration;

use glam::Vec3;
use sepf_msgs::{is_stale, VelocityReference};
use serde::Serialize;

/// What the vehicle is asked to do (for one dynamics step).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Command {
    /// Velocity reference in the heading frame (FLU, yaw only), m/s. It is
    /// rotated into the world by the vehicle's *current* yaw, as a flight
    /// controller applies a body-frame command.
    pub v_ref: Vec3,
    /// Yaw rate, rad/s (positive = turning left).
    pub yaw_rate: f32,
}

/// What the vehicle is being told to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputState {
    /// No reference received yet: braking.
    NoReference,
    /// The latest reference is fresh and applied.
    Fresh,
    /// The latest reference is older than the timeout: braking.
    Stale,
}

impl InputState {
    /// Whether the vehicle is braking because of this state.
    pub const fn is_braking(self) -> bool {
        !matches!(self, Self::Fresh)
    }
}

/// The latest valid reference received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldReference {
    /// Its `seq`.
    pub seq: u64,
    /// When it was received, monotonic ns.
    pub received_ns: u64,
    /// Velocity reference, heading frame FLU, m/s.
    pub v_ref: Vec3,
    /// Yaw rate, rad/s.
    pub yaw_rate: f32,
    /// The filter's raw `status`.
    pub status: u32,
}

/// What a reference did when offered to [`ReferenceHold::offer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceOutcome {
    /// Held; applied from the next [`ReferenceHold::command_at`] on.
    Accepted,
    /// Refused: `v_ref` or the yaw rate is not finite. The previous reference
    /// stays (and ages out normally).
    NonFinite,
}

/// The latest valid reference, its timeout, and the input state the last
/// [`ReferenceHold::command_at`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceHold {
    timeout: Duration,
    held: Option<HeldReference>,
    input: InputState,
}

impl ReferenceHold {
    /// Nothing held yet (braking); a reference is fresh for `timeout` after
    /// it was received.
    pub fn new(timeout: Duration) -> Self {
        Self {
            timeout,
            held: None,
            input: InputState::NoReference,
        }
    }

    /// Offers a reference received at `received_ns`: held when its values
    /// are finite, refused otherwise.
    pub fn offer(&mut self, reference: &VelocityReference, received_ns: u64) -> ReferenceOutcome {
        let v_ref = reference.v_ref_vec3();
        if !v_ref.is_finite() || !reference.yaw_rate.is_finite() {
            return ReferenceOutcome::NonFinite;
        }
        self.held = Some(HeldReference {
            seq: reference.seq,
            received_ns,
            v_ref,
            yaw_rate: reference.yaw_rate,
            status: reference.status,
        });
        ReferenceOutcome::Accepted
    }

    /// The input state at `now_ns` and the command it gives: the held
    /// reference while fresh, a brake otherwise. Also returns the previous
    /// input state when it changed with this call.
    pub fn command_at(&mut self, now_ns: u64) -> (Command, Option<InputState>) {
        let input = match &self.held {
            None => InputState::NoReference,
            Some(held) if is_stale(now_ns, held.received_ns, self.timeout) => InputState::Stale,
            Some(_) => InputState::Fresh,
        };
        let previous = (input != self.input).then_some(self.input);
        self.input = input;
        let command = match (input, &self.held) {
            (InputState::Fresh, Some(held)) => Command {
                v_ref: held.v_ref,
                yaw_rate: held.yaw_rate,
            },
            _ => Command::default(),
        };
        (command, previous)
    }

    /// The input state the last [`Self::command_at`] found.
    pub fn input(&self) -> InputState {
        self.input
    }

    /// The latest valid reference received (fresh or not).
    pub fn held(&self) -> Option<&HeldReference> {
        self.held.as_ref()
    }

    /// The held reference while it is applied (fresh at the last
    /// [`Self::command_at`]).
    pub fn applied(&self) -> Option<&HeldReference> {
        match self.input {
            InputState::Fresh => self.held.as_ref(),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn forward(seq: u64, speed: f32) -> VelocityReference {
        VelocityReference {
            seq,
            v_ref: [speed, 0.0, 0.0],
            yaw_rate: 0.1,
            ..Default::default()
        }
    }

    #[test]
    fn brakes_before_the_first_and_after_the_timeout() {
        let mut hold = ReferenceHold::new(Duration::from_millis(200));
        assert_eq!(hold.command_at(10 * MS), (Command::default(), None));
        assert_eq!(hold.input(), InputState::NoReference);
        assert_eq!(
            hold.offer(&forward(4, 1.0), 10 * MS),
            ReferenceOutcome::Accepted
        );
        let (cmd, changed) = hold.command_at(10 * MS);
        assert_eq!((cmd.v_ref, cmd.yaw_rate), (Vec3::X, 0.1));
        assert_eq!(changed, Some(InputState::NoReference));
        assert_eq!(hold.applied().map(|h| h.seq), Some(4));
        // Exactly the timeout is still fresh; a nanosecond later it brakes.
        assert_eq!(hold.command_at(210 * MS).0.v_ref, Vec3::X);
        let (cmd, changed) = hold.command_at(210 * MS + 1);
        assert_eq!(cmd, Command::default());
        assert_eq!(
            (changed, hold.input()),
            (Some(InputState::Fresh), InputState::Stale)
        );
        assert!(hold.applied().is_none() && hold.held().is_some());
    }

    #[test]
    fn non_finite_references_are_refused_and_the_previous_one_ages_out() {
        let mut hold = ReferenceHold::new(Duration::from_millis(200));
        hold.offer(&forward(1, 0.5), 5 * MS);
        let bad = VelocityReference {
            v_ref: [f32::NAN, 0.0, 0.0],
            ..forward(2, 0.0)
        };
        assert_eq!(hold.offer(&bad, 100 * MS), ReferenceOutcome::NonFinite);
        assert_eq!(hold.held().map(|h| h.seq), Some(1));
        assert_eq!(hold.command_at(150 * MS).0.v_ref, Vec3::X * 0.5);
        assert_eq!(hold.command_at(250 * MS).0, Command::default());
    }
}
