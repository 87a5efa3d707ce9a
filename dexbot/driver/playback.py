"""Live playback: stream a validated trajectory to a `Bus` at a fixed rate, and end safely.

Sequence (`Player.play`): connect (open the port, ping, model check, configuration read back;
torque off) → read the present pose, refuse if it is outside the limits → resample the plan and
check the resulting goals (refuse in stop mode) → write the present pose as the goal, torque on
→ unless the rate is given, probe the highest rate the bus sustains while holding still, and
resample at it → ramp (minimum jerk, ≤ ramp_speed_rad_s) to the first frame → one cycle per
sample (wait for the deadline → read → checks → limiter → write → log) → the end action →
torque off, confirmed by reading Torque Enable back. A stream rate must give at least 3 cycles
per Bus Watchdog time. The read-back checks run on every cycle until torque is off.

Exits:
- the plan played to its end: the `end` action ("rest": ramp to the rest pose, then hold it for
  hold_s; "hold": hold the last frame for hold_s);
- a signal (SIGINT, SIGTERM, SIGHUP; `dexbot.driver.interrupts`): before the ramp-in starts
  (connect, configuration, torque on, rate probe) the hand has not moved: torque off at once
  (torque is never switched on after a signal); from the ramp-in on, the cycle in flight
  completes, then the `end` action;
- a read-back or limit fault: the `on_fault` action ("hold": hold where the hand is; "rest");
- a communication fault (budget exhausted, port vanished) or an expired Bus Watchdog: torque off
  at once.
The safe end (the end action) cannot be interrupted: further signals are logged and ignored. A
new fault during it (or the communication budget running out) ends it at once and makes the
outcome a fault. Every path ends in a torque-off attempt, and the result says whether it was
confirmed. The result, the log's end record and the exit status come from the same outcome.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexbot.bus.base import Bus, Command, Feedback, FloatArray, TorqueMode
from dexbot.driver.interrupts import deferred, received, signal_name, trace_phase
from dexbot.driver.interrupts import exit_status as signal_exit_status
from dexbot.driver.log import (
    FLAG_COMM_OK,
    FLAG_DEADLINE_MISS,
    FLAG_LIMITED,
    PHASE_INDEX,
    CycleLog,
    RunStats,
    cycle_dtype,
)
from dexbot.driver.safety import (
    CommandLimiter,
    CommBudget,
    FeedbackMonitor,
    LimitAction,
    LimiterResult,
    ReadbackLimits,
    TrajectoryRefusedError,
    ValidationReport,
    Violation,
    WatchdogExpiredError,
    validate_stream,
)
from dexbot.driver.torque import TorqueModel
from dexbot.errors import (
    BusError,
    ConfigError,
    DexbotError,
    PortError,
    SafetyError,
    ServoFaultError,
)

END_ACTIONS = ("rest", "hold")
REST_POSES = ("start", "zero", "first")
MAX_STREAM_BYTES = 512 * 2**20
"""Memory the resampled plan may take [B] (about 7 float arrays of cycles × joints): a 10-minute
plan at 1 kHz on 16 joints. A longer one is refused before torque on (lower the rate)."""
EXIT_FAULT = 2
"""Exit status of a run that did not complete (refused, fault, torque off not confirmed)."""
STATS_BATCH = 256
"""Cycle records accounted for in `RunStats` at a time."""


@dataclass(frozen=True)
class PlaybackConfig:
    """Playback settings (SI units).

    rate_hz: stream rate [Hz]; None picks the highest the bus sustains, at most max_rate_hz
        (`Player._probe_rate`: paced trials holding still, the period ≥ rate_margin × the 95th
        percentile of a cycle's work).
    on_limit: clamp or stop on a goal outside the limits; step_factor: allowed goal step per
        cycle as a fraction of velocity limit × period, in (0, 1] (1: a goal never moves faster
        than the joint's velocity limit).
    end / on_fault: "rest" (ramp to the `rest` pose: "start" = where the hand was, "zero",
        "first" = the first frame) or "hold" (hold for hold_s [s]), then torque off.
    ramp_speed_rad_s [rad/s]: peak joint speed of the ramps (in and out), ramp_min_s [s].
    start_tolerance_rad [rad]: how far outside its limits a joint may start (else refuse).
    spin_s [s]: busy-wait before each deadline for timing precision (0: sleep only).
    realtime: False runs the cycles back to back without waiting for deadlines (a lock-step
        simulation, or tests of the logic); the rate then sets the steps, not the timing.
    """

    rate_hz: float | None = None
    max_rate_hz: float = 1000.0
    rate_margin: float = 1.3
    probe_cycles: int = 50
    on_limit: LimitAction = LimitAction.CLAMP
    step_factor: float = 1.0
    readback: ReadbackLimits = field(default_factory=ReadbackLimits)
    max_consecutive_comm_errors: int = 5
    max_comm_errors: int = 50
    end: str = "rest"
    on_fault: str = "hold"
    rest: str = "start"
    hold_s: float = 0.3
    ramp_speed_rad_s: float = 0.5
    ramp_min_s: float = 0.3
    start_tolerance_rad: float = 0.05
    progress: bool = True
    spin_s: float = 0.0001
    realtime: bool = True

    def __post_init__(self) -> None:
        for key, allowed in (("end", END_ACTIONS), ("on_fault", END_ACTIONS), ("rest", REST_POSES)):
            if getattr(self, key) not in allowed:
                raise ConfigError(
                    f"PlaybackConfig.{key}={getattr(self, key)!r}; expected one of {allowed}"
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


@dataclass
class PlaybackResult:
    """How a playback went: the one outcome behind the printed summary, the log's end record
    and the exit status."""

    reason: str  # "completed", "interrupted", "refused" or "fault"
    message: str
    error: BaseException | None
    rate_hz: float
    cycles: int
    play_cycles: int
    planned_play_cycles: int
    deadline_misses: int
    period_p50_s: float
    period_p99_s: float
    period_max_s: float
    max_tracking_error_rad: float
    max_tracking_joint: str | None
    max_tracking_t_s: float
    comm_errors: int
    limited: dict[str, int]
    torque_off: bool
    log_path: str | None
    notes: list[str] = field(default_factory=list)
    port_opened: bool = True
    signal: int | None = None  # the first signal received, if any
    stats: RunStats | None = None

    @property
    def ok(self) -> bool:
        return self.reason == "completed" and self.torque_off and self.signal is None

    @property
    def exit_status(self) -> int:
        """0 when the plan ran to its end with torque off confirmed; 128 + the signal's number
        when a signal stopped it (130 SIGINT, 143 SIGTERM, 129 SIGHUP); else 2."""
        if self.signal is not None:
            return signal_exit_status(self.signal)
        return 0 if self.ok else EXIT_FAULT

    def lines(self, notes: bool = True) -> list[str]:
        """A human summary, without the final status line (nothing when no port was opened);
        `notes=False` leaves out the notes (for a caller that echoed them as they came)."""
        if not self.port_opened:
            return []
        out = []
        if self.planned_play_cycles:
            out.append(
                f"streamed {self.play_cycles}/{self.planned_play_cycles} frames at "
                f"{self.rate_hz:.0f} Hz ({self.cycles} cycles in all)"
            )
        if self.stats is not None:
            out += self.stats.lines(self.rate_hz if math.isfinite(self.rate_hz) else None)
        if notes:
            out += [f"note: {n}" for n in self.notes]
        if self.log_path:
            out.append(f"log: {self.log_path}")
        return out

    def status_line(self) -> str:
        """The last line: the outcome and the state the hand was left in."""
        if not self.port_opened:
            state = "nothing was sent (the port was never opened)"
        else:
            state = "torque off" if self.torque_off else "torque off NOT confirmed"
        return f"{self.reason}: {self.message}; {state}"


def resample(
    t: FloatArray, q: FloatArray, qd: FloatArray, u: FloatArray, rate_hz: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Linear resampling of (q [rad], q̇ [rad/s], u [N·m]) at `rate_hz` from t[0] to t[-1].

    Linear interpolation never leaves the interval spanned by neighbouring frames, so a plan
    within its limits stays within them, and its speed never exceeds the plan's own.
    """
    F = len(t)
    if F == 1:
        return t.copy(), q.copy(), qd.copy(), u.copy()
    period = 1.0 / rate_hz
    K = math.floor((t[-1] - t[0]) / period + 1e-9) + 1
    ts = t[0] + np.arange(K) * period
    if ts[-1] < t[-1] - 1e-12:
        ts = np.append(ts, t[-1])
    idx = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, F - 2)
    w = ((ts - t[idx]) / (t[idx + 1] - t[idx]))[:, None]
    w = np.clip(w, 0.0, 1.0)

    def lerp(a: FloatArray) -> FloatArray:
        return np.asarray(a[idx] + w * (a[idx + 1] - a[idx]), dtype=float)

    return ts, lerp(q), lerp(qd), lerp(u)


def min_jerk_ramp(
    q_from: FloatArray, q_to: FloatArray, speed_rad_s: FloatArray, rate_hz: float, min_s: float
) -> tuple[FloatArray, FloatArray]:
    """Samples (K, n) after q_from up to q_to with peak speed ≤ speed_rad_s [rad/s] per joint,
    and the progress s (K,) in (0, 1] of each.

    Minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, whose peak speed is 1.875 · Δq / T.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise SafetyError(f"min_jerk_ramp: expected a finite rate > 0 Hz, found {rate_hz}")
    dq = np.asarray(q_to, dtype=float) - np.asarray(q_from, dtype=float)
    if not np.all(np.isfinite(dq)):
        raise SafetyError(f"min_jerk_ramp: non-finite start or end pose ({q_from} → {q_to})")
    T = max(min_s, float(np.max(1.875 * np.abs(dq) / speed_rad_s)) if dq.size else 0.0)
    K = max(1, math.ceil(T * rate_hz))
    tau = np.arange(1, K + 1) / K
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    return np.asarray(q_from + s[:, None] * dq, dtype=float), s


class _InterruptedError(Exception):
    """A signal was received (internal: turned into the safe end)."""


# ---------------------------------------------------------------------------------------------
# Clocks and deadlines
# ---------------------------------------------------------------------------------------------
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


class _Timing:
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


# ---------------------------------------------------------------------------------------------
# The player
# ---------------------------------------------------------------------------------------------
class Player:
    """Plays one trajectory on one bus (see the module docstring for the sequence).

    `phase` is the stage playback is in: "connect", "configure" (and the bus's own stages),
    "torque_on", then the cycle phases of the log ("probe", "ramp_in", "play", "ramp_out",
    "hold"), "torque_off", "done".
    """

    def __init__(
        self,
        bus: Bus,
        hand: Any,
        torque_model: TorqueModel,
        config: PlaybackConfig | None = None,
        log: CycleLog | None = None,
        echo: Callable[[str], None] | None = None,
        clock: Clock | None = None,
    ):
        """`echo` receives each note (warnings about the bus, clamping ahead) as it happens;
        `clock` is the time base (default the wall clock; a `SimulatedClock` for tests)."""
        self.echo = echo
        self.bus = bus
        self.hand = hand
        self.model = torque_model
        self.config = config or PlaybackConfig()
        self.log = log
        self.names = list(hand.joint_names)
        self.limits = hand.limits
        self.clock = clock or WallClock(self.config.spin_s)
        self.timing = _Timing(self.clock, self.config.realtime)
        self.monitor = FeedbackMonitor(hand, self.config.readback)
        self.budget = CommBudget(
            self.config.max_consecutive_comm_errors, self.config.max_comm_errors
        )
        self.stats = RunStats(self.names)
        n = len(self.names)
        self._rec = log.record if log is not None else np.zeros((), dtype=cycle_dtype(n))
        # Records wait here for `stats` in batches (RunStats is vectorised; per cycle it would
        # cost more than the rest of the cycle): the numbers are the same either way.
        self._batch = np.zeros(STATS_BATCH, dtype=self._rec.dtype)
        self._batched = 0
        self.limiter: CommandLimiter | None = None
        self.fb: Feedback | None = None
        self.rate_hz = float("nan")
        self.cycles = 0
        self.play_cycles = 0
        self.torque_is_on = False
        self._limit_reported: set[tuple[str, int]] = set()
        self.notes: list[str] = []
        self.start_rad: FloatArray | None = None
        self.phase = "start"
        self._opened = False  # the bus has been seen open (events may go to the log)
        self._ending = False
        self._moved = False  # the ramp-in has begun: the hand may have left its start pose
        self._signal: int | None = None
        self._signal_phase = ""
        self._signals_seen = 0
        self._last_work_s = 0.0
        self._t0 = self.clock.now()
        self._ref_q = np.zeros(n)  # the reference (planned q, u) behind the last goal
        self._ref_u = np.zeros(n)
        self._track_ref: FloatArray | None = None  # the planned pose of the goals in force
        self._q_first = np.zeros(n)

    # -- events -----------------------------------------------------------------------------
    def _event(self, kind: str, message: str, level: str = "info", **data: Any) -> None:
        """Log an event, once the port has been opened (a run that never opened it leaves
        no log)."""
        if self.log is None:
            return
        if not self._opened:
            self._opened = self.bus.opened
            if not self._opened:
                return
        self.log.event(kind, message, level, **data)

    def _note(self, message: str, level: str = "warning") -> None:
        self.notes.append(message)
        self._event("note", message, level)
        if self.echo is not None:
            try:
                self.echo(message)
            except (OSError, ValueError):  # a closed terminal (SIGHUP) must not stop playback
                self.echo = None

    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        trace_phase(phase)
        self._event("phase", phase)

    # -- signals ----------------------------------------------------------------------------
    def _observe_signals(self) -> None:
        """Log each signal received since the last look; remember the first."""
        got = received()
        if len(got) <= self._signals_seen:
            return
        for signum in got[self._signals_seen :]:
            if self._signal is None:
                self._signal, self._signal_phase = signum, self.phase
                self._event("signal", f"{signal_name(signum)} during {self.phase}", "warning")
            else:
                self._event(
                    "signal",
                    f"{signal_name(signum)} during {self.phase}: ignored, the safe end "
                    "continues (it cannot be interrupted)",
                    "warning",
                )
        self._signals_seen = len(got)

    def _check_interrupt(self) -> None:
        """Raise _InterruptedError at a safe point if a signal arrived (not in the safe end)."""
        self._observe_signals()
        if self._signal is not None and not self._ending:
            raise _InterruptedError()

    def _checkpoint(self, stage: str) -> None:
        """Called by the bus between packets of its set-up: a stage change, and a safe point
        to stop at."""
        if stage != self.phase:
            self._set_phase(stage)
        self._check_interrupt()

    # -- one control cycle ------------------------------------------------------------------
    def _cycle(
        self,
        t_plan: float,
        q_ref: FloatArray,
        qd_ref: FloatArray,
        u_ref: FloatArray,
        cmd: Command | None = None,
        hold: bool = False,
        force_clamp: bool = False,
    ) -> None:
        """One cycle: wait for the deadline, read the present state, check it against the
        reference of the goals in force, then realise (unless `cmd` is given), limit and write
        the next goals, and log the cycle.

        Reading first means the emulator or the servos have had the idle part of the period to
        take in the previous write, and a read-back fault stops the stream before the next goal
        goes out. Raises on a fault (after logging the cycle).
        """
        if self.limiter is None:
            raise SafetyError("Player: the limiter is not set up; connect first")
        start, period = self.timing.wait()
        fb: Feedback | None = None
        error: BusError | None = None
        fault: DexbotError | None = None
        track_ref = self._track_ref
        try:
            fb = self.bus.read()
        except BusError as exc:
            error = exc
        if fb is not None:
            self.fb = fb
            try:
                self.monitor.check(fb, track_ref, t_plan)
            except ServoFaultError as exc:
                fault = exc
        for note in self.bus.pop_notes():
            self._note(note)
        res: LimiterResult | None = None
        if fault is None and not isinstance(error, PortError):
            if cmd is None:
                cmd = (
                    self.model.hold(q_ref, self.fb)
                    if hold
                    else self.model.realise(q_ref, qd_ref, u_ref, self.fb)
                )
            try:
                res = self.limiter.apply(cmd, force_clamp=force_clamp)
            except SafetyError as exc:
                fault = exc
            if res is not None:
                try:
                    self.bus.write(res.command)
                    self._ref_q, self._ref_u, self._track_ref = q_ref, u_ref, q_ref
                except BusError as exc:
                    error = error or exc
                    if isinstance(exc, PortError):
                        error = exc
        end = self.clock.now()
        self._last_work_s = end - start
        miss = self.timing.done(end)
        self._record(t_plan, start, period, end - start, q_ref, track_ref, res, fb, miss)
        self.cycles += 1
        if self.phase == "play":
            self.play_cycles += 1
        if res is not None and res.reasons:
            for reason in res.reasons:
                if reason[:2] not in self._limit_reported:
                    self._limit_reported.add(reason[:2])
                    self._event("limit", "clamped: " + self.limiter.describe(reason), "warning")
        if fault is not None:
            raise fault
        if error is not None:
            self._event("comm", f"communication error: {error}", "warning")
            if isinstance(error, PortError):
                raise error
            self.budget.failure(error)
            return
        self.budget.success()

    def _record(
        self,
        t_plan: float,
        start: float,
        period: float,
        busy: float,
        q_ref: FloatArray,
        track_ref: FloatArray | None,
        res: LimiterResult | None,
        fb: Feedback | None,
        miss: bool,
    ) -> None:
        """Fill the cycle record, account for it in the statistics, write it to the log."""
        r = self._rec
        r["cycle"] = self.cycles
        r["phase"] = PHASE_INDEX[self.phase]
        flags = (FLAG_COMM_OK if fb is not None else 0) | (FLAG_DEADLINE_MISS if miss else 0)
        limited = res is not None and bool(res.limited.any())
        r["flags"] = flags | (FLAG_LIMITED if limited else 0)
        r["t_plan_s"] = t_plan
        r["t_s"] = start - self._t0
        r["period_s"] = period
        r["busy_s"] = busy
        r["q_ref_rad"] = q_ref
        r["q_track_rad"] = track_ref if track_ref is not None else np.nan
        if res is not None:
            r["q_cmd_rad"] = res.command.position_rad
            r["i_cmd_A"] = res.command.current_A
            r["limited"] = res.limited
        else:  # nothing was sent this cycle
            r["q_cmd_rad"] = np.nan
            r["i_cmd_A"] = np.nan
            r["limited"] = 0
        if fb is not None:
            with np.errstate(over="ignore", invalid="ignore"):  # a wild read-back → ±inf
                r["q_rad"] = fb.position_rad
                r["qd_rad_s"] = fb.velocity_rad_s
                r["i_A"] = fb.current_A
                r["temperature_C"] = fb.temperature_C
                r["voltage_V"] = fb.voltage_V
            r["hw_error"] = np.clip(fb.hardware_error, 0, 255)
        else:
            for key in ("q_rad", "qd_rad_s", "i_A", "temperature_C", "voltage_V"):
                r[key] = np.nan
            r["hw_error"] = 0
        self._batch[self._batched] = self._rec
        self._batched += 1
        if self._batched == STATS_BATCH:
            self._flush_stats()
        if self.log is not None:
            self.log.write_cycle()

    def _flush_stats(self) -> None:
        """Account for the batched records in `stats`."""
        if self._batched:
            self.stats.add(self._batch[: self._batched])
            self._batched = 0

    # -- set-up -----------------------------------------------------------------------------
    def _read_present(self, attempts: int = 5) -> Feedback:
        last: BaseException | None = None
        for _ in range(attempts):
            try:
                return self.bus.read()
            except PortError:
                raise
            except BusError as exc:
                last = exc
                self._event("comm", f"reading the present pose: {exc}", "warning")
        raise BusError(f"could not read the present pose in {attempts} attempts: {last}") from last

    def _stream(
        self,
        t: FloatArray,
        q: FloatArray,
        qd: FloatArray,
        u: FloatArray,
        rate: float,
        check: bool = True,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, Command]:
        """Resample at `rate` [Hz], realise the torques, set the limiter's period; with `check`
        refuse (stop mode) or announce (clamp mode) goals the limiter would have to change.
        A plan whose resampled goals would exceed MAX_STREAM_BYTES is refused first."""
        cfg = self.config
        span = float(t[-1] - t[0])
        cycles = math.floor(span * rate) + 2
        nbytes = cycles * len(self.names) * 8 * 7
        if nbytes > MAX_STREAM_BYTES:
            raise ConfigError(
                f"at {rate:g} Hz the plan's {span:.6g} s are {cycles} cycles "
                f"({nbytes / 2**20:.0f} MiB of goals); expected at most "
                f"{MAX_STREAM_BYTES / 2**20:.0f} MiB: pass a lower --rate (or --max-rate), or "
                "split the plan"
            )
        ts, qs, qds, us = resample(t, q, qd, u, rate)
        anchor = self.limiter.last_position_rad if self.limiter is not None else None
        self.limiter = CommandLimiter(
            self.limits,
            self.model.mode,
            1.0 / rate,
            cfg.on_limit,
            cfg.step_factor,
            joint_names=self.names,
        )
        if anchor is not None:
            self.limiter.reset(anchor)
        stream = self.model.realise(qs, qds, us)
        if check:
            report = validate_stream(stream, self.limiter, t=ts)
            if not report.ok:
                if cfg.on_limit is LimitAction.STOP:
                    raise TrajectoryRefusedError(report)
                self._note(
                    f"{len(report.violations)} run(s) of goals will be clamped at run time "
                    f"(--on-limit clamp), e.g. {report.violations[0]}"
                )
        return ts, qs, qds, us, stream

    def _min_rate_hz(self) -> float:
        """The lowest stream rate the servos' Bus Watchdog allows: 3 cycles per watchdog time."""
        w = self.bus.info.watchdog_s
        return 3.0 / w if w else 0.0

    def _require_limiter(self) -> CommandLimiter:
        if self.limiter is None:
            raise SafetyError("Player: no command limiter; the stream is not set up")
        return self.limiter

    def _probe_rate(self, hold: Command) -> float:
        """The highest rate the bus sustains [Hz], found holding the present pose (torque on,
        checks on) in trials of `probe_cycles` paced cycles, at most 8, from max_rate_hz.

        A trial passes if at most one cycle missed its deadline and the 95th percentile w of a
        cycle's work is within 1 / rate_margin of the period. After a pass the next trial runs
        at 1 / (rate_margin · w) (below the lowest failed rate), after a failure at
        min(0.85 · rate, 1 / (rate_margin · w)) (above the highest passed one); the search ends
        when the next rate would differ from the last by less than 10 %. Pacing matters: the
        idle part of each period is when the servos (or the emulator) take in the last write.
        Times come from the player's clock.
        """
        cfg = self.config
        self._set_phase("probe")
        q = hold.position_rad
        z = np.zeros_like(q)
        rate = cfg.max_rate_hz
        best: float | None = None
        failed: float | None = None
        trials = []
        for _ in range(8):
            self.rate_hz = rate  # the safe end runs at the rate in force
            self.timing.set_period(1.0 / rate)
            misses = 0
            busy = []
            for _ in range(cfg.probe_cycles):
                self._check_interrupt()
                self._cycle(0.0, q, z, z, cmd=hold, force_clamp=True)
                misses += int(bool(self._rec["flags"] & FLAG_DEADLINE_MISS))
                busy.append(self._last_work_s)
            work = float(np.percentile(busy[5:], 95))
            ok = misses <= 1 and cfg.rate_margin * work <= 1.0 / rate
            trials.append(f"{rate:.0f} Hz {'ok' if ok else 'too fast'} (p95 {work * 1e3:.2f} ms)")
            fit = 1.0 / (cfg.rate_margin * work) if work > 0 else cfg.max_rate_hz
            if ok:
                best = rate
                nxt = min(cfg.max_rate_hz, fit)
                if failed is not None:
                    nxt = min(nxt, 0.5 * (rate + failed))
            else:
                failed = rate
                nxt = min(0.85 * rate, fit)
                if best is not None:
                    nxt = max(nxt, 0.5 * (rate + best))
            nxt = max(10.0, math.floor(nxt / 10.0) * 10.0)
            if abs(nxt - rate) < 0.1 * rate and best is not None:
                break
            rate = nxt
        rate = best if best is not None else rate
        floor = self._min_rate_hz()
        if rate < floor:
            raise BusError(
                f"the bus sustains {rate:.0f} Hz ({trials[-1]}), below the {floor:.0f} Hz its "
                f"Bus Watchdog of {3e3 / floor:.0f} ms needs"
            )
        self._event(
            "rate",
            f"probed holding still: {'; '.join(trials)} → stream rate {rate:.0f} Hz",
            rate_hz=rate,
            trials=trials,
        )
        return rate

    def _rest_pose(self, q_first: FloatArray) -> FloatArray:
        if self.config.rest == "zero":
            pose = np.zeros(len(self.names))
        elif self.config.rest == "first":
            pose = q_first
        else:
            pose = self.start_rad if self.start_rad is not None else q_first
        return np.clip(pose, self.limits.lower_rad, self.limits.upper_rad)

    def _ramp(
        self,
        q_from: FloatArray,
        q_to: FloatArray,
        u_from: FloatArray,
        u_to: FloatArray,
        t_plan: float,
        force_clamp: bool = False,
    ) -> None:
        speed = np.minimum(self.config.ramp_speed_rad_s, self.limits.velocity_rad_s)
        path, progress = min_jerk_ramp(q_from, q_to, speed, self.rate_hz, self.config.ramp_min_s)
        z = np.zeros_like(q_from)
        for q, s in zip(path, progress, strict=True):
            self._check_interrupt()
            u = u_from + s * (u_to - u_from)
            self._cycle(t_plan, q, z, u, force_clamp=force_clamp)

    def _hold(self, q: FloatArray, u: FloatArray | None, t_plan: float, seconds: float) -> None:
        n = max(1, math.ceil(seconds * self.rate_hz))
        z = np.zeros_like(q)
        for _ in range(n):
            self._check_interrupt()
            self._cycle(t_plan, q, z, z if u is None else u, hold=u is None, force_clamp=True)

    # -- the whole run ----------------------------------------------------------------------
    def play(self, t: FloatArray, q: FloatArray, qd: FloatArray, u: FloatArray) -> PlaybackResult:
        """Play (t [s], q [rad], q̇ [rad/s], u [N·m]) arrays, joints in the hand's order.

        The arrays must have passed `validate_trajectory`; refusals found here (start pose,
        command stream) raise before torque is switched on. Signals are deferred for the whole
        run (`dexbot.driver.interrupts.deferred`): the result reports the first one. Under the
        `dexbot` command (raising mode) a signal nobody took is raised as `Interrupted` when
        this returns, unless the caller holds a `deferred()` block of its own.
        """
        with deferred() as deferral:
            result = self._play(t, q, qd, u)
            deferral.context = result.status_line()
        return result

    def _play(self, t: FloatArray, q: FloatArray, qd: FloatArray, u: FloatArray) -> PlaybackResult:
        cfg = self.config
        reason, message = "completed", "the trajectory was played to its end"
        error: BaseException | None = None
        planned = 0
        action = cfg.end
        self._q_first = np.asarray(q[0], dtype=float)
        self.bus.set_checkpoint(self._checkpoint)
        opened = False
        torque_off = False
        try:
            try:
                info = self.bus.connect()
                self.bus.set_checkpoint(None)
                self._check_interrupt()
                self._event("bus", f"connected: {info.kind} on {info.port}", info=info)
                for n in info.notes:
                    self._note(n, "note")
                present = self._read_present()
                self.start_rad = present.position_rad.copy()
                self._check_start_pose(present.position_rad)
                # The command stream is checked before torque on, at the probe's rate (max_rate)
                # when the rate is to be probed: a stricter step limit than any lower rate's.
                rate = float(cfg.rate_hz) if cfg.rate_hz is not None else cfg.max_rate_hz
                if rate < self._min_rate_hz():
                    raise ConfigError(
                        f"stream rate {rate:g} Hz is too low for the servos' Bus Watchdog of "
                        f"{3e3 / self._min_rate_hz():.0f} ms (expected ≥ "
                        f"{self._min_rate_hz():.0f} Hz, 3 cycles per watchdog period)"
                    )
                ts, qs, qds, us, stream = self._stream(t, q, qd, u, rate)
                self.fb = self._read_present()
                limiter = self._require_limiter()
                limiter.reset(self.fb.position_rad)
                hold = self.model.hold(limiter.last_position_rad, self.fb)
                self._ref_q = self._track_ref = limiter.last_position_rad
                self._check_interrupt()  # a signal before torque on: torque never comes on
                self._set_phase("torque_on")
                self.bus.set_checkpoint(self._checkpoint)
                self.torque_is_on = True  # from the first enable on, as far as ending goes
                self.bus.torque_on(hold)
                self.bus.set_checkpoint(None)
                self._event("torque", "torque on, holding the present pose")
                self.rate_hz = rate
                if cfg.rate_hz is None:  # hold still at full speed, timing each cycle
                    rate = self._probe_rate(hold)
                    ts, qs, qds, us, stream = self._stream(t, q, qd, u, rate, check=False)
                self.rate_hz = rate
                planned = len(ts)
                self.timing.set_period(1.0 / rate)
                # -- ramp in --
                self._set_phase("ramp_in")
                self._moved = True
                q0 = self._require_limiter().last_position_rad
                self._ramp(q0, qs[0], np.zeros_like(us[0]), us[0], float(ts[0]))
                # -- play --
                self._set_phase("play")
                self._event(
                    "stream",
                    f"{planned} frames at {self.rate_hz:.0f} Hz, mode {self.model.mode.name}",
                    rate_hz=self.rate_hz,
                    frames=planned,
                    torque_mode=self.model.mode,
                    bus=self.bus.info,
                )
                self._stream_cycles(ts, qs, qds, us, stream, planned)
            except _InterruptedError:
                reason, action = "interrupted", (cfg.end if self._moved else "off")
                message = f"stopped by {signal_name(self._signal or 0)} during {self.phase}"
                self._event("interrupt", message, "warning")
            except ConfigError as exc:  # a refusal (trajectory, start pose, settings)
                reason, message, error, action = "refused", str(exc), exc, "off"
            except WatchdogExpiredError as exc:  # goals are refused now: no hold, no ramp
                reason, message, error, action = "fault", str(exc), exc, "off"
                self._event("fault", str(exc), "error")
            except (ServoFaultError, SafetyError) as exc:
                reason, message, error, action = "fault", str(exc), exc, cfg.on_fault
                self._event("fault", str(exc), "error")
            except BusError as exc:
                reason, message, error, action = "fault", str(exc), exc, "off"
                self._event("fault", str(exc), "error")
            except Exception as exc:  # a bug: still end safely, then re-raise
                reason, message, error, action = "fault", f"{type(exc).__name__}: {exc}", exc, "off"
                self._event("fault", message, "error")
            self.bus.set_checkpoint(None)
            done, cut = self._safe_end(action, reason)
            if done:
                message += f"; {done}"
            if cut is not None:
                if reason == "completed":
                    reason = "fault"
                    message = "the trajectory was played to its end, but " + message
                if error is None or isinstance(error, DexbotError):
                    error = error or cut
        finally:
            self.bus.set_checkpoint(None)
            opened = self._opened = self._opened or self.bus.opened
            self.phase = "torque_off"
            trace_phase("torque_off")
            torque_off = self._torque_off() if opened else False
            try:
                self.bus.close()
            except BusError as exc:
                self._note(f"closing the port failed: {exc}")
            self._observe_signals()
            self.phase = "done"
        if self._signal is not None and reason == "completed":
            reason = "interrupted"
            message = (
                f"{signal_name(self._signal)} during {self._signal_phase}, after the "
                f"trajectory was played to its end; {message.split('; ', 1)[-1]}"
            )
        elif self._signal is not None and reason != "interrupted":
            message += f"; {signal_name(self._signal)} during {self._signal_phase} (ignored)"
        result = self._result(reason, message, error, planned, torque_off)
        result.port_opened = opened
        if self.log is not None:
            if opened:
                self._event(
                    "end",
                    result.status_line(),
                    "info" if result.ok else "error",
                    reason=reason,
                    exit_status=result.exit_status,
                    torque_off=torque_off,
                    signal=self._signal,
                    stats=self.stats.as_dict(),
                    summary=result.lines(),
                )
                self.log.close()
            else:
                self.log.discard()
                result.log_path = None
        if error is not None and not isinstance(error, DexbotError):
            raise error
        return result

    def _stream_cycles(
        self,
        ts: FloatArray,
        qs: FloatArray,
        qds: FloatArray,
        us: FloatArray,
        stream: Command,
        planned: int,
    ) -> None:
        """The play phase: one cycle per resampled frame, with the progress bar."""
        pbar = _progress(planned, self.config.progress, self.rate_hz)
        precomputed = self.model.mode is not TorqueMode.CURRENT
        try:
            for k in range(planned):
                self._check_interrupt()
                cmd = Command(stream.position_rad[k], stream.current_A[k]) if precomputed else None
                self._cycle(float(ts[k]), qs[k], qds[k], us[k], cmd=cmd)
                if pbar is not None:
                    try:
                        pbar.update(1)
                    except (OSError, ValueError):  # the terminal went away (SIGHUP)
                        pbar = None
        finally:
            if pbar is not None:
                with contextlib.suppress(OSError, ValueError):
                    pbar.close()

    def _check_start_pose(self, q: FloatArray) -> None:
        tol = self.config.start_tolerance_rad
        lo, hi = self.limits.lower_rad, self.limits.upper_rad
        bad = (q < lo - tol) | (q > hi + tol) | ~np.isfinite(q)
        if bad.any():
            report = ValidationReport(source="the hand's present pose")
            for j in np.flatnonzero(bad):
                limit = lo[j] if q[j] < lo[j] else hi[j]
                report.violations.append(
                    Violation(
                        "start",
                        f"at {q[j]:.4f} rad, outside [{lo[j]:.4f}, {hi[j]:.4f}] rad by more "
                        f"than {tol} rad; move it inside its limits by hand and retry",
                        joint=self.names[j],
                        value=float(q[j]),
                        limit=float(limit),
                        unit="rad",
                    )
                )
            raise TrajectoryRefusedError(report)

    def _safe_end(self, action: str, reason: str) -> tuple[str, DexbotError | None]:
        """The end action while torque is still on; (what was done, the error that cut it
        short). Not interruptible: signals are logged and ignored; the read-back checks stay
        on (only what is new trips them).

        From the reference that produced the last goal (so the first goal of the end repeats
        the last one), or after a fault from the measured pose with no planned torque.
        """
        if not self.torque_is_on:
            return (
                ("the hand had not moved: torque was never switched on", None)
                if (reason == "interrupted")
                else ("", None)
            )
        if action == "off" or self.limiter is None or not math.isfinite(self.rate_hz):
            if not self._moved and reason == "interrupted":
                done = "torque off where the hand stood (it had not moved)"
            else:
                done = "torque off at once"
            self._event("safe_end", done, "warning")
            return (done, None)
        self.budget = CommBudget(3, 10)
        self._ending = True
        self.monitor.begin_safe_end(self.fb)
        done = ""
        try:
            q_from, u_from = self._ref_q, self._ref_u
            if reason == "fault":
                if self.fb is not None:
                    q_from = self.fb.position_rad
                q_from = np.clip(q_from, self.limits.lower_rad, self.limits.upper_rad)
                u_from = np.zeros_like(u_from)
            if action == "rest":
                done = f"ramped to the rest pose ({self.config.rest})"
                self._set_phase("ramp_out")
                rest = self._rest_pose(self._q_first)
                z = np.zeros_like(u_from)
                self._ramp(q_from, rest, u_from, z, float("nan"), force_clamp=True)
                self._set_phase("hold")
                self._hold(rest, None, float("nan"), self.config.hold_s)
            else:
                done = f"held for {self.config.hold_s:g} s"
                self._set_phase("hold")
                self._hold(q_from, u_from, float("nan"), self.config.hold_s)
        except DexbotError as exc:
            text = f"the safe end was cut short in {self.phase} ({exc}): torque off at once"
            self._event("safe_end", text, "error")
            return (text, exc)
        self._event("safe_end", done)
        return (done, None)

    def _torque_off(self) -> bool:
        """Torque off with retries; True once every servo reads back Torque Enable = 0."""
        last: BaseException | None = None
        for _ in range(3):
            try:
                self.bus.torque_off()
                for note in self.bus.pop_notes():
                    self._note(note)
                if not np.any(self.bus.torque_enabled()):
                    self.torque_is_on = False
                    self._event("torque", "torque off, confirmed by read-back")
                    return True
                last = BusError("a servo still reads Torque Enable = 1")
            except BusError as exc:
                last = exc
            except KeyboardInterrupt as exc:  # (another thread's Ctrl-C) keep trying
                last = exc
        self._event("torque", f"torque off NOT confirmed: {last}", "error")
        self.notes.append(
            f"torque off could not be confirmed ({last}); the servos' Bus Watchdog stops them "
            "once the host falls silent; switch the hand's power off"
        )
        return False

    def _result(
        self,
        reason: str,
        message: str,
        error: BaseException | None,
        planned: int,
        torque_off: bool,
    ) -> PlaybackResult:
        self._flush_stats()
        st = self.stats
        period = st.period()
        j = st.max_tracking_joint
        return PlaybackResult(
            reason=reason,
            message=message,
            error=error,
            rate_hz=self.rate_hz,
            cycles=st.cycles,
            play_cycles=int(st.phase_cycles[PHASE_INDEX["play"]]),
            planned_play_cycles=planned,
            deadline_misses=st.deadline_misses,
            period_p50_s=period["p50"],
            period_p99_s=period["p99"],
            period_max_s=period["max"],
            max_tracking_error_rad=st.max_tracking_error_rad,
            max_tracking_joint=self.names[j] if j is not None else None,
            max_tracking_t_s=st.max_tracking_t_s,
            comm_errors=st.cycles_without_readback,
            limited={self.names[k]: int(c) for k, c in enumerate(st.limited) if c},
            torque_off=torque_off,
            log_path=str(self.log.path) if self.log is not None else None,
            notes=list(self.notes),
            signal=self._signal,
            stats=st,
        )


def _progress(total: int, enabled: bool, rate_hz: float) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total, unit="frame", desc=f"play @{rate_hz:.0f} Hz", mininterval=0.25, leave=False
    )
