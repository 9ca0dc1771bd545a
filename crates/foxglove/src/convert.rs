//! Contract samples → encoded Foxglove messages ([`Converter`]).

use std::collections::BTreeMap;

use foxglove::messages as fx;
use foxglove::Encode;
use glam::{Quat, Vec3};
use serde_json::{json, Value};

use sepf::{Params, StepSetup};
use sepf_msgs::{
    CloudHeader, Heartbeat, HeartbeatState, OperatorCommand, TopicId, VehicleState,
    VelocityReference, COMMAND_FLAG_VALID, LIMITING_COMMAND, LIMITING_MOTION, NO_SEQ,
    REFERENCE_FLAG_CLAMPED, REFERENCE_FLAG_COMMAND_ACTIVE, REFERENCE_FLAG_COMMAND_CLAMPED,
    REFERENCE_FLAG_MOTION_ACTIVE, REFERENCE_FLAG_REFERENCE_CLAMPED, REFERENCE_FLAG_SENSOR_MISSING,
    REFERENCE_FLAG_UNCOVERED, REFERENCE_FLAG_UNCOVERED_LIMITED, STATE_FLAG_COLLIDED,
    STATE_FLAG_SIMULATED,
};

use crate::contract::{from_bytes, split_cloud, POINT_BYTES};
use crate::surfaces::surface_mesh;
use crate::{FoxgloveChannel, BODY_FRAME, WORLD_FRAME};

/// The SEPF surfaces on [`FoxgloveChannel::Surfaces`]: drawn from each
/// reference's `v_in` and the latest state's velocity with these
/// parameters, at most once per `min_period_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceOptions {
    /// The filter's parameters (they shape the surfaces).
    pub params: Params,
    /// Shortest time between two surface messages, ns of sample time.
    pub min_period_ns: u64,
}

/// What was last seen of one process on `stack/health`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ProcessSeen {
    pid: u32,
    state: u32,
    lost: u64,
}

/// Turns contract samples into Foxglove messages. Keeps what some
/// messages need from earlier samples: the latest velocity (for the
/// surfaces) and what each process's heartbeat said last (a log line is
/// written when that changes, not at every beat).
#[derive(Debug, Default)]
pub struct Converter {
    buffer: Vec<u8>,
    processes: BTreeMap<String, ProcessSeen>,
    velocity: Vec3,
    surfaces: Option<SurfaceOptions>,
    last_surfaces_ns: Option<u64>,
}

/// A `Timestamp` of monotonic nanoseconds.
pub(crate) fn timestamp(ns: u64) -> fx::Timestamp {
    fx::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// A JSON number, `null` when not finite (JSON has no NaN).
fn number(x: f32) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> fx::Color {
    fx::Color { r, g, b, a }
}

fn vector3(v: Vec3) -> fx::Vector3 {
    fx::Vector3 {
        x: v.x as f64,
        y: v.y as f64,
        z: v.z as f64,
    }
}

fn quaternion(q: Quat) -> fx::Quaternion {
    fx::Quaternion {
        x: q.x as f64,
        y: q.y as f64,
        z: q.z as f64,
        w: q.w as f64,
    }
}

/// The pose at the frame's origin, unrotated.
fn identity_pose() -> fx::Pose {
    fx::Pose {
        position: Some(vector3(Vec3::ZERO)),
        orientation: Some(quaternion(Quat::IDENTITY)),
    }
}

/// One mesh in its entity's frame: `vertices`, m, and `indices` three per
/// triangle, in one colour.
pub(crate) fn triangle_list(
    vertices: &[Vec3],
    indices: Vec<u32>,
    rgba: fx::Color,
) -> fx::TriangleListPrimitive {
    fx::TriangleListPrimitive {
        pose: Some(identity_pose()),
        points: vertices
            .iter()
            .map(|p| fx::Point3 {
                x: p.x as f64,
                y: p.y as f64,
                z: p.z as f64,
            })
            .collect(),
        color: Some(rgba),
        colors: Vec::new(),
        indices,
    }
}

/// An arrow from the body origin along `v` (1 m per m/s); `None` for a
/// vector too short to draw.
fn arrow(v: Vec3, rgba: fx::Color) -> Option<fx::ArrowPrimitive> {
    let length = v.length();
    if !length.is_finite() || length < 1e-3 {
        return None;
    }
    let head = (0.3 * length).min(0.15) as f64;
    Some(fx::ArrowPrimitive {
        pose: Some(fx::Pose {
            position: Some(vector3(Vec3::ZERO)),
            // A Foxglove arrow points along its pose's +x.
            orientation: Some(quaternion(Quat::from_rotation_arc(Vec3::X, v / length))),
        }),
        shaft_length: length as f64 - head,
        shaft_diameter: 0.03,
        head_length: head,
        head_diameter: 0.08,
        color: Some(rgba),
    })
}

/// Label of an arrow, at its tip.
fn label(v: Vec3, text: String, rgba: fx::Color) -> fx::TextPrimitive {
    fx::TextPrimitive {
        pose: Some(fx::Pose {
            position: Some(vector3(v + Vec3::new(0.0, 0.0, 0.1))),
            orientation: Some(quaternion(Quat::IDENTITY)),
        }),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: Some(rgba),
        text,
    }
}

fn flag_names(flags: u32, names: &[(u32, &str)]) -> Value {
    Value::Object(
        names
            .iter()
            .map(|(bit, name)| ((*name).to_owned(), json!(flags & bit != 0)))
            .collect(),
    )
}

fn seq_or_null(seq: u64) -> Value {
    if seq == NO_SEQ {
        Value::Null
    } else {
        json!(seq)
    }
}

/// The `/sepf/reference` message of `r`.
pub(crate) fn reference_json(r: &VelocityReference) -> Value {
    let v = |a: [f32; 3]| Vec3::from_array(a);
    let status = r.status();
    let latency_ms = (r.cloud_stamp_taken_ns != 0
        && r.stamp_published_ns >= r.cloud_stamp_taken_ns)
        .then(|| (r.stamp_published_ns - r.cloud_stamp_taken_ns) as f64 * 1e-6);
    json!({
        "seq": r.seq,
        "stamp_taken_ns": r.stamp_taken_ns,
        "stamp_published_ns": r.stamp_published_ns,
        "status": match status {
            Ok(s) => s.as_str().to_owned(),
            Err(raw) => format!("unknown({raw})"),
        },
        "braking": status.map(|s| s.is_braking()).unwrap_or(true),
        "v_ref": r.v_ref.map(number),
        "v_ca": r.v_ca.map(number),
        "v_in": r.v_in.map(number),
        "speed_ref": number(v(r.v_ref).length()),
        "speed_in": number(v(r.v_in).length()),
        "speed_ca": number(v(r.v_ca).length()),
        "yaw_rate": number(r.yaw_rate),
        "nearest_distance_m": number(r.nearest_distance_m),
        "limiting_direction": r.limiting_direction.map(number),
        "limiting_strength": number(r.limiting_strength),
        "limiting_sepf": match r.limiting_sepf {
            LIMITING_COMMAND => "command",
            LIMITING_MOTION => "motion",
            _ => "none",
        },
        "d_min_m": number(r.d_min_m),
        "points": {
            "used": r.points_used,
            "skipped": r.points_skipped,
            "skipped_nonfinite": r.skipped_nonfinite,
            "skipped_far": r.skipped_far,
            "skipped_origin": r.skipped_origin,
            "active": r.points_active,
            "truncated": r.points_truncated,
        },
        "flags": flag_names(r.flags, &[
            (REFERENCE_FLAG_CLAMPED, "clamped"),
            (REFERENCE_FLAG_COMMAND_CLAMPED, "command_clamped"),
            (REFERENCE_FLAG_REFERENCE_CLAMPED, "reference_clamped"),
            (REFERENCE_FLAG_COMMAND_ACTIVE, "command_active"),
            (REFERENCE_FLAG_MOTION_ACTIVE, "motion_active"),
            (REFERENCE_FLAG_UNCOVERED, "uncovered"),
            (REFERENCE_FLAG_UNCOVERED_LIMITED, "uncovered_limited"),
            (REFERENCE_FLAG_SENSOR_MISSING, "sensor_missing"),
        ]),
        "inputs": {
            "cloud_seq": seq_or_null(r.cloud_seq),
            "command_seq": seq_or_null(r.command_seq),
            "state_seq": seq_or_null(r.state_seq),
            "cloud_stamp_taken_ns": r.cloud_stamp_taken_ns,
        },
        "compute_ms": r.compute_ns as f64 * 1e-6,
        "latency_ms": latency_ms,
    })
}

impl Converter {
    /// A converter without SEPF surfaces.
    pub fn new() -> Self {
        Self::default()
    }

    /// A converter that also draws the SEPF surfaces.
    pub fn with_surfaces(options: SurfaceOptions) -> Self {
        Self {
            surfaces: Some(options),
            ..Self::default()
        }
    }

    /// Converts one sample of `topic`, given as its exact contract bytes
    /// (for `sensor/points` the header then the points), calling `emit`
    /// with each encoded message. A sample whose bytes do not have the
    /// contract's size emits nothing.
    pub fn convert(
        &mut self,
        topic: TopicId,
        bytes: &[u8],
        emit: &mut dyn FnMut(FoxgloveChannel, &[u8]),
    ) {
        match topic {
            TopicId::SensorPoints => {
                if let Some((header, points)) = split_cloud(bytes) {
                    self.cloud(&header, points, emit);
                }
            }
            TopicId::OperatorCommand => {
                if let Some(c) = from_bytes::<OperatorCommand>(bytes) {
                    self.command(&c, emit);
                }
            }
            TopicId::VehicleState => {
                if let Some(s) = from_bytes::<VehicleState>(bytes) {
                    self.state(&s, emit);
                }
            }
            TopicId::FilterReference => {
                if let Some(r) = from_bytes::<VelocityReference>(bytes) {
                    self.reference(&r, emit);
                }
            }
            TopicId::StackHealth => {
                if let Some(h) = from_bytes::<Heartbeat>(bytes) {
                    self.heartbeat(&h, emit);
                }
            }
        }
    }

    /// Encodes `message` into the reused buffer and emits it.
    fn emit_encoded<M: Encode>(
        &mut self,
        channel: FoxgloveChannel,
        message: &M,
        emit: &mut dyn FnMut(FoxgloveChannel, &[u8]),
    ) {
        self.buffer.clear();
        // Encoding into a growing Vec cannot run out of room.
        if message.encode(&mut self.buffer).is_ok() {
            emit(channel, &self.buffer);
        }
    }

    fn emit_json(
        &mut self,
        channel: FoxgloveChannel,
        value: &Value,
        emit: &mut dyn FnMut(FoxgloveChannel, &[u8]),
    ) {
        self.buffer.clear();
        if serde_json::to_writer(&mut self.buffer, value).is_ok() {
            emit(channel, &self.buffer);
        }
    }

    /// `foxglove.PointCloud` of a cloud: the contract's points are already
    /// `f32 x, y, z` at a stride of 12, so they become the message's data
    /// as they are.
    pub fn cloud(
        &mut self,
        header: &CloudHeader,
        points: &[u8],
        emit: &mut dyn FnMut(FoxgloveChannel, &[u8]),
    ) {
        let field = |name: &str, offset: u32| fx::PackedElementField {
            name: name.to_owned(),
            offset,
            r#type: fx::packed_element_field::NumericType::Float32 as i32,
        };
        // Everything but the data, then the data appended as field 6
        // (`bytes data = 6`): protobuf takes fields in any order, and this
        // writes the points once, straight from the sample, instead of
        // copying them into a `Bytes` first.
        let head = fx::PointCloud {
            timestamp: Some(timestamp(header.stamp_taken_ns)),
            frame_id: BODY_FRAME.to_owned(),
            pose: Some(identity_pose()),
            point_stride: POINT_BYTES as u32,
            fields: vec![field("x", 0), field("y", 4), field("z", 8)],
            data: Default::default(),
        };
        self.buffer.clear();
        if head.encode(&mut self.buffer).is_err() {
            return;
        }
        self.buffer.push((6 << 3) | 2);
        let mut len = points.len() as u64;
        while len >= 0x80 {
            self.buffer.push((len as u8) | 0x80);
            len >>= 7;
        }
        self.buffer.push(len as u8);
        self.buffer.extend_from_slice(points);
        emit(
            FoxgloveChannel::Cloud {
                sensor_id: header.sensor_id,
            },
            &self.buffer,
        );
    }

    fn command(&mut self, c: &OperatorCommand, emit: &mut dyn FnMut(FoxgloveChannel, &[u8])) {
        let value = json!({
            "seq": c.seq,
            "stamp_taken_ns": c.stamp_taken_ns,
            "stamp_published_ns": c.stamp_published_ns,
            "v_in": c.v_in.map(number),
            "speed": number(Vec3::from_array(c.v_in).length()),
            "yaw_rate": number(c.yaw_rate),
            "valid": c.flags & COMMAND_FLAG_VALID != 0,
        });
        self.emit_json(FoxgloveChannel::Command, &value, emit);
    }

    fn state(&mut self, s: &VehicleState, emit: &mut dyn FnMut(FoxgloveChannel, &[u8])) {
        let velocity = Vec3::from_array(s.velocity_body);
        if velocity.is_finite() {
            self.velocity = velocity;
        }
        let transforms = fx::FrameTransforms {
            transforms: vec![fx::FrameTransform {
                timestamp: Some(timestamp(s.stamp_taken_ns)),
                parent_frame_id: WORLD_FRAME.to_owned(),
                child_frame_id: BODY_FRAME.to_owned(),
                translation: Some(fx::Vector3 {
                    x: s.position[0],
                    y: s.position[1],
                    z: s.position[2],
                }),
                rotation: Some(quaternion(s.orientation_quat())),
            }],
        };
        self.emit_encoded(FoxgloveChannel::Transforms, &transforms, emit);
        let value = json!({
            "seq": s.seq,
            "stamp_taken_ns": s.stamp_taken_ns,
            "stamp_published_ns": s.stamp_published_ns,
            "position": s.position,
            "orientation": s.orientation.map(number),
            "velocity_body": s.velocity_body.map(number),
            "speed": number(velocity.length()),
            "yaw_rate": number(s.yaw_rate),
            "clearance_m": number(s.clearance_m),
            "collided": s.flags & STATE_FLAG_COLLIDED != 0,
            "simulated": s.flags & STATE_FLAG_SIMULATED != 0,
            "reference_seq": seq_or_null(s.reference_seq),
        });
        self.emit_json(FoxgloveChannel::Vehicle, &value, emit);
    }

    fn reference(&mut self, r: &VelocityReference, emit: &mut dyn FnMut(FoxgloveChannel, &[u8])) {
        let stamp = Some(timestamp(r.stamp_taken_ns));
        let (v_in, v_ref, v_ca) = (
            Vec3::from_array(r.v_in),
            Vec3::from_array(r.v_ref),
            Vec3::from_array(r.v_ca),
        );
        let blue = color(0.2, 0.45, 1.0, 1.0);
        let green = color(0.1, 0.8, 0.2, 1.0);
        let red = color(0.95, 0.2, 0.15, 1.0);
        let mut entity = fx::SceneEntity {
            timestamp: stamp,
            frame_id: BODY_FRAME.to_owned(),
            id: "velocities".to_owned(),
            frame_locked: true,
            ..Default::default()
        };
        for (v, rgba, name) in [
            (v_in, blue, "v_in"),
            (v_ref, green, "v_ref"),
            (v_ca, red, "v_ca"),
        ] {
            if let Some(a) = arrow(v, rgba) {
                entity.arrows.push(a);
                entity
                    .texts
                    .push(label(v, format!("{name} {:.2} m/s", v.length()), rgba));
            }
        }
        let update = fx::SceneUpdate {
            deletions: Vec::new(),
            entities: vec![entity],
        };
        self.emit_encoded(FoxgloveChannel::Velocities, &update, emit);
        let value = reference_json(r);
        self.emit_json(FoxgloveChannel::Reference, &value, emit);
        self.surfaces(r, emit);
    }

    /// The SEPF surfaces of the step that made `r` (its `v_in`, the latest
    /// velocity), when enabled and due.
    fn surfaces(&mut self, r: &VelocityReference, emit: &mut dyn FnMut(FoxgloveChannel, &[u8])) {
        let Some(options) = self.surfaces else {
            return;
        };
        if let Some(last) = self.last_surfaces_ns {
            if r.stamp_taken_ns < last.saturating_add(options.min_period_ns)
                && r.stamp_taken_ns >= last
            {
                return;
            }
        }
        self.last_surfaces_ns = Some(r.stamp_taken_ns);
        let setup = StepSetup::new(&options.params, self.velocity, Vec3::from_array(r.v_in));
        let mut entity = fx::SceneEntity {
            timestamp: Some(timestamp(r.stamp_taken_ns)),
            frame_id: BODY_FRAME.to_owned(),
            id: "sepf".to_owned(),
            frame_locked: true,
            ..Default::default()
        };
        for sepf in setup.sepfs() {
            for (surface, rgba) in [
                (&sepf.inner, color(0.95, 0.2, 0.15, 0.35)),
                (&sepf.outer, color(1.0, 0.7, 0.1, 0.12)),
            ] {
                let mesh = surface_mesh(sepf, surface, options.params.n);
                entity
                    .triangles
                    .push(triangle_list(&mesh.vertices, mesh.indices, rgba));
            }
        }
        let update = fx::SceneUpdate {
            deletions: Vec::new(),
            entities: vec![entity],
        };
        self.emit_encoded(FoxgloveChannel::Surfaces, &update, emit);
    }

    /// A `foxglove.Log` line when a process is seen first, changes state,
    /// or reports samples lost since its last beat.
    fn heartbeat(&mut self, h: &Heartbeat, emit: &mut dyn FnMut(FoxgloveChannel, &[u8])) {
        let name = h.process_id_str().unwrap_or("?").to_owned();
        let lost: u64 = h.lost.iter().sum();
        let seen = ProcessSeen {
            pid: h.pid,
            state: h.state,
            lost,
        };
        let before = self.processes.insert(name.clone(), seen);
        let state = match h.state() {
            Ok(HeartbeatState::Starting) => "starting",
            Ok(HeartbeatState::Ready) => "ready",
            Ok(HeartbeatState::Stopping) => "stopping",
            Err(_) => "in an unknown state",
        };
        use fx::log::Level;
        let (level, message) = match before {
            None => (Level::Info, format!("{name} (pid {}) is {state}", h.pid)),
            Some(b) if b.pid != h.pid => (
                Level::Warning,
                format!("{name} restarted: pid {} → {}, {state}", b.pid, h.pid),
            ),
            Some(b) if b.state != h.state => {
                let level = if h.state == HeartbeatState::Stopping as u32 {
                    Level::Warning
                } else {
                    Level::Info
                };
                (level, format!("{name} (pid {}) is {state}", h.pid))
            }
            Some(b) if lost > b.lost => (
                Level::Warning,
                format!(
                    "{name} (pid {}) lost {} samples ({} in all)",
                    h.pid,
                    lost - b.lost,
                    lost
                ),
            ),
            Some(_) => return,
        };
        let log = fx::Log {
            timestamp: Some(timestamp(h.stamp_taken_ns)),
            level: level as i32,
            message,
            name,
            file: String::new(),
            line: 0,
        };
        self.emit_encoded(FoxgloveChannel::Log, &log, emit);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;

    fn collect(
        converter: &mut Converter,
        topic: TopicId,
        bytes: &[u8],
    ) -> Vec<(FoxgloveChannel, Vec<u8>)> {
        let mut out = Vec::new();
        converter.convert(topic, bytes, &mut |c, d| out.push((c, d.to_vec())));
        out
    }

    fn bytes_of<T: Copy>(value: &T) -> Vec<u8> {
        // SAFETY: test payloads are the contract's `#[repr(C)]` types
        // without padding.
        unsafe {
            std::slice::from_raw_parts((value as *const T).cast::<u8>(), std::mem::size_of::<T>())
        }
        .to_vec()
    }

    #[test]
    fn a_cloud_becomes_a_point_cloud_with_the_same_points_in_the_body_frame() {
        let header = CloudHeader {
            seq: 4,
            stamp_taken_ns: 3_500_000_001,
            num_points: 2,
            sensor_id: 1,
            ..Default::default()
        };
        let points: Vec<u8> = [1.5f32, -2.0, 0.25, 7.0, 8.0, -9.0]
            .iter()
            .flat_map(|f| f.to_le_bytes())
            .collect();
        let mut bytes = bytes_of(&header);
        bytes.extend_from_slice(&points);
        let out = collect(&mut Converter::new(), TopicId::SensorPoints, &bytes);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].0, FoxgloveChannel::Cloud { sensor_id: 1 });
        let cloud = fx::PointCloud::decode(out[0].1.as_slice()).unwrap();
        assert_eq!(cloud.frame_id, BODY_FRAME);
        assert_eq!(cloud.point_stride, 12);
        assert_eq!(&cloud.data[..], &points[..]);
        assert_eq!(cloud.fields.len(), 3);
        assert_eq!(cloud.fields[2].name, "z");
        assert_eq!(cloud.fields[2].offset, 8);
        let t = cloud.timestamp.unwrap();
        assert_eq!((t.sec(), t.nsec()), (3, 500_000_001));
    }

    #[test]
    fn a_large_cloud_keeps_every_byte() {
        // 100k points: the data length takes a three-byte varint.
        let points: Vec<u8> = (0..300_000u32)
            .flat_map(|i| (i as f32 * 0.001).to_le_bytes())
            .collect();
        let header = CloudHeader {
            num_points: 100_000,
            ..Default::default()
        };
        let mut out = Vec::new();
        Converter::new().cloud(&header, &points, &mut |_, d| out = d.to_vec());
        let cloud = fx::PointCloud::decode(out.as_slice()).unwrap();
        assert_eq!(cloud.data.len(), points.len());
        assert_eq!(&cloud.data[..], &points[..]);
    }

    #[test]
    fn a_state_becomes_the_body_pose_in_the_world_and_readable_json() {
        let q = Quat::from_rotation_z(0.5);
        let state = VehicleState {
            seq: 9,
            stamp_taken_ns: 10,
            position: [1.0, -2.0, 1.5],
            orientation: q.to_array(),
            velocity_body: [0.5, 0.0, 0.0],
            clearance_m: f32::NAN,
            flags: STATE_FLAG_COLLIDED,
            reference_seq: NO_SEQ,
            ..Default::default()
        };
        let out = collect(
            &mut Converter::new(),
            TopicId::VehicleState,
            &bytes_of(&state),
        );
        assert_eq!(out[0].0, FoxgloveChannel::Transforms);
        let tf = fx::FrameTransforms::decode(out[0].1.as_slice()).unwrap();
        let t = &tf.transforms[0];
        assert_eq!(
            (t.parent_frame_id.as_str(), t.child_frame_id.as_str()),
            (WORLD_FRAME, BODY_FRAME)
        );
        assert_eq!(t.translation.as_ref().unwrap().y, -2.0);
        assert!((t.rotation.as_ref().unwrap().z - q.z as f64).abs() < 1e-7);
        assert_eq!(out[1].0, FoxgloveChannel::Vehicle);
        let json: Value = serde_json::from_slice(&out[1].1).unwrap();
        assert_eq!(json["clearance_m"], Value::Null);
        assert_eq!(json["collided"], true);
        assert_eq!(json["reference_seq"], Value::Null);
        assert!((json["speed"].as_f64().unwrap() - 0.5).abs() < 1e-6);
    }

    #[test]
    fn a_reference_becomes_arrows_and_diagnostics() {
        let r = VelocityReference {
            seq: 5,
            stamp_taken_ns: 1_000_000,
            stamp_published_ns: 21_000_000,
            cloud_stamp_taken_ns: 1_000_000,
            v_in: [1.0, 0.0, 0.0],
            v_ca: [0.4, 0.0, 0.0],
            v_ref: [0.6, 0.0, 0.0],
            status: sepf_msgs::ReferenceStatus::Ok as u32,
            flags: REFERENCE_FLAG_COMMAND_ACTIVE,
            limiting_sepf: LIMITING_COMMAND,
            nearest_distance_m: 2.5,
            ..Default::default()
        };
        let out = collect(
            &mut Converter::new(),
            TopicId::FilterReference,
            &bytes_of(&r),
        );
        let channels: Vec<_> = out.iter().map(|(c, _)| *c).collect();
        assert_eq!(
            channels,
            [FoxgloveChannel::Velocities, FoxgloveChannel::Reference]
        );
        let scene = fx::SceneUpdate::decode(out[0].1.as_slice()).unwrap();
        let entity = &scene.entities[0];
        assert_eq!(entity.frame_id, BODY_FRAME);
        assert_eq!(entity.arrows.len(), 3);
        // v_in along +x: shaft + head is the speed, 1 m per m/s.
        let a = &entity.arrows[0];
        assert!((a.shaft_length + a.head_length - 1.0).abs() < 1e-6);
        assert!(entity.texts[1].text.starts_with("v_ref 0.60"));
        let json: Value = serde_json::from_slice(&out[1].1).unwrap();
        assert_eq!(json["status"], "ok");
        assert_eq!(json["braking"], false);
        assert_eq!(json["limiting_sepf"], "command");
        assert_eq!(json["flags"]["command_active"], true);
        assert_eq!(json["flags"]["uncovered"], false);
        assert!((json["latency_ms"].as_f64().unwrap() - 20.0).abs() < 1e-9);
        assert!((json["speed_ca"].as_f64().unwrap() - 0.4).abs() < 1e-6);
    }

    #[test]
    fn surfaces_follow_the_reference_at_most_at_their_rate() {
        let options = SurfaceOptions {
            params: Params::default(),
            min_period_ns: 100_000_000,
        };
        let mut converter = Converter::with_surfaces(options);
        let mut surfaces = 0;
        let mut triangles = Vec::new();
        for (i, v_in) in [
            [1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
        ]
        .into_iter()
        .enumerate()
        {
            let r = VelocityReference {
                stamp_taken_ns: i as u64 * 60_000_000,
                v_in,
                ..Default::default()
            };
            for (c, d) in collect(&mut converter, TopicId::FilterReference, &bytes_of(&r)) {
                if c == FoxgloveChannel::Surfaces {
                    surfaces += 1;
                    let scene = fx::SceneUpdate::decode(d.as_slice()).unwrap();
                    triangles.push(scene.entities[0].triangles.len());
                }
            }
        }
        // At 0, 120 ms (60 ms is too soon), not 180 ms.
        assert_eq!(surfaces, 2);
        // A command and no motion: the command SEPF, inner and outer; then
        // nothing commanded and at rest: no SEPF, an empty entity.
        assert_eq!(triangles, [2, 0]);
    }

    #[test]
    fn heartbeats_log_changes_not_every_beat() {
        let mut converter = Converter::new();
        let mut beat = Heartbeat {
            pid: 10,
            state: HeartbeatState::Starting as u32,
            process_id: sepf_msgs::encode_process_id("filter").unwrap(),
            ..Default::default()
        };
        let mut logs = Vec::new();
        let mut send = |converter: &mut Converter, beat: &Heartbeat| {
            for (_, d) in collect(converter, TopicId::StackHealth, &bytes_of(beat)) {
                logs.push(fx::Log::decode(d.as_slice()).unwrap());
            }
        };
        send(&mut converter, &beat);
        beat.state = HeartbeatState::Ready as u32;
        send(&mut converter, &beat);
        send(&mut converter, &beat);
        beat.lost[0] = 3;
        send(&mut converter, &beat);
        beat.pid = 11;
        send(&mut converter, &beat);
        let messages: Vec<_> = logs.iter().map(|l| l.message.as_str()).collect();
        assert_eq!(
            messages,
            [
                "filter (pid 10) is starting",
                "filter (pid 10) is ready",
                "filter (pid 10) lost 3 samples (3 in all)",
                "filter restarted: pid 10 → 11, ready",
            ]
        );
        assert_eq!(logs[2].level, fx::log::Level::Warning as i32);
        assert_eq!(logs[0].name, "filter");
    }

    #[test]
    fn bytes_of_the_wrong_size_emit_nothing() {
        let mut converter = Converter::new();
        for topic in TopicId::ALL {
            assert!(
                collect(&mut converter, topic, &[0u8; 7]).is_empty(),
                "{topic:?}"
            );
        }
    }
}
