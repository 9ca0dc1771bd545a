//! The cloud the ground station sees, reduced to a bandwidth budget: one
//! point per voxel, then an even stride down to the points a frame may
//! carry. The ground's view needs the shape of the surroundings, not every
//! return; the filter on the vehicle always steps on the full cloud.

use sepf_msgs::Point;

use crate::wire::cloud_frame_len;

/// How the cloud is reduced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// Bytes per second the cloud may use on the link.
    pub bytes_per_s: u64,
    /// Cloud frames per second at most.
    pub frames_per_s: f64,
    /// Voxel edge, m (0: no voxel step).
    pub voxel_m: f32,
}

impl Budget {
    /// Points one frame may carry within the budget (at least 0).
    pub fn max_points(&self) -> usize {
        let per_frame = (self.bytes_per_s as f64 / self.frames_per_s.max(1e-3)) as usize;
        per_frame.saturating_sub(cloud_frame_len(0)) / 12
    }
}

/// Reduces clouds in buffers allocated for the largest cloud seen (no
/// allocation per frame once they fit).
#[derive(Debug, Clone)]
pub struct Reducer {
    budget: Budget,
    keys: Vec<u64>,
    out: Vec<Point>,
}

const EMPTY: u64 = u64::MAX;

fn voxel_key(p: Point, inv: f32) -> Option<u64> {
    let c = [p.x * inv, p.y * inv, p.z * inv];
    if !c.iter().all(|v| v.is_finite() && v.abs() < 1.0e6) {
        return None;
    }
    let q = |v: f32| (v.floor() as i64 + (1 << 20)) as u64 & 0x1f_ffff;
    Some(q(c[0]) | q(c[1]) << 21 | q(c[2]) << 42)
}

impl Reducer {
    /// A reducer for `budget`.
    pub fn new(budget: Budget) -> Self {
        Self {
            budget,
            keys: Vec::new(),
            out: Vec::new(),
        }
    }

    /// The budget.
    pub fn budget(&self) -> &Budget {
        &self.budget
    }

    /// `points` reduced: non-finite points dropped, one per voxel, then
    /// every k-th so at most [`Budget::max_points`] remain.
    pub fn reduce(&mut self, points: &[Point]) -> &[Point] {
        let max = self.budget.max_points();
        self.out.clear();
        if max == 0 {
            return &self.out;
        }
        // A first stride keeps the voxel table small for huge clouds.
        let pre = points.len().div_ceil(max * 4).max(1);
        if self.budget.voxel_m > 0.0 {
            let inv = 1.0 / self.budget.voxel_m;
            let slots = (points.len() / pre + 1).next_power_of_two() * 2;
            if self.keys.len() < slots {
                self.keys.resize(slots, EMPTY);
            }
            let table = &mut self.keys[..slots];
            table.fill(EMPTY);
            let mask = slots - 1;
            for &p in points.iter().step_by(pre) {
                let Some(key) = voxel_key(p, inv) else {
                    continue;
                };
                let mut h = (key.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 20) as usize & mask;
                loop {
                    if table[h] == EMPTY {
                        table[h] = key;
                        self.out.push(p);
                        break;
                    }
                    if table[h] == key {
                        break;
                    }
                    h = (h + 1) & mask;
                }
            }
        } else {
            self.out.extend(
                points
                    .iter()
                    .step_by(pre)
                    .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite()),
            );
        }
        if self.out.len() > max {
            let n = self.out.len();
            // An even stride over the kept points, in place.
            for i in 0..max {
                self.out[i] = self.out[i * n / max];
            }
            self.out.truncate(max);
        }
        &self.out
    }
}

/// What the cloud may still spend on the link: bytes accrue at the budget's
/// rate up to one frame's worth, from empty, so the bytes sent by any time
/// `t` after the start never exceed `rate × t`.
#[derive(Debug, Clone)]
pub struct TokenBucket {
    bytes_per_s: f64,
    capacity: f64,
    tokens: f64,
    last_ns: Option<u64>,
}

impl TokenBucket {
    /// A bucket of `capacity` bytes filling at `bytes_per_s`, empty.
    pub fn new(bytes_per_s: u64, capacity: usize) -> Self {
        Self {
            bytes_per_s: bytes_per_s as f64,
            capacity: capacity as f64,
            tokens: 0.0,
            last_ns: None,
        }
    }

    /// Accrues what the time since the last call earned (the first call
    /// starts the clock).
    pub fn refill(&mut self, now_ns: u64) {
        if let Some(last) = self.last_ns {
            let dt = now_ns.saturating_sub(last) as f64 / 1e9;
            self.tokens = (self.tokens + dt * self.bytes_per_s).min(self.capacity);
        }
        self.last_ns = Some(now_ns);
    }

    /// Whether `bytes` may go now.
    pub fn allows(&self, bytes: usize) -> bool {
        self.tokens >= bytes as f64
    }

    /// Spends `bytes` (after [`Self::allows`]).
    pub fn spend(&mut self, bytes: usize) {
        self.tokens -= bytes as f64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Whatever the poll times and frame sizes, what was sent by any
        /// time never exceeds the budget times the time since the start.
        #[test]
        fn the_bucket_never_lets_more_than_the_budget_through(
            steps in proptest::collection::vec((0u64..50_000_000, 1usize..20_000), 1..400),
        ) {
            let rate = 100_000u64;
            let mut b = TokenBucket::new(rate, 20_000);
            let start = 1_000_000_000u64;
            let mut now = start;
            let mut sent = 0usize;
            b.refill(now);
            for (dt, frame) in steps {
                now += dt;
                b.refill(now);
                if b.allows(frame) {
                    b.spend(frame);
                    sent += frame;
                }
                let allowed = rate as f64 * (now - start) as f64 / 1e9;
                prop_assert!(sent as f64 <= allowed + 1e-6, "{sent} > {allowed}");
            }
        }
    }

    fn grid(n: usize, step: f32) -> Vec<Point> {
        (0..n * n)
            .map(|i| Point::new((i % n) as f32 * step, (i / n) as f32 * step, 1.0))
            .collect()
    }

    #[test]
    fn a_frame_fits_its_share_of_the_budget() {
        let b = Budget {
            bytes_per_s: 100_000,
            frames_per_s: 5.0,
            voxel_m: 0.0,
        };
        let max = b.max_points();
        assert!(cloud_frame_len(max) <= 20_000 && cloud_frame_len(max + 1) > 20_000);
        let mut r = Reducer::new(b);
        let cloud = grid(200, 0.01);
        let out = r.reduce(&cloud);
        assert_eq!(out.len(), max);
        // Spread over the whole cloud, not its first rows.
        let max_y = out.iter().map(|p| p.y).fold(0.0, f32::max);
        assert!(max_y > 1.9, "{max_y}");
    }

    #[test]
    fn one_point_per_voxel_and_no_non_finite_point() {
        let mut r = Reducer::new(Budget {
            bytes_per_s: 10_000_000,
            frames_per_s: 5.0,
            voxel_m: 0.1,
        });
        let mut cloud = grid(100, 0.01); // 1 m x 1 m at 1 cm: 100 voxels
        cloud.push(Point::new(f32::NAN, 0.0, 0.0));
        let out = r.reduce(&cloud).to_vec();
        assert_eq!(out.len(), 100);
        assert!(out.iter().all(|p| p.x.is_finite()));
        let mut keys: Vec<u64> = out.iter().map(|&p| voxel_key(p, 10.0).unwrap()).collect();
        keys.sort_unstable();
        keys.dedup();
        assert_eq!(keys.len(), 100);
    }
}
