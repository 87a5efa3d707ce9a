"""The trajectory check before any motion: a plan against the hand it will play on.

`validate_trajectory` collects every violation of the hand's joint names, servo IDs and
effective limits (`Hand.limits`, those the planner used), NaN/Inf and time order into one
`ValidationReport`; playback refuses before opening a port if it fails (`TrajectoryRefusedError`,
one line listing the first five). `check_plan_hand` refuses a plan made for another hand
description; `read_trajectory` reads a plan keeping the values the structural checks would stop
at, so that every violation is reported; `align_to_hand` orders its columns by joint name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dexbot.bus.base import FloatArray
from dexbot.errors import TrajectoryError
from dexbot.robot import Hand
from dexbot.robot.limits import LimitArrays
from dexbot.trajectory import MultiPlan, Trajectory, hand_file_digests, load_plan

TOL = 1e-9
"""Tolerance of the limit comparisons [rad, rad/s, N·m, A]: values exactly at a limit pass."""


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


def runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end] index pairs (inclusive) of the runs of True in a 1-D mask."""
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def report_runs(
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
    for a, b in runs(bad):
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


def validate_trajectory(
    traj: Trajectory, hand: Hand, source: str = "trajectory"
) -> ValidationReport:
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
    report_runs(report, "nan", None, idx, t, bad_t, None, "", "time value (frame index shown)")
    if F > 1:
        dt = np.diff(t)
        bad = ~(dt > 0)
        bad &= np.isfinite(dt)
        for a, b in runs(bad):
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
            report_runs(
                report, "nan", name, t_show, arr, ~np.isfinite(arr), None, "", f"'{key}' is"
            )
        lo, hi = float(lim.lower_rad[h]), float(lim.upper_rad[h])
        report_runs(report, "position", name, t_show, q, q < lo - TOL, lo, "rad", "q")
        report_runs(report, "position", name, t_show, q, q > hi + TOL, hi, "rad", "q")
        vlim = float(lim.velocity_rad_s[h])
        report_runs(
            report, "velocity", name, t_show, qd, np.abs(qd) > vlim + TOL, vlim, "rad/s", "qd"
        )
        if F > 1:
            with np.errstate(invalid="ignore", divide="ignore"):
                speed = np.diff(q) / np.diff(t)
            bad = np.abs(speed) > vlim * (1 + 1e-6) + TOL
            report_runs(report, "velocity", name, t_show[:-1], speed, bad, vlim, "rad/s", "Δq/Δt")
        tlim = float(lim.torque_Nm[h])
        report_runs(report, "torque", name, t_show, u, np.abs(u) > tlim + TOL, tlim, "N·m", "u")
        ilim = float(lim.current_limit_A[h])
        if math.isfinite(ilim):
            amps = np.abs(u) / kt[h]
            report_runs(
                report, "current", name, t_show, amps, amps > ilim + TOL, ilim, "A", "|u|/K_t"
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


def align_to_hand(
    traj: Trajectory, hand: Hand
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(t, q, qd, u) with the columns in the hand's joint order (matched by name) [s, rad, …]."""
    names = [str(x) for x in traj.joint_names]
    order = [names.index(name) for name in hand.joint_names]
    return (
        np.asarray(traj.t, dtype=float),
        np.asarray(traj.q, dtype=float)[:, order],
        np.asarray(traj.qd, dtype=float)[:, order],
        np.asarray(traj.u, dtype=float)[:, order],
    )


class HandMismatchError(TrajectoryError):
    """A plan was made for another hand, or for this hand's description before it changed (or
    records no hand digest at all). Refused before any byte is sent, unless overridden."""


def check_plan_hand(traj: Trajectory, hand: Hand, source: str = "trajectory") -> None:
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


def read_trajectory(path: str | Path) -> Trajectory:
    """A `Trajectory` from `path`, with values that fail the structural checks kept.

    `Trajectory.load` stops at the first non-finite value or time inversion; playback wants
    every violation reported, so such a file is read again without those checks and
    `validate_trajectory` reports them all. A file missing arrays still fails here.
    """
    try:
        return Trajectory.load(path)
    except TrajectoryError as first:
        try:
            return Trajectory.load(path, check=False)
        except TrajectoryError:
            raise first from None


def read_plan(path: str | Path) -> MultiPlan:
    """A `MultiPlan` (`dexbot.trajectory.load_plan`: a format_version 1 file as one hand) from
    `path`, with values that fail the structural checks kept, as `read_trajectory`."""
    try:
        return load_plan(path)
    except TrajectoryError as first:
        try:
            return load_plan(path, check=False)
        except TrajectoryError:
            raise first from None


def merge_reports(source: str, reports: dict[str, ValidationReport]) -> ValidationReport:
    """One report of several hands' (role → report): each violation's joint named
    `role/joint` (a violation of no joint says its role), each warning prefixed by the role."""
    merged = ValidationReport(source=source)
    for role, report in reports.items():
        for v in report.violations:
            if v.joint is not None:
                merged.violations.append(dataclasses.replace(v, joint=f"{role}/{v.joint}"))
            else:
                merged.violations.append(
                    dataclasses.replace(v, message=f"{role} hand: {v.message}")
                )
        merged.warnings += [f"{role} hand: {w}" for w in report.warnings]
    return merged
