//! Voxel downsampling for large frames (a 640×480 depth image is 307 200
//! points; the filter's cost is linear in points).
//!
//! Space is cut into cubes of edge `voxel_m` aligned to the frame's origin,
//! and each occupied cube keeps **one original point: the one nearest to a
//! reference point** (the sensor origin, in the frame of the points).
//!
//! Why the nearest and not the centroid or the cube centre: for collision
//! avoidance only the obstacle's front surface matters, and the nearest
//! return in a cube is the closest that surface comes to the sensor within
//! it. A centroid lies behind the front surface (it averages in points
//! further back, e.g. a wall seen at a grazing angle), so the filter would
//! see the obstacle up to a voxel diagonal later; a cube centre moves points
//! off the surface altogether. The kept point is a real measurement, so
//! downsampling never invents a point where the sensor saw nothing, and the
//! error it adds is at most one voxel diagonal (`√3 · voxel_m`) of lateral
//! thinning, never a shift of the nearest surface away from the vehicle.
//!
//! Non-finite points cannot be binned and are dropped (the filter would skip
//! them anyway).

use std::collections::HashMap;

use glam::Vec3;

/// Keeps one point per occupied voxel of edge `voxel_m` (m): the one nearest
/// to `reference` (ties: the first). Output order: voxels in the order their
/// first point appears, so the result is deterministic. `voxel_m <= 0` or
/// non-finite returns the finite points unchanged.
pub fn voxel_downsample(points: &[Vec3], voxel_m: f32, reference: Vec3) -> Vec<Vec3> {
    if !(voxel_m.is_finite() && voxel_m > 0.0) {
        return points.iter().copied().filter(|p| p.is_finite()).collect();
    }
    let inv = 1.0 / voxel_m;
    // voxel key -> index into `kept`
    let mut slot: HashMap<[i64; 3], usize> = HashMap::with_capacity(points.len() / 4 + 1);
    let mut kept: Vec<(Vec3, f32)> = Vec::new();
    for &p in points {
        if !p.is_finite() {
            continue;
        }
        let key = [
            (p.x * inv).floor() as i64,
            (p.y * inv).floor() as i64,
            (p.z * inv).floor() as i64,
        ];
        let d2 = p.distance_squared(reference);
        match slot.get(&key) {
            Some(&i) => {
                if d2 < kept[i].1 {
                    kept[i] = (p, d2);
                }
            }
            None => {
                slot.insert(key, kept.len());
                kept.push((p, d2));
            }
        }
    }
    kept.into_iter().map(|(p, _)| p).collect()
}
