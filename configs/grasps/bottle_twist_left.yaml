# Grasp spec of the left hand of configs/bottle_twist.yaml, named by its task spec
# configs/grasps/bottle_twist.yaml (`dexbot grasp` on that writes the task; on this
# spec alone, a one-hand task). docs/scenarios.md, "Several hands and objects".
name: bottle_twist_left
hand:
  name: leap_hand_left
  base_orientation: {quat_wxyz: [0.707106781, 0.0, -0.707106781, 0.0]}   # palm up, under the bottle
  place: {object_point_m: [0, 0, 0], world_point_m: [0, 0, 0.3]}   # the bottle's centre
object:
  name: bottle
  shape: cylinder
  radius_m: 0.03
  height_m: 0.2
  mass_kg: 0.1
  friction: 0.8
  position_m: [0.187, 0.003, 0.095]   # hand-base frame: a guess; the grasp places the bottle
  orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # its axis world up
  free_position: true
grasp:   # the mirror of the lid's tripod: index and middle on the bottle's -x side
  nominal_joint_angles_rad: {"0": -0.042688, "1": 0.885999, "2": 0.505961, "3": 0.308032,
                             "4": -0.06172, "5": 0.885963, "6": 0.504568, "7": 0.307158,
                             "8": 0.0, "9": 0.890207, "10": 0.493727, "11": 0.296716,
                             "12": -1.485418, "13": -0.3782, "14": 0.354166, "15": 0.431958}
  contacts:
    - {link: fingertip, face: rim, target_m: [-0.0204, -0.022, -0.06], exact: [z]}
    - {link: fingertip_2, face: rim, target_m: [-0.0204, 0.022, -0.06], exact: [z]}
    - {link: thumb_fingertip, face: rim, target_m: [0.03, 0.0, -0.06], exact: [z]}
trajectory:
  keyframes:
    - {time_s: 1.0, offset_m: [0, 0, 0]}
planner:
  frame_rate_hz: 30
  contact_tolerance_m: 0.0003
