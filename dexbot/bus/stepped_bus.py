"""A lock-step clock around any bus: before each `read` it advances simulated time by one stream
period (so the physics sees exactly the cycles the driver sends, whatever the machine's load) and
calls the hooks validation records with."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dexbot.bus.base import Bus, BusInfo, Command, Feedback


class SteppedBus(Bus):
    """A bus whose simulated clock moves by one period before each read (lock-step).

    Args:
        inner: the bus that talks to the servos (an `SdkBus` on the mock bus's pty, or a
            `ServoModelBus`).
        advance: advances the simulation by the given time [s].
        period_s: one stream period [s].
        before_write: called with each command before it goes out.
        after_read: called with each feedback just after it was read (no time passes between
            the read and the call).
    """

    def __init__(
        self,
        inner: Bus,
        advance: Callable[[float], None],
        period_s: float,
        before_write: Callable[[Command], None] | None = None,
        after_read: Callable[[Feedback], None] | None = None,
    ) -> None:
        self.inner = inner
        self.advance = advance
        self.period_s = period_s
        self.before_write = before_write
        self.after_read = after_read
        self.reads = 0

    @property
    def info(self) -> BusInfo:
        return self.inner.info

    @property
    def opened(self) -> bool:
        return self.inner.opened

    def connect(self) -> BusInfo:
        return self.inner.connect()

    def set_checkpoint(self, hook: Callable[[str], None] | None) -> None:
        self.inner.set_checkpoint(hook)

    def pop_notes(self) -> list[str]:
        return self.inner.pop_notes()

    def read(self) -> Feedback:
        self.advance(self.period_s)
        fb = self.inner.read()
        self.reads += 1
        if self.after_read is not None:
            self.after_read(fb)
        return fb

    def write(self, cmd: Command) -> None:
        if self.before_write is not None:
            self.before_write(cmd)
        self.inner.write(cmd)

    def torque_on(self, hold: Command) -> None:
        self.inner.torque_on(hold)

    def torque_off(self) -> None:
        self.inner.torque_off()

    def torque_enabled(self) -> np.ndarray:
        return self.inner.torque_enabled()

    def close(self) -> None:
        self.inner.close()
