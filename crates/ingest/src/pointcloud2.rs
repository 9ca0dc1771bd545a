//! ROS 2 `sensor_msgs/msg/PointCloud2` buffers into points, without ROS.
//!
//! A bridge node (rclcpp/rclpy/rclrs) that receives a `PointCloud2` hands its
//! `data` bytes and layout fields to [`pointcloud2_to_points`] and publishes
//! the result on `sensor/points`. See `POINTCLOUD2.md` next to this crate
//! for the field-by-field mapping and what is supported.
//!
//! - `x`, `y`, `z`: `FLOAT32` (7) or `FLOAT64` (8), `count` 1, at any
//!   `offset` (other fields such as intensity, ring, time are ignored);
//! - any `point_step` ≥ the fields' extent, any `row_step` ≥
//!   `width × point_step` (row padding skipped), `height` ≥ 1 (organised
//!   clouds read row by row);
//! - `is_bigendian` either way;
//! - non-finite points (`is_dense = false` clouds mark "no return" with NaN):
//!   [`NonFinite::Drop`] (the default) removes them at conversion — a
//!   rotating lidar's organised cloud can be 30–50 % NaN, and shipping them
//!   costs shared memory and filter time for nothing; [`NonFinite::Keep`]
//!   keeps them in place (the filter skips and counts them as
//!   `skipped_nonfinite`, useful when indices must line up with the image).

use glam::Vec3;

use crate::error::{IngestError, Scalar};

/// `sensor_msgs/PointField` datatypes.
pub mod datatype {
    /// int8
    pub const INT8: u8 = 1;
    /// uint8
    pub const UINT8: u8 = 2;
    /// int16
    pub const INT16: u8 = 3;
    /// uint16
    pub const UINT16: u8 = 4;
    /// int32
    pub const INT32: u8 = 5;
    /// uint32
    pub const UINT32: u8 = 6;
    /// float32
    pub const FLOAT32: u8 = 7;
    /// float64
    pub const FLOAT64: u8 = 8;
}

/// One `sensor_msgs/PointField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    /// Field name (`x`, `y`, `z`, `intensity`, …).
    pub name: String,
    /// Byte offset inside a point.
    pub offset: u32,
    /// One of [`datatype`].
    pub datatype: u8,
    /// Number of elements.
    pub count: u32,
}

/// The layout part of a `PointCloud2` message (everything but `header` and
/// `data`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointCloud2Layout {
    /// Rows (1 for unorganised clouds).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The fields of one point.
    pub fields: Vec<PointField>,
    /// Whether multi-byte values are big endian.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The publisher's promise that no point is invalid (informational:
    /// [`NonFinite`] decides, whatever this says).
    pub is_dense: bool,
}

/// What to do with points that have a NaN or infinite coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NonFinite {
    /// Remove them (smaller clouds; see module docs).
    #[default]
    Drop,
    /// Keep them (the filter skips and counts them).
    Keep,
}

fn field_scalar(dt: u8) -> Option<Scalar> {
    Some(match dt {
        datatype::INT8 => Scalar::I8,
        datatype::UINT8 => Scalar::U8,
        datatype::INT16 => Scalar::I16,
        datatype::UINT16 => Scalar::U16,
        datatype::INT32 => Scalar::I32,
        datatype::UINT32 => Scalar::U32,
        datatype::FLOAT32 => Scalar::F32,
        datatype::FLOAT64 => Scalar::F64,
        _ => return None,
    })
}

/// Converts a `PointCloud2`'s `data` into points (the cloud's frame; apply
/// the mount afterwards). `label` names the source in errors (a topic, a
/// bag file); byte offsets in errors are into `data`.
pub fn pointcloud2_to_points(
    label: &str,
    layout: &PointCloud2Layout,
    data: &[u8],
    non_finite: NonFinite,
) -> Result<Vec<Vec3>, IngestError> {
    let mut axes = [(0usize, Scalar::F32); 3];
    for (a, name) in ["x", "y", "z"].iter().enumerate() {
        let f = layout
            .fields
            .iter()
            .find(|f| f.name == *name)
            .ok_or_else(|| {
                IngestError::file(label, format!("no field {name:?}; x, y, z are required"))
            })?;
        let s = field_scalar(f.datatype)
            .filter(|s| s.is_float())
            .ok_or_else(|| {
                IngestError::file(
                    label,
                    format!(
                        "field {name:?} has datatype {}, must be FLOAT32 (7) or FLOAT64 (8)",
                        f.datatype
                    ),
                )
            })?;
        if f.count != 1 {
            return Err(IngestError::file(
                label,
                format!("field {name:?} has count {}, must be 1", f.count),
            ));
        }
        let end = f.offset as usize + s.size();
        if end > layout.point_step as usize {
            return Err(IngestError::file(
                label,
                format!(
                    "field {name:?} at offset {} ({} bytes) ends beyond point_step {}",
                    f.offset,
                    s.size(),
                    layout.point_step
                ),
            ));
        }
        axes[a] = (f.offset as usize, s);
    }
    let (w, h) = (layout.width as usize, layout.height as usize);
    let step = layout.point_step as usize;
    let row_step = layout.row_step as usize;
    let row_bytes = w
        .checked_mul(step)
        .ok_or_else(|| IngestError::file(label, "width × point_step overflows"))?;
    if h > 0 && w > 0 && row_step < row_bytes {
        return Err(IngestError::file(
            label,
            format!("row_step {row_step} is less than width × point_step = {w} × {step}"),
        ));
    }
    if h > 0 && w > 0 {
        let need = (h - 1)
            .checked_mul(row_step)
            .and_then(|b| b.checked_add(row_bytes))
            .ok_or_else(|| IngestError::file(label, "height × row_step overflows"))?;
        if data.len() < need {
            return Err(IngestError::byte(
                label,
                data.len(),
                format!(
                    "data has {} bytes, height {h} × row_step {row_step} (last row {row_bytes}) needs {need}",
                    data.len()
                ),
            ));
        }
    }
    let be = layout.is_bigendian;
    // An empty cloud (width or height 0) has no rows to slice.
    if w == 0 || h == 0 {
        return Ok(Vec::new());
    }
    let mut out = Vec::with_capacity(w * h);
    for r in 0..h {
        let row = &data[r * row_step..r * row_step + row_bytes];
        for point in row.chunks_exact(step.max(1)).take(w) {
            let p = Vec3::from_array(axes.map(|(off, s)| s.read_float(&point[off..], be)));
            if non_finite == NonFinite::Keep || p.is_finite() {
                out.push(p);
            }
        }
    }
    Ok(out)
}

/// Builds a `PointCloud2` buffer (x, y, z FLOAT32 at `offsets`, an
/// unorganised or organised cloud) — the inverse of
/// [`pointcloud2_to_points`], for tests and tools. Padding bytes are 0xAB so
/// a reader that strays into them sees garbage. `points.len()` must be a
/// multiple of `width` (rows are full); `offsets[i] + 4 <= point_step`.
pub fn points_to_pointcloud2(
    points: &[Vec3],
    width: u32,
    offsets: [u32; 3],
    point_step: u32,
    row_padding: u32,
    is_bigendian: bool,
) -> (PointCloud2Layout, Vec<u8>) {
    let width = width.max(1);
    assert!(
        points.len().is_multiple_of(width as usize),
        "{} points do not fill rows of {width}",
        points.len()
    );
    assert!(
        offsets.iter().all(|&o| o + 4 <= point_step),
        "offsets beyond point_step"
    );
    let height = (points.len() as u32).div_ceil(width);
    let row_step = width * point_step + row_padding;
    let mut data = vec![0xABu8; (height * row_step) as usize];
    for (i, p) in points.iter().enumerate() {
        let (r, c) = (i / width as usize, i % width as usize);
        let base = r * row_step as usize + c * point_step as usize;
        for (a, v) in p.to_array().iter().enumerate() {
            let bytes = if is_bigendian {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            };
            let o = base + offsets[a] as usize;
            data[o..o + 4].copy_from_slice(&bytes);
        }
    }
    let fields = ["x", "y", "z"]
        .iter()
        .zip(offsets)
        .map(|(n, offset)| PointField {
            name: (*n).to_owned(),
            offset,
            datatype: datatype::FLOAT32,
            count: 1,
        })
        .collect();
    (
        PointCloud2Layout {
            height,
            width,
            fields,
            is_bigendian,
            point_step,
            row_step,
            is_dense: points.iter().all(|p| p.is_finite()),
        },
        data,
    )
}
