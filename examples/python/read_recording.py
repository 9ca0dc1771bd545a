"""Reads a sepf flight recording (MCAP, written by sepf-recorder) with the
`mcap` library from PyPI (pip install mcap), without any sepf code: counts
the messages per topic, and decodes clouds from their contract bytes
(sepf.CloudHeader.v1, 40 bytes, then num_points x sepf.Point.v1: f32 x, y,
z; crates/msgs/CONTRACT.md).

    python read_recording.py FLIGHT.mcap [--cloud-seq N]

Prints one JSON object: {"complete", "counts": {topic: n}, "schemas":
{topic: name}, "cloud": {"seq", "num_points", "points"}} where "cloud" is
the cloud of seq N (or the first one) with all of its points.

A recording whose recorder was killed has no summary at its end: the
seeking reader cannot start, so it is read from the start with the
non-seeking reader, up to its last complete chunk ("complete": false).
"""

import json
import struct
import sys

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader

CLOUD_HEADER = struct.Struct("<QQQIIII")  # seq, taken, published, num_points, sensor, frame, flags


def messages(path):
    """(complete, iterator of (schema, channel, message)) for the file at `path`."""
    stream = open(path, "rb")
    try:
        reader = SeekingReader(stream)
        reader.get_summary()
        return True, reader.iter_messages(log_time_order=False)
    except McapError:
        stream.seek(0)

    def linear():
        try:
            # In file order: log_time order would read the whole file first,
            # and the cut at its end would then lose every message.
            yield from NonSeekingReader(stream).iter_messages(log_time_order=False)
        except (McapError, EOFError, OverflowError, ValueError, struct.error):
            # The cut after the last complete chunk. A recorder killed while
            # writing a chunk leaves its header with any length in it: the
            # reader then fails in the read itself (OverflowError from a
            # length beyond the file, a short read), not with McapError.
            return

    return False, linear()


def decode_cloud(data):
    seq, _taken, _published, num_points, _sensor, frame, _flags = CLOUD_HEADER.unpack_from(data)
    body = data[CLOUD_HEADER.size:]
    assert len(body) == 12 * num_points, (len(body), num_points)
    points = [list(p) for p in struct.iter_unpack("<fff", body)]
    return {"seq": seq, "num_points": num_points, "frame": frame, "points": points}


def main():
    path = sys.argv[1]
    want_seq = int(sys.argv[sys.argv.index("--cloud-seq") + 1]) if "--cloud-seq" in sys.argv else None
    complete, stream = messages(path)
    counts, schemas, cloud = {}, {}, None
    for schema, channel, message in stream:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        schemas[channel.topic] = schema.name if schema else ""
        if channel.topic == "sensor/points":
            seq = CLOUD_HEADER.unpack_from(message.data)[0]
            if cloud is None and (want_seq is None or seq == want_seq):
                cloud = decode_cloud(message.data)
    print(json.dumps({"complete": complete, "counts": counts, "schemas": schemas, "cloud": cloud}))


if __name__ == "__main__":
    main()
