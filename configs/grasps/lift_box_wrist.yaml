# Grasp spec of configs/lift_box.yaml: `dexbot grasp configs/grasps/lift_box.yaml
# -o configs/lift_box.yaml` writes the task (docs/scenarios.md, "Write your own task").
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
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
  place: {object_face: +x, world_point_m: [0, 0, 0.05]}   # 5 cm above the table: in the air
  wrist:
    mode: planned
    position_lower_m: [-0.02, -0.02, -0.02]
    position_upper_m: [0.02, 0.02, 0.15]
    max_speed_m_s: 0.3
    max_acceleration_m_s2: 3.0
    weight: 0.01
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
trajectory:
  keyframes:
    - {time_s: 0.2, offset_m: [0, 0, 0]}
    - {time_s: 1.2, offset_m: [-0.10, 0, 0]}
    - {time_s: 1.5, offset_m: [-0.10, 0, 0]}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7      # forces planned inside 70 % of μ (the servos realise less)
  min_normal_force_N: 0.3   # every contact at least 0.3 N
  motion_weight: 3          # Eq. 8 + w·Σ(q − q_prev)²: no far rolling of the tips
