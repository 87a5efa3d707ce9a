"""Solving a window QP reliably: the primary active-set solver warm-started from the last
window, a row transform for rank-deficient Newton–Euler rows, and fallback solvers.

qrqp and DAQP need regular KKT systems. Two things make them singular: rank-deficient
Newton–Euler rows (a torque about the line through two contacts, which no force at them can
give), handled by rotating each frame's rows by their SVD and dropping the dependent ones when
their right-hand side is consistent; and dependent active constraints at the solution
(degenerate vertices), handled by re-solving with DAQP, which detects them. A failure of all
is left to the LP tests of §4.3.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dexbot.planner.forces.layout import Layout, Vec
from dexbot.planner.forces.problem import QPResult, WarmStart, WindowProblem
from dexbot.planner.forces.window_qp import WindowQP, window_qp

FALLBACK_QP_SOLVER = "daqp"
"""The QP solver tried when the primary one fails."""

LAST_RESORT_QP_SOLVER = "qrqp"
"""Tried after `FALLBACK_QP_SOLVER` when neither it nor the primary solver is this one (DAQP
can end with λ a hair below 0, which the clipping turns into a Newton–Euler residual just over
the tolerance; the primal active-set qrqp lands on the vertex exactly)."""


def row_transform(problem: WindowProblem, m: int) -> tuple[Vec, Vec]:
    """Per frame, T = Uᵀ of the SVD of the Newton–Euler rows and the rows to drop: those of
    (numerically) zero singular value whose right-hand side Uᵀb vanishes too."""
    F, R, p, b = problem.F, problem.R, problem.p, problem.b
    n = R.shape[0]
    Bw = F.copy()
    Bw[:m] = np.einsum("tij,ctjk->ctik", R, F[:m])
    r = np.einsum("tij,cj->cti", R, p)[..., None]  # (nc, n, 3, 1)
    moment = np.cross(r, Bw, axis=2)  # (nc, n, 3, 4): r × each column
    A = np.concatenate([Bw, moment], axis=2).transpose(1, 2, 0, 3).reshape(n, 6, -1)
    U, S, _ = np.linalg.svd(A)
    sing = np.zeros((n, 6))
    sing[:, :S.shape[1]] = S
    Ub = np.einsum("tji,tj->ti", U, b)
    scale = np.maximum(1.0, sing[:, :1])
    relax = (sing <= 1e-10 * scale) & (np.abs(Ub) <= 1e-9 * (1.0 + np.abs(b).max(axis=1,
                                                                              keepdims=True)))
    return U.transpose(0, 2, 1), relax.astype(float)


def shifted_start(w: WarmStart, s: int, layout: Layout, shift_x: list[np.ndarray],
                  shift_a: list[np.ndarray]) -> WarmStart:
    """The start of the window s frames after the one solved at `w`: every frame's solution
    and multipliers shifted by s (the last frame repeated), and in the first frame, which
    Eq. 3 anchors to the force applied just before, also the constraints active in the old
    first frame (its multipliers where the shifted ones are zero): that frame's active set
    repeats more often than it shifts (measured, DAQP iterations over a plan: lift_box_heavy
    412 -> 86, pivot_box 440 -> 276, drag_box_light 309 -> 263, press_sponge 254 -> 285)."""
    lam_x, lam_a = w.lam_x[shift_x[s]], w.lam_a[shift_a[s]]
    if s:
        nb, rows = layout.nb, layout.rows_per_frame
        for new, old in ((lam_x[:nb], w.lam_x[:nb]), (lam_a[:rows], w.lam_a[:rows])):
            off = new == 0.0
            new[off] = old[off]
    return WarmStart(w.x[shift_x[s]], lam_x, lam_a)


@dataclass
class _Warm:
    ids: tuple[str, ...]
    k: int
    start: WarmStart


class WindowSolver:
    """The solver cascade of one force planner, with its QPs, warm starts and the contact
    sets known to need the row transform.

    Args:
        layout_of: (m, transform) -> the layout of a window with m hand contacts.
        primary: casadi conic plugin tried first.
        window: frames per window.
    """

    def __init__(self, layout_of: Callable[[int, bool], Layout], primary: str, window: int):
        self.layout_of = layout_of
        self.primary = primary
        self.n = window
        self._qps: dict[tuple[Layout, str], WindowQP] = {}
        self._warm: dict[Layout, _Warm] = {}
        self._degenerate: set[tuple[str, ...]] = set()

    def reset(self) -> None:
        """Forget warm starts and degenerate contact sets."""
        self._warm.clear()
        self._degenerate.clear()

    def qp(self, m: int, transform: bool = False, solver: str | None = None) -> WindowQP:
        key = (self.layout_of(m, transform), solver or self.primary)
        if key not in self._qps:
            self._qps[key] = window_qp(*key)
        return self._qps[key]

    def solve(self, k: int, ids: tuple[str, ...], problem: WindowProblem, m: int
              ) -> QPResult:
        """Solve the window of frame k for contacts `ids` (m hand contacts)."""
        spent = 0.0
        primary: QPResult | None = None
        if ids not in self._degenerate:
            result = primary = self._solve(self.qp(m), k, ids, problem, m)
            if result.success:
                return result
            spent += result.time_s
        T, relax = row_transform(problem, m)
        if relax.any():
            result = self._solve(self.qp(m, True), k, ids, problem.replace(T=T, relax=relax), m)
            if result.success:
                self._degenerate.add(ids)
                return dataclasses.replace(result, time_s=spent + result.time_s)
            spent += result.time_s
        if primary is not None and self.primary == FALLBACK_QP_SOLVER:
            fallback = primary  # the very same solve again would fail the same way
            spent -= primary.time_s
        else:
            fallback = self._solve(self.qp(m, solver=FALLBACK_QP_SOLVER), k, ids, problem, m)
        if not fallback.success and LAST_RESORT_QP_SOLVER not in (self.primary,
                                                                  FALLBACK_QP_SOLVER):
            spent += fallback.time_s
            fallback = self._solve(self.qp(m, solver=LAST_RESORT_QP_SOLVER), k, ids, problem, m)
        return dataclasses.replace(fallback, time_s=spent + fallback.time_s)

    def _solve(self, qp: WindowQP, k: int, ids: tuple[str, ...], problem: WindowProblem,
               m: int) -> QPResult:
        warm = self._warm.get(qp.layout)
        start = None
        if warm is not None and warm.ids == ids and 0 <= k - warm.k < self.n:
            start = shifted_start(warm.start, k - warm.k, qp.layout, qp.shift_x, qp.shift_a)
        result = qp.solve(problem.replace(warm=start))
        if result.success and not problem.accepts(result, m):
            # A solver may report success on a problem it made consistent by dropping a
            # dependent constraint; only a solution that satisfies Eq. 4 counts.
            result = result.failed("solution violates the constraints")
        if result.success:
            self._warm[qp.layout] = _Warm(ids, k, WarmStart(result.x, result.lam_x,
                                                            result.lam_a))
        return result
