"""Which WRITEs a servo refuses, with the status error the firmware gives (e-manual, Protocol 2.0
"Status Packet" error numbers and the X-series control tables):
- Access error (7): a read-only item, or an EEPROM item (address < 64) while Torque Enable is 1.
- Data range error (4): a value outside the item's range; a goal outside its limit register
  (Goal PWM/Current/Velocity within ±PWM/Current/Velocity Limit, Goal Position within the
  Min/Max Position Limit in position mode 3 and ±1,048,575 in modes 4 and 5); an Operating Mode
  the model does not support (current modes without current sensing); a Bus Watchdog beyond
  127; any goal write while the Bus Watchdog has expired.
(Undefined bytes and partial items are the access plan's errors, `dexbot.mockbus.access`.)
A refused write changes nothing.
"""

from __future__ import annotations

from dexbot.mockbus import protocol as p
from dexbot.mockbus.access import CHECK_GOAL, CHECK_OTHER, WritePlan
from dexbot.sim.servo_command import (
    MODE_CURRENT,
    MODE_CURRENT_POSITION,
    MODE_POSITION,
    SUPPORTED_MODES,
)

EXTENDED_POSITION_RANGE = 1_048_575
"""|Goal Position| limit in extended and current-based position modes [ticks] (e-manual)."""
WATCHDOG_MAX = 127
"""Largest Bus Watchdog value [20 ms units]; -1 is the firmware's own "expired" mark."""


def check_write(
    plan: WritePlan,
    vals: tuple[int, ...],
    values: dict[str, int],
    watchdog_expired: bool,
    has_current_sensing: bool,
) -> int:
    """The status error of writing `vals` (plan order) with the servo's present `values`
    (`ERR_NONE` when the write is taken)."""
    if plan.not_writable or (plan.eeprom and values["Torque Enable"] == 1):
        return p.ERR_ACCESS
    for k, (item, rng, kind, limit_name) in enumerate(plan.checks):
        value = vals[k]
        if rng is not None and not rng[0] <= value <= rng[1]:
            return p.ERR_DATA_RANGE
        if not kind:
            continue
        if kind == CHECK_OTHER:  # Operating Mode, Bus Watchdog
            if item.name == "Operating Mode":
                if value not in SUPPORTED_MODES or (
                    value in (MODE_CURRENT, MODE_CURRENT_POSITION) and not has_current_sensing
                ):
                    return p.ERR_DATA_RANGE
            elif not 0 <= value <= WATCHDOG_MAX:
                return p.ERR_DATA_RANGE
        elif watchdog_expired:  # a goal while the Bus Watchdog has expired
            return p.ERR_DATA_RANGE
        elif kind == CHECK_GOAL:
            limit = values[limit_name]
            if not -limit <= value <= limit:
                return p.ERR_DATA_RANGE
        elif (  # Goal Position: against the mode it is written with
            vals[plan.mode_index] if plan.mode_index >= 0 else values["Operating Mode"]
        ) == MODE_POSITION:
            if not values["Min Position Limit"] <= value <= values["Max Position Limit"]:
                return p.ERR_DATA_RANGE
        elif not -EXTENDED_POSITION_RANGE <= value <= EXTENDED_POSITION_RANGE:
            return p.ERR_DATA_RANGE
    return p.ERR_NONE
