"""Safety: the trajectory check before any motion, the command limiter, the read-back checks.

Three layers, each usable alone:
- `validate_trajectory` (and `validate_stream` for the resampled, torque-realised goals): every
  violation of the hand's joint names, servo IDs and effective limits, NaN/Inf and time order,
  collected into one `ValidationReport`; playback refuses before opening a port if it fails.
- `CommandLimiter`: on every cycle, clamps (or stops on, as configured) goals outside the
  position limits, steps larger than the velocity limit allows, and currents beyond the current
  limit; `check_command` is the stateless last guard the buses apply before encoding.
- `FeedbackMonitor` and `CommBudget`: tracking error, over-current, temperature, voltage and
  hardware-error checks on what is read back, and a bounded budget of communication errors.
The limits are always the hand's effective `LimitArrays` (`Hand.limits`), those the planner used.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.bus.base import (
    BoolArray,
    Command,
    Feedback,
    FloatArray,
    TorqueMode,
)
from dexbot.errors import BusError, SafetyError, ServoFaultError, TrajectoryError
from dexbot.robot.limits import LimitArrays
from dexbot.servo.facts import describe_hardware_error

_TOL = 1e-9


# ---------------------------------------------------------------------------------------------
# Validation before any motion
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Violation:
    """One violation, or one run of consecutive frames of the same violation on one joint.

    t_s/t_end_s: first/last time of the run [s]; worst_t_s: when `value` (the worst) occurred;
    limit: the bound it broke (same unit as value).
    """

    kind: str
    message: str
    joint: str | None = None
    t_s: float | None = None
    t_end_s: float | None = None
    frames: int = 1
    value: float | None = None
    worst_t_s: float | None = None
    limit: float | None = None
    unit: str = ""

    def __str__(self) -> str:
        parts = [f"{self.kind:<9}"]
        if self.joint is not None:
            parts.append(f"joint {self.joint!r}")
        if self.t_s is not None:
            if self.t_end_s is not None and self.frames > 1:
                parts.append(f"t={self.t_s:.4f}..{self.t_end_s:.4f} s ({self.frames} frames)")
            else:
                parts.append(f"t={self.t_s:.4f} s")
        parts.append(self.message)
        return "  ".join(parts)


@dataclass
class ValidationReport:
    """Every violation found, and warnings that do not refuse."""

    source: str
    violations: list[Violation] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.violations

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for v in self.violations:
            out[v.kind] = out.get(v.kind, 0) + 1
        return out

    def summary(self) -> str:
        """One line: what was refused and why."""
        if self.ok:
            return f"{self.source}: passed every check"
        kinds = ", ".join(f"{k}: {n}" for k, n in self.counts().items())
        return f"{self.source}: refused, {len(self.violations)} violation(s) ({kinds})"

    def format(self) -> str:
        """The full report, one violation (run) per line."""
        lines = [self.summary()]
        lines += [f"  {v}" for v in self.violations]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def raise_if_failed(self) -> None:
        if not self.ok:
            raise TrajectoryRefusedError(self)


REFUSAL_LISTED = 5
"""Violations a refusal's one-line message lists (the report holds them all)."""


class TrajectoryRefusedError(TrajectoryError):
    """A trajectory failed validation; `report` holds every violation.

    The message is one line: the summary, then the first REFUSAL_LISTED violations (joint,
    time, worst value and limit), then how many more there are."""

    def __init__(self, report: ValidationReport):
        shown = [" ".join(str(v).split()) for v in report.violations[:REFUSAL_LISTED]]
        more = len(report.violations) - len(shown)
        text = report.summary()
        if shown:
            text += ": " + "; ".join(shown)
        if more > 0:
            text += f"; and {more} more"
        super().__init__(text)
        self.report = report


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end] index pairs (inclusive) of the runs of True in a 1-D mask."""
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _report_runs(
    report: ValidationReport,
    kind: str,
    joint: str | None,
    t: FloatArray,
    values: FloatArray,
    bad: NDArray[np.bool_],
    limit: FloatArray | float | None,
    unit: str,
    what: str,
) -> None:
    """One Violation per run of `bad`, with the worst |value| in the run."""
    for a, b in _runs(bad):
        seg = values[a : b + 1]
        finite = np.isfinite(seg)
        k = a + int(np.argmax(np.where(finite, np.abs(seg), -np.inf))) if finite.any() else a
        lim = None
        if limit is not None:
            lim = float(np.broadcast_to(limit, values.shape)[k])
        value = float(values[k])
        if lim is not None:
            message = f"{what} {value:.6g} {unit} at t={_fmt_t(t[k])} s, limit {lim:.6g} {unit}"
        else:
            message = f"{what} {value} at t={_fmt_t(t[k])} s"
        report.violations.append(
            Violation(
                kind=kind,
                message=message,
                joint=joint,
                t_s=_t_or_none(t[a]),
                t_end_s=_t_or_none(t[b]),
                frames=b - a + 1,
                value=value,
                worst_t_s=_t_or_none(t[k]),
                limit=lim,
                unit=unit,
            )
        )


def _fmt_t(t: float) -> str:
    return f"{t:.4f}" if math.isfinite(t) else str(t)


def _t_or_none(t: float) -> float | None:
    return float(t) if math.isfinite(t) else None


def validate_trajectory(traj: Any, hand: Any, source: str = "trajectory") -> ValidationReport:
    """Check a `Trajectory` against a `Hand` and collect every violation.

    Checks: shapes; joint names (unknown, missing, duplicated) and servo IDs against the hand;
    time finite and strictly increasing; q, q̇, u finite; q within [lower, upper] [rad]; |q̇| and
    the finite-difference speed |Δq/Δt| within the velocity limit [rad/s]; |u| within the torque
    limit [N·m] and |u|/K_t within the current limit [A]. Joints are matched by name, never by
    index; the trajectory may list them in any order.
    """
    report = ValidationReport(source=source)
    t = np.asarray(traj.t, dtype=float)
    names = [str(x) for x in traj.joint_names]
    F = t.shape[0] if t.ndim == 1 else -1
    n = len(names)
    if F < 1:
        report.violations.append(
            Violation("structure", f"expected a 1-D time array with ≥1 frame, found {t.shape}")
        )
        return report
    for key in ("q", "qd", "u"):
        shape = np.shape(getattr(traj, key))
        if shape != (F, n):
            report.violations.append(
                Violation("structure", f"'{key}' expected shape ({F}, {n}), found {shape}")
            )
    if len(traj.servo_ids) != n:
        report.violations.append(
            Violation(
                "structure",
                f"{n} joint names but {len(traj.servo_ids)} servo IDs; expected one each",
            )
        )
    if not report.ok:
        return report

    # -- names and IDs ------------------------------------------------------------------------
    hand_index = {name: i for i, name in enumerate(hand.joint_names)}
    seen: dict[str, int] = {}
    for j, name in enumerate(names):
        if name in seen:
            report.violations.append(
                Violation("joint", f"listed twice (columns {seen[name]} and {j})", joint=name)
            )
        seen.setdefault(name, j)
        if name not in hand_index:
            report.violations.append(
                Violation(
                    "joint",
                    f"unknown to hand {hand.name!r}; its joints are {list(hand.joint_names)}",
                    joint=name,
                )
            )
            continue
        expected_id = hand.servo_ids[hand_index[name]]
        if int(traj.servo_ids[j]) != expected_id:
            report.violations.append(
                Violation(
                    "servo id",
                    f"servo ID {int(traj.servo_ids[j])} in the trajectory, but hand "
                    f"{hand.name!r} drives it with servo ID {expected_id}",
                    joint=name,
                )
            )
    missing = [name for name in hand.joint_names if name not in seen]
    if missing:
        report.violations.append(
            Violation(
                "joint",
                f"hand {hand.name!r} joint(s) {missing} have no column in the trajectory; "
                "expected every servo commanded",
            )
        )
    header_hand = (getattr(traj, "header", None) or {}).get("hand")
    if header_hand is not None and header_hand != hand.name:
        report.warnings.append(
            f"the trajectory was planned for hand {header_hand!r}, playing on {hand.name!r}"
        )

    # -- time ---------------------------------------------------------------------------------
    idx = np.arange(F, dtype=float)
    bad_t = ~np.isfinite(t)
    _report_runs(report, "nan", None, idx, t, bad_t, None, "", "time value (frame index shown)")
    if F > 1:
        dt = np.diff(t)
        bad = ~(dt > 0)
        bad &= np.isfinite(dt)
        for a, b in _runs(bad):
            for k in range(a, b + 1):
                report.violations.append(
                    Violation(
                        "time",
                        f"t[{k + 1}]={t[k + 1]:.6g} s follows t[{k}]={t[k]:.6g} s; expected "
                        "strictly increasing time",
                        t_s=_t_or_none(t[k]),
                    )
                )
    if math.isfinite(t[0]) and t[0] < 0:
        report.warnings.append(f"time starts at {t[0]:.6g} s (< 0); playback starts at t[0]")

    # -- values per joint ---------------------------------------------------------------------
    lim: LimitArrays = hand.limits
    kt = np.asarray(hand.units.torque_constant_Nm_per_A, dtype=float)
    t_show = np.where(np.isfinite(t), t, np.nan)
    for j, name in enumerate(names):
        if name not in hand_index:
            continue
        h = hand_index[name]
        q = np.asarray(traj.q[:, j], dtype=float)
        qd = np.asarray(traj.qd[:, j], dtype=float)
        u = np.asarray(traj.u[:, j], dtype=float)
        for key, arr in (("q", q), ("qd", qd), ("u", u)):
            _report_runs(
                report, "nan", name, t_show, arr, ~np.isfinite(arr), None, "", f"'{key}' is"
            )
        lo, hi = float(lim.lower_rad[h]), float(lim.upper_rad[h])
        _report_runs(report, "position", name, t_show, q, q < lo - _TOL, lo, "rad", "q")
        _report_runs(report, "position", name, t_show, q, q > hi + _TOL, hi, "rad", "q")
        vlim = float(lim.velocity_rad_s[h])
        _report_runs(
            report, "velocity", name, t_show, qd, np.abs(qd) > vlim + _TOL, vlim, "rad/s", "qd"
        )
        if F > 1:
            with np.errstate(invalid="ignore", divide="ignore"):
                speed = np.diff(q) / np.diff(t)
            bad = np.abs(speed) > vlim * (1 + 1e-6) + _TOL
            _report_runs(report, "velocity", name, t_show[:-1], speed, bad, vlim, "rad/s", "Δq/Δt")
        tlim = float(lim.torque_Nm[h])
        _report_runs(report, "torque", name, t_show, u, np.abs(u) > tlim + _TOL, tlim, "N·m", "u")
        ilim = float(lim.current_limit_A[h])
        if math.isfinite(ilim):
            amps = np.abs(u) / kt[h]
            _report_runs(
                report, "current", name, t_show, amps, amps > ilim + _TOL, ilim, "A", "|u|/K_t"
            )

    # -- the limits the plan was made within --------------------------------------------------
    plan_limits = getattr(traj, "limits", None) or {}
    for key, ours in (
        ("limit_lower_rad", lim.lower_rad),
        ("limit_upper_rad", lim.upper_rad),
        ("limit_velocity_rad_s", lim.velocity_rad_s),
        ("limit_torque_Nm", lim.torque_Nm),
    ):
        theirs = plan_limits.get(key)
        if theirs is None or np.shape(theirs) != (n,):
            continue
        for j, name in enumerate(names):
            if name in hand_index and abs(float(theirs[j]) - float(ours[hand_index[name]])) > 1e-6:
                report.warnings.append(
                    f"joint {name!r}: planned with {key}={float(theirs[j]):.6g}, this hand's "
                    f"effective limit is {float(ours[hand_index[name]]):.6g}"
                )
    return report


def align_to_hand(traj: Any, hand: Any) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(t, q, qd, u) with the columns in the hand's joint order (matched by name) [s, rad, …]."""
    names = [str(x) for x in traj.joint_names]
    order = [names.index(name) for name in hand.joint_names]
    return (
        np.asarray(traj.t, dtype=float),
        np.asarray(traj.q, dtype=float)[:, order],
        np.asarray(traj.qd, dtype=float)[:, order],
        np.asarray(traj.u, dtype=float)[:, order],
    )


# ---------------------------------------------------------------------------------------------
# Run time: the command limiter
# ---------------------------------------------------------------------------------------------
class LimitAction(enum.Enum):
    """What the limiter does with a goal outside the limits."""

    CLAMP = "clamp"  # bring it to the nearest allowed value and carry on (logged)
    STOP = "stop"  # raise SafetyError; playback brings the hand to its safe state


@dataclass(frozen=True)
class LimiterResult:
    """A command as sent, which joints were limited, and by which limit ("position", …)."""

    command: Command
    limited: BoolArray
    reasons: tuple[tuple[str, int, float, float], ...]  # (kind, joint index, asked, sent)


class CommandLimiter:
    """Keeps every goal within the limits and every step within the velocity limit.

    Per cycle and joint: NaN goals are replaced by the previous goal; positions are clipped to
    [lower, upper] [rad]; the step from the previous goal to at most
    step_factor · velocity_limit · period_s [rad] (step_factor 1: a goal never moves faster than
    the joint's velocity limit); goal currents to [0, i_limit] (current-based position) or
    [−i_limit, i_limit] (current) [A]. In STOP mode any of these raises SafetyError
    instead (nothing is sent). `reset` anchors the step limit at the present position.
    """

    def __init__(
        self,
        limits: LimitArrays,
        mode: TorqueMode,
        period_s: float,
        action: LimitAction = LimitAction.CLAMP,
        step_factor: float = 1.0,
        joint_names: list[str] | None = None,
    ):
        if not period_s > 0:
            raise SafetyError(f"CommandLimiter: expected a period > 0 s, found {period_s}")
        if not step_factor > 0:
            raise SafetyError(f"CommandLimiter: expected step_factor > 0, found {step_factor}")
        self.limits = limits
        self.mode = mode
        self.action = action
        self.period_s = period_s
        self.step_factor = step_factor
        # 1 ppm over the limit: a plan exactly at its velocity limit (validated to 1 ppm) is not
        # clamped by rounding.
        self.max_step_rad = (
            step_factor * (1 + 1e-6) * np.asarray(limits.velocity_rad_s, dtype=float) * period_s
        )
        self.joint_names = joint_names or [str(j) for j in range(len(limits.lower_rad))]
        self._lo = np.asarray(limits.lower_rad, dtype=float)
        self._hi = np.asarray(limits.upper_rad, dtype=float)
        self._ilim = np.asarray(limits.current_limit_A, dtype=float)
        self._ilo = (
            np.zeros_like(self._ilim) if mode is TorqueMode.CURRENT_POSITION else -self._ilim
        )
        self._prev_q: FloatArray | None = None
        self._prev_i = np.zeros_like(self._ilim)
        self._zero_i = np.zeros_like(self._ilim)
        self._none_limited = np.zeros(len(self._ilim), dtype=bool)

    @property
    def anchored(self) -> bool:
        return self._prev_q is not None

    @property
    def last_position_rad(self) -> FloatArray:
        if self._prev_q is None:
            raise SafetyError("CommandLimiter: no command yet; call reset(present position)")
        return self._prev_q.copy()

    def reset(self, position_rad: FloatArray, current_A: FloatArray | None = None) -> None:
        """Anchor the step limit at `position_rad` [rad] (clipped into the limits)."""
        q = np.asarray(position_rad, dtype=float)
        if not np.all(np.isfinite(q)):
            raise SafetyError(f"CommandLimiter.reset: non-finite position {q}")
        self._prev_q = np.clip(q, self._lo, self._hi)
        if current_A is not None:
            self._prev_i = np.clip(np.nan_to_num(current_A), self._ilo, self._ilim)

    def apply(self, cmd: Command, force_clamp: bool = False) -> LimiterResult:
        """The command to send; in STOP mode (unless `force_clamp`) SafetyError on any limit."""
        if self._prev_q is None:
            raise SafetyError("CommandLimiter: not anchored; call reset(present position) first")
        asked_q = np.asarray(cmd.position_rad, dtype=float)
        asked_i = np.asarray(cmd.current_A, dtype=float)
        prev = self._prev_q
        # Fast path: every goal already within the position limits and the step, every
        # current within its limits (NaN fails the equality and takes the full path).
        q_fast = np.minimum(
            np.maximum(asked_q, np.maximum(prev - self.max_step_rad, self._lo)),
            np.minimum(prev + self.max_step_rad, self._hi),
        )
        if self.mode is TorqueMode.POSITION:
            i_fast, i_same = self._zero_i, True
        else:
            i_fast = np.minimum(np.maximum(asked_i, self._ilo), self._ilim)
            i_same = bool((i_fast == asked_i).all())  # NaN: not equal, the full path
        if i_same and bool((q_fast == asked_q).all()):
            self._prev_q = q_fast
            self._prev_i = i_fast
            return LimiterResult(Command(q_fast, i_fast), self._none_limited, ())
        q = np.where(np.isfinite(asked_q), asked_q, prev)
        q_pos = np.clip(q, self._lo, self._hi)
        q_out = np.clip(q_pos, prev - self.max_step_rad, prev + self.max_step_rad)
        if self.mode is TorqueMode.POSITION:
            i_out = np.zeros_like(self._ilim)
            i_bad = np.zeros(len(i_out), dtype=bool)
        else:
            i = np.where(np.isfinite(asked_i), asked_i, self._prev_i)
            i_out = np.clip(i, self._ilo, self._ilim)
            i_bad = ~np.isfinite(asked_i) | (i_out != asked_i)
        nan_q = ~np.isfinite(asked_q)
        pos_bad = (q_pos != q) & ~nan_q
        step_bad = (q_out != q_pos) & ~nan_q
        if not self.mode.writes_position:
            # Current mode: the goal position is not sent; keep it only as the step anchor.
            pos_bad = step_bad = nan_q = np.zeros_like(nan_q)
        limited = nan_q | pos_bad | step_bad | i_bad
        reasons: tuple[tuple[str, int, float, float], ...] = ()
        if limited.any():
            found = []
            for kind, mask, asked, sent in (
                ("nan", nan_q, asked_q, q_out),
                ("position", pos_bad, asked_q, q_out),
                ("step", step_bad, asked_q, q_out),
                ("current", i_bad, asked_i, i_out),
            ):
                for j in np.flatnonzero(mask):
                    found.append((kind, int(j), float(asked[j]), float(sent[j])))
            reasons = tuple(found)
            if self.action is LimitAction.STOP and not force_clamp:
                raise SafetyError(
                    "command outside the limits, stopping (--on-limit stop): "
                    + "; ".join(self.describe(r) for r in reasons)
                )
        self._prev_q = q_out
        self._prev_i = i_out
        return LimiterResult(Command(q_out, i_out), limited, reasons)

    def describe(self, reason: tuple[str, int, float, float]) -> str:
        """A reason tuple as text."""
        kind, j, asked, sent = reason
        name = self.joint_names[j]
        if kind == "position":
            return (
                f"joint {name!r} goal {asked:.6g} rad outside "
                f"[{self._lo[j]:.6g}, {self._hi[j]:.6g}] rad, sent {sent:.6g}"
            )
        if kind == "step":
            return (
                f"joint {name!r} step to {asked:.6g} rad exceeds {self.max_step_rad[j]:.4g} rad "
                f"per cycle ({self.step_factor:g} × velocity limit × {self.period_s * 1e3:.3g} ms)"
                f", sent {sent:.6g}"
            )
        if kind == "current":
            return (
                f"joint {name!r} goal current {asked:.6g} A outside "
                f"[{self._ilo[j]:.6g}, {self._ilim[j]:.6g}] A, sent {sent:.6g}"
            )
        return f"joint {name!r} non-finite goal {asked}, held at {sent:.6g}"


def validate_stream(
    commands: Command,
    limiter: CommandLimiter,
    start_rad: FloatArray | None = None,
    t: FloatArray | None = None,
) -> ValidationReport:
    """Check a whole stream of goals (arrays (N, n)) against the limiter's limits and steps.

    Only what realisation adds can fail here (a torque offset that jumps); the trajectory's own
    limits are `validate_trajectory`'s. `start_rad` is the goal before the first (if known).
    """
    report = ValidationReport(source="command stream")
    q = np.asarray(commands.position_rad, dtype=float)
    i = np.asarray(commands.current_A, dtype=float)
    N = q.shape[0]
    tt: FloatArray = (
        np.arange(N, dtype=np.float64) * limiter.period_s
        if t is None
        else np.asarray(t, dtype=np.float64)
    )
    prev = np.vstack([q[:1] if start_rad is None else np.asarray(start_rad)[None, :], q[:-1]])
    for j, name in enumerate(limiter.joint_names):
        if limiter.mode.writes_position:
            lo, hi = limiter.limits.lower_rad[j], limiter.limits.upper_rad[j]
            qj = q[:, j]
            _report_runs(report, "position", name, tt, qj, qj < lo - _TOL, lo, "rad", "goal")
            _report_runs(report, "position", name, tt, qj, qj > hi + _TOL, hi, "rad", "goal")
            step = qj - prev[:, j]
            bad = np.abs(step) > limiter.max_step_rad[j] + _TOL
            _report_runs(
                report, "step", name, tt, step, bad, limiter.max_step_rad[j], "rad", "goal step"
            )
        if limiter.mode.writes_current:
            ij = i[:, j]
            bad = (ij < limiter._ilo[j] - _TOL) | (ij > limiter._ilim[j] + _TOL)
            _report_runs(
                report, "current", name, tt, ij, bad, limiter._ilim[j], "A", "goal current"
            )
    return report


# ---------------------------------------------------------------------------------------------
# Run time: checks on what is read back
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReadbackLimits:
    """Thresholds of the read-back checks.

    tracking_error_rad [rad] held for tracking_time_s [s]; |present current| above
    over_current_factor × current limit for over_current_time_s [s]; temperature above
    max_temperature_C [°C]; input voltage outside [min_voltage_V, max_voltage_V] [V] (None: 80 %
    and 120 % of the servo's rated voltage).
    """

    tracking_error_rad: float = 0.35
    tracking_time_s: float = 0.1
    over_current_factor: float = 1.2
    over_current_time_s: float = 0.05
    max_temperature_C: float = 65.0
    min_voltage_V: float | None = None
    max_voltage_V: float | None = None


class FeedbackMonitor:
    """Checks each read-back; raises ServoFaultError when a check trips, and keeps the maxima."""

    def __init__(self, hand: Any, limits: ReadbackLimits | None = None):
        self.limits = limits or ReadbackLimits()
        self.joint_names = list(hand.joint_names)
        self.servo_ids = list(hand.servo_ids)
        n = len(self.joint_names)
        rated = np.array([s.spec.stall_voltage_V for s in hand.servos], dtype=float)
        self.min_voltage_V = (
            0.8 * rated
            if self.limits.min_voltage_V is None
            else np.full(n, self.limits.min_voltage_V)
        )
        self.max_voltage_V = (
            1.2 * rated
            if self.limits.max_voltage_V is None
            else np.full(n, self.limits.max_voltage_V)
        )
        self.over_current_A = self.limits.over_current_factor * np.asarray(
            hand.limits.current_limit_A, dtype=float
        )
        self._track_since = np.full(n, np.nan)
        self._current_since = np.full(n, np.nan)
        self.max_tracking_error_rad = np.zeros(n)
        self.max_tracking_time_s = np.full(n, np.nan)
        self.max_current_A = np.zeros(n)
        self.max_temperature_C = np.full(n, np.nan)
        self.min_voltage_seen_V = np.full(n, np.nan)
        self._tracking = False  # some joint is over the tracking threshold (timer running)
        self._over_current = False
        # Conditions already reported (the fault that started the safe end): not raised again.
        self._known_hw = np.zeros(n, dtype=np.int64)
        self._known_hot = np.zeros(n, dtype=bool)
        self._known_volt = np.zeros(n, dtype=bool)
        self._known_expired = np.zeros(n, dtype=bool)

    def begin_safe_end(self, fb: Feedback | None) -> None:
        """From now on (the safe end), raise only on what is new: the hardware error bits,
        over-temperature, voltage and expired watchdogs that `fb` (the last read-back) already
        shows are taken as known; the tracking and over-current timers restart."""
        self._track_since[:] = np.nan
        self._current_since[:] = np.nan
        self._tracking = self._over_current = False
        if fb is None:
            return
        self._known_hw = np.asarray(fb.hardware_error, dtype=np.int64).copy()
        self._known_hot = np.asarray(fb.temperature_C > self.limits.max_temperature_C)
        volt = fb.voltage_V
        self._known_volt = np.asarray((volt < self.min_voltage_V) | (volt > self.max_voltage_V))
        if fb.watchdog_expired is not None:
            self._known_expired = np.asarray(fb.watchdog_expired, dtype=bool).copy()

    def _name(self, j: int) -> str:
        return f"joint {self.joint_names[j]!r} (servo ID {self.servo_ids[j]})"

    def check(self, fb: Feedback, reference_rad: FloatArray | None, t_plan_s: float) -> None:
        """Check one read-back against the planned position `reference_rad` [rad] (or none)."""
        lim = self.limits
        new_hw = fb.hardware_error
        if new_hw.any():
            new_hw = np.asarray(new_hw, dtype=np.int64) & ~self._known_hw
        if new_hw.any():
            all_bad = ", ".join(
                f"{self._name(int(k))}: 0x{int(fb.hardware_error[k]):02x} "
                f"({describe_hardware_error(int(fb.hardware_error[k]))})"
                for k in np.flatnonzero(new_hw)
            )
            raise ServoFaultError(
                f"hardware error at t={t_plan_s:.3f} s on {all_bad}; expected none. The servo "
                "has switched its torque off; find the cause, then reboot it (power cycle)"
            )
        expired = fb.watchdog_expired
        if expired is not None and expired.any() and (expired & ~self._known_expired).any():
            ids = [self.servo_ids[int(k)] for k in np.flatnonzero(expired)]
            raise WatchdogExpiredError(
                f"the Bus Watchdog expired on servo ID(s) {ids} at t={t_plan_s:.3f} s: they "
                "heard no instruction for longer than its time and stopped (the host stalled?)"
            )
        if reference_rad is not None:
            self._check_tracking(fb, reference_rad, t_plan_s)
        amps = np.abs(fb.current_A)
        np.fmax(self.max_current_A, amps, out=self.max_current_A)
        over = amps > self.over_current_A
        if self._over_current or over.any():
            self._over_current = bool(over.any())
            self._check_over_current(over, amps, fb.time_s, t_plan_s)
        temp = fb.temperature_C
        np.fmax(self.max_temperature_C, temp, out=self.max_temperature_C)
        hot = temp > lim.max_temperature_C
        if hot.any() and (hot := hot & ~self._known_hot).any():
            j = int(np.flatnonzero(hot)[0])
            raise ServoFaultError(
                f"temperature of {self._name(j)} at t={t_plan_s:.3f} s: {temp[j]:.0f} °C "
                f"above {lim.max_temperature_C:.0f} °C; let it cool down"
            )
        volt = fb.voltage_V
        np.fmin(self.min_voltage_seen_V, volt, out=self.min_voltage_seen_V)
        bad = (volt < self.min_voltage_V) | (volt > self.max_voltage_V)
        if bad.any() and (bad := bad & ~self._known_volt).any():
            j = int(np.flatnonzero(bad)[0])
            raise ServoFaultError(
                f"input voltage of {self._name(j)} at t={t_plan_s:.3f} s: {volt[j]:.2f} V "
                f"outside [{self.min_voltage_V[j]:.2f}, {self.max_voltage_V[j]:.2f}] V; "
                "check the power supply"
            )

    def _check_tracking(self, fb: Feedback, ref: FloatArray, t_plan_s: float) -> None:
        lim = self.limits
        err = np.abs(fb.position_rad - ref)
        worse = err > self.max_tracking_error_rad
        if worse.any():
            self.max_tracking_error_rad = np.where(worse, err, self.max_tracking_error_rad)
            self.max_tracking_time_s = np.where(worse, t_plan_s, self.max_tracking_time_s)
        over = err > lim.tracking_error_rad
        if not (self._tracking or over.any()):
            return
        self._tracking = bool(over.any())
        self._track_since = np.where(
            over, np.where(np.isnan(self._track_since), fb.time_s, self._track_since), np.nan
        )
        held = fb.time_s - self._track_since >= lim.tracking_time_s
        if np.any(held):
            j = int(np.flatnonzero(held)[0])
            raise ServoFaultError(
                f"tracking error on {self._name(j)} at t={t_plan_s:.3f} s: "
                f"{err[j]:.3f} rad (measured {fb.position_rad[j]:.3f}, planned "
                f"{ref[j]:.3f}) above {lim.tracking_error_rad} rad for "
                f"{lim.tracking_time_s} s; is the finger blocked or held?"
            )

    def _check_over_current(
        self, over: NDArray[np.bool_], amps: FloatArray, now: float, t_plan_s: float
    ) -> None:
        lim = self.limits
        self._current_since = np.where(
            over, np.where(np.isnan(self._current_since), now, self._current_since), np.nan
        )
        held = now - self._current_since >= lim.over_current_time_s
        if np.any(held):
            j = int(np.flatnonzero(held)[0])
            raise ServoFaultError(
                f"over-current on {self._name(j)} at t={t_plan_s:.3f} s: {amps[j]:.3f} A above "
                f"{self.over_current_A[j]:.3f} A ({lim.over_current_factor} × current limit) "
                f"for {lim.over_current_time_s} s"
            )


class WatchdogExpiredError(ServoFaultError):
    """A servo's Bus Watchdog expired: it stopped and refuses goals until the watchdog is
    cleared (playback then switches torque off at once)."""


class CommBudget:
    """A bounded budget of communication errors: consecutive, and in total over a run."""

    def __init__(self, max_consecutive: int = 5, max_total: int = 50):
        if max_consecutive < 1 or max_total < 1:
            raise SafetyError(
                f"CommBudget: expected limits ≥ 1, found consecutive={max_consecutive}, "
                f"total={max_total}"
            )
        self.max_consecutive = max_consecutive
        self.max_total = max_total
        self.consecutive = 0
        self.total = 0

    def success(self) -> None:
        self.consecutive = 0

    def failure(self, exc: BaseException) -> None:
        """Count one error; raise BusError (from `exc`) once the budget is exhausted."""
        self.consecutive += 1
        self.total += 1
        if self.consecutive >= self.max_consecutive or self.total >= self.max_total:
            raise BusError(
                f"communication error budget exhausted: {self.consecutive} consecutive "
                f"(limit {self.max_consecutive}), {self.total} in total (limit "
                f"{self.max_total}); last: {exc}"
            ) from exc


# ---------------------------------------------------------------------------------------------
# Which hand the plan was made for
# ---------------------------------------------------------------------------------------------
class HandMismatchError(TrajectoryError):
    """A plan was made for another hand, or for this hand's description before it changed (or
    records no hand digest at all). Refused before any byte is sent, unless overridden."""


def check_plan_hand(traj: Any, hand: Any, source: str = "trajectory") -> None:
    """Refuse (HandMismatchError) a plan whose header's `hand_digest` is not `hand`'s
    description digest (its URDF and servo map); the message says what differs: the hand's
    name, the digests and, where the plan recorded per-file digests, which file."""
    header = getattr(traj, "header", None) or {}
    theirs = header.get("hand_digest")
    ours = hand.description_digest
    planned = header.get("hand")
    where = f"hand {hand.name!r} ({hand.folder})"
    if theirs is None:
        raise HandMismatchError(
            f"{source}: the plan records no hand digest (header 'hand_digest'; planned for "
            f"{planned!r}), so it cannot be shown to fit {where} ({ours}); re-plan it with "
            "this hand, or pass --allow-hand-mismatch to play it against this hand's limits"
        )
    if theirs == ours:
        return
    differs = []
    if planned is not None and planned != hand.name:
        differs.append(f"the plan is for hand {planned!r}, you named {hand.name!r}")
    files = header.get("hand_files")
    if isinstance(files, dict):
        from dexbot.trajectory import hand_file_digests

        for role, mine in hand_file_digests(hand).items():
            recorded = files.get(role)
            if not isinstance(recorded, dict):
                continue
            if recorded.get("sha256") != mine["sha256"]:
                differs.append(
                    f"{mine['file']} differs (planned with {str(recorded.get('file'))!r} "
                    f"sha256 {str(recorded.get('sha256'))[:12]}…, now {mine['sha256'][:12]}…)"
                )
    if not differs:
        differs.append("the description (URDF or servo map) differs")
    raise HandMismatchError(
        f"{source}: planned for a different hand description than {where}: "
        + "; ".join(differs)
        + f" (plan {theirs[:19]}…, hand {ours[:19]}…); re-plan it for this hand, or pass "
        "--allow-hand-mismatch to play it against this hand's limits"
    )


# ---------------------------------------------------------------------------------------------
# Reading a trajectory for playback
# ---------------------------------------------------------------------------------------------
def read_trajectory(path: str | Path) -> Any:
    """A `Trajectory` from `path`, with values that fail the structural checks kept.

    `Trajectory.load` stops at the first non-finite value or time inversion; playback wants
    every violation reported, so such a file is read again without those checks and
    `validate_trajectory` reports them all. A file missing arrays still fails here.
    """
    from dexbot.trajectory import Trajectory

    try:
        return Trajectory.load(path)
    except TrajectoryError as first:
        try:
            return Trajectory.load(path, check=False)
        except TrajectoryError:
            raise first from None
