//! The stray-return debounce: a point near the vehicle enters the filter
//! only when something else supports it, so one spurious return (dust, a
//! rain drop, a multipath echo) for one frame does not stop the vehicle,
//! while a real obstacle, however thin, is seen again.
//!
//! A point within [`StrayRule::near_m`] of the vehicle centre is *supported*
//! when
//! - another point of the same frame lies within `ρ(r) = radius_m +
//!   radius_per_m · r` of it (r = its distance from the vehicle centre: the
//!   spacing of neighbouring beams grows with range), or
//! - a point of the same sensor's previous frame, moved by the vehicle's
//!   motion since (`q - v · Δt` in the body frame: a fixed obstacle comes
//!   closer as the vehicle flies at it), lies within `ρ(r)` of it. Rotation
//!   between the two frames is not compensated: at a yaw rate ω a point at
//!   distance r moves by `ω · Δt · r`, inside `ρ(r)` while `ω · Δt` is below
//!   `radius_per_m` (0.05 rad per frame by default: 1 rad/s at 20 Hz; a
//!   faster turn makes the check stricter, never looser).
//!
//! Unsupported near points are dropped and counted. Points beyond `near_m`
//! are always kept: they cannot stop the vehicle within one frame, and a
//! real obstacle there is seen again before it is near. Both checks use a
//! hash grid built in buffers allocated once (no allocation per frame);
//! a frame with more near points than the grid holds is passed unchecked
//! (every point kept, counted), never thinned.

use glam::Vec3;

/// The debounce's parameters (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrayRule {
    /// Neighbour radius at the vehicle centre, m.
    pub radius_m: f32,
    /// Growth of the neighbour radius per metre of distance, m/m.
    pub radius_per_m: f32,
    /// Points nearer than this to the vehicle centre are checked, m.
    pub near_m: f32,
    /// Most near points one frame may have to be checked (buffers are sized
    /// by it).
    pub capacity: usize,
}

impl Default for StrayRule {
    /// The defaults chosen from the measurement in
    /// `crates/failsafe/tests/stray_returns.rs` (docs/specification.md,
    /// "Several sensors, field of view, self and stray returns"): 0.1 m +
    /// 0.05 m per m, checked within 10 m (the default `r_s`: the outer SEPF reaches that far ahead, and a stray 6 m ahead at 2 m/s still cuts `v_ref` to 0.86 m/s for its frame), up to 65536 near points.
    fn default() -> Self {
        Self {
            radius_m: 0.1,
            radius_per_m: 0.05,
            near_m: 10.0,
            capacity: 65_536,
        }
    }
}

impl StrayRule {
    /// Parses `RADIUS_M:PER_M:NEAR_M` (the other fields at their defaults),
    /// or `off` for no debounce (`None`); the rule is validated. The
    /// filter's `--stray` and a scenario's `[fail_safe] stray` read this.
    pub fn parse_or_off(s: &str) -> Result<Option<Self>, String> {
        if s.trim() == "off" {
            return Ok(None);
        }
        let v: Vec<f32> = s
            .split(':')
            .map(|x| x.trim().parse::<f32>().map_err(|e| format!("`{x}`: {e}")))
            .collect::<Result<_, _>>()?;
        let [radius_m, radius_per_m, near_m] = v[..] else {
            return Err(format!(
                "expected RADIUS_M:PER_M:NEAR_M or off, got {} numbers",
                v.len()
            ));
        };
        let rule = Self {
            radius_m,
            radius_per_m,
            near_m,
            ..Self::default()
        };
        rule.validate()?;
        Ok(Some(rule))
    }

    /// The neighbour radius at distance `r` from the vehicle centre, m.
    pub fn radius_at(&self, r: f32) -> f32 {
        self.radius_m + self.radius_per_m * r
    }

    /// Checks the values: the first broken one, named with its rule.
    pub fn validate(&self) -> Result<(), String> {
        let check = |name: &str, v: f32| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {v}: must be finite and >= 0"))
            }
        };
        check("stray radius_m", self.radius_m)?;
        check("stray radius_per_m", self.radius_per_m)?;
        check("stray near_m", self.near_m)?;
        if self.capacity == 0 {
            return Err("stray capacity = 0: must be at least 1".into());
        }
        Ok(())
    }
}

const EMPTY: u32 = u32::MAX;

/// A spatial hash of up to `capacity` points with a fixed cell size: the
/// points of one cell are a linked list through `next`. Allocated once.
#[derive(Debug, Clone)]
pub(crate) struct Grid {
    cell_m: f32,
    heads: Vec<u32>,
    next: Vec<u32>,
    points: Vec<Vec3>,
    mask: usize,
}

fn cell_of(p: Vec3, cell_m: f32) -> [i32; 3] {
    let c = (p / cell_m).floor();
    [c.x as i32, c.y as i32, c.z as i32]
}

fn hash(c: [i32; 3]) -> usize {
    // Three large odd multipliers (a common spatial-hash choice); collisions
    // only cost time, every candidate's distance is checked.
    let h = (c[0] as u32).wrapping_mul(0x9E37_79B1)
        ^ (c[1] as u32).wrapping_mul(0x85EB_CA77)
        ^ (c[2] as u32).wrapping_mul(0xC2B2_AE3D);
    h as usize
}

impl Grid {
    pub(crate) fn new(capacity: usize) -> Self {
        let table = (capacity * 2).next_power_of_two();
        Self {
            cell_m: 1.0,
            heads: vec![EMPTY; table],
            next: Vec::with_capacity(capacity),
            points: Vec::with_capacity(capacity),
            mask: table - 1,
        }
    }

    /// Points it holds at most.
    pub(crate) fn capacity(&self) -> usize {
        self.points.capacity()
    }

    /// Empties the grid and sets its cell size (the largest radius asked).
    pub(crate) fn reset(&mut self, cell_m: f32) {
        for i in 0..self.points.len() {
            let h = hash(cell_of(self.points[i], self.cell_m)) & self.mask;
            self.heads[h] = EMPTY;
        }
        self.points.clear();
        self.next.clear();
        self.cell_m = cell_m.max(1e-3);
    }

    /// Adds a point; `false` when full.
    pub(crate) fn insert(&mut self, p: Vec3) -> bool {
        if self.points.len() == self.points.capacity() {
            return false;
        }
        let i = self.points.len() as u32;
        let h = hash(cell_of(p, self.cell_m)) & self.mask;
        self.points.push(p);
        self.next.push(self.heads[h]);
        self.heads[h] = i;
        true
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.points.len()
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Whether a point other than index `skip` lies within `radius` of `p`
    /// (exact for `radius` up to the cell size: only the 27 cells around
    /// `p` are searched).
    pub(crate) fn any_within(&self, p: Vec3, radius: f32, skip: Option<usize>) -> bool {
        let c = cell_of(p, self.cell_m);
        let r2 = radius * radius;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let h = hash([c[0] + dx, c[1] + dy, c[2] + dz]) & self.mask;
                    let mut i = self.heads[h];
                    while i != EMPTY {
                        let j = i as usize;
                        if Some(j) != skip && self.points[j].distance_squared(p) <= r2 {
                            return true;
                        }
                        i = self.next[j];
                    }
                }
            }
        }
        false
    }
}

/// What one frame's debounce did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StrayOutcome {
    /// Near points dropped as unsupported.
    pub dropped: u64,
    /// Near points passed unchecked because the frame had more than the
    /// capacity.
    pub unchecked: u64,
}

/// The debounce of one sensor: the previous frame's near points and the
/// scratch grid, allocated once.
#[derive(Debug, Clone)]
pub struct StrayDebounce {
    rule: StrayRule,
    current: Grid,
    previous: Grid,
    previous_stamp_ns: Option<u64>,
}

impl StrayDebounce {
    /// A debounce with no previous frame.
    pub fn new(rule: StrayRule) -> Self {
        Self {
            rule,
            current: Grid::new(rule.capacity),
            previous: Grid::new(rule.capacity),
            previous_stamp_ns: None,
        }
    }

    /// The rule in use.
    pub fn rule(&self) -> &StrayRule {
        &self.rule
    }

    /// Filters one frame taken at `stamp_ns` while the vehicle moved at
    /// `velocity` (body FLU, m/s): keeps (in order) the points of `frame`
    /// that pass, appends them to `out`, and remembers the frame's near
    /// points for the next.
    pub fn filter(
        &mut self,
        frame: &[Vec3],
        stamp_ns: u64,
        velocity: Vec3,
        out: &mut Vec<Vec3>,
    ) -> StrayOutcome {
        let rule = self.rule;
        let near2 = rule.near_m * rule.near_m;
        let is_near = |p: &Vec3| p.is_finite() && p.length_squared() < near2;
        let dt_s = match self.previous_stamp_ns {
            Some(t) if stamp_ns > t => (stamp_ns - t) as f32 * 1e-9,
            _ => 0.0,
        };
        // Where the previous frame's points are now (body frame): a fixed
        // point comes closer by the vehicle's motion. No motion known: none.
        let motion = if velocity.is_finite() {
            velocity * dt_s
        } else {
            Vec3::ZERO
        };
        // One cell size for both frames: the largest neighbour radius, so
        // every query is exact.
        let cell = rule.radius_at(rule.near_m);
        std::mem::swap(&mut self.current, &mut self.previous);
        self.current.reset(cell);
        // Counted first: a frame over the grid's capacity is passed
        // unchecked, and filling the grid up to the overflow would cost the
        // most exactly when nothing is checked (2.4 ms of 2.8 for a 100k
        // point room scan, all nearer than `near_m`: examples/sensors_cost).
        // Such a frame leaves the grid empty: the next one is checked in
        // itself only, not against an arbitrary part of this one.
        let overflow = frame.iter().filter(|p| is_near(p)).count() > self.current.capacity();
        if !overflow {
            for p in frame.iter().filter(|p| is_near(p)) {
                // Room for every near point: counted above.
                let inserted = self.current.insert(*p);
                debug_assert!(inserted);
            }
        }
        let mut outcome = StrayOutcome::default();
        let has_previous = self.previous_stamp_ns.is_some() && !self.previous.is_empty();
        let mut k = 0usize;
        for p in frame {
            if !is_near(p) {
                out.push(*p);
                continue;
            }
            if overflow {
                outcome.unchecked += 1;
                out.push(*p);
                continue;
            }
            let i = k;
            k += 1;
            let radius = rule.radius_at(p.length());
            let supported = self.current.any_within(*p, radius, Some(i))
                || (has_previous && self.previous.any_within(*p + motion, radius, None));
            if supported {
                out.push(*p);
            } else {
                outcome.dropped += 1;
            }
        }
        self.previous_stamp_ns = Some(stamp_ns);
        outcome
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn run(d: &mut StrayDebounce, frame: &[Vec3], t: u64) -> (Vec<Vec3>, StrayOutcome) {
        let mut out = Vec::new();
        let o = d.filter(frame, t, Vec3::new(0.5, 0.0, 0.0), &mut out);
        (out, o)
    }

    #[test]
    fn a_lone_point_for_one_frame_is_dropped_a_repeated_one_kept() {
        let mut d = StrayDebounce::new(StrayRule::default());
        let stray = Vec3::new(1.0, 0.2, 0.0);
        let far = Vec3::new(12.0, 0.0, 0.0);
        let (out, o) = run(&mut d, &[stray, far], 0);
        assert_eq!(out, vec![far], "a point beyond NEAR_M (10 m) always passes");
        assert_eq!(o.dropped, 1);
        // The same spot in the next frame, 5 cm closer after 0.1 s at
        // 0.5 m/s: persistence supports it.
        let (out, o) = run(&mut d, &[stray + Vec3::new(-0.05, 0.0, 0.0)], 100 * MS);
        assert_eq!(out.len(), 1);
        assert_eq!(o.dropped, 0);
        // A new lone point elsewhere: dropped again.
        let (out, _) = run(&mut d, &[Vec3::new(0.0, -1.5, 0.5)], 200 * MS);
        assert!(out.is_empty());
    }

    #[test]
    fn two_points_close_together_support_each_other() {
        let mut d = StrayDebounce::new(StrayRule::default());
        // 1 m away the radius is 0.15 m.
        let a = Vec3::new(1.0, 0.0, 0.0);
        let (out, _) = run(&mut d, &[a, a + Vec3::new(0.0, 0.0, 0.14)], 0);
        assert_eq!(out.len(), 2);
        let mut d = StrayDebounce::new(StrayRule::default());
        let (out, o) = run(&mut d, &[a, a + Vec3::new(0.0, 0.0, 0.2)], 0);
        assert!(out.is_empty(), "{out:?}");
        assert_eq!(o.dropped, 2);
    }

    #[test]
    fn a_frame_over_capacity_passes_unchecked() {
        let rule = StrayRule {
            capacity: 2,
            ..StrayRule::default()
        };
        let mut d = StrayDebounce::new(rule);
        let pts = [
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ];
        let (out, o) = run(&mut d, &pts, 0);
        assert_eq!(out.len(), 3);
        assert_eq!((o.dropped, o.unchecked), (0, 3));
        // The next frame (within capacity) is not checked against a part of
        // the unchecked one: a lone point near where one of them was is a
        // stray all the same.
        let (out, o) = run(&mut d, &[Vec3::new(1.0, 0.0, 0.0)], 50 * MS);
        assert!(out.is_empty());
        assert_eq!((o.dropped, o.unchecked), (1, 0));
    }

    #[test]
    fn the_grid_finds_neighbours_across_cells_and_forgets_on_reset() {
        let mut g = Grid::new(8);
        g.reset(0.5);
        assert!(g.insert(Vec3::new(0.49, 0.0, 0.0)));
        assert!(g.any_within(Vec3::new(0.51, 0.0, 0.0), 0.1, None));
        assert!(!g.any_within(Vec3::new(0.51, 0.0, 0.0), 0.1, Some(0)));
        assert!(!g.any_within(Vec3::new(-0.2, 0.0, 0.0), 0.5, None));
        g.reset(0.5);
        assert_eq!(g.len(), 0);
        assert!(!g.any_within(Vec3::new(0.49, 0.0, 0.0), 0.1, None));
        assert_eq!(g.capacity(), 8);
    }
}
