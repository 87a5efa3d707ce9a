"""From live targets to one reference per cycle: checks, ramps, interpolation, stale input.

`TargetFollower` turns the targets a client sends, whenever they come, into the reference
(q [rad], q̇ [rad/s], u [N·m]) of each driver cycle, which the driver then realises, limits and
writes exactly as it does a plan's frames. Per cycle (`reference(now, new)`):

1. A new target (`JointTarget`, from `dexbot.bridge.messages`) older than the newest one used
   (by `seq`) is refused as out of order. Otherwise it is checked against the hand's limits:
   positions outside [lower, upper], feed-forward speeds above the velocity limit, torques
   above the torque limit or above current limit × K_t are clamped (`limited` names each
   joint and limit) or, with `on_limit=STOP`, refused: SafetyError, and the bridge takes its
   safe end without sending any of it. Joints it does not name keep their previous target.
2. The reference moves toward the newest target:
   - a target farther than `ramp_above_rad` from the reference in force (the first one, one
     after a gap, a jump of the target itself) is approached by a ramp: the minimum-jerk
     profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (as playback's ramps) from the reference in force to the
     live target, q = q₀ + s(τ)·(target − q₀), over T = max(ramp_min_s, 1.875·|Δq|/ramp_speed)
     (peak speed ≤ ramp_speed_rad_s on a still target); newer targets during it are followed
     by the same blend, and at τ = 1 the reference is on the target, with no jump;
   - otherwise, `between="hold"`: straight to the newest target and hold it until the next;
     `between="interpolate"`: linearly from the reference in force to the newest target over
     the time between the last two targets (a first-order hold: smooth goals from a 30 Hz
     source, one source period behind);
   and in every case by at most step_factor · velocity limit · period per cycle (the driver's
   limiter's step, so the limiter never has to clamp what the bridge asks for).
3. Stale input: no new target for `input_timeout_s` → "stale": the reference holds where it
   is (no feed-forward speed; the torque in force stays, so a grasp is kept); no target for
   `end_after_s` (or none at all for `first_target_s` after the start) → "lost": the bridge
   takes its safe end.

Time is the caller's (the driver's clock: the wall clock live, a simulated one in tests), and
a target's arrival is the cycle that takes it, never the client's send time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexbot.bridge.messages import FloatArray, JointTarget
from dexbot.driver.safety import LimitAction
from dexbot.errors import ConfigError, SafetyError

BETWEEN = ("hold", "interpolate")


@dataclass(frozen=True)
class FollowConfig:
    """How live targets become references (SI units; see the module docstring).

    input_timeout_s [s]: no target this long → hold ("stale"); end_after_s [s]: no target this
    long → the safe end ("lost"); first_target_s [s]: the wait for the first target (0: no
    limit); between: "hold" or "interpolate"; on_limit: clamp or refuse a target outside the
    limits; step_factor: the reference's step per cycle as a fraction of velocity limit ×
    period; ramp_above_rad [rad]: a target farther than this (on any joint) is ramped to;
    ramp_speed_rad_s [rad/s] and ramp_min_s [s]: the ramp's peak speed and shortest time.
    """

    input_timeout_s: float = 0.2
    end_after_s: float = 1.0
    first_target_s: float = 60.0
    between: str = "hold"
    on_limit: LimitAction = LimitAction.CLAMP
    step_factor: float = 1.0
    ramp_above_rad: float = 0.1
    ramp_speed_rad_s: float = 0.5
    ramp_min_s: float = 0.3

    def __post_init__(self) -> None:
        if self.between not in BETWEEN:
            raise ConfigError(f"between={self.between!r}; expected one of {BETWEEN}")
        for key in ("input_timeout_s", "end_after_s", "ramp_speed_rad_s", "ramp_above_rad"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{key}={value}; expected a finite number > 0")
        if not self.end_after_s >= self.input_timeout_s:
            raise ConfigError(
                f"end_after_s={self.end_after_s} s is shorter than input_timeout_s="
                f"{self.input_timeout_s} s; expected the end to come after the hold"
            )
        if not (math.isfinite(self.first_target_s) and self.first_target_s >= 0):
            raise ConfigError(f"first_target_s={self.first_target_s}; expected ≥ 0 (0: no limit)")
        if not (math.isfinite(self.ramp_min_s) and self.ramp_min_s >= 0):
            raise ConfigError(f"ramp_min_s={self.ramp_min_s}; expected ≥ 0")
        if not 0 < self.step_factor <= 1.0:
            raise ConfigError(f"step_factor={self.step_factor}; expected 0 < factor ≤ 1")


@dataclass
class Reference:
    """One cycle's reference, and what the follower did to get it.

    q_rad [rad], qd_rad_s [rad/s], tau_Nm [N·m]: in servo order; status: "waiting", "ramping",
    "tracking", "stale" or "lost" (`dexbot.bridge.messages.STATUSES`); seq / t_send_s: the
    newest target used (None before the first); input_age_s [s]: since it arrived; limited:
    joint → limit, for a target taken this cycle; rejected: one line per target refused this
    cycle; skipped: targets superseded before a cycle took them, this cycle (by their seq).
    """

    q_rad: FloatArray
    qd_rad_s: FloatArray
    tau_Nm: FloatArray
    status: str
    seq: int | None = None
    t_send_s: float | None = None
    input_age_s: float | None = None
    limited: dict[str, str] = field(default_factory=dict)
    rejected: list[str] = field(default_factory=list)
    skipped: int = 0


def min_jerk(tau: float) -> float:
    """The minimum-jerk progress s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ for τ in [0, 1] (clipped)."""
    t = min(1.0, max(0.0, tau))
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


class TargetFollower:
    """Live targets → per-cycle references for one hand (see the module docstring)."""

    def __init__(self, hand: Any, config: FollowConfig | None = None):
        self.config = config or FollowConfig()
        lim = hand.limits
        self.names = list(hand.joint_names)
        self.n = len(self.names)
        self.lower = np.asarray(lim.lower_rad, dtype=float)
        self.upper = np.asarray(lim.upper_rad, dtype=float)
        self.vlim = np.asarray(lim.velocity_rad_s, dtype=float)
        kt = np.asarray(hand.units.torque_constant_Nm_per_A, dtype=float)
        ilim = np.asarray(lim.current_limit_A, dtype=float)
        with np.errstate(invalid="ignore"):
            by_current = np.where(np.isfinite(ilim), ilim * kt, np.inf)
        self.tau_max = np.minimum(np.asarray(lim.torque_Nm, dtype=float), by_current)
        self.ramp_speed = np.minimum(self.config.ramp_speed_rad_s, self.vlim)
        self._started = False

    # -- set-up -----------------------------------------------------------------------------
    def start(self, q_rad: FloatArray, period_s: float, now: float) -> None:
        """Anchor at the pose the hand holds (`q_rad` [rad], clipped into the limits), with the
        cycle period [s], at time `now` [s]: status "waiting" until the first target."""
        if not (math.isfinite(period_s) and period_s > 0):
            raise SafetyError(f"TargetFollower.start: expected a period > 0 s, found {period_s}")
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise SafetyError(f"TargetFollower.start: expected {self.n} finite angles, found {q}")
        self.period_s = float(period_s)
        self.max_step = self.config.step_factor * self.vlim * self.period_s
        self.ref_q = np.clip(q, self.lower, self.upper)
        self.ref_u = np.zeros(self.n)
        self.target_q = self.ref_q.copy()
        self.target_u = np.zeros(self.n)
        self.target_qd = np.zeros(self.n)
        self.t_start = float(now)
        self.seq: int | None = None
        self.t_send_s: float | None = None
        self.arrival: float | None = None
        self.interval_s = self.period_s
        self._ramp: tuple[FloatArray, FloatArray, float, float] | None = None  # q0, u0, t0, T
        self._segment: tuple[FloatArray, float, float] | None = None  # q0, t0, duration
        self._started = True

    def set_period(self, period_s: float) -> None:
        """A new cycle period [s] (the step limit follows)."""
        self.period_s = float(period_s)
        self.max_step = self.config.step_factor * self.vlim * self.period_s

    # -- per cycle --------------------------------------------------------------------------
    def reference(self, now: float, new: JointTarget | None = None) -> Reference:
        """The reference for the cycle at time `now` [s], taking `new` (the newest target that
        arrived since the last cycle, or None). SafetyError: a target outside the limits with
        on_limit=STOP (nothing of it is used)."""
        if not self._started:
            raise SafetyError("TargetFollower: call start(present pose, period, now) first")
        limited: dict[str, str] = {}
        rejected: list[str] = []
        skipped = 0
        if new is not None:
            if self.seq is not None and new.seq <= self.seq:
                rejected.append(
                    f"target seq {new.seq} after seq {self.seq}: out of order, ignored "
                    "(sequence numbers must grow)"
                )
            else:
                skipped = 0 if self.seq is None else new.seq - self.seq - 1
                limited = self._take(new, now)
        status = self._advance(now)
        age = None if self.arrival is None else now - self.arrival
        return Reference(
            q_rad=self.ref_q.copy(),
            qd_rad_s=self.target_qd.copy() if status == "tracking" else np.zeros(self.n),
            tau_Nm=self.ref_u.copy(),
            status=status,
            seq=self.seq,
            t_send_s=self.t_send_s,
            input_age_s=age,
            limited=limited,
            rejected=rejected,
            skipped=skipped,
        )

    def _take(self, new: JointTarget, now: float) -> dict[str, str]:
        """Check, merge and start the motion to a new target; the joints limited."""
        q, limited = self._checked(new)
        previous = self.target_q.copy()
        self.target_q = np.where(new.given, q, self.target_q)
        if new.tau_Nm is not None and new.tau_given is not None:
            tau = np.clip(new.tau_Nm, -self.tau_max, self.tau_max)
            self.target_u = np.where(new.tau_given, tau, self.target_u)
        if new.qd_rad_s is not None and new.qd_given is not None:
            qd = np.clip(new.qd_rad_s, -self.vlim, self.vlim)
            self.target_qd = np.where(new.qd_given, qd, self.target_qd)
        else:
            self.target_qd = np.zeros(self.n)
        if self.arrival is not None:
            interval = max(now - self.arrival, self.period_s)
            self.interval_s = min(interval, self.config.input_timeout_s)
        self.arrival = float(now)
        self.seq, self.t_send_s = new.seq, new.t_send_s
        above = self.config.ramp_above_rad
        far = float(np.max(np.abs(self.target_q - self.ref_q))) > above
        jumped = float(np.max(np.abs(self.target_q - previous))) > above
        if far and (self._ramp is None or jumped):
            dq = np.abs(self.target_q - self.ref_q)
            T = max(self.config.ramp_min_s, float(np.max(1.875 * dq / self.ramp_speed)))
            self._ramp = (self.ref_q.copy(), self.ref_u.copy(), float(now), T)
            self._segment = None
        elif self._ramp is None and self.config.between == "interpolate":
            self._segment = (self.ref_q.copy(), float(now), self.interval_s)
        return limited

    def _checked(self, new: JointTarget) -> tuple[FloatArray, dict[str, str]]:
        """The target's positions within the limits, and which joints (and limits) were hit;
        in STOP mode, SafetyError naming each."""
        found: list[tuple[int, str, float, float, str]] = []
        q = np.asarray(new.q_rad, dtype=float)
        given = new.given
        low, high = given & (q < self.lower), given & (q > self.upper)
        for jj in np.flatnonzero(low | high):
            bound = self.lower[jj] if low[jj] else self.upper[jj]
            found.append((int(jj), "position", float(q[jj]), float(bound), "rad"))
        for key, values, mask, cap, unit in (
            ("velocity", new.qd_rad_s, new.qd_given, self.vlim, "rad/s"),
            ("torque", new.tau_Nm, new.tau_given, self.tau_max, "N·m"),
        ):
            if values is None or mask is None:
                continue
            over = mask & (np.abs(values) > cap)
            for jj in np.flatnonzero(over):
                found.append((int(jj), key, float(values[jj]), float(cap[jj]), unit))
        limited: dict[str, str] = {}
        for j, kind, _, _, _ in found:
            name = self.names[j]
            limited[name] = f"{limited[name]}+{kind}" if name in limited else kind
        if found and self.config.on_limit is LimitAction.STOP:
            detail = "; ".join(
                f"joint {self.names[j]!r} {kind} {value:.6g} {unit} beyond {bound:.6g} {unit}"
                for j, kind, value, bound, unit in found
            )
            raise SafetyError(
                f"target seq {new.seq} outside the hand's limits, refused (--on-limit stop): "
                f"{detail}"
            )
        return np.clip(q, self.lower, self.upper), limited

    def _advance(self, now: float) -> str:
        """Move the reference for the cycle at `now`; the status."""
        cfg = self.config
        if self.arrival is None:
            waited = now - self.t_start
            if cfg.first_target_s and waited > cfg.first_target_s:
                return "lost"
            return "waiting"
        age = now - self.arrival
        if age > cfg.end_after_s:
            return "lost"
        if age > cfg.input_timeout_s:
            self._ramp = self._segment = None  # hold where the reference is
            return "stale"
        status = "tracking"
        if self._ramp is not None:
            q0, u0, t0, T = self._ramp
            s = min_jerk((now - t0) / T) if T > 0 else 1.0
            desired = q0 + s * (self.target_q - q0)
            self.ref_u = u0 + s * (self.target_u - u0)
            status = "ramping"
            if s >= 1.0:
                self._ramp = None
                status = "tracking"
        elif self._segment is not None:
            q0, t0, duration = self._segment
            # the arrival's own cycle is the first step: the move takes `duration` exactly
            w = min(1.0, (now - t0 + self.period_s) / duration) if duration > 0 else 1.0
            desired = q0 + w * (self.target_q - q0)
            self.ref_u = self.target_u.copy()
            if w >= 1.0:
                self._segment = None
        else:
            desired = self.target_q
            self.ref_u = self.target_u.copy()
        step = np.clip(desired - self.ref_q, -self.max_step, self.max_step)
        self.ref_q = np.clip(self.ref_q + step, self.lower, self.upper)
        return status
