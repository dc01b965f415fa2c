<?xml version="1.0"?>
<!--
  A parallel-jaw gripper modelled on the Schunk PG 70 (fmgrasp, pipeline/sim).

  Frame of the root link pg70_body = the mounting face (the iiwa flange): z points out
  along the approach, x is the closing direction. Body 90 x 65 x 95 mm, 1.4 kg.
  Two independent prismatic fingers, 0..34 mm each (68 mm total stroke), 200 N rated
  force each; joint value q = the pad face's distance from the centre plane, so the
  opening between the pads is 2 q. Pads are 20 mm wide (y), 60 mm long (z).
  pg70_tcp: the tool centre point, midway between the pads at their mid-height.
  Numbers mirror pipeline/sim/constants.py; change both together.
-->
<robot name="pg70">
  <material name="pg70_grey"><color rgba="0.55 0.55 0.58 1"/></material>
  <material name="pg70_dark"><color rgba="0.2 0.2 0.22 1"/></material>

  <link name="pg70_body">
    <inertial>
      <origin xyz="0 0 0.0475" rpy="0 0 0"/>
      <mass value="1.4"/>
      <inertia ixx="0.00154" ixy="0" ixz="0" iyy="0.00200" iyz="0" izz="0.00144"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0475" rpy="0 0 0"/>
      <geometry><box size="0.090 0.065 0.095"/></geometry>
      <material name="pg70_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0475" rpy="0 0 0"/>
      <geometry><box size="0.090 0.065 0.095"/></geometry>
    </collision>
  </link>

  <joint name="pg70_finger_a_joint" type="prismatic">
    <parent link="pg70_body"/>
    <child link="pg70_finger_a"/>
    <origin xyz="0 0 0.095" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0.0" upper="0.034" effort="200" velocity="0.2"/>
    <dynamics damping="1.0" friction="0.0"/>
  </joint>
  <link name="pg70_finger_a">
    <contact>
      <lateral_friction value="1.0"/>
      <spinning_friction value="0.05"/>
    </contact>
    <inertial>
      <origin xyz="0.008 0 0.03" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3.5e-5" ixy="0" ixz="0" iyy="3.5e-5" iyz="0" izz="5e-6"/>
    </inertial>
    <!-- jaw (slide) -->
    <visual>
      <origin xyz="0.010 0 0.0075" rpy="0 0 0"/>
      <geometry><box size="0.020 0.030 0.015"/></geometry>
      <material name="pg70_dark"/>
    </visual>
    <collision>
      <origin xyz="0.010 0 0.0075" rpy="0 0 0"/>
      <geometry><box size="0.020 0.030 0.015"/></geometry>
    </collision>
    <!-- finger with its pad face at x = 0 -->
    <visual>
      <origin xyz="0.005 0 0.045" rpy="0 0 0"/>
      <geometry><box size="0.010 0.020 0.060"/></geometry>
      <material name="pg70_dark"/>
    </visual>
    <collision>
      <origin xyz="0.005 0 0.045" rpy="0 0 0"/>
      <geometry><box size="0.010 0.020 0.060"/></geometry>
    </collision>
  </link>

  <joint name="pg70_finger_b_joint" type="prismatic">
    <parent link="pg70_body"/>
    <child link="pg70_finger_b"/>
    <origin xyz="0 0 0.095" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.0" upper="0.034" effort="200" velocity="0.2"/>
    <dynamics damping="1.0" friction="0.0"/>
  </joint>
  <link name="pg70_finger_b">
    <contact>
      <lateral_friction value="1.0"/>
      <spinning_friction value="0.05"/>
    </contact>
    <inertial>
      <origin xyz="-0.008 0 0.03" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3.5e-5" ixy="0" ixz="0" iyy="3.5e-5" iyz="0" izz="5e-6"/>
    </inertial>
    <visual>
      <origin xyz="-0.010 0 0.0075" rpy="0 0 0"/>
      <geometry><box size="0.020 0.030 0.015"/></geometry>
      <material name="pg70_dark"/>
    </visual>
    <collision>
      <origin xyz="-0.010 0 0.0075" rpy="0 0 0"/>
      <geometry><box size="0.020 0.030 0.015"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.005 0 0.045" rpy="0 0 0"/>
      <geometry><box size="0.010 0.020 0.060"/></geometry>
      <material name="pg70_dark"/>
    </visual>
    <collision>
      <origin xyz="-0.005 0 0.045" rpy="0 0 0"/>
      <geometry><box size="0.010 0.020 0.060"/></geometry>
    </collision>
  </link>

  <joint name="pg70_tcp_joint" type="fixed">
    <parent link="pg70_body"/>
    <child link="pg70_tcp"/>
    <origin xyz="0 0 0.140" rpy="0 0 0"/>
  </joint>
  <link name="pg70_tcp">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/>
    </inertial>
  </link>
</robot>
