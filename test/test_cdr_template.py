"""The simulator's patched CDR bytes are the messages rclpy would serialize:
the same length, and they deserialize to the same message. (Not always the
same bytes: rclpy leaves the alignment padding after a string uninitialised.)"""
import math
import random

import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from visualization_msgs.msg import MarkerArray

from blade_osc.cdr_template import CdrTemplate
from blade_osc.markers import VALUE_COUNT, fill_rig_markers
from blade_osc.sim_node import (fill_clock, fill_joint_state, fill_reaction_wrench,
                                stamp_of)

CASES = [(JointState, fill_joint_state, 9), (WrenchStamped, fill_reaction_wrench, 2),
         (Clock, fill_clock, 0), (MarkerArray, fill_rig_markers, VALUE_COUNT)]


def random_double(rng):
    kind = rng.random()
    if kind < 0.1:
        return rng.choice([0.0, -0.0, 5e-324, -1e308, 1e308])
    return rng.uniform(-1.0, 1.0) * 10.0 ** rng.randint(-300, 300)


@pytest.mark.parametrize('message_type, fill, count', CASES)
def test_packed_bytes_equal_rclpy_serialization(message_type, fill, count):
    template = CdrTemplate(message_type, fill, count)
    rng = random.Random(1)
    for step in range(300 if message_type is MarkerArray else 2000):
        step_count = rng.randrange(0, 2**40)
        values = tuple(random_double(rng) for _ in range(count))
        stamp = stamp_of(step_count, 1000)
        expected = message_type()
        fill(expected, stamp, values)
        packed = template.pack(stamp.sec, stamp.nanosec, values)
        serialized = serialize_message(expected)
        assert len(packed) == len(serialized)
        # Through rclpy's own round trip, so float32 fields (colours) compare as stored.
        assert deserialize_message(packed, message_type) == deserialize_message(serialized,
                                                                                message_type)


def test_values_land_in_their_fields():
    template = CdrTemplate(JointState, fill_joint_state, 9)
    message = deserialize_message(template.pack(7, 5, tuple(range(1, 10))), JointState)
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (7, 5)
    assert list(message.name) == ['rotor_joint', 'bead_joint', 'lift_joint']
    assert list(message.position) == [1, 2, 3]
    assert list(message.velocity) == [4, 5, 6]
    assert list(message.effort) == [7, 8, 9]
    wrench = deserialize_message(
        CdrTemplate(WrenchStamped, fill_reaction_wrench, 2).pack(1, 2, (3.5, -4.5)),
        WrenchStamped)
    assert wrench.header.frame_id == 'bead'
    assert (wrench.wrench.force.x, wrench.wrench.force.y, wrench.wrench.force.z) == (0, 3.5, -4.5)
    assert (wrench.wrench.torque.x, wrench.wrench.torque.y, wrench.wrench.torque.z) == (0, 0, 0)


def test_a_nan_would_be_packed_as_is():
    # The template does not check values: the node refuses non-finite states
    # before packing (test_sim_node checks that nothing non-finite is published).
    packed = CdrTemplate(WrenchStamped, fill_reaction_wrench, 2).pack(0, 0, (math.nan, 1.0))
    assert math.isnan(deserialize_message(packed, WrenchStamped).wrench.force.y)


def test_a_marker_clash_is_refused():
    def fill_with_clash(msg, stamp, values):
        fill_reaction_wrench(msg, stamp, values)
        msg.wrench.torque.z = values[0]  # the marker twice in the bytes

    with pytest.raises(RuntimeError, match='exactly once'):
        CdrTemplate(WrenchStamped, fill_with_clash, 2)
