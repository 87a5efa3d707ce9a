"""The joint window's per-joint blocks built by components (`joint_window._joint_maps`,
`_joint_map_inverse`) against their definitions: the map [I 0; [x_J − c_o]× Q] of each joint's
variables in an object's Newton–Euler rows, built here with `newton_euler.skew`, and C⁻¹ against
LAPACK's inverse."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation
from test_forces_joint import _problem, _task

from dexbot.planner.forces import joint_window
from dexbot.planner.newton_euler import skew


def test_joint_maps_are_the_wrench_maps_at_the_joint_point():
    P, *_ = _problem(_task(), 20)
    axes = joint_window._joint_axes(P)
    child, parent = joint_window._joint_maps(P, axes)
    jt = P.joints[0]
    x = P.c[jt.parent] + np.einsum("tij,j->ti", P.R[jt.parent], jt.point_m)
    for out, o, sign in ((child, jt.child, 1.0), (parent, jt.parent, -1.0)):
        want = np.zeros((P.n, 6, 6))
        want[:, :3, :3] = np.eye(3)
        want[:, 3:, :3] = skew(x - P.c[o])
        want[:, 3:, 3:] = axes[0]
        np.testing.assert_allclose(out[0], sign * want, rtol=0, atol=1e-15)
        # a wrench (f, τ-components) at the joint point gives (f, τ + (x − c) × f) about c_o
        w = np.array([0.3, -1.2, 0.7, 0.01, -0.02, 0.005])
        f, tau = w[:3], axes[0] @ w[3:]
        np.testing.assert_allclose(out[0] @ w, sign * np.concatenate(
            [np.broadcast_to(f, (P.n, 3)), tau + np.cross(x - P.c[o], f)], axis=1),
            rtol=0, atol=1e-14)


def _block(rng: np.random.Generator, n: int) -> np.ndarray:
    C = np.zeros((n, 6, 6))
    C[:, :3, :3] = np.eye(3)
    C[:, 3:, :3] = skew(rng.normal(scale=0.1, size=(n, 3)))
    C[:, 3:, 3:] = Rotation.random(n, random_state=rng).as_matrix()
    return C


def test_unchained_joint_maps_invert_by_blocks():
    rng = np.random.default_rng(5)
    n = 6
    C = np.zeros((n, 12, 12))
    C[:, :6, :6], C[:, 6:, 6:] = _block(rng, n), _block(rng, n)
    Ci = joint_window._joint_map_inverse(C, chained=False)
    np.testing.assert_allclose(Ci @ C, np.broadcast_to(np.eye(12), C.shape), rtol=0, atol=1e-14)
    np.testing.assert_allclose(Ci, np.linalg.inv(C), rtol=0, atol=1e-14)
    C[:, :6, 6:] = rng.normal(size=(n, 6, 6))  # a chain: joint 2's parent is joint 1's child
    np.testing.assert_allclose(joint_window._joint_map_inverse(C, chained=True) @ C,
                               np.broadcast_to(np.eye(12), C.shape), rtol=0, atol=1e-12)


def test_assembly_indices_address_each_block():
    """`_assembly_indices` and `_joint_indices` against (row, column) pairs counted out by
    loops: λ of contact c at frame t is variable t·per + 4c + i, its object o's rows are
    t·rows + 6o + r, its grip row t·rows + grip + c."""
    m, n, per, rows, obj, grip = 3, 4, 18, 17, (0, 1, 1), 12
    nx = n * per
    diag, off, off_t, contact, grip_at = joint_window._assembly_indices(m, n, per, rows, obj,
                                                                        grip)
    for t in range(n):
        for c in range(m):
            for i in range(4):
                for j in range(4):
                    assert diag[t, c, i, j] == (t * per + 4 * c + i) * nx + t * per + 4 * c + j
                    if t + 1 < n:
                        assert off[t, c, i, j] == ((t * per + 4 * c + i) * nx
                                                   + (t + 1) * per + 4 * c + j)
                        assert off_t[t, c, i, j] == ((t + 1) * per + 4 * c + j) * nx + (
                            t * per + 4 * c + i)
                for r in range(6):
                    assert contact[t, c, r, i] == ((t * rows + 6 * obj[c] + r) * nx
                                                   + t * per + 4 * c + i)
                assert grip_at[t, c, i] == (t * rows + grip + c) * nx + t * per + 4 * c + i
    in_child, in_parent = joint_window._joint_indices(n, per, rows, 12, 1, 0)
    for t in range(n):
        for r in range(6):
            for k in range(6):
                assert in_child[t, r, k] == (t * rows + 6 + r) * nx + t * per + 12 + k
                assert in_parent[t, r, k] == (t * rows + r) * nx + t * per + 12 + k
