"""launch/rig.launch.py: the nodes it describes, with and without launch_ros."""
import importlib.util
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from blade_osc.scenarios import config_dir

LAUNCH_FILE = Path(__file__).resolve().parents[1] / 'launch' / 'rig.launch.py'
SETUP_PY = Path(__file__).resolve().parents[1] / 'setup.py'


def load_launch_module(monkeypatch):
    """Import the launch file; where launch/launch_ros are absent (pip-only
    set-up), stand-ins let the module import so its node list can be checked."""
    try:
        import launch  # noqa: F401
        import launch_ros  # noqa: F401
    except ImportError:
        for name in ('launch', 'launch.actions', 'launch.substitutions', 'launch_ros',
                     'launch_ros.actions'):
            stub = types.ModuleType(name)
            for attribute in ('LaunchDescription', 'DeclareLaunchArgument', 'OpaqueFunction',
                              'UnsetEnvironmentVariable', 'LaunchConfiguration', 'Node'):
                setattr(stub, attribute, object)
            monkeypatch.setitem(sys.modules, name, stub)
    spec = importlib.util.spec_from_file_location('rig_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_launch_file_describes_sim_and_monitor(monkeypatch):
    module = load_launch_module(monkeypatch)
    share = str(config_dir().parent)
    actions = module.node_actions(share, scenario='transient_iv')
    assert [(a['executable'], a['name']) for a in actions] == [('sim', 'blade_sim'),
                                                                ('monitor', 'blade_monitor')]
    setup = SETUP_PY.read_text()
    for action in actions:
        assert action['package'] == 'blade_osc'
        assert f"'{action['executable']} = blade_osc." in setup  # an installed executable
        rig_yaml, scenario_yaml = action['parameters']
        assert Path(rig_yaml) == config_dir() / 'rig.yaml' and Path(rig_yaml).is_file()
        assert Path(scenario_yaml) == config_dir() / 'scenarios' / 'transient_iv.yaml'
        assert Path(scenario_yaml).is_file()
        profile = Path(action['additional_env']['FASTRTPS_DEFAULT_PROFILES_FILE'])
        assert profile.is_file() and '127.0.0.1' in profile.read_text()
        assert action['additional_env']['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
        # A shell's BLADE_OSC_DDS=network would make the nodes skip the profile.
        assert action['additional_env']['BLADE_OSC_DDS'] == 'loopback'
    # Off, the nodes are told so: they would apply the loopback profile themselves.
    assert all(a['additional_env'] == {'BLADE_OSC_DDS': 'network'}
               for a in module.node_actions(share, use_loopback=False))
    assert all(len(a['parameters']) == 1 for a in module.node_actions(share))


def test_launch_arguments_are_booleans_or_an_error(monkeypatch, tmp_path):
    """use_loopback:=ture (or 1, yes) opened DDS to the network: only 'false' or '0'
    leave the loopback profile, and a word that is neither is refused."""
    module = load_launch_module(monkeypatch)
    for text, value in (('true', True), ('True', True), ('1', True), ('false', False),
                        (' FALSE ', False), ('0', False)):
        assert module.boolean('use_loopback', text) is value
    for text in ('ture', 'yes', '', 'off'):
        with pytest.raises(ValueError, match='use_loopback'):
            module.boolean('use_loopback', text)
    # And the launch function reads its arguments so (launch's pieces stood in for).
    share = str(config_dir().parent)
    arguments = {'scenario': '', 'use_loopback': 'ture', 'robot_state_publisher': 'false',
                 'params_file': ''}

    class Argument:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return arguments[self.name]
    monkeypatch.setattr(module, 'LaunchConfiguration', Argument)
    monkeypatch.setattr(module, 'get_package_share_directory', lambda package: share)
    monkeypatch.setattr(module, 'Node', lambda **action: action)
    monkeypatch.setattr(module, 'UnsetEnvironmentVariable', lambda name: ('unset', name))
    with pytest.raises(ValueError, match="use_loopback:='ture'"):
        module._launch_nodes(None)
    arguments.update(use_loopback='1', robot_state_publisher='TRUE')
    *unset, sim, monitor, rsp = module._launch_nodes(None)
    # First the variables that would override the profile, for robot_state_publisher (C++):
    # ROS_LOCALHOST_ONLY=1 makes rmw_fastrtps open a socket on 0.0.0.0.
    from blade_osc.dds import OVERRIDING
    assert unset == [('unset', name) for name in OVERRIDING]
    assert 'ROS_LOCALHOST_ONLY' in OVERRIDING
    assert [a['executable'] for a in (sim, monitor, rsp)] == ['sim', 'monitor',
                                                              'robot_state_publisher']
    assert all(a['additional_env']['BLADE_OSC_DDS'] == 'loopback' for a in (sim, monitor, rsp))
    assert len(sim['parameters']) == 1
    (tmp_path / 'mine.yaml').write_text('/**:\n  ros__parameters:\n    half_length: 2.0\n')
    arguments.update(use_loopback='false', params_file=str(tmp_path / 'mine.yaml'))
    launched = module._launch_nodes(None)
    assert all(isinstance(a, dict) for a in launched)  # nothing unset
    assert launched[0]['parameters'][-1] == str(tmp_path / 'mine.yaml')
    assert 'upper="2.0"' in launched[-1]['parameters'][0]['robot_description']


def test_launch_file_robot_state_publisher_gets_the_urdf_of_the_sims_joints(monkeypatch):
    from blade_osc.sim_node import JOINT_NAMES
    module = load_launch_module(monkeypatch)
    share = str(config_dir().parent)
    assert len(module.node_actions(share)) == 2  # off by default
    *rig, rsp = module.node_actions(share, scenario='transient_iv', robot_state_publisher=True)
    assert rig == module.node_actions(share, scenario='transient_iv')
    assert (rsp['package'], rsp['executable']) == ('robot_state_publisher',
                                                   'robot_state_publisher')
    assert rsp['additional_env'] == rig[0]['additional_env']  # the profile (and see below)
    (parameters,) = rsp['parameters']
    assert parameters['use_sim_time'] is True  # joint_states carry sim time
    robot = ET.fromstring(parameters['robot_description'])
    movable = {joint.get('name') for joint in robot.iter('joint')
               if joint.get('type') != 'fixed'}
    assert movable == set(JOINT_NAMES)
    # At the default dimensions it is the shipped file (test_urdf keeps that equal).
    urdf_file = config_dir().parent / 'urdf' / 'blade_rig.urdf'
    assert parameters['robot_description'] == urdf_file.read_text()
    setup = SETUP_PY.read_text()
    assert "'/urdf', glob('urdf/*.urdf')" in setup  # installed for users of the file


def test_launch_params_file_reaches_the_nodes_and_the_urdf(monkeypatch, tmp_path):
    module = load_launch_module(monkeypatch)
    share = str(config_dir().parent)
    longer = tmp_path / 'longer_rod.yaml'
    longer.write_text('/**:\n  ros__parameters:\n    half_length: 2.0\n    shaft_height: 5.0\n')
    *rig, rsp = module.node_actions(share, scenario='transient_iv', robot_state_publisher=True,
                                    params_file=str(longer))
    for action in rig:  # after the scenario, so it wins as a last --params-file does
        assert action['parameters'][1:] == [
            str(config_dir() / 'scenarios' / 'transient_iv.yaml'), str(longer)]
    robot = ET.fromstring(rsp['parameters'][0]['robot_description'])
    joint = {j.get('name'): j for j in robot.iter('joint')}
    assert joint['bead_joint'].find('limit').get('upper') == '2.0'
    assert joint['lift_joint'].find('origin').get('xyz') == '0 0 5.0'
    # params_file:=~/... is not expanded by the shell after ':='.
    monkeypatch.setenv('HOME', str(tmp_path))
    from_home = module.node_actions(share, params_file='~/longer_rod.yaml')
    assert from_home[0]['parameters'][-1] == str(longer)
    # A file the sim would refuse stops the launch before anything starts.
    longer.write_text('/**:\n  ros__parameters:\n    half_length: -2.0\n')
    with pytest.raises(ValueError, match='half_length'):
        module.node_actions(share, robot_state_publisher=True, params_file=str(longer))


def test_launch_description_with_launch_ros():
    try:
        import launch  # noqa: F401
        import launch_ros  # noqa: F401
    except ImportError as error:
        pytest.skip(f'launch_ros is not installed (pip-only ROS 2 set-up: {error}); '
                    'the node list is checked by test_launch_file_describes_sim_and_monitor')
    spec = importlib.util.spec_from_file_location('rig_launch_real', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    names = [getattr(entity, 'name', None) for entity in description.entities]
    assert {'scenario', 'params_file', 'use_loopback', 'robot_state_publisher'} <= set(names)
