"""The registers `SdkBus` configures: their ranges (checked before any port is opened), and
register access that checks what comes back (the SDK takes any status packet from the right
ID). The third layer of `SdkBus`."""

from __future__ import annotations

import math
import time
from typing import Any

from dynamixel_sdk import INST_READ

from dexbot.bus.sdk_layout import SdkLayout
from dexbot.bus.sdk_port import _result_error
from dexbot.errors import BusError, BusTimeoutError, ConfigError
from dexbot.servo import control_table
from dexbot.servo.control_table import ControlTable

REGISTER_RANGES: dict[str, tuple[int, int]] = {
    "Return Delay Time": (0, 254),
    "Drive Mode": (0, 13),
    "Homing Offset": (-1_044_479, 1_044_479),
    "Position P Gain": (0, 16_383),
    "Position I Gain": (0, 16_383),
    "Position D Gain": (0, 16_383),
    "Profile Acceleration": (0, 32_767),
    "Profile Velocity": (0, 32_767),
    "Bus Watchdog": (0, 127),
    "Status Return Level": (0, 2),
    "Torque Enable": (0, 1),
}
"""Ranges of the registers the driver configures, as the X-series e-manual control tables give
them (ROBOTIS e-manual, XC330-M288 / XM430-W350 control tables; the same for every X model).
dynamixel-sdk's tables hold no ranges; these belong with the servo tables (dexbot/servo) once
they carry ranges. Current Limit takes the model's maximum from dexbot's servo specs, the
position limits the SDK table's position range, Velocity Limit VELOCITY_LIMIT_MAX."""
VELOCITY_LIMIT_MAX = {"330": 2047, "430": 1023}
"""Velocity Limit(44) maximum [0.229 rpm] by X family (the digits of the model name; e-manual)."""
EEPROM_ITEMS = (
    "Return Delay Time",
    "Drive Mode",
    "Operating Mode",
    "Homing Offset",
    "Current Limit",
    "Velocity Limit",
    "Min Position Limit",
    "Max Position Limit",
)
"""Configured EEPROM items: written only where the servo's value differs (EEPROM wear)."""


class SdkRegisters(SdkLayout):
    """The register layer of `SdkBus`: what configuration writes, and register access."""

    def _planned_settings(self) -> list[list[tuple[str, int, bool]]]:
        """Per servo, (register, value, signed) of everything `connect` configures, each
        checked against the register's size and range; ConfigError names the first bad one."""
        lim = self.hand.limits
        out = []
        problems = []
        for j, servo in enumerate(self.hand.servos):
            table = control_table(servo.spec.model_number)
            wanted: list[tuple[str, int, bool]] = [
                ("Return Delay Time", round(servo.return_delay_time_us / 2), False),
                ("Drive Mode", 0, False),
                ("Operating Mode", self.mode.operating_mode, False),
                ("Homing Offset", 0, True),
            ]
            if self.mode.writes_current:
                wanted.append(("Current Limit", int(self.codec.current_limit_raw[j]), False))
            vlim = math.floor(lim.velocity_rad_s[j] / self.hand.units.velocity_unit_rad_s[j])
            wanted.append(("Velocity Limit", vlim, False))
            if table.min_position_raw <= self.codec.tick_min[j] and (
                self.codec.tick_max[j] <= table.max_position_raw
            ):
                wanted += [
                    ("Min Position Limit", int(self.codec.tick_min[j]), False),
                    ("Max Position Limit", int(self.codec.tick_max[j]), False),
                ]
            wanted += [
                ("Position P Gain", int(servo.position_p_gain), False),
                ("Position I Gain", int(servo.position_i_gain), False),
                ("Position D Gain", int(servo.position_d_gain), False),
                ("Profile Acceleration", 0, False),
                ("Profile Velocity", 0, False),
                ("Bus Watchdog", self._watchdog_units(), True),
            ]
            for name, value, signed in wanted:
                why = self._out_of_range(servo, table, name, value, signed)
                if why:
                    problems.append(
                        f"servo ID {servo.servo_id} (joint {servo.joint!r}): {name} = {value} {why}"
                    )
            out.append(wanted)
        if problems:
            raise ConfigError(
                f"hand {self.hand.name!r}: configuration refused before opening "
                f"{self.config.port}: " + "; ".join(problems)
            )
        return out

    def _out_of_range(
        self, servo: Any, table: ControlTable, name: str, value: int, signed: bool
    ) -> str:
        """Why `value` cannot go to register `name` of this servo ("" if it can)."""
        if name not in table:
            return f"has no register in the {table.file_name} control table"
        size = table[name].size
        lo, hi = (
            (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1)
            if signed
            else (0, (1 << (8 * size)) - 1)
        )
        source = f"{size}-byte register"
        if name in REGISTER_RANGES:
            lo, hi = REGISTER_RANGES[name]
            source = "the X-series e-manual range"
        elif name == "Current Limit" and servo.spec.current_limit_max_raw is not None:
            lo, hi = 0, int(servo.spec.current_limit_max_raw)
            source = f"{servo.spec.name}'s range"
        elif name in ("Min Position Limit", "Max Position Limit"):
            lo, hi = table.min_position_raw, table.max_position_raw
            source = f"the {table.file_name} position range"
        elif name == "Velocity Limit":
            family = next((f for f in VELOCITY_LIMIT_MAX if f in servo.spec.name), None)
            if family is not None:
                lo, hi = 0, VELOCITY_LIMIT_MAX[family]
                source = f"the X{family} e-manual range"
        elif name == "Operating Mode" and value not in servo.spec.operating_modes:
            modes = list(servo.spec.operating_modes)
            return f"is not one of {servo.spec.name}'s operating modes {modes}"
        if not lo <= value <= hi:
            return f"outside {lo}..{hi} ({source})"
        return ""

    def _write_reg(self, sid: int, name: str, value: int) -> None:
        reg = self.table[name]
        data = int(value) & ((1 << (8 * reg.size)) - 1)
        what = f"servo ID {sid}: write {name}({reg.address}) = {value}"
        self._write_bytes(sid, reg.address, data.to_bytes(reg.size, "little"), what)

    def _write_bytes(self, sid: int, address: int, data: bytes, what: str) -> None:
        """WRITE `data` at `address` of servo `sid` (the packet of the SDK's write{1,2,4}Byte
        helpers for 1, 2, 4 bytes), retried when its status packet is lost: writing the same
        bytes again is idempotent (`config.write_attempts` in all)."""
        attempts = max(1, self.config.write_attempts)
        for attempt in range(attempts):
            result, error = self._call(
                what, self.ph.writeTxRx, self.port, sid, address, len(data), list(data)
            )
            exc = _result_error(what, result, error, self.ph)
            if exc is None:
                return
            if not isinstance(exc, BusTimeoutError) or attempt == attempts - 1:
                if attempts > 1 and isinstance(exc, BusTimeoutError):
                    raise BusTimeoutError(f"{exc} after {attempts} attempts") from None
                raise exc
            self._call("drain", self._port().clearPort)

    def _read_bytes(self, sid: int, address: int, length: int, what: str) -> bytes:
        """READ `length` bytes at `address` of servo `sid`, checking the reply's length.

        The SDK's read helpers take the first status packet from the servo's ID, whatever its
        length: a late status of an earlier instruction would be read as register bytes (its
        CRC). Here a reply of the wrong length, or none, is dropped, the input drained, and the
        read tried again (up to 3 times).
        """
        port = self._port()
        tx = [0] * 14
        tx[4], tx[5], tx[6], tx[7] = sid, 7, 0, INST_READ
        tx[8], tx[9], tx[10], tx[11] = address & 0xFF, address >> 8, length & 0xFF, length >> 8
        stale = 0
        for attempt in range(3):
            rx, result, error = self._call(what, self.ph.txRxPacket, port, list(tx))
            exc = _result_error(what, result, error, self.ph)
            if isinstance(exc, BusTimeoutError) and attempt < 2:
                self._call("drain", port.clearPort)  # a lost status: reads are idempotent
                continue
            if exc is not None:
                raise exc
            if rx is not None and rx[5] | (rx[6] << 8) == length + 4:
                return bytes(rx[9 : 9 + length])
            stale += 1
            time.sleep(0.005)
            self._call("drain", port.clearPort)
        raise BusError(
            f"{what}: {stale} replies of the wrong length (late replies to earlier instructions?)"
        )

    def _read_reg(self, sid: int, name: str, signed: bool = False) -> int:
        reg = self.table[name]
        what = f"servo ID {sid}: read {name}({reg.address})"
        data = self._read_bytes(sid, reg.address, reg.size, what)
        value = int.from_bytes(data, "little", signed=signed)
        return value

    def _ensure(self, sid: int, name: str, value: int, signed: bool = False) -> bool:
        """Write `name` only if it differs (EEPROM wear); verify; True if it changed."""
        if self._read_reg(sid, name, signed) == value:
            return False
        self._write_reg(sid, name, value)
        found = self._read_reg(sid, name, signed)
        if found != value:
            raise BusError(
                f"servo ID {sid}: {name} reads {found} after writing {value}; expected {value}"
            )
        return True
