"""The force stage's batched numbers against their per-contact originals (independent code
paths: `static_basis` / `friction_ratio` one contact at a time)."""

from __future__ import annotations

import numpy as np
import pytest

from dexbot.errors import PlanningError
from dexbot.planner.friction import (
    friction_ratio,
    pyramid_ratios,
    static_bases,
    static_basis,
)


def _pushes(rng: np.random.Generator, k: int) -> np.ndarray:
    """Random pushes, some (nearly) along ±z and ±x, where default_tangent falls back."""
    P = rng.normal(size=(k, 3)) * rng.uniform(0.01, 3.0, size=(k, 1))
    P[::5] = [0.0, 0.0, 1.0]
    P[1::7] = [0.0, 0.01, -2.0]
    P[2::9] = [3.0, 1e-3, 1e-3]
    return P


def test_static_bases_match_static_basis_per_contact() -> None:
    rng = np.random.default_rng(3)
    P = _pushes(rng, 200)
    mu = rng.uniform(0.0, 1.5, size=200)
    T = rng.normal(size=(200, 3))
    T[::3] = np.nan  # no reference: default_tangent
    T[1::11] = [1.0, 0.0, 0.0]
    B = static_bases(P, mu, T)
    for i in range(200):
        ref = None if np.isnan(T[i]).any() else T[i]
        if ref is not None and np.linalg.norm(np.cross(P[i], ref)) < 1e-3 * np.linalg.norm(
                P[i]) * np.linalg.norm(ref):
            continue
        # the same operations on the same floats: bit-equal
        np.testing.assert_allclose(B[i], static_basis(P[i], float(mu[i]), ref),
                                   rtol=0, atol=0)
    B_none = static_bases(P, 0.4)
    for i in range(0, 200, 13):
        np.testing.assert_allclose(B_none[i], static_basis(P[i], 0.4), rtol=0, atol=0)


def test_static_bases_reject_what_static_basis_rejects() -> None:
    with pytest.raises(PlanningError, match="push"):
        static_bases(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]), 0.5)
    with pytest.raises(PlanningError, match="parallel"):
        static_bases(np.array([[0.0, 0.0, 1.0]]), 0.5, np.array([[0.0, 0.0, 2.0]]))
    with pytest.raises(ValueError, match="μ"):
        static_bases(np.array([[0.0, 0.0, 1.0]]), -0.1)


def test_pyramid_ratios_match_friction_ratio_of_the_force() -> None:
    rng = np.random.default_rng(5)
    k = 300
    P = _pushes(rng, k)
    mu = rng.uniform(0.05, 1.5, size=k)
    mu[::17] = 0.0
    T = rng.normal(size=(k, 3))
    lam = rng.exponential(size=(k, 4)) * (rng.uniform(size=(k, 4)) < 0.7)
    lam[::10] = 0.0  # no force at all
    lam[3::19] = [1e-14, 0.0, 0.0, 0.0]  # below the push threshold
    B = static_bases(P, mu, T)
    got = pyramid_ratios(lam, mu)
    for i in range(k):
        want = friction_ratio(B[i] @ lam[i], P[i], float(mu[i]), T[i])
        if np.isfinite(want):
            assert got[i] == pytest.approx(want, rel=1e-12, abs=1e-12), i
        else:
            assert got[i] == want, i
    # one pyramid's λ over several frames broadcast against one μ
    assert pyramid_ratios(np.array([[[1.0, 0.0, 0.0, 0.0]], [[1.0, 1.0, 1.0, 1.0]]]), 0.5
                          ).tolist() == [[1.0], [0.0]]
