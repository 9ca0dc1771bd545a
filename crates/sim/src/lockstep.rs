//! The lockstep runner: sensor scan, [`sepf::Filter::step`] and the dynamics
//! step functions called in order on a simulated clock, in one thread.
//! Deterministic: the same scenario, options and seed give the same output
//! bit for bit (no wall clock, no threads whose split could reorder sums:
//! clouds stay below the filter's parallel crossover).
//!
//! # Clock
//! - Dynamics every `lockstep.dt_s` (≤ 10 ms).
//! - Each sensor scans at its own `rate_hz`: a scan is due at the first
//!   dynamics tick at or after `k / rate_hz` (k = 0, 1, ...), so a rate that
//!   does not divide the dynamics rate keeps its mean rate. The filter wakes
//!   at every tick where at least one sensor scanned (with one sensor: at
//!   the sensor rate, as before).
//! - Each reference enters a FIFO and reaches the vehicle
//!   `lockstep.sensor_delay_s` after its scan (the sensor-to-actuation
//!   delay).
//!
//! # Fail-safe rules
//! The filter and the vehicle run the stack's own rules
//! (`sepf_failsafe`): at each scan instant the runner hands the filter the
//! newest cloud, pilot command and vehicle state as contract messages
//! stamped on the simulated clock, and [`MultiSensorFilter`] decides the status
//! and the reference, exactly as in the filter service (a sensor outage,
//! [`RunOptions::sensor_outage_s`], makes it `NoCloud` or `StaleCloud` and
//! brake; a reference is produced when one is due, as the service publishes
//! it). The vehicle holds the latest reference that reached it with
//! [`ReferenceHold`]: zero-order hold while fresh, `v_ref = 0` before the
//! first and once it is stale (the link in the simulation loses nothing,
//! so the hold's timeout covers at least two scan periods).
//!
//! # Several sensors
//! Every sensor of the vehicle scans into its own cloud ([`SensorCloud`]:
//! body-FLU points tagged with the sensor id, its position in the scenario's
//! sensor list, and its coverage) and hands it to the fail-safe layer's
//! [`MultiSensorFilter`] as the filter service does with each
//! `sensor/points` sample: per-sensor sequence and staleness, body box and
//! stray-return debounce ([`Scenario::fail_safe`]), the union of the fresh
//! sensors for the step, and the uncovered-space policy for commanded
//! motion no fresh sensor sees. Every sensor is declared with its coverage
//! (the simulator knows what each one sees), so one that stops takes only
//! its space away; all of them stopping brakes.

//! # Frames
//! The filter works in the vehicle's **heading frame** (body FLU rotated by
//! yaw only, [`sepf::frames`]): the operator's `v_in` is given in it, and the
//! vehicle's body-frame velocity and the cloud (returned by the sensor in
//! the full body frame) are levelled into it by the vehicle's roll and
//! pitch inside the fail-safe layer, as in the filter service. For the point mass,
//! which never tilts, heading and body frame are the same. A tilting
//! quadrotor still sees the world through a tilting sensor (its rays sweep
//! with the attitude), which is the effect worth simulating.
//!
//! # Ground truth
//! After every dynamics step: `World::clearance(position, r_u)`; collision =
//! clearance ≤ 0.

use std::collections::VecDeque;
use std::time::Duration;

use glam::Vec3;
use sepf::{Aggregate, Filter, Params};
use sepf_failsafe::coverage::Coverage;
use sepf_failsafe::filter::{CloudInfo, PublishSchedule, Timed, Timeouts};
use sepf_failsafe::sensors::{MultiSensorFilter, SensorDecl, SensorsConfig};
use sepf_failsafe::vehicle::ReferenceHold;
use sepf_msgs::{
    CloudHeader, OperatorCommand, VelocityReference, COMMAND_FLAG_VALID, FRAME_BODY_FLU,
    STATE_FLAG_COLLIDED, STATE_FLAG_SIMULATED,
};
use serde::Serialize;

use crate::dynamics::VehicleState;
use crate::metrics::{evaluate, Metrics, Recorder, Sample, ScenarioResult, COMMAND_EPS};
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
    /// `(from, to)`, s: the sensor delivers no cloud in `[from, to)` (a
    /// sensor outage, or a late start from 0). The filter still wakes at the
    /// scan instants and applies its rules to the newest cloud it has.
    pub sensor_outage_s: Option<(f64, f64)>,
}

/// The simulated monotonic clock at `t = 0`, ns. Not 0: a stamp of 0 means
/// "never received" to the fail-safe rules.
pub const SIM_CLOCK_START_NS: u64 = 1_000_000_000;

/// The simulated monotonic clock at `t` s.
fn sim_clock_ns(t: f64) -> u64 {
    SIM_CLOCK_START_NS + (t * 1e9).round() as u64
}

/// The vehicle's reference timeout in the sepf-dynamics service, ms (its
/// `--reference-timeout-ms` default); the lockstep hold uses at least this.
pub const VEHICLE_REFERENCE_TIMEOUT_MS: u64 = 200;

/// One sensor's newest cloud in a lockstep run.
#[derive(Debug, Clone)]
pub struct SensorCloud {
    /// The sensor id (`CloudHeader.sensor_id`): its position in the
    /// scenario's sensor list, 0 for a single `[sensor]`.
    pub sensor_id: u32,
    /// What the sensor covers (declared to the filter).
    pub coverage: Coverage,
    /// The returns, body FLU, m (capacity fixed at the sensor's maximum).
    pub points: Vec<Vec3>,
    /// Simulated clock when it was taken, ns (0: never).
    pub stamp_ns: u64,
}

/// A sensor of the vehicle with its scan schedule and newest cloud.
struct SensorStream {
    sensor: Sensor,
    period_s: f64,
    scans: u64,
    cloud: SensorCloud,
}

impl SensorStream {
    /// Whether a scan is due at `t` (s), within `tick_eps`.
    fn due(&self, t: f64, tick_eps: f64) -> bool {
        t + tick_eps >= self.scans as f64 * self.period_s
    }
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

/// Runs `scenario` and evaluates its expectations.
pub fn run_scenario(scenario: &Scenario, opts: &RunOptions) -> ScenarioResult {
    simulate(scenario, opts).result
}

/// What a lockstep run publishes, sample by sample, in the shapes the
/// stack's services publish them: each sensor's cloud, and at each filter
/// wake the command, the vehicle state and (when one is published) the
/// reference. For recording a run (`sepf scenario run --record`); every
/// method has an empty default.
pub trait RunObserver {
    /// A sensor's new cloud: its `sensor/points` header and its points,
    /// body FLU, m.
    fn cloud(&mut self, _header: &CloudHeader, _points: &[Vec3]) {}
    /// The operator command the filter took at this wake.
    fn command(&mut self, _command: &OperatorCommand) {}
    /// The vehicle state the filter took at this wake, with the simulated
    /// clearance and [`STATE_FLAG_SIMULATED`].
    fn state(&mut self, _state: &sepf_msgs::VehicleState) {}
    /// A reference the filter published.
    fn reference(&mut self, _reference: &VelocityReference) {}
}

/// Observes nothing.
impl RunObserver for () {}

/// Runs `scenario`, keeping the metrics and the trajectory.
pub fn simulate(scenario: &Scenario, opts: &RunOptions) -> Run {
    simulate_observed(scenario, opts, &mut ())
}

/// [`simulate`], telling `observer` every sample the run publishes.
pub fn simulate_observed(
    scenario: &Scenario,
    opts: &RunOptions,
    observer: &mut dyn RunObserver,
) -> Run {
    let mut run = Lockstep::new(scenario, opts);
    for i in 0..run.steps {
        run.step(i, observer);
    }
    run.finish()
}

/// One lockstep run between two dynamics ticks: the sensors, the fail-safe
/// filter, the references on their way to the vehicle, the vehicle and what
/// has been measured. [`Lockstep::step`] is one tick of the simulated clock
/// (see the module doc for its order).
struct Lockstep<'s> {
    scenario: &'s Scenario,
    opts: RunOptions,
    /// The filter parameters with the options applied.
    params: Params,
    streams: Vec<SensorStream>,
    /// Dynamics period, s.
    dt: f64,
    /// Dynamics ticks in the run.
    steps: u64,
    /// Tolerance on clock comparisons: far below any step, far above
    /// rounding.
    tick_eps: f64,
    state: VehicleState,
    /// The gap at the current position: measured once per dynamics step
    /// (and at the start), then read by the wake that follows.
    clearance: f32,
    rec: Recorder,
    trajectory: Vec<Sample>,
    guard: MultiSensorFilter,
    schedule: PublishSchedule,
    hold: ReferenceHold,
    /// Published references and when each reaches the vehicle, s.
    fifo: VecDeque<(f64, VelocityReference)>,
    /// Filter wakes so far (the command's and state's `seq` + 1).
    wakes: u64,
    /// A clearance below 0 was seen (sticky, as the dynamics service's
    /// flag).
    collided: bool,
}

impl<'s> Lockstep<'s> {
    /// The run at `t = 0`: every sensor with its seed, the vehicle at rest
    /// at its start pose, the stack's fail-safe rules with their default
    /// timeouts, nothing scanned or published yet.
    fn new(scenario: &'s Scenario, opts: &RunOptions) -> Self {
        let params = effective_params(scenario, opts);
        let streams = sensor_streams(scenario, opts);
        let dt = scenario.lockstep.dt_s;
        // The shortest scan period: the filter's fastest wake-up rate.
        let period = streams
            .iter()
            .map(|s| s.period_s)
            .fold(f64::INFINITY, f64::min);
        let start = scenario.vehicle.start;
        let clearance = scenario.world.clearance(start, params.r_u);
        let timeouts = Timeouts::default();
        let guard = fail_safe_filter(scenario, params, timeouts, &streams);
        Self {
            scenario,
            opts: *opts,
            params,
            dt,
            steps: (scenario.duration_s / dt).round() as u64,
            tick_eps: dt * 1e-6,
            state: VehicleState::at_rest(start, scenario.vehicle.yaw_deg.to_radians()),
            clearance,
            rec: Recorder::new(start, clearance, params.v_max),
            trajectory: Vec::with_capacity((scenario.duration_s / period) as usize + 2),
            guard,
            schedule: PublishSchedule::new(timeouts.refresh_period()),
            hold: ReferenceHold::new(
                Duration::from_millis(VEHICLE_REFERENCE_TIMEOUT_MS)
                    .max(Duration::from_secs_f64(2.0 * period)),
            ),
            fifo: VecDeque::new(),
            wakes: 0,
            collided: false,
            streams,
        }
    }

    /// Dynamics tick `i`: the filter wakes if a sensor is due, the
    /// references whose delay has passed reach the vehicle, the vehicle
    /// moves one `dt`.
    fn step(&mut self, i: u64, observer: &mut dyn RunObserver) {
        let t = i as f64 * self.dt;
        let now_ns = sim_clock_ns(t);
        if self.streams.iter().any(|s| s.due(t, self.tick_eps)) {
            self.wake(t, now_ns, observer);
        }
        self.deliver_references(t, now_ns);
        self.move_vehicle(i, t, now_ns);
    }

    /// A filter wake at `t`: the due sensors scan, the filter takes the
    /// pilot's command and the vehicle's state, and a reference is
    /// published when the schedule says one is due.
    fn wake(&mut self, t: f64, now_ns: u64, observer: &mut dyn RunObserver) {
        self.wakes += 1;
        let new_cloud = self.scan_due(t, now_ns, observer);
        let v_in = self.take_command(t, now_ns, observer);
        self.take_state(now_ns, observer);
        let assessment = self.guard.assess(now_ns);
        if self.schedule.is_due(&assessment, now_ns, new_cloud) {
            self.publish_reference(t, now_ns, v_in, observer);
        }
    }

    /// Every sensor due at `t` counts a scan; outside an outage it scans
    /// from the vehicle's pose and hands the cloud to the filter. Returns
    /// whether a new cloud arrived.
    fn scan_due(&mut self, t: f64, now_ns: u64, observer: &mut dyn RunObserver) -> bool {
        let tick_eps = self.tick_eps;
        let delivering = !self
            .opts
            .sensor_outage_s
            .is_some_and(|(from, to)| t + tick_eps >= from && t < to);
        let mut new_cloud = false;
        for s in self.streams.iter_mut().filter(|s| s.due(t, tick_eps)) {
            s.scans += 1;
            if delivering {
                s.sensor.scan(
                    &self.scenario.world,
                    self.state.position,
                    self.state.orientation,
                    &mut s.cloud.points,
                );
                s.cloud.stamp_ns = now_ns;
                let info = CloudInfo {
                    seq: s.scans - 1,
                    stamp_taken_ns: now_ns,
                    stamp_published_ns: now_ns,
                    received_ns: now_ns,
                    len: s.cloud.points.len(),
                    frame: FRAME_BODY_FLU,
                };
                self.guard.receive(s.cloud.sensor_id, info, &s.cloud.points);
                observer.cloud(&cloud_header(&info, s.cloud.sensor_id), &s.cloud.points);
                new_cloud = true;
            }
        }
        new_cloud
    }

    /// The scenario's pilot command at `t`, as the operator publishes it,
    /// handed to the filter. Returns its `v_in` (the reference's input).
    fn take_command(&mut self, t: f64, now_ns: u64, observer: &mut dyn RunObserver) -> Vec3 {
        let (v_in, yaw_rate) = self.scenario.command_at(t);
        let command = OperatorCommand {
            seq: self.wakes - 1,
            stamp_taken_ns: now_ns,
            stamp_published_ns: now_ns,
            v_in: v_in.to_array(),
            yaw_rate,
            flags: COMMAND_FLAG_VALID,
            ..Default::default()
        };
        observer.command(&command);
        self.guard.set_command(Timed {
            msg: command,
            received_ns: now_ns,
        });
        v_in
    }

    /// The vehicle's state with the measured clearance and the flags, as
    /// the dynamics service publishes it, handed to the filter.
    fn take_state(&mut self, now_ns: u64, observer: &mut dyn RunObserver) {
        let mut state_msg = state_message(&self.state, self.wakes - 1, now_ns);
        state_msg.clearance_m = self.clearance;
        self.collided |= state_msg.clearance_m < 0.0;
        state_msg.flags = STATE_FLAG_SIMULATED
            | if self.collided {
                STATE_FLAG_COLLIDED
            } else {
                0
            };
        observer.state(&state_msg);
        self.guard.set_state(Timed {
            msg: state_msg,
            received_ns: now_ns,
        });
    }

    /// Computes and publishes a reference (`v_in` itself with
    /// [`RunOptions::no_filter`]): recorded as a trajectory sample and put
    /// on its way to the vehicle, which it reaches `sensor_delay_s` later.
    fn publish_reference(
        &mut self,
        t: f64,
        now_ns: u64,
        v_in: Vec3,
        observer: &mut dyn RunObserver,
    ) {
        let computed = self.guard.compute(now_ns).computed;
        self.schedule.published(&computed.assessment, now_ns);
        let out = &computed.output;
        let mut reference = computed.reference;
        if self.opts.no_filter {
            reference.v_ref = v_in.to_array();
            reference.v_ca = [0.0; 3];
        }
        // As the filter service's publisher sets them.
        reference.seq = self.trajectory.len() as u64;
        reference.stamp_published_ns = now_ns;
        observer.reference(&reference);
        let state = &self.state;
        let sample = Sample {
            t,
            position: state.position,
            velocity: state.velocity,
            yaw: state.yaw(),
            v_in,
            v_ca: Vec3::from_array(reference.v_ca),
            v_ref: Vec3::from_array(reference.v_ref),
            clearance: self.clearance,
            points: if computed.assessment.cloud_usable {
                (out.diagnostics.points_used + out.diagnostics.points_skipped) as u32
            } else {
                0
            },
            points_active: out.diagnostics.points_active as u32,
            clamped: out.diagnostics.clamped,
        };
        self.rec.filter_step(&sample, computed.assessment.v);
        self.trajectory.push(sample);
        self.fifo
            .push_back((t + self.scenario.lockstep.sensor_delay_s, reference));
    }

    /// Hands the vehicle's hold every reference whose delay has passed at
    /// `t`, oldest first.
    fn deliver_references(&mut self, t: f64, now_ns: u64) {
        while let Some(&(t_apply, reference)) = self.fifo.front() {
            if t_apply <= t + self.tick_eps {
                self.hold.offer(&reference, now_ns);
                self.fifo.pop_front();
            } else {
                break;
            }
        }
    }

    /// Dynamics tick `i` at `t`: the vehicle follows the held reference for
    /// one `dt`, then the ground truth is measured at its new position.
    fn move_vehicle(&mut self, i: u64, t: f64, now_ns: u64) {
        let (command, _) = self.hold.command_at(now_ns);
        let z_before = self.state.position.z;
        self.state = self
            .scenario
            .vehicle
            .model
            .step(&self.state, &command, self.dt as f32);
        let (v_in_now, _) = self.scenario.command_at(t);
        self.rec.vertical_step(
            v_in_now.z.abs() > COMMAND_EPS,
            self.state.position.z - z_before,
        );
        let t_next = (i + 1) as f64 * self.dt;
        self.clearance = self
            .scenario
            .world
            .clearance(self.state.position, self.params.r_u);
        self.rec.dynamics_step(
            t_next,
            self.state.position,
            self.state.velocity,
            self.clearance,
        );
    }

    /// The run's metrics, its expectations checked, and the trajectory.
    fn finish(self) -> Run {
        let scenario = self.scenario;
        let metrics = self.rec.finish();
        let checks = evaluate(
            &scenario.expect,
            &metrics,
            &self.trajectory,
            scenario.vehicle.start,
        );
        let result = ScenarioResult {
            name: scenario.name.clone(),
            file: scenario.file.clone(),
            aggregate: if self.opts.no_filter {
                "none".to_string()
            } else {
                self.params.aggregate.name().to_string()
            },
            passed: checks.iter().all(|c| c.passed),
            expected_failure: scenario.expected_failure.as_ref().map(|x| x.reason.clone()),
            status: crate::metrics::Status::of(&checks, scenario.expected_failure.as_ref()),
            collided: metrics.collided,
            min_clearance_m: metrics.min_clearance_m,
            final_position: metrics.final_position.to_array(),
            final_speed_mps: metrics.final_speed_mps,
            duration_s: self.steps as f64 * self.dt,
            checks,
        };
        Run {
            result,
            metrics,
            trajectory: self.trajectory,
        }
    }
}

/// Every sensor of `scenario` with its scan period and an empty cloud
/// sized for its fullest scan. With `--seed`, sensor `i` draws from
/// `seed + i`, so two identical sensors do not draw the same noise; sensor
/// 0 keeps the seed as given.
fn sensor_streams(scenario: &Scenario, opts: &RunOptions) -> Vec<SensorStream> {
    scenario
        .sensors
        .iter()
        .enumerate()
        .map(|(i, spec)| {
            let mut sensor =
                Sensor::from_spec(spec).expect("scenario sensors were validated at load");
            if let Some(seed) = opts.seed {
                sensor.reseed(seed.wrapping_add(i as u64));
            }
            let cloud = SensorCloud {
                sensor_id: i as u32,
                coverage: sensor.coverage(),
                points: Vec::with_capacity(sensor.max_points()),
                stamp_ns: 0,
            };
            SensorStream {
                period_s: 1.0 / f64::from(spec.rate_hz),
                sensor,
                scans: 0,
                cloud,
            }
        })
        .collect()
}

/// The stack's fail-safe filter over `params`: every sensor of `streams`
/// declared with its coverage, the scenario's `[fail_safe]` rules, room for
/// every sensor's full scan.
fn fail_safe_filter(
    scenario: &Scenario,
    params: Params,
    timeouts: Timeouts,
    streams: &[SensorStream],
) -> MultiSensorFilter {
    // Both were validated when the scenario was loaded.
    let filter = Filter::new(params).expect("scenario filter parameters were validated at load");
    let sensors_config = SensorsConfig {
        sensors: streams
            .iter()
            .map(|s| SensorDecl {
                id: s.cloud.sensor_id,
                coverage: Some(s.cloud.coverage),
            })
            .collect(),
        uncovered: scenario.fail_safe.uncovered,
        body_box: scenario.fail_safe.body_box,
        stray: scenario.fail_safe.stray,
    };
    let max_points = streams
        .iter()
        .map(|s| s.sensor.max_points())
        .sum::<usize>()
        .max(1);
    MultiSensorFilter::new(filter, timeouts, max_points, &sensors_config)
        .expect("scenario sensors and [fail_safe] were validated at load")
}

/// The `sensor/points` header of a cloud the filter received as `info`,
/// as the sensor service publishes it.
fn cloud_header(info: &CloudInfo, sensor_id: u32) -> CloudHeader {
    CloudHeader {
        seq: info.seq,
        stamp_taken_ns: info.stamp_taken_ns,
        stamp_published_ns: info.stamp_published_ns,
        num_points: info.len as u32,
        sensor_id,
        frame: info.frame,
        flags: 0,
    }
}

/// The `vehicle/state` message of a simulated state, as the dynamics service
/// publishes it (what the filter's rules read: stamp, attitude, body-frame
/// velocity).
fn state_message(state: &VehicleState, seq: u64, now_ns: u64) -> sepf_msgs::VehicleState {
    sepf_msgs::VehicleState {
        seq,
        stamp_taken_ns: now_ns,
        stamp_published_ns: now_ns,
        position: state.position.as_dvec3().to_array(),
        orientation: state.orientation.to_array(),
        velocity_body: state.body_velocity().to_array(),
        yaw_rate: state.yaw_rate,
        ..Default::default()
    }
}
