<?xml version="1.0"?>
<!-- The rig for robot_state_publisher and RViz (blade_osc.urdf.describe):
     joint names match the simulator's joint_states (rotor_joint, bead_joint,
     lift_joint). Dimensions: shaft_height H = 3.0 m, half_length L = 1.0 m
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
      <origin xyz="0 0 1.5"/>
      <geometry><cylinder radius="0.03" length="3.0"/></geometry><material name="steel"/>
    </visual>
  </link>
  <link name="hub"/>
  <link name="rod">
    <visual>
      <origin rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="2.0"/></geometry><material name="steel"/>
    </visual>
    <visual>
      <origin xyz="1.0 0 0"/>
      <geometry><box size="0.02 0.06 0.06"/></geometry><material name="stop"/>
    </visual>
    <visual>
      <origin xyz="-1.0 0 0"/>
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
    <origin xyz="0 0 3.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="1000" velocity="100"/>
  </joint>
  <joint name="rod_mount" type="fixed">
    <parent link="hub"/><child link="rod"/>
  </joint>
  <joint name="bead_joint" type="prismatic">
    <parent link="rod"/><child link="bead"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0" upper="1.0" effort="1000" velocity="100"/>
  </joint>
</robot>
