"""urdf/blade_rig.urdf agrees with the simulator's joints and config/rig.yaml."""
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from blade_osc.scenarios import config_dir, read_ros_parameters

URDF = Path(__file__).resolve().parents[1] / 'urdf' / 'blade_rig.urdf'


@pytest.fixture(scope='module')
def robot():
    return ET.parse(URDF).getroot()


def joints(robot):
    return {joint.get('name'): joint for joint in robot.findall('joint')}


def floats(text):
    return [float(value) for value in text.split()]


def test_joint_names_types_and_axes_match_the_simulator(robot):
    from blade_osc.sim_node import JOINT_NAMES  # noqa: F401 - imports rclpy messages
    found = joints(robot)
    assert set(JOINT_NAMES) <= set(found)
    expected = {'rotor_joint': ('continuous', [0, 0, 1]),
                'lift_joint': ('prismatic', [0, 0, 1]),
                'bead_joint': ('prismatic', [1, 0, 0])}
    for name, (kind, axis) in expected.items():
        assert found[name].get('type') == kind
        assert floats(found[name].find('axis').get('xyz')) == axis


def test_dimensions_match_the_default_parameters(robot):
    defaults = read_ros_parameters(config_dir() / 'rig.yaml')
    half_length, height = defaults['half_length'], defaults['shaft_height']
    bead = joints(robot)['bead_joint'].find('limit')
    assert (float(bead.get('lower')), float(bead.get('upper'))) == (-half_length, half_length)
    lift_origin = floats(joints(robot)['lift_joint'].find('origin').get('xyz'))
    assert lift_origin == [0, 0, height]
    rod = next(link for link in robot.findall('link') if link.get('name') == 'rod')
    lengths = [float(c.get('length')) for c in rod.iter('cylinder')]
    assert lengths == [2 * half_length]
    stops = sorted(floats(v.find('origin').get('xyz'))[0] for v in rod.findall('visual')
                   if v.find('geometry/box') is not None)
    assert stops == [-half_length, half_length]


def test_chain_is_a_tree_rooted_at_base(robot):
    links = {link.get('name') for link in robot.findall('link')}
    children = {}
    for joint in robot.findall('joint'):
        parent, child = joint.find('parent').get('link'), joint.find('child').get('link')
        assert parent in links and child in links
        assert child not in children, f'{child} has two parents'
        children[child] = parent
    roots = links - set(children)
    assert roots == {'base'}
    # The reaction_wrench frame is a link of the model: the bead, on the rod
    # with the rod's axes (a prismatic joint along x, no rotation), so the
    # wrench's force components are the rod frame's.
    from blade_osc.sim_node import fill_reaction_wrench
    from geometry_msgs.msg import WrenchStamped
    wrench = WrenchStamped()
    fill_reaction_wrench(wrench, wrench.header.stamp, (1.0, 2.0))
    assert wrench.header.frame_id == 'bead' and children['bead'] == 'rod'
    bead_joint = joints(robot)['bead_joint']
    assert bead_joint.get('type') == 'prismatic'
    assert floats(bead_joint.find('axis').get('xyz')) == [1, 0, 0]
    origin = bead_joint.find('origin')
    assert origin is None or floats(origin.get('rpy', '0 0 0')) == [0, 0, 0]
