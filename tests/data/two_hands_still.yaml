# Two LEAP Hands (right and left) holding still beside a resting box and a bottle with its lid
# on a hinge: a task whose correct outcome is known (nothing moves), for validating a plan of
# several hands (tests/test_validate_multi.py).
name: two_hands_still
description: two hands hold still beside a box and a capped bottle resting on the table
hands:
  - role: right
    name: leap_hand
    base_position_m: [0.0, -0.22, 0.16]
    grasp: {joint_angles_rad: {"0": 0, "1": 0, "2": 0, "3": 0, "4": 0, "5": 0, "6": 0, "7": 0,
                               "8": 0, "9": 0, "10": 0, "11": 0, "12": 0, "13": 0, "14": 0,
                               "15": 0}}
  - role: left
    name: leap_hand_left
    base_position_m: [0.0, 0.22, 0.16]
    grasp: {joint_angles_rad: {"0": 0, "1": 0, "2": 0, "3": 0, "4": 0, "5": 0, "6": 0, "7": 0,
                               "8": 0, "9": 0, "10": 0, "11": 0, "12": 0, "13": 0, "14": 0,
                               "15": 0}}
objects:
  - name: box
    shape: box
    size_m: [0.04, 0.04, 0.04]
    mass_kg: 0.1
    friction: 0.8
    position_m: [0.12, 0.0, 0.02]
    trajectory:
      keyframes:
        - {time_s: 1.0, position_m: [0.12, 0.0, 0.02]}
  - name: bottle
    shape: cylinder
    radius_m: 0.03
    height_m: 0.12
    mass_kg: 0.3
    friction: 0.8
    position_m: [-0.08, 0.0, 0.06]
  - name: lid
    shape: cylinder
    radius_m: 0.032
    height_m: 0.02
    mass_kg: 0.02
    friction: 0.8
    position_m: [-0.08, 0.0, 0.13]
joints:
  - {name: thread, type: revolute, parent: bottle, child: lid, axis: [0, 0, 1],
     point_m: [0.0, 0.0, 0.07], friction_torque_Nm: 0.05,
     angle_keyframes: [{time_s: 1.0, angle_deg: 0}]}
