#!/usr/bin/env python3
"""A ROS 2 lidar driver as rmw_zenoh puts it on the wire, without ROS 2.

Publishes sensor_msgs/msg/PointCloud2 (CDR from rosbags' serialiser) on
rmw_zenoh's key for /points, with the attachment and liveliness tokens a
real rmw_zenoh publisher declares, and reads the filter's reference back
as geometry_msgs/msg/TwistStamped from `sepf-bridge --role ros2`.

The "lidar" sees a wall ahead of the vehicle: NEAR m away for the first
--near-s seconds, then FAR m away. It writes what it saw to --out (JSON):
every reference with the phase it arrived in, and the liveliness tokens
present on the ROS domain.

    pip install eclipse-zenoh==1.10.2 rosbags==0.11.9
    python3 ros2_lidar_zenoh.py --connect tcp/127.0.0.1:7447 --out seen.json
"""

import argparse
import json
import struct
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

CLOUD_TYPE = "sensor_msgs::msg::dds_::PointCloud2_"
CLOUD_HASH = "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"
TWIST_TYPE = "geometry_msgs::msg::dds_::TwistStamped_"
TWIST_HASH = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"


def wall(x, half_width=2.0, half_height=1.5, step=0.1):
    """A flat wall of points x m ahead (body FLU), as float32 xyz."""
    ys = np.arange(-half_width, half_width + 1e-6, step, dtype=np.float32)
    zs = np.arange(-half_height, half_height + 1e-6, step, dtype=np.float32)
    yy, zz = np.meshgrid(ys, zs)
    xx = np.full_like(yy, x)
    return np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1).astype(np.float32)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--topic", default="/points")
    ap.add_argument("--reference-topic", default="/sepf/v_ref")
    ap.add_argument("--command-topic", default=None,
                    help="also play the pilot: TwistStamped forward at --command-vx on this topic")
    ap.add_argument("--command-vx", type=float, default=1.5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--near-s", type=float, default=5.0)
    ap.add_argument("--near", type=float, default=1.2)
    ap.add_argument("--far", type=float, default=15.0)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    ts = get_typestore(Stores.ROS2_HUMBLE)  # PointCloud2/TwistStamped: same in Jazzy
    PointCloud2 = ts.types["sensor_msgs/msg/PointCloud2"]
    PointField = ts.types["sensor_msgs/msg/PointField"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    TwistStamped = ts.types["geometry_msgs/msg/TwistStamped"]
    Twist = ts.types["geometry_msgs/msg/Twist"]
    Vector3 = ts.types["geometry_msgs/msg/Vector3"]

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    zid = str(session.zid())
    d = args.domain
    topic = args.topic.strip("/")
    mangled = "%" + topic.replace("/", "%")
    node = "fake_lidar"
    tokens = [
        session.liveliness().declare_token(f"@ros2_lv/{d}/{zid}/0/0/NN/%/%/{node}"),
        session.liveliness().declare_token(
            f"@ros2_lv/{d}/{zid}/0/1/MP/%/%/{node}/{mangled}/{CLOUD_TYPE}/{CLOUD_HASH}/2::,5:,:,:,,"
        ),
    ]
    pub = session.declare_publisher(f"{d}/{topic}/{CLOUD_TYPE}/{CLOUD_HASH}")
    gid = (zid.encode() + b"0" * 16)[:16]
    cmd_pub = None
    if args.command_topic:
        ct = args.command_topic.strip("/")
        tokens.append(session.liveliness().declare_token(
            f"@ros2_lv/{d}/{zid}/0/2/MP/%/%/{node}/%{ct.replace('/', '%')}/{TWIST_TYPE}/{TWIST_HASH}/::,10:,:,:,,"
        ))
        cmd_pub = session.declare_publisher(f"{d}/{ct}/{TWIST_TYPE}/{TWIST_HASH}")

    seen = []
    lock = threading.Lock()
    phase = {"now": "near"}

    def on_reference(sample):
        msg = ts.deserialize_cdr(bytes(sample.payload.to_bytes()), "geometry_msgs/msg/TwistStamped")
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        with lock:
            seen.append({
                "phase": phase["now"],
                "t": time.monotonic(),
                "vx": msg.twist.linear.x,
                "vy": msg.twist.linear.y,
                "frame_id": msg.header.frame_id,
                "stamp_ns": msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                "received_wall_ns": time.time_ns(),
                "attachment_len": len(att),
                "attachment_gid_len_byte": att[16] if len(att) > 16 else None,
                "key": str(sample.key_expr),
            })

    ref_topic = args.reference_topic.strip("/")
    sub = session.declare_subscriber(f"{d}/{ref_topic}/{TWIST_TYPE}/*", on_reference)

    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate("xyz")]
    start = time.monotonic()
    seq = 0
    while time.monotonic() - start < args.duration:
        t = time.monotonic() - start
        near = t < args.near_s
        phase["now"] = "near" if near else "far"
        pts = wall(args.near if near else args.far)
        now = time.time_ns()
        msg = PointCloud2(
            header=Header(stamp=Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000),
                          frame_id="base_link"),
            height=1, width=len(pts), fields=fields, is_bigendian=False, point_step=12,
            row_step=12 * len(pts), data=np.frombuffer(pts.tobytes(), dtype=np.uint8),
            is_dense=True)
        seq += 1
        pub.put(bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2")),
                attachment=struct.pack("<qq", seq, now) + b"\x10" + gid)
        if cmd_pub is not None:
            # Two commands per cloud: the pilot's stream is the deadman.
            for _ in range(2):
                now = time.time_ns()
                cmd = TwistStamped(
                    header=Header(stamp=Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000),
                                  frame_id="base_link"),
                    twist=Twist(linear=Vector3(x=args.command_vx, y=0.0, z=0.0),
                                angular=Vector3(x=0.0, y=0.0, z=0.0)))
                cmd_pub.put(bytes(ts.serialize_cdr(cmd, "geometry_msgs/msg/TwistStamped")),
                            attachment=struct.pack("<qq", seq, now) + b"\x10" + gid)
                time.sleep(0.5 / args.rate_hz)
        else:
            time.sleep(1.0 / args.rate_hz)

    present = [str(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{d}/**") if r.ok]
    sub.undeclare()
    for tok in tokens:
        tok.undeclare()
    session.close()
    with lock:
        json.dump({"references": seen, "tokens": present, "clouds_sent": seq}, open(args.out, "w"))


if __name__ == "__main__":
    main()
