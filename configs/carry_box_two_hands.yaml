# Two hands, one object (issue 15), as `dexbot grasp configs/grasps/carry_box_two_hands.yaml`
# writes it (comments added): each hand's grasp from its own spec (carry_box_two_hands_right.yaml,
# _left.yaml: the same box at the same world pose; docs/scenarios.md, "Several hands and objects").
name: carry_box_two_hands
description: |
  A right and a left LEAP Hand carry a 250 g box, 30 cm long, between them:
  each hand's thumb, index and middle fingertips pinch one end (the tripod of
  lift_box, 10 cm either side of the centre of mass), palms down, and together
  they lift it 3 cm in 1 s and hold it. Held at one end, the box's moment about
  one tripod is more than that hand's torque-capped fingers resist (the force
  LP with the joint torque caps is infeasible even at 50 g), so neither hand
  could hold it alone; the force planner shares the weight between the six
  contacts of both hands
  in one window QP, and each hand's synthesis realises its own contacts'
  forces. Forces planned inside 70 % of μ with at least 0.3 N per contact.
hands:
  - role: right
    name: leap_hand
    base_position_m: [-0.0948313, 0.072769, 0.266952]
    base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
    grasp:
      joint_angles_rad:   # found by dexbot grasp (IK)
        "0": -0.042688
        "1": 0.885999
        "2": 0.505961
        "3": 0.308032
        "4": -0.061720
        "5": 0.885963
        "6": 0.504568
        "7": 0.307158
        "8": -0.000021
        "9": 0.890207
        "10": 0.493727
        "11": 0.296716
        "12": 1.485418
        "13": 0.378200
        "14": 0.354166
        "15": 0.431958
  - role: left
    name: leap_hand_left
    base_position_m: [-0.0982637, -0.0848093, 0.248587]
    base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
    grasp:
      joint_angles_rad:   # found by dexbot grasp (IK)
        "0": -0.116044
        "1": 0.881246
        "2": 0.458327
        "3": 0.227900
        "4": -0.096827
        "5": 0.881742
        "6": 0.458862
        "7": 0.227877
        "8": -0.000087
        "9": 0.851661
        "10": 0.468722
        "11": 0.283407
        "12": -1.542114
        "13": -0.386399
        "14": 0.438724
        "15": 0.471541
object:
  name: box
  shape: box
  size_m: [0.06, 0.3, 0.04]   # box x is world down, y along the line between the hands
  mass_kg: 0.25
  friction: 0.8
  frame: world
  position_m: [0.0, 0.0, 0.12]
  orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}
trajectory:   # world frame: 3 cm up from 0.2 s to 1.2 s, then held
  frame: world
  keyframes:
    - {time_s: 0.2, position_m: [0.0, 0.0, 0.12]}
    - {time_s: 1.2, position_m: [0.0, 0.0, 0.15]}
    - {time_s: 1.5, position_m: [0.0, 0.0, 0.15]}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7   # hand-contact forces planned inside μ·0.7 (configs/README.md)
  min_normal_force_N: 0.3   # every hand contact carries at least 0.3 N
  motion_weight: 3   # Eq. 8 + 3·Σ(q − q_prev)² in each hand's synthesis
