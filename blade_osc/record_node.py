"""blade_record: records topics into a rosbag2 bag in MCAP storage (executable
`record`), as `ros2 bag record -o` does, with the `rosbags` library.

    record -o run1                           # joint_states, reaction_wrench, /diagnostics, /clock
    record -o run2 joint_states brake_torque --ros-args -r __ns:=/rig1

Relative topic names resolve in the node's namespace, as for the other nodes.
A topic is subscribed once it has a publisher (checked every 0.1 s, so the
recorder may start before the rig): with the publishers' reliability and
durability, and a deep history (10000) so that a slow moment loses nothing.
Each message is written as the CDR bytes rclpy received (raw subscription),
stamped with the node's clock at receipt (system time; sim time with
--ros-args -p use_sim_time:=true), as ros2 bag does; the messages' own header
stamps are sim time. Ctrl-C or SIGTERM stops it: what has already arrived is
written, then the bag is closed (MCAP summary and metadata.yaml), exit 0.
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from pathlib import Path

from .dds import use_loopback_profile

use_loopback_profile()  # the hard rule: DDS on loopback before rclpy is even imported

import rclpy  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation  # noqa: E402
import rclpy.task  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from rclpy.utilities import remove_ros_args  # noqa: E402

from .node_runtime import make_executor  # noqa: E402
try:
    from .record import DEFAULT_TOPICS, BagWriter, qos  # noqa: E402
except ImportError as error:
    # rosbags has no rosdep key, so a ROS install from package.xml alone may lack it.
    if (error.name or '').split('.')[0] != 'rosbags':
        raise
    print(f'record: needs the rosbags library ({error}): pip install --upgrade rosbags',
          file=sys.stderr)
    raise SystemExit(2) from None

DISCOVERY_PERIOD = 0.1  # s (steady): how often to look for the topics not yet subscribed
HISTORY_DEPTH = 10000  # messages the reader queues while this process is busy (~10 s at 1 kHz)


def recording_qos(profiles) -> tuple[QoSProfile, list]:
    """The subscription's QoS for a topic whose publishers offer `profiles`, and those
    offers as the bag stores them (each its own, as ros2 bag record does). Reliable and
    transient-local only if every publisher offers it: a reliable or latched reader
    matches no best-effort or volatile writer, so one such writer would go unrecorded."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    subscription = QoSProfile(
        depth=HISTORY_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                    else DurabilityPolicy.VOLATILE))
    offered = [qos(p.reliability == ReliabilityPolicy.RELIABLE,
                   p.durability == DurabilityPolicy.TRANSIENT_LOCAL, p.depth) for p in profiles]
    return subscription, offered


def message_class(msgtype: str):
    """The rclpy message class of 'pkg/msg/Name'."""
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


class RecordNode(Node):
    def __init__(self, output: Path, topics, **kwargs):
        super().__init__('blade_record', **kwargs)
        # Once each, in the order given: `joint_states /joint_states` is one topic.
        self.topics = list(dict.fromkeys(self._resolve(topic) for topic in topics))
        self.bag = BagWriter(output)  # last: nothing after it may fail and leave it open
        self.pending = list(self.topics)  # not subscribed yet
        self.received = 0
        self.discovery = self.create_timer(DISCOVERY_PERIOD, self._discover,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'recording {", ".join(self.topics)} into {output}')

    def _discover(self) -> None:
        types = dict(self.get_topic_names_and_types())
        for topic in list(self.pending):
            publishers = self.get_publishers_info_by_topic(topic)
            if topic not in types or not publishers:
                continue  # wait for a publisher, whose QoS the subscription must match
            self.pending.remove(topic)
            msgtype = types[topic][0]
            if not self.bag.knows(msgtype):
                self.get_logger().error(f'{topic}: type {msgtype} unknown to the rosbags '
                                        'type store: not recorded')
                continue
            subscription_qos, offered = recording_qos([p.qos_profile for p in publishers])
            self.bag.add_topic(topic, msgtype, offered)
            self.create_subscription(message_class(msgtype), topic,
                                     lambda cdr, topic=topic: self._write(topic, cdr),
                                     subscription_qos, raw=True)
            self.get_logger().info(f'subscribed to {topic} ({msgtype})')
        if not self.pending:
            self.discovery.cancel()

    def _resolve(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except rclpy_implementation.RCLError as error:
            # With rcl's reason, e.g. a character a name may not hold.
            raise ValueError(f'{topic!r} is not a valid topic name: '
                             f'{str(error).split(", at ")[0]}') from None

    def _write(self, topic: str, cdr: bytes) -> None:
        self.bag.write(topic, self.get_clock().now().nanoseconds, cdr)
        self.received += 1
        if self.bag.counts[topic] == 1:  # data flows: say so once
            self.get_logger().info(f'first message on {topic}')

    def summary(self) -> str:
        counts = ', '.join(f'{topic}: {count}' for topic, count in self.bag.counts.items())
        return f'{self.received} messages ({counts or "no topic found"})'


def parse_args(argv):
    # The module docstring as the description, as the ROS nodes' --help prints
    # theirs: what is subscribed, with which QoS, and how the bag is closed.
    parser = argparse.ArgumentParser(
        prog='record', description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='ROS arguments go after --ros-args: -r __ns:=/rig1, -p use_sim_time:=true.')
    parser.add_argument('-o', '--output', type=Path,
                        help='bag directory to create (default: rosbag2_<date>-<time>)')
    parser.add_argument('topics', nargs='*', default=list(DEFAULT_TOPICS),
                        help=f'topics to record (default: {" ".join(DEFAULT_TOPICS)})')
    options = parser.parse_args(argv)
    if options.output is None:
        options.output = Path(time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))
    if options.output.exists():
        parser.error(f'{options.output} exists already: choose a new bag directory')
    return options


def spin_for(executor, seconds: float) -> None:
    """Run callbacks for `seconds` (a timed wait: see node_runtime.spin)."""
    executor.spin_until_future_complete(rclpy.task.Future(), timeout_sec=seconds)


def drain(executor, node: RecordNode, idle_passes: int = 3, timeout: float = 1.0) -> None:
    """Run callbacks until the messages DDS has already received are written:
    until a few passes find nothing, or `timeout` s if the topics keep flowing."""
    idle, deadline = 0, time.monotonic() + timeout
    while idle < idle_passes and time.monotonic() < deadline:
        before = node.received
        spin_for(executor, 0.05)
        idle = idle + 1 if node.received == before else 0


def main(args=None):
    argv = list(sys.argv if args is None else args)
    options = parse_args(remove_ros_args(argv)[1:])
    # Our own handlers, not rclpy's: rclpy's would shut the context down at
    # once, and the messages still queued in DDS could no longer be taken.
    stopping = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, frame: stopping.append(number))
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    try:
        try:
            node = RecordNode(options.output, options.topics)
        except ValueError as error:  # a bad topic name: refused before the bag exists
            print(f'record: {error}', file=sys.stderr)
            raise SystemExit(2) from None
        # The EventsExecutor: per message it costs a fraction of what the
        # SingleThreadedExecutor's wait-set rebuild does, which capped this
        # recorder at about 1600 messages/s (measured, README: Soak).
        executor = make_executor('events')
        executor.add_node(node)
        while not stopping:
            spin_for(executor, 0.1)
        drain(executor, node)
    finally:
        if node is not None:
            node.bag.close()
            print(f'record: closed {options.output}: {node.summary()}', file=sys.stderr)
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
    raise SystemExit(0)


if __name__ == '__main__':
    main()
