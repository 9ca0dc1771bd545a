//! What crosses the link: one Zenoh key per message kind, each payload a
//! small versioned binary frame (little-endian).
//!
//! Every frame starts with an 8-byte header: the magic `SPFL`, the wire
//! version ([`WIRE_VERSION`]), the kind, two reserved bytes (zero). A frame
//! of another version or kind, or of the wrong length, is refused with a
//! [`DecodeError`] and counted by the receiver; nothing is guessed.
//!
//! Vehicle state and references travel as their topic-contract layouts
//! (`sepf-msgs`, `CONTRACT.md`: `#[repr(C)]`, no padding, every field a
//! number), so a frame carries exactly the bytes a local subscriber reads.
//! Both ends must be little-endian (x86-64 and AArch64 Linux are).
//!
//! Stamps in a frame are in the *sender's* monotonic clock; the receiver
//! maps them into its own with [`crate::clock::ClockMap`].

use sepf_msgs::{Heartbeat, OperatorCommand, Point, VehicleState, VelocityReference};

/// The frame magic.
pub const MAGIC: [u8; 4] = *b"SPFL";
/// The wire version; a change of any layout below bumps it.
pub const WIRE_VERSION: u8 = 1;
/// Bytes of the frame header.
pub const HEADER_LEN: usize = 8;

/// The kind byte of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// Ground → vehicle: the pilot's command.
    Command = 1,
    /// Either way: a clock probe.
    Ping = 2,
    /// The answer to a [`Kind::Ping`].
    Pong = 3,
    /// Vehicle → ground: `vehicle/state`.
    State = 4,
    /// Vehicle → ground: `filter/reference` and the pilot's command it used.
    Reference = 5,
    /// Vehicle → ground: the cloud, reduced.
    Cloud = 6,
    /// Vehicle → ground: a vehicle process's newest `stack/health` beat.
    Health = 7,
}

impl Kind {
    fn from_u8(b: u8) -> Option<Self> {
        Some(match b {
            1 => Kind::Command,
            2 => Kind::Ping,
            3 => Kind::Pong,
            4 => Kind::State,
            5 => Kind::Reference,
            6 => Kind::Cloud,
            7 => Kind::Health,
            _ => return None,
        })
    }
}

/// A frame that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Shorter than its header, or not starting with [`MAGIC`].
    #[error("not a sepf link frame (no SPFL header)")]
    NotAFrame,
    /// Another wire version.
    #[error("wire version {0}, this build speaks {WIRE_VERSION}")]
    Version(u8),
    /// A kind other than the key's.
    #[error("kind {got} on the key of kind {want:?}")]
    Kind {
        /// The kind byte found.
        got: u8,
        /// The kind the key carries.
        want: Kind,
    },
    /// The body has the wrong length for its kind.
    #[error("{kind:?} body of {got} bytes, expected {want}")]
    Length {
        /// The kind.
        kind: Kind,
        /// Bytes found.
        got: usize,
        /// Bytes expected.
        want: usize,
    },
}

fn header(kind: Kind, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.push(WIRE_VERSION);
    out.push(kind as u8);
    out.extend_from_slice(&[0, 0]);
}

/// The body of a frame of `want`, checked.
fn body(frame: &[u8], want: Kind) -> Result<&[u8], DecodeError> {
    if frame.len() < HEADER_LEN || frame[..4] != MAGIC {
        return Err(DecodeError::NotAFrame);
    }
    if frame[4] != WIRE_VERSION {
        return Err(DecodeError::Version(frame[4]));
    }
    match Kind::from_u8(frame[5]) {
        Some(k) if k == want => Ok(&frame[HEADER_LEN..]),
        _ => Err(DecodeError::Kind {
            got: frame[5],
            want,
        }),
    }
}

fn exact(kind: Kind, body: &[u8], want: usize) -> Result<(), DecodeError> {
    if body.len() == want {
        Ok(())
    } else {
        Err(DecodeError::Length {
            kind,
            got: body.len(),
            want,
        })
    }
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(b, at))
}

/// The pilot's command as the ground bridge sends it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkCommand {
    /// Random per ground-bridge run: a restarted ground bridge is a new
    /// session, and its `seq` starts again.
    pub session: u64,
    /// Per session, +1 per command sent.
    pub seq: u64,
    /// When the pilot's input was read, ground monotonic ns.
    pub stamp_taken_ns: u64,
    /// The commanded velocity, body FLU, m/s.
    pub v_in: [f32; 3],
    /// The commanded yaw rate, rad/s.
    pub yaw_rate: f32,
    /// `operator/command` flags (the deadman bit).
    pub flags: u32,
}

impl LinkCommand {
    const BODY: usize = 8 * 3 + 4 * 5;

    /// The link command for a local `operator/command` sample.
    pub fn from_operator(session: u64, seq: u64, c: &OperatorCommand) -> Self {
        Self {
            session,
            seq,
            stamp_taken_ns: c.stamp_taken_ns,
            v_in: c.v_in,
            yaw_rate: c.yaw_rate,
            flags: c.flags,
        }
    }

    /// Writes the frame into `out` (cleared first).
    pub fn encode(&self, out: &mut Vec<u8>) {
        header(Kind::Command, out);
        out.extend_from_slice(&self.session.to_le_bytes());
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.stamp_taken_ns.to_le_bytes());
        for v in self.v_in {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&self.yaw_rate.to_le_bytes());
        out.extend_from_slice(&self.flags.to_le_bytes());
    }

    /// Reads a frame.
    pub fn decode(frame: &[u8]) -> Result<Self, DecodeError> {
        let b = body(frame, Kind::Command)?;
        exact(Kind::Command, b, Self::BODY)?;
        Ok(Self {
            session: u64_at(b, 0),
            seq: u64_at(b, 8),
            stamp_taken_ns: u64_at(b, 16),
            v_in: [f32_at(b, 24), f32_at(b, 28), f32_at(b, 32)],
            yaw_rate: f32_at(b, 36),
            flags: u32_at(b, 40),
        })
    }
}

/// A clock probe: sent at `sent_ns` (sender's clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ping {
    /// When it was sent, sender monotonic ns.
    pub sent_ns: u64,
}

impl Ping {
    /// Writes the frame into `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        header(Kind::Ping, out);
        out.extend_from_slice(&self.sent_ns.to_le_bytes());
    }

    /// Reads a frame.
    pub fn decode(frame: &[u8]) -> Result<Self, DecodeError> {
        let b = body(frame, Kind::Ping)?;
        exact(Kind::Ping, b, 8)?;
        Ok(Self {
            sent_ns: u64_at(b, 0),
        })
    }
}

/// The answer to a [`Ping`]: its `sent_ns` back, and when it was answered
/// in the answering side's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pong {
    /// The ping's `sent_ns` (the pinging side's clock).
    pub ping_sent_ns: u64,
    /// When the ping was answered, answering side's monotonic ns.
    pub answered_ns: u64,
}

impl Pong {
    /// Writes the frame into `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        header(Kind::Pong, out);
        out.extend_from_slice(&self.ping_sent_ns.to_le_bytes());
        out.extend_from_slice(&self.answered_ns.to_le_bytes());
    }

    /// Reads a frame.
    pub fn decode(frame: &[u8]) -> Result<Self, DecodeError> {
        let b = body(frame, Kind::Pong)?;
        exact(Kind::Pong, b, 16)?;
        Ok(Self {
            ping_sent_ns: u64_at(b, 0),
            answered_ns: u64_at(b, 8),
        })
    }
}

/// Contract payloads that travel as their bytes.
///
/// # Safety
/// Implementors are `#[repr(C)]` with no padding (the contract tests pin
/// every offset) and every field an integer or float, so every byte
/// pattern of their size is a valid value.
unsafe trait Plain: Copy {}

// SAFETY: `#[repr(C)]`, padding-free (explicit `_reserved` fields; offsets
// pinned in sepf-msgs' tests), all fields u64/u32/f32/f64 or arrays of them.
unsafe impl Plain for VehicleState {}
// SAFETY: as above.
unsafe impl Plain for VelocityReference {}
// SAFETY: as above (its `_reserved` field pads to the 8-byte alignment).
unsafe impl Plain for Heartbeat {}

fn put_plain<T: Plain>(v: &T, out: &mut Vec<u8>) {
    // SAFETY: `T: Plain` has no padding, so all `size_of::<T>()` bytes of
    // `v` are initialised; the slice lives only for this call.
    let bytes = unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) };
    out.extend_from_slice(bytes);
}

fn get_plain<T: Plain>(b: &[u8]) -> T {
    assert_eq!(b.len(), size_of::<T>());
    // SAFETY: `b` holds exactly `size_of::<T>()` bytes (asserted), any bit
    // pattern is a valid `T` (`Plain`), and `read_unaligned` needs no
    // alignment.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) }
}

/// `vehicle/state`, as published on the vehicle.
pub fn encode_state(s: &VehicleState, out: &mut Vec<u8>) {
    header(Kind::State, out);
    put_plain(s, out);
}

/// Reads a state frame.
pub fn decode_state(frame: &[u8]) -> Result<VehicleState, DecodeError> {
    let b = body(frame, Kind::State)?;
    exact(Kind::State, b, size_of::<VehicleState>())?;
    Ok(get_plain(b))
}

/// A `stack/health` beat of a vehicle process.
pub fn encode_health(h: &Heartbeat, out: &mut Vec<u8>) {
    header(Kind::Health, out);
    put_plain(h, out);
}

/// Reads a health frame.
pub fn decode_health(frame: &[u8]) -> Result<Heartbeat, DecodeError> {
    let b = body(frame, Kind::Health)?;
    exact(Kind::Health, b, size_of::<Heartbeat>())?;
    Ok(get_plain(b))
}

/// `filter/reference`, with the ground command (session, seq) the
/// reference's `command_seq` stands for, so the ground measures the
/// command's round trip; [`sepf_msgs::NO_SEQ`] when the command did not
/// come over the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkReference {
    /// The ground session of the command used.
    pub command_session: u64,
    /// The ground seq of the command used, or `NO_SEQ`.
    pub command_seq: u64,
    /// The reference as the filter published it (vehicle clock).
    pub reference: VelocityReference,
}

impl LinkReference {
    /// Writes the frame into `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        header(Kind::Reference, out);
        out.extend_from_slice(&self.command_session.to_le_bytes());
        out.extend_from_slice(&self.command_seq.to_le_bytes());
        put_plain(&self.reference, out);
    }

    /// Reads a frame.
    pub fn decode(frame: &[u8]) -> Result<Self, DecodeError> {
        let b = body(frame, Kind::Reference)?;
        exact(Kind::Reference, b, 16 + size_of::<VelocityReference>())?;
        Ok(Self {
            command_session: u64_at(b, 0),
            command_seq: u64_at(b, 8),
            reference: get_plain(&b[16..]),
        })
    }
}

/// The head of a reduced cloud frame; the points follow as `f32` x, y, z.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CloudHead {
    /// The source cloud's `seq` on the vehicle.
    pub seq: u64,
    /// The source cloud's `stamp_taken_ns`, vehicle clock.
    pub stamp_taken_ns: u64,
    /// The source cloud's sensor.
    pub sensor_id: u32,
    /// Points in the source cloud (before reduction).
    pub source_points: u32,
}

const CLOUD_HEAD: usize = 8 + 8 + 4 + 4;

/// Writes a cloud frame of `points` into `out`.
pub fn encode_cloud(head: &CloudHead, points: &[Point], out: &mut Vec<u8>) {
    header(Kind::Cloud, out);
    out.extend_from_slice(&head.seq.to_le_bytes());
    out.extend_from_slice(&head.stamp_taken_ns.to_le_bytes());
    out.extend_from_slice(&head.sensor_id.to_le_bytes());
    out.extend_from_slice(&head.source_points.to_le_bytes());
    for p in points {
        out.extend_from_slice(&p.x.to_le_bytes());
        out.extend_from_slice(&p.y.to_le_bytes());
        out.extend_from_slice(&p.z.to_le_bytes());
    }
}

/// Reads a cloud frame: its head, and its points into `points` (cleared).
pub fn decode_cloud(frame: &[u8], points: &mut Vec<Point>) -> Result<CloudHead, DecodeError> {
    let b = body(frame, Kind::Cloud)?;
    if b.len() < CLOUD_HEAD || !(b.len() - CLOUD_HEAD).is_multiple_of(12) {
        return Err(DecodeError::Length {
            kind: Kind::Cloud,
            got: b.len(),
            want: CLOUD_HEAD + 12 * ((b.len().saturating_sub(CLOUD_HEAD)) / 12),
        });
    }
    points.clear();
    points.extend(
        b[CLOUD_HEAD..]
            .chunks_exact(12)
            .map(|c| Point::new(f32_at(c, 0), f32_at(c, 4), f32_at(c, 8))),
    );
    Ok(CloudHead {
        seq: u64_at(b, 0),
        stamp_taken_ns: u64_at(b, 8),
        sensor_id: u32_at(b, 16),
        source_points: u32_at(b, 20),
    })
}

/// Bytes on the wire for a cloud frame of `n` points.
pub const fn cloud_frame_len(n: usize) -> usize {
    HEADER_LEN + CLOUD_HEAD + 12 * n
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn command() -> LinkCommand {
        LinkCommand {
            session: 0xdead_beef,
            seq: 7,
            stamp_taken_ns: 123_456_789,
            v_in: [1.0, -0.5, 0.25],
            yaw_rate: 0.1,
            flags: 1,
        }
    }

    #[test]
    fn frames_round_trip() {
        let mut buf = Vec::new();
        let c = command();
        c.encode(&mut buf);
        assert_eq!(buf.len(), HEADER_LEN + LinkCommand::BODY);
        assert_eq!(LinkCommand::decode(&buf), Ok(c));

        Ping { sent_ns: 42 }.encode(&mut buf);
        assert_eq!(Ping::decode(&buf), Ok(Ping { sent_ns: 42 }));
        let pong = Pong {
            ping_sent_ns: 42,
            answered_ns: 99,
        };
        pong.encode(&mut buf);
        assert_eq!(Pong::decode(&buf), Ok(pong));

        let s = VehicleState {
            seq: 3,
            position: [1.0, 2.0, 3.5],
            clearance_m: f32::NAN,
            reference_seq: sepf_msgs::NO_SEQ,
            ..VehicleState::default()
        };
        encode_state(&s, &mut buf);
        let back = decode_state(&buf).unwrap();
        assert_eq!(back.position, s.position);
        assert!(back.clearance_m.is_nan());
        assert_eq!(back.reference_seq, sepf_msgs::NO_SEQ);

        let r = LinkReference {
            command_session: 5,
            command_seq: 9,
            reference: VelocityReference {
                seq: 11,
                v_ref: [0.5, 0.0, -0.1],
                status: 2,
                ..VelocityReference::default()
            },
        };
        r.encode(&mut buf);
        assert_eq!(LinkReference::decode(&buf), Ok(r));

        let mut hb = Heartbeat {
            seq: 9,
            pid: 42,
            state: 1,
            flags: sepf_msgs::HEARTBEAT_FLAG_DEGRADED,
            ..Heartbeat::default()
        };
        hb.process_id = sepf_msgs::encode_process_id("filter").unwrap();
        encode_health(&hb, &mut buf);
        assert_eq!(decode_health(&buf), Ok(hb));

        let pts = [Point::new(1.0, 2.0, 3.0), Point::new(-1.0, 0.5, 0.0)];
        let head = CloudHead {
            seq: 4,
            stamp_taken_ns: 77,
            sensor_id: 1,
            source_points: 1000,
        };
        encode_cloud(&head, &pts, &mut buf);
        assert_eq!(buf.len(), cloud_frame_len(2));
        let mut out = Vec::new();
        assert_eq!(decode_cloud(&buf, &mut out), Ok(head));
        assert_eq!(out, pts);
    }

    #[test]
    fn foreign_frames_are_refused_by_what_is_wrong() {
        let mut buf = Vec::new();
        command().encode(&mut buf);
        assert_eq!(
            Ping::decode(&buf),
            Err(DecodeError::Kind {
                got: Kind::Command as u8,
                want: Kind::Ping
            })
        );
        let mut other = buf.clone();
        other[4] = 2;
        assert_eq!(LinkCommand::decode(&other), Err(DecodeError::Version(2)));
        assert_eq!(LinkCommand::decode(b"hello"), Err(DecodeError::NotAFrame));
        assert_eq!(
            LinkCommand::decode(&buf[..buf.len() - 1]),
            Err(DecodeError::Length {
                kind: Kind::Command,
                got: LinkCommand::BODY - 1,
                want: LinkCommand::BODY
            })
        );
        let mut cloud = Vec::new();
        encode_cloud(
            &CloudHead {
                seq: 0,
                stamp_taken_ns: 0,
                sensor_id: 0,
                source_points: 0,
            },
            &[Point::new(0.0, 0.0, 1.0)],
            &mut cloud,
        );
        cloud.pop();
        assert!(matches!(
            decode_cloud(&cloud, &mut Vec::new()),
            Err(DecodeError::Length { .. })
        ));
    }

    proptest! {
        #[test]
        fn no_byte_string_panics_a_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = LinkCommand::decode(&bytes);
            let _ = Ping::decode(&bytes);
            let _ = Pong::decode(&bytes);
            let _ = decode_state(&bytes);
            let _ = decode_health(&bytes);
            let _ = LinkReference::decode(&bytes);
            let _ = decode_cloud(&bytes, &mut Vec::new());
        }
    }
}
