# Grasp spec of configs/carry_box_wrist.yaml: `dexbot grasp configs/grasps/carry_box_wrist.yaml
# -o configs/carry_box_wrist.yaml` writes the task (docs/scenarios.md, "Write your own task").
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
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
  place: {object_face: +x, world_point_m: [0, 0, 0.05]}   # 5 cm above the table: in the air
  wrist:        # the base's world pose, relative to the grasp's (offset_m: world axes)
    mode: prescribed
    keyframes:
      - {time_s: 0.2, offset_m: [0, 0, 0]}
      - {time_s: 1.2, offset_m: [0, 0.1, 0.05]}
      - {time_s: 1.5, offset_m: [0, 0.1, 0.05]}
object:
  name: box
  shape: box
  size_m: [0.06, 0.1, 0.04]
  mass_kg: 0.1
  friction: 0.8
  position_m: [0.125, 0.025, 0.09]   # hand-base frame: a guess; the grasp places the box
  free_position: true
grasp:   # lift_box's grasp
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
trajectory:   # the box moves with the wrist: the same offsets in the world frame
  frame: world
  keyframes:
    - {time_s: 0.2, offset_m: [0, 0, 0]}
    - {time_s: 1.2, offset_m: [0, 0.1, 0.05]}
    - {time_s: 1.5, offset_m: [0, 0.1, 0.05]}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7      # forces planned inside 70 % of μ (the servos realise less)
  min_normal_force_N: 0.3   # every contact at least 0.3 N
  motion_weight: 3          # Eq. 8 + w·Σ(q − q_prev)²: no far rolling of the tips
