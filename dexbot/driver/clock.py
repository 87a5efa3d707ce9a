"""The time base of the driver's cycle: the wall clock or a simulated one, and the deadlines.

`WallClock` sleeps, then spins the last `spin_s` so that a cycle starts on time; a
`SimulatedClock` moves only when told (tests, lock-step simulation), so playback timed on it does
not depend on how fast the machine is. `Deadlines` paces cycles at a fixed period and never
bursts to catch up after a late cycle.
"""

from __future__ import annotations

import math
import time


class Clock:
    """The time base of playback: the wall clock, or a simulated one (tests, lock-step)."""

    def now(self) -> float:
        """The time [s]."""
        raise NotImplementedError

    def sleep_until(self, t: float) -> None:
        """Return at time `t` [s] (at once if it has passed)."""
        raise NotImplementedError


class WallClock(Clock):
    """time.perf_counter, with sleeps that end on time: sleep, then spin the last `spin_s` [s]
    (Linux is asked for 1 µs of timer slack, default 50 µs)."""

    def __init__(self, spin_s: float = 0.0001):
        self.spin_s = spin_s
        _fine_timer_slack()

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> None:
        delay = t - time.perf_counter()
        if delay > self.spin_s:
            time.sleep(delay - self.spin_s)
        while time.perf_counter() < t:
            pass


class SimulatedClock(Clock):
    """A clock that moves only when told (`advance`) or when slept on: playback timed on it
    does not depend on how fast the machine is."""

    def __init__(self, t0: float = 0.0):
        self.t = float(t0)

    def now(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += float(seconds)

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, float(t))


def _fine_timer_slack() -> None:
    """Ask Linux for 1 µs of timer slack (default 50 µs) so that sleeps end on time; a no-op
    where prctl is unavailable (the deadline loop then spins a little longer)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK [ns]
    except (OSError, AttributeError):
        return


class Deadlines:
    """Fixed-rate deadlines on a clock: wait until each cycle's start."""

    def __init__(self, clock: Clock, realtime: bool = True):
        self.clock = clock
        self.realtime = realtime
        self.period_s: float | None = None
        self._next: float | None = None
        self.last_start: float | None = None

    def set_period(self, period_s: float | None) -> None:
        self.period_s = period_s
        self._next = None

    def wait(self) -> tuple[float, float]:
        """Block until the next deadline; (start time, period since the previous start) [s]."""
        if self.realtime and self.period_s is not None and self._next is not None:
            self.clock.sleep_until(self._next)
        now = self.clock.now()
        if self._next is None:
            self._next = now
        period = now - self.last_start if self.last_start is not None else float("nan")
        self.last_start = now
        return now, period

    def done(self, end: float) -> bool:
        """Close the cycle that ends at `end`; True if it missed its deadline."""
        if self.period_s is None or self._next is None or not self.realtime:
            return False
        deadline = self._next + self.period_s
        miss = end > deadline
        self._next = deadline
        if self._next < end:  # late: re-anchor, never burst to catch up
            self._next = end
        return miss


class MissBudget:
    """The deadline-miss budget checked during a run: at most `fraction` of the cycles of each
    window of `window` cycles (and at least one) may miss their deadline.

    `add(miss)` is called once per paced cycle; it returns True on the cycle where a window
    goes over its budget (once per window). `windows_over` counts such windows.
    """

    def __init__(self, fraction: float, window: int):
        self.fraction = fraction
        self.window = window
        self.allowed = max(1, math.floor(fraction * window))
        self.windows_over = 0
        self.worst = 0  # the most misses seen in one window
        self._k = 0
        self._misses = 0
        self._over = False

    def add(self, miss: bool) -> bool:
        """Account for one cycle; True when its window has just gone over the budget."""
        if self._k == self.window:
            self._k = self._misses = 0
            self._over = False
        self._k += 1
        if not miss:
            return False
        self._misses += 1
        self.worst = max(self.worst, self._misses)
        if self._misses > self.allowed and not self._over:
            self._over = True
            self.windows_over += 1
            return True
        return False

    def describe(self, rate_hz: float) -> str:
        return (
            f"deadline misses over budget: more than {self.allowed} of {self.window} cycles "
            f"({self.fraction:.1%}) missed their deadline at {rate_hz:.0f} Hz; the host or the "
            "bus cannot keep this rate (pass a lower --rate)"
        )
