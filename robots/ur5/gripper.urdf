<?xml version="1.0"?>
<!-- A two-finger parallel-jaw gripper for the UR5 flange (tool0).
     Frames: z points out of the flange, the fingers open along ±y.
     Each finger slides 0–40 mm, so the jaw opening is 0–80 mm (width = 2 q). -->
<robot name="parallel_gripper">
  <link name="gripper_base">
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.02"/></geometry>
    </visual>
    <visual>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><box size="0.05 0.13 0.05"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.02"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><box size="0.05 0.13 0.05"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0006" iyz="0" izz="0.001"/>
    </inertial>
  </link>

  <link name="gripper_left_finger">
    <visual>
      <origin xyz="0 0.008 0.035" rpy="0 0 0"/>
      <geometry><box size="0.02 0.016 0.07"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0.008 0.035" rpy="0 0 0"/>
      <geometry><box size="0.02 0.016 0.07"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.008 0.035" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="2.1e-5" ixy="0" ixz="0" iyy="2.2e-5" iyz="0" izz="2.7e-6"/>
    </inertial>
  </link>

  <link name="gripper_right_finger">
    <visual>
      <origin xyz="0 -0.008 0.035" rpy="0 0 0"/>
      <geometry><box size="0.02 0.016 0.07"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 -0.008 0.035" rpy="0 0 0"/>
      <geometry><box size="0.02 0.016 0.07"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.008 0.035" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="2.1e-5" ixy="0" ixz="0" iyy="2.2e-5" iyz="0" izz="2.7e-6"/>
    </inertial>
  </link>

  <link name="gripper_tcp"/>

  <joint name="gripper_left_joint" type="prismatic">
    <parent link="gripper_base"/>
    <child link="gripper_left_finger"/>
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.04" effort="100" velocity="0.2"/>
  </joint>

  <joint name="gripper_right_joint" type="prismatic">
    <parent link="gripper_base"/>
    <child link="gripper_right_finger"/>
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.04" effort="100" velocity="0.2"/>
    <mimic joint="gripper_left_joint" multiplier="1" offset="0"/>
  </joint>

  <!-- Between the finger pads, 15 mm above their tips. -->
  <joint name="gripper_tcp_joint" type="fixed">
    <parent link="gripper_base"/>
    <child link="gripper_tcp"/>
    <origin xyz="0 0 0.125" rpy="0 0 0"/>
  </joint>
</robot>
