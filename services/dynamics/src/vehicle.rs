//! The dynamics service's logic without IPC: integrate the scenario's vehicle
//! model in real time with the same step function the lockstep runner uses,
//! hold the latest reference, brake when it goes stale, and measure ground
//! truth (clearance, collisions, distance).
//!
//! # Time
//! Each [`Dynamics::tick`] integrates from the previous tick to `now_ns`
//! (`CLOCK_MONOTONIC`): the measured interval, not the nominal period, so the
//! simulated vehicle moves in real time even when a tick comes late. The
//! interval is clamped to [`MAX_TICK_DT_S`] (a stall of the process slows the
//! simulated clock instead of moving the vehicle by one huge step, which could
//! carry it through a thin wall without the filter ever seeing it close), and
//! split into equal sub-steps no longer than the model's
//! [`VehicleModel::max_dt`].
//!
//! # Frames
//! The reference's `v_ref` is handed to [`VehicleModel::step`] unchanged as
//! [`Command::v_ref`], i.e. in the vehicle's heading frame (body FLU rotated by
//! yaw only), exactly as the lockstep runner applies the filter's output. For
//! the point mass, which never tilts, heading and body frame are the same.
//! The published `velocity_body` is the velocity in the full body frame
//! ([`SimState::body_velocity`]), as the contract says.
//!
//! # Fail-safe
//! `sepf_failsafe::vehicle::ReferenceHold`, the rule the lockstep runner
//! applies too: the reference is *fresh* while its receive time (monotonic,
//! this process) is at most `reference_timeout` old; otherwise (and before
//! the first one) the vehicle is commanded `v_ref = 0`, yaw rate 0: it
//! brakes to rest and hovers.

use sepf_failsafe::vehicle::ReferenceHold;
use sepf_msgs::{
    ReferenceStatus, VelocityReference, NO_SEQ, STATE_FLAG_COLLIDED, STATE_FLAG_SIMULATED,
};
use sepf_sim::dynamics::VehicleState as SimState;
use sepf_sim::{Command, Scenario, VehicleModel, World};

/// Longest interval one tick integrates, s. 50 ms is ten nominal periods at
/// 200 Hz: longer gaps are stalls (the host was busy), not the loop's rate.
pub const MAX_TICK_DT_S: f32 = 0.05;

pub use sepf_failsafe::vehicle::{HeldReference, InputState, ReferenceOutcome};

/// What happened during one tick that deserves a log line.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickEvents {
    /// `(before, after)` when the input state changed at this tick.
    pub input_change: Option<(InputState, InputState)>,
    /// The vehicle sphere touched an obstacle at this tick (it did not in the
    /// previous one).
    pub collision_entered: bool,
    /// The vehicle is clear again after a collision.
    pub collision_left: bool,
    /// The measured interval was longer than [`MAX_TICK_DT_S`] and clamped,
    /// s (the measured value).
    pub stalled_s: Option<f32>,
}

/// Ground-truth and bookkeeping counters of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    /// Ticks integrated.
    pub ticks: u64,
    /// Model steps (ticks × sub-steps).
    pub model_steps: u64,
    /// Ticks whose interval was clamped to [`MAX_TICK_DT_S`].
    pub clamped_ticks: u64,
    /// Simulated time integrated, s (less than the wall time after stalls).
    pub sim_time_s: f64,
    /// Smallest ground-truth clearance seen, m (`+∞` in an empty world).
    pub min_clearance_m: f32,
    /// Times the vehicle sphere went from clear to touching (clearance ≤ 0),
    /// counting a start inside an obstacle as one.
    pub collisions: u64,
    /// Path length flown, m.
    pub distance_m: f64,
    /// Times the input went from fresh to stale.
    pub stale_transitions: u64,
    /// References accepted.
    pub references_accepted: u64,
    /// References refused as non-finite.
    pub references_non_finite: u64,
}

/// The vehicle simulation of the dynamics service.
#[derive(Debug, Clone)]
pub struct Dynamics<'w> {
    model: VehicleModel,
    world: &'w World,
    r_u: f32,
    state: SimState,
    last_tick_ns: u64,
    hold: ReferenceHold,
    command: Command,
    clearance_m: f32,
    collided: bool,
    metrics: Metrics,
}

impl<'w> Dynamics<'w> {
    /// The scenario's vehicle at rest at its start pose, at time `now_ns`;
    /// `r_u` is the vehicle sphere radius used for clearance (the scenario's
    /// filter `r_u`, as the lockstep runner uses).
    pub fn new(
        scenario: &'w Scenario,
        reference_timeout: core::time::Duration,
        now_ns: u64,
    ) -> Self {
        let state = SimState::at_rest(
            scenario.vehicle.start,
            scenario.vehicle.yaw_deg.to_radians(),
        );
        let r_u = scenario.filter.r_u;
        let clearance_m = scenario.world.clearance(state.position, r_u);
        let collided = clearance_m <= 0.0;
        Self {
            model: scenario.vehicle.model,
            world: &scenario.world,
            r_u,
            state,
            last_tick_ns: now_ns,
            hold: ReferenceHold::new(reference_timeout),
            command: Command::default(),
            clearance_m,
            collided,
            metrics: Metrics {
                ticks: 0,
                model_steps: 0,
                clamped_ticks: 0,
                sim_time_s: 0.0,
                min_clearance_m: clearance_m,
                collisions: u64::from(collided),
                distance_m: 0.0,
                stale_transitions: 0,
                references_accepted: 0,
                references_non_finite: 0,
            },
        }
    }

    /// Offers a received reference. Applied from the next tick on (zero-order
    /// hold until a newer one, or until it goes stale).
    pub fn on_reference(
        &mut self,
        reference: &VelocityReference,
        received_ns: u64,
    ) -> ReferenceOutcome {
        let outcome = self.hold.offer(reference, received_ns);
        match outcome {
            ReferenceOutcome::Accepted => self.metrics.references_accepted += 1,
            ReferenceOutcome::NonFinite => self.metrics.references_non_finite += 1,
        }
        outcome
    }

    /// Integrates from the previous tick to `now_ns` with the command the
    /// input state gives at `now_ns`, then updates the ground truth.
    pub fn tick(&mut self, now_ns: u64) -> TickEvents {
        let mut events = TickEvents::default();

        let (command, previous) = self.hold.command_at(now_ns);
        self.command = command;
        if let Some(before) = previous {
            let input = self.hold.input();
            events.input_change = Some((before, input));
            if before == InputState::Fresh && input == InputState::Stale {
                self.metrics.stale_transitions += 1;
            }
        }

        let measured_s = now_ns.saturating_sub(self.last_tick_ns) as f64 * 1e-9;
        self.last_tick_ns = now_ns;
        let dt = if measured_s > f64::from(MAX_TICK_DT_S) {
            self.metrics.clamped_ticks += 1;
            events.stalled_s = Some(measured_s as f32);
            MAX_TICK_DT_S
        } else {
            measured_s as f32
        };
        if dt > 0.0 {
            let before = self.state.position;
            let substeps = substeps_for(dt, self.model.max_dt());
            let h = dt / substeps as f32;
            for _ in 0..substeps {
                self.state = self.model.step(&self.state, &self.command, h);
            }
            self.metrics.model_steps += u64::from(substeps);
            self.metrics.sim_time_s += f64::from(dt);
            self.metrics.distance_m += f64::from(self.state.position.distance(before));
        }
        self.metrics.ticks += 1;

        self.clearance_m = self.world.clearance(self.state.position, self.r_u);
        // NaN (non-finite position) is neither clear nor a collision: min()
        // below ignores it, and the flag keeps its last value.
        if self.clearance_m <= 0.0 && !self.collided {
            self.collided = true;
            self.metrics.collisions += 1;
            events.collision_entered = true;
        } else if self.clearance_m > 0.0 && self.collided {
            self.collided = false;
            events.collision_left = true;
        }
        self.metrics.min_clearance_m = self.metrics.min_clearance_m.min(self.clearance_m);
        events
    }

    /// The `vehicle/state` message of the current state, describing instant
    /// `stamp_taken_ns` (the last tick's time). `seq` and
    /// `stamp_published_ns` are set by the publisher.
    pub fn state_message(&self, stamp_taken_ns: u64) -> sepf_msgs::VehicleState {
        let p = self.state.position.as_dvec3();
        let mut flags = STATE_FLAG_SIMULATED;
        if self.collided {
            flags |= STATE_FLAG_COLLIDED;
        }
        sepf_msgs::VehicleState {
            stamp_taken_ns,
            position: p.to_array(),
            orientation: self.state.orientation.to_array(),
            velocity_body: self.state.body_velocity().to_array(),
            yaw_rate: self.state.yaw_rate,
            clearance_m: self.clearance_m,
            flags,
            reference_seq: self.hold.applied().map_or(NO_SEQ, |held| held.seq),
            ..Default::default()
        }
    }

    /// The simulated vehicle now.
    pub fn state(&self) -> &SimState {
        &self.state
    }

    /// The command applied during the last tick (zero while braking).
    pub fn command(&self) -> &Command {
        &self.command
    }

    /// The input state of the last tick.
    pub fn input(&self) -> InputState {
        self.hold.input()
    }

    /// The latest valid reference received (fresh or not).
    pub fn held_reference(&self) -> Option<&HeldReference> {
        self.hold.held()
    }

    /// Ground-truth clearance at the last tick, m.
    pub fn clearance_m(&self) -> f32 {
        self.clearance_m
    }

    /// Whether the vehicle sphere touches an obstacle now.
    pub fn collided(&self) -> bool {
        self.collided
    }

    /// The counters so far.
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// A short word for what is being applied, for the trajectory's `status`
    /// column: `no-reference`, `stale`, or the fresh reference's status name
    /// (`ok`, `no-cloud`, ... ; `status-N` for a value this build does not
    /// know).
    pub fn status_word(&self) -> std::borrow::Cow<'static, str> {
        match (self.hold.input(), self.hold.applied()) {
            (InputState::Fresh, Some(held)) => match ReferenceStatus::try_from(held.status) {
                Ok(status) => status.as_str().into(),
                Err(raw) => format!("status-{raw}").into(),
            },
            (InputState::Stale, _) => "stale".into(),
            _ => "no-reference".into(),
        }
    }
}

/// Equal sub-steps no longer than `max_dt` that make up `dt` (at least 1).
pub fn substeps_for(dt: f32, max_dt: f32) -> u32 {
    if max_dt.is_nan() || max_dt <= 0.0 || !dt.is_finite() {
        return 1;
    }
    ((dt / max_dt).ceil() as u32).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::time::Duration;
    use glam::Vec3;
    use sepf_sim::dynamics::QuadrotorParams;
    use std::path::Path;

    const MS: u64 = 1_000_000;

    /// Point mass at the origin facing east, a wall whose face is at x = 3.
    fn wall_scenario(model: &str) -> Scenario {
        let text = format!(
            r#"
name = "unit"
duration_s = 10.0
[vehicle]
start = [0.0, 0.0, 1.5]
model = "{model}"
[sensor]
kind = "lidar"
[[obstacle]]
shape = "box"
center = [3.1, 0.0, 1.5]
half_extents = [0.1, 20.0, 10.0]
[[command]]
from_s = 0.0
v = [0.0, 0.0, 0.0]
"#
        );
        Scenario::from_toml_str(&text, "unit.toml", Path::new(".")).unwrap()
    }

    fn forward(seq: u64, speed: f32) -> VelocityReference {
        VelocityReference {
            seq,
            v_ref: [speed, 0.0, 0.0],
            ..Default::default()
        }
    }

    /// Ticks every 5 ms from `t0` for `ms`, feeding a reference every 20 ms
    /// when `speed` is given; returns the time reached.
    fn drive(d: &mut Dynamics<'_>, t0: u64, ms: u64, speed: Option<f32>) -> u64 {
        let mut t = t0;
        let mut seq = 0;
        while t < t0 + ms * MS {
            t += 5 * MS;
            if let Some(s) = speed {
                if (t / MS).is_multiple_of(20) {
                    d.on_reference(&forward(seq, s), t);
                    seq += 1;
                }
            }
            d.tick(t);
        }
        t
    }

    #[test]
    fn brakes_without_a_reference_and_follows_a_fresh_one() {
        let s = wall_scenario("point_mass");
        let mut d = Dynamics::new(&s, Duration::from_millis(200), 0);
        let t = drive(&mut d, 0, 500, None);
        assert_eq!(d.input(), InputState::NoReference);
        assert_eq!(d.state().position, s.vehicle.start, "stays at rest");
        let t = drive(&mut d, t, 2000, Some(1.0));
        assert_eq!(d.input(), InputState::Fresh);
        let v = d.state().body_velocity();
        assert!((v.x - 1.0).abs() < 0.01 && v.y.abs() < 1e-6, "{v}");
        assert!(d.state().position.x > 1.0);
        let msg = d.state_message(t);
        assert_ne!(msg.reference_seq, NO_SEQ);
        assert_eq!(msg.flags & STATE_FLAG_SIMULATED, STATE_FLAG_SIMULATED);
        // Clearance is the gap between the sphere and the wall face at x = 3.
        let expect = 3.0 - d.state().position.x - s.filter.r_u;
        assert!(
            (msg.clearance_m - expect).abs() < 1e-4,
            "{} vs {expect}",
            msg.clearance_m
        );

        // No more references: stale after 200 ms, then brakes to rest.
        let x_stop = d.state().position.x;
        let t = drive(&mut d, t, 190, None);
        assert_eq!(d.input(), InputState::Fresh, "not stale before the timeout");
        let t = drive(&mut d, t, 30, None);
        assert_eq!(d.input(), InputState::Stale);
        assert_eq!(d.metrics().stale_transitions, 1);
        assert_eq!(d.state_message(t).reference_seq, NO_SEQ);
        drive(&mut d, t, 3000, None);
        assert!(d.state().speed() < 1e-3, "{}", d.state().speed());
        // Braking from 1 m/s at the 3 m/s² limit takes ≥ 1/6 m beyond the
        // 0.2 s of coasting on the stale reference.
        assert!(d.state().position.x > x_stop + 0.3);
        assert_eq!(d.metrics().collisions, 0);
        assert!((d.metrics().distance_m - f64::from(d.state().position.x)).abs() < 1e-3);
    }

    #[test]
    fn a_stall_is_clamped_and_long_ticks_are_sub_stepped() {
        let s = wall_scenario("quadrotor");
        let model = s.vehicle.model;
        assert_eq!(model, VehicleModel::Quadrotor(QuadrotorParams::default()));
        let mut d = Dynamics::new(&s, Duration::from_secs(10), 0);
        // Received at 1 ns (a stamp of 0 means "never received").
        d.on_reference(&forward(0, 1.0), 1);
        let events = d.tick(1_000 * MS);
        assert_eq!(events.stalled_s, Some(1.0));
        assert_eq!(d.metrics().clamped_ticks, 1);
        assert!((d.metrics().sim_time_s - f64::from(MAX_TICK_DT_S)).abs() < 1e-9);
        // 0.05 s with max_dt 0.03 s: two sub-steps of 0.025 s, with the very
        // function the lockstep runner calls.
        let n = substeps_for(MAX_TICK_DT_S, model.max_dt());
        assert_eq!(n, 2);
        let start = SimState::at_rest(s.vehicle.start, 0.0);
        let cmd = Command {
            v_ref: Vec3::X,
            yaw_rate: 0.0,
        };
        let by_hand = model.step(&model.step(&start, &cmd, 0.025), &cmd, 0.025);
        assert_eq!(*d.state(), by_hand);
        assert_eq!(d.metrics().model_steps, 2);
    }

    #[test]
    fn collisions_are_counted_once_per_entry() {
        let s = wall_scenario("point_mass");
        let mut d = Dynamics::new(&s, Duration::from_millis(200), 0);
        let mut t = 0;
        while !d.collided() && t < 5_000 * MS {
            t = drive(&mut d, t, 50, Some(1.0));
        }
        assert!(d.collided(), "flew into the wall at {}", d.state().position);
        let x = d.state().position.x;
        assert!((x - (3.0 - s.filter.r_u)).abs() < 0.01, "touches at {x}");
        assert_eq!(d.metrics().collisions, 1);
        assert!(d.metrics().min_clearance_m <= 0.0);
        assert_ne!(d.state_message(t).flags & STATE_FLAG_COLLIDED, 0);
        // Back out: clear again, the count stays.
        let t = drive(&mut d, t, 3000, Some(-1.0));
        assert!(!d.collided());
        assert_eq!(d.state_message(t).flags & STATE_FLAG_COLLIDED, 0);
        assert_eq!(d.metrics().collisions, 1);
    }

    #[test]
    fn non_finite_references_are_refused() {
        let s = wall_scenario("point_mass");
        let mut d = Dynamics::new(&s, Duration::from_millis(200), 0);
        let bad = VelocityReference {
            v_ref: [f32::NAN, 0.0, 0.0],
            ..Default::default()
        };
        assert_eq!(d.on_reference(&bad, 0), ReferenceOutcome::NonFinite);
        d.tick(5 * MS);
        assert_eq!(d.input(), InputState::NoReference);
        assert_eq!(d.metrics().references_non_finite, 1);
        assert_eq!(d.status_word(), "no-reference");
        d.on_reference(&forward(7, 0.5), 5 * MS);
        d.tick(10 * MS);
        assert_eq!(d.status_word(), "ok");
        assert_eq!(d.state_message(10 * MS).reference_seq, 7);
    }
}
