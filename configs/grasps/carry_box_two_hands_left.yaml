# Grasp spec of the left hand of configs/carry_box_two_hands.yaml, named by its task spec
# configs/grasps/carry_box_two_hands.yaml (`dexbot grasp` on that writes the task; on this
# spec alone, a one-hand task). docs/scenarios.md, "Several hands and objects".
name: carry_box_two_hands_left
hand:
  name: leap_hand_left
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
  place: {object_point_m: [0, 0, 0], world_point_m: [0, 0, 0.12]}   # the box centre 12 cm up
object:
  name: box
  shape: box
  size_m: [0.06, 0.3, 0.04]
  mass_kg: 0.25
  friction: 0.8
  position_m: [0.125, 0.105, 0.09]   # hand-base frame: a guess; the grasp places the box
  free_position: true
grasp:   # the right hand's grasp, thumb joints 12 and 13 negated (the left's mirror)
  nominal_joint_angles_rad: {"0": -0.042688, "1": 0.885999, "2": 0.505961, "3": 0.308032,
                             "4": -0.06172, "5": 0.885963, "6": 0.504568, "7": 0.307158,
                             "8": 0.0, "9": 0.890207, "10": 0.493727, "11": 0.296716,
                             "12": -1.485418, "13": -0.3782, "14": 0.354166, "15": 0.431958}
  contacts:
    - {link: fingertip, face: +z, target_m: [-0.0125, -0.122, 0.02], exact: [x, y]}
    - {link: fingertip_2, face: +z, target_m: [-0.0125, -0.078, 0.02], exact: [x, y]}
    - {link: thumb_fingertip, face: -z, target_m: [-0.0131, -0.1, -0.02], exact: [x, y]}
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
