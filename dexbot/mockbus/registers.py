"""The control-table layout of an emulated servo: SDK addresses joined with the project's data.

Addresses and sizes come from dynamixel-sdk's bundled table of the model
(`dexbot.servo.control_table`, the table of the served firmware); initial values, access rights
and ranges from `registers.yaml` (the ROBOTIS e-manual), keyed by the SDK's item names. Indirect
Address/Data items, which the SDK table lists once ("Indirect Address 1"), are expanded to the
family's count, and the X430 family's second bank (Indirect Address 29-56 at 578, Data 29-56 at
634) is added from `registers.yaml`.
"""

from __future__ import annotations

import functools
import itertools
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dexbot.errors import ConfigError
from dexbot.servo.control_table import ControlTable, control_table
from dexbot.servo.specs import servo_spec

_DATA_FILE = Path(__file__).with_name("registers.yaml")
# Names the SDK tables use as aliases of other items (the "easy SDK" indirect helpers).
_ALIASES = {
    "Indirect Address Write",
    "Indirect Data Write",
    "Indirect Address Read",
    "Indirect Data Read",
}


@dataclass(frozen=True)
class Item:
    """One control-table item of an emulated servo."""

    name: str
    address: int
    size: int  # [bytes]
    writable: bool
    eeprom: bool
    default: int
    signed: bool
    range: tuple[int, int] | None  # inclusive write range, signed values where `signed`
    end: int = field(init=False, repr=False, compare=False)
    _struct: struct.Struct = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "end", self.address + self.size)
        code = {1: "b", 2: "h", 4: "i"}.get(self.size, "")
        fmt = "<" + (code.upper() if not self.signed else code) if code else f"<{self.size}s"
        object.__setattr__(self, "_struct", struct.Struct(fmt))

    def decode(self, raw: bytes) -> int:
        return int.from_bytes(raw, "little", signed=self.signed)

    def encode(self, value: int) -> bytes:
        """The item's bytes for `value`, wrapped into its size (two's complement if signed)."""
        bits = 8 * self.size
        return (int(value) & ((1 << bits) - 1)).to_bytes(self.size, "little")

    def wrap(self, value: int) -> int:
        """`value` wrapped into the item's size, as the item decodes it."""
        bits = 8 * self.size
        value = int(value) & ((1 << bits) - 1)
        if self.signed and value >= 1 << (bits - 1):
            value -= 1 << bits
        return value

    @property
    def struct_code(self) -> str:
        """The `struct` format code of the item (without byte order)."""
        return self._struct.format[1:]

    def pack_into(self, buffer: bytearray, value: int) -> None:
        """Store `value` (already within the item's range) into `buffer`."""
        self._struct.pack_into(buffer, self.address, value)


@dataclass(frozen=True)
class RegisterMap:
    """The full layout of one model: items by name and by address, and model constants."""

    model_name: str
    model_number: int
    firmware_version: int
    items: dict[str, Item]
    table_size: int  # bytes addressable by a read [bytes]
    baud_rates: dict[int, int]  # Baud Rate register value -> [bps]
    indirect: tuple[tuple[Item, Item], ...]  # (Indirect Address n, Indirect Data n), n = 1..
    source: str
    indirect_banks: tuple[tuple[int, int], ...] = ()
    """The Indirect Data banks' table spans [lo, hi), in address order."""

    def __getitem__(self, name: str) -> Item:
        try:
            return self.items[name]
        except KeyError:
            raise ConfigError(
                f"Item {name!r} is not in the emulated control table of {self.model_name}; "
                f"it has: {sorted(self.items)}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self.items

    @functools.cached_property
    def owner(self) -> tuple[Item | None, ...]:
        """For each address, the item that byte belongs to (None for reserved bytes)."""
        out: list[Item | None] = [None] * self.table_size
        for item in self.items.values():
            for a in range(item.address, item.end):
                out[a] = item
        return tuple(out)

    def baud_value(self, bps: int) -> int:
        """The Baud Rate register value of `bps`."""
        for value, rate in self.baud_rates.items():
            if rate == bps:
                return value
        raise ConfigError(
            f"{self.model_name} has no baud rate {bps} bps; it supports "
            f"{sorted(self.baud_rates.values())}"
        )


def _load() -> dict[str, Any]:
    try:
        data = yaml.safe_load(_DATA_FILE.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{_DATA_FILE} is not valid YAML: {exc}") from None
    if not isinstance(data, dict) or "families" not in data or "models" not in data:
        raise ConfigError(f"{_DATA_FILE}: expected top-level keys 'families' and 'models'")
    return data


@functools.cache
def register_map(model_number: int, firmware_version: int | None = None) -> RegisterMap:
    """The emulated control table of the model with this model number (e.g. 1240), as a servo
    with this Firmware Version(6) has it (None: the family's default firmware)."""
    spec = servo_spec(model_number)
    data = _load()
    models = data["models"]
    if spec.name not in models:
        raise ConfigError(
            f"{_DATA_FILE} has no register data for {spec.name}; it has: {sorted(models)}"
        )
    entry = models[spec.name]
    family = data["families"][entry["family"]]
    merged: dict[str, dict[str, Any]] = {k: dict(v) for k, v in family["items"].items()}
    for name, over in (entry.get("items") or {}).items():
        merged.setdefault(name, {}).update(over)
    firmware = int(family["firmware_version"]) if firmware_version is None else firmware_version
    versions = [int(v) for v in family.get("firmware_versions", [firmware])]
    if firmware not in versions:
        raise ConfigError(
            f"{spec.name}: firmware {firmware} is not emulated; expected one of {versions}"
        )
    table = control_table(model_number, firmware)
    eeprom_end = int(family["eeprom_end"])
    items: dict[str, Item] = {}
    indirect_addr = indirect_data = None
    for name, reg in table.registers.items():
        if name in _ALIASES:
            continue
        meta = merged.get(name, {})
        rng = meta.get("range")
        item = Item(
            name=name,
            address=reg.address,
            size=reg.size,
            writable=meta.get("access", "RW") == "RW",
            eeprom=reg.address < eeprom_end,
            default=int(meta.get("default", 0)),
            signed=bool(meta.get("signed", False)),
            range=(int(rng[0]), int(rng[1])) if rng else None,
        )
        if name == "Indirect Address 1":
            indirect_addr = item
        elif name == "Indirect Data 1":
            indirect_data = item
        else:
            items[name] = item
    items["Model Number"] = _with_default(items["Model Number"], model_number)
    items["Firmware Version"] = _with_default(items["Firmware Version"], firmware)
    banks: list[tuple[int, int, int]] = []  # (first Indirect Address, first Indirect Data, count)
    if indirect_addr is not None and indirect_data is not None:
        banks.append((indirect_addr.address, indirect_data.address, int(family["indirect_count"])))
        banks += [(int(b["address"]), int(b["data"]), int(b["count"]))
                  for b in family.get("indirect_more", [])]
        _check_banks(spec.name, table, banks)
    last_data = max((first + count - 1 for _, first, count in banks), default=0)
    indirect: list[tuple[Item, Item]] = []
    for address, first_data, count in banks:
        for k in range(count):
            n = len(indirect) + 1
            data_item = Item(f"Indirect Data {n}", first_data + k, 1, True, False, 0, False,
                             None)
            addr_item = Item(
                f"Indirect Address {n}",
                address + 2 * k,
                2,
                True,
                False,
                data_item.address,  # the e-manual's initial value: its own data byte
                False,
                (64, last_data),  # e-manual: 64 ~ the last Indirect Data byte of all banks
            )
            items[addr_item.name] = addr_item
            items[data_item.name] = data_item
            indirect.append((addr_item, data_item))
    _check_overlaps(spec.name, items)
    return RegisterMap(
        model_name=spec.name,
        model_number=model_number,
        firmware_version=firmware,
        items=items,
        table_size=max(item.end for item in items.values()),
        baud_rates={int(k): int(v) for k, v in family["baud_rates"].items()},
        indirect=tuple(indirect),
        source=str(entry.get("source", family["source"])),
        indirect_banks=tuple(sorted((first, first + count) for _, first, count in banks)),
    )


def _check_banks(model: str, table: ControlTable, banks: list[tuple[int, int, int]]) -> None:
    """The SDK's "Indirect Address Read"/"Indirect Data Read" (the easy SDK's read block) must
    start an entry of one bank, at the same entry of both (else registers.yaml is wrong)."""
    if "Indirect Address Read" not in table or "Indirect Data Read" not in table:
        return
    addr, data = table["Indirect Address Read"].address, table["Indirect Data Read"].address
    for first_addr, first_data, count in banks:
        k = data - first_data
        if 0 <= k < count and addr == first_addr + 2 * k:
            return
    raise ConfigError(
        f"Emulated control table of {model}: the SDK table's Indirect Address Read ({addr}) and "
        f"Indirect Data Read ({data}) are not an entry of the banks {banks} (registers.yaml)"
    )


def _with_default(item: Item, value: int) -> Item:
    return Item(
        item.name, item.address, item.size, item.writable, item.eeprom, value, item.signed,
        item.range,
    )


def _check_overlaps(model: str, items: dict[str, Item]) -> None:
    spans = sorted(items.values(), key=lambda it: it.address)
    for a, b in itertools.pairwise(spans):
        if b.address < a.end:
            raise ConfigError(
                f"Emulated control table of {model}: items {a.name!r} ({a.address}+{a.size}) and "
                f"{b.name!r} ({b.address}) overlap; expected disjoint items"
            )
