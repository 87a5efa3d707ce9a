"""A logic fake of the servo chain: no port, no SDK, no physics beyond a first-order lag.

For the tests of the safety and playback logic (and hypothesis): it applies the same last guard
as the real bus (`check_command`), encodes every goal to register values with the same codec,
records what would have been sent, and can inject faults or feed arbitrary read-backs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexbot.bus.base import Bus, BusInfo, Command, Feedback, FloatArray, TorqueMode
from dexbot.bus.codec import RawCodec
from dexbot.bus.guard import CommandGuard
from dexbot.errors import BusError, BusTimeoutError, PortError


@dataclass
class SentGoals:
    """What a write would have put on the wire."""

    ticks: np.ndarray
    current_raw: np.ndarray
    torque: bool


@dataclass
class FakeFaults:
    """Faults to inject, by read index (0-based count of `read()` calls)."""

    timeout_reads: set[int] = field(default_factory=set)
    port_gone_from_read: int | None = None
    hardware_error_at_read: dict[int, tuple[int, int]] = field(default_factory=dict)


class FakeBus(Bus):
    """Servos that follow their goal with a first-order lag of `tau_s` [s]."""

    def __init__(
        self,
        hand: Any,
        mode: TorqueMode,
        start_rad: FloatArray | None = None,
        tau_s: float = 0.01,
        faults: FakeFaults | None = None,
        readback: Callable[[int, Feedback], Feedback] | None = None,
        watchdog_s: float | None = None,
    ):
        """`watchdog_s`: the Bus Watchdog time the fake reports [s] (None: off)."""
        self.hand = hand
        self.mode = mode
        self.codec = RawCodec(hand, mode)
        self.guard = CommandGuard(hand.limits, mode)
        n = hand.n_joints
        self.q = np.zeros(n) if start_rad is None else np.asarray(start_rad, dtype=float).copy()
        self.qd = np.zeros(n)
        self.goal = self.q.copy()
        self.cap = np.zeros(n)
        self.tau_s = tau_s
        self.faults = faults or FakeFaults()
        self.readback = readback
        self.torque = np.zeros(n, dtype=bool)
        self.sent: list[SentGoals] = []
        self.reads = 0
        self.connected = False
        self.ever_connected = False
        self._t = time.perf_counter()
        self._info = BusInfo(
            kind="fake",
            port="(none)",
            baud_rate_bps=0,
            torque_mode=mode,
            read_method="fake",
            layout="none",
            latency="not applicable",
            wire_time_s=0.0,
            watchdog_s=watchdog_s,
        )

    @property
    def info(self) -> BusInfo:
        return self._info

    @property
    def opened(self) -> bool:
        return self.ever_connected

    def connect(self) -> BusInfo:
        self.connected = self.ever_connected = True
        self.checkpoint("connect")
        self.torque[:] = False
        self.checkpoint("configure")
        return self._info

    def _port(self) -> None:
        if not self.connected:
            raise PortError("fake bus: not connected")
        gone = self.faults.port_gone_from_read
        if gone is not None and self.reads >= gone:
            raise PortError("fake bus: the port vanished (injected)")

    def write(self, cmd: Command) -> None:
        self._port()
        self.guard.check(cmd)
        ticks = self.codec.goal_ticks(cmd.position_rad)
        cur = self.codec.goal_current_raw(cmd.current_A)
        self.sent.append(SentGoals(ticks, cur, bool(self.torque.any())))
        self.goal = self.codec.position_rad(ticks)
        self.cap = np.asarray(cmd.current_A, dtype=float)

    def read(self) -> Feedback:
        self._port()
        k = self.reads
        self.reads += 1
        if k in self.faults.timeout_reads:
            raise BusTimeoutError(f"fake bus: no reply to read {k} (injected)")
        now = time.perf_counter()
        dt = min(max(now - self._t, 0.0), 0.05)
        self._t = now
        if self.torque.any():
            a = 1.0 - np.exp(-dt / self.tau_s)
            new_q = np.where(self.torque, self.q + a * (self.goal - self.q), self.q)
            self.qd = (new_q - self.q) / dt if dt > 0 else np.zeros_like(self.q)
            self.q = new_q
        n = len(self.q)
        hw = np.zeros(n, dtype=np.int64)
        if k in self.faults.hardware_error_at_read:
            j, bits = self.faults.hardware_error_at_read[k]
            hw[j] = bits
            self.torque[j] = False
        fb = Feedback(
            position_rad=self.q.copy(),
            velocity_rad_s=self.qd.copy(),
            current_A=np.zeros(n),
            hardware_error=hw,
            alert=hw != 0,
            voltage_V=np.full(n, 5.0),
            temperature_C=np.full(n, 30.0),
            time_s=now,
        )
        return self.readback(k, fb) if self.readback is not None else fb

    def torque_on(self, hold: Command) -> None:
        self.write(hold)
        self.torque[:] = True

    def torque_off(self) -> None:
        if not self.connected:
            raise BusError("fake bus: not connected; torque state unknown")
        self._port()
        self.torque[:] = False

    def torque_enabled(self) -> np.ndarray:
        return self.torque.copy()

    def close(self) -> None:
        self.connected = False
