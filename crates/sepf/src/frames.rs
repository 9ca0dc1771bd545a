//! The frames the filter works in, and the rotations between them, written
//! once for every caller (the filter service, the lockstep simulator, the
//! vehicle models).
//!
//! - **World**: ENU (x east, y north, z up).
//! - **Body**: FLU (x forward, y left, z up), turned by the full attitude.
//! - **Heading**: body FLU turned by the yaw only (z up along gravity). The
//!   filter steps in this frame: the SEPFs' lateral frames are built from
//!   "up", the pilot's stick means heading-frame velocities, and the vehicle
//!   applies `v_ref` as one. For a level vehicle it is the body frame.
//!
//! An attitude `q` (body → world) splits as `q = heading(q) * tilt(q)`.

use glam::{EulerRot, Quat};

/// Tilts below this (rad) are treated as level by [`level_tilt`]: the
/// cloud is used as it is, without a levelled copy.
pub const LEVEL_TOLERANCE_RAD: f32 = 1e-4;

/// Yaw (rotation about world z) of an attitude, rad in (-π, π], from its
/// ZYX Euler decomposition.
pub fn yaw_of(q: Quat) -> f32 {
    let (yaw, _pitch, _roll) = q.to_euler(EulerRot::ZYX);
    yaw
}

/// The heading frame of an attitude: its yaw alone (heading → world).
pub fn heading(q: Quat) -> Quat {
    Quat::from_rotation_z(yaw_of(q))
}

/// The roll and pitch of an attitude alone: rotates body vectors into the
/// heading frame (`q = heading(q) * tilt(q)`).
pub fn tilt(q: Quat) -> Quat {
    (heading(q).inverse() * q).normalize()
}

/// The rotation that levels body vectors of an attitude into the heading
/// frame, or `None` when there is nothing to level: the attitude is level
/// within [`LEVEL_TOLERANCE_RAD`], or it is no attitude at all (non-finite,
/// or far from unit length, as a zeroed message field is).
pub fn level_tilt(q: Quat) -> Option<Quat> {
    if !q.is_finite() || q.length_squared() < 0.5 {
        return None;
    }
    let t = tilt(q.normalize());
    (t.angle_between(Quat::IDENTITY) > LEVEL_TOLERANCE_RAD).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn an_attitude_is_its_heading_times_its_tilt() {
        let q =
            Quat::from_rotation_z(0.7) * Quat::from_rotation_y(0.3) * Quat::from_rotation_x(-0.2);
        assert!((yaw_of(q) - 0.7).abs() < 1e-6);
        let back = heading(q) * tilt(q);
        assert!(back.angle_between(q) < 1e-5);
        // The tilt keeps no yaw: body x stays in the vertical plane of x.
        let x = tilt(q) * Vec3::X;
        assert!(x.y.abs() < 1e-5, "{x}");
    }

    #[test]
    fn level_and_invalid_attitudes_have_no_tilt_to_undo() {
        assert_eq!(level_tilt(Quat::from_rotation_z(2.0)), None);
        assert_eq!(level_tilt(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0)), None);
        assert_eq!(level_tilt(Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0)), None);
        let pitched = Quat::from_rotation_y(0.2);
        let t = level_tilt(pitched).unwrap();
        assert!(t.angle_between(pitched) < 1e-6);
    }
}
