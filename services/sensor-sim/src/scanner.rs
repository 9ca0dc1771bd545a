//! The sensor service's logic without IPC: keep the latest vehicle pose and
//! scan the scenario world from it with [`Sensor::scan`], the function the
//! lockstep runner calls, into a buffer allocated once.
//!
//! # Frame
//! Points are what [`Sensor::scan`] returns: the vehicle **body FLU** frame
//! (after the sensor's mounting transform), `CloudHeader::frame = 0`. They
//! are *not* levelled by the vehicle's roll and pitch: that is the
//! consumer's job, with the attitude of `vehicle/state` (the filter's
//! fail-safe layer does it, `sepf_failsafe::filter::tilt_of`, in the stack
//! and in the lockstep runner alike). For the point mass, which never
//! tilts, the two are the same bit for bit.
//!
//! # Stamp
//! `stamp_taken_ns` of a cloud is the `stamp_taken_ns` of the vehicle state
//! whose pose it was scanned from: the cloud shows the world as seen from
//! that pose, so it is as old as that pose (the age the filter's staleness
//! check and the end-to-end latency should see). Before any state arrived,
//! the scan uses the scenario's start pose and is stamped with the scan
//! time.

use glam::{Quat, Vec3};
use sepf_msgs::VehicleState;
use sepf_sim::{Scenario, Sensor, World};

/// Where the pose of the next scan comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseSource {
    /// The scenario's start pose (no vehicle state received yet).
    Start,
    /// The vehicle state with this `seq`.
    State(u64),
}

/// The pose scans are taken from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Vehicle centre, world ENU, m.
    pub position: Vec3,
    /// Body → world, unit quaternion.
    pub orientation: Quat,
    /// The state's `stamp_taken_ns` (0 for the start pose).
    pub stamp_ns: u64,
    /// Where it came from.
    pub source: PoseSource,
}

/// A vehicle state that cannot be a pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PoseError {
    /// A non-finite position or orientation component.
    #[error("non-finite position or orientation")]
    NonFinite,
    /// The orientation quaternion has (nearly) zero length.
    #[error("zero-length orientation quaternion")]
    ZeroQuaternion,
}

/// Converts a `vehicle/state` into a scan pose (position to f32, the
/// quaternion normalised).
pub fn pose_from_state(state: &VehicleState) -> Result<Pose, PoseError> {
    let p = state.position;
    let q = state.orientation_quat();
    if !p.iter().all(|c| c.is_finite()) || !q.is_finite() {
        return Err(PoseError::NonFinite);
    }
    let len = q.length();
    if len < 1e-3 {
        return Err(PoseError::ZeroQuaternion);
    }
    Ok(Pose {
        position: Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32),
        orientation: q / len,
        stamp_ns: state.stamp_taken_ns,
        source: PoseSource::State(state.seq),
    })
}

/// One scan's result, borrowed from the service's buffer.
#[derive(Debug)]
pub struct Scan<'a> {
    /// The points to publish (at most `max_points`), body FLU, m.
    pub points: &'a [Vec3],
    /// Points the sensor returned beyond `max_points`, dropped.
    pub truncated: usize,
    /// The cloud's `stamp_taken_ns` (see the module docs).
    pub stamp_taken_ns: u64,
    /// The pose it was taken from.
    pub pose: Pose,
    /// The sensor's id (the cloud's `sensor_id`).
    pub sensor_id: u32,
}

/// The simulated sensor of the service.
#[derive(Debug)]
pub struct SensorSim<'w> {
    sensor: Sensor,
    sensor_id: u32,
    world: &'w World,
    cloud: Vec<Vec3>,
    max_points: usize,
    pose: Pose,
}

impl<'w> SensorSim<'w> {
    /// The scenario's sensor `sensor_id` (its position in
    /// `scenario.sensors`) in its world, starting at its start pose; clouds
    /// are cut to `max_points` (`None`: the sensor's ray count, the most a
    /// scan can return). Noise and dropout draw from the spec's `seed`, as
    /// in the lockstep runner without `--seed`.
    ///
    /// # Panics
    /// If `sensor_id` is not a sensor of the scenario (the config checks
    /// it first).
    pub fn new(
        scenario: &'w Scenario,
        sensor_id: u32,
        max_points: Option<usize>,
    ) -> Result<Self, sepf_sim::world::SpecError> {
        let spec = &scenario.sensors[sensor_id as usize];
        let sensor = Sensor::from_spec(spec)?;
        let rays = sensor.ray_count();
        Ok(Self {
            // Every ray, the spurious returns and the self returns: a scan
            // never grows it.
            cloud: Vec::with_capacity(sensor.max_points()),
            max_points: max_points.unwrap_or(rays),
            sensor,
            sensor_id,
            world: &scenario.world,
            pose: Pose {
                position: scenario.vehicle.start,
                orientation: Quat::from_rotation_z(scenario.vehicle.yaw_deg.to_radians()),
                stamp_ns: 0,
                source: PoseSource::Start,
            },
        })
    }

    /// The sensor (ray count, spec).
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// The sensor's id: its position in the scenario's sensors, the clouds'
    /// `sensor_id`.
    pub fn sensor_id(&self) -> u32 {
        self.sensor_id
    }

    /// The largest cloud published.
    pub fn max_points(&self) -> usize {
        self.max_points
    }

    /// The pose the next scan uses.
    pub fn pose(&self) -> &Pose {
        &self.pose
    }

    /// Uses `state`'s pose for the following scans (latest wins); a state
    /// that is no pose is refused and the previous pose kept.
    pub fn set_state(&mut self, state: &VehicleState) -> Result<(), PoseError> {
        self.pose = pose_from_state(state)?;
        Ok(())
    }

    /// Scans from the current pose at `now_ns` (the stamp when the pose is
    /// the start pose). No allocation: the buffer was sized for the most
    /// points a scan gives (rays, spurious returns, self returns).
    pub fn scan(&mut self, now_ns: u64) -> Scan<'_> {
        self.sensor.scan(
            self.world,
            self.pose.position,
            self.pose.orientation,
            &mut self.cloud,
        );
        let n = self.cloud.len().min(self.max_points);
        let stamp_taken_ns = match self.pose.source {
            PoseSource::State(_) if self.pose.stamp_ns != 0 => self.pose.stamp_ns,
            _ => now_ns,
        };
        Scan {
            points: &self.cloud[..n],
            truncated: self.cloud.len() - n,
            stamp_taken_ns,
            pose: self.pose,
            sensor_id: self.sensor_id,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sepf_sim::resolve::load_scenario_arg;

    fn state_at(position: [f64; 3], yaw: f32, stamp: u64) -> VehicleState {
        VehicleState {
            seq: 9,
            stamp_taken_ns: stamp,
            position,
            orientation: Quat::from_rotation_z(yaw).to_array(),
            ..Default::default()
        }
    }

    #[test]
    fn scans_equal_a_direct_scan_from_the_same_pose() {
        let s = load_scenario_arg("builtin:head_on").unwrap();
        let mut sim = SensorSim::new(&s, 0, None).unwrap();
        assert_eq!(sim.max_points(), 180 * 15);
        let mut direct = Sensor::from_spec(&s.sensor).unwrap();
        let mut expect = Vec::new();

        // Start pose, stamped with the scan time.
        let scan = sim.scan(123);
        assert_eq!(scan.pose.source, PoseSource::Start);
        assert_eq!(scan.stamp_taken_ns, 123);
        direct.scan(&s.world, s.vehicle.start, Quat::IDENTITY, &mut expect);
        assert_eq!(scan.points, &expect[..]);
        assert!(
            expect.is_empty(),
            "the wall 16 m ahead is beyond the 10 m range"
        );

        // A state's pose, stamped with the state's time.
        sim.set_state(&state_at([10.0, 1.0, 1.5], 0.4, 777))
            .unwrap();
        let capacity = sim.cloud.capacity();
        let scan = sim.scan(999);
        assert_eq!(scan.stamp_taken_ns, 777);
        assert_eq!(scan.pose.source, PoseSource::State(9));
        direct.scan(
            &s.world,
            Vec3::new(10.0, 1.0, 1.5),
            Quat::from_rotation_z(0.4),
            &mut expect,
        );
        assert!(!expect.is_empty(), "the wall 6 m ahead is in range");
        assert_eq!(scan.points.len(), expect.len());
        assert_eq!(scan.points, &expect[..]);
        assert_eq!(sim.cloud.capacity(), capacity, "no reallocation");
    }

    #[test]
    fn the_buffer_holds_spurious_and_self_returns_too() {
        // A lidar with spurious and self returns inside a closed room: every
        // ray hits, the fullest cloud there is.
        let text = include_str!("../tests/fixtures/boxed_room.toml");
        let s =
            Scenario::from_toml_str(text, "boxed_room.toml", std::path::Path::new(".")).unwrap();
        let mut sim = SensorSim::new(&s, 0, None).unwrap();
        let rays = sim.sensor().ray_count();
        assert_eq!(sim.sensor().max_points(), rays + 64 + 2);
        let capacity = sim.cloud.capacity();
        assert!(capacity >= sim.sensor().max_points());
        let mut most = 0;
        for k in 0..20 {
            sim.set_state(&state_at([k as f64 * 0.05, 0.0, 1.5], 0.0, 1))
                .unwrap();
            sim.scan(2);
            // The whole scan (the cloud published is cut to max_points).
            most = most.max(sim.cloud.len());
        }
        assert!(
            most > rays,
            "every ray and more: {most} points of {rays} rays"
        );
        assert_eq!(sim.cloud.capacity(), capacity, "no reallocation");
    }

    #[test]
    fn clouds_are_cut_to_max_points() {
        let s = load_scenario_arg("builtin:head_on").unwrap();
        let mut sim = SensorSim::new(&s, 0, Some(100)).unwrap();
        sim.set_state(&state_at([10.0, 0.0, 1.5], 0.0, 1)).unwrap();
        let scan = sim.scan(2);
        assert_eq!(scan.points.len(), 100);
        assert!(scan.truncated > 0);
    }

    #[test]
    fn a_broken_state_keeps_the_previous_pose() {
        let s = load_scenario_arg("builtin:head_on").unwrap();
        let mut sim = SensorSim::new(&s, 0, None).unwrap();
        sim.set_state(&state_at([1.0, 2.0, 3.0], 0.0, 5)).unwrap();
        let mut bad = state_at([f64::NAN, 0.0, 0.0], 0.0, 6);
        assert_eq!(sim.set_state(&bad), Err(PoseError::NonFinite));
        bad.position = [0.0; 3];
        bad.orientation = [0.0; 4];
        assert_eq!(sim.set_state(&bad), Err(PoseError::ZeroQuaternion));
        assert_eq!(sim.pose().position, Vec3::new(1.0, 2.0, 3.0));
        // A non-unit quaternion is normalised.
        let mut scaled = state_at([0.0; 3], 0.3, 7);
        scaled.orientation = (Quat::from_rotation_z(0.3) * 2.0).to_array();
        sim.set_state(&scaled).unwrap();
        assert!((sim.pose().orientation.length() - 1.0).abs() < 1e-6);
    }
}
