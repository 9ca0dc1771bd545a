"""The sepf topic contract (crates/msgs/CONTRACT.md) for the ``iceoryx2`` wheel.

ctypes mirrors of the payloads, with the type names iceoryx2 compares, and
helpers that open the services with exactly the contract's QoS (the first
creator of a service fixes its settings; every opener is checked against
them, so a peer that sets different values is refused).

Written against ``iceoryx2==0.10.0`` from PyPI. Quirks of that wheel that
matter here:

* A slice sample's ``payload()`` is an ``iceoryx2.Slice`` whose ``len()``
  counts **bytes**, not elements, on loaned samples as well as on received
  ones. Never bound a loop by it: use the element count you loaned (publish)
  or ``CloudHeader.num_points`` (receive).
* Ports are released by their ``delete()`` methods; relying on interpreter
  shutdown can leave the domain's files in ``/dev/shm``. :func:`close` deletes
  in the right order.
* ``Node.wait()`` raises ``iceoryx2.NodeWaitFailure`` on SIGINT/SIGTERM: the
  normal way for a publisher loop to end cleanly.
"""

import ctypes

import iceoryx2 as iox2

EVENT_ID_SAMPLE = 0
EVENT_ID_NOTIFIER_DEAD = 1
FRAME_BODY_FLU = 0
COMMAND_FLAG_VALID = 1
NO_SEQ = 2**64 - 1


class Point(ctypes.Structure):
    """``sepf.Point.v1``: one point, body FLU (x forward, y left, z up), m."""

    _fields_ = [("x", ctypes.c_float), ("y", ctypes.c_float), ("z", ctypes.c_float)]

    @staticmethod
    def type_name() -> str:
        return "sepf.Point.v1"


class CloudHeader(ctypes.Structure):
    """``sepf.CloudHeader.v1``: user header of ``sensor/points``."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_taken_ns", ctypes.c_uint64),  # CLOCK_MONOTONIC, time.monotonic_ns()
        ("stamp_published_ns", ctypes.c_uint64),
        ("num_points", ctypes.c_uint32),  # element count of the slice
        ("sensor_id", ctypes.c_uint32),
        ("frame", ctypes.c_uint32),  # FRAME_BODY_FLU
        ("flags", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "sepf.CloudHeader.v1"


class OperatorCommand(ctypes.Structure):
    """``sepf.OperatorCommand.v1``: velocity command, body FLU, m/s."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_taken_ns", ctypes.c_uint64),
        ("stamp_published_ns", ctypes.c_uint64),
        ("v_in", ctypes.c_float * 3),
        ("yaw_rate", ctypes.c_float),
        ("flags", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "sepf.OperatorCommand.v1"


class VehicleState(ctypes.Structure):
    """``sepf.VehicleState.v1``: pose (world ENU) and body velocity."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_taken_ns", ctypes.c_uint64),
        ("stamp_published_ns", ctypes.c_uint64),
        ("position", ctypes.c_double * 3),
        ("orientation", ctypes.c_float * 4),  # x, y, z, w; body -> world
        ("velocity_body", ctypes.c_float * 3),
        ("yaw_rate", ctypes.c_float),
        ("clearance_m", ctypes.c_float),
        ("flags", ctypes.c_uint32),
        ("reference_seq", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "sepf.VehicleState.v1"


class VelocityReference(ctypes.Structure):
    """``sepf.VelocityReference.v1``: the filter's output."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_taken_ns", ctypes.c_uint64),
        ("stamp_published_ns", ctypes.c_uint64),
        ("cloud_seq", ctypes.c_uint64),
        ("cloud_stamp_taken_ns", ctypes.c_uint64),
        ("cloud_stamp_published_ns", ctypes.c_uint64),
        ("cloud_received_ns", ctypes.c_uint64),
        ("command_seq", ctypes.c_uint64),
        ("state_seq", ctypes.c_uint64),
        ("v_ref", ctypes.c_float * 3),
        ("v_ca", ctypes.c_float * 3),
        ("v_in", ctypes.c_float * 3),
        ("yaw_rate", ctypes.c_float),
        ("compute_ns", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("points_used", ctypes.c_uint32),
        ("points_skipped", ctypes.c_uint32),
        ("skipped_nonfinite", ctypes.c_uint32),
        ("skipped_far", ctypes.c_uint32),
        ("skipped_origin", ctypes.c_uint32),
        ("points_active", ctypes.c_uint32),
        ("points_truncated", ctypes.c_uint32),
        ("nearest_distance_m", ctypes.c_float),
        ("limiting_direction", ctypes.c_float * 3),
        ("limiting_strength", ctypes.c_float),
        ("d_min_m", ctypes.c_float),
        ("limiting_sepf", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "sepf.VelocityReference.v1"


# Layouts must match the contract byte for byte (size, alignment, offsets).
assert ctypes.sizeof(Point) == 12 and ctypes.alignment(Point) == 4
assert ctypes.sizeof(CloudHeader) == 40 and ctypes.alignment(CloudHeader) == 8
assert CloudHeader.num_points.offset == 24 and CloudHeader.flags.offset == 36
assert ctypes.sizeof(OperatorCommand) == 48 and OperatorCommand.flags.offset == 40
assert ctypes.sizeof(VehicleState) == 96 and VehicleState.reference_seq.offset == 88
assert ctypes.sizeof(VelocityReference) == 184 and VelocityReference.status.offset == 116
assert VelocityReference.v_ref.offset == 72 and VelocityReference.limiting_sepf.offset == 176

# QoS per service (CONTRACT.md "QoS"): safe overflow, subscriber buffer,
# history, subscriber max borrowed, max publishers, max subscribers, max nodes,
# publisher max loaned samples.
QOS = {
    "sensor/points": (True, 1, 0, 2, 8, 3, 12, 1),
    "operator/command": (True, 8, 0, 2, 2, 4, 8, 2),
    "vehicle/state": (True, 8, 1, 2, 2, 4, 8, 2),
    "filter/reference": (True, 8, 0, 2, 2, 4, 8, 2),
    "stack/health": (True, 64, 0, 2, 24, 4, 32, 2),
}
PAYLOAD = {
    "operator/command": OperatorCommand,
    "vehicle/state": VehicleState,
    "filter/reference": VelocityReference,
}


def prefix_for(domain: str) -> str:
    """The iceoryx2 prefix of a sepf domain: the domain and a dot."""
    if not domain or len(domain) > 64 or not all(c.isalnum() or c in "_-" for c in domain):
        raise ValueError(f"invalid domain {domain!r}: 1-64 of [A-Za-z0-9_-]")
    return domain + "."


def create_node(domain: str, name: str):
    """An iceoryx2 IPC node under the domain's prefix."""
    config = iox2.config.global_config()
    config.global_cfg.prefix = iox2.FileName.new(prefix_for(domain))
    return iox2.NodeBuilder.new().name(iox2.NodeName.new(name)).config(config).create(iox2.ServiceType.Ipc)


def _with_qos(builder, service: str):
    overflow, buffer, history, borrowed, pubs, subs, nodes, _ = QOS[service]
    return (
        builder.enable_safe_overflow(overflow)
        .subscriber_max_buffer_size(buffer)
        .history_size(history)
        .subscriber_max_borrowed_samples(borrowed)
        .max_publishers(pubs)
        .max_subscribers(subs)
        .max_nodes(nodes)
    )


def open_event(node, service: str):
    """The twin event service ``<service>/event`` with the contract's QoS."""
    _, _, _, _, pubs, subs, nodes, _ = QOS[service]
    return (
        node.service_builder(iox2.ServiceName.new(service + "/event"))
        .event()
        .max_notifiers(pubs)
        .max_listeners(subs)
        .max_nodes(nodes)
        .event_id_max_value(15)
        .notifier_dead_event(iox2.EventId.new(EVENT_ID_NOTIFIER_DEAD))
        .open_or_create()
    )


def open_cloud_service(node):
    """``sensor/points``: a slice of Point with a CloudHeader user header."""
    builder = (
        node.service_builder(iox2.ServiceName.new("sensor/points"))
        .publish_subscribe(iox2.Slice[Point])
        .user_header(CloudHeader)
    )
    return _with_qos(builder, "sensor/points").open_or_create()


def open_service(node, service: str):
    """One of the fixed-size topics (no user header)."""
    builder = node.service_builder(iox2.ServiceName.new(service)).publish_subscribe(PAYLOAD[service])
    return _with_qos(builder, service).open_or_create()


def publisher_for(service_factory, service: str, max_slice_len: int = 0):
    builder = service_factory.publisher_builder().max_loaned_samples(QOS[service][7])
    if max_slice_len:
        builder = builder.initial_max_slice_len(max_slice_len).allocation_strategy(
            iox2.AllocationStrategy.PowerOfTwo
        )
    return builder.create()


def notifier_for(event_factory):
    return event_factory.notifier_builder().default_event_id(iox2.EventId.new(EVENT_ID_SAMPLE)).create()


def close(*ports):
    """Deletes iceoryx2 ports (publishers, notifiers, subscribers,
    listeners) in the order given. Services and the node have no
    ``delete()`` in the 0.10 wheel: drop the last reference to them
    afterwards (``del``), services before the node."""
    for port in ports:
        if port is not None:
            port.delete()
