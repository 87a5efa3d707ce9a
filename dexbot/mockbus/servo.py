"""One emulated Dynamixel X servo: its control table and how the firmware behaves around it.

The control table is a byte array laid out by `registers.register_map`; READ and WRITE go
through access plans (`access`), a WRITE through the firmware's checks (`rules`: access and
data range errors; a rejected write changes nothing), and what the registers command reaches
the servo model through `command.BankEntry`; present values come from `present.PresentTable`.
Indirect Data bytes read and write the item their Indirect Address names.

Register frame versus the horn (the servo model's *actual* frame, `dexbot.sim.servo_model`):
    Present Position = s·A + c + Homing Offset,  s = +1, c = 0 (normal)  or  s = -1, c = 4096
(Drive Mode bit 0, reverse); velocity, current and PWM take the sign s. The e-manual says only
that reverse mode inverts the direction and that the Homing Offset's sign is not reversed; the
mirror constant 4096 (about the centre, 2048 -> 2048) is this model's choice.

Behaviour besides the registers: Torque Enable locks the EEPROM and cannot turn on while a
shutdown error is latched (only REBOOT clears it); Hardware Error Status latches input voltage,
overheating and overload errors and turns torque off where Shutdown selects them; Bus Watchdog
stops the servo when no instruction arrived for its time while torque is on (register reads -1,
goal writes get a data range error until 0 is written); Drive Mode bit 3 turns torque on with a
goal write; REBOOT restores the RAM area to its initial values and leaves the servo deaf for
BOOT_TIME_S; FACTORY RESET restores EEPROM; CLEAR brings Present Position within one turn.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from dexbot.mockbus import protocol as p
from dexbot.mockbus.access import WritePlan
from dexbot.mockbus.command import BankEntry, Frame, goals_only
from dexbot.mockbus.present import HornState, PresentTable
from dexbot.mockbus.registers import RegisterMap
from dexbot.mockbus.rules import check_write
from dexbot.mockbus.table import ControlTable
from dexbot.servo.facts import HW_INPUT_VOLTAGE, HW_OVERHEATING, HW_OVERLOAD, WATCHDOG_UNIT_S
from dexbot.servo.specs import ServoSpec
from dexbot.sim.servo_command import (
    MODE_CURRENT,
    MODE_CURRENT_POSITION,
    MODE_EXTENDED_POSITION,
    MODE_POSITION,
    MODE_PWM,
    MODE_VELOCITY,
)
from dexbot.sim.servo_model import ServoBank

REVERSE_MIRROR_TICKS = 4096
BOOT_TIME_S = 0.5
"""How long a servo stays deaf after REBOOT while its firmware starts [s]. The e-manual gives
no figure for the X series (none found in its Protocol 2.0 or XC330 pages): 0.5 s is this
model's choice, to be replaced by a measurement on a real XC330 (ping every millisecond after
the REBOOT status)."""


@dataclass
class PendingWrite:
    """A REG WRITE waiting for ACTION."""

    address: int
    data: bytes


class EmulatedServo(ControlTable):
    """One servo on the emulated bus: its control table (`table.ControlTable`: the bytes, READ)
    and its firmware (WRITE and the other instructions, the bank entry it drives, protection).

    Args:
        regmap: the model's control-table layout.
        spec: the model's electromechanical specification.
        bank: the servo bank whose entry `index` this servo commands.
        index: the servo's entry in `bank` (and in `horn`).
        horn: the physics state the present values come from.
        eeprom: initial EEPROM values by item name (ID, Baud Rate, Return Delay Time ...), as if
            written before power-on; they survive REBOOT but not FACTORY RESET.
        present: the present-value table shared by the servos of `bank` (default: its own).
        clock: the servo's own time [s] for its Bus Watchdog and boot (default: the horn's
            simulated time).
    """

    def __init__(
        self,
        regmap: RegisterMap,
        spec: ServoSpec,
        bank: ServoBank,
        index: int,
        horn: HornState,
        eeprom: dict[str, int] | None = None,
        present: PresentTable | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        current_unit_A = spec.current_unit_A if spec.has_current_sensing else 1e-3
        present = present or PresentTable(bank, horn, [current_unit_A] * bank.n)
        super().__init__(regmap, present, index, horn)
        self.clock: Callable[[], float] = clock or (lambda: float(horn.time))
        self.booting_until = -math.inf  # own time [s] until which a REBOOT keeps it deaf
        self.spec = spec
        self.bank = bank
        self._frame_cache: Frame | None = None
        self.entry = BankEntry(bank, index, present, current_unit_A)
        self.input_voltage_V = spec.stall_voltage_V
        self.pending: PendingWrite | None = None
        self.last_instruction_time = 0.0
        self.watchdog_expired = False
        self.pending_id: int | None = None
        self.pending_baud: int | None = None
        self._turns = 0  # whole turns removed by CLEAR [turns]
        for item in regmap.items.values():
            self._store(item, item.default)
        for name, value in (eeprom or {}).items():
            item = regmap[name]
            if not item.eeprom:
                raise ValueError(f"{name!r} is a RAM item; only EEPROM items survive power-on")
            self._store(item, value)
        self.power_on()

    def set(self, name: str, value: int) -> None:
        """Store `value` in item `name` without checks or side effects (test set-up, internals)."""
        self._store(self.map[name], value)
        self._frame_cache = None
        self.sync_command()

    def apply_deferred(self) -> None:
        """Take on a new ID or baud rate written by the last instruction (after its reply)."""
        if self.pending_id is not None:
            self._store(self.map["ID"], self.pending_id)
            self.pending_id = None
        if self.pending_baud is not None:
            self._store(self.map["Baud Rate"], self.pending_baud)
            self.pending_baud = None

    # -- frames ----------------------------------------------------------------------------
    def _frame(self) -> Frame:
        """(s, c, homing offset) of Present = s·A + c + offset - 4096·turns."""
        if self._frame_cache is None:
            reverse = self.get("Drive Mode") & 0x01
            offset = self.get("Homing Offset") - 4096 * self._turns
            self._frame_cache = (-1, REVERSE_MIRROR_TICKS, offset) if reverse else (1, 0, offset)
        return self._frame_cache

    def register_to_actual(self, position: float) -> float:
        """Goal/Present Position register value -> horn position [ticks, actual frame]."""
        s, c, off = self._frame()
        return s * (position - c - off)

    def actual_to_register(self, ticks: float) -> float:
        s, c, off = self._frame()
        return s * ticks + c + off

    def present_position(self) -> int:
        """Present Position as the register reports it [ticks]."""
        return round(self.actual_to_register(float(self.horn.horn_ticks[self.index])))

    # -- power, reboot, factory reset ------------------------------------------------------
    def power_on(self) -> None:
        """RAM to its initial values, goals to the present state, errors cleared."""
        for item in self.map.items.values():
            if not item.eeprom:
                self._store(item, item.default)
        for addr_item, data_item in self.map.indirect:
            self._store(addr_item, addr_item.default)
            self._store(data_item, 0)
        self._store(self.map["Goal PWM"], self.get("PWM Limit"))
        self._store(self.map["Goal Current"], self.get("Current Limit"))
        self._store(self.map["Goal Velocity"], 0)
        self._turns = 0
        self._frame_cache = None
        self._store(self.map["Goal Position"], self.present_position())
        self.pending = None
        self.watchdog_expired = False
        self.pending_id = self.pending_baud = None
        self.bank.clear_faults(self.index)
        self.sync_command()
        self.bank.reset_trajectory(self.index, float(self.horn.horn_ticks[self.index]))
        self.last_instruction_time = self.clock()

    def reboot(self) -> None:
        """REBOOT: as a power cycle (EEPROM kept): RAM to its initial values, torque off, then
        deaf for BOOT_TIME_S of its own time while the firmware starts."""
        self.power_on()
        self.booting_until = self.clock() + BOOT_TIME_S

    def booting(self, now: float) -> bool:
        """Whether the servo is still starting after a REBOOT at its own time `now` [s]."""
        return now < self.booting_until - 1e-9  # (simulated time sums steps: rounding)

    def factory_reset(self, option: int) -> int:
        """FACTORY RESET with option 0xFF (all), 0x01 (keep ID), 0x02 (keep ID and baud).

        Returns the status error: an access error while torque is on, a data range error for
        an unknown option.
        """
        if option not in (0xFF, 0x01, 0x02):
            return p.ERR_DATA_RANGE
        if self.torque_on:
            return p.ERR_ACCESS
        keep = {"ID"} if option == 0x01 else ({"ID", "Baud Rate"} if option == 0x02 else set())
        for item in self.map.items.values():
            if item.eeprom and item.name not in keep:
                self._store(item, item.default)
        self.power_on()
        return p.ERR_NONE

    def clear_multi_turn(self) -> int:
        """CLEAR 0x01: bring Present Position within one turn; fails while moving."""
        if self.get("Moving"):
            return p.ERR_RESULT_FAIL
        self._refresh_present()
        if self.get("Moving"):
            return p.ERR_RESULT_FAIL
        turns = math.floor(self.present_position() / 4096)
        if turns:
            goal_actual = self.register_to_actual(self.get("Goal Position"))
            self._turns += turns
            self._frame_cache = None
            self._store(self.map["Goal Position"], round(self.actual_to_register(goal_actual)))
            self.sync_command()
        return p.ERR_NONE

    # -- writes ----------------------------------------------------------------------------
    def write(self, address: int, data: bytes, *, check_only: bool = False) -> int:
        """WRITE `data` at `address`; returns the status error (nothing changes on an error)."""
        plan = self._write_plans.get((address, len(data)))
        if plan is None or (plan.key is not None and plan.key != self.plans.indirect_version):
            plan = self.plans.write_plan(address, len(data))
        if plan.error:
            return plan.error
        values = self._values
        vals = plan.decode(data)  # the items' values, in plan order
        error = check_write(plan, vals, values, self.watchdog_expired,
                            self.spec.has_current_sensing)
        if error:
            return error
        if not check_only:
            if plan.goals_only and not (
                values["Drive Mode"] & 0x08
                and not values["Torque Enable"]
                and not values["Hardware Error Status"] & values["Shutdown"]
            ):
                self._apply_goals(plan, vals)
            else:
                self._apply(plan, dict(zip(plan.names, vals, strict=True)))
        return p.ERR_NONE

    def _apply_goals(self, plan: WritePlan, vals: tuple[int, ...]) -> None:
        """`_apply` of goals only (`vals` in plan order), where no goal turns torque on (Drive
        Mode bit 3): torque and mode stay, so does the profile; the command takes the goals
        that changed."""
        values, mem, packers = self._values, self.mem, plan.packers
        changed = []
        for k, name in enumerate(plan.names):
            value = vals[k]
            if values[name] != value:
                changed.append(name)
            pack_into, address = packers[k]
            pack_into(mem, address, value)  # (a decoded value is within its item: no wrap)
            values[name] = value
        if changed:  # `sync_command(changed)` of goals
            self.present.version += 1
            self.entry.goals(values, changed, self._frame())
        if plan.goal_position:
            self.bank.goal_position_changed(self.index)

    def _apply(self, plan: WritePlan, decoded: dict[str, int]) -> None:
        values = self._values
        was_on = values["Torque Enable"] == 1
        old_mode = values["Operating Mode"]
        mem = self.mem
        changed: set[str] = set()  # items whose value changes (the command follows only those)
        for item in plan.items:
            name = item.name
            value = decoded[name]
            if plan.special:
                if name == "ID":
                    self.pending_id = value
                    continue
                if name == "Baud Rate":
                    self.pending_baud = value
                    continue
                if name == "Torque Enable" and value == 1 and (
                    values["Hardware Error Status"] & values["Shutdown"]
                ):
                    continue  # latched shutdown: only REBOOT re-enables torque
                if name == "Bus Watchdog" and value == 0:
                    self.watchdog_expired = False
            if values[name] != value:
                changed.add(name)
            # A decoded value is within its item already: `_store` without the wrap.
            item.pack_into(mem, value)
            values[name] = value
        if plan.frame:
            self._frame_cache = None
        if plan.indirect_addresses:
            self.plans.indirect_version += 1
        if (
            plan.goals
            and not values["Torque Enable"]
            and values["Drive Mode"] & 0x08
            and not values["Hardware Error Status"] & values["Shutdown"]
        ):  # Drive Mode bit 3: torque on by goal update
            self._store(self.map["Torque Enable"], 1)
            changed.add("Torque Enable")
        if changed:
            self.sync_command(changed)
        if (values["Torque Enable"] == 1 and not was_on) or values["Operating Mode"] != old_mode:
            self.bank.reset_trajectory(self.index, float(self.horn.horn_ticks[self.index]))
        if plan.goal_position:
            self.bank.goal_position_changed(self.index)
        if plan.watchdog:
            self.last_instruction_time = self.clock()

    def reg_write(self, address: int, data: bytes) -> int:
        """REG WRITE: check now, store for ACTION; sets Registered Instruction."""
        error = self.write(address, data, check_only=True)
        if error:
            return error
        self.pending = PendingWrite(address, bytes(data))
        self._store(self.map["Registered Instruction"], 1)
        return p.ERR_NONE

    def action(self) -> int:
        """ACTION: perform the registered write (instruction error if there is none)."""
        if self.pending is None:
            return p.ERR_INSTRUCTION
        pending, self.pending = self.pending, None
        self._store(self.map["Registered Instruction"], 0)
        return self.write(pending.address, pending.data)

    # -- command to the servo model --------------------------------------------------------
    def sync_command(self, names: Iterable[str] | None = None) -> None:
        """Copy what the control table says into this servo's entry of the bank's command
        (only what items `names` affect, if given)."""
        self.present.version += 1
        if names is not None:
            names = set(names)
            if goals_only(names):
                self.entry.goals(self._values, names, self._frame())
                return
        self.entry.full(self._values, self._frame(), self.input_voltage_V)

    # -- events from the simulation --------------------------------------------------------
    def raise_hardware_error(self, bits: int) -> None:
        """Latch Hardware Error Status bits; torque turns off where Shutdown selects them."""
        self._store(self.map["Hardware Error Status"], self.hardware_error | (bits & 0xFF))
        if self.hardware_error & self.get("Shutdown") and self.torque_on:
            self._store(self.map["Torque Enable"], 0)
            self.sync_command()

    def check_protection(
        self, overload: bool | None = None, temperature_C: float | None = None
    ) -> None:
        """Latch the errors the servo model and the supply report (after a physics step);
        `overload` and `temperature_C` are the bank's values of this servo when the caller
        has them at hand (as plain values, for a check of all servos at once)."""
        i, values = self.index, self._values
        if overload is None:
            overload = bool(self.bank.overload[i])
        if temperature_C is None:
            temperature_C = float(self.bank.temperature[i])
        bits = HW_OVERLOAD if overload else 0
        if temperature_C > values["Temperature Limit"]:
            bits |= HW_OVERHEATING
        volts = self.input_voltage_V * 10
        if not values["Min Voltage Limit"] <= volts <= values["Max Voltage Limit"]:
            bits |= HW_INPUT_VOLTAGE
        if bits & ~values["Hardware Error Status"]:
            self.raise_hardware_error(bits)

    def watchdog_deadline(self) -> float:
        """The servo's own time (`clock`) [s] at which the Bus Watchdog expires (inf when it is
        not armed)."""
        values = self._values
        value = values["Bus Watchdog"]
        if value <= 0 or values["Torque Enable"] != 1 or self.watchdog_expired:
            return math.inf
        return self.last_instruction_time + value * WATCHDOG_UNIT_S

    def expire_watchdog(self) -> None:
        """Stop the servo as the Bus Watchdog does: hold still, goals refused until cleared."""
        self.watchdog_expired = True
        self._store(self.map["Bus Watchdog"], -1)
        mode = self.get("Operating Mode")
        if mode in (MODE_POSITION, MODE_EXTENDED_POSITION, MODE_CURRENT_POSITION):
            self._store(self.map["Goal Position"], self.present_position())
        elif mode == MODE_VELOCITY:
            self._store(self.map["Goal Velocity"], 0)
        elif mode == MODE_CURRENT:
            self._store(self.map["Goal Current"], 0)
        elif mode == MODE_PWM:
            self._store(self.map["Goal PWM"], 0)
        self.sync_command()
        self.bank.reset_trajectory(self.index, float(self.horn.horn_ticks[self.index]))

    def set_input_voltage(self, volts: float) -> None:
        """Change the supply voltage [V] (the input voltage error trips on the next check)."""
        self.input_voltage_V = float(volts)
        self.sync_command()
