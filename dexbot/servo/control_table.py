"""Control-table addresses, looked up in the dynamixel-sdk's bundled tables by model number.

Addresses and sizes come from `dynamixel_easy_sdk/control_table/<model>.model` through the SDK's
own `ControlTable` parser; the `[type info]` section (the raw position of zero radians, the
position range) and `[unit info]` (the velocity unit) are read from the same file.

Firmware: the SDK ships a second table for some models' newer firmware, `<model>_fw52.model`
(X330 firmware 52 and later: Indirect Data 1-20 at 208-227 instead of 224-243), which its own
parser never selects (it looks tables up by model number only). `control_table(model,
firmware_version)` picks it for a servo whose Firmware Version(6) is at least 52, parsing the
file's `[control table]` section the way the SDK's parser does.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from importlib.resources import files
from importlib.resources.abc import Traversable

from dynamixel_easy_sdk.control_table import ControlTable as _SdkControlTable

from dexbot.errors import UnknownServoModelError


@dataclass(frozen=True)
class Register:
    """One control-table item: its address and size [bytes]."""

    name: str
    address: int
    size: int


@dataclass(frozen=True)
class ControlTable:
    """The control table of one model, with the constants its file states."""

    model_number: int
    file_name: str
    registers: dict[str, Register]
    zero_position_raw: int
    min_position_raw: int
    max_position_raw: int
    velocity_unit_rad_s: float

    def __getitem__(self, name: str) -> Register:
        try:
            return self.registers[name]
        except KeyError:
            raise UnknownServoModelError(
                f"Register {name!r} is not in the control table of model {self.model_number} "
                f"({self.file_name}); it has: {sorted(self.registers)}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self.registers

    @property
    def ticks_per_rad(self) -> float:
        """Position ticks per radian."""
        return (self.max_position_raw - self.min_position_raw + 1) / (2.0 * math.pi)


def _sections(text: str) -> dict[str, list[list[str]]]:
    out: dict[str, list[list[str]]] = {}
    current = None
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
            out[current] = []
        elif current is not None:
            out[current].append(line.split("\t"))
    return out


FIRMWARE_TABLES = ((52, "_fw52"),)
"""(first firmware version, file-name suffix) of the SDK's tables for newer firmware."""


def _table_dir() -> Traversable:
    return files("dynamixel_easy_sdk") / "control_table"


def firmware_table_suffix(model_number: int, firmware_version: int | None) -> str:
    """The file-name suffix of the SDK table for this firmware ("" for the default table)."""
    if firmware_version is None:
        return ""
    stem = _SdkControlTable.getModelName(model_number).removesuffix(".model")
    for first, suffix in sorted(FIRMWARE_TABLES, reverse=True):
        if firmware_version >= first and (_table_dir() / f"{stem}{suffix}.model").is_file():
            return suffix
    return ""


@functools.cache
def control_table(model_number: int, firmware_version: int | None = None) -> ControlTable:
    """The control table of the model with this model number (e.g. 1240 for XC330-M288), for
    a servo with this Firmware Version(6) (None: the SDK's default table; module docstring)."""
    try:
        file_name = _SdkControlTable.getModelName(model_number)
        items = _SdkControlTable.getControlTable(model_number)
        suffix = firmware_table_suffix(model_number, firmware_version)
    except Exception as exc:  # the SDK raises its own DxlRuntimeError
        raise UnknownServoModelError(
            f"Model number {model_number} is not in dynamixel-sdk's bundled control tables ({exc})"
        ) from exc
    if suffix:
        file_name = file_name.removesuffix(".model") + suffix + ".model"
    text = (_table_dir() / file_name).read_text()
    sections = _sections(text)
    type_info = {row[0]: row[1] for row in sections.get("type info", [])[1:] if len(row) >= 2}
    unit_info = {row[0]: row for row in sections.get("unit info", [])[1:]}
    if suffix:  # the SDK's parser: rows "address<TAB>size<TAB>name" after the header row
        registers = {
            row[2]: Register(name=row[2], address=int(row[0]), size=int(row[1]))
            for row in sections.get("control table", [])[1:]
            if len(row) >= 3
        }
    else:
        registers = {
            name: Register(name=name, address=item.address, size=item.size)
            for name, item in items.items()
        }
    velocity_row = unit_info.get("Present Velocity")
    velocity_unit = float(velocity_row[1]) if velocity_row else 0.229 * 2 * math.pi / 60
    return ControlTable(
        model_number=model_number,
        file_name=file_name,
        registers=registers,
        zero_position_raw=int(type_info.get("value_of_zero_radian_position", 2048)),
        min_position_raw=int(type_info.get("value_of_min_radian_position", 0)),
        max_position_raw=int(type_info.get("value_of_max_radian_position", 4095)),
        velocity_unit_rad_s=velocity_unit,
    )
