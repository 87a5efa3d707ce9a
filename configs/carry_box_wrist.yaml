# Made by `dexbot grasp configs/grasps/carry_box_wrist.yaml` (grasp by IK):
# edit the spec and run it again.
name: carry_box_wrist
description: |
  A prescribed moving wrist (issue 15; Liu 2009's arm DOFs, §1, §6): the arm carries
  the hand 10 cm sideways and 5 cm up in 1 s while lift_box's tripod (index and middle
  fingertips on one 10 × 6 cm face of a 100 g box, the thumb's opposite their
  midpoint, palm down) holds the box in the air. The box's keyframes (world frame)
  follow the wrist's; the fingers feel the base's acceleration (Eq. 5 on a moving
  base) and keep the box's inertial wrench inside the planned cones (70 % of μ, at
  least 0.3 N per contact); planner.motion_weight 3 as lift_box.
hand:
  name: leap_hand
  base_position_m: [-0.0950658, -0.0272277, 0.22689]
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}
  wrist:
    mode: prescribed
    keyframes:
      - {time_s: 0.2, position_m: [-0.0950658, -0.0272277, 0.22689]}
      - {time_s: 1.2, position_m: [-0.0950658, 0.0727723, 0.27689]}
      - {time_s: 1.5, position_m: [-0.0950658, 0.0727723, 0.27689]}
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
  frame: world
  keyframes:
    - {time_s: 0.2, position_m: [0.0, 0.0, 0.08]}
    - {time_s: 1.2, position_m: [0.0, 0.1, 0.13]}
    - {time_s: 1.5, position_m: [0.0, 0.1, 0.13]}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7   # hand-contact forces planned inside μ·0.7 (configs/README.md)
  min_normal_force_N: 0.3   # every hand contact carries at least 0.3 N
  motion_weight: 3   # Eq. 8 + 3·Σ(q − q_prev)² in the hand synthesis
