# The paper's bimanual showcase (Liu 2009, Fig. 6; issue 15), as `dexbot grasp
# configs/grasps/bottle_twist.yaml` writes it (comments added): each hand's grasp from its own spec
# (bottle_twist_left.yaml, _right.yaml), the right wrist's keyframes following the lid
# (follow_joint: thread; docs/scenarios.md, "Several hands and objects").
name: bottle_twist
description: |
  A left LEAP Hand holds a 100 g bottle upright in the air with a tripod low on its side, palm up
  while a right LEAP Hand, palm down over it, turns the 20 g lid 100° on the bottle in 1.5 s
  (the arm turns the right wrist about the bottle's axis; the fingers keep their grasp). The
  lid sits on the bottle on a revolute joint with 0.02 N·m of friction: one Newton–Euler
  block per object in the window QP, the joint's reaction (force and the two torques it
  transmits) free in sign, its friction torque kinetic while the lid turns, so the right hand
  must overcome it and the left hand hold the bottle against it. Forces planned inside 70 %
  of μ with at least 0.3 N per contact.
hands:
  - role: left
    name: leap_hand_left
    base_position_m: [0.0935107, 0.0141445, 0.117614]
    base_orientation: {quat_wxyz: [0.707106781, 0.0, -0.707106781, 0.0]}   # palm up, under it
    grasp:
      joint_angles_rad:   # found by dexbot grasp (IK)
        "0": -0.044306
        "1": 0.869761
        "2": 0.515936
        "3": 0.318997
        "4": -0.117707
        "5": 0.886410
        "6": 0.434056
        "7": 0.306666
        "8": 0.000000
        "9": 0.890207
        "10": 0.493727
        "11": 0.296716
        "12": -1.387496
        "13": -0.355932
        "14": 0.319405
        "15": 0.486932
  - role: right
    name: leap_hand
    base_position_m: [-0.0964353, -0.0256788, 0.554564]
    base_orientation: {quat_wxyz: [0.707106781, 0.0, 0.707106781, 0.0]}   # palm down
    wrist:   # the arm turns the base about the bottle's axis (world z through the origin)
      mode: prescribed
      keyframes:
          - {time_s: 0.00, position_m: [-0.0964353, -0.0256788, 0.554564], orientation: {quat_wxyz: [0.707106781, 0, 0.707106781, 0]}}
          - {time_s: 0.15, position_m: [-0.09506577, -0.03035899, 0.554564], orientation: {quat_wxyz: [0.706895703, -0.0172761589, 0.706895703, 0.0172761589]}}
          - {time_s: 0.30, position_m: [-0.09021549, -0.04266535, 0.554564], orientation: {quat_wxyz: [0.704196612, -0.0640869121, 0.704196612, 0.0640869121]}}
          - {time_s: 0.45, position_m: [-0.08021028, -0.05937575, 0.554564], orientation: {quat_wxyz: [0.694581976, -0.132498598, 0.694581976, 0.132498598]}}
          - {time_s: 0.60, position_m: [-0.06399952, -0.07657172, 0.554564], orientation: {quat_wxyz: [0.674007585, -0.2138078, 0.674007585, 0.2138078]}}
          - {time_s: 0.75, position_m: [-0.04231631, -0.09037974, 0.554564], orientation: {quat_wxyz: [0.640856382, -0.298836239, 0.640856382, 0.298836239]}}
          - {time_s: 0.90, position_m: [-0.01782528, -0.09819077, 0.554564], orientation: {quat_wxyz: [0.597030002, -0.37888676, 0.597030002, 0.37888676]}}
          - {time_s: 1.05, position_m: [0.005763307, -0.09962907, 0.554564], orientation: {quat_wxyz: [0.547968503, -0.446912206, 0.547968503, 0.446912206]}}
          - {time_s: 1.20, position_m: [0.02500493, -0.09661222, 0.554564], orientation: {quat_wxyz: [0.50174228, -0.498251628, 0.50174228, 0.498251628]}}
          - {time_s: 1.35, position_m: [0.03756286, -0.09245647, 0.554564], orientation: {quat_wxyz: [0.467618104, -0.530408624, 0.467618104, 0.530408624]}}
          - {time_s: 1.50, position_m: [0.0420345, -0.09051115, 0.554564], orientation: {quat_wxyz: [0.454519478, -0.54167522, 0.454519478, 0.54167522]}}
    grasp:
      joint_angles_rad:   # found by dexbot grasp (IK)
        "0": -0.066926
        "1": 0.892700
        "2": 0.448123
        "3": 0.266943
        "4": 0.036668
        "5": 0.888209
        "6": 0.471561
        "7": 0.279558
        "8": 0.000000
        "9": 0.900000
        "10": 0.500000
        "11": 0.300000
        "12": 1.312912
        "13": 0.312108
        "14": 0.309680
        "15": 0.443065
objects:
  - name: bottle   # held still in the air (no trajectory: at rest)
    shape: cylinder
    radius_m: 0.03
    height_m: 0.2
    mass_kg: 0.1
    friction: 0.8
    position_m: [0.0, 0.0, 0.3]
  - name: lid   # turns on the bottle: its motion is the joint's
    shape: cylinder
    radius_m: 0.032
    height_m: 0.03
    mass_kg: 0.02
    friction: 0.8
    position_m: [0.0, 0.0, 0.415]
joints:
  - name: thread
    type: revolute
    parent: bottle
    child: lid
    axis: [0, 0, 1]   # the bottle's axis (bottle frame)
    point_m: [0, 0, 0.1]   # the bottle's top (bottle frame)
    friction_torque_Nm: 0.02
    angle_keyframes:   # the lid relative to the bottle, with the wrist's keyframes
      - {time_s: 0.00, angle_deg: 0}
      - {time_s: 0.15, angle_deg: 2.8}
      - {time_s: 0.30, angle_deg: 10.4}
      - {time_s: 0.45, angle_deg: 21.6}
      - {time_s: 0.60, angle_deg: 35.2}
      - {time_s: 0.75, angle_deg: 50}
      - {time_s: 0.90, angle_deg: 64.8}
      - {time_s: 1.05, angle_deg: 78.4}
      - {time_s: 1.20, angle_deg: 89.6}
      - {time_s: 1.35, angle_deg: 97.2}
      - {time_s: 1.50, angle_deg: 100}
planner:
  frame_rate_hz: 30
  window: 6
  contact_tolerance_m: 0.0003
  friction_margin: 0.7   # hand-contact forces planned inside μ·0.7 (configs/README.md)
  min_normal_force_N: 0.3   # every hand contact carries at least 0.3 N
  motion_weight: 3   # Eq. 8 + 3·Σ(q − q_prev)² in each hand's synthesis
