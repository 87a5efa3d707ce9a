# Task spec of configs/bottle_twist.yaml: `dexbot grasp configs/grasps/bottle_twist.yaml -o
# configs/bottle_twist.yaml` solves each hand's grasp from its own spec and writes the whole task,
# the right wrist's keyframes made to follow the lid (docs/scenarios.md, "Several hands and objects").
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
  - {role: left, spec: bottle_twist_left.yaml}
  - role: right
    spec: bottle_twist_right.yaml
    wrist: {mode: prescribed, follow_joint: thread}   # the base turns with the lid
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
    angle_keyframes:   # a smoothstep, 100° in 1.5 s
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
  friction_margin: 0.7
  min_normal_force_N: 0.3
  motion_weight: 3
