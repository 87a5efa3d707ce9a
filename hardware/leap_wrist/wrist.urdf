<?xml version="1.0"?>
<!-- dexbot: a two-joint Dynamixel wrist (two XM430-W350-T, pitch then roll) that carries the
     LEAP Hand. Only the wrist is here: servo_map.yaml attaches ../leap_hand/leap_hand.urdf
     under wrist_flange (dexbot.robot.compose), so the hand's description is referenced, not
     copied. Frames: z along the forearm (the LEAP base's z, towards the fingers), the pitch
     axis y (flexion, the LEAP base's y), the roll axis z (pronation). Masses: an XM430 82 g
     plus a 20 g bracket per link (ROBOTIS e-manual: 82 g, 28.5 x 46.5 x 34 mm). -->
<robot name="leap_wrist_dexbot">
  <link name="wrist_mount">
    <inertial>
      <origin xyz="0 0 -0.02" rpy="0 0 0" />
      <mass value="0.1" />
      <inertia ixx="2.8e-5" ixy="0" ixz="0" iyy="2.5e-5" iyz="0" izz="2.5e-5" />
    </inertial>
  </link>
  <joint name="wrist_pitch" type="revolute">
    <parent link="wrist_mount" />
    <child link="wrist_yoke" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.2" upper="1.2" effort="4.1" velocity="4.8" />
  </joint>
  <link name="wrist_yoke">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <mass value="0.102" />
      <inertia ixx="2.8e-5" ixy="0" ixz="0" iyy="2.5e-5" iyz="0" izz="2.5e-5" />
    </inertial>
  </link>
  <joint name="wrist_roll" type="revolute">
    <parent link="wrist_yoke" />
    <child link="wrist_flange" />
    <origin xyz="0 0 0.045" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-1.2" upper="1.2" effort="4.1" velocity="4.8" />
  </joint>
  <link name="wrist_flange">
    <inertial>
      <origin xyz="0 0 0.015" rpy="0 0 0" />
      <mass value="0.102" />
      <inertia ixx="2.8e-5" ixy="0" ixz="0" iyy="2.8e-5" iyz="0" izz="2.5e-5" />
    </inertial>
  </link>
</robot>
