"""The compiled assembly of Eq. 4: casadi functions that build the window QP's matrices from the
parameter vector (`Layout`), and post-process a solution into forces and residuals.

The objective is Eq. 3 plus the null-space regulariser ρ(νᵀλ)² per static block (ρ‖λ_j‖² on
entries fixed at 0; the whole block when μ = 0); the rows are Newton–Euler (Eq. 1, optionally
transformed), the spring's half-body equation, the grip rows and the linearised torque caps.
One assembly per layout is kept per process (`assembly`) and shared by every solver of it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import casadi as cs
import numpy as np

from dexbot.planner.forces.layout import Layout, pattern

NULL_VECTOR = np.array([1.0, 1.0, -1.0, -1.0]) / 2.0
"""Null vector of every static pyramid basis [n+μt1, n-μt1, n+μt2, n-μt2]."""

REGULARISATION = 1e-6
"""ρ: weight of the null-space regulariser, relative to Eq. 3's O(1) Hessian [N²/N²]."""

MAX_CACHED_ASSEMBLIES = 64
"""Layouts whose assembly is kept in memory (a few MB each at most)."""


@dataclass(frozen=True, eq=False)
class Assembly:
    """The casadi functions and index tables of one layout (never written after they are made).

    Attributes:
        layout: the problem size.
        offsets: slice of each parameter block.
        h_sp, a_sp: sparsity of the Hessian and of the constraint matrix.
        assemble: P -> (H, g, A, lba, uba, lbx, ubx, x0, lam_x0, lam_a0).
        post: (P, x) -> (λ clipped, f fixed frame, f world, B world, Newton–Euler residual,
            spring residual, Eq. 3's value, normal forces, friction ratios).
        shift_x, shift_a: warm-start shift tables, shifted[s] = previous[index[s]] (the last
            frame repeated).
    """

    layout: Layout
    offsets: dict[str, slice]
    h_sp: cs.Sparsity
    a_sp: cs.Sparsity
    assemble: cs.Function
    post: cs.Function
    shift_x: list[np.ndarray]
    shift_a: list[np.ndarray]

    @functools.cached_property
    def h_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, columns) of the Hessian's structural nonzeros, in the order of its values."""
        rows, cols = self.h_sp.get_triplet()
        return np.asarray(rows), np.asarray(cols)

    @functools.cached_property
    def a_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, columns) of the constraint matrix's structural nonzeros, in value order."""
        rows, cols = self.a_sp.get_triplet()
        return np.asarray(rows), np.asarray(cols)


_ASSEMBLIES: dict[Layout, Assembly] = {}


def assembly(layout: Layout) -> Assembly:
    """The assembly of `layout`, compiled on first use in the process (a few hundred ms of
    symbolic work for a 6-frame window) and kept (`MAX_CACHED_ASSEMBLIES`, oldest dropped)."""
    hit = _ASSEMBLIES.get(layout)
    if hit is None:
        hit = _compile(layout)
        if len(_ASSEMBLIES) >= MAX_CACHED_ASSEMBLIES:
            _ASSEMBLIES.pop(next(iter(_ASSEMBLIES)))
        _ASSEMBLIES[layout] = hit
    return hit


class _Blocks:
    """Symbolic views of the parameter vector's blocks."""

    def __init__(self, L: Layout, P: cs.SX):
        self.L = L
        self.flat = {name: P[sl.start:sl.stop] for name, sl in L.offsets().items()}

    def F(self, c: int, t: int) -> cs.SX:  # 3×4, column-major from a row-major numpy block
        base = ((c * self.L.n) + t) * 12
        return cs.reshape(self.flat["F"][base:base + 12], 4, 3).T

    def R(self, t: int) -> cs.SX:
        return cs.reshape(self.flat["R"][9 * t:9 * t + 9], 3, 3).T

    def free(self, c: int, t: int) -> cs.SX:
        base = ((c * self.L.n) + t) * 4
        return self.flat["free"][base:base + 4]


def _objective(L: Layout, B: _Blocks) -> tuple[cs.SX, cs.SX]:
    """(H, g) of Eq. 3 (with f_prev anchoring frame k) plus the regulariser."""
    n, nc, nb = L.n, L.nc, L.nb
    rho = REGULARISATION
    if L.zero_friction:
        p_static = rho * (np.eye(4) - np.full((4, 4), 0.25))
    else:
        p_static = rho * np.outer(NULL_VECTOR, NULL_VECTOR)
    H = cs.SX(L.nx, L.nx)
    for t in range(n):
        for c in range(nc):
            i0 = t * nb + 4 * c
            Fct = B.F(c, t)
            D = cs.mtimes(Fct.T, Fct)
            st = B.flat["static"][c * n + t]
            reg = 2 * (st * p_static + (1 - st) * rho * cs.diag(1 - B.free(c, t)))
            H[i0:i0 + 4, i0:i0 + 4] = 2 * D * (2.0 if t + 1 < n else 1.0) + reg
            if t + 1 < n:
                j0 = (t + 1) * nb + 4 * c
                off = -2 * cs.mtimes(Fct.T, B.F(c, t + 1))
                H[i0:i0 + 4, j0:j0 + 4] = off
                H[j0:j0 + 4, i0:i0 + 4] = off.T
    g = cs.SX.zeros(L.nx)
    for c in range(nc):
        fp = B.flat["f_prev"][3 * c:3 * c + 3]
        g[4 * c:4 * c + 4] = -2 * cs.mtimes(B.F(c, 0).T, fp)
    return H, g


def _rows(L: Layout, B: _Blocks, Bw: list[list[cs.SX]]) -> tuple[cs.SX, list[Any], list[Any]]:
    """(A, lba, uba): per frame Newton–Euler (Eq. 1), spring, grip and torque-cap rows."""
    n, nc, m, nb = L.n, L.nc, L.m, L.nb
    flat = B.flat
    A = cs.SX(L.na, L.nx)
    lba: list[Any] = []
    uba: list[Any] = []
    for t in range(n):
        r0 = t * L.rows_per_frame
        Rt = B.R(t)
        T = cs.reshape(flat["T"][36 * t:36 * t + 36], 6, 6).T if L.transform else None
        for c in range(nc):
            p = flat["p"][3 * c:3 * c + 3]
            G = cs.vertcat(cs.SX.eye(3), cs.skew(cs.mtimes(Rt, p)))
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
                                  flat["fmin"][0] * B.free(c, t)[0], -cs.inf))
            uba.append(flat["fmax"][0])
        r += m
        nj = L.torque
        if nj:
            for c in range(m):
                JT = cs.reshape(flat["JT"][3 * nj * c:3 * nj * (c + 1)], 3, nj).T
                A[r:r + nj, t * nb + 4 * c:t * nb + 4 * c + 4] = cs.mtimes(JT, Bw[c][t])
            lba.append(flat["tq_lo"])
            uba.append(flat["tq_hi"])
    return A, lba, uba


def _post(L: Layout, B: _Blocks, P: cs.SX, Bw: list[list[cs.SX]]) -> cs.Function:
    """Clipped λ (c, t, j), forces in the fixed and world frames (c, t, 3), world bases
    (c, t, 3, 4) row-major, Newton–Euler and spring residuals, Eq. 3's value, normal forces
    and friction ratios."""
    n, nc, m, nb = L.n, L.nc, L.m, L.nb
    flat = B.flat
    x = cs.SX.sym("x", L.nx)
    lam = [[cs.fmax(x[t * nb + 4 * c:t * nb + 4 * c + 4], 0.0) for t in range(n)]
           for c in range(nc)]
    f_fix = [[cs.mtimes(B.F(c, t), lam[c][t]) for t in range(n)] for c in range(nc)]
    f_w = [[f_fix[c][t] if c >= m else cs.mtimes(B.R(t), f_fix[c][t]) for t in range(n)]
           for c in range(nc)]
    res: list[Any] = []
    sres: list[Any] = []
    for t in range(n):
        total: Any = cs.SX.zeros(6)
        axial: Any = 0
        for c in range(nc):
            p = flat["p"][3 * c:3 * c + 3]
            arm = cs.mtimes(B.R(t), p)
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
            on = B.free(c, t)[0]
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
    return cs.Function(
        "post", [P, x],
        [cs.vertcat(*[lam[c][t] for c in range(nc) for t in range(n)]),
         cs.vertcat(*[f_fix[c][t] for c in range(nc) for t in range(n)]),
         cs.vertcat(*[f_w[c][t] for c in range(nc) for t in range(n)]),
         cs.vertcat(*[cs.reshape(Bw[c][t].T, 12, 1) for c in range(nc) for t in range(n)]),
         cs.vertcat(*res), cs.vertcat(*sres), objective, cs.vertcat(*normal),
         cs.vertcat(*ratio)],
    )


def _h_pattern(L: Layout) -> cs.Sparsity:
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


def _a_pattern(L: Layout) -> cs.Sparsity:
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


def _compile(L: Layout) -> Assembly:
    n, nc, m, nb = L.n, L.nc, L.m, L.nb
    P = cs.SX.sym("P", L.size)
    B = _Blocks(L, P)
    H, g = _objective(L, B)
    Bw = [[B.F(c, t) if c >= m else cs.mtimes(B.R(t), B.F(c, t)) for t in range(n)]
          for c in range(nc)]
    A, lba, uba = _rows(L, B, Bw)
    ubx = cs.if_else(B.flat["free"] > 0.5, cs.inf, 0.0)
    # free is ordered (c, t, j); x is ordered (t, c, j).
    perm = [((c * n) + t) * 4 + j for t in range(n) for c in range(nc) for j in range(4)]
    ubx = ubx[perm]
    h_sp, a_sp = _h_pattern(L), _a_pattern(L)
    assemble = cs.Function(
        "assemble", [P],
        [cs.project(H, h_sp), g, cs.project(A, a_sp), cs.vertcat(*lba), cs.vertcat(*uba),
         cs.DM.zeros(L.nx), ubx, B.flat["x0"], B.flat["lam_x0"], B.flat["lam_a0"]],
    )
    rows_f = L.rows_per_frame
    shift_x = [np.concatenate([np.arange(min(t + s, n - 1) * nb, min(t + s, n - 1) * nb + nb)
                               for t in range(n)]) for s in range(n)]
    shift_a = [np.concatenate([np.arange(min(t + s, n - 1) * rows_f,
                                         min(t + s, n - 1) * rows_f + rows_f)
                               for t in range(n)]) for s in range(n)]
    return Assembly(L, L.offsets(), h_sp, a_sp, assemble, _post(L, B, P, Bw), shift_x, shift_a)
