"""The `record` executable: a simulator's topics into a rosbag2 MCAP bag,
closed properly on SIGINT, read back with rosbags.rosbag2.Reader."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
import time

import pytest
import ros_processes as rp
import yaml
from rosbags.rosbag2 import Reader

from blade_osc import plot
from blade_osc.record import read_bag

DURATION = 2.0  # s of sim time
PUBLISH_RATE = 100  # Hz: the simulator's default
TOPICS = ('/joint_states', '/reaction_wrench', '/diagnostics', '/clock')
needs_rclpy = pytest.mark.skipif(importlib.util.find_spec('rclpy') is None,
                                 reason='rclpy not installed')


def test_the_bag_keeps_each_topics_offered_qos_and_reads_only_the_topics_asked(tmp_path):
    """ros2 bag play offers the stored QoS again: a reliable topic stored as best effort
    would not reach a reliable subscriber on replay, a latched one stored volatile would
    not reach a late joiner."""
    from rosbags.interfaces import QosDurability, QosReliability

    from blade_osc.record import BagWriter, qos
    bag = BagWriter(tmp_path / 'bag')
    Time = bag.types.types['builtin_interfaces/msg/Time']
    clock = bag.types.types['rosgraph_msgs/msg/Clock'](clock=Time(sec=1, nanosec=0))
    cdr = bytes(bag.types.serialize_cdr(clock, clock.__msgtype__))
    bag.add_topic('/latched', 'rosgraph_msgs/msg/Clock', [qos(True, True, 1)])
    bag.add_topic('/stream', 'rosgraph_msgs/msg/Clock', [qos(False, False, 10)])
    for topic in ('/latched', '/stream'):
        bag.write(topic, 1_000_000_000, cdr)
    bag.close()
    with Reader(tmp_path / 'bag') as reader:
        offered = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    (latched,), (stream,) = offered['/latched'], offered['/stream']
    assert (latched.reliability, latched.durability, latched.depth) == (
        QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, 1)
    assert (stream.reliability, stream.durability, stream.depth) == (
        QosReliability.BEST_EFFORT, QosDurability.VOLATILE, 10)
    assert [m[0] for m in read_bag(tmp_path / 'bag', ['/stream'])] == ['/stream']
    assert list(read_bag(tmp_path / 'bag', ['/absent'])) == []  # not every topic
    assert sorted(m[0] for m in read_bag(tmp_path / 'bag')) == ['/latched', '/stream']


@needs_rclpy
def test_the_subscription_matches_every_publisher_and_the_bag_keeps_each_offer():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.interfaces import QosDurability, QosReliability

    from blade_osc.record_node import HISTORY_DEPTH, recording_qos
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    stream = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
    subscription, offered = recording_qos([latched])
    assert (subscription.reliability, subscription.durability, subscription.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, HISTORY_DEPTH)
    # One best-effort, volatile writer among them: a reader that asks for less matches both.
    subscription, offered = recording_qos([latched, stream])
    assert (subscription.reliability, subscription.durability) == (
        ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)
    assert [(o.reliability, o.durability, o.depth) for o in offered] == [
        (QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, 1),
        (QosReliability.BEST_EFFORT, QosDurability.VOLATILE, 7)]


def test_existing_output_is_refused(tmp_path):
    result = subprocess.run([sys.executable, '-m', 'blade_osc.record_node', '-o', str(tmp_path)],
                            capture_output=True, text=True, timeout=120, cwd=rp.REPO)
    assert result.returncode == 2 and 'exists already' in result.stderr, result.stderr


@needs_rclpy
def test_a_bad_topic_name_is_refused_before_the_bag_exists(tmp_path):
    """A name rcl cannot resolve ended the recorder in an RCLError traceback (rc 1)."""
    bag = tmp_path / 'bag'
    result = subprocess.run([sys.executable, '-m', 'blade_osc.record_node', '-o', str(bag),
                             'joint_states', 'bad topic!'],
                            capture_output=True, text=True, timeout=120, cwd=rp.REPO)
    assert result.returncode == 2, result.stderr
    assert "record: 'bad topic!' is not a valid topic name" in result.stderr, result.stderr
    assert 'Traceback' not in result.stderr and not bag.exists()


def raw_messages(bag):
    """topic -> [(bag timestamp ns, CDR bytes)], read with rosbags' Reader."""
    found = {}
    with Reader(bag) as reader:
        for connection, timestamp, raw in reader.messages():
            found.setdefault(connection.topic, []).append((timestamp, bytes(raw)))
    return found


def start_recording(tmp_path, processes, probe, *topics, duration: float = DURATION):
    """A paused sim of `duration` s and a recorder of `topics` (default: the
    default topics), connected; returns (sim, recorder)."""
    sim = processes.start(rp.sim(tmp_path, 'transient_i', '-p', f'duration:={duration}',
                                 '-p', 'real_time_factor:=2.0'))
    recorder = processes.start(rp.NodeProcess('record_node', ['-o', str(tmp_path / 'bag'),
                                                              *topics],
                                              tmp_path / 'record.log'))
    recorded = [t if t.startswith('/') else '/' + t for t in topics] or TOPICS

    def recorder_subscribed():
        return all(any(info.node_name == 'blade_record'
                       for info in probe.node.get_subscriptions_info_by_topic(topic))
                   for topic in recorded)
    rp.wait_until(recorder_subscribed, 'the recorder to subscribe to every topic',
                  rp.STARTUP_TIMEOUT, alive=processes.assert_alive)
    if not topics or '/diagnostics' in topics:
        # The paused sim's 1 Hz /diagnostics reaching the recorder shows that
        # its /diagnostics writer has matched the recorder's reader; the
        # sim's diagnostics count the stream writers' matches (below).
        rp.wait_until(lambda: 'first message on /diagnostics' in recorder.output(),
                      'the first /diagnostics at the recorder', rp.TIMEOUT,
                      alive=processes.assert_alive)
    probe.wait_for_sim_writers({topic: (topic in recorded) + (topic in probe.subscriptions)
                                for topic in ('/joint_states', '/reaction_wrench', '/clock')},
                               alive=processes.assert_alive)
    return sim, recorder


@needs_rclpy
def test_a_topic_named_twice_is_recorded_once(tmp_path):
    """`record joint_states /joint_states clock` names two topics: adding the
    first one twice to the bag raised (rosbags: a connection can only be added
    once) and ended the recorder in a traceback."""
    import rclpy
    from rclpy.context import Context

    from blade_osc.record_node import RecordNode
    context = Context()
    rclpy.init(context=context, args=[])
    try:
        node = RecordNode(tmp_path / 'bag', ['joint_states', '/joint_states', 'clock'],
                          context=context)
        try:
            assert node.topics == ['/joint_states', '/clock']
        finally:
            node.bag.close()
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@needs_rclpy
def test_sigint_closes_the_bag_with_every_message(tmp_path, assert_loopback_only):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    processes = rp.Processes()
    probe = rp.Probe('record_test_probe')
    try:
        probe.watch(JointState, '/joint_states')
        sim, recorder = start_recording(tmp_path, processes, probe)
        assert assert_loopback_only([sim.pid, recorder.pid]), 'no UDP socket bound'
        probe.unpause_sim()
        # The sim pauses at DURATION and publishes no more state: then stop the recorder.
        rp.wait_until(lambda: (probe.messages('/joint_states') or [None])[-1] is not None
                      and rp.stamp_s(probe.messages('/joint_states')[-1].header.stamp)
                      >= DURATION - 1e-9, 'the sim to reach its duration', 60,
                      alive=processes.assert_alive)
        time.sleep(1.0)  # the last samples on their way to the recorder
        assert recorder.stop(timeout=20) == 0, recorder.output()
        published = probe.messages('/joint_states')
    finally:
        probe.close()
        processes.stop_all()
    bag = tmp_path / 'bag'
    expected = round(DURATION * PUBLISH_RATE) + 1  # t = 0, 0.01, ..., DURATION
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['storage_identifier'] == 'mcap' and metadata['version'] == 8
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in metadata['topics_with_message_count']}
    found = raw_messages(bag)
    assert {topic: len(items) for topic, items in found.items()} == counts
    for topic in ('/joint_states', '/reaction_wrench', '/clock'):
        assert counts[topic] == expected, (topic, counts, recorder.output())
    assert counts['/diagnostics'] >= 2  # 1 Hz, and at the pause
    # Stored as received: the recorder's bytes are what rclpy delivered, and
    # each one decodes to the message the probe got, in order.
    joints = [deserialize_message(raw, JointState) for _, raw in found['/joint_states']]
    assert [rp.stamp_s(j.header.stamp) for j in joints] == \
        [rp.stamp_s(j.header.stamp) for j in published]
    assert [tuple(j.position) for j in joints] == [tuple(j.position) for j in published]
    assert [round(rp.stamp_s(j.header.stamp) * PUBLISH_RATE) for j in joints] == \
        list(range(expected))
    # Bag timestamps are receipt times (system clock), in order.
    times = [t for t, _ in found['/joint_states']]
    assert times == sorted(times) and times[0] > 1e18
    # And the library's own reader agrees (deserialized by rosbags' type store).
    decoded = [msg for _, _, _, msg in read_bag(bag, ['/joint_states'])]
    assert [list(m.position) for m in decoded] == [list(j.position) for j in joints]
    # `plot` of the bag draws exactly these samples.
    _, curves = plot.build(str(bag), None)
    x = next(c for c in curves if c.panel == 'x')
    assert list(x.y) == [j.position[1] for j in joints]
    assert list(x.t) == [rp.stamp_s(j.header.stamp) for j in joints]


@needs_rclpy
def test_sigterm_mid_run_and_types_match_ros(tmp_path):
    """SIGTERM while messages are still arriving also closes the bag, with an
    unbroken run of samples from t = 0; and the type hashes in the bag equal
    those rclpy announces, so ros2 bag play and Foxglove resolve the types."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    processes = rp.Processes()
    probe = rp.Probe('record_types_probe')
    try:
        sim, recorder = start_recording(tmp_path, processes, probe, 'joint_states',
                                        'reaction_wrench', '/diagnostics', duration=20.0)

        def announced():
            infos = {topic: probe.node.get_publishers_info_by_topic(topic)
                     for topic in ('/joint_states', '/reaction_wrench')}
            return all(infos.values()) and infos
        # (This process may discover the sim's writers after the recorder did.)
        hashes = {topic: str(infos[0].topic_type_hash) for topic, infos in
                  rp.wait_until(announced, "the sim's publishers", rp.TIMEOUT).items()}
        probe.unpause_sim()
        time.sleep(1.5)  # ~3 s of the 20 s run
        recorder.proc.terminate()
        assert recorder.wait(timeout=20) == 0, recorder.output()
        sim.assert_alive()  # still publishing when the recorder stopped
    finally:
        probe.close()
        processes.stop_all()
    metadata = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in metadata['rosbag2_bagfile_information']['topics_with_message_count']}
    assert sorted(topics) == ['/diagnostics', '/joint_states', '/reaction_wrench']
    for topic, announced in hashes.items():
        assert topics[topic]['type_description_hash'] == announced, topic
    joints = [deserialize_message(raw, JointState)
              for _, raw in raw_messages(tmp_path / 'bag')['/joint_states']]
    steps = [round(rp.stamp_s(j.header.stamp) * PUBLISH_RATE) for j in joints]
    assert 50 < len(steps) < 20 * PUBLISH_RATE and steps == list(range(len(steps)))


def test_record_without_rosbags_says_how_to_get_it():
    """rosbags has no rosdep key: on a ROS install it may be missing, and record
    used to end in an ImportError traceback."""
    script = ("import sys; sys.modules['rosbags'] = None; sys.argv = ['record', '-o', 'x']; "
              "import blade_osc.record_node")
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=60, cwd=rp.REPO)
    assert result.returncode == 2, result.stderr[-2000:]
    assert 'pip install --upgrade rosbags' in result.stderr and 'Traceback' not in result.stderr, \
        result.stderr[-2000:]
