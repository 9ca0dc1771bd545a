//! The filter's fail-safe rules, without IPC: what the newest inputs mean
//! at a given instant (fresh, stale, invalid → a [`ReferenceStatus`]), the
//! [`VelocityReference`] one step produces from them, and when a reference
//! is due. The filter service only receives, calls this and publishes; the
//! lockstep simulator (`sepf_sim::lockstep`) feeds it the simulated sensor,
//! pilot and vehicle, so a simulated run brakes by the very rules the
//! stack does. Everything here is tested with plain values.

use std::time::{Duration, Instant};

use glam::Vec3;
use sepf::{Filter, SepfKind, StepOutput};
use sepf_msgs::is_stale;
use sepf_msgs::{
    OperatorCommand, Point, ReferenceStatus, VehicleState, VelocityReference, FRAME_BODY_FLU,
    LIMITING_COMMAND, LIMITING_MOTION, LIMITING_NONE, NO_SEQ, REFERENCE_FLAG_CLAMPED,
    REFERENCE_FLAG_COMMAND_ACTIVE, REFERENCE_FLAG_COMMAND_CLAMPED, REFERENCE_FLAG_MOTION_ACTIVE,
    REFERENCE_FLAG_REFERENCE_CLAMPED,
};

/// A stamp more than this ahead of the receive time (ns) is "from the
/// future": counted (`future_stamps`), and the sample's age is taken from its
/// receive time instead (see [`effective_stamp`]).
pub const FUTURE_TOLERANCE_NS: u64 = 50_000_000;

// `Point` and `glam::Vec3` are both three `f32` in C layout (x, y, z): the
// cast in `points_as_vec3` relies on it, checked at compile time.
const _: () = {
    assert!(core::mem::size_of::<Point>() == core::mem::size_of::<Vec3>());
    assert!(core::mem::align_of::<Point>() == core::mem::align_of::<Vec3>());
    assert!(core::mem::size_of::<Point>() == 12);
};

/// Views received points as glam vectors without copying (a cloud can be
/// millions of points, and it is read in place in shared memory).
pub fn points_as_vec3(points: &[Point]) -> &[Vec3] {
    // SAFETY: `Point` is `#[repr(C)] { x: f32, y: f32, z: f32 }` and glam's
    // `Vec3` (not `Vec3A`) is `#[repr(C)] { x: f32, y: f32, z: f32 }`; the
    // const block above asserts equal size (12) and alignment, so every
    // `Point` is a valid `Vec3` with the same field order, the pointer is
    // suitably aligned, and the length in elements is unchanged. Any bit
    // pattern is a valid f32 (NaN included: the filter skips those). The
    // returned slice borrows `points`, so the lifetime is the same.
    unsafe { core::slice::from_raw_parts(points.as_ptr().cast::<Vec3>(), points.len()) }
}

/// The age-relevant stamp of a sample: its `stamp_taken_ns`, but never
/// later than when it was received. A publisher whose clock (or bug) puts
/// stamps in the future cannot make its data look fresh for longer than it
/// is; its data still ages from the moment it arrived.
pub const fn effective_stamp(stamp_taken_ns: u64, received_ns: u64) -> u64 {
    if stamp_taken_ns < received_ns {
        stamp_taken_ns
    } else {
        received_ns
    }
}

/// What a sample's stamp said on arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampCheck {
    /// Within the timeout, not ahead of the receive time.
    Ok,
    /// Already older than the timeout when it arrived (or stamp 0): the
    /// rules treat it as stale at once.
    Stale,
    /// More than [`FUTURE_TOLERANCE_NS`] ahead of the receive time: used,
    /// aged from its receive time, counted.
    Future,
}

/// Classifies a sample's stamp at its receive time.
pub fn check_stamp(stamp_taken_ns: u64, received_ns: u64, timeout: Duration) -> StampCheck {
    if stamp_taken_ns > received_ns.saturating_add(FUTURE_TOLERANCE_NS) {
        StampCheck::Future
    } else if is_stale(received_ns, stamp_taken_ns, timeout) {
        StampCheck::Stale
    } else {
        StampCheck::Ok
    }
}

/// The input timeouts of the fail-safe rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timeouts {
    /// Newest cloud older than this → brake (`StaleCloud`).
    pub cloud: Duration,
    /// No command within this → `v_in = 0` (`NoCommand`).
    pub command: Duration,
    /// Newest vehicle state older than this → brake (`StaleState`).
    pub state: Duration,
}

impl Default for Timeouts {
    /// 500 ms each (docs/specification.md, "Fail-safe rules").
    fn default() -> Self {
        Self {
            cloud: Duration::from_millis(500),
            command: Duration::from_millis(500),
            state: Duration::from_millis(500),
        }
    }
}

impl Timeouts {
    /// How often a braking reference is repeated while nothing else
    /// triggers one: half the shortest timeout (at least 5 ms), so the
    /// vehicle, which brakes on its own when references stop, keeps seeing
    /// the filter's brake.
    pub fn refresh_period(&self) -> Duration {
        (self.cloud.min(self.command).min(self.state) / 2).max(Duration::from_millis(5))
    }
}

/// The header facts of the newest cloud (kept after its points are
/// released, so a brake reference still names the cloud it is about).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CloudInfo {
    /// Its `seq`.
    pub seq: u64,
    /// Its `stamp_taken_ns`.
    pub stamp_taken_ns: u64,
    /// Its `stamp_published_ns`.
    pub stamp_published_ns: u64,
    /// When this process received it, monotonic ns.
    pub received_ns: u64,
    /// Element count of the slice (the header's `num_points` is only
    /// checked against it).
    pub len: usize,
    /// Its `frame`.
    pub frame: u32,
}

/// A received fixed-size sample and when it arrived (monotonic ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timed<T> {
    /// The payload.
    pub msg: T,
    /// Receive time, monotonic ns.
    pub received_ns: u64,
}

/// The newest sample of each input.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Inputs {
    /// Newest cloud's header facts.
    pub cloud: Option<CloudInfo>,
    /// Newest operator command.
    pub command: Option<Timed<OperatorCommand>>,
    /// Newest vehicle state.
    pub state: Option<Timed<VehicleState>>,
}

/// The command as the filter uses it: zero unless a fresh command with the
/// deadman held is there.
#[derive(Debug, Clone, Copy, Default)]
pub struct EffectiveCommand {
    /// Commanded velocity, body FLU, m/s (before the `v_max` clamp).
    pub v_in: Vec3,
    /// Commanded yaw rate, rad/s.
    pub yaw_rate: f32,
    /// Whether a fresh, valid command provides it.
    pub used: bool,
}

impl PartialEq for EffectiveCommand {
    /// Bitwise, so a repeated non-finite command is "unchanged" (NaN ≠ NaN
    /// would make every repeat look like a change and publish on it).
    fn eq(&self, other: &Self) -> bool {
        self.used == other.used
            && self.v_in.to_array().map(f32::to_bits) == other.v_in.to_array().map(f32::to_bits)
            && self.yaw_rate.to_bits() == other.yaw_rate.to_bits()
    }
}

/// What the inputs mean at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assessment {
    /// The reported status (first applicable of the contract's order).
    pub status: ReferenceStatus,
    /// Whether the newest cloud is fresh and in a known frame: its points
    /// enter the step.
    pub cloud_usable: bool,
    /// Whether the newest cloud is no longer fresh (its points may be
    /// released: a cloud never becomes fresh again).
    pub cloud_expired: bool,
    /// The command used.
    pub command: EffectiveCommand,
    /// The vehicle velocity used, body FLU, m/s (zero without a fresh state).
    pub v: Vec3,
}

pub(crate) fn fresh(stamp_taken_ns: u64, received_ns: u64, now_ns: u64, timeout: Duration) -> bool {
    !is_stale(
        now_ns,
        effective_stamp(stamp_taken_ns, received_ns),
        timeout,
    )
}

/// The rotation that levels body vectors of a tilted vehicle (its roll and
/// pitch taken out, its yaw kept), or `None` when the vehicle is level.
///
/// The filter works in the *heading frame* ([`sepf::frames`]): the SEPFs'
/// lateral frames are built from "up", and the vehicle applies `v_ref` as a
/// heading-frame velocity. For a level vehicle (the point mass, a hovering
/// multicopter) it is the body frame, and the cloud is used in place.
pub fn tilt_of(state: &VehicleState) -> Option<glam::Quat> {
    sepf::frames::level_tilt(state.orientation_quat())
}

/// Applies the fail-safe rules (docs/specification.md, "Fail-safe rules") to the newest inputs at
/// `now_ns` (monotonic ns).
///
/// Freshness is by stamp: a sample is fresh while `now - min(stamp_taken,
/// received) <= timeout`. That one rule covers inputs that stop arriving and
/// samples that were already old when they arrived.
pub fn assess(inputs: &Inputs, timeouts: &Timeouts, now_ns: u64) -> Assessment {
    let cloud_fresh = inputs
        .cloud
        .is_some_and(|c| fresh(c.stamp_taken_ns, c.received_ns, now_ns, timeouts.cloud));
    let cloud_frame_known = inputs.cloud.is_some_and(|c| c.frame == FRAME_BODY_FLU);
    let state_fresh = inputs
        .state
        .is_some_and(|s| fresh(s.msg.stamp_taken_ns, s.received_ns, now_ns, timeouts.state));
    let command = match inputs.command {
        Some(c)
            if c.msg.is_valid()
                && fresh(
                    c.msg.stamp_taken_ns,
                    c.received_ns,
                    now_ns,
                    timeouts.command,
                ) =>
        {
            EffectiveCommand {
                v_in: c.msg.v_in_vec3(),
                yaw_rate: c.msg.yaw_rate,
                used: true,
            }
        }
        _ => EffectiveCommand::default(),
    };
    let v = match inputs.state {
        Some(s) if state_fresh => tilt_of(&s.msg).map_or(s.msg.velocity_body_vec3(), |t| {
            t * s.msg.velocity_body_vec3()
        }),
        _ => Vec3::ZERO,
    };
    let invalid = !v.is_finite()
        || !command.v_in.is_finite()
        || !command.yaw_rate.is_finite()
        || (cloud_fresh && !cloud_frame_known);
    let status = if invalid {
        ReferenceStatus::InvalidInput
    } else if inputs.cloud.is_none() {
        ReferenceStatus::NoCloud
    } else if !cloud_fresh {
        ReferenceStatus::StaleCloud
    } else if inputs.state.is_none() {
        ReferenceStatus::NoState
    } else if !state_fresh {
        ReferenceStatus::StaleState
    } else if !command.used {
        ReferenceStatus::NoCommand
    } else {
        ReferenceStatus::Ok
    };
    Assessment {
        status,
        cloud_usable: cloud_fresh && cloud_frame_known,
        cloud_expired: inputs.cloud.is_some() && !cloud_fresh,
        command,
        v,
    }
}

/// What the last published reference was about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LastPublished {
    /// Its status.
    pub status: ReferenceStatus,
    /// The command it used.
    pub command: EffectiveCommand,
    /// When it was computed, monotonic ns.
    pub at_ns: u64,
}

/// When a reference is due:
/// - the first one at once (`NoCloud` at start, a brake, so a vehicle that
///   is already up holds still);
/// - on every new cloud;
/// - whenever the status or the command in use changes (a new command with
///   another `v_in`/yaw rate/deadman, an input timing out, ...);
/// - while braking, at least every refresh period
///   ([`Timeouts::refresh_period`]), so a stale input yields a steady brake
///   even when nothing arrives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PublishSchedule {
    refresh_ns: u64,
    last: Option<LastPublished>,
}

impl PublishSchedule {
    /// Nothing published yet; braking references repeat every `refresh`.
    pub fn new(refresh: Duration) -> Self {
        Self {
            refresh_ns: u64::try_from(refresh.as_nanos()).unwrap_or(u64::MAX),
            last: None,
        }
    }

    /// Whether a reference is due at `now_ns` for assessment `a`.
    pub fn is_due(&self, a: &Assessment, now_ns: u64, new_cloud: bool) -> bool {
        let Some(last) = self.last else {
            return true;
        };
        new_cloud
            || a.status != last.status
            || a.command != last.command
            || (a.status.is_braking() && now_ns.saturating_sub(last.at_ns) >= self.refresh_ns)
    }

    /// Notes a reference computed from `a` at `now_ns` as published.
    pub fn published(&mut self, a: &Assessment, now_ns: u64) {
        self.last = Some(LastPublished {
            status: a.status,
            command: a.command,
            at_ns: now_ns,
        });
    }

    /// The last published reference, if any.
    pub fn last(&self) -> Option<LastPublished> {
        self.last
    }
}

/// One computed reference and what went into it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Computed {
    /// The reference to publish (`seq` and `stamp_published_ns` are set by
    /// the publisher).
    pub reference: VelocityReference,
    /// The assessment it follows.
    pub assessment: Assessment,
    /// The filter step's own output.
    pub output: StepOutput,
    /// Step duration, ns.
    pub compute_ns: u64,
}

fn saturate(n: u64) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// The filter with its timeouts and cloud limit: turns the newest inputs
/// into references by the fail-safe rules.
#[derive(Debug, Clone)]
pub struct FailSafeFilter {
    filter: Filter,
    timeouts: Timeouts,
    max_points: usize,
    /// The newest sample of each input (the service updates them).
    pub inputs: Inputs,
    /// Levelled points of a tilted vehicle's cloud (see [`tilt_of`]).
    level_buf: std::cell::RefCell<Vec<Vec3>>,
}

impl FailSafeFilter {
    /// A core with no inputs yet. `max_points` (≥ 1) caps the points a step
    /// looks at; the rest of a longer cloud is ignored and counted.
    pub fn new(filter: Filter, timeouts: Timeouts, max_points: usize) -> Self {
        Self {
            filter,
            timeouts,
            max_points: max_points.max(1),
            inputs: Inputs::default(),
            level_buf: std::cell::RefCell::new(Vec::new()),
        }
    }

    /// The filter (and its parameters).
    pub fn filter(&self) -> &Filter {
        &self.filter
    }

    /// The timeouts.
    pub fn timeouts(&self) -> &Timeouts {
        &self.timeouts
    }

    /// The cloud length cap.
    pub fn max_points(&self) -> usize {
        self.max_points
    }

    /// The assessment of the current inputs at `now_ns`.
    pub fn assess(&self, now_ns: u64) -> Assessment {
        assess(&self.inputs, &self.timeouts, now_ns)
    }

    /// Runs one step at `now_ns` on `cloud_points` (the newest cloud's
    /// points, `None` once released) and builds the reference.
    ///
    /// The step always runs (on no points when the cloud is not usable), so
    /// the diagnostics and the clamped `v_in` are reported even while
    /// braking; a braking status then forces `v_ref = 0` and `yaw_rate = 0`
    /// (a brake is a full stop: the vehicle comes to rest in a known state).
    pub fn compute(&self, now_ns: u64, cloud_points: Option<&[Vec3]>) -> Computed {
        let mut assessment = self.assess(now_ns);
        let points: &[Vec3] = match (assessment.cloud_usable, cloud_points) {
            (true, Some(points)) => points,
            (true, None) => {
                // The service releases points only once the cloud expired;
                // should that ever break, brake rather than fly blind.
                debug_assert!(false, "usable cloud without its points");
                assessment.cloud_usable = false;
                if !assessment.status.is_braking() {
                    assessment.status = ReferenceStatus::StaleCloud;
                }
                &[]
            }
            (false, _) => &[],
        };
        let used = points.len().min(self.max_points);
        let truncated = points.len() - used;
        let started = Instant::now();
        let tilt = self.inputs.state.and_then(|s| tilt_of(&s.msg));
        let output = match tilt {
            // Level (the usual case): the points straight from shared memory.
            None => self
                .filter
                .step(&points[..used], assessment.v, assessment.command.v_in),
            // Tilted: level the points into a buffer kept between steps
            // (it only ever grows, so no allocation once warmed up).
            Some(t) => {
                let mut buf = self.level_buf.borrow_mut();
                buf.clear();
                buf.extend(points[..used].iter().map(|p| t * *p));
                self.filter
                    .step(&buf, assessment.v, assessment.command.v_in)
            }
        };
        let compute_ns = u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX);
        let reference = self.reference(now_ns, &assessment, &output, truncated, compute_ns);
        Computed {
            reference,
            assessment,
            output,
            compute_ns,
        }
    }

    fn reference(
        &self,
        now_ns: u64,
        a: &Assessment,
        out: &StepOutput,
        truncated: usize,
        compute_ns: u64,
    ) -> VelocityReference {
        let braking = a.status.is_braking();
        let d = &out.diagnostics;
        let flag = |on: bool, bit: u32| if on { bit } else { 0 };
        let cloud = self.inputs.cloud;
        VelocityReference {
            seq: 0,
            stamp_taken_ns: now_ns,
            stamp_published_ns: 0,
            cloud_seq: cloud.map_or(NO_SEQ, |c| c.seq),
            cloud_stamp_taken_ns: cloud.map_or(0, |c| c.stamp_taken_ns),
            cloud_stamp_published_ns: cloud.map_or(0, |c| c.stamp_published_ns),
            cloud_received_ns: cloud.map_or(0, |c| c.received_ns),
            command_seq: self.inputs.command.map_or(NO_SEQ, |c| c.msg.seq),
            state_seq: self.inputs.state.map_or(NO_SEQ, |s| s.msg.seq),
            v_ref: if braking {
                [0.0; 3]
            } else {
                out.v_ref.to_array()
            },
            v_ca: out.v_ca.to_array(),
            v_in: out.v_in.to_array(),
            yaw_rate: if braking || !a.command.used {
                0.0
            } else {
                a.command.yaw_rate
            },
            compute_ns: saturate(compute_ns),
            status: a.status.into(),
            flags: flag(d.clamped, REFERENCE_FLAG_CLAMPED)
                | flag(d.command_clamped, REFERENCE_FLAG_COMMAND_CLAMPED)
                | flag(d.reference_clamped, REFERENCE_FLAG_REFERENCE_CLAMPED)
                | flag(d.command_active, REFERENCE_FLAG_COMMAND_ACTIVE)
                | flag(d.motion_active, REFERENCE_FLAG_MOTION_ACTIVE),
            points_used: saturate(d.points_used),
            points_skipped: saturate(d.points_skipped),
            skipped_nonfinite: saturate(d.skipped_nonfinite),
            skipped_far: saturate(d.skipped_far),
            skipped_origin: saturate(d.skipped_origin),
            points_active: saturate(d.points_active),
            points_truncated: saturate(truncated as u64),
            nearest_distance_m: d.nearest.map_or(f32::NAN, |n| n.distance),
            limiting_direction: d.limiting_direction.map_or([0.0; 3], |v| v.to_array()),
            limiting_strength: d.limiting_strength,
            d_min_m: d.d_min,
            limiting_sepf: match d.limiting_sepf {
                None => LIMITING_NONE,
                Some(SepfKind::Command) => LIMITING_COMMAND,
                Some(SepfKind::Motion) => LIMITING_MOTION,
            },
            _reserved: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sepf::Params;
    use sepf_msgs::COMMAND_FLAG_VALID;

    const MS: u64 = 1_000_000;
    const T0: u64 = 10_000 * MS;

    fn cloud(seq: u64, taken: u64, len: usize) -> CloudInfo {
        CloudInfo {
            seq,
            stamp_taken_ns: taken,
            stamp_published_ns: taken + MS,
            received_ns: taken + 2 * MS,
            len,
            frame: FRAME_BODY_FLU,
        }
    }

    fn command(v: [f32; 3], taken: u64, valid: bool) -> Timed<OperatorCommand> {
        Timed {
            msg: OperatorCommand {
                seq: 7,
                stamp_taken_ns: taken,
                v_in: v,
                yaw_rate: 0.3,
                flags: if valid { COMMAND_FLAG_VALID } else { 0 },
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
                ..Default::default()
            },
            received_ns: taken + MS,
        }
    }

    fn all_fresh() -> Inputs {
        Inputs {
            cloud: Some(cloud(1, T0, 0)),
            command: Some(command([1.0, 0.0, 0.0], T0, true)),
            state: Some(state([0.5, 0.0, 0.0], T0)),
        }
    }

    fn status(inputs: &Inputs, now: u64) -> ReferenceStatus {
        assess(inputs, &Timeouts::default(), now).status
    }

    #[test]
    fn fresh_inputs_are_ok_and_each_missing_one_has_its_status() {
        let now = T0 + 100 * MS;
        assert_eq!(status(&all_fresh(), now), ReferenceStatus::Ok);
        let none = Inputs::default();
        assert_eq!(status(&none, now), ReferenceStatus::NoCloud);
        let no_state = Inputs {
            state: None,
            ..all_fresh()
        };
        assert_eq!(status(&no_state, now), ReferenceStatus::NoState);
        let no_command = Inputs {
            command: None,
            ..all_fresh()
        };
        assert_eq!(status(&no_command, now), ReferenceStatus::NoCommand);
        let released = Inputs {
            command: Some(command([1.0, 0.0, 0.0], T0, false)),
            ..all_fresh()
        };
        let a = assess(&released, &Timeouts::default(), now);
        assert_eq!(a.status, ReferenceStatus::NoCommand, "deadman released");
        assert_eq!(a.command.v_in, Vec3::ZERO);
    }

    #[test]
    fn inputs_go_stale_by_age() {
        let inputs = all_fresh();
        // Cloud received at T0 + 2 ms but taken at T0: its age counts from T0.
        assert_eq!(status(&inputs, T0 + 500 * MS), ReferenceStatus::Ok);
        assert_eq!(
            status(&inputs, T0 + 501 * MS),
            ReferenceStatus::StaleCloud,
            "cloud first in the order"
        );
        let timeouts = Timeouts {
            cloud: Duration::from_secs(10),
            ..Timeouts::default()
        };
        let a = assess(&inputs, &timeouts, T0 + 501 * MS);
        assert_eq!(a.status, ReferenceStatus::StaleState);
        assert_eq!(a.v, Vec3::ZERO);
        assert!(!a.command.used, "the command timed out too");
        let only_command_old = Inputs {
            command: Some(command([1.0, 0.0, 0.0], T0 - 600 * MS, true)),
            ..inputs
        };
        assert_eq!(status(&only_command_old, T0), ReferenceStatus::NoCommand);
    }

    #[test]
    fn invalid_input_comes_first() {
        let now = T0 + 10 * MS;
        let nan_state = Inputs {
            cloud: None,
            state: Some(state([f32::NAN, 0.0, 0.0], T0)),
            ..all_fresh()
        };
        assert_eq!(status(&nan_state, now), ReferenceStatus::InvalidInput);
        let inf_command = Inputs {
            command: Some(command([f32::INFINITY, 0.0, 0.0], T0, true)),
            ..all_fresh()
        };
        assert_eq!(status(&inf_command, now), ReferenceStatus::InvalidInput);
        // A non-finite command with the deadman released is not used.
        let released = Inputs {
            command: Some(command([f32::NAN, 0.0, 0.0], T0, false)),
            ..all_fresh()
        };
        assert_eq!(status(&released, now), ReferenceStatus::NoCommand);
        let odd_frame = Inputs {
            cloud: Some(CloudInfo {
                frame: 5,
                ..cloud(1, T0, 0)
            }),
            ..all_fresh()
        };
        assert_eq!(status(&odd_frame, now), ReferenceStatus::InvalidInput);
    }

    #[test]
    fn stamps_are_classified_and_future_ones_age_from_arrival() {
        let t = Duration::from_millis(500);
        assert_eq!(check_stamp(T0, T0 + MS, t), StampCheck::Ok);
        assert_eq!(check_stamp(T0, T0 + 501 * MS, t), StampCheck::Stale);
        assert_eq!(check_stamp(0, T0, t), StampCheck::Stale);
        assert_eq!(check_stamp(T0 + 40 * MS, T0, t), StampCheck::Ok);
        assert_eq!(check_stamp(T0 + 60 * MS, T0, t), StampCheck::Future);
        let future = Inputs {
            cloud: Some(CloudInfo {
                stamp_taken_ns: T0 + 10_000 * MS,
                received_ns: T0,
                ..cloud(1, T0, 0)
            }),
            ..all_fresh()
        };
        assert_eq!(status(&future, T0 + 400 * MS), ReferenceStatus::Ok);
        assert_eq!(status(&future, T0 + 600 * MS), ReferenceStatus::StaleCloud);
    }

    fn wall() -> Vec<Vec3> {
        (-20..=20)
            .flat_map(|i| (-20..=20).map(move |j| Vec3::new(1.5, i as f32 * 0.1, j as f32 * 0.1)))
            .collect()
    }

    #[test]
    fn a_reference_is_the_filter_step_with_every_field_filled() {
        let filter = Filter::new(Params::default()).unwrap();
        let mut core = FailSafeFilter::new(filter.clone(), Timeouts::default(), 1_000_000);
        let points = wall();
        core.inputs = Inputs {
            cloud: Some(cloud(42, T0, points.len())),
            command: Some(command([2.0, 0.0, 0.0], T0, true)),
            state: Some(state([1.0, 0.0, 0.0], T0)),
        };
        let c = core.compute(T0 + 20 * MS, Some(&points));
        let expected = filter.step(&points, Vec3::X, Vec3::new(2.0, 0.0, 0.0));
        let r = c.reference;
        assert_eq!(r.status(), Ok(ReferenceStatus::Ok));
        assert_eq!(r.v_ref, expected.v_ref.to_array());
        assert!(r.v_ref[0] <= 0.05, "brakes before the wall: {:?}", r.v_ref);
        assert_eq!(r.v_ca, expected.v_ca.to_array());
        assert_eq!(r.cloud_seq, 42);
        assert_eq!(r.cloud_stamp_taken_ns, T0);
        assert_eq!(r.cloud_stamp_published_ns, T0 + MS);
        assert_eq!(r.cloud_received_ns, T0 + 2 * MS);
        assert_eq!((r.command_seq, r.state_seq), (7, 3));
        assert_eq!(r.stamp_taken_ns, T0 + 20 * MS);
        assert_eq!(r.yaw_rate, 0.3);
        assert_eq!(r.points_used as usize, points.len());
        assert!(r.points_active > 0);
        assert!((r.nearest_distance_m - 1.5).abs() < 1e-5);
        assert_ne!(r.limiting_sepf, LIMITING_NONE);
        assert!(r.flags & REFERENCE_FLAG_COMMAND_ACTIVE != 0);
        assert!(r.flags & REFERENCE_FLAG_MOTION_ACTIVE != 0);
        assert!((r.d_min_m - 0.5).abs() < 1e-6, "1 m/s at 1 m/s²");
    }

    #[test]
    fn a_tilted_vehicle_is_levelled_into_the_heading_frame() {
        // Pitched 20 degrees (and yawed 30 degrees) while flying at a wall:
        // the body-frame cloud and velocity go to the heading frame by the
        // pitch alone, whatever the yaw.
        let filter = Filter::new(Params::default()).unwrap();
        let mut core = FailSafeFilter::new(filter.clone(), Timeouts::default(), 1_000_000);
        let pitch = glam::Quat::from_rotation_y(20f32.to_radians());
        let q = glam::Quat::from_rotation_z(30f32.to_radians()) * pitch;
        let mut st = state([1.0, 0.0, 0.0], T0);
        st.msg.orientation = q.to_array();
        let points = wall();
        core.inputs = Inputs {
            cloud: Some(cloud(1, T0, points.len())),
            command: Some(command([2.0, 0.0, 0.0], T0, true)),
            state: Some(st),
        };
        let c = core.compute(T0 + MS, Some(&points));
        let levelled: Vec<Vec3> = points.iter().map(|p| pitch * *p).collect();
        let v = pitch * Vec3::X;
        let expected = filter.step(&levelled, v, Vec3::new(2.0, 0.0, 0.0));
        for j in 0..3 {
            assert!(
                (c.reference.v_ref[j] - expected.v_ref[j]).abs() < 1e-4,
                "{c:?} vs {expected:?}"
            );
        }
        assert!((c.assessment.v - v).length() < 1e-5);
        // And level means untouched (the zero-copy path).
        assert!(tilt_of(&state([1.0, 0.0, 0.0], T0).msg).is_none());
    }

    #[test]
    fn v_in_is_clamped_to_v_max() {
        let params = Params::default();
        let mut core = FailSafeFilter::new(Filter::new(params).unwrap(), Timeouts::default(), 10);
        core.inputs = Inputs {
            command: Some(command([50.0, 0.0, 0.0], T0, true)),
            ..all_fresh()
        };
        let r = core.compute(T0 + MS, Some(&[])).reference;
        assert_eq!(r.status(), Ok(ReferenceStatus::Ok));
        assert!((Vec3::from_array(r.v_in).length() - params.v_max).abs() < 1e-5);
        assert!((r.v_ref[0] - params.v_max).abs() < 1e-5, "no obstacle");
        assert!(r.flags & REFERENCE_FLAG_COMMAND_CLAMPED != 0);
        assert!(r.nearest_distance_m.is_nan(), "no point: NaN");
    }

    #[test]
    fn braking_statuses_zero_v_ref_and_yaw_but_keep_the_diagnostics() {
        let mut core = FailSafeFilter::new(
            Filter::new(Params::default()).unwrap(),
            Timeouts::default(),
            10,
        );
        let c = core.compute(T0, None);
        assert_eq!(c.reference.status(), Ok(ReferenceStatus::NoCloud));
        assert_eq!(c.reference.v_ref, [0.0; 3]);
        assert_eq!(c.reference.cloud_seq, NO_SEQ);
        assert_eq!(c.reference.command_seq, NO_SEQ);
        core.inputs = Inputs {
            state: None,
            ..all_fresh()
        };
        let points = wall();
        let c = core.compute(T0 + MS, Some(&points));
        let r = c.reference;
        assert_eq!(r.status(), Ok(ReferenceStatus::NoState));
        assert_eq!((r.v_ref, r.yaw_rate), ([0.0; 3], 0.0));
        assert_eq!(r.v_in, [1.0, 0.0, 0.0], "the command as it would be used");
        assert_eq!(r.points_used, 10, "truncated to max_points");
        assert_eq!(r.points_truncated as usize, points.len() - 10);
        assert_eq!(r.cloud_seq, 1);
    }

    #[test]
    fn points_view_matches_the_points() {
        let pts = [Point::new(1.0, 2.0, 3.0), Point::new(f32::NAN, -1.0, 0.5)];
        let v = points_as_vec3(&pts);
        assert_eq!(v.len(), 2);
        assert_eq!(v[0], Vec3::new(1.0, 2.0, 3.0));
        assert!(v[1].x.is_nan() && v[1].y == -1.0 && v[1].z == 0.5);
    }

    #[test]
    fn repeated_nan_commands_compare_equal() {
        let a = EffectiveCommand {
            v_in: Vec3::new(f32::NAN, 0.0, 0.0),
            yaw_rate: 0.0,
            used: true,
        };
        assert_eq!(a, a);
        assert_ne!(a, EffectiveCommand::default());
    }
}
