"""Reads the Foxglove channels of a sepf flight recording with outside
libraries only: `mcap` for the file, `mcap-protobuf-support` (Google's
protobuf runtime, with the schemas the file carries) for the Foxglove
messages, `json` for the JSON channels. No sepf code and no generated
classes: everything is decoded from the schemas in the file.

    pip install mcap mcap-protobuf-support
    python read_foxglove.py FLIGHT.mcap

Prints one JSON object:
  "channels": {topic: {"count", "schema", "schema_encoding", "message_encoding"}}
  "cloud":    the first /sepf/cloud/0 message: frame_id, stride, fields,
              its points (decoded from `data` by the message's own fields),
              and the seq of the sensor/points message at the same log time
  "tf":       the first /tf transform (parent, child, translation, rotation)
  "reference": the first /sepf/reference message (JSON)
  "vehicle":  the first /sepf/vehicle message (JSON)
  "velocities": arrows and texts of the first /sepf/velocities scene entity
  "logs":     every /sepf/log line as [level, name, message]
  "world":    the /sepf/world scene (a recorded scenario's obstacles):
              frame_id, meshes, triangles
"""

import json
import struct
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

CLOUD_SEQ = struct.Struct("<Q")
FLOAT32 = 7  # foxglove.PackedElementField.NumericType.FLOAT32


def points_of(cloud):
    offsets = {f.name: f.offset for f in cloud.fields if f.type == FLOAT32}
    data = bytes(cloud.data)
    out = []
    for base in range(0, len(data) - cloud.point_stride + 1, cloud.point_stride):
        out.append([struct.unpack_from("<f", data, base + offsets[a])[0] for a in "xyz"])
    return out


def main():
    path = sys.argv[1]
    channels, first = {}, {}
    logs = []
    cloud_seq_at = {}
    decoders = DecoderFactory()
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[decoders])
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            entry = channels.setdefault(channel.topic, {
                "count": 0,
                "schema": schema.name if schema else "",
                "schema_encoding": schema.encoding if schema else "",
                "message_encoding": channel.message_encoding,
            })
            entry["count"] += 1
            topic = channel.topic
            if topic == "sensor/points":
                cloud_seq_at.setdefault(message.log_time, CLOUD_SEQ.unpack_from(message.data)[0])
            if channel.message_encoding == "protobuf":
                decoded = decoders.decoder_for("protobuf", schema)(message.data)
                if topic == "/sepf/log":
                    logs.append([decoded.level, decoded.name, decoded.message])
                elif topic not in first:
                    first[topic] = (message.log_time, decoded)
            elif channel.message_encoding == "json" and topic not in first:
                first[topic] = (message.log_time, json.loads(message.data))

    result = {"channels": channels, "logs": logs}
    if "/sepf/cloud/0" in first:
        log_time, cloud = first["/sepf/cloud/0"]
        result["cloud"] = {
            "frame_id": cloud.frame_id,
            "point_stride": cloud.point_stride,
            "fields": [[f.name, f.offset, f.type] for f in cloud.fields],
            "stamp": [cloud.timestamp.seconds, cloud.timestamp.nanos],
            "points": points_of(cloud),
            "contract_seq": cloud_seq_at.get(log_time),
        }
    if "/tf" in first:
        t = first["/tf"][1].transforms[0]
        result["tf"] = {
            "parent": t.parent_frame_id,
            "child": t.child_frame_id,
            "translation": [t.translation.x, t.translation.y, t.translation.z],
            "rotation": [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w],
        }
    if "/sepf/reference" in first:
        result["reference"] = first["/sepf/reference"][1]
    if "/sepf/vehicle" in first:
        result["vehicle"] = first["/sepf/vehicle"][1]
    if "/sepf/velocities" in first:
        entity = first["/sepf/velocities"][1].entities[0]
        result["velocities"] = {
            "frame_id": entity.frame_id,
            "arrows": len(entity.arrows),
            "texts": [t.text for t in entity.texts],
        }
    if "/sepf/world" in first:
        entity = first["/sepf/world"][1].entities[0]
        result["world"] = {
            "frame_id": entity.frame_id,
            "meshes": len(entity.triangles),
            "triangles": sum(len(t.indices) // 3 for t in entity.triangles),
        }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
