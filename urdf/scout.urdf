<?xml version="1.0"?>
<!-- Super-Scout-like cart of the paper's fig. 1: round body, two driven wheels, two
     passive casters, a pan platform whose axis is Dx ahead of M (the middle of the
     wheel axis, origin of base_link), a camera offset by (a, b) in the pan frame
     and 16 ultrasonic sensors around the body. This file is the single source of
     truth for the robot's geometry: drivers.pybullet reads Dx, a, b, the camera
     height, the wheel radius and separation, the body radius and the sonar frames
     from it.
     camera_optical follows the paper: x_C down, y_C left, z_C along the pan direction. -->
<robot name="scout">
  <material name="grey"><color rgba="0.55 0.55 0.6 1"/></material>
  <material name="dark"><color rgba="0.1 0.1 0.1 1"/></material>
  <material name="blue"><color rgba="0.2 0.3 0.8 1"/></material>
  <link name="base_link">
    <!-- origin = M, on the wheel axis -->
    <inertial><origin xyz="0 0 0"/><mass value="16.0"/><inertia ixx="0.4" ixy="0" ixz="0" iyy="0.4" iyz="0" izz="0.4"/></inertial>
    <visual><origin xyz="0 0 0.16"/><geometry><cylinder radius="0.2" length="0.35"/></geometry><material name="grey"/></visual>
    <collision name="body"><origin xyz="0 0 0.16"/><geometry><cylinder radius="0.2" length="0.35"/></geometry></collision>
    <!-- passive casters, frictionless -->
    <collision name="caster_front"><origin xyz="0.15 0 -0.05"/><geometry><sphere radius="0.03"/></geometry></collision>
    <collision name="caster_rear"><origin xyz="-0.15 0 -0.047"/><geometry><sphere radius="0.03"/></geometry></collision>
    <contact><lateral_friction value="0.0"/><rolling_friction value="0.0"/><spinning_friction value="0.0"/></contact>
  </link>
  <!-- battery ahead of the axis: the COM sits 1.7 cm ahead of M, so the base rests on
       the wheels and the front caster (the rear one clears the floor by 3 mm): three
       contacts, a determinate load, a level camera -->
  <link name="battery">
    <inertial><origin xyz="0 0 0"/><mass value="4.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="battery_joint" type="fixed">
    <parent link="base_link"/><child link="battery"/>
    <origin xyz="0.085 0 0"/>
  </joint>
  <link name="wheel_left">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
    <visual><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.08" length="0.03"/></geometry><material name="dark"/></visual>
    <collision><geometry><sphere radius="0.08"/></geometry></collision>
    <contact><lateral_friction value="1.2"/></contact>
  </link>
  <joint name="wheel_left_joint" type="continuous">
    <parent link="base_link"/><child link="wheel_left"/>
    <origin xyz="0 0.18 0"/><axis xyz="0 1 0"/>
    <limit effort="20.0" velocity="12.0"/>
  </joint>
  <link name="wheel_right">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
    <visual><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.08" length="0.03"/></geometry><material name="dark"/></visual>
    <collision><geometry><sphere radius="0.08"/></geometry></collision>
    <contact><lateral_friction value="1.2"/></contact>
  </link>
  <joint name="wheel_right_joint" type="continuous">
    <parent link="base_link"/><child link="wheel_right"/>
    <origin xyz="0 -0.18 0"/><axis xyz="0 1 0"/>
    <limit effort="20.0" velocity="12.0"/>
  </joint>
  <link name="pan_link">
    <inertial><origin xyz="0 0 0"/><mass value="0.3"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.06" length="0.04"/></geometry><material name="blue"/></visual>
    <visual><origin xyz="0.025 0.01 0.09"/><geometry><box size="0.02 0.02 0.18"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="pan_joint" type="continuous">
    <parent link="base_link"/><child link="pan_link"/>
    <origin xyz="0.1 0 0.34"/><axis xyz="0 0 1"/>
    <limit effort="5.0" velocity="3.0"/>
  </joint>
  <link name="camera_link">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/></inertial>
    <visual><geometry><box size="0.03 0.08 0.04"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="pan_link"/><child link="camera_link"/>
    <origin xyz="0.05 0.02 0.18"/>
  </joint>
  <link name="camera_optical"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera_link"/><child link="camera_optical"/>
    <origin rpy="0 1.5707963267948966 0"/>
  </joint>
  <link name="sonar_0"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_0_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_0"/>
    <origin xyz="0.200000 0.000000 0.22" rpy="0 0 0.000000000"/>
  </joint>
  <link name="sonar_1"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_1_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_1"/>
    <origin xyz="0.184776 0.076537 0.22" rpy="0 0 0.392699082"/>
  </joint>
  <link name="sonar_2"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_2_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_2"/>
    <origin xyz="0.141421 0.141421 0.22" rpy="0 0 0.785398163"/>
  </joint>
  <link name="sonar_3"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_3_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_3"/>
    <origin xyz="0.076537 0.184776 0.22" rpy="0 0 1.178097245"/>
  </joint>
  <link name="sonar_4"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_4_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_4"/>
    <origin xyz="0.000000 0.200000 0.22" rpy="0 0 1.570796327"/>
  </joint>
  <link name="sonar_5"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_5_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_5"/>
    <origin xyz="-0.076537 0.184776 0.22" rpy="0 0 1.963495408"/>
  </joint>
  <link name="sonar_6"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_6_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_6"/>
    <origin xyz="-0.141421 0.141421 0.22" rpy="0 0 2.356194490"/>
  </joint>
  <link name="sonar_7"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_7_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_7"/>
    <origin xyz="-0.184776 0.076537 0.22" rpy="0 0 2.748893572"/>
  </joint>
  <link name="sonar_8"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_8_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_8"/>
    <origin xyz="-0.200000 0.000000 0.22" rpy="0 0 3.141592654"/>
  </joint>
  <link name="sonar_9"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_9_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_9"/>
    <origin xyz="-0.184776 -0.076537 0.22" rpy="0 0 3.534291735"/>
  </joint>
  <link name="sonar_10"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_10_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_10"/>
    <origin xyz="-0.141421 -0.141421 0.22" rpy="0 0 3.926990817"/>
  </joint>
  <link name="sonar_11"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_11_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_11"/>
    <origin xyz="-0.076537 -0.184776 0.22" rpy="0 0 4.319689899"/>
  </joint>
  <link name="sonar_12"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_12_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_12"/>
    <origin xyz="-0.000000 -0.200000 0.22" rpy="0 0 4.712388980"/>
  </joint>
  <link name="sonar_13"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_13_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_13"/>
    <origin xyz="0.076537 -0.184776 0.22" rpy="0 0 5.105088062"/>
  </joint>
  <link name="sonar_14"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_14_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_14"/>
    <origin xyz="0.141421 -0.141421 0.22" rpy="0 0 5.497787144"/>
  </joint>
  <link name="sonar_15"><inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial></link>
  <joint name="sonar_15_joint" type="fixed">
    <parent link="base_link"/><child link="sonar_15"/>
    <origin xyz="0.184776 -0.076537 0.22" rpy="0 0 5.890486225"/>
  </joint>
</robot>
