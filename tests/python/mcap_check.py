"""Reads reckon's MCAP files with an independent reader (PyPI mcap + mcap-ros2-support),
decodes every message with its ros2msg schema and reports counts, sequence gaps and samples.

Usage: mcap_check.py FILE... ; prints one JSON object; exits non-zero if a file does not open.
"""
import json
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

# The fields every reckon.DataLoss record has, by its JSON Schema.
LOSS_FIELDS = {"topic", "publisher", "first_missing", "last_missing", "count"}


class JsonDecoderFactory(McapDecoderFactory):
    """The logger's loss records are JSON messages with a jsonschema schema."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "json" or schema is None or schema.encoding != "jsonschema":
            return None
        required = set(json.loads(schema.data)["required"])
        assert required == LOSS_FIELDS, f"the {schema.name} schema requires {required}"
        return json.loads

counts = {}
decoded_ok = {}
last_sequence = {}
gaps = {}
setpoints = []
poses_in_frame = 0
logs = []
losses = []
files = []
for path in sorted(sys.argv[1:]):
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        files.append({"path": path, "messages": summary.statistics.message_count if summary and summary.statistics else None})
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            decoded_ok[topic] = decoded_ok.get(topic, 0) + 1
            header = getattr(decoded, "header", None)
            if header is not None and schema.name.startswith("reckon_msgs/"):
                # Each publisher of a topic has its own channel (named in its metadata) and
                # its own sequence numbers.
                key = (topic, channel.metadata.get("publisher", ""))
                previous = last_sequence.get(key)
                if previous is not None and header.sequence > previous + 1:
                    gaps.setdefault(topic, []).append([previous, header.sequence])
                last_sequence[key] = header.sequence
            if topic == "/control/setpoint":
                setpoints.append({"sequence": decoded.header.sequence, "yaw_rad": decoded.yaw_rad,
                                  "speed_mm_s": decoded.speed_mm_s, "deadline_ns": decoded.deadline_ns,
                                  "mode": decoded.mode})
            if schema.name == "foxglove_msgs/msg/PoseInFrame":
                assert decoded.frame_id == "odom"
                poses_in_frame += 1
            if schema.name == "foxglove_msgs/msg/Log":
                logs.append(decoded.message)
            if schema.name == "reckon.DataLoss":
                assert set(decoded) == LOSS_FIELDS, decoded
                assert decoded["count"] == decoded["last_missing"] - decoded["first_missing"] + 1
                assert len(decoded["publisher"]) == 16 and int(decoded["publisher"], 16) >= 0
                losses.append(decoded)

print(json.dumps({"files": files, "counts": counts, "decoded": decoded_ok, "gaps": gaps,
                  "setpoints": setpoints, "poses_in_frame": poses_in_frame, "logs": logs[-20:],
                  "losses": losses}))
