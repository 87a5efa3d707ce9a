# Made by `dexbot grasp configs/grasps/lift_box_wrist.yaml` (grasp by IK):
# edit the spec and run it again.
name: lift_box_wrist
description: |
  Lift a 100 g box 3 cm in 1 s and hold it (Liu 2009, §6 Translate: lifting),
  palm down. The drag scenarios' input pose ("we also apply the same input pose
  to generate lifting motion") holds a box of their size in the air: index and
  middle fingertips on one 10 × 6 cm face, 22 mm either side of the centre of
  mass, the thumb's on the opposite face opposite their midpoint, all three
  12–13 mm above the centre of mass, so the box hangs below its contacts.
  Three point contacts not on one line resist a torque about every axis; a
  two-point pinch cannot (no torsional friction). Friction carries the weight,
  planned inside 70 % of μ with at least 0.3 N per contact, since the servos
  realise less than the planned grip; planner.motion_weight 3 keeps the tips
  from rolling far to keep their torques near the grasp's (configs/README.md).
hand:
  name: leap_hand
  base_position_m: [-0.0950658, -0.0272277, 0.22689]
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}
  wrist:
    mode: planned
    position_lower_m: [-0.02, -0.02, -0.02]
    position_upper_m: [0.02, 0.02, 0.15]
    max_speed_m_s: 0.3
    max_acceleration_m_s2: 3.0
    weight: 0.01
grasp:
  joint_angles_rad:   # found by dexbot grasp (IK)
    "0": -0.042614
    "1": 0.884648
    "2": 0.505128
    "3": 0.307617
    "4": -0.061634
    "5": 0.884610
    "6": 0.503737
    "7": 0.306744
    "8": 0.000000
    "9": 0.900000
    "10": 0.500000
    "11": 0.300000
    "12": 1.484750
    "13": 0.377680
    "14": 0.356731
    "15": 0.432993
object:
  name: box
  shape: box
  size_m: [0.06, 0.1, 0.04]
  mass_kg: 0.1
  friction: 0.8
  position_m: [0.14689, 0.0272277, 0.0950658]   # hand-base frame
trajectory:
  keyframes:
    - {time_s: 0.2, position_m: [0.14689, 0.0272277, 0.0950658]}
    - {time_s: 1.2, position_m: [0.0468896, 0.0272277, 0.0950658]}
    - {time_s: 1.5, position_m: [0.0468896, 0.0272277, 0.0950658]}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7   # hand-contact forces planned inside μ·0.7 (configs/README.md)
  min_normal_force_N: 0.3   # every hand contact carries at least 0.3 N
  motion_weight: 3   # Eq. 8 + 3·Σ(q − q_prev)² in the hand synthesis
