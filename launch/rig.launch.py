"""The rig on a full ROS 2 install: `ros2 launch blade_osc rig.launch.py`.

Starts the simulator and the safety monitor on config/rig.yaml. Arguments:
  scenario:=transient_iv   also load config/scenarios/<scenario>.yaml
  params_file:=my_rig.yaml and then this parameter file (as --params-file)
  use_loopback:=false      leave DDS to the environment instead of the
                           package's loopback-only profile (on, the launch
                           also drops ROS_LOCALHOST_ONLY and the discovery
                           variables that would override it)
  robot_state_publisher:=true
                           also start robot_state_publisher on the rig's
                           URDF (blade_osc.urdf, at the parameter files'
                           half_length and shaft_height), for TF and RViz's
                           RobotModel (off by default: the sim's rig_markers
                           need no other package)
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, UnsetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'blade_osc'
NODES = (('sim', 'blade_sim'), ('monitor', 'blade_monitor'))


def node_actions(share: str, scenario: str = '', use_loopback: bool = True,
                 robot_state_publisher: bool = False, params_file: str = ''):
    """The Node actions' arguments; split out so a test can check them without launch_ros."""
    parameters = [os.path.join(share, 'config', 'rig.yaml')]
    if scenario:
        parameters.append(os.path.join(share, 'config', 'scenarios', f'{scenario}.yaml'))
    if params_file:
        parameters.append(os.path.abspath(os.path.expanduser(params_file)))  # ~ as a shell would
    # Each node applies the loopback profile itself (blade_osc.dds, which also
    # drops ROS_LOCALHOST_ONLY and forces Fast DDS); off, it must be told so.
    environment = {}
    if use_loopback:
        profile = os.path.join(os.path.dirname(__import__('blade_osc.dds').dds.__file__),
                               'fastdds-loopback.xml')
        environment = {'FASTRTPS_DEFAULT_PROFILES_FILE': profile,
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                       'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
                       'BLADE_OSC_DDS': 'loopback'}  # over a shell's 'network'
    else:
        environment = {'BLADE_OSC_DDS': 'network'}
    actions = [dict(package=PACKAGE, executable=executable, name=name, parameters=parameters,
                    additional_env=environment, output='screen')
               for executable, name in NODES]
    if robot_state_publisher:
        # The URDF's joints are the sim's joint_states names, its rod and shaft the
        # half_length and shaft_height the sim reads from the same files (read-only
        # parameters, so they cannot change after start). joint_states are stamped in
        # sim time, so its TF must be too.
        from blade_osc.urdf import describe, dimensions
        description = describe(*dimensions(parameters))
        actions.append(dict(package='robot_state_publisher', executable='robot_state_publisher',
                            name='robot_state_publisher',
                            parameters=[{'robot_description': description,
                                         'use_sim_time': True}],
                            additional_env=environment, output='screen'))
    return actions


def environment_to_unset(use_loopback: bool) -> tuple:
    """What the launch drops before starting the nodes: the variables that would override
    the loopback profile (ROS_LOCALHOST_ONLY, discovery servers, static peers, ...). The
    package's Python nodes drop them themselves, robot_state_publisher (C++) cannot."""
    return __import__('blade_osc.dds').dds.OVERRIDING if use_loopback else ()


def boolean(name: str, text: str) -> bool:
    """A launch argument's true/false (or 1/0), as launch's conditions read them; anything
    else is an error, so a typo in use_loopback cannot open DDS to the network."""
    value = text.strip().lower()
    if value in ('true', '1'):
        return True
    if value in ('false', '0'):
        return False
    raise ValueError(f'{name}:={text!r}: must be true or false')


def _launch_nodes(context):
    share = get_package_share_directory(PACKAGE)
    scenario = LaunchConfiguration('scenario').perform(context)
    params_file = LaunchConfiguration('params_file').perform(context)
    use_loopback = boolean('use_loopback', LaunchConfiguration('use_loopback').perform(context))
    with_rsp = boolean('robot_state_publisher',
                       LaunchConfiguration('robot_state_publisher').perform(context))
    return ([UnsetEnvironmentVariable(name) for name in environment_to_unset(use_loopback)]
            + [Node(**action) for action in node_actions(share, scenario, use_loopback, with_rsp,
                                                          params_file)])


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('scenario', default_value='',
                              description='config/scenarios/<scenario>.yaml on top of rig.yaml'),
        DeclareLaunchArgument('params_file', default_value='',
                              description='a parameter file on top of those (as --params-file)'),
        DeclareLaunchArgument('use_loopback', default_value='true',
                              description='keep DDS on the loopback-only profile'),
        DeclareLaunchArgument('robot_state_publisher', default_value='false',
                              description='also start robot_state_publisher on the URDF'),
        OpaqueFunction(function=_launch_nodes),
    ])
