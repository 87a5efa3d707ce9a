"""How many goal ticks a planned torque is, and whether the servos can realise it.

In current-based position mode (Operating Mode 5) the driver realises a planned joint torque u
as a goal-position offset u/k (`dexbot.driver.torque`), with k the servo's position stiffness.
Its nominal value (until calibrated) takes the P term as P/128 current units per tick of error
(ROBOTIS's KPP = Position P Gain / 128):

    k = K_t · (P / 128) · current_unit_A · ticks_per_rad      [N·m/rad]

so one goal tick is k / ticks_per_rad of torque: 2.4 mN·m on the LEAP Hand (XC330-M288, P 600,
1.58 N·m/rad) but 22 mN·m on an XM430-W210 with P 800 (14.3 N·m/rad). The offset is rounded to
whole ticks, so a joint whose planned torque is a few ticks is realised to ±0.5 tick, a large
fraction of it: a grasp that plans fine slips in simulation. `torque_ticks` measures the planned
torques in ticks and warns where they are fewer than `MIN_TICKS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dexbot.errors import ConfigError
from dexbot.robot.hand import Hand

P_GAIN_DIVISOR = 128.0
"""Position P Gain(84) / KPP (ROBOTIS e-manual, X series)."""
MIN_TICKS = 5.0
"""Fewest goal ticks the contact part of a loaded joint's planned torque should reach: ±0.5
tick of rounding is then at most 10 % of it."""
LOADED_FRACTION = 0.25
"""A joint is loaded (its torque sets contact forces) when its largest contact torque is at
least this fraction of the largest over all joints."""

FloatArray = NDArray[np.float64]


def position_stiffness(hand: Hand) -> FloatArray:
    """Nominal position stiffness k of each joint's servo [N·m/rad], joint order (0 where the
    servo has no current sensing: its position loop has no known torque scale)."""
    units = hand.units
    gains = np.array([s.position_p_gain for s in hand.servos], dtype=np.float64)
    current_unit = np.where(np.isfinite(units.current_unit_A), units.current_unit_A, 0.0)
    k_i = gains / P_GAIN_DIVISOR * current_unit * units.ticks_per_rad  # [A/rad]
    return np.asarray(units.torque_constant_Nm_per_A * k_i, dtype=float)


@dataclass(frozen=True)
class TorqueTicks:
    """The planned torques of one plan as mode-5 goal offsets, per joint (joint order).

    Attributes:
        joints: joint names.
        modes: each joint's operating mode.
        stiffness_Nm_per_rad: k.
        tick_Nm: the torque of one goal tick, k / ticks_per_rad [N·m].
        offset_ticks: largest |u| / k over the plan, in ticks: the goal offset (NaN for joints
            not in mode 5).
        contact_ticks: largest |u − G(q)| / k, in ticks: the part of the offset that makes
            contact forces (= offset_ticks when no joint angles were given).
        loaded: joints whose contact torque is significant (`LOADED_FRACTION`).
        warnings: one line per loaded joint whose contact torque is too few ticks to realise.
    """

    joints: tuple[str, ...]
    modes: tuple[int, ...]
    stiffness_Nm_per_rad: FloatArray
    tick_Nm: FloatArray
    offset_ticks: FloatArray
    contact_ticks: FloatArray
    loaded: NDArray[np.bool_]
    warnings: tuple[str, ...]

    def summary(self) -> str:
        """One line: the fewest contact ticks of a loaded joint, and the joints warned about."""
        mask = self.loaded & np.isfinite(self.contact_ticks)
        if not mask.any():
            return "planned torques: no loaded joint realises torque as a goal offset (mode 5)"
        i = int(np.argmin(np.where(mask, self.contact_ticks, np.inf)))
        return (f"planned contact torques as goal offsets (mode 5): at least "
                f"{self.contact_ticks[i]:.1f} ticks on the loaded joints (joint "
                f"{self.joints[i]}, 1 tick = {self.tick_Nm[i] * 1e3:.2f} mN·m); "
                f"{len(self.warnings)} joint(s) below {MIN_TICKS:g} ticks")


def torque_ticks(hand: Hand, u: ArrayLike, q: ArrayLike | None = None,
                 base: ArrayLike | None = None, min_ticks: float = MIN_TICKS) -> TorqueTicks:
    """The planned torques `u` [N·m] ((frames, n) or (n,), the hand's joint order) as goal
    ticks of their mode-5 offset u/k. With the planned joint angles `q` (same shape) and the
    base pose `base` (4×4, or one per frame (frames, 4, 4) for a moving wrist; default
    identity), the contact part u − G(q) is measured too (G from
    the hand's casadi gravity), else all of u. A joint in mode 5 whose contact torque is
    significant (`LOADED_FRACTION`) but fewer than `min_ticks` ticks is warned about; so is a
    loaded joint in position mode (3), which does not realise torque at all."""
    u = np.atleast_2d(np.asarray(u, dtype=float))
    n = hand.n_joints
    if u.ndim != 2 or u.shape[1] != n or not np.all(np.isfinite(u)):
        raise ConfigError(f"torque_ticks: expected finite torques of shape (frames, {n}) [N·m], "
                          f"found shape {u.shape}")
    contact = u
    if q is not None:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape != u.shape or not np.all(np.isfinite(q)):
            raise ConfigError(f"torque_ticks: expected joint angles of shape {u.shape} [rad], "
                              f"found {q.shape}")
        H = np.eye(4) if base is None else np.asarray(base, dtype=float)
        if H.shape == (4, 4):
            H = np.broadcast_to(H, (len(q), 4, 4))
        if H.shape != (len(q), 4, 4) or not np.all(np.isfinite(H)):
            raise ConfigError(f"torque_ticks: expected a base pose 4×4 or ({len(q)}, 4, 4), "
                              f"found shape {H.shape}")
        gravity = hand.kinematics.gravity
        G = np.array([np.asarray(gravity(Hk, qk)).ravel() for Hk, qk in zip(H, q, strict=True)])
        contact = u - G
    k = position_stiffness(hand)
    ticks_per_rad = np.asarray(hand.units.ticks_per_rad, dtype=float)
    tick = k / ticks_per_rad
    modes = tuple(s.operating_mode for s in hand.servos)
    in5 = np.array([m == 5 for m in modes]) & (k > 0)
    safe_k = np.where(k > 0, k, 1.0)
    offset = np.where(in5, np.abs(u).max(axis=0) / safe_k * ticks_per_rad, np.nan)
    peak = np.abs(contact).max(axis=0)
    contact_ticks = np.where(in5, peak / safe_k * ticks_per_rad, np.nan)
    loaded = (peak >= LOADED_FRACTION * peak.max()) & (peak > 1e-9)
    warnings = []
    for j, name in enumerate(hand.joint_names):
        if not loaded[j]:
            continue
        if in5[j] and contact_ticks[j] < min_ticks:
            warnings.append(
                f"joint {name}: its planned contact torque is at most {contact_ticks[j]:.1f} "
                f"goal ticks ({peak[j] * 1e3:.1f} mN·m; 1 tick = {tick[j] * 1e3:.2f} mN·m at P "
                f"gain {hand.servos[j].position_p_gain}, k = {k[j]:.2f} N·m/rad), fewer than "
                f"{min_ticks:g}: whole ticks change it by up to "
                f"{50.0 / max(contact_ticks[j], 1e-9):.0f} %; expected a lower P gain in the "
                "servo map")
        elif modes[j] == 3:
            warnings.append(f"joint {name}: position mode (3) does not realise its planned "
                            f"contact torque (up to {peak[j] * 1e3:.1f} mN·m)")
    return TorqueTicks(tuple(hand.joint_names), modes, k, tick, offset, contact_ticks, loaded,
                       tuple(warnings))
