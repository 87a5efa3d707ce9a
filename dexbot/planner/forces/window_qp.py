"""One window QP (Eq. 4) of a layout with its conic solver, solved through zero-copy buffers.

Everything numeric enters through one parameter vector (`Layout`); the shared `Assembly`
builds the QP from it in C, a casadi conic solver (qrqp, DAQP, proxqp, ...) solves it, and the
post-processing function reads the forces back: the Python side is one array in and a few out.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import casadi as cs
import numpy as np
from scipy.linalg.lapack import dpotrf, dtrtri

from dexbot.errors import PlanningError
from dexbot.planner.buffered import bind
from dexbot.planner.forces.assembly import MAX_CACHED_ASSEMBLIES, Assembly, assembly
from dexbot.planner.forces.layout import Layout, Vec
from dexbot.planner.forces.problem import QPResult, WindowProblem

DAQP_OPTIONS = {"primal_tol": 1e-12, "dual_tol": 1e-12}
"""DAQP settings: primal feasibility to 1e-12 (its default 1e-6 would leave Eq. 1 residuals)."""
DAQP_INF = 1e30
"""DAQP's "no bound"."""
DAQP_EQUALITY = 5
"""DAQP's sense flag of an equality row (active and immutable)."""
DAQP_ACTIVE, DAQP_LOWER = 1, 2
"""DAQP's sense bits of a constraint in the working set, and of one active at its lower bound."""
DAQP_ACTIVE_TOL = 1e-12
"""|multiplier| above which a warm start puts a constraint in the working set (DAQP's own)."""
LDP_MIN_VARIABLES = 96
"""Free λ from which the window QP is factorised here rather than by DAQP (measured per window:
72 variables 0.17 ms DAQP's own against 0.27 ms here; 120: 0.89 against 0.59 ms; 168 with the
table's points: 1.8-3.7 against 0.4-0.7 ms)."""


def conic_options(solver: str, layout: Layout) -> dict[str, Any]:
    """Options of the conic `solver` for a window of `layout`."""
    opts: dict[str, Any] = {"error_on_fail": False}
    if solver == "qrqp":
        # A warm start needs a few active-set iterations, a cold one 15-25 for 96 variables;
        # far more means an infeasible problem, on which qrqp would iterate to its limit:
        # stop early and let the fallback and the LP tests decide.
        opts.update(print_iter=False, print_header=False, print_info=False,
                    constr_viol_tol=1e-12, dual_inf_tol=1e-10, max_iter=layout.nx // 2 + 30)
    elif solver == "daqp":
        opts["daqp"] = {**DAQP_OPTIONS, "iter_limit": 3 * layout.nx + 50}
    return opts


class WindowQP:
    """The QP of Eq. 4 for `layout`, compiled once and solved many times.

    Args:
        layout: the problem size.
        solver: casadi conic plugin, or None for the assembly only (`matrices`).
    """

    def __init__(self, layout: Layout, solver: str | None = "qrqp"):
        self.layout = layout
        self.asm: Assembly = assembly(layout)
        self.solver: cs.Function | None = None
        if solver is not None:
            self.solver = _conic(layout, solver)
            self._bind_buffers()

    @property
    def shift_x(self) -> list[np.ndarray]:
        return self.asm.shift_x

    @property
    def shift_a(self) -> list[np.ndarray]:
        return self.asm.shift_a

    def _bind_buffers(self) -> None:
        """Zero-copy chain: P -> assemble -> conic -> numpy outputs, through FunctionBuffers
        (a numpy -> DM conversion costs more than the whole assembly)."""
        assert self.solver is not None
        asm = self.asm.assemble
        self._P = np.zeros(asm.nnz_in(0))
        self._asm_buf, self._asm_run = asm.buffer()
        bind(self._asm_buf.set_arg, 0, self._P)
        self._mid = [np.zeros(asm.nnz_out(i)) for i in range(asm.n_out())]
        for i, arr in enumerate(self._mid):
            bind(self._asm_buf.set_res, i, arr)
        self._qp_buf, self._qp_run = self.solver.buffer()
        names = ["h", "g", "a", "lba", "uba", "lbx", "ubx", "x0", "lam_x0", "lam_a0"]
        for name, arr in zip(names, self._mid, strict=True):
            i = self.solver.index_in(name)
            if self.solver.nnz_in(i) != arr.size:
                raise PlanningError(f"force QP: input {name} has {self.solver.nnz_in(i)} "
                                    f"nonzeros but the assembly gives {arr.size}")
            bind(self._qp_buf.set_arg, i, arr)
        self._res = {name: np.zeros(self.solver.nnz_out(i))
                     for i, name in enumerate(self.solver.name_out())}
        for i, name in enumerate(self.solver.name_out()):
            bind(self._qp_buf.set_res, i, self._res[name])
        post = self.asm.post
        self._post_buf, self._post_run = post.buffer()
        bind(self._post_buf.set_arg, 0, self._P)
        bind(self._post_buf.set_arg, 1, self._res["x"])
        self._post = [np.zeros(post.nnz_out(i)) for i in range(post.n_out())]
        for i, arr in enumerate(self._post):
            bind(self._post_buf.set_res, i, arr)

    def solve(self, problem: WindowProblem) -> QPResult:
        """Solve one window."""
        if self.solver is None:
            raise PlanningError("this WindowQP was compiled without a solver")
        problem.pack(self.layout, self._P)
        self._asm_run()
        t0 = time.perf_counter()
        self._qp_run()
        dt = time.perf_counter() - t0
        stats = self._qp_buf.stats()
        self._post_run()
        L = self.layout
        lam, f_fix, f_w, Bw, res, sres, obj, normal, ratio = (a.copy() for a in self._post)
        return QPResult(
            success=bool(stats.get("success", False)), x=self._res["x"].copy(),
            lam_x=self._res["lam_x"].copy(), lam_a=self._res["lam_a"].copy(), stats=stats,
            time_s=dt, lam=lam.reshape(L.nc, L.n, 4), f_fixed=f_fix.reshape(L.nc, L.n, 3),
            f_world=f_w.reshape(L.nc, L.n, 3), B_world=Bw.reshape(L.nc, L.n, 3, 4),
            residual=res, spring_residual=sres, objective=float(obj[0]),
            normal_force=normal.reshape(L.nc, L.n), friction_ratio=ratio.reshape(L.nc, L.n),
        )

    def matrices(self, problem: WindowProblem) -> dict[str, Vec]:
        """The assembled problem as dense numpy arrays (H, g, A, lba, uba, lbx, ubx)."""
        names = ["H", "g", "A", "lba", "uba", "lbx", "ubx"]
        P = problem.pack(self.layout, np.zeros(self.layout.size))
        out = self.asm.assemble.call([cs.DM(P)])
        return {k: np.asarray(cs.densify(v)).squeeze() if k not in ("H", "A")
                else np.asarray(cs.densify(v)) for k, v in zip(names, out[:7], strict=True)}


class DaqpWindowQP(WindowQP):
    """The window QP solved by DAQP through its own Python binding, dense, with the λ entries
    fixed at zero removed and the active set warm-started from the previous window.

    Removed first: the λ entries whose bounds are 0 ≤ λ ≤ 0 (a contact not yet established,
    the three unused edges of a sliding pyramid: 72 of a drag's 168 variables). What remains
    is solved in one of two forms, the same problem either way:

    * as given (below `LDP_MIN_VARIABLES` free λ): DAQP factorises H itself on every call;
    * in DAQP's least-distance form, factorised here: DAQP solves min ½xᵀHx + gᵀx by the change
      of variables z = Rx (H = RᵀR), min ½‖z‖² + (R⁻ᵀg)ᵀz subject to the bounds on
      [R⁻¹; AR⁻¹]z, and given a dense H it computes R⁻¹ and AR⁻¹ on every call with its own
      loops (O(nx³): most of a frame's force planning with table contacts). Here R⁻¹ comes from
      LAPACK and is kept while H and the free set do not change (they change only with the
      contacts' bases and states), AR⁻¹ is one BLAS product, and DAQP gets the identity
      Hessian (its diagonal path: nothing to factorise) in a `daqp.Model` that keeps its
      workspace.

    The warm start puts in the working set every constraint whose shifted multiplier is
    nonzero, as DAQP's `dual_start` does. The assembly and the post-processing are the shared
    compiled functions; only the conic call differs from `WindowQP`. The multipliers it
    returns (lam_x, lam_a) are DAQP's, used only to warm-start it again."""

    def __init__(self, layout: Layout):
        import daqp

        self._daqp = daqp
        super().__init__(layout, "daqp")  # the casadi plugin only sizes the buffers
        L = layout
        self._H = np.zeros((L.nx, L.nx))
        self._A = np.zeros((L.na, L.nx))
        self._h_idx = self.asm.h_index
        self._a_idx = self.asm.a_index
        self._settings = {**DAQP_OPTIONS, "iter_limit": 3 * L.nx + 50}
        # DAQP's own elimination of the equality rows: kept for the dense form (it halves the
        # solve below 96 variables), off for the least-distance form, which it would redo on
        # every update (measured per window: lift_box 0.17 ms with it, 0.30 without; the
        # heavy lift's least-distance form 0.78 with, 0.72 without)
        self._ldp_settings = {**self._settings, "eq_reduction": -1}
        self._factor: tuple[bytes, Any] | None = None  # (H and free set, R⁻¹ or None)
        self._block_factors: dict[int, tuple[bytes, Any]] = {}  # contact -> (its H, R_c⁻¹)
        self._contact_blocks = [np.array([(t * L.nc + c) * 4 + j for t in range(L.n)
                                          for j in range(4)]) for c in range(L.nc)]
        contact = (np.arange(L.nx) // 4) % L.nc
        if np.any(contact[self._h_idx[0]] != contact[self._h_idx[1]]):
            raise PlanningError("force QP: the Hessian couples two contacts; expected one block "
                                "per contact")
        self._models: dict[int, Any] = {}  # free λ -> daqp.Model of the least-distance form

    def _inverse_factor(self, h: Vec, free: np.ndarray, keep: np.ndarray) -> Vec | None:
        """R⁻¹ of H restricted to the free λ (None if that H is not positive definite), its
        columns grouped by contact: H couples each contact's λ only across the window's frames
        (Eq. 3), so H is block diagonal by contact and so are R and R⁻¹. Recomputed only when
        H or the free set changes, and then only for the contacts whose block changed (a
        table point starting to slide changes its own block)."""
        key = h.tobytes() + free.tobytes()
        if self._factor is not None and self._factor[0] == key:
            return self._factor[1]
        self._H[self._h_idx] = h
        position = np.empty(self.layout.nx, dtype=int)
        position[keep] = np.arange(keep.size)
        r_inv = np.zeros((keep.size, keep.size))
        definite = True
        col = 0
        for c, block in enumerate(self._contact_blocks):
            kept = block[free[block]]
            if not kept.size:
                continue
            H_c = self._H[np.ix_(kept, kept)]
            block_key = H_c.tobytes() + kept.tobytes()
            hit = self._block_factors.get(c)
            if hit is None or hit[0] != block_key:
                hit = (block_key, _inverse_cholesky_factor(H_c))
                self._block_factors[c] = hit
            if hit[1] is None:
                definite = False
                break
            rows = position[kept]
            r_inv[rows[:, None], np.arange(col, col + kept.size)] = hit[1]
            col += kept.size
        self._factor = (key, r_inv if definite else None)
        return self._factor[1]

    def solve(self, problem: WindowProblem) -> QPResult:
        L = self.layout
        problem.pack(L, self._P)
        self._asm_run()
        h, g, a, lba, uba, lbx, ubx = self._mid[:7]
        t0 = time.perf_counter()
        free = (lbx != 0.0) | (ubx != 0.0)
        keep = np.flatnonzero(free)
        nk = keep.size
        every = nk == L.nx
        self._A[self._a_idx] = a
        A = self._A if every else self._A[:, keep]
        bu = np.minimum(np.concatenate([ubx[keep], uba]), DAQP_INF)
        bl = np.maximum(np.concatenate([lbx[keep], lba]), -DAQP_INF)
        sense = np.where(bu == bl, DAQP_EQUALITY, 0).astype(np.intc)
        lam0 = None
        if problem.warm is not None:
            lam0 = np.concatenate([problem.warm.lam_x[keep], problem.warm.lam_a])
        if nk < LDP_MIN_VARIABLES:
            self._H[self._h_idx] = h
            H = self._H if every else self._H[np.ix_(keep, keep)]
            warm = {} if lam0 is None else {"dual_start": lam0}
            y, _, exitflag, info = self._daqp.solve(H, g[keep], A, bu, bl, sense,
                                                    **self._settings, **warm)
        else:
            r_inv = self._inverse_factor(h, free, keep)
            if r_inv is None:
                return self._result(np.zeros(L.nx), np.zeros(L.nx), np.zeros(L.na),
                                    "H not positive definite", time.perf_counter() - t0,
                                    False)
            M = np.empty((nk + L.na, nk))
            M[:nk] = r_inv
            np.matmul(A, r_inv, out=M[nk:])
            f = r_inv.T @ g[keep]
            if lam0 is not None:  # DAQP's dual_start: in the working set where |λ| > 1e-12
                mutable = sense == 0
                sense[mutable & (lam0 > DAQP_ACTIVE_TOL)] = DAQP_ACTIVE
                sense[mutable & (lam0 < -DAQP_ACTIVE_TOL)] = DAQP_ACTIVE | DAQP_LOWER
            model = self._models.pop(nk, None)
            if model is None:
                model = self._daqp.Model()
                model.settings = self._ldp_settings
                flag, _ = model.setup(np.eye(nk), f, M, bu, bl, sense)
                model.settings = self._ldp_settings
            else:
                flag = model.update(f=f, A=M, bupper=bu, blower=bl, sense=sense)
            if flag < 0:  # e.g. bounds crossing (trivially infeasible): set up anew next time
                return self._result(np.zeros(L.nx), np.zeros(L.nx), np.zeros(L.na),
                                    f"daqp exit flag {flag}", time.perf_counter() - t0, False)
            self._models[nk] = model
            z, _, exitflag, info = model.solve()
            y = r_inv @ z
        x = np.zeros(L.nx)
        x[keep] = y
        lam = np.asarray(info["lam"], dtype=float)
        lam_x = np.zeros(L.nx)
        lam_x[keep] = lam[:nk]
        return self._result(x, lam_x, lam[nk:], f"daqp exit flag {exitflag}",
                            time.perf_counter() - t0, exitflag == 1, int(info["iterations"]))

    def _result(self, x: Vec, lam_x: Vec, lam_a: Vec, status: str, dt: float, success: bool,
                iterations: int = 0) -> QPResult:
        L = self.layout
        self._res["x"][:] = x
        self._post_run()
        stats = {"success": success, "return_status": status, "iter_count": iterations}
        lam_c, f_fix, f_w, Bw, res, sres, obj, normal, ratio = (v.copy() for v in self._post)
        return QPResult(
            success=success, x=x, lam_x=lam_x, lam_a=lam_a.copy(), stats=stats, time_s=dt,
            lam=lam_c.reshape(L.nc, L.n, 4), f_fixed=f_fix.reshape(L.nc, L.n, 3),
            f_world=f_w.reshape(L.nc, L.n, 3), B_world=Bw.reshape(L.nc, L.n, 3, 4),
            residual=res, spring_residual=sres, objective=float(obj[0]),
            normal_force=normal.reshape(L.nc, L.n), friction_ratio=ratio.reshape(L.nc, L.n),
        )


def _inverse_cholesky_factor(H: Vec) -> Vec | None:
    """R⁻¹ (upper triangular) of H = RᵀR, or None if H is not positive definite. LAPACK
    directly: scipy's solve_triangular spends ~0.7 ms checking its inputs, 100× the work."""
    R, info = dpotrf(H, lower=0, clean=1)
    if info != 0:
        return None
    R_inv, info = dtrtri(R, lower=0)
    return np.triu(R_inv) if info == 0 else None


@functools.lru_cache(maxsize=MAX_CACHED_ASSEMBLIES)
def _conic(layout: Layout, solver: str) -> cs.Function:
    """The casadi conic solver of `layout`, made once per process (its set-up costs more than
    a solve; each `WindowQP` has its own buffers)."""
    asm = assembly(layout)
    return cs.conic(f"force_qp_{layout.m}_{layout.e}_{layout.n}", solver,
                    {"h": asm.h_sp, "a": asm.a_sp}, conic_options(solver, layout))


def window_qp(layout: Layout, solver: str) -> WindowQP:
    """The window QP of `layout` with `solver`: "daqp" through DAQP's own binding when it is
    installed (warm-started active set), any other casadi conic plugin otherwise."""
    if solver == "daqp":
        try:
            return DaqpWindowQP(layout)
        except ImportError:
            pass
    return WindowQP(layout, solver)
