# Task spec of configs/carry_box_two_hands.yaml: `dexbot grasp configs/grasps/carry_box_two_hands.yaml
# -o configs/carry_box_two_hands.yaml` solves each hand's grasp from its own spec and writes the
# whole task (docs/scenarios.md, "Several hands and objects").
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
  - {role: right, spec: carry_box_two_hands_right.yaml}
  - {role: left, spec: carry_box_two_hands_left.yaml}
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
  friction_margin: 0.7
  min_normal_force_N: 0.3
  motion_weight: 3
