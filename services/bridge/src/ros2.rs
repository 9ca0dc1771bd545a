//! ROS 2 on the wire of `rmw_zenoh`, without a ROS 2 install: the key
//! expressions, liveliness tokens and attachments `rmw_zenoh` uses, and
//! the CDR of the two message types the bridge speaks
//! (`sensor_msgs/msg/PointCloud2` in, `geometry_msgs/msg/TwistStamped` in
//! and out).
//!
//! - Data key: `<domain>/<topic without its leading '/'>/<dds type>/<hash>`,
//!   e.g. `0/sepf/v_ref/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_5f0f…`.
//!   Humble's `rmw_zenoh` writes `TypeHashNotSupported` in place of the
//!   hash; the bridge subscribes with `*` there, so it hears both, and
//!   publishes with the hash of `--ros-distro`.
//! - Liveliness: `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/
//!   <enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>`, every `/`
//!   inside a name written `%`, an empty name `%`.
//! - Attachment of every sample: sequence number (i64 LE), source time
//!   (i64 LE, ns since the Unix epoch), `0x10`, the 16-byte publisher gid.
//! - Payload: CDR, little-endian, after the 4-byte encapsulation header
//!   `00 01 00 00`; alignment counts from the end of that header.

use sepf_ingest::pointcloud2::{PointCloud2Layout, PointField};

/// The ROS 2 release whose type hashes the bridge writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Distro {
    /// Jazzy and later: `RIHS01_` type hashes.
    Jazzy,
    /// Humble's `rmw_zenoh`: `TypeHashNotSupported`.
    Humble,
}

/// `geometry_msgs/msg/TwistStamped`.
pub const TWIST_STAMPED: RosType = RosType {
    dds: "geometry_msgs::msg::dds_::TwistStamped_",
    jazzy_hash: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
};

/// `sensor_msgs/msg/PointCloud2`.
pub const POINT_CLOUD2: RosType = RosType {
    dds: "sensor_msgs::msg::dds_::PointCloud2_",
    jazzy_hash: "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
};

/// A message type as `rmw_zenoh` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    /// The DDS type name.
    pub dds: &'static str,
    /// Its Jazzy type hash.
    pub jazzy_hash: &'static str,
}

impl RosType {
    /// The hash segment for `distro`.
    pub fn hash(&self, distro: Distro) -> &'static str {
        match distro {
            Distro::Jazzy => self.jazzy_hash,
            Distro::Humble => "TypeHashNotSupported",
        }
    }
}

/// A ROS topic name checked: absolute, no empty or wildcard segment.
pub fn check_topic(flag: &'static str, topic: &str) -> Result<String, String> {
    let t = topic.strip_prefix('/').unwrap_or(topic);
    if t.is_empty()
        || t.ends_with('/')
        || t.split('/').any(|s| s.is_empty())
        || t.contains(['*', '$', '?', '#', ' ', '~', '{'])
    {
        return Err(format!(
            "{flag}: {topic:?}: a ROS topic name (e.g. /points; no empty segment, no wildcard)"
        ));
    }
    Ok(format!("/{t}"))
}

/// The data key of `topic` (absolute) for publishing.
pub fn data_key(domain: u32, topic: &str, ty: &RosType, distro: Distro) -> String {
    format!(
        "{domain}/{}/{}/{}",
        topic.trim_start_matches('/'),
        ty.dds,
        ty.hash(distro)
    )
}

/// The data key of `topic` for subscribing: any hash (Humble or Jazzy).
pub fn data_key_any_hash(domain: u32, topic: &str, ty: &RosType) -> String {
    format!("{domain}/{}/{}/*", topic.trim_start_matches('/'), ty.dds)
}

fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_string()
    } else {
        name.replace('/', "%")
    }
}

/// What an entity is, in its liveliness token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Entity {
    /// A publisher.
    Publisher,
    /// A subscription.
    Subscription,
}

/// QoS of a reliable, volatile, keep-last-10 endpoint (ROS's default).
pub const QOS_DEFAULT: &str = "::,10:,:,:,,";
/// QoS of a best-effort keep-last-5 endpoint (ROS's sensor-data profile).
pub const QOS_SENSOR_DATA: &str = "2::,5:,:,:,,";

/// The liveliness token of node `node` (in namespace `/`).
pub fn node_token(domain: u32, zid: &str, node_id: u32, node: &str) -> String {
    format!("@ros2_lv/{domain}/{zid}/{node_id}/{node_id}/NN/%/%/{node}")
}

/// The liveliness token of an endpoint of `node`.
#[allow(clippy::too_many_arguments)]
pub fn endpoint_token(
    domain: u32,
    zid: &str,
    node_id: u32,
    entity_id: u32,
    kind: Entity,
    node: &str,
    topic: &str,
    ty: &RosType,
    distro: Distro,
    qos: &str,
) -> String {
    let k = match kind {
        Entity::Publisher => "MP",
        Entity::Subscription => "MS",
    };
    format!(
        "@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/{k}/%/%/{node}/{}/{}/{}/{qos}",
        mangle(topic),
        ty.dds,
        ty.hash(distro)
    )
}

/// The attachment `rmw_zenoh` sends with every sample.
pub fn attachment(seq: i64, source_time_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut a = [0u8; 33];
    a[..8].copy_from_slice(&seq.to_le_bytes());
    a[8..16].copy_from_slice(&source_time_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

/// A CDR payload that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Not little-endian plain CDR.
    #[error("encapsulation {0:02x?}: only CDR little-endian (00 01) is read")]
    Encapsulation([u8; 2]),
    /// The payload ended inside `field`.
    #[error("payload ends inside `{field}` (at byte {at})")]
    Short {
        /// The field being read.
        field: &'static str,
        /// Its offset.
        at: usize,
    },
    /// A string that is not UTF-8 or not NUL-terminated.
    #[error("`{0}` is not a NUL-terminated UTF-8 string")]
    BadString(&'static str),
}

/// A CDR reader (alignment from the end of the encapsulation header).
struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        if payload.len() < 4 {
            return Err(CdrError::Short {
                field: "encapsulation",
                at: 0,
            });
        }
        if payload[..2] != [0, 1] {
            return Err(CdrError::Encapsulation([payload[0], payload[1]]));
        }
        Ok(Self { b: payload, pos: 4 })
    }

    fn take(&mut self, n: usize, align: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let rel = self.pos - 4;
        let pad = (align - rel % align) % align;
        let start = self.pos + pad;
        let end = start
            .checked_add(n)
            .ok_or(CdrError::Short { field, at: start })?;
        if end > self.b.len() {
            return Err(CdrError::Short { field, at: start });
        }
        self.pos = end;
        Ok(&self.b[start..end])
    }

    fn u8(&mut self, f: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, 1, f)?[0])
    }

    fn u32(&mut self, f: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(
            self.take(4, 4, f)?.try_into().expect("4"),
        ))
    }

    fn i32(&mut self, f: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(
            self.take(4, 4, f)?.try_into().expect("4"),
        ))
    }

    fn f64(&mut self, f: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(
            self.take(8, 8, f)?.try_into().expect("8"),
        ))
    }

    fn string(&mut self, f: &'static str) -> Result<&'a str, CdrError> {
        let n = self.u32(f)? as usize;
        let bytes = self.take(n, 1, f)?;
        match bytes.split_last() {
            Some((0, s)) => std::str::from_utf8(s).map_err(|_| CdrError::BadString(f)),
            _ => Err(CdrError::BadString(f)),
        }
    }
}

/// A CDR writer into a reused buffer.
struct Writer<'a> {
    b: &'a mut Vec<u8>,
}

impl<'a> Writer<'a> {
    fn new(b: &'a mut Vec<u8>) -> Self {
        b.clear();
        b.extend_from_slice(&[0, 1, 0, 0]);
        Self { b }
    }

    fn align(&mut self, n: usize) {
        let rel = self.b.len() - 4;
        let pad = (n - rel % n) % n;
        self.b.extend(std::iter::repeat_n(0, pad));
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.b.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.b.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.b.extend_from_slice(&v.to_le_bytes());
    }

    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.b.extend_from_slice(s.as_bytes());
        self.b.push(0);
    }
}

/// `std_msgs/Header`: the stamp (ROS time, ns since the epoch on a wall
/// clock or a simulation clock) and the frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header<'a> {
    /// `stamp` as ns.
    pub stamp_ns: i64,
    /// `frame_id`.
    pub frame_id: &'a str,
}

fn read_header<'a>(r: &mut Reader<'a>) -> Result<Header<'a>, CdrError> {
    let sec = r.i32("header.stamp.sec")?;
    let nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    Ok(Header {
        stamp_ns: i64::from(sec) * 1_000_000_000 + i64::from(nanosec),
        frame_id,
    })
}

fn write_header(w: &mut Writer<'_>, h: &Header<'_>) {
    w.i32(h.stamp_ns.div_euclid(1_000_000_000) as i32);
    w.u32(h.stamp_ns.rem_euclid(1_000_000_000) as u32);
    w.string(h.frame_id);
}

/// A `PointCloud2` read: header, layout, and its `data` (borrowed).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointCloud2Msg<'a> {
    /// The header.
    pub header: Header<'a>,
    /// The layout, as `sepf_ingest::pointcloud2` takes it.
    pub layout: PointCloud2Layout,
    /// The point bytes.
    pub data: &'a [u8],
}

/// Reads a CDR `sensor_msgs/msg/PointCloud2`.
pub fn decode_point_cloud2(payload: &[u8]) -> Result<PointCloud2Msg<'_>, CdrError> {
    let mut r = Reader::new(payload)?;
    let header = read_header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let n_fields = r.u32("fields")? as usize;
    let mut fields = Vec::with_capacity(n_fields.min(64));
    for _ in 0..n_fields {
        let name = r.string("fields.name")?.to_string();
        let offset = r.u32("fields.offset")?;
        let datatype = r.u8("fields.datatype")?;
        let count = r.u32("fields.count")?;
        fields.push(PointField {
            name,
            offset,
            datatype,
            count,
        });
    }
    let is_bigendian = r.u8("is_bigendian")? != 0;
    let point_step = r.u32("point_step")?;
    let row_step = r.u32("row_step")?;
    let n = r.u32("data")? as usize;
    let data = r.take(n, 1, "data")?;
    let is_dense = r.u8("is_dense")? != 0;
    Ok(PointCloud2Msg {
        header,
        layout: PointCloud2Layout {
            height,
            width,
            fields,
            is_bigendian,
            point_step,
            row_step,
            is_dense,
        },
        data,
    })
}

/// A `TwistStamped`: header, linear and angular velocity.
#[derive(Debug, Clone, PartialEq)]
pub struct TwistStampedMsg<'a> {
    /// The header.
    pub header: Header<'a>,
    /// m/s, in `header.frame_id`.
    pub linear: [f64; 3],
    /// rad/s.
    pub angular: [f64; 3],
}

/// Reads a CDR `geometry_msgs/msg/TwistStamped`.
pub fn decode_twist_stamped(payload: &[u8]) -> Result<TwistStampedMsg<'_>, CdrError> {
    let mut r = Reader::new(payload)?;
    let header = read_header(&mut r)?;
    let mut v = [0.0; 6];
    for (i, x) in v.iter_mut().enumerate() {
        *x = r.f64(["twist.linear", "twist.angular"][i / 3])?;
    }
    Ok(TwistStampedMsg {
        header,
        linear: [v[0], v[1], v[2]],
        angular: [v[3], v[4], v[5]],
    })
}

/// Writes a CDR `geometry_msgs/msg/TwistStamped` into `out`.
pub fn encode_twist_stamped(msg: &TwistStampedMsg<'_>, out: &mut Vec<u8>) {
    let mut w = Writer::new(out);
    write_header(&mut w, &msg.header);
    for v in msg.linear.iter().chain(msg.angular.iter()) {
        w.f64(*v);
    }
}

/// Writes a CDR `sensor_msgs/msg/PointCloud2` (for tests and tools).
pub fn encode_point_cloud2(msg: &PointCloud2Msg<'_>, out: &mut Vec<u8>) {
    let mut w = Writer::new(out);
    write_header(&mut w, &msg.header);
    let l = &msg.layout;
    w.u32(l.height);
    w.u32(l.width);
    w.u32(l.fields.len() as u32);
    for f in &l.fields {
        w.string(&f.name);
        w.u32(f.offset);
        w.b.push(f.datatype);
        w.u32(f.count);
    }
    w.b.push(u8::from(l.is_bigendian));
    w.u32(l.point_step);
    w.u32(l.row_step);
    w.u32(msg.data.len() as u32);
    w.b.extend_from_slice(msg.data);
    w.b.push(u8::from(l.is_dense));
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn keys_and_tokens_as_rmw_zenoh_writes_them() {
        assert_eq!(
            data_key(0, "/sepf/v_ref", &TWIST_STAMPED, Distro::Jazzy),
            "0/sepf/v_ref/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
        );
        assert_eq!(
            data_key(3, "/points", &POINT_CLOUD2, Distro::Humble),
            "3/points/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported"
        );
        assert_eq!(
            data_key_any_hash(0, "/a/b", &POINT_CLOUD2),
            "0/a/b/sensor_msgs::msg::dds_::PointCloud2_/*"
        );
        assert_eq!(
            node_token(0, "abc", 0, "sepf_bridge"),
            "@ros2_lv/0/abc/0/0/NN/%/%/sepf_bridge"
        );
        assert_eq!(
            endpoint_token(
                0, "abc", 0, 4, Entity::Subscription, "n", "/cmd_vel", &TWIST_STAMPED,
                Distro::Jazzy, "2::,1:,:,:,,"
            ),
            // A token as a real rmw_zenoh subscription declares it.
            "@ros2_lv/0/abc/0/4/MS/%/%/n/%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64/2::,1:,:,:,,"
        );
        let a = attachment(7, -1, &[9; 16]);
        assert_eq!(&a[..8], &7i64.to_le_bytes());
        assert_eq!(&a[8..16], &(-1i64).to_le_bytes());
        assert_eq!(a[16], 0x10);
        assert_eq!(&a[17..], &[9; 16]);
    }

    #[test]
    fn topics_are_checked() {
        assert_eq!(check_topic("--t", "points").unwrap(), "/points");
        assert!(check_topic("--t", "/a//b").unwrap_err().starts_with("--t"));
        assert!(check_topic("--t", "/a/*").is_err());
        assert!(check_topic("--t", "/").is_err());
    }

    #[test]
    fn twist_round_trips_with_cdr_alignment() {
        let msg = TwistStampedMsg {
            header: Header {
                stamp_ns: 1_700_000_000_123_456_789,
                frame_id: "base_link",
            },
            linear: [1.0, -2.0, 0.5],
            angular: [0.0, 0.0, 0.25],
        };
        let mut buf = Vec::new();
        encode_twist_stamped(&msg, &mut buf);
        // 4 header + 8 stamp + 4 len + 10 "base_link\0" = 26 -> the f64s
        // start at 8-aligned 24 + 4 (rel. offset 24 -> 28 absolute).
        assert_eq!(buf.len(), 4 + 8 + 4 + 10 + 2 + 48);
        assert_eq!(decode_twist_stamped(&buf).unwrap(), msg);
        assert!(matches!(
            decode_twist_stamped(&buf[..buf.len() - 1]),
            Err(CdrError::Short {
                field: "twist.angular",
                ..
            })
        ));
        let mut be = buf.clone();
        be[1] = 0;
        assert_eq!(
            decode_twist_stamped(&be),
            Err(CdrError::Encapsulation([0, 0]))
        );
    }

    #[test]
    fn pointcloud2_round_trips() {
        let data: Vec<u8> = (0..24u8).collect();
        let msg = PointCloud2Msg {
            header: Header {
                stamp_ns: 5_000_000_001,
                frame_id: "lidar",
            },
            layout: PointCloud2Layout {
                height: 1,
                width: 2,
                fields: ["x", "y", "z"]
                    .iter()
                    .enumerate()
                    .map(|(i, n)| PointField {
                        name: n.to_string(),
                        offset: 4 * i as u32,
                        datatype: 7,
                        count: 1,
                    })
                    .collect(),
                is_bigendian: false,
                point_step: 12,
                row_step: 24,
                is_dense: true,
            },
            data: &data,
        };
        let mut buf = Vec::new();
        encode_point_cloud2(&msg, &mut buf);
        assert_eq!(decode_point_cloud2(&buf).unwrap(), msg);
    }

    proptest! {
        #[test]
        fn no_payload_panics_the_decoders(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let mut b = vec![0, 1, 0, 0];
            b.extend_from_slice(&bytes);
            let _ = decode_point_cloud2(&b);
            let _ = decode_twist_stamped(&b);
        }
    }
}
