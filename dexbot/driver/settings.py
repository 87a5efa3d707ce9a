"""Playback settings: `PlaybackConfig` (SI units) and the end actions a run may take."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from dexbot.driver.limiter import LimitAction
from dexbot.driver.monitor import ReadbackLimits
from dexbot.errors import ConfigError


class _Choice(str, enum.Enum):
    """A string-valued choice that prints as its value (enum.StrEnum is Python ≥ 3.11)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class EndAction(_Choice):
    """What the hand does at the end of a stream, on a signal or after a fault (then torque
    off): ramp to the rest pose and hold it, hold where it is, or (internal: a communication
    fault, an expired watchdog, a hand that never moved) torque off at once."""

    REST = "rest"
    HOLD = "hold"
    OFF = "off"


class RestPose(_Choice):
    """The rest pose of EndAction.REST: where the hand started, all zeros, or the first target."""

    START = "start"
    ZERO = "zero"
    FIRST = "first"


END_ACTIONS = (EndAction.REST.value, EndAction.HOLD.value)
"""The end actions a user may choose."""
REST_POSES = tuple(p.value for p in RestPose)
OVERRUN_ACTIONS = ("warn", "stop")


@dataclass(frozen=True)
class PlaybackConfig:
    """Playback settings (SI units).

    rate_hz: stream rate [Hz]; None picks the highest the bus sustains, at most max_rate_hz
        (`Player._probe_rate`: trials of probe_cycles paced cycles holding still; a trial passes
        when the work_percentile-th percentile of a cycle's work is ≤ work_fraction × the
        period and its deadline misses are within the miss budget).
    miss_budget: the deadline misses allowed, as a fraction of the cycles of every window of
        miss_window cycles (at least one per window), checked during the whole run; on_overrun:
        "warn" (a note, once, and the count in the result) or "stop" (a fault: the on_fault
        action, then torque off) when a window goes over it.
    on_limit: clamp or stop on a goal outside the limits; step_factor: allowed goal step per
        cycle as a fraction of velocity limit × period, in (0, 1] (1: a goal never moves faster
        than the joint's velocity limit).
    end / on_fault: EndAction.REST (ramp to the `rest` pose: "start" = where the hand was,
        "zero", "first" = the first target) or EndAction.HOLD (hold for hold_s [s]), then torque
        off; the strings "rest" and "hold" are taken too.
    ramp_speed_rad_s [rad/s]: peak joint speed of the ramps (in and out), ramp_min_s [s].
    start_tolerance_rad [rad]: how far outside its limits a joint may start (else refuse).
    spin_s [s]: busy-wait before each deadline for timing precision (0: sleep only).
    realtime: False runs the cycles back to back without waiting for deadlines (a lock-step
        simulation, or tests of the logic); the rate then sets the steps, not the timing.
    """

    rate_hz: float | None = None
    max_rate_hz: float = 1000.0
    probe_cycles: int = 100
    work_percentile: float = 99.0
    work_fraction: float = 0.85
    miss_budget: float = 0.01
    miss_window: int = 500
    on_overrun: str = "warn"
    on_limit: LimitAction = LimitAction.CLAMP
    step_factor: float = 1.0
    readback: ReadbackLimits = field(default_factory=ReadbackLimits)
    max_consecutive_comm_errors: int = 5
    max_comm_errors: int = 50
    end: EndAction | str = EndAction.REST
    on_fault: EndAction | str = EndAction.HOLD
    rest: RestPose | str = RestPose.START
    hold_s: float = 0.3
    ramp_speed_rad_s: float = 0.5
    ramp_min_s: float = 0.3
    start_tolerance_rad: float = 0.05
    progress: bool = True
    spin_s: float = 0.0001
    realtime: bool = True

    def __post_init__(self) -> None:
        kinds: tuple[tuple[str, type[enum.Enum], tuple[str, ...]], ...] = (
            ("end", EndAction, END_ACTIONS),
            ("on_fault", EndAction, END_ACTIONS),
            ("rest", RestPose, REST_POSES),
        )
        for key, kind, allowed in kinds:
            value = getattr(self, key)
            if value not in allowed:
                raise ConfigError(f"PlaybackConfig.{key}={value!r}; expected one of {allowed}")
            object.__setattr__(self, key, kind(value))
        if self.on_overrun not in OVERRUN_ACTIONS:
            raise ConfigError(
                f"PlaybackConfig.on_overrun={self.on_overrun!r}; expected one of {OVERRUN_ACTIONS}"
            )
        if not (0 < self.work_fraction <= 1 and 50 <= self.work_percentile <= 100):
            raise ConfigError(
                f"work_fraction={self.work_fraction}, work_percentile={self.work_percentile}; "
                "expected 0 < fraction ≤ 1 and a percentile in [50, 100]"
            )
        if not (0 <= self.miss_budget < 1 and self.miss_window >= 10 and self.probe_cycles >= 10):
            raise ConfigError(
                f"miss_budget={self.miss_budget}, miss_window={self.miss_window}, probe_cycles="
                f"{self.probe_cycles}; expected 0 ≤ budget < 1, a window ≥ 10 and ≥ 10 cycles"
            )
        if self.rate_hz is not None and not 0 < self.rate_hz <= 10_000:
            raise ConfigError(f"rate_hz={self.rate_hz}; expected 0 < rate ≤ 10000 Hz")
        if not 0 < self.max_rate_hz <= 10_000:
            raise ConfigError(f"max_rate_hz={self.max_rate_hz}; expected 0 < rate ≤ 10000 Hz")
        if not self.ramp_speed_rad_s > 0:
            raise ConfigError(f"ramp_speed_rad_s={self.ramp_speed_rad_s}; expected > 0")
        if not 0 < self.step_factor <= 1.0:
            raise ConfigError(
                f"step_factor={self.step_factor}; expected 0 < factor ≤ 1 (a goal step beyond "
                "velocity limit × period would command motion faster than the limit)"
            )
        if not (math.isfinite(self.hold_s) and 0 <= self.hold_s <= 60):
            raise ConfigError(f"hold_s={self.hold_s}; expected 0 ≤ hold ≤ 60 s")
