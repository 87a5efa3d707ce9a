"""The joint window's DAQP call in its least-distance form (`joint_window._solve_ldp`: H
factorised by LAPACK, the working set started from a primal point) against DAQP's own dense
factorisation, on random feasible windows shaped like bottle_twist's reduced QP (λ ≥ 0,
equality rows, two-sided rows)."""

from __future__ import annotations

import numpy as np
import pytest

from dexbot.planner.forces import joint_window
from dexbot.planner.forces.window_qp import DAQP_EQUALITY, DAQP_INF, DAQP_OPTIONS


def _window(rng: np.random.Generator, nx: int = 48, n_eq: int = 14, n_in: int = 16,
            fixed: int = 0) -> dict[str, np.ndarray]:
    """A strictly convex QP min ½xᵀHx + gᵀx, 0 ≤ x (the first `fixed` at 0 ≤ x ≤ 0), n_eq
    equality rows and n_in two-sided rows, feasible at a random x ≥ 0 by construction; H
    with eigenvalues from 1e-5 to 10 (the regularisers' spread)."""
    Q, _ = np.linalg.qr(rng.normal(size=(nx, nx)))
    H = Q @ np.diag(np.geomspace(1e-5, 10.0, nx)) @ Q.T
    H = 0.5 * (H + H.T)
    A = rng.normal(size=(n_eq + n_in, nx))
    x_feasible = rng.exponential(size=nx) * (rng.uniform(size=nx) < 0.7)
    x_feasible[:fixed] = 0.0
    r = A @ x_feasible
    lba = np.concatenate([r[:n_eq], r[n_eq:] - rng.uniform(0.0, 0.5, n_in)])
    uba = np.concatenate([r[:n_eq], r[n_eq:] + rng.uniform(0.0, 0.5, n_in)])
    ubx = np.full(nx, np.inf)
    ubx[:fixed] = 0.0
    return {"h": H, "g": rng.normal(size=nx) * 3.0, "a": A, "lba": lba, "uba": uba,
            "lbx": np.zeros(nx), "ubx": ubx}


def _dense(M: dict[str, np.ndarray]) -> np.ndarray:
    """DAQP's own dense path, cold (the reference)."""
    import daqp

    keep = np.flatnonzero((M["lbx"] != 0.0) | (M["ubx"] != 0.0))
    bu = np.minimum(np.concatenate([M["ubx"][keep], M["uba"]]), DAQP_INF)
    bl = np.maximum(np.concatenate([M["lbx"][keep], M["lba"]]), -DAQP_INF)
    sense = np.where(bu == bl, DAQP_EQUALITY, 0).astype(np.intc)
    y, _, flag, _ = daqp.solve(np.ascontiguousarray(M["h"][np.ix_(keep, keep)]),
                               M["g"][keep].copy(), np.ascontiguousarray(M["a"][:, keep]),
                               bu, bl, sense, **DAQP_OPTIONS)
    assert flag == 1
    x = np.zeros(M["g"].size)
    x[keep] = y
    return x


@pytest.mark.parametrize("seed", range(8))
def test_least_distance_form_is_daqps_dense_optimum(seed):
    rng = np.random.default_rng(seed)
    M = _window(rng, fixed=4 * (seed % 2))
    want = _dense(M)
    assert np.any(want[4:] == 0.0)  # bounds active: the working set matters
    seen = set()
    # cold, warm from the optimum, from a nearby point, from an unrelated point (the
    # previous window's solution moved on: not this window's active set)
    for start in (None, want, want + 1e-3 * rng.normal(size=want.size),
                  _dense(_window(np.random.default_rng(seed + 100), fixed=4 * (seed % 2)))):
        got, ok, status = joint_window._solve_daqp(M, start)
        assert ok, status
        seen.add(status)
        scale = 1.0 + np.max(np.abs(want))
        assert np.max(np.abs(got - want)) <= 1e-8 * scale
        assert np.min(got) >= -1e-12  # λ ≥ 0
        eq = M["lba"] == M["uba"]
        assert np.max(np.abs(M["a"][eq] @ got - M["lba"][eq])) <= 1e-9 * scale
    assert seen == {"daqp exit flag 1 (least-distance form)"}


def test_an_indefinite_hessian_falls_back_to_the_dense_form(monkeypatch):
    """H that LAPACK cannot factorise: `_solve_ldp` declines and DAQP's dense path (with its
    own regularisation settings) decides; a failed least-distance solve likewise."""
    rng = np.random.default_rng(3)
    M = _window(rng)
    want = _dense(M)
    assert joint_window._solve_ldp(-M["h"], M["g"], M["a"], np.ones(1), np.ones(1),
                                   np.zeros(1, dtype=np.intc), None) is None
    monkeypatch.setattr(joint_window, "_solve_ldp", lambda *a: None)
    got, ok, status = joint_window._solve_daqp(M, want)
    assert ok and status == "daqp exit flag 1"
    assert np.max(np.abs(got - want)) <= 1e-8 * (1.0 + np.max(np.abs(want)))


def _block_tridiagonal(rng: np.random.Generator, b: int = 8, n: int = 5) -> np.ndarray:
    """BᵀB + εI with B upper block bidiagonal: a definite block-tridiagonal H."""
    B = np.zeros((n * b, n * b))
    for t in range(n):
        B[t * b:(t + 1) * b, t * b:(t + 1) * b] = rng.normal(size=(b, b))
        if t + 1 < n:
            B[t * b:(t + 1) * b, (t + 1) * b:(t + 2) * b] = rng.normal(size=(b, b))
    return B.T @ B + 1e-3 * np.eye(n * b)


def test_block_factor_is_the_dense_inverse_factor():
    from scipy.linalg.lapack import dpotrf, dtrtri

    rng = np.random.default_rng(7)
    H = _block_tridiagonal(rng)
    X = joint_window._block_tridiagonal_inverse_factor(H, 8)
    assert X is not None
    assert np.array_equal(X, np.triu(X))
    np.testing.assert_allclose(X.T @ H @ X, np.eye(40), rtol=0, atol=1e-9)
    dense = np.triu(dtrtri(dpotrf(H, lower=0, clean=1)[0], lower=0)[0])
    np.testing.assert_allclose(X, dense, rtol=0, atol=1e-9 * np.abs(dense).max())
    coupled = H.copy()
    coupled[0, -1] = coupled[-1, 0] = 1e-6  # frames 0 and 4 coupled: not block tridiagonal
    assert joint_window._block_tridiagonal_inverse_factor(coupled, 8) is None
    assert joint_window._block_tridiagonal_inverse_factor(-H, 8) is None  # not definite
    assert joint_window._block_tridiagonal_inverse_factor(H, 7) is None  # no such blocks


def test_block_tridiagonal_window_solves_as_the_dense_one(monkeypatch):
    rng = np.random.default_rng(9)
    M = _window(rng, nx=40)
    M["h"] = _block_tridiagonal(rng)
    want = _dense(M)
    factor = joint_window._block_tridiagonal_inverse_factor
    used = []
    monkeypatch.setattr(joint_window, "_block_tridiagonal_inverse_factor",
                        lambda H, b, **kw: used.append(b) or factor(H, b, **kw))
    for start in (None, want):
        got, ok, status = joint_window._solve_daqp(M, start, block=8)
        assert ok, status
        assert np.max(np.abs(got - want)) <= 1e-8 * (1.0 + np.max(np.abs(want)))
    assert used == [8, 8]


def test_frame_block_rows_solve_as_the_dense_window():
    """Rows block diagonal by frame (`frame_rows`: AR⁻¹ taken block by block, the band check
    skipped), then rows over every frame: the same optimum as DAQP's dense path."""
    rng = np.random.default_rng(11)
    b, n, ro = 8, 5, 3
    M = _window(rng, nx=n * b, n_eq=n * 2, n_in=n + 4)
    A = M["a"]
    frame = np.repeat(np.arange(n), ro)  # frame of each of the first n·ro rows
    A[:n * ro] *= (np.arange(n * b)[None, :] // b == frame[:, None])
    x_feasible = np.abs(rng.normal(size=n * b))
    r = A @ x_feasible
    M["lba"], M["uba"] = r - rng.uniform(0.0, 0.3, r.size), r + rng.uniform(0.0, 0.3, r.size)
    M["lba"][::4] = M["uba"][::4] = r[::4]  # some equality rows among the blocks
    M["h"] = _block_tridiagonal(rng, b, n)
    want = _dense(M)
    for start in (None, want):
        got, ok, status = joint_window._solve_daqp(M, start, block=b, frame_rows=ro)
        assert ok and status == "daqp exit flag 1 (least-distance form)"
        assert np.max(np.abs(got - want)) <= 1e-8 * (1.0 + np.max(np.abs(want)))
        plain, *_ = joint_window._solve_daqp(M, start, block=b)
        assert np.max(np.abs(got - plain)) <= 1e-12 * (1.0 + np.max(np.abs(want)))
