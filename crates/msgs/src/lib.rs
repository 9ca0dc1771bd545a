//! The sepf topic contract: the only place payload layouts live.
//!
//! Every payload is `#[repr(C)]`, fixed size, pointer free and derives
//! iceoryx2's `ZeroCopySend` (feature `ipc`, on by default) with an explicit, versioned type name
//! (`sepf.<Type>.v<N>`). Python (ctypes) and C++ peers match these layouts
//! byte for byte, so every gap a C compiler would pad is an explicit
//! `_reserved` field (write zero, ignore on read) and the tests pin size,
//! alignment, every field offset and the type name. Change a layout → bump the
//! version in the type name, so a mismatched peer gets `IncompatibleTypes`
//! instead of garbage. `CONTRACT.md` next to this crate documents the same for
//! readers who do not read Rust.
//!
//! Conventions shared by all payloads:
//! - `seq`: per publisher, starts at 0, +1 per sample. A subscriber counts gaps
//!   (loss), and a `seq` back at 0 means the publisher restarted.
//! - Stamps are `CLOCK_MONOTONIC` nanoseconds ([`monotonic_ns`]), one clock for
//!   all processes on a host: `stamp_taken_ns` is when the data was taken (the
//!   sensor exposure, the stick read, the state integration), and
//!   `stamp_published_ns` is taken right before `send()`.
//! - Vectors in the body frame are FLU (x forward, y left, z up), metres and
//!   m/s; the world frame is ENU.

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

mod domain;
mod qos;
mod stamps;

pub use domain::{iceoryx2_prefix, validate_domain, DomainError, DOMAIN_MAX_LEN, DOMAIN_SEPARATOR};
pub use qos::{
    EventQos, PubSubQos, Topic, TopicId, CLOUD_SUBSCRIBER_MAX_BORROWED, EVENT_ID_NOTIFIER_DEAD,
    EVENT_ID_SAMPLE, FILTER_REFERENCE, MAX_SENSORS, OPERATOR_COMMAND, SENSOR_POINTS, STACK_HEALTH,
    TOPICS, VEHICLE_STATE,
};
pub use stamps::{age_ns, is_stale};

/// The `seq` value meaning "no such sample" in fields that refer to another
/// publisher's sample (e.g. [`VelocityReference::cloud_seq`] before any cloud
/// arrived).
pub const NO_SEQ: u64 = u64::MAX;

/// Reads `CLOCK_MONOTONIC` in nanoseconds: the one clock every stamp uses.
///
/// Monotonic (not wall) time, because latencies are differences of stamps
/// taken in different processes, and wall time can jump (NTP) while the stack
/// runs. `CLOCK_MONOTONIC` is system wide on Linux, so stamps of different
/// processes on one host compare directly.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always
    // exists on Linux, so the call cannot fail with these arguments.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// One obstacle point, body frame FLU, metres. The element of the
/// `sensor/points` slice.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("sepf.Point.v1"))]
pub struct Point {
    /// Forward, m.
    pub x: f32,
    /// Left, m.
    pub y: f32,
    /// Up, m.
    pub z: f32,
}

impl Point {
    /// A point from its body-frame coordinates, m.
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }

    /// The point as a glam vector (same frame, same units).
    pub const fn to_vec3(self) -> glam::Vec3 {
        glam::Vec3::new(self.x, self.y, self.z)
    }
}

impl From<glam::Vec3> for Point {
    fn from(v: glam::Vec3) -> Self {
        Self::new(v.x, v.y, v.z)
    }
}

impl From<Point> for glam::Vec3 {
    fn from(p: Point) -> Self {
        p.to_vec3()
    }
}

/// [`CloudHeader::frame`]: points are in the vehicle body frame, FLU, centred
/// on the vehicle's centre (the sensor's mounting transform already applied).
pub const FRAME_BODY_FLU: u32 = 0;

/// The user header of a `sensor/points` sample: what the slice is.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("sepf.CloudHeader.v1")
)]
pub struct CloudHeader {
    /// Per publisher, from 0.
    pub seq: u64,
    /// When the scan was taken (its exposure/end of sweep), monotonic ns.
    pub stamp_taken_ns: u64,
    /// Right before `send()`, monotonic ns.
    pub stamp_published_ns: u64,
    /// Number of points in the slice. Redundant for Rust peers, but the
    /// Python wheel's received `len()` counts bytes, so every peer can read
    /// the element count here. Must equal the slice length.
    pub num_points: u32,
    /// Which sensor took it (0 when there is one).
    pub sensor_id: u32,
    /// Frame of the points; only [`FRAME_BODY_FLU`] is defined.
    pub frame: u32,
    /// Reserved for future flags: write 0, ignore unknown bits.
    pub flags: u32,
}

/// [`OperatorCommand::flags`] bit: the deadman is held and the command is
/// valid. Without it the filter treats the command as `v_in = 0`.
pub const COMMAND_FLAG_VALID: u32 = 1 << 0;

/// The operator's velocity command on `operator/command`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("sepf.OperatorCommand.v1")
)]
pub struct OperatorCommand {
    /// Per publisher, from 0.
    pub seq: u64,
    /// When the input device was read, monotonic ns.
    pub stamp_taken_ns: u64,
    /// Right before `send()`, monotonic ns.
    pub stamp_published_ns: u64,
    /// Commanded velocity, body FLU, m/s (the filter clamps it to `v_max`).
    pub v_in: [f32; 3],
    /// Commanded yaw rate about body z, rad/s, positive counter-clockwise
    /// seen from above. Passed through: the filter does not limit yaw.
    pub yaw_rate: f32,
    /// Bit field, see [`COMMAND_FLAG_VALID`].
    pub flags: u32,
    /// Padding to the 8-byte alignment: write 0.
    pub _reserved: u32,
}

impl OperatorCommand {
    /// Whether the deadman is held ([`COMMAND_FLAG_VALID`]).
    pub const fn is_valid(&self) -> bool {
        self.flags & COMMAND_FLAG_VALID != 0
    }

    /// `v_in` as a glam vector.
    pub const fn v_in_vec3(&self) -> glam::Vec3 {
        glam::Vec3::from_array(self.v_in)
    }
}

/// [`VehicleState::flags`] bit: the (simulated) vehicle sphere touches or
/// penetrates an obstacle right now.
pub const STATE_FLAG_COLLIDED: u32 = 1 << 0;
/// [`VehicleState::flags`] bit: the state comes from a simulator, so
/// `clearance_m` is ground truth.
pub const STATE_FLAG_SIMULATED: u32 = 1 << 1;

/// The vehicle's state on `vehicle/state`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("sepf.VehicleState.v1")
)]
pub struct VehicleState {
    /// Per publisher, from 0.
    pub seq: u64,
    /// The instant the state describes, monotonic ns.
    pub stamp_taken_ns: u64,
    /// Right before `send()`, monotonic ns.
    pub stamp_published_ns: u64,
    /// Position of the vehicle centre, world ENU, m. f64 so a long flight far
    /// from the origin keeps millimetres.
    pub position: [f64; 3],
    /// Attitude as a unit quaternion `[x, y, z, w]`, rotating body vectors
    /// into the world frame.
    pub orientation: [f32; 4],
    /// Velocity of the centre, body FLU, m/s (the filter's `v`).
    pub velocity_body: [f32; 3],
    /// Yaw rate about body z, rad/s.
    pub yaw_rate: f32,
    /// Ground-truth gap between the vehicle sphere and the nearest obstacle,
    /// m; NaN when unknown (real vehicles).
    pub clearance_m: f32,
    /// Bit field: [`STATE_FLAG_COLLIDED`], [`STATE_FLAG_SIMULATED`].
    pub flags: u32,
    /// `seq` of the last `filter/reference` sample the dynamics applied, or
    /// [`NO_SEQ`]: closes the loop for analysis.
    pub reference_seq: u64,
}

impl VehicleState {
    /// `velocity_body` as a glam vector.
    pub const fn velocity_body_vec3(&self) -> glam::Vec3 {
        glam::Vec3::from_array(self.velocity_body)
    }

    /// `orientation` as a glam quaternion (body → world).
    pub const fn orientation_quat(&self) -> glam::Quat {
        glam::Quat::from_array(self.orientation)
    }
}

/// Why a [`VelocityReference`] is what it is: [`VelocityReference::status`].
///
/// When several apply, the publisher reports the first in this order:
/// `SecondProducer`, `InvalidInput`, `NoCloud`, `StaleCloud`, `NoState`,
/// `StaleState`, `NoCommand`, `Ok`. Every status but `Ok` and `NoCommand`
/// means `v_ref = 0` (brake).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReferenceStatus {
    /// The filter ran on a fresh cloud, state and command.
    Ok = 0,
    /// No cloud received yet: brake.
    NoCloud = 1,
    /// The newest cloud is older than `cloud_timeout`: brake.
    StaleCloud = 2,
    /// No (valid, fresh) operator command: the filter ran with `v_in = 0`.
    NoCommand = 3,
    /// Non-finite input (state or command): brake.
    InvalidInput = 4,
    /// No vehicle state received yet: brake.
    NoState = 5,
    /// The newest vehicle state is older than its timeout: brake.
    StaleState = 6,
    /// A single-producer topic (`vehicle/state`, `operator/command`,
    /// `filter/reference`) has more than one live publisher (a second
    /// vehicle or filter in the domain): the inputs may come from two
    /// sources in turn, so brake.
    SecondProducer = 7,
}

impl ReferenceStatus {
    /// Whether this status forces `v_ref = 0`.
    pub const fn is_braking(self) -> bool {
        !matches!(self, Self::Ok | Self::NoCommand)
    }

    /// A short lower-case name for logs and JSON.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::NoCloud => "no-cloud",
            Self::StaleCloud => "stale-cloud",
            Self::NoCommand => "no-command",
            Self::InvalidInput => "invalid-input",
            Self::NoState => "no-state",
            Self::StaleState => "stale-state",
            Self::SecondProducer => "second-producer",
        }
    }
}

impl TryFrom<u32> for ReferenceStatus {
    /// The unknown raw value (a newer peer's status).
    type Error = u32;

    fn try_from(raw: u32) -> Result<Self, u32> {
        Ok(match raw {
            0 => Self::Ok,
            1 => Self::NoCloud,
            2 => Self::StaleCloud,
            3 => Self::NoCommand,
            4 => Self::InvalidInput,
            5 => Self::NoState,
            6 => Self::StaleState,
            7 => Self::SecondProducer,
            other => return Err(other),
        })
    }
}

impl From<ReferenceStatus> for u32 {
    fn from(status: ReferenceStatus) -> Self {
        status as u32
    }
}

/// [`VelocityReference::flags`]: `a_fi` was clamped to `a_fo - margin` (the
/// vehicle is faster than the sensor range can protect).
pub const REFERENCE_FLAG_CLAMPED: u32 = 1 << 0;
/// [`VelocityReference::flags`]: `|v_in|` exceeded `v_max` and was scaled.
pub const REFERENCE_FLAG_COMMAND_CLAMPED: u32 = 1 << 1;
/// [`VelocityReference::flags`]: `|v_in - v_ca|` exceeded `v_max`; `v_ref`
/// was scaled.
pub const REFERENCE_FLAG_REFERENCE_CLAMPED: u32 = 1 << 2;
/// [`VelocityReference::flags`]: the command SEPF existed.
pub const REFERENCE_FLAG_COMMAND_ACTIVE: u32 = 1 << 3;
/// [`VelocityReference::flags`]: the motion SEPF existed.
pub const REFERENCE_FLAG_MOTION_ACTIVE: u32 = 1 << 4;

/// [`VelocityReference::flags`]: the reference pointed into space no fresh
/// sensor with declared coverage covers (whatever the policy did).
pub const REFERENCE_FLAG_UNCOVERED: u32 = 1 << 5;
/// [`VelocityReference::flags`]: the uncovered-space policy (`block`,
/// `slow`) reduced `v_ref`.
pub const REFERENCE_FLAG_UNCOVERED_LIMITED: u32 = 1 << 6;
/// [`VelocityReference::flags`]: a sensor with declared coverage is stale or
/// has not published yet: its space counts as uncovered.
pub const REFERENCE_FLAG_SENSOR_MISSING: u32 = 1 << 7;

/// [`VelocityReference::limiting_sepf`]: no point limited the motion.
pub const LIMITING_NONE: u32 = 0;
/// [`VelocityReference::limiting_sepf`]: the command SEPF's vector was the
/// strongest.
pub const LIMITING_COMMAND: u32 = 1;
/// [`VelocityReference::limiting_sepf`]: the motion SEPF's vector was the
/// strongest.
pub const LIMITING_MOTION: u32 = 2;

/// The filter's output on `filter/reference`: the safe velocity reference
/// plus what it was computed from, so latency is measured end to end (cloud
/// taken → reference received) without a probe.
///
/// The u64 fields come first so the layout has no padding holes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("sepf.VelocityReference.v1")
)]
pub struct VelocityReference {
    /// Per publisher, from 0.
    pub seq: u64,
    /// When the filter step took its inputs (start of the step), monotonic ns.
    pub stamp_taken_ns: u64,
    /// Right before `send()`, monotonic ns.
    pub stamp_published_ns: u64,
    /// `seq` of the cloud used, [`NO_SEQ`] when none.
    pub cloud_seq: u64,
    /// That cloud's `stamp_taken_ns` (0 when none).
    pub cloud_stamp_taken_ns: u64,
    /// That cloud's `stamp_published_ns` (0 when none).
    pub cloud_stamp_published_ns: u64,
    /// When the filter received that cloud, monotonic ns (0 when none).
    pub cloud_received_ns: u64,
    /// `seq` of the operator command used, [`NO_SEQ`] when none.
    pub command_seq: u64,
    /// `seq` of the vehicle state used, [`NO_SEQ`] when none.
    pub state_seq: u64,
    /// The safe reference `clamp_norm(v_in - v_ca, v_max)`, body FLU, m/s.
    pub v_ref: [f32; 3],
    /// The collision-avoidance vector, body FLU, m/s.
    pub v_ca: [f32; 3],
    /// The command as used (after timeout and `v_max` clamp), body FLU, m/s.
    pub v_in: [f32; 3],
    /// Yaw rate passed through from the command, rad/s (0 without one).
    pub yaw_rate: f32,
    /// Time the filter step took, ns (saturates at `u32::MAX`).
    pub compute_ns: u32,
    /// A [`ReferenceStatus`] as u32; read it with [`Self::status`].
    pub status: u32,
    /// Bit field: `REFERENCE_FLAG_*`.
    pub flags: u32,
    /// Points that entered the computation.
    pub points_used: u32,
    /// Points left out: `skipped_nonfinite + skipped_far + skipped_origin`.
    pub points_skipped: u32,
    /// Points with a NaN or infinite coordinate.
    pub skipped_nonfinite: u32,
    /// Points beyond the far limit.
    pub skipped_far: u32,
    /// Points at (within the limit of) the origin.
    pub skipped_origin: u32,
    /// Points inside the outer surface of at least one SEPF.
    pub points_active: u32,
    /// Points of the cloud beyond the filter's configured maximum, ignored.
    pub points_truncated: u32,
    /// Distance from the vehicle centre to the nearest used point, m; NaN
    /// when there is none.
    pub nearest_distance_m: f32,
    /// Unit direction (body FLU) of the point that limits motion most; zero
    /// when none.
    pub limiting_direction: [f32; 3],
    /// That point's strength in [0, 1] (0 on the outer surface, 1 inside the
    /// inner one).
    pub limiting_strength: f32,
    /// Braking distance at the current speed, m.
    pub d_min_m: f32,
    /// Which SEPF limited: [`LIMITING_NONE`], [`LIMITING_COMMAND`],
    /// [`LIMITING_MOTION`].
    pub limiting_sepf: u32,
    /// Padding to the 8-byte alignment: write 0.
    pub _reserved: u32,
}

impl VelocityReference {
    /// The decoded status; `Err(raw)` for a value this build does not know.
    pub fn status(&self) -> Result<ReferenceStatus, u32> {
        ReferenceStatus::try_from(self.status)
    }

    /// `v_ref` as a glam vector.
    pub const fn v_ref_vec3(&self) -> glam::Vec3 {
        glam::Vec3::from_array(self.v_ref)
    }

    /// `v_ca` as a glam vector.
    pub const fn v_ca_vec3(&self) -> glam::Vec3 {
        glam::Vec3::from_array(self.v_ca)
    }
}

/// The lifecycle state a [`Heartbeat`] reports.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum HeartbeatState {
    /// Setting up (ports being created, waiting for inputs).
    Starting = 0,
    /// Running its main loop normally.
    Ready = 1,
    /// Leaving its main loop (signal or fatal error); the last beat.
    Stopping = 2,
}

impl TryFrom<u32> for HeartbeatState {
    /// The unknown raw value.
    type Error = u32;

    fn try_from(raw: u32) -> Result<Self, u32> {
        Ok(match raw {
            0 => Self::Starting,
            1 => Self::Ready,
            2 => Self::Stopping,
            other => return Err(other),
        })
    }
}

/// [`Heartbeat::flags`] bit: running, but a fail-safe is active (e.g. the
/// filter brakes because an input is stale).
pub const HEARTBEAT_FLAG_DEGRADED: u32 = 1 << 0;

/// Bytes of [`Heartbeat::process_id`].
pub const PROCESS_ID_LEN: usize = 32;

/// Slots of [`Heartbeat::received`] and [`Heartbeat::lost`], indexed by
/// [`TopicId`]; more slots than topics so a topic can be added without a new
/// layout.
pub const HEARTBEAT_TOPIC_SLOTS: usize = 8;

/// A process's heartbeat on `stack/health`, sent from its main loop (so a
/// stuck loop stops beating), with its subscription statistics so the
/// supervisor can report loss per topic.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("sepf.Heartbeat.v1"))]
pub struct Heartbeat {
    /// Per publisher, from 0.
    pub seq: u64,
    /// When the main loop iteration that sent it began, monotonic ns.
    pub stamp_taken_ns: u64,
    /// Right before `send()`, monotonic ns.
    pub stamp_published_ns: u64,
    /// Main-loop iterations so far: a loop that beats but does not advance
    /// is stuck in its callbacks.
    pub loop_count: u64,
    /// Samples received per subscribed topic, indexed by [`TopicId`].
    pub received: [u64; HEARTBEAT_TOPIC_SLOTS],
    /// Samples lost (seq gaps) per subscribed topic, indexed by [`TopicId`].
    pub lost: [u64; HEARTBEAT_TOPIC_SLOTS],
    /// OS process id.
    pub pid: u32,
    /// A [`HeartbeatState`] as u32; read it with [`Self::state`].
    pub state: u32,
    /// The process's id in the stack file, UTF-8, NUL padded (not
    /// necessarily NUL terminated when 32 bytes long).
    pub process_id: [u8; PROCESS_ID_LEN],
    /// Bit field: [`HEARTBEAT_FLAG_DEGRADED`].
    pub flags: u32,
    /// Padding to the 8-byte alignment: write 0.
    pub _reserved: u32,
}

impl Heartbeat {
    /// The decoded state; `Err(raw)` for an unknown value.
    pub fn state(&self) -> Result<HeartbeatState, u32> {
        HeartbeatState::try_from(self.state)
    }

    /// `process_id` up to its first NUL; `None` when it is not UTF-8.
    pub fn process_id_str(&self) -> Option<&str> {
        let len = self
            .process_id
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(PROCESS_ID_LEN);
        core::str::from_utf8(&self.process_id[..len]).ok()
    }
}

/// Encodes a process id NUL padded into [`Heartbeat::process_id`]'s format.
/// `None` when it is longer than [`PROCESS_ID_LEN`] bytes or contains a NUL.
pub fn encode_process_id(id: &str) -> Option<[u8; PROCESS_ID_LEN]> {
    let bytes = id.as_bytes();
    if bytes.len() > PROCESS_ID_LEN || bytes.contains(&0) {
        return None;
    }
    let mut out = [0u8; PROCESS_ID_LEN];
    out[..bytes.len()].copy_from_slice(bytes);
    Some(out)
}

#[cfg(all(test, feature = "ipc"))]
mod tests;
