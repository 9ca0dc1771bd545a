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
//! real obstacle there is seen again before it is near. Both checks use
//! hash grids built in buffers allocated once (no allocation per frame): a
//! point is looked up in its own small cell first (in a dense cloud its
//! neighbour is there), then searched exactly. A frame with more near
//! points than the grid holds is checked out to the radius its nearest
//! points fill ([`checked_radius`]); the points beyond are kept unchecked
//! and counted, never thinned.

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

/// The 27 cells around a cell, its own first, then the 6 sharing a face,
/// then the rest.
const NEIGHBOUR_CELLS: [[i32; 3]; 27] = {
    let mut cells = [[0i32; 3]; 27];
    let mut n = 1;
    let mut rank = 1;
    // Rank = how many coordinates are off (1: a face, 2: an edge, 3: a
    // corner).
    while rank <= 3 {
        let mut i = 0;
        while i < 27 {
            let d = [i / 9 - 1, (i / 3) % 3 - 1, i % 3 - 1];
            let off = (d[0] != 0) as i32 + (d[1] != 0) as i32 + (d[2] != 0) as i32;
            if off == rank {
                cells[n] = d;
                n += 1;
            }
            i += 1;
        }
        rank += 1;
    }
    cells
};

/// A spatial hash of up to `capacity` points with a fixed cell size,
/// allocated once: points are [`Grid::insert`]ed, then [`Grid::seal`]
/// sorts them by bucket (a counting sort), so the points of one bucket lie
/// next to each other and a query reads them in one run of memory. A
/// linked list per cell, which this replaced, cost a cache miss per
/// candidate: 350 ns a point in a 60k-point room scan.
#[derive(Debug, Clone)]
pub(crate) struct Grid {
    cell_m: f32,
    /// Bucket `h`'s points are `sorted[start[h]..start[h + 1]]` once sealed.
    start: Vec<u32>,
    /// The points by bucket, each with its insertion index.
    sorted: Vec<(Vec3, u32)>,
    /// The points as inserted, with their bucket.
    staged: Vec<(Vec3, u32)>,
    /// The bucket mask of this fill (the table is sized by its points).
    mask: usize,
    capacity: usize,
    /// Candidates read by queries (tests measure the search's work).
    #[cfg(test)]
    probes: std::cell::Cell<u64>,
}

fn cell_of(p: Vec3, cell_m: f32) -> [i32; 3] {
    // `f32::floor` is a libm call on baseline x86-64 (no SSE4.1 `roundps`):
    // 8 % of the debounce's time. Truncation, one down for negatives below
    // their integer, is the same for every finite value in i32's range.
    let floor = |x: f32| {
        let t = x as i32;
        t - i32::from((t as f32) > x)
    };
    let c = p / cell_m;
    [floor(c.x), floor(c.y), floor(c.z)]
}

fn hash(c: [i32; 3]) -> usize {
    // The three coordinates packed, then mixed (the 64-bit finaliser of
    // MurmurHash3) so the low bits the bucket mask keeps depend on every
    // bit of each: the common XOR of three products put the cells of a flat
    // wall into few buckets (6 candidates read a point where 1-2 are
    // needed). Collisions only cost time, every candidate is measured.
    let mut h = u64::from(c[0] as u32 & 0x1F_FFFF)
        | u64::from(c[1] as u32 & 0x1F_FFFF) << 21
        | u64::from(c[2] as u32 & 0x1F_FFFF) << 42;
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    h as usize
}

impl Grid {
    pub(crate) fn new(capacity: usize) -> Self {
        let table = (capacity * 2).next_power_of_two();
        Self {
            cell_m: 1.0,
            start: vec![0; table + 1],
            sorted: Vec::with_capacity(capacity),
            staged: Vec::with_capacity(capacity),
            mask: 0,
            capacity,
            #[cfg(test)]
            probes: Default::default(),
        }
    }

    /// Points it holds at most.
    pub(crate) fn capacity(&self) -> usize {
        self.capacity
    }

    /// Empties the grid and sets its cell size (the largest radius asked).
    pub(crate) fn reset(&mut self, cell_m: f32) {
        self.staged.clear();
        self.sorted.clear();
        self.mask = 0;
        self.cell_m = cell_m.max(1e-3);
    }

    /// Adds a point (found by queries once sealed); `false` when full.
    pub(crate) fn insert(&mut self, p: Vec3) -> bool {
        if self.staged.len() == self.capacity {
            return false;
        }
        self.staged.push((p, 0));
        true
    }

    /// Sorts the inserted points by bucket; queries see them from now on.
    /// The table has about two buckets a point (at least 64), so a small
    /// frame does not pay for a large capacity.
    pub(crate) fn seal(&mut self) {
        // Never more buckets than were allocated (`start` has one more).
        let table = (self.staged.len() * 2)
            .next_power_of_two()
            .max(64)
            .min(self.start.len() - 1);
        self.mask = table - 1;
        let start = &mut self.start[..=table];
        start.fill(0);
        for (p, bucket) in &mut self.staged {
            let h = hash(cell_of(*p, self.cell_m)) & self.mask;
            *bucket = h as u32;
            start[h + 1] += 1;
        }
        for h in 0..table {
            start[h + 1] += start[h];
        }
        // Place each point at its bucket's next free slot: `start[h]` runs
        // up to the next bucket's start, and is moved back after.
        self.sorted.clear();
        self.sorted.resize(self.staged.len(), (Vec3::ZERO, 0));
        for (i, (p, bucket)) in self.staged.iter().enumerate() {
            let h = *bucket as usize;
            self.sorted[start[h] as usize] = (*p, i as u32);
            start[h] += 1;
        }
        for h in (1..=table).rev() {
            start[h] = start[h - 1];
        }
        start[0] = 0;
    }

    /// The size of the bucket an average point lies in (`Σ n² / Σ n` over
    /// the buckets; 0 when empty): about what a search reads in its own
    /// bucket.
    pub(crate) fn crowding(&self) -> f32 {
        let (sum, sum2) = self.start[..=self.mask + 1]
            .windows(2)
            .map(|w| u64::from(w[1] - w[0]))
            .fold((0u64, 0u64), |(s, s2), n| (s + n, s2 + n * n));
        if sum == 0 {
            0.0
        } else {
            sum2 as f32 / sum as f32
        }
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.sorted.len()
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.sorted.is_empty()
    }

    /// Whether a point other than insertion index `skip` lies within
    /// `radius` of `p` (exact for `radius` up to the cell size: only the 27
    /// cells around `p` are searched). Sees the points of the last
    /// [`Self::seal`].
    pub(crate) fn any_within(&self, p: Vec3, radius: f32, skip: Option<usize>) -> bool {
        self.any_in_cells(p, radius, skip, &NEIGHBOUR_CELLS)
    }

    /// Whether a point other than insertion index `skip` in `p`'s own
    /// bucket lies within `radius` of it: a one-bucket look that finds
    /// every point of `p`'s cell (and of any cell sharing its bucket) when
    /// `radius` covers the cell's diagonal.
    pub(crate) fn any_in_own_cell(&self, p: Vec3, radius: f32, skip: Option<usize>) -> bool {
        self.any_in_cells(p, radius, skip, &NEIGHBOUR_CELLS[..1])
    }

    fn any_in_cells(&self, p: Vec3, radius: f32, skip: Option<usize>, cells: &[[i32; 3]]) -> bool {
        if self.sorted.is_empty() {
            return false;
        }
        let c = cell_of(p, self.cell_m);
        let r2 = radius * radius;
        let skip = skip.map_or(u32::MAX, |i| i as u32);
        // `p`'s own cell first: in a dense cloud the neighbour is nearly
        // always there, and a walk that starts in a corner cell checks every
        // point of up to 13 cells first (3.8 us a point in a 20k-point room
        // scan, examples/sensors_cost).
        cells.iter().any(|d| {
            let h = hash([c[0] + d[0], c[1] + d[1], c[2] + d[2]]) & self.mask;
            let run = &self.sorted[self.start[h] as usize..self.start[h + 1] as usize];
            run.iter().any(|(q, i)| {
                #[cfg(test)]
                self.probes.set(self.probes.get() + 1);
                *i != skip && q.distance_squared(p) <= r2
            })
        })
    }
}

/// One frame's checked points in two grids over the same insertion order:
/// a fine one, whose cell diagonal is the smallest neighbour radius
/// (`radius_m`), so a point with another in its own fine cell is supported
/// after one bucket; and the coarse one, whose cell is the largest radius,
/// for the exact search of the rest. The coarse grid alone read most of a
/// cell per point in a dense cloud: a 0.6 m cell of a wall scanned at 1 cm
/// holds 25k points, and the filter took 300 ms a 100k-point frame
/// (`examples/sensors_cost ... wall`).
///
/// The fine grid is built only for a crowded frame ([`CROWDED_BUCKET`]):
/// in a room scan (4-10 cm between points) a fine cell often holds one
/// point only, and building and reading it cost more than it saved (3.4
/// -> 6.0 ms a 20k-point frame, 21 -> 26 ms at 100k, where its average
/// point shares a coarse bucket with 330 others).
#[derive(Debug, Clone)]
pub(crate) struct FrameIndex {
    fine: Grid,
    coarse: Grid,
    fine_radius_m: f32,
    /// Whether this fill built the fine grid.
    crowded: bool,
}

/// A frame is crowded (see [`FrameIndex`]) when its average point lies in
/// a coarse bucket of more points than this ([`Grid::crowding`]). Measured
/// with `examples/sensors_cost`: the fine grid cost more than it saved in
/// room scans (crowding 78-330) and saved most of the time in walls seen
/// at 1 cm (1860-3870).
const CROWDED_BUCKET: f32 = 1024.0;

impl FrameIndex {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            fine: Grid::new(capacity),
            coarse: Grid::new(capacity),
            fine_radius_m: 0.0,
            crowded: false,
        }
    }

    pub(crate) fn capacity(&self) -> usize {
        self.coarse.capacity()
    }

    /// Empties both grids: the fine cell's diagonal is `fine_radius_m`, the
    /// coarse cell is `coarse_m` (the largest radius asked).
    pub(crate) fn reset(&mut self, fine_radius_m: f32, coarse_m: f32) {
        self.fine_radius_m = fine_radius_m;
        self.crowded = false;
        self.fine.reset(fine_radius_m / 3f32.sqrt());
        self.coarse.reset(coarse_m);
    }

    /// Adds a point to the coarse grid; `false` when full.
    pub(crate) fn insert(&mut self, p: Vec3) -> bool {
        self.coarse.insert(p)
    }

    /// Seals the coarse grid, and builds the fine one from the same points
    /// (same insertion indices) when the frame is crowded.
    pub(crate) fn seal(&mut self) {
        self.coarse.seal();
        self.crowded = self.coarse.crowding() > CROWDED_BUCKET;
        if self.crowded {
            for (p, _) in &self.coarse.staged {
                self.fine.insert(*p);
            }
            self.fine.seal();
        }
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.coarse.is_empty()
    }

    /// The exact search ([`Grid::any_within`] on the coarse grid), for
    /// `radius` up to the coarse cell.
    pub(crate) fn any_within(&self, p: Vec3, radius: f32, skip: Option<usize>) -> bool {
        self.coarse.any_within(p, radius, skip)
    }

    /// The cheap look, tried first: `p`'s own fine cell only. `true` only
    /// for a point within `radius` (every candidate is measured); `false`
    /// says nothing.
    pub(crate) fn any_in_own_fine_cell(&self, p: Vec3, radius: f32, skip: Option<usize>) -> bool {
        self.crowded && radius >= self.fine_radius_m && self.fine.any_in_own_cell(p, radius, skip)
    }

    /// The checked points in insertion order (the frame's order), each
    /// with its index.
    pub(crate) fn in_insertion_order(&self) -> &[(Vec3, u32)] {
        &self.coarse.staged
    }

    #[cfg(test)]
    fn probes(&self) -> u64 {
        self.fine.probes.get() + self.coarse.probes.get()
    }
}

/// Distance bands [`checked_radius`] sorts a frame's near points into.
const RADIUS_BANDS: usize = 64;

/// The radius within which a frame's near points (finite, nearer than
/// `near_m`) are checked: `near_m` when they fit in `capacity`, else the
/// largest multiple of `near_m / RADIUS_BANDS` within which they do (the
/// nearest points: a dense lidar's strays near the vehicle are still
/// dropped), 0 (nothing checked) when even the first band does not fit.
/// One pass over the frame, no allocation.
pub fn checked_radius(frame: &[Vec3], near_m: f32, capacity: usize) -> f32 {
    let bands = Bands::new(near_m);
    bands.limit(frame, capacity) as f32 * near_m / RADIUS_BANDS as f32
}

/// The distance bands of the near points: band `b` holds the points whose
/// distance from the vehicle centre is in `[b, b + 1) · near_m /
/// RADIUS_BANDS`. Counting and checking use this one computation, so the
/// points checked are exactly the ones counted.
#[derive(Clone, Copy)]
struct Bands {
    near2: f32,
    scale: f32,
}

impl Bands {
    fn new(near_m: f32) -> Self {
        Self {
            near2: near_m * near_m,
            scale: RADIUS_BANDS as f32 / near_m.max(f32::MIN_POSITIVE),
        }
    }

    /// Whether `p` is a near point (finite, nearer than `near_m`).
    fn is_near(&self, p: Vec3) -> bool {
        p.is_finite() && p.length_squared() < self.near2
    }

    /// The band of `p`, `None` when it is not a near point.
    fn of(&self, p: Vec3) -> Option<usize> {
        self.is_near(p)
            .then(|| ((p.length_squared().sqrt() * self.scale) as usize).min(RADIUS_BANDS - 1))
    }

    /// How many bands, from the nearest, are checked: all when every near
    /// point fits in `capacity` (counted without a square root: the usual
    /// case), else the most whose points do.
    fn limit(&self, frame: &[Vec3], capacity: usize) -> usize {
        if frame.iter().filter(|p| self.is_near(**p)).count() <= capacity {
            return RADIUS_BANDS;
        }
        let mut counts = [0usize; RADIUS_BANDS];
        for p in frame {
            if let Some(b) = self.of(*p) {
                counts[b] += 1;
            }
        }
        let mut within = 0usize;
        for (band, n) in counts.iter().enumerate() {
            if within + n > capacity {
                return band;
            }
            within += n;
        }
        RADIUS_BANDS
    }
}

/// What one frame's debounce did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StrayOutcome {
    /// Near points dropped as unsupported.
    pub dropped: u64,
    /// Near points passed unchecked because the frame had more than the
    /// capacity: those beyond [`checked_radius`].
    pub unchecked: u64,
}

/// The debounce of one sensor: the previous frame's near points and the
/// scratch grid, allocated once.
#[derive(Debug, Clone)]
pub struct StrayDebounce {
    rule: StrayRule,
    current: FrameIndex,
    previous: FrameIndex,
    previous_stamp_ns: Option<u64>,
}

impl StrayDebounce {
    /// A debounce with no previous frame.
    pub fn new(rule: StrayRule) -> Self {
        Self {
            rule,
            current: FrameIndex::new(rule.capacity),
            previous: FrameIndex::new(rule.capacity),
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
        let bands = Bands::new(rule.near_m);
        let is_near = |p: &Vec3| bands.is_near(*p);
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
        self.current.reset(rule.radius_m, cell);
        // Counted first, by distance: a frame with more near points than
        // the grid holds is checked out to the largest radius whose points
        // fit ([`checked_radius`]), the nearest ones, which are the ones
        // that stop the vehicle; the points beyond it are passed unchecked
        // and counted. Filling the grid up to an overflow would cost the
        // most exactly when nothing is checked (2.4 ms of 2.8 for a 100k
        // point room scan, all nearer than `near_m`: examples/sensors_cost).
        let limit = bands.limit(frame, self.current.capacity());
        // A frame that fits (the usual case) is checked out to `near_m`:
        // no band, and no square root, per point.
        let is_checked = |p: &Vec3| {
            if limit == RADIUS_BANDS {
                is_near(p)
            } else {
                bands.of(*p).is_some_and(|b| b < limit)
            }
        };
        for p in frame.iter().filter(|p| is_checked(p)) {
            // Room for every checked point: counted above.
            let inserted = self.current.insert(*p);
            debug_assert!(inserted);
        }
        self.current.seal();
        let mut outcome = StrayOutcome::default();
        let has_previous = self.previous_stamp_ns.is_some() && !self.previous.is_empty();
        let mut k = 0usize;
        for p in frame {
            if !is_near(p) {
                out.push(*p);
                continue;
            }
            if !is_checked(p) {
                outcome.unchecked += 1;
                out.push(*p);
                continue;
            }
            let i = k;
            k += 1;
            let radius = rule.radius_at(p.length());
            let r2 = radius * radius;
            // The checked points before and after this one first: a lidar's
            // or a camera's points arrive in scan order, so a point's
            // neighbour is nearly always next to it, and reading it costs
            // nothing against a bucket read at random (the grid's search
            // alone was 2.4 ms of a 100k-point room scan). Then both
            // frames' own fine cells before either exact search: a
            // repeated point is found in one bucket of the previous frame.
            let checked = self.current.in_insertion_order();
            let beside = |j: usize| {
                checked
                    .get(j)
                    .is_some_and(|(q, _)| q.distance_squared(*p) <= r2)
            };
            let moved = *p + motion;
            let supported = (i > 0 && beside(i - 1))
                || beside(i + 1)
                || self.current.any_in_own_fine_cell(*p, radius, Some(i))
                || (has_previous && self.previous.any_in_own_fine_cell(moved, radius, None))
                || self.current.any_within(*p, radius, Some(i))
                || (has_previous && self.previous.any_within(moved, radius, None));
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

    /// Deterministic draws in [0, 1) from `seed` (xorshift64).
    fn uniform(mut state: u64) -> impl FnMut() -> f32 {
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    /// `n` points of a wall `x` m ahead, `cols` a row and `step` m apart,
    /// centred on the x axis, row after row (a scan's order).
    fn wall(n: usize, cols: usize, step: f32, x: f32) -> Vec<Vec3> {
        let half = cols as f32 * step / 2.0;
        (0..n)
            .map(|i| {
                Vec3::new(
                    x,
                    (i % cols) as f32 * step - half,
                    (i / cols) as f32 * step - half,
                )
            })
            .collect()
    }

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
    fn a_dense_frame_is_checked_out_to_the_radius_that_fits() {
        let rule = StrayRule {
            capacity: 100,
            ..StrayRule::default()
        };
        // 400 points of a wall 5 m ahead (dense: 5 cm apart), a supported
        // pair 1.5 m away and a lone stray 1 m away.
        let mut frame = wall(400, 20, 0.05, 5.0);
        let pair = Vec3::new(1.5, 0.3, 0.0);
        frame.extend([pair, pair + Vec3::new(0.0, 0.0, 0.1)]);
        let stray = Vec3::new(1.0, -0.4, 0.2);
        frame.push(stray);
        // The wall's band (5.0-5.156 m with 64 bands over 10 m) does not
        // fit: the check reaches out to its inner edge.
        let r = checked_radius(&frame, rule.near_m, rule.capacity);
        assert!(r > 1.5 && r <= 5.0, "{r}");
        let mut d = StrayDebounce::new(rule);
        let (out, o) = run(&mut d, &frame, 0);
        assert_eq!((o.dropped, o.unchecked), (1, 400));
        assert!(!out.contains(&stray), "the near stray is dropped");
        assert!(out.contains(&pair));
        assert_eq!(out.len(), 402);
        // Within capacity: checked out to NEAR_M.
        assert_eq!(
            checked_radius(&frame[..99], rule.near_m, rule.capacity),
            10.0
        );
        // Even the nearest band over capacity: nothing is checked.
        let crowd = vec![Vec3::new(0.05, 0.0, 0.0); 101];
        assert_eq!(checked_radius(&crowd, rule.near_m, rule.capacity), 0.0);
    }

    #[test]
    fn a_dense_wall_is_kept_after_a_few_candidates_a_point() {
        // A wall 4 m ahead scanned at 1 cm (as a depth camera close up):
        // a coarse 0.6 m cell holds 3600 of its points, and the search that
        // walked it read most of a cell a point. Every point is kept, and
        // each after a few candidates, in the first frame (its own) and the
        // next (the previous frame's points found too). The points come in
        // no scan order (a stride through the rows): in row order the
        // neighbour test supports every point before any grid is read, and
        // this is the fine grid's test.
        let rows = wall(40_000, 200, 0.01, 4.0);
        let wall: Vec<Vec3> = (0..rows.len())
            .map(|k| rows[k * 7919 % rows.len()])
            .collect();
        let mut d = StrayDebounce::new(StrayRule::default());
        for frame in 0..2 {
            let before = d.current.probes() + d.previous.probes();
            let (out, o) = run(&mut d, &wall, frame * 50 * MS);
            assert_eq!((out.len(), o.dropped, o.unchecked), (wall.len(), 0, 0));
            let probes = d.current.probes() + d.previous.probes() - before;
            let per_point = probes as f64 / wall.len() as f64;
            assert!(
                per_point < 2.0,
                "frame {frame}: {per_point} candidates a point"
            );
        }
        // A lone stray in front of it still costs only the cells around it,
        // and is dropped.
        let mut frame = wall.clone();
        let stray = Vec3::new(2.0, 0.3, 0.1);
        frame.push(stray);
        let (out, o) = run(&mut d, &frame, 100 * MS);
        assert_eq!(o.dropped, 1);
        assert!(!out.contains(&stray));
    }

    /// The debounce keeps exactly the points its rule supports, checked
    /// against a search of every point: near points (finite, nearer than
    /// `NEAR_M`) with another near point of the frame, or a near point of
    /// the previous frame moved by `v dt`, within `radius_at(|p|)`. Frames
    /// mix scan-ordered rows (neighbours one after another), a shuffled
    /// cluster, lone strays, repeated points and far points.
    #[test]
    fn the_debounce_keeps_exactly_the_supported_points() {
        let mut next = uniform(0x9E37_79B9_7F4A_7C15);
        let rule = StrayRule::default();
        let v = Vec3::new(0.5, 0.0, 0.0);
        let mut d = StrayDebounce::new(rule);
        let mut previous: Vec<Vec3> = Vec::new();
        for f in 0..6u64 {
            let mut frame = Vec::new();
            // A row of a scan: consecutive points 2-40 cm apart.
            let mut p = Vec3::new(2.0 + next() * 6.0, next() * 4.0 - 2.0, next() - 0.5);
            for _ in 0..300 {
                p += Vec3::new(0.0, 0.02 + 0.38 * next(), 0.05 * (next() - 0.5));
                frame.push(p);
            }
            // A cluster in no order, strays, a point far away, a repeat of
            // one of the previous frame's points, a duplicate.
            for _ in 0..200 {
                frame.push(Vec3::new(3.0, 1.0, 0.0) + (Vec3::new(next(), next(), next()) - 0.5));
            }
            for _ in 0..20 {
                frame.push((Vec3::new(next(), next(), next()) - 0.5) * 16.0);
            }
            frame.push(Vec3::new(30.0, 0.0, 0.0));
            if let Some(q) = previous.get(7) {
                frame.push(*q - v * 0.05);
            }
            frame.push(frame[3]);
            let near = |q: &Vec3| q.is_finite() && q.length_squared() < rule.near_m * rule.near_m;
            let expect: Vec<Vec3> = frame
                .iter()
                .enumerate()
                .filter(|(i, p)| {
                    if !near(p) {
                        return true;
                    }
                    let r2 = rule.radius_at(p.length()).powi(2);
                    let here = frame
                        .iter()
                        .enumerate()
                        .any(|(j, q)| j != *i && near(q) && q.distance_squared(**p) <= r2);
                    let moved = **p + v * 0.05;
                    let before = previous
                        .iter()
                        .any(|q| near(q) && q.distance_squared(moved) <= r2);
                    here || before
                })
                .map(|(_, p)| *p)
                .collect();
            let mut out = Vec::new();
            let o = d.filter(&frame, f * 50 * MS, v, &mut out);
            assert_eq!(o.unchecked, 0);
            assert_eq!(out, expect, "frame {f}");
            assert_eq!(o.dropped as usize, frame.len() - expect.len());
            assert!(o.dropped > 0 || f > 0, "frame {f}: some strays dropped");
            previous = frame;
        }
    }

    #[test]
    fn the_neighbour_cells_are_the_27_around_own_cell_first() {
        assert_eq!(NEIGHBOUR_CELLS[0], [0, 0, 0]);
        let mut seen = NEIGHBOUR_CELLS.to_vec();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 27);
        assert!(seen.iter().flatten().all(|c| (-1..=1).contains(c)));
        let off = |d: &[i32; 3]| d.iter().filter(|c| **c != 0).count();
        assert!(NEIGHBOUR_CELLS.windows(2).all(|w| off(&w[0]) <= off(&w[1])));
    }

    #[test]
    fn the_grid_answers_as_a_search_of_every_point() {
        // Deterministic pseudo-random points in a 4 m cube (a few dense
        // clusters and a sparse rest) against a brute-force search, with
        // and without skipping a point's own index, over two fills.
        let mut next = uniform(0x2545_F491_4F6C_DD1D);
        let mut g = Grid::new(600);
        for fill in 0..2 {
            let mut pts = Vec::new();
            for i in 0..500 {
                let spread = if i % 3 == 0 { 4.0 } else { 0.3 };
                let centre = Vec3::splat((i % 5) as f32 * 0.7 - 1.5);
                pts.push(centre + (Vec3::new(next(), next(), next()) - 0.5) * spread);
            }
            g.reset(0.4 + 0.1 * fill as f32);
            for p in &pts {
                assert!(g.insert(*p));
            }
            g.seal();
            assert_eq!(g.len(), 500);
            for (i, p) in pts.iter().enumerate() {
                let radius = 0.05 + 0.3 * next();
                let brute = |skip: Option<usize>| {
                    pts.iter()
                        .enumerate()
                        .any(|(j, q)| Some(j) != skip && q.distance_squared(*p) <= radius * radius)
                };
                assert_eq!(
                    g.any_within(*p, radius, Some(i)),
                    brute(Some(i)),
                    "point {i}"
                );
                let probe = *p + Vec3::new(0.2, -0.1, 0.05);
                assert_eq!(g.any_within(probe, radius, None), {
                    pts.iter()
                        .any(|q| q.distance_squared(probe) <= radius * radius)
                });
            }
        }
    }

    #[test]
    fn cells_are_the_floor_of_the_coordinates() {
        for x in [-2.5f32, -2.0, -1e-3, 0.0, 1e-3, 0.6, 1.2, 7.99, -7.99] {
            let c = cell_of(Vec3::new(x, -x, x * 3.0), 0.6);
            let f = (Vec3::new(x, -x, x * 3.0) / 0.6).floor();
            assert_eq!(c, [f.x as i32, f.y as i32, f.z as i32], "{x}");
        }
    }

    #[test]
    fn the_grid_finds_neighbours_across_cells_and_forgets_on_reset() {
        let mut g = Grid::new(8);
        g.reset(0.5);
        assert!(g.insert(Vec3::new(0.49, 0.0, 0.0)));
        g.seal();
        assert!(g.any_within(Vec3::new(0.51, 0.0, 0.0), 0.1, None));
        assert!(!g.any_within(Vec3::new(0.51, 0.0, 0.0), 0.1, Some(0)));
        assert!(!g.any_within(Vec3::new(-0.2, 0.0, 0.0), 0.5, None));
        g.reset(0.5);
        g.seal();
        assert_eq!(g.len(), 0);
        assert!(!g.any_within(Vec3::new(0.49, 0.0, 0.0), 0.1, None));
        assert_eq!(g.capacity(), 8);
    }
}
