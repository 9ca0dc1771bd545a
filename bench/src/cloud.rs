//! Synthetic clouds for benchmarks: what a spinning lidar sees from inside a
//! room, ray by ray, so consecutive points are neighbours (as in a real scan)
//! and lane groups behave as they do in flight.

use glam::Vec3;

/// `n` points of a lidar scan (32 elevation rings over [-45°, 45°], azimuth
/// major) from a vehicle at the origin of a room x ∈ [-6, 12], y ∈ [-4, 5],
/// z ∈ [-1.5, 2.5] (m), with ±1 cm deterministic jitter.
pub fn room_scan(n: usize) -> Vec<Vec3> {
    room_scan_seeded(n, 0)
}

/// [`room_scan`] with the jitter drawn from `seed` (0: `room_scan`'s): the
/// same walls, other noise, as consecutive scans of a real lidar differ.
pub fn room_scan_seeded(n: usize, seed: u64) -> Vec<Vec3> {
    const RINGS: usize = 32;
    let lo = Vec3::new(-6.0, -4.0, -1.5);
    let hi = Vec3::new(12.0, 5.0, 2.5);
    let columns = n.div_ceil(RINGS).max(1);
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ seed.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    if state == 0 {
        state = 1;
    }
    let mut jitter = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.02
    };
    let mut out = Vec::with_capacity(n);
    'scan: for c in 0..columns {
        let az = c as f32 / columns as f32 * std::f32::consts::TAU;
        for r in 0..RINGS {
            if out.len() == n {
                break 'scan;
            }
            let el = (-45.0 + 90.0 * r as f32 / (RINGS - 1) as f32).to_radians();
            let u = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            // Distance to the room's walls along u (the origin is inside).
            let mut t = f32::INFINITY;
            for j in 0..3 {
                if u[j] > 1e-6 {
                    t = t.min(hi[j] / u[j]);
                } else if u[j] < -1e-6 {
                    t = t.min(lo[j] / u[j]);
                }
            }
            out.push(u * (t + jitter()));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_points_lie_on_the_room_walls() {
        let pts = room_scan(10_000);
        assert_eq!(pts.len(), 10_000);
        for p in &pts {
            let on_wall = (p.x - 12.0).abs() < 0.03
                || (p.x + 6.0).abs() < 0.03
                || (p.y - 5.0).abs() < 0.03
                || (p.y + 4.0).abs() < 0.03
                || (p.z - 2.5).abs() < 0.03
                || (p.z + 1.5).abs() < 0.03;
            assert!(on_wall, "{p:?}");
        }
    }

    #[test]
    fn seeds_change_the_noise_only() {
        let (a, b) = (room_scan(1000), room_scan_seeded(1000, 1));
        assert_eq!(a, room_scan_seeded(1000, 0));
        assert!(a.iter().zip(&b).all(|(p, q)| (*p - *q).length() < 0.03));
        assert!(a.iter().zip(&b).filter(|(p, q)| p != q).count() > 990);
    }
}
