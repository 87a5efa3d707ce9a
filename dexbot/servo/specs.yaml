# Electromechanical specifications of the supported Dynamixel models, from the ROBOTIS e-manual
# (https://emanual.robotis.com/docs/en/dxl/x/<model>/), specification table and control table.
# The SDK's bundled control tables hold addresses only, so these numbers are the project's own.
#
# stall_torque_Nm / stall_current_A / stall_voltage_V: the rated stall point at the recommended
#   voltage; torque_constant_Nm_per_A is derived as stall_torque / stall_current (a linear
#   approximation: the real torque-current curve bends near stall).
# current_unit_mA: the LSB of Goal/Present Current and Current Limit; null where the model has no
#   current sensing (then current modes are unavailable).
# current_limit_default_raw / current_limit_max_raw: Current Limit(38) initial value and the top of
#   its range, in current units.
# no_load_speed_rpm: at the recommended voltage.
# max_baud_bps: the fastest Baud Rate(8) option.
# sim_damping_Nm_s_per_rad / sim_frictionloss_Nm / sim_armature_kg_m2: defaults for a joint this
#   model drives in the simulated scene (MuJoCo joint damping, frictionloss, armature = reflected
#   rotor inertia); a servo map overrides them per joint (damping_Nm_s_per_rad, frictionloss_Nm,
#   armature_kg_m2). sim_source says where they come from. They are defaults, not identified
#   values: identify them on the real hand where the simulation must match it.
XC330-M288-T:
  model_number: 1240
  stall_torque_Nm: 0.93
  stall_current_A: 1.80
  stall_voltage_V: 5.0
  no_load_speed_rpm: 81
  current_unit_mA: 1.0
  current_limit_default_raw: 2352
  current_limit_max_raw: 2352
  position_resolution: 4096
  operating_modes: [0, 1, 3, 4, 5, 16]
  max_baud_bps: 4000000
  source: https://emanual.robotis.com/docs/en/dxl/x/xc330-m288/
  sim_damping_Nm_s_per_rad: 0.03
  sim_frictionloss_Nm: 0.001
  sim_armature_kg_m2: 0.0
  sim_source: MuJoCo Menagerie leap_hand/right_hand.xml (XC330-M288-T joints; it sets no armature)
XC330-M181-T:
  model_number: 1230
  stall_torque_Nm: 0.60
  stall_current_A: 1.80
  stall_voltage_V: 5.0
  no_load_speed_rpm: 129
  current_unit_mA: 1.0
  current_limit_default_raw: 2352
  current_limit_max_raw: 2352
  position_resolution: 4096
  operating_modes: [0, 1, 3, 4, 5, 16]
  max_baud_bps: 4000000
  source: https://emanual.robotis.com/docs/en/dxl/x/xc330-m181/
  sim_damping_Nm_s_per_rad: 0.03
  sim_frictionloss_Nm: 0.001
  sim_armature_kg_m2: 0.0
  sim_source: MuJoCo Menagerie leap_hand/right_hand.xml (XC330-M288-T joints), taken for the X330 family
XL330-M288-T:
  model_number: 1200
  stall_torque_Nm: 0.52
  stall_current_A: 1.47
  stall_voltage_V: 5.0
  no_load_speed_rpm: 103
  current_unit_mA: 1.0
  current_limit_default_raw: 1750
  current_limit_max_raw: 1750
  position_resolution: 4096
  operating_modes: [0, 1, 3, 4, 5, 16]
  max_baud_bps: 4000000
  source: https://emanual.robotis.com/docs/en/dxl/x/xl330-m288/
  sim_damping_Nm_s_per_rad: 0.03
  sim_frictionloss_Nm: 0.001
  sim_armature_kg_m2: 0.0
  sim_source: MuJoCo Menagerie leap_hand/right_hand.xml (XC330-M288-T joints), taken for the X330 family
XL330-M077-T:
  model_number: 1190
  stall_torque_Nm: 0.215
  stall_current_A: 1.47
  stall_voltage_V: 5.0
  no_load_speed_rpm: 383
  current_unit_mA: 1.0
  current_limit_default_raw: 1750
  current_limit_max_raw: 1750
  position_resolution: 4096
  operating_modes: [0, 1, 3, 4, 5, 16]
  max_baud_bps: 4000000
  source: https://emanual.robotis.com/docs/en/dxl/x/xl330-m077/
  sim_damping_Nm_s_per_rad: 0.03
  sim_frictionloss_Nm: 0.001
  sim_armature_kg_m2: 0.0
  sim_source: MuJoCo Menagerie leap_hand/right_hand.xml (XC330-M288-T joints), taken for the X330 family
XM430-W350-T:
  model_number: 1020
  stall_torque_Nm: 4.1
  stall_current_A: 2.3
  stall_voltage_V: 12.0
  no_load_speed_rpm: 46
  current_unit_mA: 2.69
  current_limit_default_raw: 1193
  current_limit_max_raw: 1193
  position_resolution: 4096
  operating_modes: [0, 1, 3, 4, 5, 16]
  max_baud_bps: 4500000
  source: https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/
  sim_damping_Nm_s_per_rad: 0.0
  sim_frictionloss_Nm: 0.1
  sim_armature_kg_m2: 0.1
  sim_source: ROBOTIS robotis_mujoco_menagerie open_manipulator_x.xml (XM430-W350-T joints; no damping)
XM430-W210-T:
  model_number: 1030
  stall_torque_Nm: 3.0
  stall_current_A: 2.3
  stall_voltage_V: 12.0
  no_load_speed_rpm: 77
  current_unit_mA: 2.69
  current_limit_default_raw: 1193
  current_limit_max_raw: 1193
  position_resolution: 4096
  operating_modes: [0, 1, 3, 4, 5, 16]
  max_baud_bps: 4500000
  source: https://emanual.robotis.com/docs/en/dxl/x/xm430-w210/
  sim_damping_Nm_s_per_rad: 0.1
  sim_frictionloss_Nm: 0.0
  sim_armature_kg_m2: 0.001
  sim_source: ROBEL's own D'Claw model (google-research/robel-scenes dclaw/assets/dependencies3xh.xml, XM430-W210-T joints; no friction loss)
XH430-W350-T:
  model_number: 1000
  stall_torque_Nm: 3.4
  stall_current_A: 1.3
  stall_voltage_V: 12.0
  no_load_speed_rpm: 30
  current_unit_mA: 2.69
  current_limit_default_raw: 648
  current_limit_max_raw: 648
  position_resolution: 4096
  operating_modes: [0, 1, 3, 4, 5, 16]
  max_baud_bps: 4500000
  source: https://emanual.robotis.com/docs/en/dxl/x/xh430-w350/
  sim_damping_Nm_s_per_rad: 0.0
  sim_frictionloss_Nm: 0.1
  sim_armature_kg_m2: 0.1
  sim_source: ROBOTIS robotis_mujoco_menagerie open_manipulator_x.xml (XM430-W350-T joints, same 353.5:1 gearbox; no damping)
