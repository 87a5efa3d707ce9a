# Grasp spec of configs/tilt_box_wrist_joints.yaml: `dexbot grasp
# configs/grasps/tilt_box_wrist_joints.yaml -o configs/tilt_box_wrist_joints.yaml` writes the task.
name: tilt_box_wrist_joints
description: |
  Issue 15, a hand on Dynamixel wrist joints (hardware/leap_wrist: two XM430-W350-T,
  pitch and roll, with the LEAP Hand attached under the flange by reference): lift_box's
  tripod holds its 100 g box in the air while the box turns 20° about the wrist's pitch
  axis in 1 s (rising 6–7 cm on the arc). The wrist joints are two more joints of one
  chain: Eq. 8 in units of each joint's torque cap makes the 2.7 N·m wrist the cheap way
  to turn the box, so the wrist pitches and the fingers keep their grasp; planned inside
  70 % of μ with at least 0.3 N per contact and planner.motion_weight 3, as lift_box.
hand:
  name: leap_wrist
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
  place: {object_face: +x, world_point_m: [0, 0, 0.05]}   # 5 cm above the table: in the air
object:
  name: box
  shape: box
  size_m: [0.06, 0.1, 0.04]
  mass_kg: 0.1
  friction: 0.8
  position_m: [0.125, 0.025, 0.09]   # hand-base frame: a guess; the grasp places the box
  free_position: true
grasp:   # drag_box_light's nominal pose; a tripod above the centre of mass (object -x is up)
  nominal_joint_angles_rad: {"1": 0.9, "2": 0.5, "3": 0.3, "5": 0.9, "6": 0.5, "7": 0.3,
                             "9": 0.9, "10": 0.5, "11": 0.3, "12": 1.3, "13": 0.3, "14": 0.3,
                             "15": 0.4}
  contacts:
    - {link: fingertip, face: +z, target_m: [-0.02, 0.022, 0.02], exact: [y],
       hand_point_m: [-0.010142221176, -0.0417175999736, 0.0145]}
    - {link: fingertip_2, face: +z, target_m: [-0.02, -0.022, 0.02], exact: [y],
       hand_point_m: [-0.010142221176, -0.0417175999736, 0.0145]}
    - {link: thumb_fingertip, face: -z, target_m: [-0.02, 0.0, -0.02], exact: [y],
       hand_point_m: [-0.010142221176, -0.0537175999736, -0.0145]}
trajectory:   # -20° about base y (the wrist pitch axis) through the wrist's origin, which is
  keyframes:  # pivot_m from the box's centre (object frame = base axes) at the grasp: up
    - {time_s: 0.2, offset_m: [0, 0, 0]}
    - {time_s: 1.2, rotation: {rpy_deg: [0, -20, 0]}, pivot_m: [-0.163573, 0.0, -0.133033]}
    - {time_s: 1.5, rotation: {rpy_deg: [0, -20, 0]}, pivot_m: [-0.163573, 0.0, -0.133033]}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7      # forces planned inside 70 % of μ (the servos realise less)
  min_normal_force_N: 0.3   # every contact at least 0.3 N
  motion_weight: 3          # Eq. 8 + w·Σ(q − q_prev)²: no far rolling of the tips
