"""A contact between two frames of the loop (Fig. 2, steps 2–3): how it enters the synthesis
of frame k (its slip mode, the slip axes T⁻¹, the receding slacks of an added contact; see
`dexbot.planner.loop`), its new points, normal and state after the frame, the force the
synthesis applied, and its row in the frame's record."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.planner.contact_book import ContactBook
from dexbot.planner.contacts import Contact, ContactState
from dexbot.planner.forces import ForcePlan
from dexbot.planner.friction import friction_ratio, tangent_frame
from dexbot.planner.synthesis import ContactInput, FrameResult, SlipMode

Vec = NDArray[np.float64]

TANGENCY_SLACK = 0.5
"""Bound on the tangency rows of an added contact when §4.3 adds it (|n_link + n_obj|·t_k ≤
0.5, about 30° between the normals), receding with the gap to 0 at the established frame."""

BOUNDARY_RATIO = 1.0 - 1e-6
"""A planned force with friction_ratio ≥ this lies on the pyramid's boundary (§5.2)."""


def contact_input(book: ContactBook, c: Contact, i: int, plan: ForcePlan, k: int, q_prev: Vec,
                  allow_slide: bool, x_h: dict[str, Vec]) -> tuple[ContactInput, bool]:
    """The synthesis input of contact i at frame k, and whether it may slide (it slides
    only with `allow_slide`; without it, whether it may is not worked out and False is
    returned: the loop asks only when a frame failed with every contact sticking); `x_h`:
    contact id -> the world position of h at the last frame (computed from q_prev where
    missing)."""
    geo = book.geometry[c.id]
    R_prev = book.states.rotation[k - 1]
    R_now = book.states.rotation[k]
    force = np.asarray(plan.forces_world[i, 0], float)
    n_prev = R_prev @ book.object_normal(c.id, c.p)
    # Slip axes T⁻¹ at p^{k-1}: t1 = friction on the hand (or any tangent), n, t3 = n × t1.
    mode = SlipMode.STICK
    ref = R_prev @ np.asarray(c.tangent, float)
    may_slide = False
    if k < geo.established_frame or (k == geo.established_frame and k > geo.added_frame):
        mode = SlipMode.FREE
    elif not allow_slide:
        pass  # sticks, whether or not it may slide
    elif c.state is ContactState.SLIDING and c.slip_direction is not None:
        may_slide = True
        slide_ref = -(R_prev @ np.asarray(c.slip_direction, float))
    else:
        ratio = friction_ratio(R_now.T @ force, c.push, book.mu_plan, c.tangent)
        if ratio >= BOUNDARY_RATIO and np.isfinite(ratio):
            ft = force - (force @ (R_now @ c.push)) * (R_now @ c.push)
            if np.linalg.norm(ft) > 1e-12:
                may_slide = True
                slide_ref = -ft
    if may_slide and allow_slide:
        mode = SlipMode.SLIDE
        ref = slide_ref
    _, t1, t2 = tangent_frame(n_prev, ref)
    # tangent_frame returns (n, t1, n × t1); rows (t1, n, t3) with t3 = n × t1.
    T = np.array((t1, n_prev, t2))
    tan_slack = 0.0
    if k < geo.established_frame:
        span = max(geo.established_frame - geo.added_frame, 1)
        share = (geo.established_frame - k) / span
        gap = np.abs(geo.gap0) * share
        tan_slack = TANGENCY_SLACK * share
    else:
        gap = np.zeros(3)
    ci = ContactInput(
        force=force,
        tangent=R_now @ np.asarray(c.tangent, float),
        h_prev=np.asarray(c.h, float),
        p_prev=np.asarray(c.p, float),
        x_h_prev=x_h[c.id] if c.id in x_h else book.x_link(c.link, q_prev, c.h, k - 1),
        x_p_prev=book.x_obj(c.p, k - 1),
        slip_axes=T,
        slip=mode,
        gap=gap,
        tangency_slack=tan_slack,
        p_offset=book.p_offset(c.p, k),
    )
    return ci, may_slide


def updated_contact(book: ContactBook, c: Contact, res: FrameResult, i: int, k: int,
                    ci: ContactInput, slide_speed_m_s: float) -> Contact:
    """Contact after frame k: new points and normal, state from the relative velocity."""
    h, p = res.h[i], res.p[i]
    geo = book.geometry[c.id]
    normal = book.object_normal(c.id, p)
    tangent = np.asarray(c.tangent, float)
    tangent = tangent - (tangent @ normal) * normal
    nt = math.sqrt(float(tangent @ tangent))  # np.linalg.norm's own sum, without its overhead
    tangent = tangent / nt if nt > 1e-9 else c.tangent
    state, slip = ContactState.STATIC, None
    if k >= geo.established_frame and ci.slip is SlipMode.SLIDE:
        disp = (book.x_link(c.link, res.q, c.h, k) - ci.x_h_prev) - (
            book.x_obj(c.p, k) - ci.x_p_prev)
        v = disp / book.dt
        n_w = book.states.rotation[k] @ normal
        vt = v - (v @ n_w) * n_w
        if np.linalg.norm(vt) > slide_speed_m_s:
            state = ContactState.SLIDING
            slip = book.states.rotation[k].T @ (vt / np.linalg.norm(vt))
            slip = slip - (slip @ normal) * normal
            slip = slip / np.linalg.norm(slip)
    return c.updated(h=h.copy(), p=p.copy(), normal=normal, tangent=tangent, state=state,
                     slip_direction=slip)


def force_used(book: ContactBook, c: Contact, ci: ContactInput, p_new: Vec, k: int) -> Vec:
    """B_i(p_i^k) λ_i: the planned force rotated with the normal at the solved p (Eq. 5): its
    components (push, t1, t2) in `tangent_frame` of the push at the last p, applied to the
    frame of the push at the solved p (both world, the friction reference `ci.tangent`).

    On Python floats (what the frame's record keeps; numpy's per-call overhead on 3-vectors
    was most of its cost): equal to the numpy form to rounding (~1e-16 relative; BLAS sums the
    rotation's products in another order)."""
    R = book.rotation_rows(k)
    n_old = book.object_normal(c.id, ci.p_prev)
    n_new = book.object_normal(c.id, p_new)
    ref = ci.tangent.tolist()
    old = _push_frame(R, n_old.tolist(), ref)
    new = old if n_new.tobytes() == n_old.tobytes() else _push_frame(R, n_new.tolist(), ref)
    fx, fy, fz = ci.force.tolist()
    f0, f1, f2 = (v[0] * fx + v[1] * fy + v[2] * fz for v in old)
    a, b, e = new
    return np.array([a[0] * f0 + b[0] * f1 + e[0] * f2, a[1] * f0 + b[1] * f1 + e[1] * f2,
                     a[2] * f0 + b[2] * f1 + e[2] * f2])


def _push_frame(R: list[list[float]], normal: list[float], ref: list[float]
                ) -> tuple[tuple[float, float, float], ...]:
    """`friction.tangent_frame(−R·normal, ref)` on Python floats: (n, t1, t2)."""
    n0, n1, n2 = normal
    px = -(R[0][0] * n0 + R[0][1] * n1 + R[0][2] * n2)
    py = -(R[1][0] * n0 + R[1][1] * n1 + R[1][2] * n2)
    pz = -(R[2][0] * n0 + R[2][1] * n1 + R[2][2] * n2)
    n, t1, t2 = tangent_frame(np.array((px, py, pz)), np.array(ref))
    return tuple(n.tolist()), tuple(t1.tolist()), tuple(t2.tolist())


def contact_row(book: ContactBook, c: Contact, k: int, lam: Vec, force: Vec, state: str
                ) -> dict[str, Any]:
    """One contact's row of a frame record (the plan file's per-frame contacts)."""
    R = book.states.rotation[k]
    return {
        "frame": k,
        "contact_id": book.number(c.id),
        "link": c.link,
        "h": np.asarray(c.h, float).copy(),
        "p": np.asarray(c.p, float).copy(),
        "lam": np.asarray(lam, float).copy(),
        "force": np.asarray(force, float).copy(),
        "normal": R @ c.push,
        "mu": book.mu_plan,
        "state": state,
    }
