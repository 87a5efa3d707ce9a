"""Resampling a planned trajectory at the stream rate, and the minimum-jerk ramps.

Both are pure functions of arrays (SI units, joints in columns): linear resampling never leaves
the interval spanned by neighbouring frames, so a plan within its limits stays within them; a
ramp's peak speed is bounded per joint.
"""

from __future__ import annotations

import math

import numpy as np

from dexbot.bus.base import FloatArray
from dexbot.errors import SafetyError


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
