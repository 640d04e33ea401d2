"""ROS 2 messages into one MCAP file (profile ros2, ros2msg schemas, CDR): ROS 2's bag format, Foxglove's.

Written with mcap-ros2-support's Writer (the MCAP authors' ROS 2 serialiser: one .mcap file, no bag
directory), compressed with zstd. The schemas are the ROS 2 interfaces' own definitions as rosbags ships
them (its Humble type store, concatenated with their dependencies as rosbag2 stores them), and ros2
can_msgs' Frame, which no type store holds. The file is written beside its destination and renamed into
place once complete: an export that fails leaves no half-written file.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path

from station.ros2_topics import Message

CAN_FRAME = "can_msgs/msg/Frame"
CAN_FRAME_MSG = """\
std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
"""
"""ros2 can_msgs/msg/Frame (ros-industrial/ros_canopen, can_msgs/msg/Frame.msg), without its comments."""


def message_definitions(types: Iterable[str]) -> dict[str, str]:
    """Each ROS 2 type's full message definition (rosbag2's concatenated .msg text)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSG, CAN_FRAME))
    return {name: store.generate_msgdef(name, ros_version=2)[0] for name in set(types)}


def write_mcap(path: Path, messages: Iterable[Message], types: dict[str, str],
               metadata: dict[str, str], progress: Callable[[int], None] | None = None) -> dict[str, int]:
    """Write the messages (in time order) on their topics, of `types` (topic -> ROS 2 type); how many went
    to each topic. `progress` is called with each message's time (ns)."""
    from mcap.records import Schema
    from mcap_ros2.writer import Writer

    definitions = message_definitions(types.values())
    counts: dict[str, int] = {}
    partial = path.with_name(f".{path.name}.part")
    try:
        with partial.open("wb") as out:
            writer = Writer(out)
            schemas: dict[str, Schema] = {}  # registered with a topic's first message: no unused schemas
            writer.add_metadata("vtrack", metadata)
            for t_ns, topic, message in messages:
                name = types[topic]
                if name not in schemas:
                    schemas[name] = writer.register_msgdef(name, definitions[name])
                writer.write_message(topic, schemas[name], message, log_time=t_ns, publish_time=t_ns,
                                     sequence=counts.get(topic, 0))
                counts[topic] = counts.get(topic, 0) + 1
                if progress is not None:
                    progress(t_ns)
            writer.finish()
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return counts
