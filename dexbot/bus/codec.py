"""SI ↔ register values at the bus edge: the only place servo units appear in the driver.

Goal positions are rounded to the nearest tick but never outside the ticks of the effective
limits rounded inwards (so a goal at the upper limit cannot become a tick beyond it); goal
currents are rounded towards zero (never above the limit). Signed registers are decoded with
two's complement over 2^n (`dexbot.servo.to_signed`), not 2^n − 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dexbot.bus.base import FloatArray, IntArray, TorqueMode
from dexbot.servo.units import to_signed


class RawCodec:
    """Conversions for one hand's servos, in joint order."""

    def __init__(self, hand: Any, mode: TorqueMode):
        u = hand.units
        lim = hand.limits
        self.mode = mode
        self.units = u
        self._zero = (u.zero_raw + u.zero_offset_ticks).astype(float)
        self._scale = u.direction * u.ticks_per_rad  # ticks per rad, signed
        a = self._zero + self._scale * lim.lower_rad
        b = self._zero + self._scale * lim.upper_rad
        self.tick_min: IntArray = np.ceil(np.minimum(a, b) - 1e-9).astype(np.int64)
        self.tick_max: IntArray = np.floor(np.maximum(a, b) + 1e-9).astype(np.int64)
        self._dir = u.direction.astype(float)
        self._vel_unit = u.velocity_unit_rad_s * self._dir
        if mode.writes_current:
            self._cur_unit = np.asarray(u.current_unit_A, dtype=float)
            self.current_limit_raw: IntArray = u.amps_to_current_raw(lim.current_limit_A)
        else:
            self._cur_unit = np.where(np.isfinite(u.current_unit_A), u.current_unit_A, np.nan)
            self.current_limit_raw = np.zeros(len(self._zero), dtype=np.int64)
        self._tick_min_f = self.tick_min.astype(float)
        self._tick_max_f = self.tick_max.astype(float)
        self._cur_limit_f = self.current_limit_raw.astype(float)

    # -- commands ---------------------------------------------------------------------------
    def goal_ticks(self, position_rad: FloatArray) -> IntArray:
        """Goal Position(116) [ticks] for joint angles [rad], within the limits' ticks."""
        raw = np.multiply(self._scale, position_rad, dtype=float)
        raw += self._zero
        np.rint(raw, out=raw)
        np.maximum(raw, self._tick_min_f, out=raw)  # np.clip, without its Python overhead
        np.minimum(raw, self._tick_max_f, out=raw)
        return raw.astype(np.int64)

    def goal_current_raw(self, current_A: FloatArray) -> IntArray:
        """Goal Current(102) [current units]: a non-negative cap in current-based position mode,
        the signed set-point (joint direction applied) in current mode; |raw| ≤ the limit."""
        i = np.asarray(current_A, dtype=float)
        if self.mode is TorqueMode.CURRENT_POSITION:
            raw = np.abs(i)
            raw /= self._cur_unit
            raw += 1e-9
            np.trunc(raw, out=raw)
            np.maximum(raw, 0.0, out=raw)
            np.minimum(raw, self._cur_limit_f, out=raw)
            return raw.astype(np.int64)
        if self.mode is TorqueMode.CURRENT:
            raw = np.trunc(self._dir * i / self._cur_unit)
            lim = self.current_limit_raw
            return np.clip(raw, -lim, lim).astype(np.int64)
        return np.zeros(len(i), dtype=np.int64)

    # -- read-back --------------------------------------------------------------------------
    def position_rad(self, ticks: IntArray) -> FloatArray:
        """Present Position (signed ticks) → [rad]."""
        return (np.asarray(ticks, dtype=float) - self._zero) / self._scale

    def velocity_rad_s(self, raw: IntArray) -> FloatArray:
        """Present Velocity (signed, 0.229 rpm) → [rad/s]."""
        return np.asarray(raw, dtype=float) * self._vel_unit

    def current_A(self, raw: IntArray) -> FloatArray:
        """Present Current (signed current units) → [A] in the joint's direction."""
        return np.asarray(raw, dtype=float) * self._cur_unit * self._dir

    @staticmethod
    def signed(raw: IntArray, size_bytes: int) -> IntArray:
        """Unsigned register values → two's complement (2^n)."""
        return to_signed(raw, size_bytes)
