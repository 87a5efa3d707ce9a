"""How one servo serves a READ or a WRITE of (address, length): access plans.

A plan is made once per (address, length) from the control-table layout and the present
Indirect Addresses, and says everything about the access that does not depend on the data:
- READ: the error it always gets (access error: past the table, or a reserved byte touched
  directly or through an Indirect Address: e-manual, Protocol 2.0 status error 7), else the
  slice [lo, hi) of the table it returns or the bytes the Indirect Addresses name, and whether
  it touches present values (which are brought up to date first);
- WRITE: the error it always gets (access error as above; data length error: a write that
  covers only part of an item), else the items it stores in the order they are checked and
  applied, where each item's bytes are in the data, and how each value is checked
  (`CHECK_*`: its range only, a goal within its limit register, Goal Position, or the rules
  that depend on the item, `dexbot.mockbus.servo`).
A plan through Indirect Data keeps the version of the Indirect Addresses it was made with
(`key`; `AccessPlans.indirect_version` counts every store into an Indirect Address item) and is
made again when they differ. Indirect Data may lie in more than one bank (the X430 family's
1-28 at 224 and 29-56 at 634).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable

from dexbot.mockbus import protocol as p
from dexbot.mockbus.registers import Item, RegisterMap

GOALS = ("Goal PWM", "Goal Current", "Goal Velocity", "Goal Position")
GOAL_LIMITS = {"Goal PWM": "PWM Limit", "Goal Current": "Current Limit",
               "Goal Velocity": "Velocity Limit"}
"""The limit register each goal must stay within (±), besides Goal Position's own rules."""
CHECKED = frozenset({*GOALS, "Operating Mode", "Bus Watchdog"})
"""Items whose values are checked by rules beyond their range."""
SPECIAL_ITEMS = frozenset({"ID", "Baud Rate", "Torque Enable", "Bus Watchdog"})
"""Items whose write does more than store the value."""
CHECK_RANGE_ONLY, CHECK_GOAL, CHECK_GOAL_POSITION, CHECK_OTHER = 0, 1, 2, 3
MAX_PLANS = 256
"""Read/write plans kept per servo (by address and length) before the cache starts over."""


class ReadPlan:
    """How one READ (address, length) is served: an error, a slice [lo, hi) of the table, or
    `pick` (the bytes the Indirect Addresses name); `key` is the Indirect Addresses' version the
    plan was made with (None if it does not depend on them); `refresh`: present values first."""

    __slots__ = ("error", "hi", "key", "lo", "pick", "refresh")

    def __init__(
        self,
        error: int,
        key: int | None,
        refresh: bool,
        lo: int,
        hi: int,
        pick: Callable[[bytearray], tuple[int, ...]] | None,
    ) -> None:
        self.error, self.key, self.refresh = error, key, refresh
        self.lo, self.hi, self.pick = lo, hi, pick


class WritePlan:
    """What one WRITE (address, length) stores: the items in the order they are checked and
    applied, and for each the slice (or the picked offsets) of the data holding its bytes; or
    the error it always gets. `key` as for `ReadPlan`."""

    __slots__ = (
        "checks", "eeprom", "error", "frame", "goal_position", "goals", "goals_only",
        "indirect_addresses", "items", "key", "mode_index", "names", "not_writable", "packers",
        "parts", "special", "unpack", "watchdog",
    )

    def __init__(
        self,
        error: int,
        key: int | None,
        items: list[Item],
        offsets: list[list[int]],
        length: int = 0,
    ) -> None:
        self.error, self.key = error, key
        self.items = tuple(items)
        self.names = tuple(item.name for item in items)
        parts: list[tuple[str, int, int, Callable[[bytes], tuple[int, ...]] | None, bool]] = []
        for item, offs in zip(items, offsets, strict=True):
            lo = offs[0]
            if offs == list(range(lo, lo + len(offs))):
                parts.append((item.name, lo, lo + len(offs), None, item.signed))
            else:
                parts.append((item.name, 0, 0, operator.itemgetter(*offs), item.signed))
        self.parts = tuple(parts)
        # The data as one struct when the items' bytes follow one another in it and each is
        # a 1, 2 or 4-byte integer (the same values as `Item.decode` of each part).
        self.unpack: Callable[[bytes], tuple[int, ...]] | None = None
        flat = [o for offs in offsets for o in offs]
        if items and flat == list(range(length)) and all(it.size in (1, 2, 4) for it in items):
            self.unpack = struct.Struct("<" + "".join(it.struct_code for it in items)).unpack
        # (pack_into, address) of each item, to store its decoded value (in range already).
        self.packers = tuple((item._struct.pack_into, item.address) for item in items)
        names = {item.name for item in items}
        self.not_writable = any(not item.writable for item in items)
        self.eeprom = any(item.eeprom for item in items)
        self.special = bool(names & SPECIAL_ITEMS)
        self.frame = bool(names & {"Drive Mode", "Homing Offset"})
        self.goals = bool(names & set(GOALS))
        self.goal_position = "Goal Position" in names
        self.watchdog = "Bus Watchdog" in names
        self.goals_only = bool(items) and names <= set(GOALS)
        self.indirect_addresses = any(n.startswith("Indirect Address") for n in names)
        checks = []
        for item in items:
            if item.name not in CHECKED:
                kind = CHECK_RANGE_ONLY
            elif item.name in GOAL_LIMITS:
                kind = CHECK_GOAL
            elif item.name == "Goal Position":
                kind = CHECK_GOAL_POSITION
            else:
                kind = CHECK_OTHER
            checks.append((item, item.range, kind, GOAL_LIMITS.get(item.name, "")))
        self.checks = tuple(checks)
        self.mode_index = self.names.index("Operating Mode") if "Operating Mode" in names else -1

    def decode(self, data: bytes) -> tuple[int, ...]:
        """The items' values in `data` (signed where the item is), in plan order."""
        if self.unpack is not None:
            return self.unpack(data)
        return tuple(
            int.from_bytes(data[lo:hi] if pick is None else bytes(pick(data)), "little",
                           signed=signed)
            for _, lo, hi, pick, signed in self.parts
        )


class AccessPlans:
    """The read and write plans of one servo's control table `mem` (module docstring).

    `reads` and `writes` are the caches by (address, length): look a plan up there and call
    `read_plan`/`write_plan` when it is missing or its `key` is not None and differs from
    `indirect_version` (which the table's owner increments on every store into an Indirect
    Address item).
    """

    def __init__(self, regmap: RegisterMap, mem: bytearray) -> None:
        self.map = regmap
        self.mem = mem
        self.reads: dict[tuple[int, int], ReadPlan] = {}
        self.writes: dict[tuple[int, int], WritePlan] = {}
        self.present_span = (regmap["Realtime Tick"].address, regmap["Present Temperature"].end)
        """The table bytes present values occupy: [lo, hi)."""
        self.indirect_banks = regmap.indirect_banks
        self.indirect_version = 0
        self._address_of = {data.address: addr.address for addr, data in regmap.indirect}
        """Indirect Data byte -> the address of its Indirect Address item."""

    def through_indirect(self, address: int, end: int) -> bool:
        """Whether [address, end) touches an Indirect Data byte."""
        return any(address < hi and end > lo for lo, hi in self.indirect_banks)

    def effective(self, address: int, length: int) -> list[int]:
        """The address each byte of [address, address+length) really refers to (indirection)."""
        out = []
        address_of, mem = self._address_of, self.mem
        for a in range(address, address + length):
            target = address_of.get(a)
            out.append(a if target is None else mem[target] | (mem[target + 1] << 8))
        return out

    def read_plan(self, address: int, length: int) -> ReadPlan:
        """How a READ of [address, address+length) is served with the present Indirect
        Addresses: one slice of the table, or the bytes the Indirect Addresses name (cached)."""
        end = address + length
        owner = self.map.owner
        if length < 1 or address < 0 or end > self.map.table_size:
            plan = ReadPlan(p.ERR_ACCESS, None, False, 0, 0, None)
        elif not self.through_indirect(address, end):
            if any(owner[a] is None for a in range(address, end)):
                plan = ReadPlan(p.ERR_ACCESS, None, False, 0, 0, None)
            else:
                lo, hi = self.present_span
                plan = ReadPlan(p.ERR_NONE, None, address < hi and end > lo, address, end, None)
        else:
            targets = self.effective(address, length)
            key = self.indirect_version
            if any(not 0 <= t < len(owner) or owner[t] is None for t in targets):
                plan = ReadPlan(p.ERR_ACCESS, key, False, 0, 0, None)
            elif len(targets) == 1:
                t = targets[0]
                plan = ReadPlan(p.ERR_NONE, key, True, t, t + 1, None)
            else:
                plan = ReadPlan(p.ERR_NONE, key, True, 0, 0, operator.itemgetter(*targets))
        if len(self.reads) >= MAX_PLANS:
            self.reads.clear()
        self.reads[(address, length)] = plan
        return plan

    def write_plan(self, address: int, length: int) -> WritePlan:
        """Which items a WRITE of `length` bytes at `address` stores and where each item's bytes
        are in the data, with the present Indirect Addresses; or the error it always gets
        (access error: outside the table, a reserved byte; data length error: part of an item)
        (cached)."""
        end = address + length
        key = None
        owner = self.map.owner
        error = p.ERR_NONE
        items: list[Item] = []
        offsets: list[list[int]] = []
        if length < 1 or address < 0 or end > self.map.table_size:
            error = p.ERR_ACCESS
        elif not self.through_indirect(address, end):  # direct: items must tile [address, end)
            a = address
            while a < end:
                item = owner[a]
                if item is None:
                    error = p.ERR_ACCESS
                    break
                if item.address != a or item.end > end:
                    error = p.ERR_DATA_LENGTH
                    break
                items.append(item)
                offsets.append(list(range(a - address, item.end - address)))
                a = item.end
        else:  # through Indirect Data: each byte lands where its Indirect Address points
            key = self.indirect_version
            last: dict[int, int] = {}  # target address -> offset of the byte that lands there
            for k, a in enumerate(self.effective(address, length)):
                last[a] = k
            seen: dict[str, Item] = {}
            for a in last:
                target = owner[a] if 0 <= a < len(owner) else None
                if target is None:
                    error = p.ERR_ACCESS
                    break
                seen[target.name] = target
            if not error:
                for item in sorted(seen.values(), key=lambda it: it.address):
                    if any(a not in last for a in range(item.address, item.end)):
                        error = p.ERR_DATA_LENGTH
                        break
                    items.append(item)
                    offsets.append([last[a] for a in range(item.address, item.end)])
        if error:
            items, offsets = [], []
        plan = WritePlan(error, key, items, offsets, length)
        if len(self.writes) >= MAX_PLANS:
            self.writes.clear()
        self.writes[(address, length)] = plan
        return plan
