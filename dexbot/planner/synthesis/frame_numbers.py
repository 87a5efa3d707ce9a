"""The numbers of one frame for a `SynthesisNLP`: its parameter vector, the variable bounds
(limits) and the row bounds that select each contact's state."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import PlanningError
from dexbot.planner.friction import tangent_frame
from dexbot.planner.synthesis.frame_data import (
    BaseInput,
    ContactInput,
    ContactSlot,
    FrameInput,
    SlipMode,
)
from dexbot.planner.synthesis.nlp import SynthesisNLP
from dexbot.planner.synthesis.rows import LENGTH_SCALE_M, REG_LENGTH_M

Vec = NDArray[np.float64]
Bounds = tuple[Vec | float, Vec | float]

FREE: Bounds = (-np.inf, np.inf)


def line_wrench(fr: FrameInput, j: int) -> Vec:
    """Object j's line wrench normalised to |f| + |τ|/(1 cm) = 1 (zeros when off)."""
    w = None if fr.line_wrench is None or j >= len(fr.line_wrench) else fr.line_wrench[j]
    if w is None:
        return np.zeros(6)
    w = np.asarray(w, float).reshape(6)
    scale = float(np.linalg.norm(w[:3]) + np.linalg.norm(w[3:]) / REG_LENGTH_M)
    return w / scale if scale > 1e-12 else np.zeros(6)


def parameters(nlp: SynthesisNLP, slots: Sequence[ContactSlot], fr: FrameInput,
               lines: dict[int, Vec] | None = None) -> Vec:
    """The parameter vector of frame `fr` (matrices column-major); `lines`: object -> its
    `line_wrench` where computed already."""
    L = nlp.layout
    P = np.zeros(L.n_p)
    s = L.par
    at = nlp.parameter_blocks
    P[at.q1] = fr.q_prev
    P[at.q2] = fr.q_prev2
    P[at.dt] = fr.dt
    P[at.ubar] = fr.ubar
    P[at.w_u] = fr.w_u
    P[at.w_q] = fr.w_q
    for sl, Hk in zip(at.H, fr.base_poses, strict=True):
        P[sl] = np.asarray(Hk, float).reshape(4, 4).ravel(order="F")
    rot = [np.asarray(fr.object_rot[j], float).reshape(3, 3) for j in range(L.n_objects)]
    for j, (sl_R, sl_o) in enumerate(zip(at.Rs, at.os, strict=True)):
        P[sl_R] = rot[j].ravel(order="F")
        P[sl_o] = fr.object_pos[j]
    for (start, stop), slot, c in zip(at.contacts, slots, fr.contacts, strict=True):
        push = -rot[slot.object_index] @ slot.object_patch.normal_np(c.p_prev)
        frame = np.array(tangent_frame(push, c.tangent))  # rows n, t1, t2
        # one contact's blocks are contiguous, in `ContactParameters` order
        P[start:stop] = np.concatenate([
            frame @ np.asarray(c.force, float), c.tangent, c.h_prev, c.p_prev, c.x_h_prev,
            c.x_p_prev, np.asarray(c.slip_axes, float).reshape(3, 3).ravel(order="F"),
            c.p_offset])
    for j in nlp.pairs:
        P[s[f"wline{j}"]] = line_wrench(fr, j) if lines is None else lines[j]
    for k, mode in enumerate(nlp.bases):
        if mode == "fixed":
            continue
        b = base_input(fr, k)
        if mode == "prescribed":
            P[s[f"vb{k}"]] = b.twist
            P[s[f"ab{k}"]] = b.rate
        else:
            P[s[f"b1_{k}"]] = b.prev
            P[s[f"b2_{k}"]] = b.prev2
            P[s[f"wb{k}"]] = b.weight
        if mode == "planned_pose":
            P[s[f"R1_{k}"]] = np.asarray(b.rot_prev, float).reshape(3, 3).ravel(order="F")
            P[s[f"d1_{k}"]] = b.delta_prev
            P[s[f"phi1_{k}"]] = b.phi_prev
            P[s[f"A{k}"]] = np.asarray(b.phi_map, float).reshape(3, 3).ravel(order="F")
            P[s[f"wr{k}"]] = b.orientation_weight
    return P


def base_input(fr: FrameInput, k: int) -> BaseInput:
    b = None if fr.bases is None or k >= len(fr.bases) else fr.bases[k]
    if b is None:
        raise PlanningError(f"hand {k}: its base moves, but the frame gives no base input")
    return b


def base_bounds(b: BaseInput, dt: float) -> tuple[Vec, Vec]:
    """A planned base position's bounds: its range, |b − b¹| ≤ v̄Δt and
    |b − 2b¹ + b²| ≤ āΔt² per component (empty when the range cannot be kept: the acceleration
    bound wins, the base brakes as hard as it may)."""
    prev, prev2 = np.asarray(b.prev, float), np.asarray(b.prev2, float)
    coast = 2 * prev - prev2
    acc = b.max_acceleration_m_s2 * dt * dt
    lo = np.maximum.reduce([np.asarray(b.lower, float), prev - b.max_speed_m_s * dt,
                            coast - acc])
    hi = np.minimum.reduce([np.asarray(b.upper, float), prev + b.max_speed_m_s * dt,
                            coast + acc])
    bad = lo > hi
    if np.any(bad):
        near = np.clip(np.clip(coast, b.lower, b.upper), coast - acc, coast + acc)
        lo[bad] = hi[bad] = near[bad]
    return lo, hi


def rotation_bounds(b: BaseInput, dt: float) -> tuple[Vec, Vec]:
    """A planned base rotation δ's bounds per world component: |δ| ≤ ω̄Δt and
    |δ − δ¹| ≤ ω̇̄Δt² (never empty: δ¹ kept the speed bound)."""
    d1 = np.asarray(b.delta_prev, float)
    speed = b.max_angular_speed_rad_s * dt
    acc = b.max_angular_acceleration_rad_s2 * dt * dt
    lo = np.maximum(-speed, d1 - acc)
    hi = np.minimum(speed, d1 + acc)
    bad = lo > hi  # only by rounding
    lo[bad] = hi[bad] = np.clip(d1[bad], -speed, speed)
    return lo, hi


def orientation_bounds(b: BaseInput, dt: float,
                       rotation: tuple[Vec, Vec] | None = None) -> tuple[Vec, Vec]:
    """The range rows' bounds: φ's range, or, where δ's bounds cannot reach it this frame (the
    acceleration bound wins, the base brakes as hard as it may), the reachable interval of
    φ¹ + Aδ over δ's box (`rotation`: δ's bounds, `rotation_bounds`, where computed already)."""
    lo_d, hi_d = rotation_bounds(b, dt) if rotation is None else rotation
    A = np.asarray(b.phi_map, float).reshape(3, 3)
    phi1 = np.asarray(b.phi_prev, float)
    reach_lo = phi1 + np.minimum(A * lo_d, A * hi_d).sum(axis=1)
    reach_hi = phi1 + np.maximum(A * lo_d, A * hi_d).sum(axis=1)
    lo = np.maximum(np.asarray(b.orientation_lower, float), reach_lo)
    hi = np.minimum(np.asarray(b.orientation_upper, float), reach_hi)
    bad = lo > hi
    lo[bad], hi[bad] = reach_lo[bad], reach_hi[bad]
    return lo, hi


def joint_bounds(nlp: SynthesisNLP, fr: FrameInput, bases: BaseBounds | None = None
                 ) -> tuple[Vec, Vec]:
    """Limits as variable bounds: max(q_lo, q¹ − q̇_max Δt) ≤ q ≤ min(q_hi, q¹ + q̇_max Δt),
    |u| ≤ τ̄ (`Hand.limits`, the servo tables); a planned base's bounds from `bases` (computed
    here when None)."""
    L = nlp.layout
    lbx = np.full(L.n_x, -np.inf)
    ubx = np.full(L.n_x, np.inf)
    step = nlp.vmax * fr.dt
    lbx[L.q] = np.maximum(nlp.lo_q, fr.q_prev - step)
    ubx[L.q] = np.minimum(nlp.hi_q, fr.q_prev + step)
    if np.any(lbx[L.q] > ubx[L.q]):
        j = int(np.argmax(lbx[L.q] > ubx[L.q]))
        raise PlanningError(
            f"joint {j}: previous angle {fr.q_prev[j]:.4f} rad is outside its limits "
            f"[{nlp.lo_q[j]:.4f}, {nlp.hi_q[j]:.4f}] rad"
        )
    lbx[L.u] = -nlp.tau
    ubx[L.u] = nlp.tau
    bases = bases if bases is not None else BaseBounds.of(nlp, fr)
    for k, sl in L.b.items():
        lbx[sl], ubx[sl] = bases.position[k]
    for k, sl in L.d.items():
        lbx[sl], ubx[sl] = bases.rotation[k]
    return lbx, ubx


@dataclass
class BaseBounds:
    """One frame's planned-base bounds per hand: hand -> (lo, hi) of its position b
    (`base_bounds`) and of its rotation δ (`rotation_bounds`), computed once for the variable
    bounds, the orientation rows' bounds and the initial guess."""

    position: dict[int, tuple[Vec, Vec]]
    rotation: dict[int, tuple[Vec, Vec]]

    @classmethod
    def of(cls, nlp: SynthesisNLP, fr: FrameInput) -> BaseBounds:
        L = nlp.layout
        return cls({k: base_bounds(base_input(fr, k), fr.dt) for k in L.b},
                   {k: rotation_bounds(base_input(fr, k), fr.dt) for k in L.d})


# -- the bounds of each contact row family that depend on the frame ---------------------------
def coincidence_bounds(c: ContactInput) -> Bounds:
    """Eq. 6 within ±σ (the receding slack of an added contact; 0 once established) [mm]."""
    gap = np.abs(np.asarray(c.gap, float)) / LENGTH_SCALE_M
    return -gap, gap


def separation_bounds(c: ContactInput) -> Bounds:
    """The link stays outside the object while the gap is open."""
    return (0.0 if np.any(np.asarray(c.gap) != 0) else -np.inf), np.inf


def tangency_bounds(c: ContactInput) -> Bounds:
    """Tangent contact, within the receding slack of an approaching contact."""
    s = c.tangency_slack
    return (-s, s) if s > 0 else (0.0, 0.0)


def slip_bounds(c: ContactInput) -> Bounds:
    """Eq. 7: stick v1 = v3 = 0; slide v1 ≤ 0, v3 = 0 (along the friction force the hand exerts
    on the object); free: no rows."""
    if c.slip is SlipMode.STICK:
        return 0.0, 0.0
    if c.slip is SlipMode.SLIDE:
        return np.array([-np.inf, 0.0]), np.array([0.0, 0.0])
    return FREE


_FAMILIES = (("coincidence", coincidence_bounds), ("separation", separation_bounds),
             ("tangency", tangency_bounds), ("slip", slip_bounds))
"""The contact row families whose bounds depend on the frame, with their bounds."""


def gap_open(c: ContactInput) -> bool:
    """The contact's receding gap σ is open (an added contact approaching)."""
    return bool(np.asarray(c.gap).any())


def _established(c: ContactInput, gap: bool) -> bool:
    """An enforced, sticking contact without receding slack: every family's bounds are the
    NLP's defaults (Eq. 6, the tangency and Eq. 7 = 0, the separation free). `gap`: its
    `gap_open`."""
    return (c.enforce_contact and c.slip is SlipMode.STICK and c.tangency_slack == 0
            and not gap)


def row_bounds(nlp: SynthesisNLP, fr: FrameInput, bases: BaseBounds | None = None,
               lines: dict[int, Vec] | None = None, gaps: Sequence[bool] | None = None
               ) -> tuple[Vec, Vec]:
    """(lbg, ubg) of frame `fr`: the default bounds with each contact's and line's state
    (`bases`, `lines`, `gaps`: the frame's base bounds, line wrenches and `gap_open` per
    contact where computed already)."""
    lbg = nlp.g_lo.copy()
    ubg = nlp.g_hi.copy()
    gaps = gaps if gaps is not None else [gap_open(c) for c in fr.contacts]
    for rows, c, gap in zip(nlp.layout.contact_rows, fr.contacts, gaps, strict=True):
        if _established(c, gap):  # the defaults are its state's (most contacts, most frames)
            continue
        for name, bound in _FAMILIES:
            lbg[rows[name]], ubg[rows[name]] = FREE if not c.enforce_contact else bound(c)
    for j, sl in nlp.layout.line_rows.items():
        on = bool(np.any(line_wrench(fr, j) if lines is None else lines[j]))
        lbg[sl], ubg[sl] = (0.0, 0.0) if on else FREE
    for k, sl in nlp.layout.base_rows.items():
        lbg[sl], ubg[sl] = orientation_bounds(
            base_input(fr, k), fr.dt, None if bases is None else bases.rotation[k])
    return lbg, ubg


def initial_guess(nlp: SynthesisNLP, fr: FrameInput, bases: BaseBounds | None = None) -> Vec:
    """x0 from the previous frame: q^{t-1}, ū (within the caps), the previous contact points
    (`bases`: the frame's base bounds where computed already)."""
    L = nlp.layout
    bases = bases if bases is not None else BaseBounds.of(nlp, fr)
    x0 = np.zeros(L.n_x)
    x0[L.q] = fr.q_prev
    x0[L.u] = np.clip(fr.ubar, -nlp.tau, nlp.tau)
    for i, c in enumerate(fr.contacts):
        x0[L.h[i]] = c.h_prev
        x0[L.p[i]] = c.p_prev
    for k, sl in L.b.items():
        b = base_input(fr, k)
        lo, hi = bases.position[k]
        x0[sl] = np.clip(2 * np.asarray(b.prev, float) - np.asarray(b.prev2, float), lo, hi)
    for k, sl in L.d.items():  # constant angular velocity
        b = base_input(fr, k)
        lo, hi = bases.rotation[k]
        x0[sl] = np.clip(np.asarray(b.delta_prev, float), lo, hi)
    return x0


@dataclass
class FrameArrays:
    """Everything the solver takes for one frame: the parameter vector, the variable and row
    bounds, the initial guess (`frame_arrays`)."""

    P: Vec
    lbx: Vec
    ubx: Vec
    lbg: Vec
    ubg: Vec
    x0: Vec
    approaching: bool = False
    """A contact's gap is open (`gap_open`)."""


def frame_arrays(nlp: SynthesisNLP, slots: Sequence[ContactSlot], fr: FrameInput
                 ) -> FrameArrays:
    """`parameters`, `joint_bounds`, `row_bounds` and `initial_guess` of frame `fr`, with the
    numbers they share (the planned bases' bounds, the line wrenches) computed once."""
    bases = BaseBounds.of(nlp, fr)
    lines = {j: line_wrench(fr, j) for j in nlp.line_objects}
    gaps = [gap_open(c) for c in fr.contacts]
    lbx, ubx = joint_bounds(nlp, fr, bases)
    lbg, ubg = row_bounds(nlp, fr, bases, lines, gaps)
    return FrameArrays(parameters(nlp, slots, fr, lines), lbx, ubx, lbg, ubg,
                       initial_guess(nlp, fr, bases), any(gaps))
