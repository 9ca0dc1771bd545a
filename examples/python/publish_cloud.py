#!/usr/bin/env python3
"""Publishes point clouds on ``sensor/points`` of a sepf stack.

A stand-in for a real sensor driver, in the exact layout of
crates/msgs/CONTRACT.md: a slice of ``sepf.Point.v1`` (body FLU, m) with a
``sepf.CloudHeader.v1`` user header, the contract's QoS, and a notification
on ``sensor/points/event`` (event id 0) after every send so the filter wakes.

The cloud is a wall facing the vehicle ``--wall-x`` metres ahead (a grid of
``--grid`` × ``--grid`` points over ``--wall-half-width`` metres), which is
what a forward lidar sees of a flat obstacle; replace :func:`make_cloud` with
your driver's read.

Runs until SIGINT/SIGTERM (exit 0), or for ``--duration-s`` seconds.

    python3 publish_cloud.py --domain sepf_demo --rate-hz 20 --wall-x 2.0
"""

import argparse
import ctypes
import os
import sys
import time

import iceoryx2 as iox2

import sepf_contract as sc


def make_cloud(wall_x: float, half_width: float, grid: int):
    """A wall x = wall_x (body FLU), grid × grid points over ±half_width
    in y and z. Returns a ctypes array of Point."""
    n = grid * grid
    points = (sc.Point * n)()
    step = 2.0 * half_width / max(grid - 1, 1)
    for i in range(grid):
        for j in range(grid):
            points[i * grid + j] = sc.Point(wall_x, -half_width + i * step, -half_width + j * step)
    return points


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default=os.environ.get("SEPF_DOMAIN"), help="sepf domain [env SEPF_DOMAIN]")
    ap.add_argument("--id", default=os.environ.get("SEPF_PROCESS_ID", "py-sensor"), help="iceoryx2 node name")
    ap.add_argument("--rate-hz", type=float, default=20.0)
    ap.add_argument("--wall-x", type=float, default=2.0, help="wall distance ahead, m (body x)")
    ap.add_argument("--wall-half-width", type=float, default=2.0, help="m")
    ap.add_argument("--grid", type=int, default=41, help="points per side")
    ap.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: run until a signal)")
    ap.add_argument("--sensor-id", type=int, default=0)
    args = ap.parse_args()
    if not args.domain:
        print("publish_cloud.py: --domain not given and SEPF_DOMAIN not set", file=sys.stderr)
        return 2
    if not (0.0 < args.rate_hz <= 1000.0) or args.grid < 1:
        print("publish_cloud.py: --rate-hz must be in (0, 1000], --grid >= 1", file=sys.stderr)
        return 2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    cloud = make_cloud(args.wall_x, args.wall_half_width, args.grid)
    n = len(cloud)  # ctypes array: len() is the element count here
    cloud_bytes = ctypes.sizeof(cloud)

    node = sc.create_node(args.domain, args.id)
    service = sc.open_cloud_service(node)
    event = sc.open_event(node, "sensor/points")
    # Sized once for the largest cloud this process sends: no reallocation.
    publisher = sc.publisher_for(service, "sensor/points", max_slice_len=n)
    notifier = sc.notifier_for(event)

    period = iox2.Duration.from_secs_f64(1.0 / args.rate_hz)
    end = time.monotonic() + args.duration_s if args.duration_s > 0 else None
    seq = 0
    print(
        f"publish_cloud.py: domain {args.domain} (prefix {sc.prefix_for(args.domain)!r}), "
        f"{n} points, wall at x = {args.wall_x} m, {args.rate_hz} Hz",
        file=sys.stderr,
        flush=True,
    )
    try:
        while end is None or time.monotonic() < end:
            taken_ns = time.monotonic_ns()
            sample = publisher.loan_slice_uninit(n)
            # The loaned Slice's len() counts bytes, not points: copy the
            # whole array at once instead of indexing up to len().
            ctypes.memmove(sample.payload_ptr, ctypes.addressof(cloud), cloud_bytes)
            header = sample.user_header().contents
            header.seq = seq
            header.stamp_taken_ns = taken_ns
            header.num_points = n
            header.sensor_id = args.sensor_id
            header.frame = sc.FRAME_BODY_FLU
            header.flags = 0
            header.stamp_published_ns = time.monotonic_ns()
            sample.assume_init().send()
            notifier.notify_with_custom_event_id(iox2.EventId.new(sc.EVENT_ID_SAMPLE))
            seq += 1
            node.wait(period)  # raises NodeWaitFailure on SIGINT/SIGTERM
    except iox2.NodeWaitFailure:
        pass
    finally:
        sc.close(notifier, publisher)
        del event, service, node
    print(f"publish_cloud.py: stopped after {seq} clouds", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
