"""The control table of one emulated servo: its bytes, their decoded values, and READ.

`mem` holds the table as the servo's memory (little endian, laid out by
`registers.register_map`); `_values` the decoded value of every item a host can write (signed
where the item is), so the firmware reads its registers without decoding them; read-only present
values live in `mem` only and are packed there from `present.PresentTable` when a read touches
them and they are stale. READ goes through access plans (`access`): a slice of the table, or the
bytes the Indirect Addresses name, or the access error a read of an undefined byte gets.
"""

from __future__ import annotations

from dexbot.mockbus import protocol as p
from dexbot.mockbus.access import AccessPlans, ReadPlan, WritePlan
from dexbot.mockbus.present import PRESENT_ITEMS, HornState, ItemPacker, PresentTable
from dexbot.mockbus.registers import Item, RegisterMap


class ControlTable:
    """One servo's control table (module docstring).

    Args:
        regmap: the model's control-table layout.
        present: the present-value table of the servo's bank.
        index: the servo's row in `present` (its entry in the bank).
        horn: the physics state the present values come from.
    """

    def __init__(
        self, regmap: RegisterMap, present: PresentTable, index: int, horn: HornState
    ) -> None:
        self.map = regmap
        self.present = present
        self.index = index
        self.horn = horn
        self.mem = bytearray(regmap.table_size)
        self._values: dict[str, int] = {}
        self._refreshed_steps, self._refreshed_version = -1, -1
        self.plans = AccessPlans(regmap, self.mem)
        self._read_plans: dict[tuple[int, int], ReadPlan] = self.plans.reads
        self._write_plans: dict[tuple[int, int], WritePlan] = self.plans.writes
        self._indirect_addresses = frozenset(addr.name for addr, _ in regmap.indirect)
        present_items = tuple(regmap[name] for name in PRESENT_ITEMS)
        self._present_block = ItemPacker(present_items)
        self._baud_bps = 0  # the Baud Rate register's rate (kept by `_store`)
        # Read-only present values live in the table only (`get` decodes them from there), so
        # a refresh packs them without also updating `_values`.
        self._table_only: frozenset[str] = frozenset()
        if not any(item.writable for item in present_items):
            self._table_only = frozenset(PRESENT_ITEMS)

    # -- raw access ------------------------------------------------------------------------
    def _store(self, item: Item, value: int) -> None:
        value = item.wrap(value)
        item.pack_into(self.mem, value)
        name = item.name
        if name not in self._table_only:
            self._values[name] = value
        if name in self._indirect_addresses:
            self.plans.indirect_version += 1
        if name == "Baud Rate":  # (stored only here: a write of it waits in pending_baud)
            self._baud_bps = self.map.baud_rates.get(value, 0)

    def get(self, name: str) -> int:
        """The value of item `name` (signed where the item is)."""
        try:
            return self._values[name]
        except KeyError:
            item = self.map[name]  # raises ConfigError naming the items that exist
            return item.decode(bytes(self.mem[item.address : item.end]))

    # -- identity and bus settings ---------------------------------------------------------
    @property
    def servo_id(self) -> int:
        return self._values["ID"]

    @property
    def shadow_id(self) -> int:
        return self._values["Secondary(Shadow) ID"]

    @property
    def baud_bps(self) -> int:
        return self._baud_bps  # the Baud Rate register's [bps] (0: not a rate of the model)

    @property
    def return_delay_s(self) -> float:
        return self._values["Return Delay Time"] * 2e-6

    @property
    def status_return_level(self) -> int:
        return self._values["Status Return Level"]

    @property
    def torque_on(self) -> bool:
        return self._values["Torque Enable"] == 1

    @property
    def hardware_error(self) -> int:
        return self._values["Hardware Error Status"]

    def status_error(self, error: int = p.ERR_NONE) -> int:
        """The error byte of a status packet: `error` plus the Alert bit if a hardware error."""
        return error | (p.ERR_ALERT if self.hardware_error else 0)

    def ping_params(self) -> bytes:
        return self.get("Model Number").to_bytes(2, "little") + bytes(
            [self.get("Firmware Version")]
        )

    # -- reads -----------------------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """READ `length` bytes from `address`: (status error, data). A read that touches an
        undefined (reserved) byte, directly or through an Indirect Address, or runs past the
        table gets an access error (e-manual, Protocol 2.0 status errors: "read a value from an
        address that is ... not defined")."""
        plan = self._read_plans.get((address, length))
        if plan is None or (plan.key is not None and plan.key != self.plans.indirect_version):
            plan = self.plans.read_plan(address, length)
        if plan.error:
            return plan.error, b""
        if plan.refresh:
            self._refresh_present()
        if plan.pick is None:
            return p.ERR_NONE, bytes(self.mem[plan.lo : plan.hi])
        return p.ERR_NONE, bytes(plan.pick(self.mem))

    def _refresh_present(self) -> None:
        """Write the present values (from the physics and the servo model) into the table."""
        table = self.present
        steps, version = self.horn.steps, table.version
        if steps == self._refreshed_steps and version == self._refreshed_version:
            return
        self._refreshed_steps, self._refreshed_version = steps, version
        row = table.rows()[self.index]
        self._present_block.pack(self.mem, row)
        if not self._table_only:
            self._values.update(zip(PRESENT_ITEMS, row, strict=True))

