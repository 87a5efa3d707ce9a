# Grasp spec of the right hand of configs/carry_box_two_hands.yaml, named by its task spec
# configs/grasps/carry_box_two_hands.yaml (`dexbot grasp` on that writes the task; on this
# spec alone, a one-hand task). docs/scenarios.md, "Several hands and objects".
name: carry_box_two_hands_right
hand:
  name: leap_hand
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
  place: {object_point_m: [0, 0, 0], world_point_m: [0, 0, 0.12]}   # the box centre 12 cm up
object:
  name: box
  shape: box
  size_m: [0.06, 0.3, 0.04]
  mass_kg: 0.25
  friction: 0.8
  position_m: [0.125, -0.075, 0.09]   # hand-base frame: a guess; the grasp places the box
  free_position: true
grasp:   # a tripod above the centre of mass (object -x is up)
  nominal_joint_angles_rad: {"1": 0.9, "2": 0.5, "3": 0.3, "5": 0.9, "6": 0.5, "7": 0.3,
                             "9": 0.9, "10": 0.5, "11": 0.3, "12": 1.3, "13": 0.3, "14": 0.3,
                             "15": 0.4}
  contacts:
    - {link: fingertip, face: +z, target_m: [-0.02, 0.122, 0.02], exact: [y],
       hand_point_m: [-0.010142221176, -0.0417175999736, 0.0145]}
    - {link: fingertip_2, face: +z, target_m: [-0.02, 0.078, 0.02], exact: [y],
       hand_point_m: [-0.010142221176, -0.0417175999736, 0.0145]}
    - {link: thumb_fingertip, face: -z, target_m: [-0.02, 0.1, -0.02], exact: [y],
       hand_point_m: [-0.010142221176, -0.0537175999736, -0.0145]}
trajectory:   # 30 mm along base -x (world up) from 0.2 s to 1.2 s
  keyframes:
    - {time_s: 0.2, offset_m: [0, 0, 0]}
    - {time_s: 1.2, offset_m: [-0.03, 0, 0]}
    - {time_s: 1.5, offset_m: [-0.03, 0, 0]}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7      # forces planned inside 70 % of μ (the servos realise less)
  min_normal_force_N: 0.3   # every contact at least 0.3 N
  motion_weight: 3          # Eq. 8 + w·Σ(q − q_prev)²: no far rolling of the tips
