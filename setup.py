"""ament_python build of blade_osc.

The data_files below are what `ros2 run` and `ros2 launch` look for on a full
ROS 2 install: the ament index marker, package.xml, launch files and config.
Runtime dependencies are listed in package.xml (rosdep) and pinned for the
pip-only set-up in requirements.txt; install_requires holds only setuptools (as
ros2 pkg create writes it) so that a colcon build never pulls rclpy from PyPI over
a system ROS installation.
"""
from glob import glob

from setuptools import find_packages, setup

package_name = 'blade_osc'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'blade_osc': ['dds/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
        ('share/' + package_name + '/config/profiles', glob('config/profiles/*.csv')),
        ('share/' + package_name + '/config/scenarios', glob('config/scenarios/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='blade_osc developers',
    maintainer_email='blade_osc@example.com',
    description='Real-time rotating-blade rig emulator (bead on a spinning rod) for ROS 2',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim = blade_osc.sim_node:main',
            'monitor = blade_osc.monitor_node:main',
            'sim_lifecycle = blade_osc.sim_node:lifecycle_main',
            'monitor_lifecycle = blade_osc.monitor_node:lifecycle_main',
            'rig = blade_osc.rig:main',
            'player = blade_osc.player_node:main',
            'governor = blade_osc.governor_node:main',
            'record = blade_osc.record_node:main',
            'plot = blade_osc.plot:main',
            'sweep = blade_osc.sweep:main',
        ],
    },
)
