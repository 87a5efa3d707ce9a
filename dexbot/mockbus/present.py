"""Present values of a bank of emulated servos, as register values.

The physics gives each horn's position and velocity, the servo model its current, duty, profile
and temperature, all in the servo's *actual* frame (`dexbot.sim.servo_model`). `PresentTable`
turns them into the rows of register values the servos put in their control tables (Present
Position .. Moving Status, `PRESENT_ITEMS`), for every servo of the bank at once, when a physics
step or a register change has made the last rows stale:

    Present Position    = round(s·A + c + offset)              A: horn position [ticks]
    Present Velocity    = round(s·ω / 0.229 rpm)               ω: horn velocity [rad/s]
    Present Current     = round(s·I / current unit), within ±32767
    Present PWM         = round(s·duty·885), within ±32767
    Position Trajectory = round(s·p_traj + c + offset),  Velocity Trajectory likewise
    Present Input Voltage [0.1 V], Present Temperature [°C] within 0..255, Realtime Tick [ms]
    Moving = profile ongoing or |Present Velocity| > Moving Threshold
    Moving Status = bit 0 in position (profile done, |goal − A| <= IN_POSITION_TICKS),
                    bit 1 profile ongoing, bits 4-5 profile type
with s, c the Drive Mode's sign and mirror and `offset` the Homing Offset (less CLEAR's turns),
as `dexbot.mockbus.servo` defines the register frame. Rounding is half to even.

The rows are computed value by value in plain floats: for 16 servos that is cheaper than numpy's
per-call overhead on arrays of 16 (measured: 54 µs against 82 µs a table). A value no register
can hold (NaN or infinite: the simulation diverged) is an error that names the servo, never a
number made up for it.
"""

from __future__ import annotations

import itertools
import operator
import struct
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import DexbotError
from dexbot.mockbus.registers import Item
from dexbot.servo.facts import VELOCITY_UNIT_RAD_S
from dexbot.sim.servo_command import (
    MODE_CURRENT_POSITION,
    MODE_EXTENDED_POSITION,
    MODE_POSITION,
    PWM_FULL_SCALE,
)
from dexbot.sim.servo_model import ServoBank

IN_POSITION_TICKS = 20
"""Moving Status bit 0 window [ticks] (the e-manual does not state it; chosen)."""
PRESENT_ITEMS = (
    "Present Position", "Present Velocity", "Present Current", "Present PWM",
    "Position Trajectory", "Velocity Trajectory", "Present Input Voltage", "Present Temperature",
    "Realtime Tick", "Moving", "Moving Status",
)
"""The items of a row of `PresentTable.rows`, in row order."""
POSITION_MODES = (MODE_POSITION, MODE_EXTENDED_POSITION, MODE_CURRENT_POSITION)


class SimulationDivergedError(DexbotError, ArithmeticError):
    """A present value is not finite: the simulation diverged."""


class HornState(Protocol):
    """Where the servos read their horns from: the physics (per-servo arrays, actual frame)."""

    @property
    def horn_ticks(self) -> NDArray[np.float64]: ...  # [ticks]

    @property
    def horn_velocity(self) -> NDArray[np.float64]: ...  # [rad/s]

    @property
    def steps(self) -> int: ...  # physics steps so far

    @property
    def time(self) -> float: ...


class ItemPacker:
    """Packs several items into a control table at once (one struct when they are contiguous)."""

    def __init__(self, items: Sequence[Item]) -> None:
        items = tuple(items)
        order = sorted(range(len(items)), key=lambda k: items[k].address)
        first = order[0]
        self._order: Callable[[Sequence[int]], tuple[int, ...]] = (
            operator.itemgetter(*order) if len(order) > 1 else lambda v: (v[first],)
        )
        ordered = [items[k] for k in order]
        contiguous = all(a.end == b.address for a, b in itertools.pairwise(ordered))
        self._items = items
        self._struct: struct.Struct | None = None
        if contiguous:
            self._struct = struct.Struct("<" + "".join(it.struct_code for it in ordered))
            self._address = ordered[0].address

    def pack(self, buffer: bytearray, values: Sequence[int]) -> None:
        """Store `values` (one per item, in the items' order) into `buffer`."""
        if self._struct is not None:
            self._struct.pack_into(buffer, self._address, *self._order(values))
        else:
            for item, value in zip(self._items, values, strict=True):
                item.pack_into(buffer, value)


_Constants = tuple[float, float, float, float, int, int, float]


class PresentTable:
    """The present values of every servo of a bank (module docstring), computed together once
    per physics step or register change and handed to each servo as a row of register values.

    The servos fill their per-servo frame and thresholds in `sign`, `mirror`, `offset`,
    `moving_threshold`, `profile_type` and `volts`, then call `frame_changed()`; any register
    change that alters present values bumps `version`.

    Args:
        bank: the servo model of the servos.
        horn: the physics state of their horns.
        current_unit_A: each servo's Present Current unit [A].
        servo_ids: each servo's ID, for error messages (default: its index).
    """

    def __init__(
        self,
        bank: ServoBank,
        horn: HornState,
        current_unit_A: Sequence[float],
        servo_ids: Sequence[int] | None = None,
    ) -> None:
        n = bank.n
        self.bank, self.horn = bank, horn
        self.sign = np.ones(n)
        self.mirror = np.zeros(n)
        self.offset = np.zeros(n)
        self.moving_threshold = np.zeros(n)
        self.profile_type = np.zeros(n, dtype=np.int64)
        self.volts = np.zeros(n)
        self.current_unit_A = np.asarray(current_unit_A, dtype=float)
        self.servo_ids = list(servo_ids) if servo_ids is not None else list(range(n))
        self.version = 0
        self._steps = self._version = -1  # the step and version `_rows` are of
        self._rows: list[tuple[int, ...]] = []
        self._constants: list[_Constants] | None = None

    def frame_changed(self) -> None:
        """Call after changing the per-servo frame or thresholds (their constants are cached)."""
        self._constants = None

    def _servo_constants(self) -> list[_Constants]:
        """Per servo: sign, mirror + offset, current unit, moving threshold, profile type << 4,
        the Present Input Voltage value [0.1 V], ticks per rad."""
        if self._constants is None:
            self._constants = [
                (s, mirror + offset, cu, threshold, profile << 4, round(volts * 10), tpr)
                for s, mirror, offset, cu, threshold, profile, volts, tpr in zip(
                    self.sign.tolist(), self.mirror.tolist(), self.offset.tolist(),
                    self.current_unit_A.tolist(), self.moving_threshold.tolist(),
                    self.profile_type.tolist(), self.volts.tolist(),
                    self.bank.params.ticks_per_rad.tolist(), strict=True,
                )
            ]
        return self._constants

    def rows(self) -> list[tuple[int, ...]]:
        """One row of register values (`PRESENT_ITEMS`) per servo, up to date."""
        steps, version = self.horn.steps, self.version
        if steps != self._steps or version != self._version:
            try:
                self._rows = self._compute()
            except (ValueError, OverflowError) as exc:  # round() of NaN or infinity
                raise self._diverged() from exc
            self._steps, self._version = steps, version
        return self._rows

    def _diverged(self) -> SimulationDivergedError:
        bank, horn = self.bank, self.horn
        for sid, *values in zip(
            self.servo_ids, horn.horn_ticks, horn.horn_velocity, bank.current, bank.duty,
            bank.traj_position, bank.traj_velocity, bank.temperature, strict=True,
        ):
            if not np.all(np.isfinite(values)):
                return SimulationDivergedError(
                    f"servo ID {sid}: present values are not finite (horn position, velocity, "
                    f"current, duty, profile, temperature: {values}); the simulation diverged"
                )
        return SimulationDivergedError(
            "present values are not finite (a servo's frame or unit); the simulation diverged"
        )

    def _compute(self) -> list[tuple[int, ...]]:
        """The rows (module docstring), servo by servo in plain floats."""
        bank, horn = self.bank, self.horn
        c = bank.command
        tick = int(horn.time * 1000) % 32768
        columns = zip(
            self._servo_constants(),
            np.asarray(horn.horn_ticks, dtype=float).tolist(),
            np.asarray(horn.horn_velocity, dtype=float).tolist(),
            bank.traj_position.tolist(),
            c.goal_position.tolist(),
            bank.traj_velocity.tolist(),
            bank.current.tolist(),
            bank.duty.tolist(),
            bank.temperature.tolist(),
            c.mode.tolist(),
            c.torque_on.tolist(),
            strict=True,
        )
        rows: list[tuple[int, ...]] = []
        position_modes = POSITION_MODES
        for (
            (s, base, cu, threshold, profile4, volts_units, tpr), ticks, vel, traj, goal,
            traj_vel, current, duty, temp, mode, on,
        ) in columns:
            vel_units = s * vel / VELOCITY_UNIT_RAD_S
            positional = mode in position_modes
            ongoing = positional and on and abs(traj - goal) > 0.5
            moving = ongoing or abs(vel_units) > threshold
            in_position = positional and not ongoing and abs(goal - ticks) <= IN_POSITION_TICKS
            i_units = s * current / cu
            pwm_units = s * duty * PWM_FULL_SCALE
            rows.append((
                round(s * ticks + base),
                round(vel_units),
                round(32767.0 if i_units > 32767.0 else max(i_units, -32768.0)),
                round(32767.0 if pwm_units > 32767.0 else max(pwm_units, -32768.0)),
                round(s * traj + base),
                round(s * (traj_vel / tpr) / VELOCITY_UNIT_RAD_S),
                volts_units,
                round(255.0 if temp > 255.0 else max(temp, 0.0)),
                tick,
                1 if moving else 0,
                (1 if in_position else 0) | (2 if ongoing else 0) | profile4,
            ))
        return rows
