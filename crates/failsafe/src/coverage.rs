//! What a sensor covers: the shape every side of the stack uses (the
//! filter's field-of-view rule here, the simulator's sensor specs, the
//! filter's `--sensor` flag).
//!
//! A sensor has a *mount* (position in the body frame FLU, m; rotation
//! roll/pitch/yaw in degrees, sensor → body, intrinsic Z-Y-X:
//! `Rz(yaw) · Ry(pitch) · Rx(roll)`, as the simulator's mounts) and, in its
//! own frame (x forward, y left, z up):
//! - an *azimuth* range `[az_min_deg, az_max_deg]` about z, 0 = forward,
//!   counter-clockwise positive; `[-180, 180]` is all round, and a range may
//!   run past ±180 (a rear camera is `[135, 225]`);
//! - an *elevation* range `[el_min_deg, el_max_deg]`, 0 = horizontal, up
//!   positive, within `[-90, 90]`;
//! - a *range* `[range_min_m, range_max_m]` from the sensor origin.
//!
//! A body-frame point is covered when, seen from the sensor, its azimuth,
//! elevation and distance all lie in these ranges (ends included).

use glam::{Quat, Vec3};

/// Where a sensor sits on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Mount {
    /// Sensor origin in the body frame FLU, m.
    pub position_m: [f32; 3],
    /// Sensor → body rotation about x, degrees.
    pub roll_deg: f32,
    /// Sensor → body rotation about y, degrees.
    pub pitch_deg: f32,
    /// Sensor → body rotation about z, degrees.
    pub yaw_deg: f32,
}

impl Mount {
    /// The sensor → body rotation (intrinsic Z-Y-X).
    pub fn rotation(&self) -> Quat {
        Quat::from_rotation_z(self.yaw_deg.to_radians())
            * Quat::from_rotation_y(self.pitch_deg.to_radians())
            * Quat::from_rotation_x(self.roll_deg.to_radians())
    }
}

/// The space one sensor sees (see the module docs for frames and units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// Where the sensor sits.
    pub mount: Mount,
    /// Smallest azimuth, degrees (sensor frame, 0 = forward, CCW positive).
    pub az_min_deg: f32,
    /// Largest azimuth, degrees.
    pub az_max_deg: f32,
    /// Smallest elevation, degrees (0 = horizontal, up positive).
    pub el_min_deg: f32,
    /// Largest elevation, degrees.
    pub el_max_deg: f32,
    /// Nearest distance measured, m.
    pub range_min_m: f32,
    /// Farthest distance measured, m.
    pub range_max_m: f32,
}

impl Default for Coverage {
    /// All round: the whole sphere from 0 m to any distance, mounted at the
    /// body origin.
    fn default() -> Self {
        Self::ALL_ROUND
    }
}

/// A coverage field breaks its rule: names the field and the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: {rule}")]
pub struct CoverageError {
    /// The field (`az_min_deg`, `range_max_m`, `mount.position_m`, ...).
    pub field: &'static str,
    /// The offending value as given.
    pub value: String,
    /// The rule it breaks.
    pub rule: &'static str,
}

impl Coverage {
    /// The whole sphere, any distance, mounted at the body origin.
    pub const ALL_ROUND: Coverage = Coverage {
        mount: Mount {
            position_m: [0.0; 3],
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
        },
        az_min_deg: -180.0,
        az_max_deg: 180.0,
        el_min_deg: -90.0,
        el_max_deg: 90.0,
        range_min_m: 0.0,
        range_max_m: f32::INFINITY,
    };

    /// Checks every field against its rule; the first violation is returned.
    pub fn validate(&self) -> Result<(), CoverageError> {
        let broken = |field, value: f32, rule| {
            Err(CoverageError {
                field,
                value: value.to_string(),
                rule,
            })
        };
        let m = &self.mount;
        for (i, p) in m.position_m.iter().enumerate() {
            if !p.is_finite() {
                let field = ["mount.x_m", "mount.y_m", "mount.z_m"][i];
                return broken(field, *p, "must be finite");
            }
        }
        for (field, v) in [
            ("mount.roll_deg", m.roll_deg),
            ("mount.pitch_deg", m.pitch_deg),
            ("mount.yaw_deg", m.yaw_deg),
        ] {
            if !v.is_finite() {
                return broken(field, v, "must be finite");
            }
        }
        if !(-360.0..=360.0).contains(&self.az_min_deg) {
            return broken("az_min_deg", self.az_min_deg, "must be in [-360, 360]");
        }
        if !(-360.0..=360.0).contains(&self.az_max_deg) {
            return broken("az_max_deg", self.az_max_deg, "must be in [-360, 360]");
        }
        if self.az_max_deg < self.az_min_deg || self.az_max_deg - self.az_min_deg > 360.0 {
            return broken(
                "az_max_deg",
                self.az_max_deg,
                "must be in [az_min_deg, az_min_deg + 360]",
            );
        }
        if !(-90.0..=90.0).contains(&self.el_min_deg) {
            return broken("el_min_deg", self.el_min_deg, "must be in [-90, 90]");
        }
        if !(self.el_min_deg..=90.0).contains(&self.el_max_deg) {
            return broken("el_max_deg", self.el_max_deg, "must be in [el_min_deg, 90]");
        }
        if !(self.range_min_m.is_finite() && self.range_min_m >= 0.0) {
            return broken("range_min_m", self.range_min_m, "must be finite and >= 0");
        }
        if self.range_max_m.is_nan() || self.range_max_m <= self.range_min_m {
            return broken("range_max_m", self.range_max_m, "must be > range_min_m");
        }
        Ok(())
    }

    /// Whether the body-frame point `p` (FLU, m) lies in the covered space.
    pub fn contains(&self, p: Vec3) -> bool {
        let q = self.mount.rotation().inverse() * (p - Vec3::from_array(self.mount.position_m));
        let r = q.length();
        if !(r >= self.range_min_m && r <= self.range_max_m) {
            return false;
        }
        if r == 0.0 {
            // The sensor origin itself: no direction; inside whenever the
            // range starts at 0.
            return true;
        }
        let el = (q.z / r).clamp(-1.0, 1.0).asin().to_degrees();
        if el < self.el_min_deg || el > self.el_max_deg {
            return false;
        }
        if q.x == 0.0 && q.y == 0.0 {
            // Straight up or down: every azimuth at once.
            return true;
        }
        let az = q.y.atan2(q.x).to_degrees();
        [az - 360.0, az, az + 360.0]
            .iter()
            .any(|a| *a >= self.az_min_deg && *a <= self.az_max_deg)
    }

    /// Parses the `--sensor` coverage syntax (after the id):
    /// comma-separated `key=value` with `az=MIN:MAX`, `el=MIN:MAX`
    /// (degrees), `range=MIN:MAX` (m), `pos=X:Y:Z` (m, body FLU),
    /// `rpy=R:P:Y` (degrees, sensor → body). Keys left out keep
    /// [`Coverage::ALL_ROUND`]'s values. The result is validated.
    pub fn parse_fields(text: &str) -> Result<Coverage, String> {
        let mut c = Coverage::ALL_ROUND;
        for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (key, value) = item
                .split_once('=')
                .ok_or_else(|| format!("`{item}`: expected key=value"))?;
            let numbers: Vec<f32> = value
                .split(':')
                .map(|v| {
                    v.trim()
                        .parse::<f32>()
                        .map_err(|e| format!("{key}: `{v}` is not a number ({e})"))
                })
                .collect::<Result<_, _>>()?;
            let want = |n: usize| {
                if numbers.len() == n {
                    Ok(())
                } else {
                    Err(format!(
                        "{key}: expected {n} numbers separated by `:`, got {}",
                        numbers.len()
                    ))
                }
            };
            match key.trim() {
                "az" => {
                    want(2)?;
                    (c.az_min_deg, c.az_max_deg) = (numbers[0], numbers[1]);
                }
                "el" => {
                    want(2)?;
                    (c.el_min_deg, c.el_max_deg) = (numbers[0], numbers[1]);
                }
                "range" => {
                    want(2)?;
                    (c.range_min_m, c.range_max_m) = (numbers[0], numbers[1]);
                }
                "pos" => {
                    want(3)?;
                    c.mount.position_m = [numbers[0], numbers[1], numbers[2]];
                }
                "rpy" => {
                    want(3)?;
                    (c.mount.roll_deg, c.mount.pitch_deg, c.mount.yaw_deg) =
                        (numbers[0], numbers[1], numbers[2]);
                }
                other => {
                    return Err(format!(
                        "unknown key `{other}` (expected az, el, range, pos, rpy)"
                    ))
                }
            }
        }
        c.validate().map_err(|e| e.to_string())?;
        Ok(c)
    }

    /// The `--sensor` coverage syntax of this coverage, every key written
    /// (`az=..,el=..,range=..,pos=..,rpy=..`): [`Coverage::parse_fields`]
    /// reads it back to the same value, bit for bit (each number is
    /// written as the shortest text that parses back to it; an unbounded
    /// range as `inf`).
    pub fn to_fields(&self) -> String {
        let m = &self.mount;
        let [x, y, z] = m.position_m;
        format!(
            "az={}:{},el={}:{},range={}:{},pos={x}:{y}:{z},rpy={}:{}:{}",
            self.az_min_deg,
            self.az_max_deg,
            self.el_min_deg,
            self.el_max_deg,
            self.range_min_m,
            self.range_max_m,
            m.roll_deg,
            m.pitch_deg,
            m.yaw_deg,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn camera() -> Coverage {
        // An 87 x 58 degree forward depth camera, 0.2-10 m, pitched 10
        // degrees down, 0.1 m ahead of the centre.
        Coverage {
            mount: Mount {
                position_m: [0.1, 0.0, 0.0],
                pitch_deg: 10.0,
                ..Mount::default()
            },
            az_min_deg: -43.5,
            az_max_deg: 43.5,
            el_min_deg: -29.0,
            el_max_deg: 29.0,
            range_min_m: 0.2,
            range_max_m: 10.0,
        }
    }

    #[test]
    fn a_forward_camera_sees_ahead_not_behind_nor_beyond_its_range() {
        let c = camera();
        assert!(c.contains(Vec3::new(3.0, 0.0, 0.0)));
        assert!(c.contains(Vec3::new(3.0, 2.0, 0.0)), "33.7 deg left");
        assert!(!c.contains(Vec3::new(3.0, 3.5, 0.0)), "49 deg left");
        assert!(!c.contains(Vec3::new(-3.0, 0.0, 0.0)), "behind");
        assert!(!c.contains(Vec3::new(12.0, 0.0, 0.0)), "beyond 10 m");
        assert!(
            !c.contains(Vec3::new(0.25, 0.0, 0.0)),
            "0.15 m from the lens"
        );
        // Pitched 10 deg down (positive pitch about y turns x towards -z):
        // 35 deg below the body horizon is 25 deg below the optical axis.
        let down35 = Vec3::new(35f32.to_radians().cos(), 0.0, -35f32.to_radians().sin()) * 3.0;
        assert!(c.contains(down35 + Vec3::new(0.1, 0.0, 0.0)));
        let up25 = Vec3::new(25f32.to_radians().cos(), 0.0, 25f32.to_radians().sin()) * 3.0;
        assert!(
            !c.contains(up25 + Vec3::new(0.1, 0.0, 0.0)),
            "35 deg above the axis"
        );
    }

    #[test]
    fn azimuth_ranges_may_run_past_180() {
        let rear = Coverage {
            az_min_deg: 135.0,
            az_max_deg: 225.0,
            ..Coverage::ALL_ROUND
        };
        assert!(rear.contains(Vec3::new(-1.0, 0.0, 0.0)));
        assert!(rear.contains(Vec3::new(-1.0, -0.9, 0.0)), "-138 deg");
        assert!(!rear.contains(Vec3::new(0.0, -1.0, 0.0)), "-90 deg");
        assert!(Coverage::ALL_ROUND.contains(Vec3::new(0.0, 0.0, -5.0)));
        assert!(Coverage::ALL_ROUND.contains(Vec3::ZERO));
    }

    #[test]
    fn bad_fields_are_named_with_their_rule() {
        let e = Coverage {
            az_min_deg: 10.0,
            az_max_deg: -10.0,
            ..Coverage::ALL_ROUND
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "az_max_deg");
        assert!(e.to_string().contains("[az_min_deg"), "{e}");
        let e = Coverage::parse_fields("el=-10:100").unwrap_err();
        assert!(
            e.contains("el_max_deg") && e.contains("[el_min_deg, 90]"),
            "{e}"
        );
        let e = Coverage::parse_fields("range=5:1").unwrap_err();
        assert!(e.contains("range_max_m"), "{e}");
        let e = Coverage::parse_fields("fov=90").unwrap_err();
        assert!(e.contains("unknown key `fov`"), "{e}");
        let e = Coverage::parse_fields("pos=1:2").unwrap_err();
        assert!(e.contains("expected 3 numbers"), "{e}");
        let c = Coverage::parse_fields(
            "az=-43.5:43.5, el=-29:29, range=0.2:10, pos=0.1:0:0, rpy=0:10:0",
        )
        .unwrap();
        assert_eq!(c, camera());
    }

    #[test]
    fn to_fields_is_read_back_by_parse_fields() {
        assert_eq!(
            camera().to_fields(),
            "az=-43.5:43.5,el=-29:29,range=0.2:10,pos=0.1:0:0,rpy=0:10:0"
        );
        let all = Coverage::ALL_ROUND.to_fields();
        assert!(all.contains("range=0:inf"), "{all}");
        assert_eq!(Coverage::parse_fields(&all), Ok(Coverage::ALL_ROUND));
    }

    proptest! {
        /// What [`Coverage::to_fields`] writes, [`Coverage::parse_fields`]
        /// reads back to the same coverage, for any valid one.
        #[test]
        fn to_fields_round_trips(
            az_lo in -180.0f32..180.0, az_w in 0.0f32..360.0,
            el_lo in -90.0f32..90.0, el_w in 0.0f32..1.0,
            r_lo in 0.0f32..5.0, r_w in 0.001f32..100.0,
            px in -1.0f32..1.0, py in -1.0f32..1.0, pz in -1.0f32..1.0,
            roll in -180.0f32..180.0, pitch in -90.0f32..90.0, yaw in -360.0f32..360.0,
        ) {
            let c = Coverage {
                mount: Mount { position_m: [px, py, pz], roll_deg: roll, pitch_deg: pitch, yaw_deg: yaw },
                az_min_deg: az_lo,
                az_max_deg: az_lo + az_w,
                el_min_deg: el_lo,
                el_max_deg: el_lo + el_w * (90.0 - el_lo),
                range_min_m: r_lo,
                range_max_m: r_lo + r_w,
            };
            prop_assume!(c.validate().is_ok());
            prop_assert_eq!(Coverage::parse_fields(&c.to_fields()), Ok(c));
        }

        /// The covered set does not depend on how the azimuth range is
        /// written: shifting both ends by 360 degrees covers the same points.
        #[test]
        fn azimuth_shift_by_a_turn_changes_nothing(
            lo in -180.0f32..180.0, width in 0.0f32..180.0,
            x in -5.0f32..5.0, y in -5.0f32..5.0, z in -5.0f32..5.0,
        ) {
            let a = Coverage { az_min_deg: lo, az_max_deg: lo + width, ..Coverage::ALL_ROUND };
            let b = Coverage { az_min_deg: lo - 360.0, az_max_deg: lo + width - 360.0, ..a };
            let p = Vec3::new(x, y, z);
            prop_assert_eq!(a.contains(p), b.contains(p));
        }

        /// A mount moves and turns the covered space with it: the point the
        /// mount maps from sensor coordinates is covered exactly when the
        /// sensor-frame point is covered by the same sensor at the origin.
        #[test]
        fn the_mount_carries_the_coverage(
            px in -1.0f32..1.0, py in -1.0f32..1.0, pz in -1.0f32..1.0,
            roll in -180.0f32..180.0, pitch in -89.0f32..89.0, yaw in -180.0f32..180.0,
            x in -5.0f32..5.0, y in -5.0f32..5.0, z in -5.0f32..5.0,
        ) {
            let at_origin = Coverage {
                az_min_deg: -60.0, az_max_deg: 30.0, el_min_deg: -20.0, el_max_deg: 40.0,
                range_min_m: 0.3, range_max_m: 4.0, ..Coverage::ALL_ROUND
            };
            let mount = Mount { position_m: [px, py, pz], roll_deg: roll, pitch_deg: pitch, yaw_deg: yaw };
            let mounted = Coverage { mount, ..at_origin };
            let q = Vec3::new(x, y, z);
            // Keep clear of the boundaries, where f32 rounding may differ.
            let r = q.length();
            let el = (q.z / r).asin().to_degrees();
            let az = q.y.atan2(q.x).to_degrees();
            let near = |a: f32, b: f32| (a - b).abs() < 0.01;
            prop_assume!(!near(r, 0.3) && !near(r, 4.0) && !near(el, -20.0) && !near(el, 40.0)
                && !near(az, -60.0) && !near(az, 30.0) && r > 1e-3);
            let p = mount.rotation() * q + Vec3::new(px, py, pz);
            prop_assert_eq!(mounted.contains(p), at_origin.contains(q));
        }
    }
}
