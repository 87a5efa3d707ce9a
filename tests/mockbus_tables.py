"""Shared constants and helpers of the mock-bus tests: the LEAP Hand's sixteen XC330 servos."""

from __future__ import annotations

from dynamixel_sdk import GroupSyncRead

from dexbot.servo.control_table import control_table

XC330 = 1240
"""Model number of the XC330-M288 (the LEAP Hand's servos)."""
A = {name: reg.address for name, reg in control_table(XC330).registers.items()}
"""Control-table address of each item [byte], from dynamixel-sdk's table."""
IDS = list(range(16))


def present_current_group(port, ph) -> GroupSyncRead:
    """A SYNC READ of Present Current .. Present Position (10 bytes) from all sixteen servos."""
    group = GroupSyncRead(port, ph, A["Present Current"], 10)
    for sid in IDS:
        group.addParam(sid)
    return group
