"""Linearised Coulomb friction: the basis vectors B_i of Liu 2009, §4.1, Eq. 2 and Fig. 3.

A contact force on the object is f = B λ with λ ≥ 0.

* Static (resting) contact: four columns n ± μ t1, n ± μ t2. Their cone is a square pyramid
  inscribed in the Coulomb cone: at normal force N the tangential part lies in the diamond
  |f·t1| + |f·t2| ≤ μ N, so its capacity is exactly μ N along ±t1 and ±t2 and μ N / √2 on the
  diagonals. The normal component of f is Σ λ (every column has unit normal part), which is how
  the grip-force limit Σ λ ≤ f_max is written.
* Sliding (dynamic) contact: one column n + μ d, where d is the unit tangent along which the
  friction force on the object points (the direction of the other body's velocity relative to
  the object at the contact). Its normal component is λ.

Conventions, shared by the force planner and the hand motion synthesis:
    `push` is the unit direction in which the normal force pushes ON THE OBJECT, i.e. into the
    object: push = -(outward object surface normal) for a hand contact, and the environment's
    outward surface normal for an environment contact.
    `tangent` is a reference direction for t1; t1 is its component orthogonal to `push`,
    normalised, and t2 = push × t1. Pass the same reference as the planner (`Contact.tangent`)
    so that the same λ means the same force on both sides.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as cs
import numpy as np
from numpy.typing import NDArray

from dexbot.errors import PlanningError

Symbolic = Any
"""A casadi SX or MX expression."""

N_STATIC = 4
"""Number of basis vectors of a static contact (columns of B)."""

_TANGENT_MIN = 1e-6


def cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """a × b for 3-vectors (np.cross is slow on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def unit(v: NDArray[np.float64], what: str = "direction") -> NDArray[np.float64]:
    """v / |v| for a 3-vector; PlanningError if v is zero or not finite."""
    v = np.asarray(v, dtype=float).reshape(3)
    n = math.sqrt(float(v @ v))  # what np.linalg.norm computes, without its overhead
    if not math.isfinite(n) or n < 1e-12:
        raise PlanningError(f"{what}: expected a non-zero finite 3-vector, found {v.tolist()}")
    return v / n


def default_tangent(push: NDArray[np.float64], up: NDArray[np.float64] | None = None) -> NDArray:
    """A reference tangent for `push`: the projection of `up` (default +z) onto the tangent plane,
    or of +x, +y when `up` is (nearly) parallel to `push`. Returns a unit vector ⟂ push.

    Aligning t1 with the vertical puts a pyramid edge of capacity μN along gravity, the load
    a grasp most often carries.
    """
    n = unit(push, "push")
    candidates = [np.array([0.0, 0.0, 1.0]) if up is None else unit(up, "up")]
    candidates += [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])]
    for a in candidates:
        t = a - (a @ n) * n
        norm = float(np.linalg.norm(t))
        if norm > 0.1:
            return t / norm
    raise AssertionError("unreachable: x, y and z cannot all be parallel to one vector")


def tangent_frame(
    push: NDArray[np.float64], tangent: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(n, t1, t2): the unit push direction and two unit tangents, right-handed t2 = n × t1.

    Computed on Python floats (the loop calls it a few times per contact and frame; numpy's
    per-call overhead on 3-vectors is most of the cost)."""
    n, t1, t2 = tangent_frame_floats(push, tangent)
    return np.array(n), np.array(t1), np.array(t2)


def tangent_frame_floats(
    push: NDArray[np.float64], tangent: NDArray[np.float64] | None = None
) -> tuple[tuple[float, float, float], ...]:
    """`tangent_frame` as three tuples of Python floats (n, t1, t2), bit for bit the same:
    for callers that go on in scalar arithmetic (no arrays made, ~3 µs less a call)."""
    px, py, pz = np.asarray(push, dtype=float).reshape(3).tolist()
    ref = None if tangent is None else np.asarray(tangent, dtype=float).reshape(3).tolist()
    return _frame_floats(px, py, pz, ref)


def _frame_floats(px: float, py: float, pz: float, ref: list[float] | None
                  ) -> tuple[tuple[float, float, float], ...]:
    """`tangent_frame` on floats: (n, t1, t2) as tuples."""
    norm = math.sqrt(px * px + py * py + pz * pz)
    if not math.isfinite(norm) or norm < 1e-12:
        raise PlanningError(f"push: expected a non-zero finite 3-vector, found {[px, py, pz]}")
    nx, ny, nz = px / norm, py / norm, pz / norm
    if ref is None:
        rx, ry, rz = default_tangent(np.array([nx, ny, nz])).tolist()
    else:
        rx, ry, rz = ref
    d = rx * nx + ry * ny + rz * nz
    ax, ay, az = rx - d * nx, ry - d * ny, rz - d * nz
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if norm < _TANGENT_MIN:
        raise PlanningError(
            f"tangent {[rx, ry, rz]} is parallel to the push direction {[nx, ny, nz]}; "
            "expected a reference direction with a tangential component"
        )
    ax, ay, az = ax / norm, ay / norm, az / norm
    return ((nx, ny, nz), (ax, ay, az),
            (ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax))


def static_basis(
    push: NDArray[np.float64], mu: float, tangent: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """3×4 basis [n+μt1, n-μt1, n+μt2, n-μt2] of a resting contact (any consistent frame)."""
    if not mu >= 0.0:
        raise ValueError(f"friction coefficient: expected μ ≥ 0, found {mu}")
    n, t1, t2 = tangent_frame(push, tangent)
    return np.column_stack([n + mu * t1, n - mu * t1, n + mu * t2, n - mu * t2])


def sliding_basis(
    push: NDArray[np.float64], mu: float, friction_direction: NDArray[np.float64]
) -> NDArray[np.float64]:
    """3×1 basis n + μ d of a sliding contact; d = `friction_direction` made tangent and unit.

    `friction_direction` is where the friction force on the object points: along the velocity
    of the other body (hand or environment) relative to the object at the contact.
    """
    if not mu >= 0.0:
        raise ValueError(f"friction coefficient: expected μ ≥ 0, found {mu}")
    n, d, _ = tangent_frame(push, friction_direction)
    return (n + mu * d).reshape(3, 1)


def friction_ratio(force: NDArray[np.float64], push: NDArray[np.float64], mu: float,
                   tangent: NDArray[np.float64] | None = None) -> float:
    """How much of the static pyramid a force uses: (|f·t1| + |f·t2|) / (μ f·n).

    0 for a pure normal force, 1 on the pyramid's boundary, > 1 outside it; inf if f·n ≤ 0 and
    the force is not zero. The hand synthesis (§5.2) treats a ratio ≥ 1 - 1e-6 as "on the
    boundary of the static friction cone", where sliding is allowed.
    """
    n, t1, t2 = tangent_frame(push, tangent)
    fx, fy, fz = np.asarray(force, dtype=float).reshape(3).tolist()
    nx, ny, nz = n.tolist()
    ax, ay, az = t1.tolist()
    bx, by, bz = t2.tolist()
    normal = fx * nx + fy * ny + fz * nz
    tang = abs(fx * ax + fy * ay + fz * az) + abs(fx * bx + fy * by + fz * bz)
    if normal <= 1e-12:
        return 0.0 if tang <= 1e-12 and abs(normal) <= 1e-12 else float("inf")
    if mu == 0.0:
        return 0.0 if tang <= 1e-12 else float("inf")
    return tang / (mu * normal)


def friction_ratios(forces: NDArray[np.float64], push: NDArray[np.float64], mu: float,
                    tangent: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """`friction_ratio` of each row of `forces` (N, 3), all against one pyramid."""
    n, t1, t2 = tangent_frame(push, tangent)
    f = np.asarray(forces, dtype=float).reshape(-1, 3)
    normal = f @ n
    tang = np.abs(f @ t1) + np.abs(f @ t2)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = tang / (mu * normal)
    no_push = normal <= 1e-12
    zero = (tang <= 1e-12) & (np.abs(normal) <= 1e-12)
    ratio[no_push] = np.where(zero[no_push], 0.0, np.inf)
    if mu == 0.0:
        ratio[~no_push] = np.where(tang[~no_push] <= 1e-12, 0.0, np.inf)
    return ratio


def static_bases(push: NDArray[np.float64], mu: NDArray[np.float64] | float,
                 tangent: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """`static_basis` of k contacts at once: push (k, 3), μ (k,) or one, tangent (k, 3) with
    a NaN row (or None for all) where the contact has no reference (`default_tangent`).
    Returns (k, 3, 4), bit for bit `static_basis` of each (the same operations on Python
    floats, one array made at the end: numpy's per-call overhead on 3-vectors would cost more
    than the arithmetic). Raises as `static_basis` does."""
    P = np.asarray(push, dtype=float).reshape(-1, 3)
    k = P.shape[0]
    mus = np.broadcast_to(np.asarray(mu, dtype=float), (k,)).tolist()
    refs = (None if tangent is None
            else np.asarray(tangent, dtype=float).reshape(k, 3).tolist())
    out = []
    for i, (px, py, pz) in enumerate(P.tolist()):
        m = mus[i]
        if not m >= 0.0:
            raise ValueError(f"friction coefficient: expected μ ≥ 0, found {m}")
        ref = None if refs is None or any(math.isnan(v) for v in refs[i]) else refs[i]
        n, t1, t2 = _frame_floats(px, py, pz, ref)
        out.append([[n[j] + m * t1[j], n[j] - m * t1[j], n[j] + m * t2[j], n[j] - m * t2[j]]
                    for j in range(3)])
    return np.array(out, dtype=float).reshape(k, 3, 4)


def pyramid_ratios(lam: NDArray[np.float64], mu: NDArray[np.float64] | float
                   ) -> NDArray[np.float64]:
    """`friction_ratio` of static-pyramid forces f = B λ from their λ (..., 4) directly: with
    B = [n ± μt1, n ± μt2] (orthonormal n, t1, t2) f·n = Σλ, f·t1 = μ(λ1 − λ2) and f·t2 =
    μ(λ3 − λ4), so the ratio is (|λ1 − λ2| + |λ3 − λ4|) / Σλ, with `friction_ratio`'s rules
    where f·n ≤ 1e-12 or μ = 0. `mu` broadcasts against lam[..., 0]."""
    lam = np.asarray(lam, dtype=float)
    normal = lam.sum(axis=-1)
    spread = np.abs(lam[..., 0] - lam[..., 1]) + np.abs(lam[..., 2] - lam[..., 3])
    pushed = normal > 1e-12
    ratio = np.divide(spread, normal, out=np.zeros(normal.shape), where=pushed)
    mu_b = np.asarray(mu, dtype=float)
    if pushed.all() and mu_b.min(initial=np.inf) > 0.0:
        return ratio
    mu_b = np.broadcast_to(mu_b, normal.shape)
    small = mu_b * spread <= 1e-12  # the tangential force
    ratio = np.where(pushed, ratio, np.where(small & (np.abs(normal) <= 1e-12), 0.0, np.inf))
    return np.where(pushed & (mu_b == 0.0), np.where(small, 0.0, np.inf), ratio)


# -- casadi form (for the hand motion synthesis, where the normal depends on p) --------------
def tangent_frame_cs(push: Symbolic, tangent: Symbolic) -> tuple[Symbolic, Symbolic, Symbolic]:
    """(n, t1, t2) of `tangent_frame` as casadi expressions: `push` need not be unit, `tangent`
    is the reference for t1 (symbolic or fixed). Smooth in `push` as long as `tangent` is not
    parallel to it."""
    n = push / cs.sqrt(cs.sumsqr(push))
    t1 = tangent - cs.dot(tangent, n) * n
    t1 = t1 / cs.sqrt(cs.sumsqr(t1))
    return n, t1, cs.cross(n, t1)
