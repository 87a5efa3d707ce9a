# Servo map of the LEAP Hand (left): which Dynamixel drives which URDF joint, and how it is set up.
# Facts from the LEAP Hand API (leap_hand_utils / main.py) as summarised in ../shared/hands/README.md:
# every joint is an XC330-M288-T, IDs 0-15 in joint-name order, 4 Mbps, current-based position
# mode (5), P gain 600, D gain 200 (x0.75 on the abduction joints 0/4/8), current limit ~350 mA.
#
# Angle convention: goal_ticks = zero_raw (2048, SDK table) + zero_offset_ticks
#                                + direction * q [rad] * 4096 / (2 pi)
# so q = 0 (the URDF's zero, fingers straight) is the servo's middle position, as on the real hand.
# The left hand: joint names "0"-"15", IDs 0-15 in joint-name order and direction +1 everywhere, as
# the public left URDF implies (the same names and order as the right; it mirrors the thumb's
# joints 12 and 13 in its own origins and limits, so its q is the servo's sense as on the right).
# See README.md beside this file for what to check on a real left hand before trusting it.
hand: leap_hand_left
urdf: leap_hand_left.urdf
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
# Soft limits narrower than the URDF's, per joint (optional): lower_rad, upper_rad,
# velocity_rad_s, torque_Nm. The hand's own safety margin for playback and planning.
soft_limits:
  default: {velocity_rad_s: 6.0}
# Frames the planner needs (fingertip reference points), by URDF link name.
fingertips: [index_tip_head, middle_tip_head, ring_tip_head, thumb_tip_head]
