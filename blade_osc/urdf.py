"""The rig's URDF, for robot_state_publisher and RViz, at the rig's own dimensions.

    describe(half_length, shaft_height) -> str      the URDF text
    python -m blade_osc.urdf [params.yaml ...]      it, for the dimensions blade_sim reads
                                                     from config/rig.yaml and those files

urdf/blade_rig.urdf is describe() at config/rig.yaml's defaults (H = 3 m, L = 1 m;
test_urdf.py keeps the two equal). The launch file's robot_state_publisher:=true gets
the description of the parameter files it gives the sim, so a rig with another rod or
shaft is drawn as it is simulated. Joint names are the sim's joint_states names. The rod
stays level whatever `incline` is: the richer model keeps the level rod's kinematics
(README, "Richer model").
"""
from __future__ import annotations

import sys

import yaml

from .params import RigParams
from .scenarios import config_dir

# The kinematic chain base -> shaft (rotor_joint) -> hub (lift_joint, at height H) -> rod
# -> bead (bead_joint, along the rod's x axis). Only H and L vary; the radii are drawing
# sizes. The hub's travel is +-H: the spring's range, not a limit the sim enforces.
TEMPLATE = """\
<?xml version="1.0"?>
<!-- The rig for robot_state_publisher and RViz (blade_osc.urdf.describe):
     joint names match the simulator's joint_states (rotor_joint, bead_joint,
     lift_joint). Dimensions: shaft_height H = {H} m, half_length L = {L} m
     (rod length 2L, bead_joint limits +-L). The kinematic chain is
     base -> shaft (rotor_joint, revolute about z) -> hub (lift_joint,
     prismatic along z, at height H) -> rod -> bead (bead_joint, prismatic
     along the rod's x axis). The frame `bead` (the rod's co-rotating axes at
     the bead, where the force acts) is the reaction_wrench's. -->
<robot name="blade_rig">
  <material name="steel"><color rgba="0.6 0.6 0.65 1.0"/></material>
  <material name="bead"><color rgba="0.9 0.3 0.1 1.0"/></material>
  <material name="stop"><color rgba="0.8 0.0 0.0 1.0"/></material>

  <link name="base">
    <visual>
      <geometry><cylinder radius="0.3" length="0.05"/></geometry><material name="steel"/>
    </visual>
  </link>
  <link name="shaft">
    <visual>
      <origin xyz="0 0 {half_H}"/>
      <geometry><cylinder radius="0.03" length="{H}"/></geometry><material name="steel"/>
    </visual>
  </link>
  <link name="hub"/>
  <link name="rod">
    <visual>
      <origin rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="{two_L}"/></geometry><material name="steel"/>
    </visual>
    <visual>
      <origin xyz="{L} 0 0"/>
      <geometry><box size="0.02 0.06 0.06"/></geometry><material name="stop"/>
    </visual>
    <visual>
      <origin xyz="{minus_L} 0 0"/>
      <geometry><box size="0.02 0.06 0.06"/></geometry><material name="stop"/>
    </visual>
  </link>
  <link name="bead">
    <visual><geometry><sphere radius="0.05"/></geometry><material name="bead"/></visual>
  </link>

  <joint name="rotor_joint" type="continuous">
    <parent link="base"/><child link="shaft"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="lift_joint" type="prismatic">
    <parent link="shaft"/><child link="hub"/>
    <origin xyz="0 0 {H}"/>
    <axis xyz="0 0 1"/>
    <limit lower="{minus_H}" upper="{H}" effort="1000" velocity="100"/>
  </joint>
  <joint name="rod_mount" type="fixed">
    <parent link="hub"/><child link="rod"/>
  </joint>
  <joint name="bead_joint" type="prismatic">
    <parent link="rod"/><child link="bead"/>
    <axis xyz="1 0 0"/>
    <limit lower="{minus_L}" upper="{L}" effort="1000" velocity="100"/>
  </joint>
</robot>
"""


def describe(half_length: float, shaft_height: float) -> str:
    """The URDF of a rig with rod half length L and hub height H (m). They are checked as
    the sim checks them (params.FIELDS' ranges), so a description never shows a rig the
    sim would refuse."""
    rig = RigParams(half_length=half_length, shaft_height=shaft_height)
    L, H = rig.half_length, rig.shaft_height
    # repr: the shortest text that reads back as the same double.
    return TEMPLATE.format(L=repr(L), minus_L=repr(-L), two_L=repr(2 * L),
                           H=repr(H), minus_H=repr(-H), half_H=repr(H / 2))


# The sections of a parameter file that rcl gives the launch's node /blade_sim.
MATCHING = ('/**', '/*', '/blade_sim', '/**/blade_sim')


def dimensions(parameter_files) -> tuple[float, float]:
    """(half_length, shaft_height) that blade_sim is given by `parameter_files` (the first
    config/rig.yaml, which sets both), merged as rcl merges them (seen with rclpy): one
    entry per node name in the order it first appears over the files, a later value of
    an entry replacing the earlier one, and the node's matching entries applied in that
    order. config/rig.yaml comes first, so "/**" is the first entry and a node section
    beats a "/**" of any file."""
    entries = {}
    for path in parameter_files:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
        if not isinstance(document, dict):
            raise ValueError(f'{path}: expected a mapping of node names to ros__parameters')
        for name, section in document.items():
            values = section.get('ros__parameters', {}) if isinstance(section, dict) else None
            if not isinstance(values, dict):
                raise ValueError(f'{path}: {name}: ros__parameters must be a mapping')
            key = name if str(name).startswith('/') else f'/{name}'
            entries.setdefault(key, {}).update(values)
    values = {}
    for name, entry in entries.items():
        if name in MATCHING:
            values.update(entry)
    return values['half_length'], values['shaft_height']


def main(argv=None) -> int:
    files = [config_dir() / 'rig.yaml', *(sys.argv[1:] if argv is None else argv)]
    try:
        text = describe(*dimensions(files))
    except (OSError, ValueError, KeyError) as error:
        print(f'blade_osc.urdf: {error}', file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
