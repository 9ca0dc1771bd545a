//! The ROS 2 gateway (`--role ros2`): a ROS 2 system running `rmw_zenoh`
//! feeds the filter and sees its output, with no ROS 2 install here.
//!
//! - `PointCloud2` on `--ros-cloud-topic` → `sensor/points` (through
//!   `sepf_ingest::pointcloud2`; non-finite points dropped; the mount
//!   applied to clouds not in the body frame; refused clouds counted by
//!   reason);
//! - `TwistStamped` on `--ros-command-topic` (optional) → `operator/command`
//!   (linear = `v_in` in body FLU, angular z = yaw rate; each message holds
//!   the deadman: when they stop, the filter's command timeout brakes);
//! - `filter/reference` → `TwistStamped` on `--ros-reference-topic`
//!   (linear = `v_ref`, angular z = the commanded yaw rate, stamped with
//!   the reference's `stamp_taken_ns` on the wall clock).
//!
//! Stamps: ROS stamps are wall-clock time; with `--ros-stamps header` a
//! message's stamp is converted to `CLOCK_MONOTONIC` (through the current
//! difference of the two clocks) and never taken as later than its
//! receipt, so a cloud or command that arrives late is judged late.

use serde_json::{json, Value};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher as ZPublisher, Subscriber as ZSubscriber};
use zenoh::sample::Sample;
use zenoh::Wait;

use sepf_ingest::pointcloud2::{pointcloud2_to_points, NonFinite};
use sepf_msgs::{monotonic_ns, CloudHeader, OperatorCommand, Point, VelocityReference};
use sepf_msgs::{COMMAND_FLAG_VALID, FRAME_BODY_FLU};
use sepf_node::{CloudPublisher, NodeContext, Publisher, Subscriber};

use crate::config::{BridgeConfig, RosConfig, RosStamps};
use crate::ros2::{self, Entity, Header, TwistStampedMsg};
use crate::service::ServiceError;

type Ring = ZSubscriber<RingChannelHandler<Sample>>;

/// The largest cloud the publisher sizes for up front (it grows beyond).
const MAX_POINTS: usize = 200_000;

/// `CLOCK_REALTIME` in ns.
fn realtime_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// A ROS stamp (wall ns) in monotonic time, never later than `now`;
/// `None` for an unset stamp (0).
fn stamp_to_monotonic(stamp_ns: i64, now_mono: u64, now_wall: i64) -> Option<u64> {
    if stamp_ns <= 0 {
        return None;
    }
    let age = now_wall.saturating_sub(stamp_ns).max(0) as u64;
    Some(now_mono.saturating_sub(age))
}

/// The gateway between `wake`s.
pub struct RosEnd {
    config: RosConfig,
    _tokens: Vec<LivelinessToken>,
    cloud_in: Ring,
    command_in: Option<Ring>,
    reference_out: ZPublisher<'static>,
    clouds: CloudPublisher,
    commands: Option<Publisher<OperatorCommand>>,
    references: Subscriber<VelocityReference>,
    gid: [u8; 16],
    seq: i64,
    points: Vec<Point>,
    pending: Vec<VelocityReference>,
    buf: Vec<u8>,
    clouds_in: u64,
    clouds_published: u64,
    cloud_refused: std::collections::BTreeMap<String, u64>,
    stamp_unset: u64,
    commands_in: u64,
    commands_refused: u64,
    references_out: u64,
}

impl RosEnd {
    /// Declares the ROS endpoints (with their liveliness tokens) on
    /// `session` and the local ports.
    pub fn open(
        ctx: &NodeContext,
        session: &zenoh::Session,
        config: &BridgeConfig,
    ) -> Result<Self, ServiceError> {
        let ros = config.ros.clone();
        let zerr = |what: &str| {
            let what = what.to_string();
            move |e: zenoh::Error| ServiceError::Zenoh(format!("{what}: {e}"))
        };
        let zid = session.zid().to_string();
        let d = ros.domain_id;
        let node = "sepf_bridge";
        let mut tokens = Vec::new();
        let mut token = |key: String| -> Result<(), ServiceError> {
            tokens.push(
                session
                    .liveliness()
                    .declare_token(key)
                    .wait()
                    .map_err(zerr("liveliness token"))?,
            );
            Ok(())
        };
        token(ros2::node_token(d, &zid, 0, node))?;
        token(ros2::endpoint_token(
            d,
            &zid,
            0,
            1,
            Entity::Subscription,
            node,
            &ros.cloud_topic,
            &ros2::POINT_CLOUD2,
            ros.distro,
            ros2::QOS_SENSOR_DATA,
        ))?;
        token(ros2::endpoint_token(
            d,
            &zid,
            0,
            2,
            Entity::Publisher,
            node,
            &ros.reference_topic,
            &ros2::TWIST_STAMPED,
            ros.distro,
            ros2::QOS_DEFAULT,
        ))?;
        if let Some(t) = &ros.command_topic {
            token(ros2::endpoint_token(
                d,
                &zid,
                0,
                3,
                Entity::Subscription,
                node,
                t,
                &ros2::TWIST_STAMPED,
                ros.distro,
                ros2::QOS_DEFAULT,
            ))?;
        }
        let cloud_key = ros2::data_key_any_hash(d, &ros.cloud_topic, &ros2::POINT_CLOUD2);
        let cloud_in = session
            .declare_subscriber(cloud_key.clone())
            .with(RingChannel::new(2))
            .wait()
            .map_err(zerr("cloud subscriber"))?;
        let command_in = match &ros.command_topic {
            Some(t) => Some(
                session
                    .declare_subscriber(ros2::data_key_any_hash(d, t, &ros2::TWIST_STAMPED))
                    .with(RingChannel::new(8))
                    .wait()
                    .map_err(zerr("command subscriber"))?,
            ),
            None => None,
        };
        let reference_key =
            ros2::data_key(d, &ros.reference_topic, &ros2::TWIST_STAMPED, ros.distro);
        let reference_out = session
            .declare_publisher(reference_key.clone())
            .wait()
            .map_err(zerr("reference publisher"))?;
        tracing::info!("ros2: {cloud_key} -> sensor/points; filter/reference -> {reference_key}");
        let mut gid = [0u8; 16];
        for (i, b) in zid.bytes().chain(*b"sepf_ref").take(16).enumerate() {
            gid[i] = b;
        }
        Ok(Self {
            config: ros.clone(),
            _tokens: tokens,
            cloud_in,
            command_in,
            reference_out,
            clouds: ctx.cloud_publisher(MAX_POINTS)?,
            commands: match ros.command_topic {
                Some(_) => Some(ctx.publisher::<OperatorCommand>()?),
                None => None,
            },
            references: ctx.subscriber::<VelocityReference>()?,
            gid,
            seq: 0,
            points: Vec::with_capacity(MAX_POINTS),
            pending: Vec::with_capacity(64),
            buf: Vec::with_capacity(256),
            clouds_in: 0,
            clouds_published: 0,
            cloud_refused: Default::default(),
            stamp_unset: 0,
            commands_in: 0,
            commands_refused: 0,
            references_out: 0,
        })
    }

    fn refuse_cloud(&mut self, why: String) {
        let n = self.cloud_refused.entry(why.clone()).or_insert(0);
        if *n == 0 {
            tracing::warn!(
                "ros2 {}: cloud refused: {why} (further ones counted)",
                self.config.cloud_topic
            );
        }
        *n += 1;
    }

    fn stamp(&mut self, header_ns: i64) -> u64 {
        let now = monotonic_ns();
        match self.config.stamps {
            RosStamps::Receipt => now,
            RosStamps::Header => {
                stamp_to_monotonic(header_ns, now, realtime_ns()).unwrap_or_else(|| {
                    self.stamp_unset += 1;
                    now
                })
            }
        }
    }

    /// Takes what arrived on each side and passes it on.
    pub fn poll(&mut self) {
        while let Ok(Some(s)) = self.cloud_in.try_recv() {
            self.clouds_in += 1;
            let payload = s.payload().to_bytes();
            let msg = match ros2::decode_point_cloud2(&payload) {
                Ok(m) => m,
                Err(e) => {
                    self.refuse_cloud(format!("CDR: {e}"));
                    continue;
                }
            };
            let in_body = msg.header.frame_id == self.config.body_frame;
            let mount = match (in_body, self.config.cloud_mount) {
                (true, _) => None,
                (false, Some(m)) => Some(m),
                (false, None) => {
                    self.refuse_cloud(format!(
                        "frame {:?} is not the body frame {:?} and no --ros-cloud-mount is given",
                        msg.header.frame_id, self.config.body_frame
                    ));
                    continue;
                }
            };
            let points = match pointcloud2_to_points(
                &self.config.cloud_topic,
                &msg.layout,
                msg.data,
                NonFinite::Drop,
            ) {
                Ok(p) => p,
                Err(e) => {
                    self.refuse_cloud(e.to_string());
                    continue;
                }
            };
            let stamp_ns = msg.header.stamp_ns;
            self.points.clear();
            self.points.extend(points.iter().map(|&p| {
                let q = mount.map_or(p, |m| m.apply(p));
                Point::new(q.x, q.y, q.z)
            }));
            let header = CloudHeader {
                seq: 0,
                stamp_taken_ns: self.stamp(stamp_ns),
                stamp_published_ns: 0,
                num_points: 0,
                sensor_id: self.config.sensor_id,
                frame: FRAME_BODY_FLU,
                flags: 0,
            };
            if self.clouds.publish_from_slice(header, &self.points).is_ok() {
                self.clouds_published += 1;
            }
        }
        let mut got = Vec::new();
        if let Some(sub) = &self.command_in {
            while let Ok(Some(s)) = sub.try_recv() {
                got.push(s);
            }
        }
        for s in got {
            self.commands_in += 1;
            let payload = s.payload().to_bytes();
            let Ok(t) = ros2::decode_twist_stamped(&payload) else {
                self.commands_refused += 1;
                continue;
            };
            let finite = t
                .linear
                .iter()
                .chain(t.angular.iter())
                .all(|v| v.is_finite());
            if !finite || t.header.frame_id != self.config.body_frame {
                self.commands_refused += 1;
                continue;
            }
            let stamp = self.stamp(t.header.stamp_ns);
            if let Some(p) = &self.commands {
                let _ = p.publish(OperatorCommand {
                    seq: 0,
                    stamp_taken_ns: stamp,
                    stamp_published_ns: 0,
                    v_in: t.linear.map(|v| v as f32),
                    yaw_rate: t.angular[2] as f32,
                    flags: COMMAND_FLAG_VALID,
                    _reserved: 0,
                });
            }
        }
        let (wall, mono) = (realtime_ns(), monotonic_ns());
        let mut pending = std::mem::take(&mut self.pending);
        pending.clear();
        let _ = self.references.for_each(|r| pending.push(r.msg));
        for r in pending.iter() {
            let age = mono.saturating_sub(r.stamp_taken_ns) as i64;
            let msg = TwistStampedMsg {
                header: Header {
                    stamp_ns: wall - age,
                    frame_id: &self.config.body_frame,
                },
                linear: r.v_ref.map(f64::from),
                angular: [0.0, 0.0, f64::from(r.yaw_rate)],
            };
            ros2::encode_twist_stamped(&msg, &mut self.buf);
            self.seq += 1;
            let att = ros2::attachment(self.seq, wall, &self.gid);
            if self
                .reference_out
                .put(self.buf.as_slice())
                .attachment(&att[..])
                .wait()
                .is_ok()
            {
                self.references_out += 1;
            }
        }
        self.pending = pending;
    }

    /// The stats.
    pub fn stats(&self) -> Value {
        json!({
            "clouds_in": self.clouds_in,
            "clouds_published": self.clouds_published,
            "clouds_refused": self.cloud_refused,
            "stamp_unset": self.stamp_unset,
            "commands_in": self.commands_in,
            "commands_refused": self.commands_refused,
            "references_out": self.references_out,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_ros_stamp_stays_late_and_a_future_one_is_capped() {
        let now_mono = 1_000_000_000_000;
        let now_wall = 1_700_000_000_000_000_000;
        // Taken 80 ms ago by the wall clock.
        assert_eq!(
            stamp_to_monotonic(now_wall - 80_000_000, now_mono, now_wall),
            Some(now_mono - 80_000_000)
        );
        // From the future (a clock ahead): at receipt, never later.
        assert_eq!(
            stamp_to_monotonic(now_wall + 5_000_000, now_mono, now_wall),
            Some(now_mono)
        );
        assert_eq!(stamp_to_monotonic(0, now_mono, now_wall), None);
    }
}
