# Control-table data of the emulated servos that dynamixel-sdk's bundled tables do not carry:
# initial values, access rights and value ranges, keyed by the SDK tables' item names. Addresses
# and sizes are NOT here: they come from the SDK's tables (dexbot.servo.control_table).
#
# Sources: the ROBOTIS e-manual control tables (github.com/ROBOTIS-GIT/emanual,
#   docs/en/dxl/x/xc330-m288.md, xl330-m288.md, xm430-w350.md; _includes/en/dxl/control_table_*.md).
# Keys per item:
#   access:  R or RW (default RW)
#   default: initial value after power-on / factory reset (default 0)
#   range:   [min, max] of a write, inclusive (signed items as signed values); omitted = any value
#            of the item's size. Ranges that depend on other items (Goal PWM/Current/Velocity/
#            Position, Bus Watchdog) are behaviour and live in dexbot/mockbus/servo.py.
#   signed:  true for two's-complement items
# Items are in the EEPROM area below `eeprom_end` (writable only with Torque Enable = 0).
# Indirect Address/Data: the first bank at the SDK table's "Indirect Address 1"/"Indirect Data 1"
# (`indirect_count` entries), further banks in `indirect_more` (addresses from the e-manual,
# checked against the SDK's "Indirect Address Read"/"Indirect Data Read" where those lie outside
# the first bank). `firmware_versions`: the Firmware Version(6) values a servo can be served with
# (the first is `firmware_version`, the default); the control table is the SDK's for that
# firmware (dexbot.servo.control_table).
# Per model, `family` names the base and `items` overrides it; an item the model's SDK table does
# not list is ignored. Values marked "family value" were not found in a model-specific table.

families:
  X330:
    source: https://emanual.robotis.com/docs/en/dxl/x/xc330-m288/
    eeprom_end: 64
    firmware_version: 46   # fast sync/bulk read need X330 firmware >= 46 (e-manual, Protocol 2.0);
                           # served by default, with the SDK's default tables
    firmware_versions: [46, 52]  # 52: the SDK's "_fw52" tables (Indirect Data 1-20 at 208-227,
                                 # the current e-manual's layout, instead of 224-243)
    indirect_count: 20     # Indirect Address/Data 1-20 (from the SDK's "Indirect Address 1",
                           # "Indirect Data 1"); each Indirect Address takes 64 .. its last data byte
    baud_rates: {0: 9600, 1: 57600, 2: 115200, 3: 1000000, 4: 2000000, 5: 3000000, 6: 4000000}
    items:
      Model Number: {access: R}
      Model Information: {access: R}
      Firmware Version: {access: R}
      ID: {default: 1, range: [0, 252]}
      Baud Rate: {default: 1, range: [0, 6]}
      Return Delay Time: {default: 250, range: [0, 254]}
      Drive Mode: {default: 0, range: [0, 13]}      # bits 0 reverse, 2 time-based profile, 3 torque on by goal update
      Operating Mode: {default: 3, range: [0, 16]}  # 0, 1, 3, 4, 5, 16 accepted (servo.py)
      Secondary(Shadow) ID: {default: 255, range: [0, 255]}
      Protocol Type: {default: 2, range: [2, 22]}
      Homing Offset: {default: 0, range: [-1044479, 1044479], signed: true}
      Moving Threshold: {default: 10, range: [0, 1023]}
      Temperature Limit: {default: 70, range: [0, 100]}
      Max Voltage Limit: {default: 70, range: [31, 70]}
      Min Voltage Limit: {default: 35, range: [31, 70]}
      PWM Limit: {default: 885, range: [0, 885]}
      Current Limit: {default: 2352, range: [0, 2352]}
      Velocity Limit: {default: 350, range: [0, 2047]}
      Max Position Limit: {default: 4095, range: [0, 4095]}
      Min Position Limit: {default: 0, range: [0, 4095]}
      PWM Slope: {default: 140, range: [1, 255]}
      Shutdown: {default: 52}
      Torque Enable: {default: 0, range: [0, 1]}
      LED: {default: 0, range: [0, 1]}
      Status Return Level: {default: 2, range: [0, 2]}
      Registered Instruction: {access: R}
      Hardware Error Status: {access: R}
      Velocity I Gain: {default: 1600, range: [0, 16383]}
      Velocity P Gain: {default: 50, range: [0, 16383]}
      Position D Gain: {default: 500, range: [0, 16383]}
      Position I Gain: {default: 0, range: [0, 16383]}
      Position P Gain: {default: 1100, range: [0, 16383]}
      Feedforward 2nd Gain: {default: 0, range: [0, 16383]}
      Feedforward 1st Gain: {default: 0, range: [0, 16383]}
      Bus Watchdog: {default: 0, signed: true}
      Goal PWM: {signed: true}
      Goal Current: {signed: true}
      Goal Velocity: {signed: true}
      Profile Acceleration: {default: 0, range: [0, 32767]}
      Profile Velocity: {default: 0, range: [0, 32767]}
      Goal Position: {signed: true}
      Realtime Tick: {access: R}
      Moving: {access: R}
      Moving Status: {access: R}
      Present PWM: {access: R, signed: true}
      Present Current: {access: R, signed: true}
      Present Velocity: {access: R, signed: true}
      Present Position: {access: R, signed: true}
      Velocity Trajectory: {access: R, signed: true}
      Position Trajectory: {access: R, signed: true}
      Present Input Voltage: {access: R}
      Present Temperature: {access: R}
  X430:
    source: https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/
    eeprom_end: 64
    firmware_version: 46   # fast sync/bulk read need X430 firmware >= 45
    firmware_versions: [46]
    indirect_count: 28     # Indirect Address/Data 1-28 at 168/224
    indirect_more:         # the second bank, 29-56 (e-manual; Protocol 2.0 only): the SDK tables'
      - {address: 578, data: 634, count: 28}  # "Indirect Address Read"/"Indirect Data Read";
                           # every Indirect Address of both banks takes 64 .. 661
    baud_rates: {0: 9600, 1: 57600, 2: 115200, 3: 1000000, 4: 2000000, 5: 3000000, 6: 4000000,
                 7: 4500000}
    items:
      Model Number: {access: R}
      Model Information: {access: R}
      Firmware Version: {access: R}
      ID: {default: 1, range: [0, 252]}
      Baud Rate: {default: 1, range: [0, 7]}
      Return Delay Time: {default: 250, range: [0, 254]}
      Drive Mode: {default: 0, range: [0, 13]}
      Operating Mode: {default: 3, range: [0, 16]}
      Secondary(Shadow) ID: {default: 255, range: [0, 255]}
      Protocol Type: {default: 2, range: [1, 2]}
      Homing Offset: {default: 0, range: [-1044479, 1044479], signed: true}
      Moving Threshold: {default: 10, range: [0, 1023]}
      Temperature Limit: {default: 80, range: [0, 100]}
      Max Voltage Limit: {default: 160, range: [60, 160]}
      Min Voltage Limit: {default: 95, range: [60, 160]}
      PWM Limit: {default: 885, range: [0, 885]}
      Current Limit: {default: 1193, range: [0, 1193]}
      Velocity Limit: {default: 350, range: [0, 1023]}
      Max Position Limit: {default: 4095, range: [0, 4095]}
      Min Position Limit: {default: 0, range: [0, 4095]}
      Shutdown: {default: 52}
      Torque Enable: {default: 0, range: [0, 1]}
      LED: {default: 0, range: [0, 1]}
      Status Return Level: {default: 2, range: [0, 2]}
      Registered Instruction: {access: R}
      Hardware Error Status: {access: R}
      Velocity I Gain: {default: 1920, range: [0, 16383]}
      Velocity P Gain: {default: 100, range: [0, 16383]}
      Position D Gain: {default: 0, range: [0, 16383]}
      Position I Gain: {default: 0, range: [0, 16383]}
      Position P Gain: {default: 800, range: [0, 16383]}
      Feedforward 2nd Gain: {default: 0, range: [0, 16383]}
      Feedforward 1st Gain: {default: 0, range: [0, 16383]}
      Bus Watchdog: {default: 0, signed: true}
      Goal PWM: {signed: true}
      Goal Current: {signed: true}
      Goal Velocity: {signed: true}
      Profile Acceleration: {default: 0, range: [0, 32767]}
      Profile Velocity: {default: 0, range: [0, 32767]}
      Goal Position: {signed: true}
      Realtime Tick: {access: R}
      Moving: {access: R}
      Moving Status: {access: R}
      Present PWM: {access: R, signed: true}
      Present Current: {access: R, signed: true}
      Present Velocity: {access: R, signed: true}
      Present Position: {access: R, signed: true}
      Velocity Trajectory: {access: R, signed: true}
      Position Trajectory: {access: R, signed: true}
      Present Input Voltage: {access: R}
      Present Temperature: {access: R}

# Keyed by the model names of dexbot/servo/specs.yaml.
models:
  XC330-M288-T:
    family: X330
    source: https://emanual.robotis.com/docs/en/dxl/x/xc330-m288/
    items: {}
  XC330-M181-T:
    family: X330   # family values (the XC330-M288 table); the e-manual lists the same layout
    source: https://emanual.robotis.com/docs/en/dxl/x/xc330-m181/
    items: {}
  XL330-M288-T:
    family: X330
    source: https://emanual.robotis.com/docs/en/dxl/x/xl330-m288/
    items:
      Current Limit: {default: 1750, range: [0, 1750]}
      Velocity Limit: {default: 445, range: [0, 2047]}
      Shutdown: {default: 53}
      Velocity P Gain: {default: 180, range: [0, 16383]}
      Position D Gain: {default: 0, range: [0, 16383]}
      Position P Gain: {default: 400, range: [0, 16383]}
  XL330-M077-T:
    family: X330   # XL330 values (the XL330-M288 table)
    source: https://emanual.robotis.com/docs/en/dxl/x/xl330-m077/
    items:
      Current Limit: {default: 1750, range: [0, 1750]}
      Velocity Limit: {default: 445, range: [0, 2047]}
      Shutdown: {default: 53}
      Velocity P Gain: {default: 180, range: [0, 16383]}
      Position D Gain: {default: 0, range: [0, 16383]}
      Position P Gain: {default: 400, range: [0, 16383]}
  XM430-W350-T:
    family: X430
    source: https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/
    items: {}
  XM430-W210-T:
    family: X430   # family values (the XM430-W350 table)
    source: https://emanual.robotis.com/docs/en/dxl/x/xm430-w210/
    items: {}
  XH430-W350-T:
    family: X430   # family values, with its own Current Limit (dexbot/servo/specs.yaml)
    source: https://emanual.robotis.com/docs/en/dxl/x/xh430-w350/
    items:
      Current Limit: {default: 648, range: [0, 648]}
