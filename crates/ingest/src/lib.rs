//! Real and recorded sensor data into sepf clouds, as pure functions: no IPC,
//! no global state, so every parser is unit-tested and can be fuzzed over
//! arbitrary bytes (they return errors, never panic, on malformed input).
//!
//! - [`pcd`]: PCD files (ascii, binary, binary_compressed), fields at any
//!   offsets.
//! - [`ply`]: PLY files (ascii, binary little/big endian).
//! - [`depth`]: 16-bit depth PNGs + pinhole intrinsics → camera FLU points.
//! - [`pointcloud2`]: ROS 2 `sensor_msgs/PointCloud2` buffers.
//! - [`transform`]: the mounting transform, sensor frame → body FLU.
//! - [`voxel`]: voxel downsampling keeping the nearest point per voxel.
//! - [`timing`], [`source`]: frame order, recorded timestamps, file loading.
//!
//! Units: metres throughout (PCD/PLY coordinates are taken as metres;
//! depth images are scaled by `depth_scale`). Frames: parsers return the
//! file's own (sensor) frame; [`transform::Mount`] makes it body FLU, the
//! frame `sensor/points` carries. Errors ([`IngestError`]) name the file,
//! the line or byte offset and the rule.

pub mod depth;
mod error;
pub mod pcd;
pub mod ply;
pub mod pointcloud2;
pub mod source;
pub mod timing;
pub mod transform;
pub mod voxel;

pub use error::{IngestError, Location};
pub use glam::Vec3;
