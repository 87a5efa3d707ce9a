"""The per-frame NLP of one contact structure, stacked from the rows of `rows`.

    x = (q, u, h_1 … h_m, p_1 … p_m, s, b, d)  (s: the elastic Eq. 7 slacks, if any; b: the
        base position of each hand with a planned wrist; d: the rotation vector δ of each
        hand whose planned wrist plans its orientation too)

A hand's base is "fixed" (its pose H a parameter), "prescribed" (H, its twist v_b and its rate
a_b parameters: Eq. 5 on a moving base), "planned" (its position b a variable, its rotation
that of the parameter H; v_b and a_b backward differences of b, bounded through the variable
bounds; the objective prices its steps) or "planned_pose" (as "planned", and its rotation
R = exp([δ]×)R¹ with δ a variable: ω = δ/Δt and ω̇ = (δ − δ¹)/Δt² enter v_b and a_b, their
bounds are δ's variable bounds, a linear row per axis keeps the rotation from t = 0 in its
range, and the objective prices δ).

Every frame number is a parameter (`frame_numbers.parameters`); a contact's state (stick,
slide, approaching, free) is selected through the constraint bounds, so one solver serves
every frame with the same contacts.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as cs
import numpy as np
from numpy.typing import NDArray

from dexbot.errors import PlanningError
from dexbot.planner.synthesis import rows
from dexbot.planner.synthesis.frame_data import ContactSlot
from dexbot.planner.synthesis.rotation import rodrigues_cs
from dexbot.planner.synthesis.rows import BASE_ANGLE_RAD, BASE_LENGTH_M, Rows
from dexbot.planner.synthesis.symbols import ContactParameters, ContactTerms, Parameters
from dexbot.robot.hand import Hand
from dexbot.robot.tree import finger_root

Vec = NDArray[np.float64]


def shared_finger_contacts(hands: Sequence[Hand], slots: Sequence[ContactSlot]) -> list[int]:
    """Indices of the contacts on a finger that holds two or more of them (elastic Eq. 7:
    the linearised Eq. 7 rows of two sticking contacts on one finger are dependent)."""
    roots = [(s.hand_index, finger_root(hands[s.hand_index], s.link)) for s in slots]
    return [i for i, r in enumerate(roots) if roots.count(r) > 1]


class _Stack:
    """Rows stacked in order, with their default bounds and groups."""

    def __init__(self) -> None:
        self.exprs: list[cs.SX] = []
        self.groups: dict[str, list[slice]] = {}
        self.lo: list[Vec] = []
        self.hi: list[Vec] = []
        self.size = 0

    def add(self, r: Rows) -> slice:
        k = int(r.expr.numel())
        sl = slice(self.size, self.size + k)
        self.exprs.append(cs.vec(r.expr))
        self.groups.setdefault(r.group, []).append(sl)
        self.lo.append(np.broadcast_to(np.asarray(r.lo, float), (k,)).copy())
        self.hi.append(np.broadcast_to(np.asarray(r.hi, float), (k,)).copy())
        self.size += k
        return sl


@dataclass
class NLPLayout:
    """Index ranges of the variables, parameters and constraint rows.

    Attributes:
        n, m: joints (all hands) and contacts; n_objects: objects.
        q, u, h, p: variable slices; s: contact -> its elastic Eq. 7 slack; b: hand -> its
            planned base position; d: hand -> its planned base rotation vector δ.
        base_rows: hand -> slice of g of its orientation range rows (planned pose).
        par: parameter block -> slice.
        contact_rows: per contact, row family -> slice of g.
        line_rows: object -> slice of its line row.
        groups: residual group -> slices of g.
    """

    n: int
    m: int
    n_objects: int
    q: slice
    u: slice
    h: list[slice]
    p: list[slice]
    par: dict[str, slice]
    contact_rows: list[dict[str, slice]]
    line_rows: dict[int, slice]
    groups: dict[str, list[slice]]
    s: dict[int, slice] = field(default_factory=dict)
    b: dict[int, slice] = field(default_factory=dict)
    d: dict[int, slice] = field(default_factory=dict)
    base_rows: dict[int, slice] = field(default_factory=dict)
    n_x: int = 0
    n_p: int = 0
    n_g: int = 0


@dataclass
class SynthesisNLP:
    """The NLP of one contact structure.

    Attributes:
        problem: {"x", "p", "f", "g"} for casadi nlpsol (common subexpressions eliminated).
        layout: index ranges.
        g_lo, g_hi: default row bounds.
        pairs: object -> the two contacts of its line row.
        points: (x, p) -> world positions E(q)h of the contact points.
        tau, lo_q, hi_q, vmax: torque caps [N·m], joint limits [rad], speed limits [rad/s].
        bases: each hand's base mode.
    """

    problem: dict[str, Any]
    layout: NLPLayout
    g_lo: Vec
    g_hi: Vec
    pairs: dict[int, tuple[int, int]]
    points: cs.Function
    tau: Vec
    lo_q: Vec
    hi_q: Vec
    vmax: Vec
    bases: tuple[str, ...] = ()

    @functools.cached_property
    def parameter_blocks(self) -> ParameterBlocks:
        """The parameter blocks `frame_numbers.parameters` fills every frame, looked up once."""
        s = self.layout.par
        return ParameterBlocks(
            s["q1"], s["q2"], s["dt"], s["ubar"], s["w_u"], s["w_q"],
            [s[f"H{k}"] for k in range(self.n_hands)],
            [s[f"Rs{j}"] for j in range(self.layout.n_objects)],
            [s[f"os{j}"] for j in range(self.layout.n_objects)],
            [(s[f"c{i}_fhat"].start, s[f"c{i}_poff"].stop) for i in range(self.layout.m)])

    @property
    def n_hands(self) -> int:
        """The hands of the problem (one base pose H{k} each in the parameters)."""
        k = 0
        while f"H{k}" in self.layout.par:
            k += 1
        return k

    @functools.cached_property
    def line_objects(self) -> list[int]:
        """The objects with a line wrench in the parameters or a line row."""
        return sorted(set(self.pairs) | set(self.layout.line_rows))


@dataclass(frozen=True)
class ParameterBlocks:
    """Slices of the parameter vector: the frame's scalars and vectors, each hand's base pose,
    each object's pose, and each contact's contiguous block (start, stop)."""

    q1: slice
    q2: slice
    dt: slice
    ubar: slice
    w_u: slice
    w_q: slice
    H: list[slice]
    Rs: list[slice]
    os: list[slice]
    contacts: list[tuple[int, int]]


def _check(hands: Sequence[Hand], n_objects: int, slots: Sequence[ContactSlot]) -> None:
    for s in slots:
        if not 0 <= s.hand_index < len(hands):
            raise PlanningError(f"contact on {s.link!r} names hand {s.hand_index}; the problem "
                                f"has {len(hands)} hand(s)")
        if not 0 <= s.object_index < n_objects:
            raise PlanningError(f"contact on {s.link!r} names object {s.object_index}; the "
                                f"problem has {n_objects} object(s)")


BASE_MODES = ("fixed", "prescribed", "planned", "planned_pose")
PLANNED_MODES = ("planned", "planned_pose")


def build_nlp(hands: Sequence[Hand], n_objects: int, slots: Sequence[ContactSlot],
              regularization: float, bases: Sequence[str] | None = None) -> SynthesisNLP:
    """The NLP of `slots` on `hands` and `n_objects` objects, each hand's base as `bases` says
    (default all "fixed"; see the module docstring)."""
    _check(hands, n_objects, slots)
    bases = tuple(bases) if bases is not None else ("fixed",) * len(hands)
    if len(bases) != len(hands) or any(b not in BASE_MODES for b in bases):
        raise PlanningError(f"bases: expected one of {BASE_MODES} per hand ({len(hands)}), "
                            f"found {list(bases)}")
    dims = [h.n_joints for h in hands]
    offs = np.concatenate([[0], np.cumsum(dims)]).astype(int)
    n = int(offs[-1])
    m = len(slots)
    tau = np.concatenate([h.limits.torque_Nm for h in hands])
    if np.any(tau <= 0):
        raise PlanningError(f"torque caps must be positive, found {tau.tolist()}")

    q = cs.SX.sym("q", n)
    u = cs.SX.sym("u", n)
    hs = [cs.SX.sym(f"h{i}", 3) for i in range(m)]
    ps = [cs.SX.sym(f"p{i}", 3) for i in range(m)]
    elastic = shared_finger_contacts(hands, slots)
    ss = {i: cs.SX.sym(f"s{i}", 2) for i in elastic}
    bs = {k: cs.SX.sym(f"b{k}", 3) for k, mode in enumerate(bases) if mode in PLANNED_MODES}
    ds = {k: cs.SX.sym(f"d{k}", 3) for k, mode in enumerate(bases) if mode == "planned_pose"}
    x = cs.vertcat(q, u, *hs, *ps, *ss.values(), *bs.values(), *ds.values())

    P = Parameters()
    q1 = P.add("q1", n)
    q2 = P.add("q2", n)
    dt = P.add("dt", 1)
    ubar = P.add("ubar", n)
    w_u = P.add("w_u", 1)
    w_q = P.add("w_q", 1)
    H = [P.add(f"H{k}", 4, 4) for k in range(len(hands))]
    Rs = [P.add(f"Rs{j}", 3, 3) for j in range(n_objects)]
    os_ = [P.add(f"os{j}", 3) for j in range(n_objects)]
    c_par = [ContactParameters.add(P, i) for i in range(m)]
    pairs: dict[int, tuple[int, int]] = {}
    for j in range(n_objects):
        on = [i for i, s in enumerate(slots) if s.object_index == j]
        if len(on) == 2:
            pairs[j] = (on[0], on[1])
    wline = {j: P.add(f"wline{j}", 6) for j in pairs}
    base_motion: dict[int, tuple[cs.SX, cs.SX]] = {}
    base_steps: list[tuple[cs.SX, cs.SX]] = []
    orientation_rows: dict[int, cs.SX] = {}
    for k, mode in enumerate(bases):
        if mode == "prescribed":
            base_motion[k] = (P.add(f"vb{k}", 6), P.add(f"ab{k}", 6))
        elif mode in PLANNED_MODES:
            b1, b2, w_b = P.add(f"b1_{k}", 3), P.add(f"b2_{k}", 3), P.add(f"wb{k}", 1)
            Hk = cs.SX(H[k])
            Hk[:3, 3] = bs[k]
            omega = alpha = cs.SX.zeros(3)
            if mode == "planned_pose":
                R1, d1 = P.add(f"R1_{k}", 3, 3), P.add(f"d1_{k}", 3)
                phi1, A, w_r = P.add(f"phi1_{k}", 3), P.add(f"A{k}", 3, 3), P.add(f"wr{k}", 1)
                Hk[:3, :3] = cs.mtimes(rodrigues_cs(ds[k]), R1)
                omega, alpha = ds[k] / dt, (ds[k] - d1) / (dt * dt)
                base_steps.append((ds[k] * (BASE_LENGTH_M / BASE_ANGLE_RAD), w_r))
                orientation_rows[k] = phi1 + cs.mtimes(A, ds[k])
            H[k] = Hk
            base_motion[k] = (cs.vertcat((bs[k] - b1) / dt, omega),
                              cs.vertcat((bs[k] - 2 * b1 + b2) / (dt * dt), alpha))
            base_steps.append((bs[k] - b1, w_b))

    G = _Stack()
    qd = (q - q1) / dt
    qdd = (q - 2 * q1 + q2) / (dt * dt)
    contact_torque = [cs.SX.zeros(d) for d in dims]
    contact_rows: list[dict[str, slice]] = []
    terms: list[ContactTerms] = []
    for i, s in enumerate(slots):
        k = s.hand_index
        c = ContactTerms.build(s, hands[k].kinematics, H[k], q[offs[k]:offs[k + 1]],
                               Rs[s.object_index], os_[s.object_index], hs[i], ps[i],
                               c_par[i], ss.get(i))
        terms.append(c)
        contact_torque[k] = contact_torque[k] + c.joint_torque()
        r = {"coincidence": G.add(rows.coincidence(c)),
             "separation": G.add(rows.separation(c)),
             "hand_surface": G.add(rows.hand_surface(c)),
             "object_surface": G.add(rows.object_surface(c))}
        for name, fam in (("hand_extent", rows.hand_extent(c)),
                          ("object_extent", rows.object_extent(c))):
            if fam is not None:
                r[name] = G.add(fam)
        r["tangency"] = G.add(rows.tangency(c))
        r["slip"] = G.add(rows.slip(c))
        contact_rows.append(r)
    line_rows = {j: G.add(rows.line(terms[a], terms[b], os_[j], wline[j]))
                 for j, (a, b) in pairs.items()}
    for k, hand in enumerate(hands):
        sl = slice(offs[k], offs[k + 1])
        G.add(rows.dynamics(hand.kinematics, H[k], q[sl], qd[sl], qdd[sl], u[sl],
                            contact_torque[k], tau[sl], base_motion.get(k)))
    base_rows = {k: G.add(rows.orientation_range(e)) for k, e in orientation_rows.items()}
    f = rows.objective(u, ubar, tau, q - q1, w_u, w_q, regularization, terms, base_steps)

    par = P.vector()
    n_b = 2 * n + 6 * m + 2 * len(ss)
    n_d = n_b + 3 * len(bs)
    layout = NLPLayout(
        n=n, m=m, n_objects=n_objects, q=slice(0, n), u=slice(n, 2 * n),
        h=[slice(2 * n + 3 * i, 2 * n + 3 * i + 3) for i in range(m)],
        p=[slice(2 * n + 3 * m + 3 * i, 2 * n + 3 * m + 3 * i + 3) for i in range(m)],
        par=P.slices, contact_rows=contact_rows, line_rows=line_rows, groups=G.groups,
        s={i: slice(2 * n + 6 * m + 2 * k, 2 * n + 6 * m + 2 * k + 2)
           for k, i in enumerate(ss)},
        b={k: slice(n_b + 3 * j, n_b + 3 * j + 3) for j, k in enumerate(bs)},
        d={k: slice(n_d + 3 * j, n_d + 3 * j + 3) for j, k in enumerate(ds)},
        base_rows=base_rows,
        n_x=int(x.numel()), n_p=P.size, n_g=G.size,
    )
    points = cs.Function("hand_points", [x, par],
                         [cs.vertcat(*[c.x_h for c in terms]) if terms else cs.SX(0, 1)],
                         ["x", "p"], ["x_h"])
    return SynthesisNLP(
        problem={"x": x, "p": par, "f": cs.cse(f), "g": cs.cse(cs.vertcat(*G.exprs))},
        layout=layout,
        g_lo=np.concatenate(G.lo) if G.lo else np.zeros(0),
        g_hi=np.concatenate(G.hi) if G.hi else np.zeros(0),
        pairs=pairs, points=points, tau=tau, bases=bases,
        lo_q=np.concatenate([h.limits.lower_rad for h in hands]),
        hi_q=np.concatenate([h.limits.upper_rad for h in hands]),
        vmax=np.concatenate([h.limits.velocity_rad_s for h in hands]),
    )
