# Made by `dexbot grasp configs/grasps/tilt_box_wrist_joints.yaml` (grasp by IK):
# edit the spec and run it again.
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
  base_position_m: [-0.133033, -0.0297603, 0.243573]
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}
grasp:
  joint_angles_rad:   # found by dexbot grasp (IK)
    "0": -0.048311
    "1": 0.992641
    "2": 0.580228
    "3": 0.346514
    "4": -0.068611
    "5": 0.991395
    "6": 0.579275
    "7": 0.346307
    "8": 0.000000
    "9": 0.900000
    "10": 0.500000
    "11": 0.300000
    "12": 1.551098
    "13": 0.387724
    "14": 0.161523
    "15": 0.340332
    wrist_pitch: 0.119167
    wrist_roll: 0.017268
object:
  name: box
  shape: box
  size_m: [0.06, 0.1, 0.04]
  mass_kg: 0.1
  friction: 0.8
  position_m: [0.163573, 0.0297603, 0.133033]   # hand-base frame
trajectory:
  keyframes:
    - {time_s: 0.2, position_m: [0.163573, 0.0297603, 0.133033]}
    - {time_s: 1.2, position_m: [0.108209, 0.0297603, 0.180956], orientation: {quat_wxyz: [0.984807753, 0.0, -0.173648178, 0.0]}}
    - {time_s: 1.5, position_m: [0.108209, 0.0297603, 0.180956], orientation: {quat_wxyz: [0.984807753, 0.0, -0.173648178, 0.0]}}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7   # hand-contact forces planned inside μ·0.7 (configs/README.md)
  min_normal_force_N: 0.3   # every hand contact carries at least 0.3 N
  motion_weight: 3   # Eq. 8 + 3·Σ(q − q_prev)² in the hand synthesis
