"""rosbag2 bags in MCAP storage, written and read with the `rosbags` library
(no ROS needed; record_node.py is the ROS recorder, executable `record`).

The recorder hands over each message's CDR bytes as rclpy received them, so a
message is stored byte for byte as it was published, never re-serialized.
Message definitions and type hashes come from rosbags' ROS 2 Jazzy type store
(Humble where the installed rosbags has no Jazzy store); `ros2 bag info`,
`ros2 bag play` and Foxglove read the result.
"""
from __future__ import annotations

from pathlib import Path

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

BAG_VERSION = 8  # rosbag2's format of ROS 2 Iron, which Jazzy's rosbag2 reads too
DEFAULT_TOPICS = ('joint_states', 'reaction_wrench', '/diagnostics', '/clock')
NO_TIME = QosTime(0, 0)  # "default" deadline, lifespan and lease duration


def typestore():
    store = getattr(Stores, 'ROS2_JAZZY', None) or Stores.ROS2_HUMBLE
    return get_typestore(store)


def qos(reliable: bool, transient_local: bool, depth: int = 10) -> Qos:
    """An offered QoS profile as rosbag2 stores it (ros2 bag play offers it again)."""
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               NO_TIME, NO_TIME, QosLiveliness.AUTOMATIC, NO_TIME, False)


class BagWriter:
    """One bag: open at construction, topics added as they are found. close()
    writes the MCAP summary and metadata.yaml, without which ros2 bag cannot
    open the bag, so it must run on every way out."""

    def __init__(self, path: Path | str):
        self.types = typestore()
        self.writer = Writer(Path(path), version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections = {}  # topic -> rosbags Connection
        self.counts: dict[str, int] = {}
        self.closed = False

    def knows(self, msgtype: str) -> bool:
        """Whether the type store can describe `msgtype` ('pkg/msg/Name')."""
        return msgtype in self.types.types

    def add_topic(self, topic: str, msgtype: str, offered_qos: list[Qos]) -> None:
        self.connections[topic] = self.writer.add_connection(
            topic, msgtype, typestore=self.types, offered_qos_profiles=offered_qos)
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, cdr: bytes) -> None:
        self.writer.write(self.connections[topic], timestamp_ns, cdr)
        self.counts[topic] += 1

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.writer.close()


def read_bag(path: Path | str, topics=None):
    """(topic, msgtype, bag timestamp ns, deserialized message) of every message
    in the bag, in bag order; only those of `topics` if given."""
    types = typestore()
    with Reader(Path(path)) as reader:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        if not connections:
            return  # (an empty list would make rosbags yield every topic)
        for connection, timestamp, raw in reader.messages(connections=connections):
            yield (connection.topic, connection.msgtype, timestamp,
                   types.deserialize_cdr(raw, connection.msgtype))
