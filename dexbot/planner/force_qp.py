"""The compiled force-planning QP of one problem size, and the per-frame feasibility LP.

Everything numeric about the problem enters through one parameter vector (see `Layout`); a casadi
SX function builds the QP's matrices from it in C, and the casadi conic solvers (qrqp for the QP,
HiGHS for the LP) solve it. Keeping the Python side to one array in and a few arrays out is what
makes a planning step cost about one QP solve.

Variables, frame-major: x[(t·nc + c)·4 + j] = λ_j of contact c at window frame t (nc = m hand
contacts, then e environment points). Rows, frame-major: 6 Newton–Euler, [1 spring], m grip,
[nj joint torque].
See `forces` for the mathematics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as cs
import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]

NULL_VECTOR = np.array([1.0, 1.0, -1.0, -1.0]) / 2.0
"""Null vector of every static pyramid basis [n+μt1, n-μt1, n+μt2, n-μt2]."""

DAQP_OPTIONS = {"primal_tol": 1e-12, "dual_tol": 1e-12}
"""DAQP settings: primal feasibility to 1e-12 (its default 1e-6 would leave Eq. 1 residuals)."""

REGULARISATION = 1e-6
"""ρ: weight of the null-space regulariser, relative to Eq. 3's O(1) Hessian [N²/N²]."""


def pattern(mask: NDArray[np.bool_]) -> cs.Sparsity:
    """The casadi sparsity of a boolean mask (structural nonzeros where True)."""
    rows, cols = np.nonzero(mask)
    return cs.Sparsity.triplet(mask.shape[0], mask.shape[1], rows.tolist(), cols.tolist())


@dataclass(frozen=True)
class Layout:
    """Sizes of one problem and the slices of its parameter vector.

    Parameter blocks, in order: F (nc, n, 3, 4) bases in each contact's fixed frame (object frame
    for hand contacts, world for environment points); free (nc, n, 4) 1 where λ may be > 0;
    static (nc, n) 1 for a static pyramid block; R (n, 3, 3) object rotations; b (n, 6) wrench
    to supply, w_req - w_ext; axis (n, 3) spring axis (world) and spring_rhs (n,); p (nc, 3)
    points, object frame; side (nc,) spring half weights; f_prev (nc, 3); fmax (1,) and fmin
    (1,) the grip rows' bounds fmin·[active] ≤ Σ λ ≤ fmax (fmin 0: the paper's rows); frames
    (nc, 3, 3) rows (push, t1, t2) of each contact in its fixed frame and mu (nc,), for the
    diagnostics; then the warm start x0 (nx), lam_x0 (nx), lam_a0 (na).
    """

    m: int
    e: int
    n: int
    spring: bool
    zero_friction: bool
    transform: bool = False
    torque: int = 0
    """Joints of the linearised torque-cap rows (0: none). With them, blocks JT (m, nj, 3)
    (each hand contact's Jᵀ at the current pose, world) and tq_lo, tq_hi (nj,) (−τ̄ − G(q),
    τ̄ − G(q)), and nj rows per frame: tq_lo ≤ Σ_c J_cᵀ f_c ≤ tq_hi (f_c on the object, as in
    Eq. 5, whose u = G + Σ Jᵀf must stay within the caps)."""
    """With T (n, 6, 6) and relax (n, 6) blocks: the Newton–Euler rows of frame t are replaced
    by T_t (rows), and rows with relax = 1 are dropped (for rank-deficient contact sets)."""

    @property
    def nc(self) -> int:
        return self.m + self.e

    @property
    def nb(self) -> int:
        return 4 * self.nc

    @property
    def nx(self) -> int:
        return self.n * self.nb

    @property
    def rows_per_frame(self) -> int:
        return 6 + int(self.spring) + self.m + self.torque

    @property
    def na(self) -> int:
        return self.n * self.rows_per_frame

    def blocks(self) -> list[tuple[str, tuple[int, ...]]]:
        nc, n = self.nc, self.n
        return [
            ("F", (nc, n, 3, 4)), ("free", (nc, n, 4)), ("static", (nc, n)), ("R", (n, 3, 3)),
            ("b", (n, 6)), ("axis", (n, 3)), ("spring_rhs", (n,)), ("p", (nc, 3)),
            ("side", (nc,)), ("f_prev", (nc, 3)), ("fmax", (1,)), ("fmin", (1,)),
            ("frames", (nc, 3, 3)),
            ("mu", (nc,)), *([("T", (n, 6, 6)), ("relax", (n, 6))] if self.transform else []),
            *([("JT", (self.m, self.torque, 3)), ("tq_lo", (self.torque,)),
               ("tq_hi", (self.torque,))] if self.torque else []),
            ("x0", (self.nx,)), ("lam_x0", (self.nx,)), ("lam_a0", (self.na,)),
        ]

    @property
    def size(self) -> int:
        """Length of the parameter vector."""
        return sum(int(np.prod(s)) for _, s in self.blocks())

    def offsets(self) -> dict[str, slice]:
        """Slice of each block in the parameter vector."""
        out, i = {}, 0
        for name, shape in self.blocks():
            size = int(np.prod(shape))
            out[name] = slice(i, i + size)
            i += size
        return out

    def pack(self, values: dict[str, Vec], out: Vec | None = None) -> Vec:
        """The parameter vector from named blocks (missing ones are zero), into `out` if given."""
        P = np.zeros(self.size) if out is None else out
        for name, sl in self.offsets().items():
            v = values.get(name)
            if v is None:
                P[sl] = 0.0
            else:
                P[sl] = np.asarray(v, dtype=float).reshape(-1)
        return P


def _bind(setter: Any, i: int, array: Vec) -> None:
    """Bind a float64 array as a FunctionBuffer input/output (zero-copy; casadi's type stubs
    want a byte size that its runtime does not take)."""
    setter(i, array.data)


def _skew_sx(r: cs.SX) -> cs.SX:
    return cs.vertcat(
        cs.horzcat(0, -r[2], r[1]), cs.horzcat(r[2], 0, -r[0]), cs.horzcat(-r[1], r[0], 0)
    )


def _unpack_sx(layout: Layout, P: cs.SX) -> dict[str, cs.SX]:
    """Symbolic blocks (flat) from the parameter vector."""
    return {name: P[sl.start:sl.stop] for name, sl in layout.offsets().items()}


@dataclass(frozen=True)
class QPResult:
    """One QP solve: the raw solution and its post-processed forces (contact-major arrays)."""

    success: bool
    x: Vec
    lam_x: Vec
    lam_a: Vec
    stats: dict
    time_s: float
    lam: Vec  # (nc, n, 4), clipped at 0
    f_fixed: Vec  # (nc, n, 3) in each contact's fixed frame
    f_world: Vec  # (nc, n, 3)
    B_world: Vec  # (nc, n, 3, 4)
    residual: Vec  # (n,) max |Newton–Euler residual|
    spring_residual: Vec  # (n,)
    objective: float  # Eq. 3 [N²]
    normal_force: Vec  # (nc, n) [N], 0 where inactive
    friction_ratio: Vec  # (nc, n) static-pyramid use; 1 sliding; 0 inactive


_SHARED = ("_offsets", "h_sp", "a_sp", "assemble", "post", "shift_x", "shift_a")
"""What `WindowQP._compile_assembly` makes: casadi functions and index tables, never written
after they are made, so WindowQPs of one layout (the primary and fallback solvers, later
planners in the same process) share them; each keeps its own conic solver and buffers."""
_ASSEMBLIES: dict[Layout, dict[str, Any]] = {}
MAX_CACHED_ASSEMBLIES = 64
"""Layouts whose assembly is kept in memory (a few MB each at most)."""


class WindowQP:
    """The QP of Eq. 4 for `layout`, compiled once and solved many times."""

    def __init__(self, layout: Layout, solver: str | None = "qrqp"):
        """Compile the assembly (or take it from `_ASSEMBLIES`), and the conic `solver` unless
        None (assembly only)."""
        self.layout = layout
        shared = _ASSEMBLIES.get(layout)
        if shared is None:
            self._compile_assembly()
            if len(_ASSEMBLIES) >= MAX_CACHED_ASSEMBLIES:
                _ASSEMBLIES.pop(next(iter(_ASSEMBLIES)))  # the oldest
            _ASSEMBLIES[layout] = {k: getattr(self, k) for k in _SHARED}
        else:
            self.__dict__.update(shared)
        self._make_conic(solver)

    def _compile_assembly(self) -> None:
        """Build the casadi functions that assemble the QP from the parameter blocks and
        post-process its solution (a few hundred ms of symbolic work for a 6-frame window)."""
        L = self.layout
        n, nc, m, nb = L.n, L.nc, L.m, L.nb
        rows_f = L.rows_per_frame
        P = cs.SX.sym("P", L.size)
        flat = _unpack_sx(L, P)
        self._offsets = L.offsets()

        def F(c: int, t: int) -> cs.SX:  # 3×4, column-major from a row-major numpy block
            base = ((c * n) + t) * 12
            return cs.reshape(flat["F"][base:base + 12], 4, 3).T

        def R(t: int) -> cs.SX:
            return cs.reshape(flat["R"][9 * t:9 * t + 9], 3, 3).T

        def free(c: int, t: int) -> cs.SX:
            base = ((c * n) + t) * 4
            return flat["free"][base:base + 4]

        rho = REGULARISATION
        if L.zero_friction:
            p_static = rho * (np.eye(4) - np.full((4, 4), 0.25))
        else:
            p_static = rho * np.outer(NULL_VECTOR, NULL_VECTOR)
        H = cs.SX(L.nx, L.nx)
        A = cs.SX(L.na, L.nx)
        lba: list[Any] = []
        uba: list[Any] = []
        Bw = [[F(c, t) if c >= m else cs.mtimes(R(t), F(c, t)) for t in range(n)]
              for c in range(nc)]
        for t in range(n):
            for c in range(nc):
                i0 = t * nb + 4 * c
                Fct = F(c, t)
                D = cs.mtimes(Fct.T, Fct)
                st = flat["static"][c * n + t]
                reg = 2 * (st * p_static + (1 - st) * rho * cs.diag(1 - free(c, t)))
                H[i0:i0 + 4, i0:i0 + 4] = 2 * D * (2.0 if t + 1 < n else 1.0) + reg
                if t + 1 < n:
                    j0 = (t + 1) * nb + 4 * c
                    off = -2 * cs.mtimes(Fct.T, F(c, t + 1))
                    H[i0:i0 + 4, j0:j0 + 4] = off
                    H[j0:j0 + 4, i0:i0 + 4] = off.T
        g = cs.SX.zeros(L.nx)
        for c in range(nc):
            fp = flat["f_prev"][3 * c:3 * c + 3]
            g[4 * c:4 * c + 4] = -2 * cs.mtimes(F(c, 0).T, fp)
        for t in range(n):
            r0 = t * rows_f
            Rt = R(t)
            T = cs.reshape(flat["T"][36 * t:36 * t + 36], 6, 6).T if L.transform else None
            for c in range(nc):
                p = flat["p"][3 * c:3 * c + 3]
                G = cs.vertcat(cs.SX.eye(3), _skew_sx(cs.mtimes(Rt, p)))
                block = cs.mtimes(G, Bw[c][t])
                A[r0:r0 + 6, t * nb + 4 * c:t * nb + 4 * c + 4] = (
                    block if T is None else cs.mtimes(T, block))
            b = flat["b"][6 * t:6 * t + 6]
            if T is None:
                lba.append(b)
                uba.append(b)
            else:
                Tb = cs.mtimes(T, b)
                relax = flat["relax"][6 * t:6 * t + 6]
                inf = cs.inf * cs.DM.ones(6)
                lba.append(cs.if_else(relax > 0.5, -inf, Tb))
                uba.append(cs.if_else(relax > 0.5, inf, Tb))
            r = r0 + 6
            if L.spring:
                ax = flat["axis"][3 * t:3 * t + 3]
                for c in range(nc):
                    A[r, t * nb + 4 * c:t * nb + 4 * c + 4] = (
                        flat["side"][c] * cs.mtimes(ax.T, Bw[c][t]))
                lba.append(flat["spring_rhs"][t])
                uba.append(flat["spring_rhs"][t])
                r += 1
            for c in range(m):
                A[r + c, t * nb + 4 * c:t * nb + 4 * c + 4] = cs.DM.ones(1, 4)
                # fmin only on an active contact (free λ_0; an inactive one has all λ fixed at 0)
                lba.append(cs.if_else(flat["fmin"][0] > 0,
                                      flat["fmin"][0] * free(c, t)[0], -cs.inf))
                uba.append(flat["fmax"][0])
            r += m
            nj = L.torque
            if nj:
                for c in range(m):
                    JT = cs.reshape(flat["JT"][3 * nj * c:3 * nj * (c + 1)], 3, nj).T
                    A[r:r + nj, t * nb + 4 * c:t * nb + 4 * c + 4] = cs.mtimes(JT, Bw[c][t])
                lba.append(flat["tq_lo"])
                uba.append(flat["tq_hi"])
        ubx = cs.if_else(flat["free"] > 0.5, cs.inf, 0.0)
        # free is ordered (c, t, j); x is ordered (t, c, j).
        perm = [((c * n) + t) * 4 + j for t in range(n) for c in range(nc) for j in range(4)]
        ubx = ubx[perm]
        self.h_sp = self._h_pattern()
        self.a_sp = self._a_pattern()
        self.assemble = cs.Function(
            "assemble", [P],
            [cs.project(H, self.h_sp), g, cs.project(A, self.a_sp), cs.vertcat(*lba),
             cs.vertcat(*uba), cs.DM.zeros(L.nx), ubx,
             flat["x0"], flat["lam_x0"], flat["lam_a0"]],
        )
        # Post-processing: clipped λ (c, t, j), forces in the fixed and world frames (c, t, 3),
        # world bases (c, t, 3, 4) row-major, Newton–Euler and spring residuals, Eq. 3's value.
        x = cs.SX.sym("x", L.nx)
        lam = [[cs.fmax(x[t * nb + 4 * c:t * nb + 4 * c + 4], 0.0) for t in range(n)]
               for c in range(nc)]
        f_fix = [[cs.mtimes(F(c, t), lam[c][t]) for t in range(n)] for c in range(nc)]
        f_w = [[f_fix[c][t] if c >= m else cs.mtimes(R(t), f_fix[c][t]) for t in range(n)]
               for c in range(nc)]
        res: list[Any] = []
        sres: list[Any] = []
        for t in range(n):
            total: Any = cs.SX.zeros(6)
            axial: Any = 0
            for c in range(nc):
                p = flat["p"][3 * c:3 * c + 3]
                arm = cs.mtimes(R(t), p)
                total += cs.vertcat(f_w[c][t], cs.cross(arm, f_w[c][t]))
                if L.spring:
                    axial += flat["side"][c] * cs.dot(flat["axis"][3 * t:3 * t + 3], f_w[c][t])
            res.append(cs.mmax(cs.fabs(total - flat["b"][6 * t:6 * t + 6])))
            sres.append(cs.fabs(axial - flat["spring_rhs"][t]) if L.spring else cs.SX(0))
        normal: list[Any] = []
        ratio: list[Any] = []
        for c in range(nc):
            fr = cs.reshape(flat["frames"][9 * c:9 * c + 9], 3, 3).T  # rows push, t1, t2
            mu_c = flat["mu"][c]
            for t in range(n):
                coords = cs.mtimes(fr, f_fix[c][t])
                st = flat["static"][c * n + t]
                on = free(c, t)[0]
                N = coords[0]
                tang = cs.fabs(coords[1]) + cs.fabs(coords[2])
                use = cs.if_else(N * mu_c > 1e-12, tang / cs.fmax(N * mu_c, 1e-300),
                                 cs.if_else(tang > 1e-12, cs.inf, 0.0))
                normal.append(on * N)
                ratio.append(cs.if_else(on > 0.5, cs.if_else(st > 0.5, use, 1.0), 0.0))
        objective: Any = 0
        for c in range(nc):
            prev = flat["f_prev"][3 * c:3 * c + 3]
            for t in range(n):
                objective += cs.sumsqr(f_fix[c][t] - prev)
                prev = f_fix[c][t]
        self.post = cs.Function(
            "post", [P, x],
            [cs.vertcat(*[lam[c][t] for c in range(nc) for t in range(n)]),
             cs.vertcat(*[f_fix[c][t] for c in range(nc) for t in range(n)]),
             cs.vertcat(*[f_w[c][t] for c in range(nc) for t in range(n)]),
             cs.vertcat(*[cs.reshape(Bw[c][t].T, 12, 1) for c in range(nc) for t in range(n)]),
             cs.vertcat(*res), cs.vertcat(*sres), objective, cs.vertcat(*normal),
             cs.vertcat(*ratio)],
        )
        # Warm-start shift tables: shifted[s] = previous[index[s]] (last frame repeated).
        self.shift_x = [np.concatenate([np.arange(min(t + s, n - 1) * nb,
                                                  min(t + s, n - 1) * nb + nb)
                                        for t in range(n)]) for s in range(n)]
        self.shift_a = [np.concatenate([np.arange(min(t + s, n - 1) * rows_f,
                                                  min(t + s, n - 1) * rows_f + rows_f)
                                        for t in range(n)]) for s in range(n)]
    def _make_conic(self, solver: str | None) -> None:
        L = self.layout
        m, n = L.m, L.n
        self.solver: cs.Function | None = None
        if solver is None:
            return
        opts: dict = {"error_on_fail": False}
        if solver == "qrqp":
            # A warm start needs a few active-set iterations, a cold one (measured) 15-25 for
            # 96 variables. Far more means an infeasible problem, on which qrqp would iterate
            # to its limit: stop early and let the fallback (DAQP, which detects infeasibility
            # quickly) and the LP tests decide.
            opts.update(print_iter=False, print_header=False, print_info=False,
                        constr_viol_tol=1e-12, dual_inf_tol=1e-10, max_iter=L.nx // 2 + 30)
        elif solver == "daqp":
            opts["daqp"] = {**DAQP_OPTIONS, "iter_limit": 3 * L.nx + 50}
        self.solver = cs.conic(f"force_qp_{m}_{L.e}_{n}", solver,
                               {"h": self.h_sp, "a": self.a_sp}, opts)
        self._bind_buffers()

    def _bind_buffers(self) -> None:
        """Zero-copy chain: P -> assemble -> conic -> numpy outputs, through FunctionBuffers
        (a numpy -> DM conversion costs more than the whole assembly)."""
        assert self.solver is not None
        self._P = np.zeros(self.assemble.nnz_in(0))
        self._asm_buf, self._asm_run = self.assemble.buffer()
        _bind(self._asm_buf.set_arg, 0, self._P)
        self._mid = [np.zeros(self.assemble.nnz_out(i)) for i in range(self.assemble.n_out())]
        for i, arr in enumerate(self._mid):
            _bind(self._asm_buf.set_res, i, arr)
        self._qp_buf, self._qp_run = self.solver.buffer()
        names = ["h", "g", "a", "lba", "uba", "lbx", "ubx", "x0", "lam_x0", "lam_a0"]
        for name, arr in zip(names, self._mid, strict=True):
            i = self.solver.index_in(name)
            if self.solver.nnz_in(i) != arr.size:
                raise RuntimeError(f"force QP: input {name} has {self.solver.nnz_in(i)} "
                                   f"nonzeros but the assembly gives {arr.size}")
            _bind(self._qp_buf.set_arg, i, arr)
        self._res = {name: np.zeros(self.solver.nnz_out(i))
                     for i, name in enumerate(self.solver.name_out())}
        for i, name in enumerate(self.solver.name_out()):
            _bind(self._qp_buf.set_res, i, self._res[name])
        self._post_buf, self._post_run = self.post.buffer()
        _bind(self._post_buf.set_arg, 0, self._P)
        _bind(self._post_buf.set_arg, 1, self._res["x"])
        self._post = [np.zeros(self.post.nnz_out(i)) for i in range(self.post.n_out())]
        for i, arr in enumerate(self._post):
            _bind(self._post_buf.set_res, i, arr)

    def _h_pattern(self) -> cs.Sparsity:
        L = self.layout
        mask = np.zeros((L.nx, L.nx), dtype=bool)
        for t in range(L.n):
            for c in range(L.nc):
                i0 = t * L.nb + 4 * c
                mask[i0:i0 + 4, i0:i0 + 4] = True
                if t + 1 < L.n:
                    j0 = (t + 1) * L.nb + 4 * c
                    mask[i0:i0 + 4, j0:j0 + 4] = True
                    mask[j0:j0 + 4, i0:i0 + 4] = True
        return pattern(mask)

    def _a_pattern(self) -> cs.Sparsity:
        L = self.layout
        mask = np.zeros((L.na, L.nx), dtype=bool)
        for t in range(L.n):
            r0 = t * L.rows_per_frame
            mask[r0:r0 + 6 + int(L.spring), t * L.nb:(t + 1) * L.nb] = True
            for c in range(L.m):
                c0 = t * L.nb + 4 * c
                mask[r0 + 6 + int(L.spring) + c, c0:c0 + 4] = True
            r1 = r0 + 6 + int(L.spring) + L.m
            mask[r1:r1 + L.torque, t * L.nb:t * L.nb + 4 * L.m] = True
        return pattern(mask)

    def solve(self, blocks: dict[str, Vec]) -> QPResult:
        """Solve for the named parameter blocks (see `Layout`)."""
        if self.solver is None:
            raise RuntimeError("this WindowQP was compiled without a solver")
        P = self._P
        for name, sl in self._offsets.items():
            v = blocks.get(name)
            P[sl] = 0.0 if v is None else np.ravel(v)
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

    def matrices(self, blocks: dict[str, Any]) -> dict[str, Vec]:
        """The assembled problem as dense numpy arrays (for tests and the LP)."""
        names = ["H", "g", "A", "lba", "uba", "lbx", "ubx"]
        out = self.assemble.call([cs.DM(self.layout.pack(blocks))])
        return {k: np.asarray(cs.densify(v)).squeeze() if k not in ("H", "A")
                else np.asarray(cs.densify(v)) for k, v in zip(names, out[:7], strict=True)}


class FrameLP:
    """Elastic LP of one frame: min w·(s⁺ + s⁻) s.t. A λ + s⁺ - s⁻ = b, grip rows, bounds.

    Its optimum is 0 exactly when the frame is feasible; otherwise s⁺ - s⁻ is the wrench the
    contacts cannot supply (w weighs torque slack as a force at a length L: w = (1, 1, 1, 1/L,
    1/L, 1/L[, 1])). Built on the one-frame assembly `asm` (a WindowQP with n = 1), and solved
    through the same zero-copy buffers.
    """

    def __init__(self, asm: WindowQP, solver: str = "highs"):
        layout = asm.layout
        if layout.n != 1:
            raise ValueError(f"FrameLP needs a one-frame layout, found n = {layout.n}")
        self.layout = layout
        self.asm = asm
        self.r_eq = r_eq = 6 + int(layout.spring)
        nb, m = layout.nb, layout.m
        self.nv = nv = nb + 2 * r_eq
        nj = layout.torque
        mask = np.zeros((r_eq + m + nj, nv), dtype=bool)
        mask[:r_eq, :nb] = True
        mask[:r_eq, nb:] = np.hstack([np.eye(r_eq, dtype=bool)] * 2)
        for c in range(m):
            mask[r_eq + c, 4 * c:4 * c + 4] = True
        mask[r_eq + m:, :4 * m] = True
        self.sp = pattern(mask)
        P = cs.SX.sym("P", layout.size)
        length = cs.SX.sym("length")
        _, _, A, lba, uba, lbx, ubx, *_ = asm.assemble(P)
        eye = cs.SX.eye(r_eq)
        slack = cs.vertcat(eye, cs.SX(m + nj, r_eq))
        L = cs.project(cs.horzcat(A, slack, -slack), self.sp)
        w = cs.vertcat(1, 1, 1, 1 / length, 1 / length, 1 / length, *([1] if layout.spring else []))
        cost = cs.vertcat(cs.SX.zeros(nb), w, w)
        self.assemble = cs.Function(
            "lp_assemble", [P, length],
            [L, cost, lba, uba, cs.vertcat(lbx, cs.SX.zeros(2 * r_eq)),
             cs.vertcat(ubx, cs.inf * cs.DM.ones(2 * r_eq))])
        opts: dict = {"error_on_fail": False}
        if solver == "highs":
            opts["highs"] = {"output_flag": False, "presolve": "off", "solver": "simplex"}
        self.solver = cs.conic(f"force_lp_{m}_{layout.e}", solver,
                               {"a": self.sp, "h": cs.Sparsity(nv, nv)}, opts)
        # zero-copy chain: P, length -> lp_assemble -> conic -> x
        self._P = np.zeros(layout.size)
        self._length = np.zeros(1)
        self._asm_buf, self._asm_run = self.assemble.buffer()
        _bind(self._asm_buf.set_arg, 0, self._P)
        _bind(self._asm_buf.set_arg, 1, self._length)
        self._mid = [np.zeros(self.assemble.nnz_out(i)) for i in range(self.assemble.n_out())]
        for i, arr in enumerate(self._mid):
            _bind(self._asm_buf.set_res, i, arr)
        self._lp_buf, self._lp_run = self.solver.buffer()
        for name, arr in zip(["a", "g", "lba", "uba", "lbx", "ubx"], self._mid, strict=True):
            i = self.solver.index_in(name)
            if self.solver.nnz_in(i) != arr.size:
                raise RuntimeError(f"force LP: input {name} has {self.solver.nnz_in(i)} "
                                   f"nonzeros but the assembly gives {arr.size}")
            _bind(self._lp_buf.set_arg, i, arr)
        self._x = np.zeros(nv)
        _bind(self._lp_buf.set_res, self.solver.index_out("x"), self._x)
        self._cost = np.zeros(1)
        _bind(self._lp_buf.set_res, self.solver.index_out("cost"), self._cost)

    def solve(self, blocks: dict[str, Vec], length_m: float) -> tuple[bool, float, Vec, Vec]:
        """(success, optimum, unbalanced wrench, λ (nb,)) for one frame's parameter blocks."""
        self.layout.pack(blocks, self._P)
        self._length[0] = length_m
        self._asm_run()
        self._lp_run()
        ok = bool(self._lp_buf.stats().get("success", False))
        nb, r_eq = self.layout.nb, self.r_eq
        x = self._x
        return ok, float(self._cost[0]), x[nb:nb + r_eq] - x[nb + r_eq:], x[:nb].copy()
