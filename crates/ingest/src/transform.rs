//! The sensor's mounting transform: sensor frame → body FLU.
//!
//! The filter wants points in the vehicle body frame, FLU (x forward, y left,
//! z up), centred on the vehicle's centre. A recording is in the sensor's own
//! frame; the mount says where the sensor sits on the vehicle:
//! `p_body = R · p_sensor + t`, with `t` the sensor origin in body FLU (m)
//! and `R = Rz(yaw) · Ry(pitch) · Rx(roll)`, the roll-pitch-yaw convention of
//! URDF and ROS (`rpy`): rotate about body x by roll, then about body y by
//! pitch, then about body z by yaw (all fixed axes, right-handed, positive
//! counter-clockwise looking down the axis).

use glam::{Quat, Vec3};

/// A rigid sensor → body transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    /// Sensor → body rotation.
    pub rotation: Quat,
    /// Sensor origin in body FLU, m.
    pub translation: Vec3,
}

impl Default for Mount {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Mount {
    /// The sensor frame is the body frame.
    pub const IDENTITY: Self = Self {
        rotation: Quat::IDENTITY,
        translation: Vec3::ZERO,
    };

    /// From the sensor position in body FLU (m) and its roll, pitch, yaw
    /// (degrees, URDF `rpy` convention, see the module docs).
    pub fn from_xyz_rpy_deg(xyz: [f32; 3], rpy_deg: [f32; 3]) -> Self {
        let [roll, pitch, yaw] = rpy_deg.map(f32::to_radians);
        Self {
            rotation: Quat::from_rotation_z(yaw)
                * Quat::from_rotation_y(pitch)
                * Quat::from_rotation_x(roll),
            translation: Vec3::from_array(xyz),
        }
    }

    /// Whether this is the identity (nothing to apply).
    pub fn is_identity(&self) -> bool {
        self.translation == Vec3::ZERO && self.rotation == Quat::IDENTITY
    }

    /// One point, sensor frame → body FLU. Non-finite inputs stay non-finite.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// Every point in place.
    pub fn apply_all(&self, points: &mut [Vec3]) {
        if self.is_identity() {
            return;
        }
        for p in points {
            *p = self.apply(*p);
        }
    }
}

/// Parses `"a,b,c"` (a mount argument: three finite numbers, commas, optional
/// spaces). `what` names the flag in the error.
pub fn parse_triple(what: &str, s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "{what}: expected three comma-separated numbers, got {s:?}"
        ));
    }
    let mut out = [0.0f32; 3];
    for (slot, part) in out.iter_mut().zip(&parts) {
        let v: f32 = part
            .parse()
            .map_err(|_| format!("{what}: {part:?} is not a number (in {s:?})"))?;
        if !v.is_finite() {
            return Err(format!("{what}: {part:?} is not finite (in {s:?})"));
        }
        *slot = v;
    }
    Ok(out)
}
