# Grasp spec of the right hand of configs/bottle_twist.yaml, named by its task spec
# configs/grasps/bottle_twist.yaml (`dexbot grasp` on that writes the task; on this
# spec alone, a one-hand task). docs/scenarios.md, "Several hands and objects".
name: bottle_twist_right
hand:
  name: leap_hand
  base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
  place: {object_point_m: [0, 0, 0], world_point_m: [0, 0, 0.415]}   # the lid's centre
object:
  name: lid
  shape: cylinder
  radius_m: 0.032
  height_m: 0.03
  mass_kg: 0.02
  friction: 0.8
  position_m: [0.147, 0.027, 0.095]   # hand-base frame: a guess; the grasp places the lid
  orientation: {quat_wxyz: [0.707106781, 0.0, -0.707106781, 0.0]}   # its axis world up
  free_position: true
grasp:   # lift_box's tripod across the lid: index and middle on its +x rim, the thumb opposite
  nominal_joint_angles_rad: {"1": 0.9, "2": 0.5, "3": 0.3, "5": 0.9, "6": 0.5, "7": 0.3,
                             "9": 0.9, "10": 0.5, "11": 0.3, "12": 1.3, "13": 0.3, "14": 0.3,
                             "15": 0.4}
  contacts:
    - {link: fingertip, face: rim, target_m: [0.0232, 0.022, 0.005], exact: [z]}
    - {link: fingertip_2, face: rim, target_m: [0.0232, -0.022, 0.005], exact: [z]}
    - {link: thumb_fingertip, face: rim, target_m: [-0.032, 0.0, 0.005], exact: [z]}
trajectory:
  keyframes:
    - {time_s: 1.0, offset_m: [0, 0, 0]}
planner:
  frame_rate_hz: 30
  contact_tolerance_m: 0.0003
