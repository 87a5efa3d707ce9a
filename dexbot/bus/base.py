"""The narrow interface between dexbot and a chain of servos, in SI units.

Everything above this module (safety checks, playback, logging) talks to a `Bus`; only a `Bus`
implementation talks to the dynamixel-sdk (`dexbot.bus.sdk_bus.SdkBus`, used for the real
hand over USB serial and for the mock bus on a pseudo-terminal) or to no hardware at all
(`dexbot.bus.fake_bus.FakeBus`, a logic fake for tests). Arrays are in the hand's joint order
(ascending servo ID), one entry per servo.
"""

from __future__ import annotations

import abc
import enum
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class TorqueMode(enum.Enum):
    """How a planned joint torque reaches the servo (and which Operating Mode(11) it needs)."""

    CURRENT_POSITION = 5  # current-based position: goal position + goal current (a cap)
    POSITION = 3  # position only: the planned torque is not realised
    CURRENT = 0  # current: goal current only, the position loop closed on the host

    @property
    def operating_mode(self) -> int:
        """The value of Operating Mode(11)."""
        return int(self.value)

    @property
    def writes_position(self) -> bool:
        return self is not TorqueMode.CURRENT

    @property
    def writes_current(self) -> bool:
        return self is not TorqueMode.POSITION

    @classmethod
    def from_operating_mode(cls, mode: int) -> TorqueMode:
        for m in cls:
            if m.value == mode:
                return m
        raise ValueError(
            f"Operating mode {mode} has no torque realisation in dexbot; expected one of "
            f"{[m.value for m in cls]} ({', '.join(m.name.lower() for m in cls)})"
        )


@dataclass(frozen=True)
class Command:
    """One cycle's goals for every servo.

    position_rad: goal joint angles [rad] (ignored in current mode).
    current_A: goal currents [A]: in current-based position mode the (non-negative) cap on the
        position loop's current, in current mode the signed current set-point, ignored in
        position mode.
    """

    position_rad: FloatArray
    current_A: FloatArray


@dataclass(frozen=True)
class Feedback:
    """What one read returns, per servo.

    position_rad [rad], velocity_rad_s [rad/s], current_A [A] (signed, joint direction),
    hardware_error: Hardware Error Status(70) bits (0 = none),
    alert: the Alert bit (0x80) of the servo's status error byte,
    voltage_V [V] and temperature_C [°C]: NaN where not read this cycle,
    time_s: host clock (time.perf_counter) when the reply was complete [s],
    watchdog_expired: Bus Watchdog(98) reads -1 (the servo stopped; False where not read).
    """

    position_rad: FloatArray
    velocity_rad_s: FloatArray
    current_A: FloatArray
    hardware_error: IntArray
    alert: BoolArray
    voltage_V: FloatArray
    temperature_C: FloatArray
    time_s: float
    watchdog_expired: BoolArray | None = None


@dataclass(frozen=True)
class BusInfo:
    """What a connected bus reports about itself (printed and written into the log header)."""

    kind: str  # "sdk" or "fake"
    port: str
    baud_rate_bps: int
    torque_mode: TorqueMode
    read_method: str  # "fast sync read" or "sync read"
    layout: str  # "indirect" (one block per direction) or "direct" (contiguous registers)
    latency: str  # what was done about the USB latency
    wire_time_s: float  # bytes on the wire per cycle at the baud rate [s]
    notes: tuple[str, ...] = field(default_factory=tuple)
    watchdog_s: float | None = None  # the servos' Bus Watchdog time [s] (None: off)


class Bus(abc.ABC):
    """A chain of servos driving the joints of one hand.

    Protocol: `connect()` (ping, check models, configure; torque off), then any number of
    `torque_on(hold)`, `write(cmd)`, `read()`, `torque_off()`, and finally `close()`.
    Failures raise `BusError` subclasses (`BusTimeoutError`, `PortError`, `ServoFaultError`).
    `write` receives only commands that passed `dexbot.driver.safety.CommandLimiter`; it still
    refuses (SafetyError) anything outside the hand's position or current limits.

    During `connect()` and `torque_on()` an implementation calls `checkpoint(stage)` between
    packets (once the port is open): the caller's hook (`set_checkpoint`) learns the stage
    ("connect", "configure", ...) and may raise there to stop before the next packet (a signal:
    no torque is switched on after it). Notes that arise after connect (a fallback from fast
    sync read, say) are handed out once by `pop_notes()`.
    """

    _checkpoint_hook: Callable[[str], None] | None = None

    def set_checkpoint(self, hook: Callable[[str], None] | None) -> None:
        """The hook `checkpoint(stage)` calls (None: none)."""
        self._checkpoint_hook = hook

    def checkpoint(self, stage: str) -> None:
        """A safe point between packets of the set-up (see the class docstring)."""
        if self._checkpoint_hook is not None:
            self._checkpoint_hook(stage)

    def pop_notes(self) -> list[str]:
        """Notes about the bus that arose since the last call (after connect)."""
        return []

    @property
    @abc.abstractmethod
    def info(self) -> BusInfo:
        """Facts about the connected bus."""

    @property
    def opened(self) -> bool:
        """True once the port has been opened (something may have been sent)."""
        return False

    @abc.abstractmethod
    def connect(self) -> BusInfo:
        """Open the port, ping and check every servo, configure them; leaves torque off."""

    @abc.abstractmethod
    def read(self) -> Feedback:
        """One read of every servo's present state."""

    @abc.abstractmethod
    def write(self, cmd: Command) -> None:
        """One write of every servo's goals."""

    def exchange(self, cmd: Command) -> Feedback:
        """One control cycle: write the goals, then read the present state."""
        self.write(cmd)
        return self.read()

    @abc.abstractmethod
    def torque_on(self, hold: Command) -> None:
        """Write `hold` as the goals, then enable torque (never a stale goal at torque-on)."""

    @abc.abstractmethod
    def torque_off(self) -> None:
        """Disable torque on every servo (raises BusError if any did not confirm)."""

    @abc.abstractmethod
    def torque_enabled(self) -> BoolArray:
        """Torque Enable(64) of every servo, read back."""

    @abc.abstractmethod
    def close(self) -> None:
        """Close the port (does not change torque; call `torque_off()` first)."""
