//! The lockstep runner: sensor scan, [`sepf::Filter::step`] and the dynamics
//! step functions called in order on a simulated clock, in one thread.
//! Deterministic: the same scenario, options and seed give the same output
//! bit for bit (no wall clock, no threads whose split could reorder sums:
//! clouds stay below the filter's parallel crossover).
//!
//! # Clock
//! - Dynamics every `lockstep.dt_s` (≤ 10 ms).
//! - Sensor + filter at `sensor.rate_hz`: a scan is due at the first
//!   dynamics tick at or after `k / rate_hz` (k = 0, 1, ...), so a rate that
//!   does not divide the dynamics rate keeps its mean rate.
//! - Each reference enters a FIFO and becomes active `lockstep.sensor_delay_s`
//!   after its scan (the sensor-to-actuation delay); the active one is held
//!   (zero-order hold) until the next becomes active. Before the first is
//!   active the vehicle is told `v_ref = 0` (the filter's "no cloud yet"
//!   fail-safe).
//!
//! # Frames
//! The filter works in the vehicle's **heading frame** (body FLU rotated by
//! yaw only): the operator's `v_in` is given in it, the velocity given to the
//! filter is [`VehicleState::heading_velocity`], and the cloud (returned by
//! the sensor in the full body frame) is levelled into it by the vehicle's
//! roll and pitch, as an IMU-levelled cloud would be. For the point mass,
//! which never tilts, heading and body frame are the same. A tilting
//! quadrotor still sees the world through a tilting sensor (its rays sweep
//! with the attitude), which is the effect worth simulating.
//!
//! # Ground truth
//! After every dynamics step: `World::clearance(position, r_u)`; collision =
//! clearance ≤ 0.

use std::collections::VecDeque;

use glam::{Quat, Vec3};
use sepf::{Aggregate, Filter, Params};
use serde::Serialize;

use crate::dynamics::{Command, VehicleState};
use crate::metrics::{evaluate, Metrics, Recorder, Sample, ScenarioResult};
use crate::scenario::Scenario;
use crate::sensor::Sensor;

/// How to run a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunOptions {
    /// Replaces the file's `[filter] aggregate` (the `--aggregate` flag).
    pub aggregate: Option<Aggregate>,
    /// Bypass the filter: `v_ref = v_in` (the filter still runs so the
    /// diagnostics, e.g. whether an obstacle was in range, are recorded).
    pub no_filter: bool,
    /// Replaces the file's `[sensor] seed` (noise and dropout draws).
    pub seed: Option<u64>,
}

/// A run: its result, what was measured and the trajectory at the filter
/// rate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Run {
    /// Checks and summary (the `--json` shape).
    pub result: ScenarioResult,
    /// Every measured quantity.
    pub metrics: Metrics,
    /// One sample per filter step.
    pub trajectory: Vec<Sample>,
}

/// The filter parameters a run uses: the file's, with the options applied.
pub fn effective_params(scenario: &Scenario, opts: &RunOptions) -> Params {
    let mut p = scenario.filter;
    if let Some(a) = opts.aggregate {
        p.aggregate = a;
    }
    p
}

/// Moves a cloud from the vehicle's full body frame (what
/// [`Sensor::scan`] returns) into the heading frame the filter works in, by
/// the vehicle's roll and pitch. A level vehicle (the point mass, always)
/// leaves the cloud untouched, bit for bit.
pub fn level_cloud(state: &VehicleState, cloud: &mut [Vec3]) {
    let tilt = state.tilt();
    if tilt != Quat::IDENTITY {
        for p in cloud.iter_mut() {
            *p = tilt * *p;
        }
    }
}

/// Runs `scenario` and evaluates its expectations.
pub fn run_scenario(scenario: &Scenario, opts: &RunOptions) -> ScenarioResult {
    simulate(scenario, opts).result
}

/// Runs `scenario`, keeping the metrics and the trajectory.
pub fn simulate(scenario: &Scenario, opts: &RunOptions) -> Run {
    let params = effective_params(scenario, opts);
    // Both were validated when the scenario was loaded.
    let filter = Filter::new(params).expect("scenario filter parameters were validated at load");
    let mut sensor =
        Sensor::from_spec(&scenario.sensor).expect("scenario sensor was validated at load");
    if let Some(seed) = opts.seed {
        sensor.reseed(seed);
    }
    let model = scenario.vehicle.model;
    let world = &scenario.world;
    let r_u = params.r_u;
    let dt = scenario.lockstep.dt_s;
    let dt32 = dt as f32;
    let delay = scenario.lockstep.sensor_delay_s;
    let period = 1.0 / f64::from(scenario.sensor.rate_hz);
    let steps = (scenario.duration_s / dt).round() as u64;
    // Tolerance on clock comparisons: far below any step, far above rounding.
    let tick_eps = dt * 1e-6;

    let start = scenario.vehicle.start;
    let mut state = VehicleState::at_rest(start, scenario.vehicle.yaw_deg.to_radians());
    let mut rec = Recorder::new(start, world.clearance(start, r_u), params.v_max);
    let mut trajectory = Vec::with_capacity((scenario.duration_s / period) as usize + 2);
    let mut cloud: Vec<Vec3> = Vec::with_capacity(sensor.ray_count());
    let mut fifo: VecDeque<(f64, Command)> = VecDeque::new();
    let mut active = Command::default();
    let mut scans: u64 = 0;

    for i in 0..steps {
        let t = i as f64 * dt;
        if t + tick_eps >= scans as f64 * period {
            scans += 1;
            sensor.scan(world, state.position, state.orientation, &mut cloud);
            level_cloud(&state, &mut cloud);
            let v = state.heading_velocity();
            let (v_in, yaw_rate) = scenario.command_at(t);
            let out = filter.step(&cloud, v, v_in);
            let (v_ref, v_ca) = if opts.no_filter {
                (v_in, Vec3::ZERO)
            } else {
                (out.v_ref, out.v_ca)
            };
            let sample = Sample {
                t,
                position: state.position,
                velocity: state.velocity,
                yaw: state.yaw(),
                v_in,
                v_ca,
                v_ref,
                clearance: world.clearance(state.position, r_u),
                points: cloud.len() as u32,
                points_active: out.diagnostics.points_active as u32,
                clamped: out.diagnostics.clamped,
            };
            rec.filter_step(&sample, v);
            trajectory.push(sample);
            fifo.push_back((t + delay, Command { v_ref, yaw_rate }));
        }
        while let Some(&(t_apply, cmd)) = fifo.front() {
            if t_apply <= t + tick_eps {
                active = cmd;
                fifo.pop_front();
            } else {
                break;
            }
        }
        state = model.step(&state, &active, dt32);
        let t_next = (i + 1) as f64 * dt;
        rec.dynamics_step(
            t_next,
            state.position,
            state.velocity,
            world.clearance(state.position, r_u),
        );
    }

    let metrics = rec.finish();
    let checks = evaluate(&scenario.expect, &metrics, &trajectory, start);
    let result = ScenarioResult {
        name: scenario.name.clone(),
        file: scenario.file.clone(),
        aggregate: if opts.no_filter {
            "none".to_string()
        } else {
            params.aggregate.name().to_string()
        },
        passed: checks.iter().all(|c| c.passed),
        collided: metrics.collided,
        min_clearance_m: metrics.min_clearance_m,
        final_position: metrics.final_position.to_array(),
        final_speed_mps: metrics.final_speed_mps,
        duration_s: steps as f64 * dt,
        checks,
    };
    Run {
        result,
        metrics,
        trajectory,
    }
}
