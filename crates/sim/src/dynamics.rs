//! Vehicle dynamics: pure step functions `(model, state, command, dt) -> state`
//! shared by the lockstep runner and the real-time dynamics service.
//!
//! Frames (docs/specification.md, "Frames and units"): the world is ENU (x east, y north,
//! z up); the vehicle body is FLU. Velocity commands are given in the
//! **heading frame**: body FLU rotated by the vehicle's yaw only (x forward
//! along the heading, z up along gravity). This is how a pilot's stick means
//! "forward", and for the point-mass model, which never tilts, the heading
//! frame *is* the body frame. A quadrotor tilts to accelerate; its full body
//! frame then differs from the heading frame by roll and pitch (see
//! [`VehicleState::tilt`]).
//!
//! Two models:
//! - [`VehicleModel::PointMass`]: a first-order velocity loop with an
//!   acceleration limit: the idealised vehicle the SEPF paper assumes.
//! - [`VehicleModel::Quadrotor`]: collective thrust along a body axis that
//!   tilts with a first-order lag, a cascaded velocity → attitude controller
//!   with a tilt limit, thrust limits and gravity: an underactuated vehicle
//!   that must tilt (and so lag) before it can brake.
//!
//! Integration is semi-implicit (symplectic) Euler: velocity first, then
//! position from the *new* velocity. For the first-order velocity loop with
//! gain `k` the velocity update is explicit Euler, stable for `k dt < 2` and
//! with a relative error per step of about `(k dt)² / 2` (4.5e-4 at the
//! default 3 1/s and 100 Hz); using the updated velocity for the position
//! removes the one-step lag explicit Euler would add to the position, costs
//! nothing, and keeps the scheme exactly reproducible (no adaptive steps).

use glam::{EulerRot, Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
pub const GRAVITY: f32 = 9.806_65;

/// Everything the simulator knows about the vehicle at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VehicleState {
    /// Centre of the vehicle, world ENU, m.
    pub position: Vec3,
    /// Velocity of the centre, world ENU, m/s.
    pub velocity: Vec3,
    /// Attitude: rotates body FLU vectors into world ENU.
    pub orientation: Quat,
    /// Current yaw rate about world z, rad/s (positive = counter-clockwise
    /// seen from above, i.e. turning left).
    pub yaw_rate: f32,
    /// Acceleration applied during the last step, world ENU, m/s² (zero
    /// before the first step). Kept so tests and plots can see the limits.
    pub acceleration: Vec3,
    /// Specific collective thrust of the last step (quadrotor only; 0 for the
    /// point mass), m/s² (thrust / mass).
    pub thrust: f32,
}

impl VehicleState {
    /// A vehicle at rest and level at `position` (world ENU, m) with heading
    /// `yaw` (rad, 0 = facing east, positive = counter-clockwise).
    pub fn at_rest(position: Vec3, yaw: f32) -> VehicleState {
        VehicleState {
            position,
            velocity: Vec3::ZERO,
            orientation: Quat::from_rotation_z(yaw),
            yaw_rate: 0.0,
            acceleration: Vec3::ZERO,
            thrust: 0.0,
        }
    }

    /// Yaw angle, rad, in (-π, π].
    pub fn yaw(&self) -> f32 {
        yaw_of(self.orientation)
    }

    /// The heading frame: rotation by yaw only (heading FLU → world ENU).
    pub fn heading(&self) -> Quat {
        sepf::frames::heading(self.orientation)
    }

    /// Roll and pitch only: rotates full body FLU vectors into the heading
    /// frame (`orientation = heading() * tilt()`).
    pub fn tilt(&self) -> Quat {
        sepf::frames::tilt(self.orientation)
    }

    /// Angle between body z and world z, rad.
    pub fn tilt_angle(&self) -> f32 {
        let z = self.orientation * Vec3::Z;
        z.z.clamp(-1.0, 1.0).acos()
    }

    /// Velocity in the full body frame FLU, m/s.
    pub fn body_velocity(&self) -> Vec3 {
        self.orientation.inverse() * self.velocity
    }

    /// Velocity in the heading frame (yaw only), m/s: what the filter is
    /// given, together with a cloud levelled into the same frame.
    pub fn heading_velocity(&self) -> Vec3 {
        self.heading().inverse() * self.velocity
    }

    /// Speed, m/s.
    pub fn speed(&self) -> f32 {
        self.velocity.length()
    }
}

pub use sepf::frames::yaw_of;

/// What the dynamics is asked to do for one step: the vehicle side of the
/// fail-safe rules (`sepf_failsafe::vehicle`) produces it.
pub use sepf_failsafe::vehicle::Command;

/// Parameters of the velocity-tracking point mass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointMassParams {
    /// Gain of the first-order velocity loop `a = k (v_ref - v)`, 1/s. With
    /// 3 1/s a velocity step is 95 % reached after 3/k = 1 s.
    pub gain: f32,
    /// Limit on the norm of the acceleration, m/s². 3 m/s² is three times the
    /// filter's default `a_max`, so braking as the filter assumes is always
    /// achievable.
    pub accel_limit: f32,
}

impl Default for PointMassParams {
    fn default() -> Self {
        PointMassParams {
            gain: 3.0,
            accel_limit: 3.0,
        }
    }
}

/// Parameters of the quadrotor model and its cascaded controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QuadrotorParams {
    /// Outer loop: desired acceleration `a = k (v_ref - v)`, 1/s. With the
    /// attitude lag `tau` the closed velocity loop is `tau s² + s + k`:
    /// natural frequency `sqrt(k / tau)` = 5 rad/s and damping
    /// `1 / (2 sqrt(k tau))` ≈ 0.83 at the defaults (no overshoot to speak of).
    pub velocity_gain: f32,
    /// Largest angle between body z and world z the controller commands, deg.
    /// 30° allows `g tan 30°` ≈ 5.7 m/s² of horizontal acceleration.
    pub tilt_limit_deg: f32,
    /// Time constant of the first-order roll/pitch response, s (the inner
    /// attitude loop of a small multicopter).
    pub attitude_tau_s: f32,
    /// Lowest specific collective thrust, m/s² (motors never stop in flight).
    pub thrust_min: f32,
    /// Highest specific collective thrust, m/s² (thrust-to-weight ratio 2).
    pub thrust_max: f32,
}

impl Default for QuadrotorParams {
    fn default() -> Self {
        QuadrotorParams {
            velocity_gain: 3.0,
            tilt_limit_deg: 30.0,
            attitude_tau_s: 0.12,
            thrust_min: 0.2 * GRAVITY,
            thrust_max: 2.0 * GRAVITY,
        }
    }
}

/// Which vehicle model, with its parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum VehicleModel {
    /// First-order velocity loop with an acceleration limit.
    PointMass(PointMassParams),
    /// Thrust + attitude with a cascaded velocity → attitude controller.
    Quadrotor(QuadrotorParams),
}

impl Default for VehicleModel {
    fn default() -> Self {
        VehicleModel::PointMass(PointMassParams::default())
    }
}

impl VehicleModel {
    /// The name used in scenario files (`[vehicle] model = ...`).
    pub fn name(&self) -> &'static str {
        match self {
            VehicleModel::PointMass(_) => "point_mass",
            VehicleModel::Quadrotor(_) => "quadrotor",
        }
    }

    /// Checks the parameters; `Err((field, rule))` names the first broken one.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str)> {
        let pos = |name, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((name, "must be finite and > 0"))
            }
        };
        match self {
            VehicleModel::PointMass(p) => {
                pos("gain", p.gain)?;
                pos("accel_limit", p.accel_limit)
            }
            VehicleModel::Quadrotor(q) => {
                pos("velocity_gain", q.velocity_gain)?;
                pos("attitude_tau_s", q.attitude_tau_s)?;
                pos("thrust_min", q.thrust_min)?;
                pos("thrust_max", q.thrust_max)?;
                if !(q.tilt_limit_deg.is_finite()
                    && q.tilt_limit_deg > 0.0
                    && q.tilt_limit_deg < 80.0)
                {
                    return Err(("tilt_limit_deg", "must be > 0 and < 80"));
                }
                if q.thrust_max <= GRAVITY {
                    return Err(("thrust_max", "must exceed gravity (9.80665 m/s²) to hover"));
                }
                if q.thrust_min >= GRAVITY {
                    return Err((
                        "thrust_min",
                        "must be below gravity (9.80665 m/s²) to descend",
                    ));
                }
                Ok(())
            }
        }
    }

    /// The largest `dt` (s) the integration is meant for: the loops are
    /// stable and accurate well below it.
    pub fn max_dt(&self) -> f32 {
        match self {
            VehicleModel::PointMass(p) => 0.1 / p.gain,
            VehicleModel::Quadrotor(q) => (0.1 / q.velocity_gain).min(0.25 * q.attitude_tau_s),
        }
    }

    /// One integration step of `dt` seconds.
    pub fn step(&self, state: &VehicleState, cmd: &Command, dt: f32) -> VehicleState {
        match self {
            VehicleModel::PointMass(p) => step_point_mass(p, state, cmd, dt),
            VehicleModel::Quadrotor(q) => step_quadrotor(q, state, cmd, dt),
        }
    }
}

/// One step of the velocity-tracking point mass:
/// `a = clamp_norm(k (R_yaw v_ref - v), a_lim)`, `v += a dt`, `p += v dt`,
/// `yaw += yaw_rate dt`. The vehicle stays level.
pub fn step_point_mass(
    p: &PointMassParams,
    state: &VehicleState,
    cmd: &Command,
    dt: f32,
) -> VehicleState {
    let yaw = state.yaw();
    let v_ref_world = Quat::from_rotation_z(yaw) * cmd.v_ref;
    let a = sepf::clamp_norm(p.gain * (v_ref_world - state.velocity), p.accel_limit);
    let velocity = state.velocity + a * dt;
    let position = state.position + velocity * dt;
    let yaw_next = wrap_angle(yaw + cmd.yaw_rate * dt);
    VehicleState {
        position,
        velocity,
        orientation: Quat::from_rotation_z(yaw_next),
        yaw_rate: cmd.yaw_rate,
        acceleration: a,
        thrust: 0.0,
    }
}

/// One step of the quadrotor.
///
/// Controller (cascaded, all in the heading frame):
/// 1. desired acceleration `a_d = k (v_ref - v)`;
/// 2. desired specific thrust vector `f = a_d + g z`, its vertical part
///    clamped to the thrust limits and its horizontal part scaled down so the
///    angle to vertical stays within the tilt limit (vertical control has
///    priority: the vehicle never trades altitude for a faster stop);
/// 3. desired roll and pitch from the direction of `f` (ZYX Euler:
///    `pitch = atan2(f_x, f_z)`, `roll = atan2(-f_y, sqrt(f_x² + f_z²))`).
///
/// Plant: roll and pitch follow their desired values with a first-order lag
/// `tau`; yaw follows the commanded yaw rate; the collective thrust is the
/// desired thrust vector projected on the *actual* body z, clamped to the
/// limits (motors are much faster than the attitude); the acceleration is
/// `T z_body - g z`. Because a first-order blend of two attitudes inside the
/// tilt cone stays inside it (the cone is convex in roll/pitch for tilts
/// below 45°), the tilt limit holds for the actual attitude too.
pub fn step_quadrotor(
    q: &QuadrotorParams,
    state: &VehicleState,
    cmd: &Command,
    dt: f32,
) -> VehicleState {
    let (yaw, pitch, roll) = state.orientation.to_euler(EulerRot::ZYX);
    let heading = Quat::from_rotation_z(yaw);
    let v_h = heading.inverse() * state.velocity;

    // Outer loop: desired specific thrust vector in the heading frame.
    let a_d = q.velocity_gain * (cmd.v_ref - v_h);
    let fz = (a_d.z + GRAVITY).clamp(q.thrust_min, q.thrust_max);
    let tan_max = q.tilt_limit_deg.to_radians().tan();
    let mut fh = glam::Vec2::new(a_d.x, a_d.y);
    let fh_max = fz * tan_max;
    let fh_len = fh.length();
    if fh_len > fh_max {
        fh *= fh_max / fh_len;
    }
    let pitch_d = fh.x.atan2(fz);
    let roll_d = (-fh.y).atan2((fh.x * fh.x + fz * fz).sqrt());

    // Attitude: first-order lag (explicit Euler; dt / tau <= 1 keeps it a
    // convex blend, see `max_dt`).
    let alpha = (dt / q.attitude_tau_s).min(1.0);
    let roll_n = roll + alpha * (roll_d - roll);
    let pitch_n = pitch + alpha * (pitch_d - pitch);
    let yaw_n = wrap_angle(yaw + cmd.yaw_rate * dt);
    let orientation = Quat::from_euler(EulerRot::ZYX, yaw_n, pitch_n, roll_n).normalize();

    // Thrust along the new body z, acceleration, integration.
    let f_world = heading * Vec3::new(fh.x, fh.y, fz);
    let z_body = orientation * Vec3::Z;
    let thrust = f_world.dot(z_body).clamp(q.thrust_min, q.thrust_max);
    let a = thrust * z_body - GRAVITY * Vec3::Z;
    let velocity = state.velocity + a * dt;
    let position = state.position + velocity * dt;
    VehicleState {
        position,
        velocity,
        orientation,
        yaw_rate: cmd.yaw_rate,
        acceleration: a,
        thrust,
    }
}

/// `a` wrapped into (-π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    let mut w = a % two_pi;
    if w > std::f32::consts::PI {
        w -= two_pi;
    } else if w <= -std::f32::consts::PI {
        w += two_pi;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_range() {
        for a in [-10.0f32, -3.2, -1.0, 0.0, 1.0, 3.2, 10.0] {
            let w = wrap_angle(a);
            assert!(w > -std::f32::consts::PI - 1e-6 && w <= std::f32::consts::PI + 1e-6);
            assert!((w.sin() - a.sin()).abs() < 1e-5 && (w.cos() - a.cos()).abs() < 1e-5);
        }
    }

    #[test]
    fn at_rest_state_frames() {
        let s = VehicleState::at_rest(Vec3::new(1.0, 2.0, 3.0), 0.5);
        assert!((s.yaw() - 0.5).abs() < 1e-6);
        assert!(s.tilt_angle() < 1e-6);
        assert_eq!(s.body_velocity(), Vec3::ZERO);
    }

    #[test]
    fn quadrotor_hovers_with_zero_command() {
        let m = VehicleModel::Quadrotor(QuadrotorParams::default());
        let mut s = VehicleState::at_rest(Vec3::new(0.0, 0.0, 1.5), 0.0);
        for _ in 0..1000 {
            s = m.step(&s, &Command::default(), 0.01);
        }
        assert!(
            s.position.distance(Vec3::new(0.0, 0.0, 1.5)) < 1e-4,
            "{:?}",
            s.position
        );
        assert!((s.thrust - GRAVITY).abs() < 1e-4);
    }

    #[test]
    fn params_validate() {
        assert!(VehicleModel::default().validate().is_ok());
        assert!(VehicleModel::Quadrotor(QuadrotorParams::default())
            .validate()
            .is_ok());
        let bad = VehicleModel::Quadrotor(QuadrotorParams {
            thrust_max: 5.0,
            ..Default::default()
        });
        assert_eq!(bad.validate().unwrap_err().0, "thrust_max");
    }
}
