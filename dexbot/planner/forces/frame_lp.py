"""The elastic feasibility LP of one frame (§4.3): Eq. 4 without the objective, with slack.

min w·(s⁺ + s⁻) s.t. A λ + s⁺ − s⁻ = b, the grip (and torque-cap) rows, λ bounds. Its optimum
is 0 exactly when the frame is feasible; otherwise s⁺ − s⁻ is the wrench the contacts cannot
supply (w weighs torque slack as a force at a length L: w = (1, 1, 1, 1/L, 1/L, 1/L[, 1])).
"""

from __future__ import annotations

import functools

import casadi as cs
import numpy as np

from dexbot.errors import PlanningError
from dexbot.planner.buffered import bind
from dexbot.planner.forces.assembly import assembly
from dexbot.planner.forces.layout import Layout, Vec, pattern
from dexbot.planner.forces.problem import WindowProblem


class FrameLP:
    """The LP of one frame for a one-frame `layout` (n = 1), built on its assembly and solved
    through zero-copy buffers."""

    def __init__(self, layout: Layout, solver: str = "highs"):
        if layout.n != 1:
            raise ValueError(f"FrameLP needs a one-frame layout, found n = {layout.n}")
        self.layout = layout
        self.r_eq, self.nv, self.sp, self.assemble, self.solver = _functions(layout, solver)
        nv = self.nv
        # zero-copy chain: P, length -> lp_assemble -> conic -> x
        self._P = np.zeros(layout.size)
        self._length = np.zeros(1)
        self._asm_buf, self._asm_run = self.assemble.buffer()
        bind(self._asm_buf.set_arg, 0, self._P)
        bind(self._asm_buf.set_arg, 1, self._length)
        self._mid = [np.zeros(self.assemble.nnz_out(i)) for i in range(self.assemble.n_out())]
        for i, arr in enumerate(self._mid):
            bind(self._asm_buf.set_res, i, arr)
        self._lp_buf, self._lp_run = self.solver.buffer()
        for name, arr in zip(["a", "g", "lba", "uba", "lbx", "ubx"], self._mid, strict=True):
            i = self.solver.index_in(name)
            if self.solver.nnz_in(i) != arr.size:
                raise PlanningError(f"force LP: input {name} has {self.solver.nnz_in(i)} "
                                    f"nonzeros but the assembly gives {arr.size}")
            bind(self._lp_buf.set_arg, i, arr)
        self._x = np.zeros(nv)
        bind(self._lp_buf.set_res, self.solver.index_out("x"), self._x)
        self._cost = np.zeros(1)
        bind(self._lp_buf.set_res, self.solver.index_out("cost"), self._cost)

    def solve(self, problem: WindowProblem, length_m: float) -> tuple[bool, float, Vec, Vec]:
        """(success, optimum, unbalanced wrench, λ (nb,)) of one frame's problem."""
        problem.pack(self.layout, self._P)
        self._length[0] = length_m
        self._asm_run()
        self._lp_run()
        nb, r_eq = self.layout.nb, self.r_eq
        x = self._x
        return self.succeeded, float(self._cost[0]), x[nb:nb + r_eq] - x[nb + r_eq:], x[:nb].copy()

    @property
    def succeeded(self) -> bool:
        """Whether the last solve succeeded."""
        return bool(self._lp_buf.stats().get("success", False))

    def status(self) -> str:
        """The last solve's return status."""
        return str(self._lp_buf.stats().get("return_status"))


@functools.lru_cache(maxsize=64)
def _functions(layout: Layout, solver: str) -> tuple[int, int, cs.Sparsity, cs.Function,
                                                     cs.Function]:
    """(equality rows, variables, constraint sparsity, assembly, conic solver) of the LP of
    `layout`, built once per process (a few ms of symbolic work and the solver's set-up: every
    plan that adds contacts would pay them again); each `FrameLP` has its own buffers."""
    r_eq = 6 + int(layout.spring)
    nb, m = layout.nb, layout.m
    nv = nb + 2 * r_eq
    nj = layout.torque
    mask = np.zeros((r_eq + m + nj, nv), dtype=bool)
    mask[:r_eq, :nb] = True
    mask[:r_eq, nb:] = np.hstack([np.eye(r_eq, dtype=bool)] * 2)
    for c in range(m):
        mask[r_eq + c, 4 * c:4 * c + 4] = True
    mask[r_eq + m:, :4 * m] = True
    sp = pattern(mask)
    P = cs.SX.sym("P", layout.size)
    length = cs.SX.sym("length")
    _, _, A, lba, uba, lbx, ubx, *_ = assembly(layout).assemble(P)
    eye = cs.SX.eye(r_eq)
    slack = cs.vertcat(eye, cs.SX(m + nj, r_eq))
    L = cs.project(cs.horzcat(A, slack, -slack), sp)
    w = cs.vertcat(1, 1, 1, 1 / length, 1 / length, 1 / length, *([1] if layout.spring else []))
    cost = cs.vertcat(cs.SX.zeros(nb), w, w)
    assemble = cs.Function(
        "lp_assemble", [P, length],
        [L, cost, lba, uba, cs.vertcat(lbx, cs.SX.zeros(2 * r_eq)),
         cs.vertcat(ubx, cs.inf * cs.DM.ones(2 * r_eq))])
    opts: dict = {"error_on_fail": False}
    if solver == "highs":
        opts["highs"] = {"output_flag": False, "presolve": "off", "solver": "simplex"}
    conic = cs.conic(f"force_lp_{m}_{layout.e}", solver, {"a": sp, "h": cs.Sparsity(nv, nv)},
                     opts)
    return r_eq, nv, sp, assemble, conic
