"""A contact between two frames of the loop (Fig. 2, steps 2–3): how it enters the synthesis
of frame k (its slip mode, the slip axes T⁻¹, the receding slacks of an added contact; see
`dexbot.planner.loop`), its new points, normal and state after the frame, the force the
synthesis applied, and its row in the frame's record."""

from __future__ import annotations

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
    only with `allow_slide`); `x_h`: contact id -> the world position of h at the last frame
    (computed from q_prev where missing)."""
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
    nt = np.linalg.norm(tangent)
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
    """B_i(p_i^k) λ_i: the planned force rotated with the normal at the solved p (Eq. 5)."""
    R = book.states.rotation[k]
    push_old = -(R @ book.object_normal(c.id, ci.p_prev))
    n0, a0, b0 = tangent_frame(push_old, ci.tangent)
    fhat = np.array([n0 @ ci.force, a0 @ ci.force, b0 @ ci.force])
    push = -(R @ book.object_normal(c.id, p_new))
    n1, a1, b1 = tangent_frame(push, ci.tangent)
    return np.asarray(n1 * fhat[0] + a1 * fhat[1] + b1 * fhat[2])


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
