"""`slam import`: a ROS bag (rosbag2 with sqlite3 or MCAP storage, or ROS 1) -> an asv-slam
recording, through the same topic map and conversions as the daemon's ROS 2 inputs
(`[ros2]`, transport.ros2), so that `slam replay` runs on a bag. Each message's receive time is
the bag's own (when the recorder took it); its capture time, as always, its header stamp."""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

from rosbags.highlevel import AnyReader

from slam.errors import SlamError
from transport.ros2.messages import convert, input_kinds, type_of, typestore
from transport.service.config import ServiceConfig
from transport.wire.recording import RecordingWriter
from transport.wire.schema import SchemaError

log = logging.getLogger(__name__)


def import_bag(bag: Path, out: Path, config: ServiceConfig) -> dict:
    """Write the mapped topics of `bag` as the recording `out`; returns counts per topic and
    what was skipped (type mismatches, messages the schema refuses)."""
    topics = input_kinds(config)
    if not topics:
        raise SlamError("no topics to import: the config's [ros2] topics and detections map none")
    counts: Counter = Counter()
    try:
        reader = AnyReader([Path(bag)], default_typestore=typestore())
        reader.open()
    except Exception as error:  # rosbags' own errors for a missing or unreadable bag
        raise SlamError(f"{bag}: not a readable ROS bag: {error}") from None
    try:
        connections = [c for c in reader.connections if c.topic in topics]
        _check_types(connections, topics)
        with RecordingWriter(out, config.vessel.name) as writer:
            for connection, timestamp, raw in reader.messages(connections=connections):
                ros = reader.deserialize(raw, connection.msgtype)
                try:
                    messages = convert(ros, topics[connection.topic], config.ros2.frames)
                except SchemaError as error:
                    counts[f"refused:{connection.topic}"] += 1
                    log.warning("%s at %d ns refused: %s", connection.topic, timestamp, error)
                    continue
                for message in messages:
                    writer.write(message, received=timestamp * 1e-9)
                counts[connection.topic] += 1
    finally:
        reader.close()
    missing = sorted(set(topics) - {c.topic for c in connections})
    return {"messages": dict(counts), "topics_missing": missing}


def _check_types(connections, topics: dict[str, str]) -> None:
    for connection in connections:
        expected = type_of(topics[connection.topic])
        if connection.msgtype != expected:
            raise SlamError(f"{connection.topic} is {connection.msgtype}, not {expected}")
