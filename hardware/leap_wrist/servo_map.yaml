# Servo map of the LEAP Hand (right) on a two-joint Dynamixel wrist: wrist.urdf (the wrist) with
# ../leap_hand/leap_hand.urdf attached under its flange (attach:, dexbot.robot.compose: the hand's
# description by reference). The 16 hand joints as in ../leap_hand/servo_map.yaml (XC330-M288-T,
# IDs 0-15); the wrist: two XM430-W350-T (4.1 N·m stall), IDs 16 and 17, on the same 4 Mbps bus,
# current-based position mode (5) like the hand (one mode for the whole chain), a 1.5 A current
# limit, and a stiff, damped position loop (P 3000, D 8000): the wrist pitch carries the hand's
# 0.11 kg·m² about its axis (with the servo's armature), on which ROBOTIS's default P 800, D 0
# swings at about 2 Hz (measured in simulation: the tilted box dropped, 22 mm; D 3000: 15 mm).
hand: leap_wrist_right
urdf: wrist.urdf
attach:   # the LEAP Hand under the wrist flange, 30 mm along the forearm
  - {urdf: ../leap_hand/leap_hand.urdf, parent_link: wrist_flange, xyz_m: [0, 0, 0.03],
     rpy_rad: [0, 0, 0]}
baud_rate_bps: 4000000
protocol_version: 2.0
# Largest normal force one hand contact may carry in the force planner [N] (Liu 2009, §4.1).
grip_force_limit_N: 30.0
defaults:
  model: XC330-M288-T
  operating_mode: 5
  current_limit_mA: 350
  position_p_gain: 600
  position_i_gain: 0
  position_d_gain: 200
  direction: 1
  zero_offset_ticks: 0
  return_delay_time_us: 0
joints:
  "0":  {id: 0, position_p_gain: 450, position_d_gain: 150}
  "1":  {id: 1}
  "2":  {id: 2}
  "3":  {id: 3}
  "4":  {id: 4, position_p_gain: 450, position_d_gain: 150}
  "5":  {id: 5}
  "6":  {id: 6}
  "7":  {id: 7}
  "8":  {id: 8, position_p_gain: 450, position_d_gain: 150}
  "9":  {id: 9}
  "10": {id: 10}
  "11": {id: 11}
  "12": {id: 12}
  "13": {id: 13}
  "14": {id: 14}
  "15": {id: 15}
  wrist_pitch: {id: 16, model: XM430-W350-T, current_limit_mA: 1500, position_p_gain: 3000,
                position_d_gain: 8000}
  wrist_roll:  {id: 17, model: XM430-W350-T, current_limit_mA: 1500, position_p_gain: 3000,
                position_d_gain: 8000}
# Soft limits narrower than the URDF's, per joint (optional): lower_rad, upper_rad,
# velocity_rad_s, torque_Nm. The hand's own safety margin for playback and planning.
soft_limits:
  default: {velocity_rad_s: 6.0}
# Frames the planner needs (fingertip reference points), by URDF link name.
fingertips: [index_tip_head, middle_tip_head, ring_tip_head, thumb_tip_head]
