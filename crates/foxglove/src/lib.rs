//! `sepf-foxglove`: the stack's samples as messages Foxglove shows without
//! plugins, for the recorder's MCAP file and its live view.
//!
//! A [`Converter`] takes each sample as its exact contract bytes (what the
//! recorder queues and a recording holds) and emits encoded messages on
//! [`FoxgloveChannel`]s:
//!
//! | channel | topic | schema | from |
//! |---|---|---|---|
//! | [`FoxgloveChannel::Cloud`] | `/sepf/cloud/<sensor_id>` | `foxglove.PointCloud` (protobuf), frame `base_link` | `sensor/points` |
//! | [`FoxgloveChannel::Transforms`] | `/tf` | `foxglove.FrameTransforms`: `world` → `base_link` | `vehicle/state` |
//! | [`FoxgloveChannel::Velocities`] | `/sepf/velocities` | `foxglove.SceneUpdate`: arrows `v_in` (blue), `v_ref` (green), `v_ca` (red) in `base_link` | `filter/reference` |
//! | [`FoxgloveChannel::Surfaces`] | `/sepf/surfaces` | `foxglove.SceneUpdate`: the SEPFs' inner (red) and outer (amber) surfaces | `filter/reference` + the latest `vehicle/state`, when enabled |
//! | [`FoxgloveChannel::Reference`] | `/sepf/reference` | JSON: every field of the reference, status by name, speeds, latency | `filter/reference` |
//! | [`FoxgloveChannel::Command`] | `/sepf/command` | JSON | `operator/command` |
//! | [`FoxgloveChannel::Vehicle`] | `/sepf/vehicle` | JSON: position, speed, clearance, flags by name | `vehicle/state` |
//! | [`FoxgloveChannel::Log`] | `/sepf/log` | `foxglove.Log` | `stack/health`: a process seen first, a state change, samples lost |
//! | [`FoxgloveChannel::World`] | `/sepf/world` | `foxglove.SceneUpdate`: the obstacles as meshes in `world` | a simulated world ([`world_scene`]), once |
//!
//! Frames: `world` is the contract's world ENU, `base_link` the body FLU
//! frame (x forward, y left, z up), so a cloud in the body frame sits on the
//! vehicle in the 3D panel. Times are the contract's `CLOCK_MONOTONIC`
//! nanoseconds (a viewer shows them as a date in 1970 plus the time since
//! boot). Nothing here does IPC or I/O: bytes in, encoded messages out, so
//! the recorder runs it on its writer thread, off the subscriber loop.
//!
//! ```
//! use sepf_foxglove::{Converter, FoxgloveChannel};
//! use sepf_msgs::{TopicId, OperatorCommand};
//!
//! let command = OperatorCommand { seq: 3, v_in: [1.0, 0.0, 0.0], flags: 1, ..Default::default() };
//! // The sample's contract bytes, as in shared memory and in a recording.
//! let bytes = unsafe {
//!     std::slice::from_raw_parts((&command as *const OperatorCommand).cast::<u8>(),
//!                                std::mem::size_of::<OperatorCommand>())
//! };
//! let mut converter = Converter::new();
//! let mut out = Vec::new();
//! converter.convert(TopicId::OperatorCommand, bytes, &mut |channel, data| {
//!     out.push((channel, String::from_utf8(data.to_vec()).unwrap()))
//! });
//! assert_eq!(out[0].0, FoxgloveChannel::Command);
//! assert!(out[0].1.contains("\"valid\":true"));
//! ```

pub mod contract;
mod convert;
pub mod surfaces;

use std::borrow::Cow;

use foxglove::messages as fx;
use foxglove::{Encode, Schema};

pub use convert::{Converter, SurfaceOptions};

/// A simulated world's obstacles (triangles in the world frame, one mesh
/// per obstacle) as one grey scene entity `world` on
/// [`FoxgloveChannel::World`], stamped `stamp_ns`: encoded, ready to write.
pub fn world_scene(obstacles: &[(Vec<glam::Vec3>, Vec<[u32; 3]>)], stamp_ns: u64) -> Vec<u8> {
    let triangles = obstacles
        .iter()
        .map(|(vertices, indices)| {
            let grey = fx::Color {
                r: 0.55,
                g: 0.58,
                b: 0.62,
                a: 0.85,
            };
            convert::triangle_list(vertices, indices.iter().flatten().copied().collect(), grey)
        })
        .collect();
    let update = fx::SceneUpdate {
        deletions: Vec::new(),
        entities: vec![fx::SceneEntity {
            timestamp: Some(convert::timestamp(stamp_ns)),
            frame_id: WORLD_FRAME.to_owned(),
            id: "world".to_owned(),
            triangles,
            ..Default::default()
        }],
    };
    let mut buffer = Vec::new();
    // Encoding into a growing Vec cannot run out of room.
    let _ = update.encode(&mut buffer);
    buffer
}

/// The world frame's id: the contract's world ENU.
pub const WORLD_FRAME: &str = "world";
/// The body frame's id: the contract's body FLU, where clouds are.
pub const BODY_FRAME: &str = "base_link";

/// One Foxglove channel of a recording or a live view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FoxgloveChannel {
    /// `foxglove.PointCloud` of one sensor (clouds of several sensors would
    /// replace each other in a viewer on one topic).
    Cloud {
        /// The cloud header's `sensor_id`.
        sensor_id: u32,
    },
    /// `foxglove.FrameTransforms`: the vehicle pose.
    Transforms,
    /// `foxglove.SceneUpdate`: `v_in`, `v_ref`, `v_ca` as arrows.
    Velocities,
    /// `foxglove.SceneUpdate`: the SEPF surfaces.
    Surfaces,
    /// JSON: the reference and its diagnostics.
    Reference,
    /// JSON: the operator command.
    Command,
    /// JSON: the vehicle state.
    Vehicle,
    /// `foxglove.Log`: what the heartbeats tell.
    Log,
    /// `foxglove.SceneUpdate`: a simulated world's obstacles.
    World,
}

/// Message encoding of the JSON channels.
pub const JSON_ENCODING: &str = "json";
/// Message encoding of the Foxglove-schema channels.
pub const PROTOBUF_ENCODING: &str = "protobuf";

impl FoxgloveChannel {
    /// Every channel but the clouds (which exist per sensor, once seen).
    pub const FIXED: [FoxgloveChannel; 8] = [
        Self::Transforms,
        Self::Velocities,
        Self::Surfaces,
        Self::Reference,
        Self::Command,
        Self::Vehicle,
        Self::Log,
        Self::World,
    ];

    /// The topic name.
    pub fn topic(&self) -> Cow<'static, str> {
        Cow::Borrowed(match self {
            Self::Cloud { sensor_id } => return Cow::Owned(format!("/sepf/cloud/{sensor_id}")),
            Self::Transforms => "/tf",
            Self::Velocities => "/sepf/velocities",
            Self::Surfaces => "/sepf/surfaces",
            Self::Reference => "/sepf/reference",
            Self::Command => "/sepf/command",
            Self::Vehicle => "/sepf/vehicle",
            Self::Log => "/sepf/log",
            Self::World => "/sepf/world",
        })
    }

    /// `"protobuf"` or `"json"`.
    pub fn message_encoding(&self) -> &'static str {
        match self {
            Self::Reference | Self::Command | Self::Vehicle => JSON_ENCODING,
            _ => PROTOBUF_ENCODING,
        }
    }

    /// The schema: Foxglove's own (a protobuf file descriptor set, named
    /// `foxglove.PointCloud` etc.), or a JSON Schema for the JSON channels.
    pub fn schema(&self) -> Schema {
        let foxglove = |schema: Option<Schema>| {
            // The SDK ships every schema of its message types; `None` would
            // be a bug of the SDK, and an empty schema still names the type.
            schema.unwrap_or_else(|| Schema::new("", "", Vec::new()))
        };
        match self {
            Self::Cloud { .. } => foxglove(fx::PointCloud::get_schema()),
            Self::Transforms => foxglove(fx::FrameTransforms::get_schema()),
            Self::Velocities | Self::Surfaces | Self::World => {
                foxglove(fx::SceneUpdate::get_schema())
            }
            Self::Log => foxglove(fx::Log::get_schema()),
            Self::Reference => json_schema("sepf.VelocityReference.json", REFERENCE_FIELDS),
            Self::Command => json_schema("sepf.OperatorCommand.json", COMMAND_FIELDS),
            Self::Vehicle => json_schema("sepf.VehicleState.json", VEHICLE_FIELDS),
        }
    }
}

/// Top-level fields of `/sepf/reference` and their JSON types.
const REFERENCE_FIELDS: &[(&str, &str)] = &[
    ("seq", "integer"),
    ("stamp_taken_ns", "integer"),
    ("stamp_published_ns", "integer"),
    ("status", "string"),
    ("braking", "boolean"),
    ("v_ref", "array"),
    ("v_ca", "array"),
    ("v_in", "array"),
    ("speed_ref", "number"),
    ("speed_in", "number"),
    ("speed_ca", "number"),
    ("yaw_rate", "number"),
    ("nearest_distance_m", "number"),
    ("limiting_direction", "array"),
    ("limiting_strength", "number"),
    ("limiting_sepf", "string"),
    ("d_min_m", "number"),
    ("points", "object"),
    ("flags", "object"),
    ("inputs", "object"),
    ("compute_ms", "number"),
    ("latency_ms", "number"),
];
/// Top-level fields of `/sepf/command`.
const COMMAND_FIELDS: &[(&str, &str)] = &[
    ("seq", "integer"),
    ("stamp_taken_ns", "integer"),
    ("stamp_published_ns", "integer"),
    ("v_in", "array"),
    ("speed", "number"),
    ("yaw_rate", "number"),
    ("valid", "boolean"),
];
/// Top-level fields of `/sepf/vehicle`.
const VEHICLE_FIELDS: &[(&str, &str)] = &[
    ("seq", "integer"),
    ("stamp_taken_ns", "integer"),
    ("stamp_published_ns", "integer"),
    ("position", "array"),
    ("orientation", "array"),
    ("velocity_body", "array"),
    ("speed", "number"),
    ("yaw_rate", "number"),
    ("clearance_m", "number"),
    ("collided", "boolean"),
    ("simulated", "boolean"),
    ("reference_seq", "integer"),
];

/// A JSON Schema naming the top-level fields (numbers that are NaN in the
/// contract are `null` in JSON).
fn json_schema(name: &str, fields: &[(&str, &str)]) -> Schema {
    let properties: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|(field, kind)| {
            let kind = if *kind == "number" {
                serde_json::json!(["number", "null"])
            } else {
                serde_json::json!(kind)
            };
            ((*field).to_owned(), serde_json::json!({ "type": kind }))
        })
        .collect();
    let schema = serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name,
        "type": "object",
        "properties": properties,
    });
    Schema::new(name, "jsonschema", schema.to_string().into_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_world_becomes_one_entity_with_a_mesh_per_obstacle() {
        use foxglove::Decode;
        let square = (
            vec![
                glam::Vec3::ZERO,
                glam::Vec3::X,
                glam::Vec3::new(1.0, 1.0, 0.0),
                glam::Vec3::Y,
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let data = world_scene(&[square.clone(), square], 5);
        let scene = fx::SceneUpdate::decode(data.as_slice()).unwrap();
        let entity = &scene.entities[0];
        assert_eq!(entity.frame_id, WORLD_FRAME);
        assert_eq!(entity.triangles.len(), 2);
        assert_eq!(entity.triangles[1].indices, [0, 1, 2, 0, 2, 3]);
        assert_eq!(entity.triangles[0].points[2].y, 1.0);
    }

    #[test]
    fn channels_have_distinct_topics_and_named_schemas() {
        let mut topics = std::collections::BTreeSet::new();
        for channel in FoxgloveChannel::FIXED
            .into_iter()
            .chain([FoxgloveChannel::Cloud { sensor_id: 2 }])
        {
            assert!(topics.insert(channel.topic().into_owned()));
            let schema = channel.schema();
            assert!(!schema.data.is_empty(), "{channel:?}");
            match channel.message_encoding() {
                PROTOBUF_ENCODING => {
                    assert_eq!(schema.encoding, "protobuf");
                    assert!(schema.name.starts_with("foxglove."), "{}", schema.name);
                }
                _ => {
                    assert_eq!(schema.encoding, "jsonschema");
                    let v: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                    assert_eq!(v["type"], "object");
                }
            }
        }
        assert_eq!(
            FoxgloveChannel::Cloud { sensor_id: 2 }.schema().name,
            "foxglove.PointCloud"
        );
        assert_eq!(
            FoxgloveChannel::Cloud { sensor_id: 2 }.topic(),
            "/sepf/cloud/2"
        );
    }
}
