//! Several sensors in front of one filter: the union of the newest fresh
//! cloud of every sensor (by `CloudHeader.sensor_id`), per-sensor freshness
//! and loss counters, the field-of-view rule for commanded motion into space
//! no fresh sensor covers, the body box for self returns and the
//! stray-return debounce ([`crate::stray`]).
//!
//! [`MultiSensorFilter`] wraps [`FailSafeFilter`]: it keeps one slot per
//! sensor (the points of its newest cloud copied in, already cleared of
//! body-box and stray points, so the shared-memory sample is released at
//! once), builds the union into a buffer allocated once, and lets the
//! single-cloud rules decide the status from a *representative* cloud:
//!
//! - a sensor with **no declared coverage** is taken to see all round (what
//!   every publisher did before coverage existed), so nothing tells which
//!   space only it saw: when it is stale or missing, the whole filter brakes
//!   (`StaleCloud` / `NoCloud`, as with one sensor today);
//! - a sensor **with declared coverage** that is stale or missing takes only
//!   its space away: the others' points still enter the step, and commanded
//!   motion into space no fresh sensor covers is limited by the
//!   [`UncoveredPolicy`] (the reference says so in its flags);
//! - no usable sensor at all brakes (`NoCloud` / `StaleCloud`).
//!
//! With one sensor, no coverage declared, no body box and no debounce, the
//! union is that sensor's cloud, point for point, and the reference is the
//! one [`FailSafeFilter::compute`] gives (tested bit for bit below).
//!
//! The lockstep simulator calls it as the service does: [`MultiSensorFilter::receive`]
//! per sensor scan (sensor id, header facts, points), then
//! [`MultiSensorFilter::compute`] at the simulated time.

use glam::Vec3;
use sepf::Filter;
use sepf_msgs::{
    OperatorCommand, VehicleState, FRAME_BODY_FLU, MAX_SENSORS, REFERENCE_FLAG_SENSOR_MISSING,
    REFERENCE_FLAG_UNCOVERED, REFERENCE_FLAG_UNCOVERED_LIMITED,
};

use crate::coverage::Coverage;
use crate::filter::{fresh, CloudInfo, Computed, FailSafeFilter, Timed, Timeouts};
use crate::stray::{StrayDebounce, StrayOutcome, StrayRule};

/// What the filter does with commanded motion into space no fresh sensor
/// covers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum UncoveredPolicy {
    /// No motion into uncovered space: the reference keeps only its part
    /// along the nearest covered direction within [`BLOCK_SLIDE_DEG`] of it
    /// (sliding along the edge of the field of view), zero when there is
    /// none. The default (as PX4's `CP_GO_NO_DATA = 0`): the filter has not
    /// seen that space, so it cannot know the stopping distance there is
    /// free.
    #[default]
    Block,
    /// Motion into uncovered space at most this fast, m/s.
    Slow {
        /// The speed cap, m/s.
        speed_mps: f32,
    },
    /// Fly into uncovered space unchanged (the behaviour before coverage
    /// existed). **Unsafe**: an obstacle no sensor sees is hit at full speed.
    Allow,
}

impl core::str::FromStr for UncoveredPolicy {
    type Err = String;

    /// `block`, `allow` or `slow:SPEED` (m/s, > 0).
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "block" => Ok(Self::Block),
            "allow" => Ok(Self::Allow),
            _ => match s.strip_prefix("slow:") {
                Some(v) => match v.parse::<f32>() {
                    Ok(speed_mps) if speed_mps.is_finite() && speed_mps > 0.0 => {
                        Ok(Self::Slow { speed_mps })
                    }
                    _ => Err(format!("slow:{v}: the speed must be a number > 0 (m/s)")),
                },
                None => Err(format!("`{s}`: expected block, allow or slow:SPEED (m/s)")),
            },
        }
    }
}

impl core::fmt::Display for UncoveredPolicy {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Block => write!(f, "block"),
            Self::Allow => write!(f, "allow"),
            Self::Slow { speed_mps } => write!(f, "slow:{speed_mps}"),
        }
    }
}

/// [`UncoveredPolicy::Block`] keeps a reference's part along a covered
/// direction only within this angle of it, degrees: a command along the
/// edge of a camera's view slides along that edge, a command at right angles
/// to it stops, instead of turning into motion the pilot did not ask for.
pub const BLOCK_SLIDE_DEG: f32 = 30.0;

/// How many probe directions the coverage of a direction is judged on when
/// the command points into uncovered space (a Fibonacci sphere: about 9
/// degrees apart).
pub const PROBE_DIRECTIONS: usize = 512;

/// What the field-of-view rule did to one reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UncoveredLimit {
    /// The reference points into covered space (or is zero): unchanged.
    #[default]
    Covered,
    /// It points into uncovered space and the policy is `allow`: unchanged.
    Allowed,
    /// Capped to the `slow` speed.
    Slowed,
    /// Reduced by `block` (to its covered part, or zero).
    Blocked,
}

/// The field-of-view rule: `v_ref` limited by `policy` when its direction is
/// not covered. `covered(d)` says whether the unit direction `d` is covered;
/// `probes` are unit directions (see [`PROBE_DIRECTIONS`]).
pub fn limit_uncovered(
    v_ref: Vec3,
    policy: UncoveredPolicy,
    probes: &[Vec3],
    covered: impl Fn(Vec3) -> bool,
) -> (Vec3, UncoveredLimit) {
    let speed = v_ref.length();
    if !(speed.is_finite() && speed > 0.0) {
        return (v_ref, UncoveredLimit::Covered);
    }
    let d = v_ref / speed;
    if covered(d) {
        return (v_ref, UncoveredLimit::Covered);
    }
    match policy {
        UncoveredPolicy::Allow => (v_ref, UncoveredLimit::Allowed),
        UncoveredPolicy::Slow { speed_mps } => {
            (v_ref.clamp_length_max(speed_mps), UncoveredLimit::Slowed)
        }
        UncoveredPolicy::Block => {
            let min_cos = BLOCK_SLIDE_DEG.to_radians().cos();
            let best = probes
                .iter()
                .filter(|u| u.dot(d) >= min_cos && covered(**u))
                .map(|u| (u.dot(v_ref), *u))
                .fold(None::<(f32, Vec3)>, |acc, c| match acc {
                    Some(a) if a.0 >= c.0 => Some(a),
                    _ => Some(c),
                });
            let limited = best.map_or(Vec3::ZERO, |(along, u)| u * along.max(0.0));
            (limited, UncoveredLimit::Blocked)
        }
    }
}

/// `n` unit directions spread evenly over the sphere (Fibonacci lattice).
pub fn fibonacci_directions(n: usize) -> Vec<Vec3> {
    let golden = core::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f32;
            Vec3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

/// The box around the vehicle whose points are its own arms, legs and
/// gear (self returns): ignored and counted. Body frame FLU, m, ends
/// included.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyBox {
    /// Lower corner, m.
    pub min_m: [f32; 3],
    /// Upper corner, m.
    pub max_m: [f32; 3],
}

impl BodyBox {
    /// Whether `p` (body FLU, m) is inside.
    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(Vec3::from_array(self.min_m)).all() && p.cmple(Vec3::from_array(self.max_m)).all()
    }

    /// Parses `XMIN:YMIN:ZMIN:XMAX:YMAX:ZMAX` (m); every max above its min.
    pub fn parse(s: &str) -> Result<Self, String> {
        let v: Vec<f32> = s
            .split(':')
            .map(|x| {
                x.trim()
                    .parse::<f32>()
                    .map_err(|e| format!("`{x}` is not a number ({e})"))
            })
            .collect::<Result<_, _>>()?;
        if v.len() != 6 {
            return Err(format!(
                "expected 6 numbers XMIN:YMIN:ZMIN:XMAX:YMAX:ZMAX (m), got {}",
                v.len()
            ));
        }
        let b = Self {
            min_m: [v[0], v[1], v[2]],
            max_m: [v[3], v[4], v[5]],
        };
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            if !(b.min_m[i].is_finite() && b.max_m[i].is_finite() && b.max_m[i] > b.min_m[i]) {
                return Err(format!(
                    "{axis}: max {} must be finite and above min {}",
                    b.max_m[i], b.min_m[i]
                ));
            }
        }
        Ok(b)
    }
}

/// A sensor the filter is told about: its id and, when declared, what it
/// covers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorDecl {
    /// `CloudHeader.sensor_id`.
    pub id: u32,
    /// What it covers; `None`: taken as all round, and its staleness brakes
    /// the whole filter (see the module docs).
    pub coverage: Option<Coverage>,
}

/// The multi-sensor configuration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SensorsConfig {
    /// Declared sensors (expected from the start: one that never publishes
    /// counts as missing). Ids not declared are accepted on arrival, with
    /// no coverage, while slots are free ([`MAX_SENSORS`] in all).
    pub sensors: Vec<SensorDecl>,
    /// Motion into uncovered space.
    pub uncovered: UncoveredPolicy,
    /// Self returns.
    pub body_box: Option<BodyBox>,
    /// The stray-return debounce; `None` keeps every point.
    pub stray: Option<StrayRule>,
}

impl SensorsConfig {
    /// Checks the declarations: at most [`MAX_SENSORS`], ids distinct,
    /// coverages and the debounce valid.
    pub fn validate(&self) -> Result<(), String> {
        if self.sensors.len() > MAX_SENSORS {
            return Err(format!(
                "{} sensors declared: at most {MAX_SENSORS} (the sensor/points publisher slots)",
                self.sensors.len()
            ));
        }
        for (i, s) in self.sensors.iter().enumerate() {
            if self.sensors[..i].iter().any(|o| o.id == s.id) {
                return Err(format!("sensor {}: declared twice", s.id));
            }
            if let Some(c) = &s.coverage {
                c.validate().map_err(|e| format!("sensor {}: {e}", s.id))?;
            }
        }
        if let Some(r) = &self.stray {
            r.validate()?;
        }
        Ok(())
    }
}

/// Per-sensor counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorCounters {
    /// Clouds received.
    pub received: u64,
    /// Clouds lost (gaps in its `seq`).
    pub lost: u64,
    /// Publisher restarts (`seq` back at 0).
    pub restarts: u64,
    /// Clouds with a `seq` below the expected one (not 0).
    pub out_of_order: u64,
    /// Clouds already stale on arrival.
    pub stale_stamps: u64,
    /// Clouds stamped in the future.
    pub future_stamps: u64,
    /// Points inside the body box, ignored.
    pub body_box_points: u64,
    /// Near points dropped as unsupported strays.
    pub stray_points: u64,
    /// Near points passed unchecked (a frame over the debounce capacity).
    pub stray_unchecked: u64,
    /// Points beyond the point cap, ignored.
    pub points_truncated: u64,
}

/// What its `seq` said about a cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqNote {
    /// The sensor's first cloud.
    First,
    /// The next one.
    InOrder,
    /// This many clouds were lost before it.
    Gap(u64),
    /// `seq` back at 0: the publisher restarted.
    Restart,
    /// A `seq` below the expected one.
    OutOfOrder,
}

/// One sensor's state.
#[derive(Debug, Clone)]
pub struct SensorSlot {
    /// Its id.
    pub id: u32,
    /// Its declared coverage.
    pub coverage: Option<Coverage>,
    /// Whether it was declared (else: accepted on arrival).
    pub declared: bool,
    /// Its newest cloud's header facts.
    pub info: Option<CloudInfo>,
    /// Its counters.
    pub counters: SensorCounters,
    next_seq: Option<u64>,
    /// The newest cloud's points after the body box and (once settled) the
    /// debounce.
    points: Vec<Vec3>,
    /// `stamp_taken_ns` of a cloud whose debounce is still to run: it runs
    /// at the next step, with the velocity that step uses (or before the
    /// next cloud of this sensor, if that comes first).
    pending_debounce: Option<u64>,
    /// Points of the newest cloud beyond the cap.
    truncated: usize,
    debounce: Option<StrayDebounce>,
}

impl SensorSlot {
    fn new(
        id: u32,
        coverage: Option<Coverage>,
        declared: bool,
        cap: usize,
        stray: Option<StrayRule>,
    ) -> Self {
        Self {
            id,
            coverage,
            declared,
            info: None,
            counters: SensorCounters::default(),
            next_seq: None,
            points: Vec::with_capacity(cap),
            truncated: 0,
            pending_debounce: None,
            debounce: stray.map(StrayDebounce::new),
        }
    }

    /// Runs the debounce of the cloud received last, if it has not run,
    /// with `velocity` (body FLU, m/s), `scratch` as its output buffer.
    fn settle(&mut self, velocity: Vec3, scratch: &mut Vec<Vec3>) {
        let (Some(stamp_ns), Some(d)) = (self.pending_debounce.take(), self.debounce.as_mut())
        else {
            return;
        };
        scratch.clear();
        let StrayOutcome { dropped, unchecked } =
            d.filter(&self.points, stamp_ns, velocity, scratch);
        self.counters.stray_points += dropped;
        self.counters.stray_unchecked += unchecked;
        std::mem::swap(&mut self.points, scratch);
    }

    fn observe_seq(&mut self, seq: u64) -> SeqNote {
        self.counters.received += 1;
        let note = match self.next_seq {
            None => SeqNote::First,
            Some(e) if seq == e => SeqNote::InOrder,
            Some(e) if seq > e => {
                self.counters.lost += seq - e;
                SeqNote::Gap(seq - e)
            }
            Some(_) if seq == 0 => {
                self.counters.restarts += 1;
                SeqNote::Restart
            }
            Some(_) => {
                self.counters.out_of_order += 1;
                return SeqNote::OutOfOrder;
            }
        };
        self.next_seq = Some(seq.wrapping_add(1));
        note
    }

    /// Whether its newest cloud is fresh at `now_ns`.
    pub fn is_fresh(&self, now_ns: u64, timeout: core::time::Duration) -> bool {
        self.info
            .is_some_and(|c| fresh(c.stamp_taken_ns, c.received_ns, now_ns, timeout))
    }

    /// Whether its points enter the step at `now_ns` (fresh, body frame).
    pub fn is_usable(&self, now_ns: u64, timeout: core::time::Duration) -> bool {
        self.is_fresh(now_ns, timeout) && self.info.is_some_and(|c| c.frame == FRAME_BODY_FLU)
    }
}

/// What [`MultiSensorFilter::receive`] did with a cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receipt {
    /// Kept as the sensor's newest cloud.
    Accepted {
        /// Its `seq` against the sensor's previous ones.
        seq: SeqNote,
        /// Whether the sensor was new (not declared, first seen now).
        new_sensor: bool,
    },
    /// An out-of-order cloud: counted, the newer one kept.
    Ignored,
    /// No free slot for a new sensor id ([`MAX_SENSORS`] taken): counted,
    /// not used.
    NoSlot,
}

/// One reference and what the multi-sensor rules did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultiComputed {
    /// The reference and its assessment (as from [`FailSafeFilter`]; the
    /// field-of-view rule may have reduced `reference.v_ref`).
    pub computed: Computed,
    /// The field-of-view rule's outcome.
    pub uncovered: UncoveredLimit,
    /// Sensors whose points entered the step.
    pub sensors_used: u32,
    /// Sensors with declared coverage that are stale or missing.
    pub sensors_missing: u32,
}

/// The fail-safe filter over several sensors (see the module docs).
#[derive(Debug, Clone)]
pub struct MultiSensorFilter {
    core: FailSafeFilter,
    uncovered: UncoveredPolicy,
    body_box: Option<BodyBox>,
    stray: Option<StrayRule>,
    slots: Vec<SensorSlot>,
    union: Vec<Vec3>,
    probes: Vec<Vec3>,
    /// Clouds of a sensor id with no free slot.
    pub no_slot_clouds: u64,
}

impl MultiSensorFilter {
    /// The filter with its declared sensors, nothing received yet. Buffers
    /// (each declared sensor's points, the union, the debounce grids) are
    /// allocated here, sized by `max_points`.
    pub fn new(
        filter: Filter,
        timeouts: Timeouts,
        max_points: usize,
        config: &SensorsConfig,
    ) -> Result<Self, String> {
        config.validate()?;
        let core = FailSafeFilter::new(filter, timeouts, max_points);
        let cap = core.max_points();
        let mut slots = Vec::with_capacity(MAX_SENSORS);
        for s in &config.sensors {
            slots.push(SensorSlot::new(s.id, s.coverage, true, cap, config.stray));
        }
        Ok(Self {
            core,
            uncovered: config.uncovered,
            body_box: config.body_box,
            stray: config.stray,
            slots,
            union: Vec::with_capacity(cap),
            probes: fibonacci_directions(PROBE_DIRECTIONS),
            no_slot_clouds: 0,
        })
    }

    /// The single-cloud rules underneath (timeouts, filter, inputs).
    pub fn core(&self) -> &FailSafeFilter {
        &self.core
    }

    /// Sets the newest operator command.
    pub fn set_command(&mut self, command: Timed<OperatorCommand>) {
        self.core.inputs.command = Some(command);
    }

    /// Sets the newest vehicle state.
    pub fn set_state(&mut self, state: Timed<VehicleState>) {
        self.core.inputs.state = Some(state);
    }

    /// The sensors known so far (declared, then in order of arrival).
    pub fn sensors(&self) -> &[SensorSlot] {
        &self.slots
    }

    /// The policy for uncovered space.
    pub fn uncovered_policy(&self) -> UncoveredPolicy {
        self.uncovered
    }

    /// Takes a cloud of sensor `sensor_id`: counts its `seq` against that
    /// sensor's, and (unless out of order) copies its points, minus body-box
    /// and stray points, as the sensor's newest cloud. The caller may
    /// release `points` afterwards. A new id takes a free slot (allocated
    /// once); with none left the cloud is counted and not used.
    pub fn receive(&mut self, sensor_id: u32, info: CloudInfo, points: &[Vec3]) -> Receipt {
        let cap = self.core.max_points();
        let index = match self.slots.iter().position(|s| s.id == sensor_id) {
            Some(i) => i,
            None if self.slots.len() < MAX_SENSORS => {
                self.slots
                    .push(SensorSlot::new(sensor_id, None, false, cap, self.stray));
                self.slots.len() - 1
            }
            None => {
                self.no_slot_clouds += 1;
                return Receipt::NoSlot;
            }
        };
        let new_sensor = !self.slots[index].declared && self.slots[index].info.is_none();
        let timeout = self.core.timeouts().cloud;
        let velocity = self.velocity();
        let body_box = self.body_box;
        let slot = &mut self.slots[index];
        // The previous cloud's debounce, if no step ran since: it must see
        // that cloud before this one.
        slot.settle(velocity, &mut self.union);
        let seq = slot.observe_seq(info.seq);
        if seq == SeqNote::OutOfOrder {
            return Receipt::Ignored;
        }
        match crate::filter::check_stamp(info.stamp_taken_ns, info.received_ns, timeout) {
            crate::filter::StampCheck::Ok => {}
            crate::filter::StampCheck::Stale => slot.counters.stale_stamps += 1,
            crate::filter::StampCheck::Future => slot.counters.future_stamps += 1,
        }
        let used = points.len().min(cap);
        slot.truncated = points.len() - used;
        slot.counters.points_truncated += slot.truncated as u64;
        let kept = &points[..used];
        slot.points.clear();
        match (&mut slot.debounce, body_box) {
            (None, None) => slot.points.extend_from_slice(kept),
            (debounce, body_box) => {
                // The body box first (self returns are not strays: they
                // support each other), into the slot's buffer; the debounce
                // runs at the step ([`SensorSlot::settle`]), with the
                // velocity of the state the step uses: the newest one, which
                // the reference names (`state_seq`), so a replay of the
                // recorded inputs gives the same points.
                let before = kept.len();
                match body_box {
                    Some(b) => slot.points.extend(kept.iter().filter(|p| !b.contains(**p))),
                    None => slot.points.extend_from_slice(kept),
                }
                slot.counters.body_box_points += (before - slot.points.len()) as u64;
                if debounce.is_some() {
                    slot.pending_debounce = Some(info.stamp_taken_ns);
                }
            }
        }
        slot.info = Some(CloudInfo {
            len: points.len(),
            ..info
        });
        Receipt::Accepted { seq, new_sensor }
    }

    /// The cloud whose facts decide the status, per the module docs.
    fn representative(&self, now_ns: u64) -> Option<CloudInfo> {
        let timeout = self.core.timeouts().cloud;
        let mut whole_brake: Option<Option<CloudInfo>> = None;
        let mut odd_frame: Option<CloudInfo> = None;
        let mut newest_fresh: Option<CloudInfo> = None;
        let mut newest_any: Option<CloudInfo> = None;
        let newer = |a: Option<CloudInfo>, b: CloudInfo| match a {
            Some(a) if a.received_ns >= b.received_ns => Some(a),
            _ => Some(b),
        };
        for s in &self.slots {
            let is_fresh = s.is_fresh(now_ns, timeout);
            if s.coverage.is_none() && !is_fresh {
                whole_brake = match (whole_brake, s.info) {
                    // A missing one (NoCloud) outranks a stale one.
                    (Some(None), _) | (_, None) => Some(None),
                    (Some(Some(a)), Some(b)) => Some(newer(Some(a), b)),
                    (None, Some(b)) => Some(Some(b)),
                };
            }
            if let Some(info) = s.info {
                newest_any = newer(newest_any, info);
                if is_fresh {
                    if info.frame == FRAME_BODY_FLU {
                        newest_fresh = newer(newest_fresh, info);
                    } else {
                        odd_frame = Some(info);
                    }
                }
            }
        }
        match whole_brake {
            Some(c) => c,
            None => odd_frame.or(newest_fresh).or(newest_any),
        }
    }

    /// Whether the unit direction `d` is covered by a usable sensor at
    /// `now_ns`, judged at the distance the safety bubble reaches
    /// (`r_u + d_s`), where an obstacle must be seen to keep `d_s`.
    fn covered(&self, d: Vec3, now_ns: u64) -> bool {
        let timeout = self.core.timeouts().cloud;
        let p = self.core.filter().params();
        let reach = p.r_u + p.d_s;
        self.slots.iter().any(|s| {
            s.is_usable(now_ns, timeout) && s.coverage.is_none_or(|c| c.contains(d * reach))
        })
    }

    /// The newest state's body velocity (zero before one): the motion the
    /// stray debounce compensates between two frames.
    fn velocity(&self) -> Vec3 {
        self.core
            .inputs
            .state
            .map_or(Vec3::ZERO, |s| s.msg.velocity_body_vec3())
    }

    /// The single-cloud assessment at `now_ns` of the representative cloud
    /// (what [`Self::compute`] will report as status).
    pub fn assess(&mut self, now_ns: u64) -> crate::filter::Assessment {
        self.core.inputs.cloud = self.representative(now_ns);
        self.core.assess(now_ns)
    }

    /// One reference at `now_ns` from the union of the usable sensors'
    /// newest clouds, by the rules of the module docs.
    pub fn compute(&mut self, now_ns: u64) -> MultiComputed {
        let timeout = self.core.timeouts().cloud;
        let cap = self.core.max_points();
        let velocity = self.velocity();
        for slot in &mut self.slots {
            slot.settle(velocity, &mut self.union);
        }
        self.core.inputs.cloud = self.representative(now_ns);
        self.union.clear();
        let mut truncated = 0usize;
        let mut sensors_used = 0;
        let mut sensors_missing = 0;
        for s in &self.slots {
            if !s.is_usable(now_ns, timeout) {
                if s.coverage.is_some() {
                    sensors_missing += 1;
                }
                continue;
            }
            sensors_used += 1;
            truncated += s.truncated;
            let room = cap - self.union.len();
            let take = s.points.len().min(room);
            truncated += s.points.len() - take;
            self.union.extend_from_slice(&s.points[..take]);
        }
        let mut computed = self.core.compute(now_ns, Some(&self.union));
        let r = &mut computed.reference;
        r.points_truncated = r
            .points_truncated
            .saturating_add(u32::try_from(truncated).unwrap_or(u32::MAX));
        let mut uncovered = UncoveredLimit::Covered;
        let declared = self.slots.iter().any(|s| s.coverage.is_some());
        if declared && !computed.assessment.status.is_braking() {
            let v_ref = Vec3::from_array(computed.reference.v_ref);
            // `v_ref` is in the heading frame (levelled); coverage is in the
            // body frame: a tilted vehicle's directions are turned back.
            let to_body = self
                .core
                .inputs
                .state
                .and_then(|s| crate::filter::tilt_of(&s.msg))
                .map(|t| t.inverse());
            let (limited, outcome) = limit_uncovered(v_ref, self.uncovered, &self.probes, |d| {
                self.covered(to_body.map_or(d, |t| t * d), now_ns)
            });
            uncovered = outcome;
            let r = &mut computed.reference;
            r.v_ref = limited.to_array();
            if outcome != UncoveredLimit::Covered {
                r.flags |= REFERENCE_FLAG_UNCOVERED;
            }
            if matches!(outcome, UncoveredLimit::Slowed | UncoveredLimit::Blocked) {
                r.flags |= REFERENCE_FLAG_UNCOVERED_LIMITED;
            }
        }
        if sensors_missing > 0 {
            computed.reference.flags |= REFERENCE_FLAG_SENSOR_MISSING;
        }
        MultiComputed {
            computed,
            uncovered,
            sensors_used,
            sensors_missing,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::coverage::Mount;
    use sepf::Params;
    use sepf_msgs::{ReferenceStatus, COMMAND_FLAG_VALID};

    const MS: u64 = 1_000_000;
    const T0: u64 = 10_000 * MS;

    fn info(seq: u64, taken: u64, len: usize) -> CloudInfo {
        CloudInfo {
            seq,
            stamp_taken_ns: taken,
            stamp_published_ns: taken + MS,
            received_ns: taken + 2 * MS,
            len,
            frame: FRAME_BODY_FLU,
        }
    }

    fn command(v: [f32; 3], taken: u64) -> Timed<OperatorCommand> {
        Timed {
            msg: OperatorCommand {
                seq: 7,
                stamp_taken_ns: taken,
                v_in: v,
                yaw_rate: 0.3,
                flags: COMMAND_FLAG_VALID,
                ..Default::default()
            },
            received_ns: taken + MS,
        }
    }

    fn state(v: [f32; 3], taken: u64) -> Timed<VehicleState> {
        Timed {
            msg: VehicleState {
                seq: 3,
                stamp_taken_ns: taken,
                velocity_body: v,
                orientation: [0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            },
            received_ns: taken + MS,
        }
    }

    fn wall(x: f32) -> Vec<Vec3> {
        (-20..=20)
            .flat_map(|i| (-20..=20).map(move |j| Vec3::new(x, i as f32 * 0.1, j as f32 * 0.1)))
            .collect()
    }

    fn filter() -> Filter {
        Filter::new(Params::default()).unwrap()
    }

    fn multi(config: &SensorsConfig) -> MultiSensorFilter {
        let mut m =
            MultiSensorFilter::new(filter(), Timeouts::default(), 1_000_000, config).unwrap();
        m.set_command(command([1.0, 0.0, 0.0], T0));
        m.set_state(state([0.5, 0.0, 0.0], T0));
        m
    }

    fn front() -> Coverage {
        Coverage {
            az_min_deg: -60.0,
            az_max_deg: 60.0,
            el_min_deg: -40.0,
            el_max_deg: 40.0,
            range_min_m: 0.1,
            range_max_m: 20.0,
            mount: Mount::default(),
        }
    }

    fn rear() -> Coverage {
        Coverage {
            az_min_deg: 120.0,
            az_max_deg: 240.0,
            ..front()
        }
    }

    #[test]
    fn one_undeclared_sensor_is_the_single_cloud_filter_bit_for_bit() {
        let mut m = multi(&SensorsConfig::default());
        let mut single = FailSafeFilter::new(filter(), Timeouts::default(), 1_000_000);
        single.inputs.command = Some(command([1.0, 0.0, 0.0], T0));
        single.inputs.state = Some(state([0.5, 0.0, 0.0], T0));
        // Before any cloud, then fresh, then stale: the same references.
        let a = m.compute(T0);
        let mut b = single.compute(T0, None);
        b.reference.compute_ns = a.computed.reference.compute_ns;
        // Debug prints every f32 exactly (NaN included, which `==` refuses).
        let same = |x: &sepf_msgs::VelocityReference, y: &sepf_msgs::VelocityReference| {
            format!("{x:?}") == format!("{y:?}")
        };
        assert!(same(&a.computed.reference, &b.reference));
        let points = wall(1.5);
        m.receive(0, info(4, T0, points.len()), &points);
        single.inputs.cloud = Some(info(4, T0, points.len()));
        for now in [T0 + 10 * MS, T0 + 600 * MS] {
            let a = m.compute(now);
            let mut b = single.compute(now, Some(&points));
            b.reference.compute_ns = a.computed.reference.compute_ns;
            assert!(same(&a.computed.reference, &b.reference), "at {now}");
            assert_eq!(a.uncovered, UncoveredLimit::Covered);
        }
        assert_eq!(
            m.compute(T0 + 600 * MS).computed.assessment.status,
            ReferenceStatus::StaleCloud
        );
    }

    #[test]
    fn the_union_holds_every_fresh_sensor_and_counters_are_per_sensor() {
        let mut m = multi(&SensorsConfig::default());
        let ahead = wall(1.5);
        m.receive(1, info(0, T0, ahead.len()), &ahead);
        let behind = wall(-1.5);
        m.receive(2, info(0, T0, behind.len()), &behind);
        let c = m.compute(T0 + 10 * MS);
        assert_eq!(c.sensors_used, 2);
        assert_eq!(
            c.computed.reference.points_used as usize,
            ahead.len() + behind.len()
        );
        // Sensor 1 loses two clouds and restarts; sensor 2 stays in order.
        m.receive(1, info(3, T0 + 30 * MS, 0), &[]);
        m.receive(2, info(1, T0 + 30 * MS, 0), &[]);
        m.receive(1, info(0, T0 + 40 * MS, 0), &[]);
        m.receive(1, info(1, T0 + 41 * MS, 0), &[]);
        assert_eq!(
            m.receive(1, info(1, T0 + 42 * MS, 0), &[]),
            Receipt::Ignored
        );
        let s = m.sensors();
        assert_eq!(
            (s[0].id, s[0].counters.lost, s[0].counters.restarts),
            (1, 2, 1)
        );
        assert_eq!(s[0].counters.out_of_order, 1);
        assert_eq!(
            (s[1].id, s[1].counters.lost, s[1].counters.received),
            (2, 0, 2)
        );
        assert_eq!(s[0].counters.received, 5);
    }

    #[test]
    fn an_undeclared_sensor_going_stale_brakes_the_whole_filter() {
        let mut m = multi(&SensorsConfig::default());
        m.receive(1, info(0, T0, 0), &[]);
        m.receive(2, info(0, T0 + 400 * MS, 0), &[]);
        let c = m.compute(T0 + 450 * MS);
        assert_eq!(c.computed.assessment.status, ReferenceStatus::Ok);
        // Sensor 1 is 600 ms old, sensor 2 fresh: nothing says what only 1
        // saw, so brake.
        let c = m.compute(T0 + 600 * MS);
        assert_eq!(c.computed.assessment.status, ReferenceStatus::StaleCloud);
        assert_eq!(c.computed.reference.v_ref, [0.0; 3]);
        assert_eq!(
            c.computed.reference.cloud_stamp_taken_ns, T0,
            "names the stale one"
        );
    }

    fn two_declared(policy: UncoveredPolicy) -> MultiSensorFilter {
        multi(&SensorsConfig {
            sensors: vec![
                SensorDecl {
                    id: 1,
                    coverage: Some(front()),
                },
                SensorDecl {
                    id: 2,
                    coverage: Some(rear()),
                },
            ],
            uncovered: policy,
            ..SensorsConfig::default()
        })
    }

    #[test]
    fn a_declared_sensor_going_stale_blocks_only_its_space() {
        let mut m = two_declared(UncoveredPolicy::Block);
        assert_eq!(
            m.compute(T0).computed.assessment.status,
            ReferenceStatus::NoCloud,
            "none yet"
        );
        m.receive(1, info(0, T0, 0), &[]);
        m.receive(2, info(0, T0 + 400 * MS, 0), &[]);
        let c = m.compute(T0 + 450 * MS);
        assert_eq!(c.computed.reference.v_ref, [1.0, 0.0, 0.0]);
        // The front sensor is stale: forward is blocked, the rear still flies.
        m.set_state(state([0.0; 3], T0 + 500 * MS));
        m.set_command(command([1.0, 0.0, 0.0], T0 + 500 * MS));
        let c = m.compute(T0 + 600 * MS);
        assert_eq!(c.computed.assessment.status, ReferenceStatus::Ok);
        assert_eq!(c.sensors_missing, 1);
        assert_eq!(c.uncovered, UncoveredLimit::Blocked);
        assert_eq!(c.computed.reference.v_ref, [0.0; 3]);
        let f = c.computed.reference.flags;
        assert!(
            f & REFERENCE_FLAG_SENSOR_MISSING != 0 && f & REFERENCE_FLAG_UNCOVERED_LIMITED != 0
        );
        m.set_command(command([-1.0, 0.0, 0.0], T0 + 500 * MS));
        let c = m.compute(T0 + 600 * MS);
        assert_eq!(c.uncovered, UncoveredLimit::Covered);
        assert!(
            c.computed.reference.v_ref[0] < -0.9,
            "{:?}",
            c.computed.reference.v_ref
        );
    }

    #[test]
    fn slow_caps_and_allow_passes_motion_into_uncovered_space() {
        for (policy, expect) in [
            (
                UncoveredPolicy::Slow { speed_mps: 0.3 },
                (UncoveredLimit::Slowed, 0.3),
            ),
            (UncoveredPolicy::Allow, (UncoveredLimit::Allowed, 1.0)),
        ] {
            let mut m = two_declared(policy);
            m.receive(2, info(0, T0, 0), &[]);
            let c = m.compute(T0 + 10 * MS);
            assert_eq!(c.uncovered, expect.0, "{policy}");
            assert!(
                (c.computed.reference.v_ref[0] - expect.1).abs() < 1e-5,
                "{policy}"
            );
            assert!(c.computed.reference.flags & REFERENCE_FLAG_UNCOVERED != 0);
        }
    }

    #[test]
    fn block_slides_along_the_edge_of_the_view_and_stops_square_to_it() {
        let probes = fibonacci_directions(PROBE_DIRECTIONS);
        let camera = Coverage {
            az_min_deg: -43.5,
            az_max_deg: 43.5,
            el_min_deg: -30.0,
            el_max_deg: 30.0,
            ..Coverage::ALL_ROUND
        };
        let covered = |d: Vec3| camera.contains(d);
        let diagonal = Vec3::new(1.0, 1.1, 0.0).normalize();
        let (v, limit) = limit_uncovered(diagonal, UncoveredPolicy::Block, &probes, covered);
        assert_eq!(limit, UncoveredLimit::Blocked);
        assert!(v.length() > 0.9 && covered(v.normalize()), "{v}");
        for d in [Vec3::Y, -Vec3::X, -Vec3::Z] {
            let (v, _) = limit_uncovered(d, UncoveredPolicy::Block, &probes, covered);
            assert_eq!(v, Vec3::ZERO, "{d}");
        }
        let (v, limit) = limit_uncovered(Vec3::X, UncoveredPolicy::Block, &probes, covered);
        assert_eq!((v, limit), (Vec3::X, UncoveredLimit::Covered));
        let (v, limit) = limit_uncovered(Vec3::ZERO, UncoveredPolicy::Block, &probes, |_| false);
        assert_eq!((v, limit), (Vec3::ZERO, UncoveredLimit::Covered));
    }

    #[test]
    fn body_box_points_are_ignored_and_counted() {
        let mut m = multi(&SensorsConfig {
            body_box: Some(BodyBox::parse("-0.3:-0.3:-0.4:0.3:0.3:0.1").unwrap()),
            ..SensorsConfig::default()
        });
        let legs = [Vec3::new(0.2, 0.2, -0.35), Vec3::new(-0.2, -0.2, -0.35)];
        let mut points = wall(1.5);
        points.extend_from_slice(&legs);
        m.receive(0, info(0, T0, points.len()), &points);
        let c = m.compute(T0 + MS);
        assert_eq!(c.computed.reference.points_used as usize, points.len() - 2);
        assert_eq!(m.sensors()[0].counters.body_box_points, 2);
        assert!(BodyBox::parse("1:1:1:0:2:2")
            .unwrap_err()
            .contains("x: max 0"));
        assert!(BodyBox::parse("1:2").unwrap_err().contains("expected 6"));
    }

    #[test]
    fn the_debounce_compensates_the_motion_of_the_state_the_step_uses() {
        // A fixed point 3 m ahead, seen again 100 ms later at 2.5 m: the
        // vehicle flies at 5 m/s. Matched against the previous frame moved
        // by 0.5 m it is supported; moved by nothing (the state before the
        // wake said hover) it is 0.5 m from its old place and dropped.
        let run = |state_before_step: [f32; 3]| {
            let mut m = multi(&SensorsConfig {
                stray: Some(StrayRule::default()),
                ..SensorsConfig::default()
            });
            m.set_command(command([1.0, 0.0, 0.0], T0));
            m.set_state(state([5.0, 0.0, 0.0], T0));
            m.receive(0, info(0, T0, 1), &[Vec3::new(3.0, 0.0, 0.0)]);
            m.compute(T0 + MS);
            // The next cloud comes while the newest state still says hover
            // (the service takes clouds first in a wake, then states) ...
            m.set_state(state([0.0, 0.0, 0.0], T0 + 90 * MS));
            let later = T0 + 100 * MS;
            m.receive(0, info(1, later, 1), &[Vec3::new(2.5, 0.0, 0.0)]);
            // ... and the state of the step comes after it.
            m.set_state(state(state_before_step, later));
            m.compute(later + MS).computed.reference.points_used
        };
        // The step's state decides, as the reference names it (`state_seq`):
        // what a replay of the recorded inputs can reproduce.
        assert_eq!(
            run([5.0, 0.0, 0.0]),
            1,
            "moved by the step's velocity: kept"
        );
        assert_eq!(run([0.0, 0.0, 0.0]), 0, "no motion: dropped as a stray");
    }

    #[test]
    fn a_stray_point_is_dropped_a_wall_is_not() {
        let mut m = multi(&SensorsConfig {
            stray: Some(StrayRule::default()),
            ..SensorsConfig::default()
        });
        let stray = [Vec3::new(0.9, 0.0, 0.0)];
        m.receive(0, info(0, T0, 1), &stray);
        let c = m.compute(T0 + MS);
        assert_eq!(c.computed.reference.points_used, 0);
        assert!(c.computed.reference.v_ref[0] > 0.99, "flies on");
        assert_eq!(m.sensors()[0].counters.stray_points, 1);
        let points = wall(1.2);
        m.receive(0, info(1, T0 + 20 * MS, points.len()), &points);
        let c = m.compute(T0 + 21 * MS);
        assert_eq!(c.computed.reference.points_used as usize, points.len());
        assert!(c.computed.reference.v_ref[0] < 0.5);
    }

    #[test]
    fn config_rules_are_named() {
        let d = |id| SensorDecl { id, coverage: None };
        let e = SensorsConfig {
            sensors: vec![d(1), d(1)],
            ..SensorsConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("sensor 1: declared twice"), "{e}");
        let e = SensorsConfig {
            sensors: (0..=MAX_SENSORS as u32).map(d).collect(),
            ..SensorsConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("at most"), "{e}");
        assert_eq!(
            "slow:0.5".parse(),
            Ok(UncoveredPolicy::Slow { speed_mps: 0.5 })
        );
        assert!("slow:-1".parse::<UncoveredPolicy>().is_err());
        assert!("fast"
            .parse::<UncoveredPolicy>()
            .unwrap_err()
            .contains("block, allow"));
        // A fifth sensor id finds no slot.
        let mut m = multi(&SensorsConfig::default());
        for id in 0..MAX_SENSORS as u32 {
            assert!(matches!(
                m.receive(id, info(0, T0, 0), &[]),
                Receipt::Accepted {
                    new_sensor: true,
                    ..
                }
            ));
        }
        assert_eq!(m.receive(99, info(0, T0, 0), &[]), Receipt::NoSlot);
        assert_eq!(m.no_slot_clouds, 1);
    }
}
