"""Where the driver's targets come from: the seam between a stream and the cycle.

The driver's cycle (`dexbot.driver.playback.Player`) is the same for every stream: read back →
checks → realise → limiter → write → log, with the communication budget, the signals and the
safe end around it. What differs is where each cycle's target comes from. A `TargetSource`
supplies them:

- `TrajectorySource`: a planned trajectory resampled at the stream rate (`dexbot play`, `--sim`,
  validation's lock-step); the whole stream is known in advance, so it is checked before torque
  on and its goals are realised once, before the first cycle;
- a live source (the bridge, issue 16): the newest target per cycle, or none (the player then
  holds the last target); the stream is not known in advance.

A source speaks SI (rad, rad/s, N·m, s) in the hand's joint order and never limits anything:
every target goes through the same torque realisation, `CommandLimiter` (position limits, the
velocity-limit step, the current limits), read-back checks and bus guard as a planned one. A
target outside the limits is clamped (or stops the run with `--on-limit stop`), never sent.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np

from dexbot.bus.base import FloatArray
from dexbot.driver.resample import resample
from dexbot.errors import ConfigError

MAX_STREAM_BYTES = 512 * 2**20
"""Memory the resampled plan may take [B] (about 7 float arrays of cycles × joints): a 10-minute
plan at 1 kHz on 16 joints. A longer one is refused before torque on (lower the rate)."""


@dataclass(frozen=True)
class Target:
    """One cycle's reference, in the hand's joint order.

    t_s: trajectory time [s] (NaN where the source has none); position_rad [rad];
    velocity_rad_s [rad/s]; torque_Nm [N·m] (the planned joint torque, realised by the
    torque model).
    """

    t_s: float
    position_rad: FloatArray
    velocity_rad_s: FloatArray
    torque_Nm: FloatArray


@dataclass(frozen=True)
class Samples:
    """A whole stream known in advance: arrays (K,) and (K, n) [s, rad, rad/s, N·m]."""

    t_s: FloatArray
    position_rad: FloatArray
    velocity_rad_s: FloatArray
    torque_Nm: FloatArray

    def __len__(self) -> int:
        return len(self.t_s)


class TargetSource(abc.ABC):
    """Supplies the targets of a stream, one per cycle (see the module docstring).

    The player calls `begin(rate_hz)` when the stream rate is set (again if the rate probe
    changes it), then `first()` (where the ramp-in goes), then `next()` once per cycle until
    `finished` is true, then the end action. `samples()` is the whole stream where it is
    known in advance (checked before torque on; None for a live source). `completed` is the
    result's message when the source finished.
    """

    completed = "the stream ran to its end"

    @abc.abstractmethod
    def begin(self, rate_hz: float) -> None:
        """The stream runs at `rate_hz` [Hz] from its first target."""

    def samples(self) -> Samples | None:
        """The whole stream at the rate of `begin`, if known in advance (else None)."""
        return None

    @abc.abstractmethod
    def first(self) -> Target | None:
        """The target the ramp-in goes to (None: no ramp-in; the hand holds where it is until
        the first target, which the limiter's step limit then approaches at ≤ the velocity
        limit)."""

    @abc.abstractmethod
    def next(self) -> Target | None:
        """This cycle's target (None: no new target, hold the last one)."""

    @property
    @abc.abstractmethod
    def finished(self) -> bool:
        """True once the stream has no more targets (the end action follows)."""

    @property
    def length(self) -> int | None:
        """The number of cycles of the stream, where known (None: open-ended)."""
        s = self.samples()
        return None if s is None else len(s)

    @property
    def index(self) -> int:
        """Targets handed out by `next()` since `begin` (the cycle of the stream)."""
        return 0


class TrajectorySource(TargetSource):
    """A planned trajectory (t [s], q [rad], q̇ [rad/s], u [N·m]; joints in the hand's order),
    resampled linearly at the stream rate (`dexbot.driver.resample.resample`)."""

    completed = "the trajectory was played to its end"

    def __init__(self, t: FloatArray, q: FloatArray, qd: FloatArray, u: FloatArray):
        self.t = np.asarray(t, dtype=float)
        self.q = np.asarray(q, dtype=float)
        self.qd = np.asarray(qd, dtype=float)
        self.u = np.asarray(u, dtype=float)
        self._samples: Samples | None = None
        self._k = 0

    def cycles_at(self, rate_hz: float) -> int:
        """How many cycles the stream takes at `rate_hz` (an upper bound, before resampling)."""
        span = float(self.t[-1] - self.t[0])
        return math.floor(span * rate_hz) + 2

    def begin(self, rate_hz: float) -> None:
        """Resample at `rate_hz`; a plan whose resampled goals would exceed MAX_STREAM_BYTES is
        refused (ConfigError) before anything is allocated."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f"TrajectorySource: expected a rate > 0 Hz, found {rate_hz}")
        span = float(self.t[-1] - self.t[0])
        cycles = self.cycles_at(rate_hz)
        nbytes = cycles * self.q.shape[1] * 8 * 7
        if nbytes > MAX_STREAM_BYTES:
            raise ConfigError(
                f"at {rate_hz:g} Hz the plan's {span:.6g} s are {cycles} cycles "
                f"({nbytes / 2**20:.0f} MiB of goals); expected at most "
                f"{MAX_STREAM_BYTES / 2**20:.0f} MiB: pass a lower --rate (or --max-rate), or "
                "split the plan"
            )
        ts, qs, qds, us = resample(self.t, self.q, self.qd, self.u, rate_hz)
        self._samples = Samples(ts, qs, qds, us)
        self._k = 0

    def samples(self) -> Samples | None:
        return self._samples

    def _sample(self, k: int) -> Target:
        s = self._require()
        return Target(float(s.t_s[k]), s.position_rad[k], s.velocity_rad_s[k], s.torque_Nm[k])

    def _require(self) -> Samples:
        if self._samples is None:
            raise ConfigError("TrajectorySource: begin(rate_hz) first")
        return self._samples

    def first(self) -> Target | None:
        return self._sample(0)

    def next(self) -> Target | None:
        target = self._sample(self._k)
        self._k += 1
        return target

    @property
    def finished(self) -> bool:
        return self._k >= len(self._require())

    @property
    def index(self) -> int:
        return self._k
