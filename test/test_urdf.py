"""urdf/blade_rig.urdf (blade_osc.urdf) agrees with the simulator's joints and
config/rig.yaml, and describe() draws other rigs at their own dimensions."""
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from blade_osc.scenarios import config_dir, read_ros_parameters
from blade_osc.urdf import describe, dimensions, main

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
    assert_dimensions(robot, defaults['half_length'], defaults['shaft_height'])
    # The shipped file is describe()'s text, so the launch's and a user's agree.
    assert URDF.read_text() == describe(defaults['half_length'], defaults['shaft_height'])


@pytest.mark.parametrize('half_length, height', [(2.5, 0.5), (0.123, 7.0), (1e3, 0.0)])
def test_describe_draws_a_rig_at_its_own_dimensions(half_length, height):
    robot = ET.fromstring(describe(half_length, height))
    assert_dimensions(robot, half_length, height)
    assert (joints(robot).keys()
            == joints(ET.parse(URDF).getroot()).keys())  # the same joints, whatever the size
    shaft = next(link for link in robot.findall('link') if link.get('name') == 'shaft')
    assert float(shaft.find('visual/geometry/cylinder').get('length')) == height
    assert floats(shaft.find('visual/origin').get('xyz')) == [0, 0, height / 2]


@pytest.mark.parametrize('half_length, height', [(0.0, 3.0), (-1.0, 3.0), (1.0, -0.1),
                                                 (float('nan'), 3.0), (1.0, float('inf'))])
def test_describe_refuses_a_rig_the_sim_would_refuse(half_length, height):
    with pytest.raises(ValueError, match='half_length|shaft_height'):
        describe(half_length, height)


SECTIONS = {  # file name -> its text: the ways a user's file can give blade_sim L and H
    'wildcard': '/**:\n  ros__parameters:\n    half_length: 3.0\n    shaft_height: 5.0\n',
    'own': 'blade_sim:\n  ros__parameters:\n    half_length: 2.0\n',
    'absolute': '/blade_sim:\n  ros__parameters:\n    shaft_height: 6.0\n',
    'any_namespace': '/**/blade_sim:\n  ros__parameters:\n    shaft_height: 7.0\n',
    'both': ('/**:\n  ros__parameters:\n    half_length: 3.5\n'
             'blade_sim:\n  ros__parameters:\n    half_length: 4.0\n'),
    'both_reversed': ('blade_sim:\n  ros__parameters:\n    half_length: 4.5\n'
                      '/**:\n  ros__parameters:\n    half_length: 3.5\n'),
    'another_node': 'blade_monitor:\n  ros__parameters:\n    half_length: 9.0\n',
    'one_token': '/*:\n  ros__parameters:\n    half_length: 6.5\n',
}
ORDERS = [('wildcard',), ('own',), ('own', 'wildcard'), ('wildcard', 'own'),
          ('absolute', 'any_namespace'), ('any_namespace', 'wildcard'), ('both',),
          ('both_reversed',), ('both', 'wildcard'), ('both_reversed', 'wildcard'),
          ('another_node', 'own'), ('one_token',), ('own', 'one_token')]


def test_dimensions_are_what_rclpy_gives_the_node_from_the_same_files(tmp_path):
    """The URDF's L and H are the node's: rcl merges the files by node name in order of
    first appearance (so after rig.yaml's "/**" a node section beats any later "/**"),
    which dimensions() must follow. Checked against rclpy itself, file order by file
    order."""
    import rclpy
    from rclpy.node import Node
    for name, text in SECTIONS.items():
        (tmp_path / f'{name}.yaml').write_text(text)
    for order in ORDERS:
        files = [config_dir() / 'rig.yaml', *(tmp_path / f'{name}.yaml' for name in order)]
        arguments = ['probe', '--ros-args']
        for path in files:
            arguments += ['--params-file', str(path)]
        context = rclpy.Context()
        rclpy.init(args=arguments, context=context)
        try:
            node = Node('blade_sim', context=context,
                        automatically_declare_parameters_from_overrides=True)
            given = (node.get_parameter('half_length').value,
                     node.get_parameter('shaft_height').value)
            node.destroy_node()
        finally:
            rclpy.shutdown(context=context)
        assert dimensions(files) == given, order


def test_the_command_line_writes_the_urdf_of_the_files_or_says_why_not(tmp_path, capsys):
    shorter = tmp_path / 'shorter.yaml'
    shorter.write_text('/**:\n  ros__parameters:\n    half_length: 0.5\n')
    own = tmp_path / 'own.yaml'
    own.write_text('/blade_sim:\n  ros__parameters:\n    shaft_height: 4.0\n')
    assert main([str(shorter), str(own)]) == 0
    assert_dimensions(ET.fromstring(capsys.readouterr().out), 0.5, 4.0)
    for text, words in (('/**:\n  ros__parameters:\n    half_length: 0.0\n', 'half_length = 0.0 m'),
                        ('- just a list\n', 'expected a mapping of node names'),
                        ('/**:\n  ros__parameters: 3\n', 'ros__parameters must be a mapping')):
        broken = tmp_path / 'broken.yaml'
        broken.write_text(text)
        assert main([str(broken)]) == 2
        out, err = capsys.readouterr()
        assert out == '' and words in err, err
    assert main([str(tmp_path / 'absent.yaml')]) == 2
    assert 'absent.yaml' in capsys.readouterr().err


def assert_dimensions(robot, half_length, height):
    bead = joints(robot)['bead_joint'].find('limit')
    assert (float(bead.get('lower')), float(bead.get('upper'))) == (-half_length, half_length)
    lift = joints(robot)['lift_joint']
    assert floats(lift.find('origin').get('xyz')) == [0, 0, height]
    assert (float(lift.find('limit').get('lower')),
            float(lift.find('limit').get('upper'))) == (-height, height)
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
