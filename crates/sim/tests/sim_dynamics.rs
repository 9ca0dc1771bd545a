//! Dynamics: step response, limits, frames, quadrotor tilt and tracking.

use glam::Vec3;
use sepf_sim::dynamics::{
    Command, PointMassParams, QuadrotorParams, VehicleModel, VehicleState, GRAVITY,
};

const DT: f32 = 0.01;

fn run(model: &VehicleModel, s0: VehicleState, cmd: Command, seconds: f32) -> Vec<VehicleState> {
    let n = (seconds / DT).round() as usize;
    let mut out = Vec::with_capacity(n + 1);
    let mut s = s0;
    out.push(s);
    for _ in 0..n {
        s = model.step(&s, &cmd, DT);
        out.push(s);
    }
    out
}

/// With gain 3 1/s a small step (below the acceleration limit) follows
/// `1 - exp(-3 t)`: 95 % after 1 s.
#[test]
fn point_mass_step_response_reaches_95_percent_in_one_second() {
    let m = VehicleModel::PointMass(PointMassParams::default());
    let cmd = Command {
        v_ref: Vec3::new(0.5, 0.0, 0.0),
        yaw_rate: 0.0,
    };
    let tr = run(&m, VehicleState::at_rest(Vec3::ZERO, 0.0), cmd, 2.0);
    // First time the speed reaches 95 % of the step.
    let i95 = tr.iter().position(|s| s.velocity.x >= 0.95 * 0.5).unwrap();
    let t95 = i95 as f32 * DT;
    assert!((0.95..=1.05).contains(&t95), "t95 = {t95} s");
    // Exponential shape at 1/3 s (one time constant): 63 %.
    let v_tau = tr[33].velocity.x / 0.5;
    assert!((v_tau - 0.632).abs() < 0.02, "v(tau) = {v_tau}");
    // No overshoot, no lateral motion.
    assert!(tr
        .iter()
        .all(|s| s.velocity.x <= 0.5 + 1e-6 && s.velocity.y == 0.0));
}

#[test]
fn point_mass_acceleration_limit_honoured() {
    let m = VehicleModel::PointMass(PointMassParams::default());
    // A 2 m/s step asks for 6 m/s² at first: clamped to 3 m/s².
    let cmd = Command {
        v_ref: Vec3::new(2.0, 0.0, 0.0),
        yaw_rate: 0.0,
    };
    let tr = run(&m, VehicleState::at_rest(Vec3::ZERO, 0.0), cmd, 3.0);
    let a_max = tr
        .iter()
        .map(|s| s.acceleration.length())
        .fold(0.0f32, f32::max);
    assert!(a_max <= 3.0 + 1e-5, "max |a| = {a_max}");
    assert!(a_max > 2.99, "the limit is reached: {a_max}");
    // Limited for the first 1/3 s (until k |dv| < 3): v = 3 t there.
    assert!(
        (tr[20].velocity.x - 0.6).abs() < 1e-4,
        "{}",
        tr[20].velocity.x
    );
    // Braking from 2 m/s with a full reverse command is limited too.
    let brake = Command {
        v_ref: Vec3::new(-2.0, 0.0, 0.0),
        yaw_rate: 0.0,
    };
    let tr2 = run(&m, *tr.last().unwrap(), brake, 2.0);
    assert!(tr2.iter().all(|s| s.acceleration.length() <= 3.0 + 1e-5));
}

#[test]
fn point_mass_yaw_rotates_body_commands() {
    let m = VehicleModel::PointMass(PointMassParams::default());
    // Facing north (yaw 90°), "forward" is +y in the world.
    let s0 = VehicleState::at_rest(Vec3::ZERO, std::f32::consts::FRAC_PI_2);
    let cmd = Command {
        v_ref: Vec3::new(1.0, 0.0, 0.0),
        yaw_rate: 0.0,
    };
    let s = *run(&m, s0, cmd, 5.0).last().unwrap();
    assert!(
        (s.velocity - Vec3::new(0.0, 1.0, 0.0)).length() < 1e-3,
        "{:?}",
        s.velocity
    );
    assert!((s.body_velocity() - Vec3::new(1.0, 0.0, 0.0)).length() < 1e-3);
    assert!((s.heading_velocity() - Vec3::new(1.0, 0.0, 0.0)).length() < 1e-3);

    // Turning at 90°/s for 1 s from east to north; a "left" command then
    // means west.
    let turn = Command {
        v_ref: Vec3::ZERO,
        yaw_rate: std::f32::consts::FRAC_PI_2,
    };
    let s1 = *run(&m, VehicleState::at_rest(Vec3::ZERO, 0.0), turn, 1.0)
        .last()
        .unwrap();
    assert!(
        (s1.yaw() - std::f32::consts::FRAC_PI_2).abs() < 1e-4,
        "yaw {}",
        s1.yaw()
    );
    assert!((s1.yaw_rate - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
    let left = Command {
        v_ref: Vec3::new(0.0, 1.0, 0.0),
        yaw_rate: 0.0,
    };
    let s2 = *run(&m, s1, left, 5.0).last().unwrap();
    assert!(
        (s2.velocity - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-3,
        "{:?}",
        s2.velocity
    );
    // Position moved, vehicle stayed level.
    assert!(s2.tilt_angle() < 1e-6);
}

#[test]
fn point_mass_is_deterministic() {
    let m = VehicleModel::default();
    let cmd = Command {
        v_ref: Vec3::new(1.3, -0.4, 0.2),
        yaw_rate: 0.3,
    };
    let a = run(&m, VehicleState::at_rest(Vec3::ONE, 0.1), cmd, 3.0);
    let b = run(&m, VehicleState::at_rest(Vec3::ONE, 0.1), cmd, 3.0);
    assert_eq!(a, b);
}

#[test]
fn quadrotor_tilt_limit_honoured_and_tracks_a_step() {
    let q = QuadrotorParams::default();
    let m = VehicleModel::Quadrotor(q);
    // A 6 m/s step wants 18 m/s² of acceleration: saturates the tilt.
    let cmd = Command {
        v_ref: Vec3::new(6.0, 0.0, 0.0),
        yaw_rate: 0.0,
    };
    let tr = run(
        &m,
        VehicleState::at_rest(Vec3::new(0.0, 0.0, 2.0), 0.0),
        cmd,
        6.0,
    );
    let limit = q.tilt_limit_deg.to_radians();
    let max_tilt = tr.iter().map(|s| s.tilt_angle()).fold(0.0f32, f32::max);
    assert!(
        max_tilt <= limit + 1e-4,
        "max tilt {} deg",
        max_tilt.to_degrees()
    );
    assert!(
        max_tilt > limit - 0.01,
        "saturates: {} deg",
        max_tilt.to_degrees()
    );
    // Horizontal acceleration never above g tan(limit) (thrust along body z,
    // vertical part ~ g).
    let a_h_max = tr
        .iter()
        .map(|s| glam::Vec2::new(s.acceleration.x, s.acceleration.y).length())
        .fold(0.0f32, f32::max);
    assert!(a_h_max <= GRAVITY * limit.tan() * 1.01, "a_h {a_h_max}");
    // Pitched nose-down (positive pitch in ZYX/FLU) to accelerate forward.
    let body_z = tr[50].orientation * Vec3::Z;
    assert!(body_z.x > 0.3, "body z tilts forward: {body_z:?}");
    // Tracks the step, holds altitude.
    let end = tr.last().unwrap();
    assert!((end.velocity.x - 6.0).abs() < 0.02, "{:?}", end.velocity);
    assert!(end.velocity.y.abs() < 1e-4);
    let alt_err = tr
        .iter()
        .map(|s| (s.position.z - 2.0).abs())
        .fold(0.0f32, f32::max);
    assert!(alt_err < 0.1, "altitude error {alt_err} m");
    assert!(end.tilt_angle() < 0.01);
    // Thrust limits honoured all along.
    assert!(tr[1..]
        .iter()
        .all(|s| s.thrust >= q.thrust_min && s.thrust <= q.thrust_max));
}

#[test]
fn quadrotor_small_step_lags_the_point_mass_but_settles() {
    let quad = VehicleModel::Quadrotor(QuadrotorParams::default());
    let pm = VehicleModel::PointMass(PointMassParams::default());
    let cmd = Command {
        v_ref: Vec3::new(0.0, 1.0, 0.0),
        yaw_rate: 0.0,
    };
    let s0 = VehicleState::at_rest(Vec3::new(0.0, 0.0, 1.0), 0.0);
    let tq = run(&quad, s0, cmd, 4.0);
    let tp = run(&pm, s0, cmd, 4.0);
    // It must tilt before it accelerates: slower at first.
    assert!(
        tq[10].velocity.y < tp[10].velocity.y,
        "{} vs {}",
        tq[10].velocity.y,
        tp[10].velocity.y
    );
    // Rolled (left command → body z tilts to +y, i.e. negative roll).
    let z = tq[30].orientation * Vec3::Z;
    assert!(z.y > 0.05, "{z:?}");
    // Settles within 2 % by 2.5 s and overshoots less than 5 %.
    assert!(tq[250..].iter().all(|s| (s.velocity.y - 1.0).abs() < 0.02));
    let peak = tq.iter().map(|s| s.velocity.y).fold(0.0f32, f32::max);
    assert!(peak < 1.05, "overshoot: {peak}");
}

#[test]
fn quadrotor_climbs_and_yaws() {
    let m = VehicleModel::Quadrotor(QuadrotorParams::default());
    let cmd = Command {
        v_ref: Vec3::new(0.0, 0.0, 1.0),
        yaw_rate: 0.5,
    };
    let tr = run(&m, VehicleState::at_rest(Vec3::ZERO, 0.0), cmd, 3.0);
    let end = tr.last().unwrap();
    assert!((end.velocity.z - 1.0).abs() < 0.01, "{:?}", end.velocity);
    assert!((end.yaw() - 1.5).abs() < 1e-3, "yaw {}", end.yaw());
    // A forward command after yawing 1.5 rad goes along the new heading.
    let fwd = Command {
        v_ref: Vec3::new(1.0, 0.0, 0.0),
        yaw_rate: 0.0,
    };
    let tr2 = run(&m, *end, fwd, 4.0);
    let v = tr2.last().unwrap().velocity;
    let expect = Vec3::new(1.5f32.cos(), 1.5f32.sin(), 0.0);
    assert!((v - expect).length() < 0.02, "{v:?} vs {expect:?}");
}
