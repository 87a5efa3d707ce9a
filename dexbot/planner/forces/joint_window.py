"""The window QP of §4 for several objects joined by revolute joints (issue 15: a lid on its
bottle): one Newton–Euler block per object and frame, the joints' reaction wrenches as variables.

Variables per frame t of the window: the hand contacts' λ_c^t ≥ 0 (f_c = R_o F_c λ_c, as in
`dexbot.planner.forces`), and per joint j the wrench the parent applies to the child at the
joint point x_J = c_p + R_p o_J (world): a force f_J (3, free in sign), the torque's two
components orthogonal to the axis a_w = R_p a (free in sign: a revolute joint transmits them)
and the friction torque τ_f about the axis, |τ_f| ≤ friction_torque_Nm while the joint is at
rest (static friction) and −sign(θ̇)·friction_torque_Nm while it turns (kinetic, Coulomb: the
hands must overcome it). With u1, u2 ⟂ a_w:

    τ_J = τ1 u1 + τ2 u2 + τ_f a_w.

Rows per frame (Eq. 1 per object, world, torques about each centre of mass c_o):

    Σ_{c on o} [f_c; (R_o p_c) × f_c] + Σ_{j: child o} [f_J; (x_J − c_o) × f_J + τ_J]
                                      − Σ_{j: parent o} [f_J; (x_J − c_o) × f_J + τ_J] = b_o,

b_o = w_req − w_ext of object o; each active hand contact's grip row f_min ≤ Σλ ≤ f_max.

Objective: Eq. 3 on the hand contacts (Σ_t ‖F^t λ^t − F^{t−1} λ^{t−1}‖², object frames,
anchored at the window's first frame by the force applied at the last one), the null-space
regulariser ρ(νᵀλ)² of each static pyramid, and ρ‖w_J‖² on the joint variables (the child's six
rows fix w_J from the contacts; the term only makes the Hessian definite and, among contact
sets balancing equally, prefers the smaller reaction). Solved by DAQP (dense) over the λ alone,
the joint variables substituted from their children's rows (`reduce_joints`: the same QP, 17 %
less CPU per bottle_twist window), accepted only if every object's rows hold to `ACCEPT_RTOL`
relative.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass

import casadi as cs
import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dpotrf, dtrtri

from dexbot.planner.forces.assembly import NULL_VECTOR, REGULARISATION
from dexbot.planner.forces.problem import ACCEPT_RTOL
from dexbot.planner.friction import tangent_frame

Vec = NDArray[np.float64]

JOINT_VARIABLES = 6
"""Per joint and frame: f_J (3), τ1, τ2 (⟂ the axis), τ_f (about it)."""

SLIDING_RATE_RAD_S = 1e-6
"""A joint turning faster than this [rad/s] slides: its friction torque is kinetic,
τ_f = −sign(θ̇)·friction_torque_Nm (Coulomb); slower, static: |τ_f| ≤ friction_torque_Nm."""


@dataclass(frozen=True)
class WindowJoint:
    """A revolute joint as the window sees it: object indices, axis and point in the parent's
    body frame, the largest friction torque [N·m]."""

    parent: int
    child: int
    axis: Vec
    point_m: Vec
    friction_torque_Nm: float


@dataclass(frozen=True, eq=False)
class WindowSpring:
    """The half-body equation of one deformable object (the linear spring of §6's press,
    as `forces.assembly`'s spring row), per frame t of the window, along its world axis a_t:

        Σ_c side_c a_t·f_c + Σ_j s_j side_j a_t·f_J = rhs_t,

    side ∈ {0, ½, 1} of each contact point and joint point on the object (`Spring.side`), s_j
    = +1 where the object is the joint's child, −1 its parent; rhs_t = (m/2) a·(c̈ − g) − kδ(t)
    − a·F_ext on the + half [N].

    Attributes:
        axis: (n, 3) world axis; rhs: (n,) [N]; side: (m,) of each contact; joint: (J,) s_j side_j.
    """

    axis: Vec
    rhs: Vec
    side: Vec
    joint: Vec


@dataclass(frozen=True, eq=False)
class JointWindowProblem:
    """One window of several objects (module docstring).

    Attributes:
        R: (n_obj, n, 3, 3) object rotations; c: (n_obj, n, 3) centres of mass [m] (world).
        b: (n_obj, n, 6) wrench the contacts and joints supply, w_req − w_ext [N, N·m].
        F: (m, n, 3, 4) hand-contact bases (object frame); free: (m, n, 4) 1 where λ may be > 0;
            static: (m, n) 1 for a static pyramid; obj: (m,) the object of each contact.
        p: (m, 3) contact points (object frame) [m]; f_prev: (m, 3) force applied at the last
            frame (object frame) [N].
        fmax, fmin: bounds of each active contact's normal force [N].
        joints: the joints; joint_rate: (J, n) each joint's θ̇ [rad/s] (the task's).
        JT, tq_lo, tq_hi: the torque-cap rows tq_lo ≤ Σ_c J_cᵀ f_c ≤ tq_hi at every frame,
            J_cᵀ (m, n_torque, 3) of each contact's point (world forces; zero for an
            environment point) and the bounds (n_torque,) [N·m] (`forces.planner.torque_rows`,
            stacked per hand); None: none.
        world: (m,) True for an environment point: its basis F is world-frame (the fixed
            frame its force and f_prev are in) and its grip row is 0 ≤ Σλ (no grip limit, no
            f_min); None: every contact is a hand's.
        spring: a deformable object's half-body row per frame (`WindowSpring`), or None.
    """

    R: Vec
    c: Vec
    b: Vec
    F: Vec
    free: Vec
    static: Vec
    obj: NDArray[np.int64]
    p: Vec
    f_prev: Vec
    fmax: float
    fmin: float
    joints: tuple[WindowJoint, ...]
    joint_rate: Vec
    JT: Vec | None = None
    tq_lo: Vec | None = None
    tq_hi: Vec | None = None
    world: NDArray[np.bool_] | None = None
    spring: WindowSpring | None = None

    @property
    def n(self) -> int:
        return int(self.R.shape[1])

    def bases_world(self) -> Vec:
        """(m, n, 3, 4) each contact's basis in the world: R_o F for a hand contact, F for an
        environment point."""
        RF = self.R[self.obj] @ self.F
        if self.world is not None and self.world.any():
            RF[self.world] = self.F[self.world]
        return RF

    @property
    def n_torque(self) -> int:
        """Torque-cap rows per frame."""
        return 0 if self.JT is None else int(self.JT.shape[1])


@dataclass(frozen=True)
class JointWindowResult:
    """A solve: λ (m, n, 4), hand forces f_world (m, n, 3) [N], each joint's wrench on its
    child (J, n, 6) [force N, torque N·m, world, at the joint point], the friction torque τ_f
    (J, n) [N·m], the largest Newton–Euler residual per object and frame (n_obj, n) and the
    solver's status; x the solution vector (frame-major, as `assemble`), a warm start for the
    next window; bases_world the problem's `bases_world()` (m, n, 3, 4) the forces are made
    from."""

    success: bool
    lam: Vec
    f_world: Vec
    joint_wrench: Vec
    friction_torque: Vec
    residual: Vec
    status: str
    x: Vec | None = None
    bases_world: Vec | None = None


def _torque_axes(a_w: Vec) -> Vec:
    """3×3 columns (u1, u2, a_w): two unit vectors ⟂ the axis, then the axis."""
    a, u1, u2 = tangent_frame(a_w, np.array([1.0, 0.0, 0.0]) if abs(a_w[0]) < 0.9
                              else np.array([0.0, 1.0, 0.0]))
    return np.column_stack([u1, u2, a])


_REG_STATIC = REGULARISATION * np.outer(NULL_VECTOR, NULL_VECTOR)
"""ρ ννᵀ: the static pyramid's null-space regulariser (assemble's Hessian term, halved)."""

_AXES: dict[bytes, Vec] = {}
"""`_torque_axes` of a world axis, by its bytes: consecutive windows share all frames but one."""

_AXES_CACHED = 4096


def _joint_axes(P: JointWindowProblem) -> Vec:
    """(J, n, 3, 3) each joint's torque axes per frame (`_torque_axes` of the world axis)."""
    out = np.empty((len(P.joints), P.n, 3, 3))
    if len(_AXES) > _AXES_CACHED:
        _AXES.clear()
    for j, jt in enumerate(P.joints):
        for t in range(P.n):
            a_w = P.R[jt.parent, t] @ jt.axis
            key = a_w.tobytes()
            axes = _AXES.get(key)
            if axes is None:
                axes = _AXES[key] = _torque_axes(a_w)
            out[j, t] = axes
    return out


def _joint_maps(P: JointWindowProblem, axes: Vec) -> tuple[Vec, Vec]:
    """(J, n, 6, 6) the joint variables' columns in the child's rows (at the joint point
    about the child's centre of mass), and (J, n, 6, 6) in the parent's rows (negated);
    `axes` from `_joint_axes`."""
    J, n = len(P.joints), P.n
    child, parent = np.zeros((J, n, 6, 6)), np.zeros((J, n, 6, 6))
    for j, jt in enumerate(P.joints):
        x = P.c[jt.parent] + P.R[jt.parent] @ jt.point_m  # (n, 3) joint points
        for out, o, sign in ((child, jt.child, 1.0), (parent, jt.parent, -1.0)):
            blk = out[j]
            blk[:, 0, 0] = blk[:, 1, 1] = blk[:, 2, 2] = sign
            blk[:, 3:, 3:] = axes[j] if sign > 0 else -axes[j]
            d = x - P.c[o] if sign > 0 else P.c[o] - x  # sign · (x_J − c_o), every frame
            blk[:, 3, 1], blk[:, 3, 2] = -d[:, 2], d[:, 1]  # [sign · (x_J − c_o)]×
            blk[:, 4, 0], blk[:, 4, 2] = d[:, 2], -d[:, 0]
            blk[:, 5, 0], blk[:, 5, 1] = -d[:, 1], d[:, 0]
    return child, parent


@functools.lru_cache(maxsize=64)
def _assembly_indices(m: int, n: int, per: int, rows: int, obj: tuple[int, ...],
                      grip_row: int) -> tuple[NDArray[np.intp], ...]:
    """Flat indices of `assemble`'s blocks for m contacts on objects `obj`, n frames, `per`
    variables and `rows` rows a frame (grip rows from `grip_row`): in H (n·per)², Eq. 3's
    diagonal blocks (n, m, 4, 4), the blocks of frames (t, t + 1) (n − 1, m, 4, 4) and their
    transposes (element [t, c, i, j] at H[(t + 1, c, j), (t, c, i)]); in A, each contact's
    columns in its object's six rows (n, m, 6, 4) and in its grip row (n, m, 4)."""
    nx = n * per
    t = np.arange(n)[:, None, None, None]
    c = np.arange(m)[None, :, None, None]
    i = np.arange(4)[None, None, :, None]
    j = np.arange(4)[None, None, None, :]
    col = t * per + 4 * c  # a contact's first λ
    diag = (col + i) * nx + col + j
    off = (col[:-1] + i) * nx + col[1:] + j
    off_t = (col[1:] + j) * nx + col[:-1] + i
    r6 = np.arange(6)[None, None, :, None]
    o = np.asarray(obj, dtype=np.intp)[None, :, None, None]
    contact = (t * rows + 6 * o + r6) * nx + col + j
    grip = ((t * rows + grip_row + c) * nx + col + j)[:, :, 0, :]
    return diag, off, off_t, contact, grip


@functools.lru_cache(maxsize=64)
def _joint_indices(n: int, per: int, rows: int, first: int, child: int, parent: int
                   ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Flat indices into `assemble`'s A (n·rows × n·per) of a joint's six variables (from
    `first` within a frame) in its child's and in its parent's six rows, (n, 6, 6) each."""
    t = np.arange(n)[:, None, None]
    r6, k6 = np.arange(6)[None, :, None], np.arange(6)[None, None, :]
    col = t * per + first + k6
    return ((t * rows + 6 * child + r6) * (n * per) + col,
            (t * rows + 6 * parent + r6) * (n * per) + col)


def assemble(P: JointWindowProblem, axes: Vec | None = None, RF: Vec | None = None
             ) -> dict[str, Vec]:
    """Dense H, g, A, lba, uba, lbx, ubx of the window (variables frame-major: each frame's
    λ of every contact, then its joint variables); `axes` from `_joint_axes` and `RF` from
    `P.bases_world()` (computed here if not given)."""
    m, n, J, n_obj = P.F.shape[0], P.n, len(P.joints), P.R.shape[0]
    per = 4 * m + JOINT_VARIABLES * J
    nx = n * per

    tt = np.arange(n)

    def lam(c: int) -> slice:
        """Contact c's λ within a frame's variables."""
        return slice(4 * c, 4 * c + 4)

    def wj(j: int) -> slice:
        """Joint j's variables within a frame's variables."""
        s = 4 * m + JOINT_VARIABLES * j
        return slice(s, s + JOINT_VARIABLES)

    # Eq. 3, Σ_t ‖F_t λ_t − F_{t−1} λ_{t−1}‖² per contact with F_{−1} λ_{−1} = f_prev, is
    # ‖D x − d‖² with D block-bidiagonal per contact: 2DᵀD per contact block by block (λ_t
    # enters terms t and t + 1, the last frame's only term t), then the regularisers (views by
    # frame: H4[t, variable, t', variable'])
    H = np.zeros((nx, nx))
    g = np.zeros(nx)
    g2 = g.reshape(n, per)
    twice = np.where(tt < n - 1, 4.0, 2.0)[:, None, None, None]
    FF = P.F.transpose(1, 0, 2, 3)  # (n, m, 3, 4)
    # the λ blocks by flat indices into H (`_assembly_indices`)
    nt, ns = P.n_torque, int(P.spring is not None)
    rows = 6 * n_obj + m + nt + ns
    at_diag, at_off, at_off_t, at_contact, at_grip = _assembly_indices(
        m, n, per, rows, tuple(P.obj.tolist()), 6 * n_obj)
    Hflat = H.reshape(-1)
    FtF = FF.transpose(0, 1, 3, 2) @ FF  # (n, m, 4, 4)
    off = -2.0 * (FF[:-1].transpose(0, 1, 3, 2) @ FF[1:])
    Hflat[at_off] = off
    Hflat[at_off_t] = off
    g2[0, :4 * m] = (-2.0 * (P.F[:, 0].transpose(0, 2, 1) @ P.f_prev[:, :, None])).ravel()
    st = P.static.T[:, :, None, None]  # (n, m, 1, 1)
    diag = twice * FtF
    diag += 2 * (st * _REG_STATIC + ((1 - st) * REGULARISATION)
                 * (np.eye(4) * (1 - P.free.transpose(1, 0, 2))[:, :, None, :]))
    Hflat[at_diag] = diag  # Eq. 3's diagonal blocks and the regularisers
    if J:  # ρ‖w_J‖²: the joint variables' diagonal (zero until here)
        d = (tt[:, None] * per + np.arange(4 * m, per)).ravel()
        Hflat[d * (nx + 1)] = 2 * REGULARISATION
    # rows: per frame, 6 per object, then one grip row per contact, then the torque caps
    A = np.zeros((n * rows, nx))
    lba = np.zeros(n * rows)
    uba = np.zeros(n * rows)
    A4, lba2, uba2 = A.reshape(n, rows, n, per), lba.reshape(n, rows), uba.reshape(n, rows)
    child, parent = _joint_maps(P, _joint_axes(P) if axes is None else axes)
    RF = P.bases_world() if RF is None else RF  # (m, n, 3, 4)
    Rp = np.einsum("ctij,cj->cti", P.R[P.obj], P.p)  # (m, n, 3) contact points about c_o
    GF = np.empty((m, n, 6, 4))  # [R F; (R p) × (R F)] by components (np.cross: 5× slower)
    GF[:, :, :3] = RF
    r0, r1, r2 = (Rp[:, :, i, None] for i in range(3))
    GF[:, :, 3] = r1 * RF[:, :, 2] - r2 * RF[:, :, 1]
    GF[:, :, 4] = r2 * RF[:, :, 0] - r0 * RF[:, :, 2]
    GF[:, :, 5] = r0 * RF[:, :, 1] - r1 * RF[:, :, 0]
    Aflat = A.reshape(-1)
    Aflat[at_contact] = GF.transpose(1, 0, 2, 3)  # every (frame, contact)
    Aflat[at_grip] = 1.0  # the grip rows
    grips = slice(6 * n_obj, 6 * n_obj + m)
    lba2[:, grips] = np.where(np.any(P.free > 0.5, axis=2), P.fmin, 0.0).T
    uba2[:, grips] = P.fmax
    if P.world is not None:  # environment points: 0 ≤ Σλ, no grip limit
        env = np.flatnonzero(P.world)
        lba2[:, 6 * n_obj + env] = 0.0
        uba2[:, 6 * n_obj + env] = np.inf
    if nt:
        assert P.JT is not None and P.tq_lo is not None and P.tq_hi is not None
        caps = slice(6 * n_obj + m, rows)
        for c in range(m):  # Σ_c J_cᵀ R_o F_c λ_c per frame
            A4[tt, caps, tt, lam(c)] = np.einsum("ji,tik->tjk", P.JT[c], RF[c])
        lba2[:, caps] = P.tq_lo
        uba2[:, caps] = P.tq_hi
    if ns:  # the last row of each frame: the spring's half-body equation
        sp = P.spring
        assert sp is not None
        for c in range(m):
            A4[tt, rows - 1, tt, lam(c)] = sp.side[c] * np.einsum("ti,tik->tk", sp.axis, RF[c])
        for j in range(J):
            if sp.joint[j]:
                A4[tt, rows - 1, tt, wj(j).start:wj(j).start + 3] = sp.joint[j] * sp.axis
        lba2[:, rows - 1] = uba2[:, rows - 1] = sp.rhs
    for j, jt in enumerate(P.joints):  # joint j's columns in its child's and parent's rows
        in_child, in_parent = _joint_indices(n, per, rows, 4 * m + JOINT_VARIABLES * j,
                                             jt.child, jt.parent)
        Aflat[in_child] += child[j]
        Aflat[in_parent] += parent[j]
    for o in range(n_obj):
        lba2[:, 6 * o:6 * o + 6] = P.b[o]
        uba2[:, 6 * o:6 * o + 6] = P.b[o]
    lbx = np.zeros(nx)
    ubx = np.full(nx, np.inf)
    lbx2, ubx2 = lbx.reshape(n, per), ubx.reshape(n, per)
    ubx2[:, :4 * m] = np.where(P.free > 0.5, np.inf, 0.0).transpose(1, 0, 2).reshape(n, 4 * m)
    for j, jt in enumerate(P.joints):
        lbx2[:, wj(j)] = -np.inf
        tau, rate = wj(j).stop - 1, P.joint_rate[j]
        # turning: kinetic friction opposes the turn; at rest relative to the parent: static
        # friction within its bound
        sliding = np.abs(rate) > SLIDING_RATE_RAD_S
        lbx2[:, tau] = np.where(sliding, -np.sign(rate) * jt.friction_torque_Nm,
                                -jt.friction_torque_Nm)
        ubx2[:, tau] = np.where(sliding, -np.sign(rate) * jt.friction_torque_Nm,
                                jt.friction_torque_Nm)
    return {"h": H, "g": g, "a": A, "lba": lba, "uba": uba, "lbx": lbx, "ubx": ubx}


_SOLVERS: dict[tuple[int, int, str], cs.Function] = {}

EXACT_TOL = 1e-12
"""A solver's point that meets every equality row to this [N, N·m] is taken as it is (no KKT
polish: measured on bottle_twist, the polish then moves it by ~1e-13)."""

ACTIVE_TOL = 1e-7
"""A bound or row within this of its limit counts as active when polishing [N, N·m]."""


def polish(M: dict[str, Vec], x: Vec) -> Vec:
    """The solution of the equality-constrained QP of `x`'s active set (its variables at a
    bound fixed there, its rows at a limit held there, every equality row), solved through the
    KKT system: an active-set solver's answer to round-off (DAQP's least-distance form loses
    digits on the joint variables' small curvature). Returns `x` itself if the polished point
    leaves the bounds or the rows by more than `ACTIVE_TOL`."""
    H, g, A = M["h"], M["g"], M["a"]
    lbx, ubx, lba, uba = M["lbx"], M["ubx"], M["lba"], M["uba"]
    at_lo = np.isfinite(lbx) & (x - lbx < ACTIVE_TOL)
    at_hi = np.isfinite(ubx) & (ubx - x < ACTIVE_TOL)
    fixed = at_lo | at_hi
    value = np.where(at_lo, lbx, ubx)
    ax = A @ x
    eq = (lba == uba) | (ax - lba < ACTIVE_TOL) | (uba - ax < ACTIVE_TOL)
    target = np.where((lba == uba) | (ax - lba < uba - ax), lba, uba)
    free = ~fixed
    Af = A[eq][:, free]
    rhs = target[eq] - A[eq][:, fixed] @ value[fixed]
    nf, ne = int(free.sum()), int(eq.sum())
    K = np.zeros((nf + ne, nf + ne))
    K[:nf, :nf] = H[np.ix_(free, free)]
    K[:nf, nf:] = Af.T
    K[nf:, :nf] = Af
    r = np.concatenate([-(g[free] + H[np.ix_(free, fixed)] @ value[fixed]), rhs])
    try:  # LU; a singular KKT system (dependent active rows): least squares
        sol = np.linalg.solve(K, r)
    except np.linalg.LinAlgError:
        sol, *_ = np.linalg.lstsq(K, r, rcond=None)
    y = x.copy()
    y[fixed] = value[fixed]
    y[free] = sol[:nf]
    ay = A @ y
    if (np.any(y < lbx - ACTIVE_TOL) or np.any(y > ubx + ACTIVE_TOL)
            or np.any(ay < lba - ACTIVE_TOL) or np.any(ay > uba + ACTIVE_TOL)
            or not np.all(np.isfinite(y))):
        return x
    return y


@dataclass(frozen=True)
class _Reduction:
    """The window with the joint variables eliminated: x[lam] = λ and, per frame t,
    w_t = W_t λ_t + w0_t (`reduce_joints`)."""

    M: dict[str, Vec]
    lam: NDArray[np.int64]  # indices of λ in x
    W: Vec  # (n, nw, nλ per frame)
    w0: Vec  # (n, nw)
    frame_rows: int  # the reduced rows per frame before the bounded joint variables' rows

    def full(self, y: Vec) -> Vec:
        n, nw, nl = self.W.shape
        X = np.empty((n, nl + nw))
        Y = y.reshape(n, nl)
        X[:, :nl] = Y
        X[:, nl:] = (self.W @ Y[:, :, None])[:, :, 0] + self.w0
        return X.ravel()


@functools.lru_cache(maxsize=64)
def _reduction_indices(m: int, n: int, n_obj: int, children: tuple[int, ...], extra: int = 0
                       ) -> tuple[NDArray[np.int64], ...]:
    """Indices of `reduce_joints` for m contacts, n frames, n_obj objects, the joints'
    children and `extra` rows per frame after the grip rows (torque caps, spring): λ in x
    (frame-major), and within a frame's rows the children's Newton–Euler rows and the
    others."""
    J = len(children)
    per, rows = 4 * m + JOINT_VARIABLES * J, 6 * n_obj + m + extra
    lam = (np.arange(n)[:, None] * per + np.arange(4 * m)).ravel()
    child = np.concatenate([6 * c + np.arange(6) for c in children])
    return lam, child, np.setdiff1d(np.arange(rows), child)


def _joint_map_inverse(C: Vec, chained: bool) -> Vec:
    """(n, 6J, 6J) C_t⁻¹ of `reduce_joints`' per-frame maps C_t. Without a chain (no joint's
    parent is another's child) C_t is block diagonal, each joint's block [I 0; S Q] (`_joint_maps`:
    S = [x_J − c]×, Q the orthonormal torque axes), so C_t⁻¹ is [I 0; −QᵀS Qᵀ] block by
    block; a chain's block-triangular C_t by LU (`np.linalg.inv`)."""
    if chained:
        return np.asarray(np.linalg.inv(C), dtype=np.float64)
    Ci = np.zeros_like(C)
    for s in range(0, C.shape[1], JOINT_VARIABLES):
        f, tq = slice(s, s + 3), slice(s + 3, s + JOINT_VARIABLES)
        Qt = C[:, tq, tq].transpose(0, 2, 1)
        Ci[:, f, f] = np.eye(3)
        Ci[:, tq, f] = -(Qt @ C[:, tq, f])
        Ci[:, tq, tq] = Qt
    return Ci


def reduce_joints(P: JointWindowProblem, M: dict[str, Vec]) -> _Reduction | None:
    """The window QP `M` (`assemble`) over the hand contacts' λ alone: each joint's six
    variables are fixed by its child's six Newton–Euler rows, [G_c  C] [λ; w] = b_c with C
    invertible ([I 0; [x_J − c]× axes], det ±1), so w = C⁻¹(b_c − G_c λ) is substituted into
    the objective (ρ‖w‖² becomes a quadratic in λ), the parent's and the grip rows, and the
    bounds of w (the friction torque's) become rows on λ. The same QP with 36 fewer variables
    and equality rows per joint and window: DAQP's set-up, most of its time here, shrinks
    with them. Every row, the joint variables' Hessian and C are block diagonal by frame
    (only Eq. 3 couples frames, and only the λ), so the substitution is made per frame: C_t
    is the (6J × 6J) map of frame t's joint variables in its children's rows (block
    triangular for a chain, a child that is another joint's parent). The reduced rows keep
    the full rows' order (frame-major, the children's left out), then the bounded joint
    variables' rows. None when an object is the child of two joints (then C is not square)."""
    children = tuple(jt.child for jt in P.joints)
    if not children or len(set(children)) < len(children):
        return None
    m, n = P.F.shape[0], P.n
    lam, child, other = _reduction_indices(m, n, P.R.shape[0], children,
                                           P.n_torque + int(P.spring is not None))
    A, H, g = M["a"], M["h"], M["g"]
    nl = 4 * m
    per = H.shape[0] // n
    rows = A.shape[0] // n
    tt = np.arange(n)
    Ab = A.reshape(n, rows, n, per)[tt, :, tt, :]  # (n, rows, per): each frame's block
    lba2, uba2 = M["lba"].reshape(n, rows), M["uba"].reshape(n, rows)
    C, G = Ab[:, child, nl:], Ab[:, child, :nl]  # (n, nw, nw), (n, nw, nl)
    Ci = _joint_map_inverse(C, any(jt.parent in children for jt in P.joints))
    W = -(Ci @ G)  # w_t = W_t λ_t + w0_t
    w0 = (Ci @ lba2[:, child, None])[:, :, 0]
    H4 = H.reshape(n, per, n, per)
    Hw = H4[tt, nl:, tt, nl:]  # (n, nw, nw): no joint term couples frames, none λ and w
    Wt = W.transpose(0, 2, 1)
    Hr = H4[:, :nl, :, :nl].reshape(n * nl, n * nl)  # a copy: H[λ][:, λ]
    Hr.reshape(n, nl, n, nl)[tt, :, tt, :] += Wt @ Hw @ W
    g2 = g.reshape(n, per)
    gr = (g2[:, :nl] + (Wt @ (g2[:, nl:] + (Hw @ w0[:, :, None])[:, :, 0])[:, :, None]
                        )[:, :, 0]).ravel()
    Ao = Ab[:, other]  # (n, ro, per)
    Aow = Ao[:, :, nl:]
    shift = (Aow @ w0[:, :, None])[:, :, 0]
    lbw = M["lbx"].reshape(n, per)[:, nl:]
    ubw = M["ubx"].reshape(n, per)[:, nl:]
    tb, ib = np.nonzero(np.isfinite(lbw) | np.isfinite(ubw))  # the friction torques
    ro, nb = other.size, tb.size
    Ar = np.zeros((n * ro + nb, n * nl))
    Ar[:n * ro].reshape(n, ro, n, nl)[tt, :, tt, :] = Ao[:, :, :nl] + Aow @ W
    Ar[n * ro:].reshape(nb, n, nl)[np.arange(nb), tb] = W[tb, ib]
    lba = np.concatenate([(lba2[:, other] - shift).ravel(), lbw[tb, ib] - w0[tb, ib]])
    uba = np.concatenate([(uba2[:, other] - shift).ravel(), ubw[tb, ib] - w0[tb, ib]])
    reduced = {"h": Hr, "g": gr, "a": Ar, "lba": lba, "uba": uba,
               "lbx": M["lbx"][lam], "ubx": M["ubx"][lam]}
    return _Reduction(reduced, lam, W, w0, ro)


LDP_WARM_TOL = 1e-12
"""A bound or row of the warm start within this (relative to 1 + |value|) of its limit
starts in DAQP's working set (`_solve_ldp`; DAQP's own `primal_start` takes the same set)."""

LDP_MODELS_KEPT = 16
"""`daqp.Model`s (one per problem size) kept per thread."""

_LDP_MODELS = threading.local()
"""Per thread: (variables, rows) -> the `daqp.Model` of `_solve_ldp` (its workspace)."""


def _solve_daqp(M: dict[str, Vec], start: Vec | None = None, block: int | None = None,
                frame_rows: int | None = None) -> tuple[Vec, bool, str]:
    """DAQP through its own Python interface (the λ fixed at zero removed), `start` (full
    length) its primal warm start (the initial active set: the constraints active there).
    First in its least-distance form with H factorised here (`_solve_ldp`); where that fails
    (H not positive definite to LAPACK, or DAQP's exit flag not 1) the dense form, where
    DAQP factorises H itself, as `window_qp.DaqpWindowQP` does below its least-distance
    size. `block`, `frame_rows`: `_solve_ldp`'s structure, used where no λ is removed."""
    import daqp

    from dexbot.planner.forces.window_qp import DAQP_EQUALITY, DAQP_INF, DAQP_OPTIONS

    lbx, ubx = M["lbx"], M["ubx"]
    keep = np.flatnonzero((lbx != 0.0) | (ubx != 0.0))
    every = keep.size == lbx.size  # no λ fixed at zero: no copies
    A = np.ascontiguousarray(M["a"] if every else M["a"][:, keep])
    bu = np.minimum(np.concatenate([ubx[keep], M["uba"]]), DAQP_INF)
    bl = np.maximum(np.concatenate([lbx[keep], M["lba"]]), -DAQP_INF)
    sense = np.where(bu == bl, DAQP_EQUALITY, 0).astype(np.intc)
    H = np.ascontiguousarray(M["h"] if every else M["h"][np.ix_(keep, keep)])
    g = np.ascontiguousarray(M["g"][keep])
    x0 = (None if start is None or start.size != lbx.size or not np.all(np.isfinite(start))
          else np.ascontiguousarray(start[keep]))
    x = np.zeros(len(lbx))
    y = (_solve_ldp(H, g, A, bu, bl, sense, x0, block, frame_rows) if every
         else _solve_ldp(H, g, A, bu, bl, sense, x0))
    if y is not None:
        x[keep] = y
        return x, True, "daqp exit flag 1 (least-distance form)"
    warm = {} if x0 is None else {"primal_start": x0}
    y, _, flag, _ = daqp.solve(H, g, A, bu, bl, sense,
                               **DAQP_OPTIONS, iter_limit=3 * keep.size + 50, **warm)
    x[keep] = y
    return x, flag == 1, f"daqp exit flag {flag}"


def _block_tridiagonal_inverse_factor(H: Vec, b: int, banded: bool = False) -> Vec | None:
    """R⁻¹ (upper triangular) of H = RᵀR for H block tridiagonal in b × b blocks (the reduced
    joint window: Eq. 3 couples consecutive frames only), by blocks: R is upper block
    bidiagonal, D_t = chol(H_tt − U_{t−1}ᵀU_{t−1}), U_t = D_t⁻ᵀ H_{t,t+1}, and R⁻¹ block row
    by block row from the last, X_tt = D_t⁻¹, X_{t,s} = −D_t⁻¹ U_t X_{t+1,s} (a third of
    the dense factorisation's and inversion's work). None if H has entries outside the
    block band (then the dense factorisation decides; `banded`: the caller built H on the
    band, the check is skipped) or is not positive definite."""
    nx = H.shape[0]
    if b <= 0 or nx % b or nx == b:
        return None
    n = nx // b
    H4 = H.reshape(n, b, n, b)
    if not banded:
        tt = np.arange(n)
        band = (np.count_nonzero(H4[tt, :, tt, :])
                + 2 * np.count_nonzero(H4[tt[:-1], :, tt[1:], :]))
        if band != np.count_nonzero(H):
            return None
    X = np.zeros((nx, nx))
    U = []
    S = H4[0, :, 0, :]
    for t in range(n):  # D_t⁻¹ on X's diagonal, U_t = D_t⁻ᵀ H_{t,t+1} by that inverse
        Dt, info = dpotrf(S, lower=0, clean=1)
        if info != 0:
            return None
        rows = slice(t * b, (t + 1) * b)
        X[rows, rows], info = dtrtri(Dt, lower=0)
        if info != 0:
            return None
        if t + 1 < n:
            Ut = X[rows, rows].T @ H4[t, :, t + 1, :]
            U.append(Ut)
            S = H4[t + 1, :, t + 1, :] - Ut.T @ Ut
    for t in range(n - 2, -1, -1):
        rows = slice(t * b, (t + 1) * b)
        X[rows, (t + 1) * b:] = -(X[rows, rows] @ U[t]) @ X[(t + 1) * b:(t + 2) * b, (t + 1) * b:]
    return X


def _solve_ldp(H: Vec, g: Vec, A: Vec, bu: Vec, bl: Vec, sense: NDArray[np.intc],
               start: Vec | None, block: int | None = None, frame_rows: int | None = None
               ) -> Vec | None:
    """min ½xᵀHx + gᵀx, bl ≤ [x; Ax] ≤ bu (`sense` as DAQP's) by DAQP in its least-distance
    form, z = Rx with H = RᵀR (R from LAPACK): min ½‖z‖² + (R⁻ᵀg)ᵀz subject to the bounds
    on [R⁻¹; AR⁻¹]z, the problem DAQP itself builds from a dense H, with its Cholesky
    factor, R⁻¹ and AR⁻¹ from LAPACK and BLAS instead of its own loops (bottle_twist's
    144 × 144 window: about half of DAQP's time), and the working set started at the
    constraints active at `start` (within `LDP_WARM_TOL`, as DAQP's `primal_start`). The
    `daqp.Model` is kept per size and thread. `frame_rows` (with `block`, from
    `reduce_joints`): H is block tridiagonal by construction and A's first n·frame_rows rows
    are block diagonal by frame (frame t's rows touch frame t's `block` variables only), so
    their AR⁻¹ is taken block by block (R⁻¹ is block upper triangular: a seventh of the
    dense product's work). None if H is not positive definite or DAQP does not report an
    optimum."""
    import daqp

    from dexbot.planner.forces.window_qp import DAQP_ACTIVE, DAQP_LOWER, DAQP_OPTIONS

    R_inv = (None if block is None
             else _block_tridiagonal_inverse_factor(H, block, banded=frame_rows is not None))
    if R_inv is None:
        R, info = dpotrf(H, lower=0, clean=1)
        if info != 0:
            return None
        R_inv, info = dtrtri(R, lower=0)  # the lower triangle stays R's: zero
        if info != 0:
            return None
    nx, na = H.shape[0], A.shape[0]
    L = np.empty((nx + na, nx))
    L[:nx] = R_inv
    if frame_rows is not None and block is not None and R_inv.shape[0] % block == 0:
        n, ro = nx // block, frame_rows
        AR = L[nx:]
        AR[:n * ro] = 0.0
        for t in range(n):  # rows of frame t: A_t (ro × block) times R⁻¹'s block row t
            rows, cols = slice(t * ro, (t + 1) * ro), slice(t * block, (t + 1) * block)
            np.matmul(A[rows, cols], R_inv[cols, t * block:], out=AR[rows, t * block:])
        np.matmul(A[n * ro:], R_inv, out=AR[n * ro:])
    else:
        np.matmul(A, R_inv, out=L[nx:])
    f = R_inv.T @ g
    if start is not None:
        r = np.concatenate([start, A @ start])
        tol = LDP_WARM_TOL * (1.0 + np.abs(r))
        mutable = sense == 0
        low = mutable & (np.abs(r - bl) <= tol)
        high = mutable & ~low & (np.abs(bu - r) <= tol)
        sense = sense.copy()
        sense[low] = DAQP_ACTIVE | DAQP_LOWER
        sense[high] = DAQP_ACTIVE
    models = getattr(_LDP_MODELS, "models", None)
    if models is None:
        models = _LDP_MODELS.models = {}
    settings = {**DAQP_OPTIONS, "eq_reduction": -1, "iter_limit": 3 * nx + 50}
    model = models.pop((nx, na), None)
    if model is None:
        if len(models) >= LDP_MODELS_KEPT:  # a long batch of varied tasks: bound the memory
            models.clear()
        model = daqp.Model()
        model.settings = settings
        flag, _ = model.setup(np.eye(nx), f, L, bu, bl, sense)
        model.settings = settings
    else:
        flag = model.update(f=f, A=L, bupper=bu, blower=bl, sense=sense)
    if flag < 0:  # a failed set-up: a fresh model next time
        return None
    z, _, exitflag, _ = model.solve()
    models[(nx, na)] = model
    if exitflag != 1:
        return None
    return R_inv @ np.asarray(z)


def _solve_conic(M: dict[str, Vec], solver: str) -> tuple[Vec, bool, str]:
    """A casadi conic plugin on the dense problem (the fallback)."""
    nx, na = M["a"].shape[1], M["a"].shape[0]
    key = (nx, na, solver)
    fun = _SOLVERS.get(key)
    if fun is None:
        opts: dict = {"error_on_fail": False}
        if solver == "highs":
            opts["highs"] = {"output_flag": False}
        fun = cs.conic("joint_window", solver, {"h": cs.Sparsity.dense(nx, nx),
                                                "a": cs.Sparsity.dense(na, nx)}, opts)
        _SOLVERS[key] = fun
    out = fun(**{k: cs.DM(v) for k, v in M.items()})
    stats = fun.stats()
    return (np.asarray(out["x"]).ravel(), bool(stats.get("success", False)),
            str(stats.get("return_status", "")))


def solve(P: JointWindowProblem, solver: str = "daqp", start: Vec | None = None
          ) -> JointWindowResult:
    """Solve the window; `success` only if the solver succeeded and every object's
    Newton–Euler rows hold to `ACCEPT_RTOL` relative to 1 + max|b|. The KKT polish runs only
    where the solver's point misses an equality row by more than `EXACT_TOL`. `start`: a
    warm start for DAQP (`shifted_start`; ignored where its size does not fit)."""
    axes, RF = _joint_axes(P), P.bases_world()
    M = assemble(P, axes, RF)
    red = reduce_joints(P, M) if solver == "daqp" else None
    if red is not None:
        y, ok, status = _solve_daqp(red.M, None if start is None or start.size != M["g"].size
                                    else start[red.lam], 4 * P.F.shape[0],  # λ per frame
                                    red.frame_rows)
        x = red.full(y)
    elif solver == "daqp":
        x, ok, status = _solve_daqp(M, start)
    else:
        x, ok, status = _solve_conic(M, solver)
    eq = M["lba"] == M["uba"]
    if not (np.isfinite(x).all()
            and float(np.max(np.abs((M["a"] @ x)[eq] - M["lba"][eq]), initial=0.0)) <= EXACT_TOL):
        x = polish(M, x)
    m, n, J, n_obj = P.F.shape[0], P.n, len(P.joints), P.R.shape[0]
    per = 4 * m + JOINT_VARIABLES * J
    Xc = x.reshape(n, per).copy()  # x with λ clipped at 0 (the forces applied)
    np.maximum(Xc[:, :4 * m], 0.0, out=Xc[:, :4 * m])
    lam = Xc[:, :4 * m].reshape(n, m, 4).transpose(1, 0, 2).copy()
    f_world = (RF @ lam[:, :, :, None])[:, :, :, 0]
    W = x.reshape(n, per)[:, 4 * m:].reshape(n, J, JOINT_VARIABLES).transpose(1, 0, 2)
    wrench = np.concatenate([W[:, :, :3], (axes @ W[:, :, 3:, None])[:, :, :, 0]], axis=2)
    rows = (M["a"] @ Xc.ravel()).reshape(n, -1)
    balance = rows[:, :6 * n_obj].reshape(n, n_obj, 6) - P.b.transpose(1, 0, 2)
    residual = np.abs(balance).max(axis=2).T
    scale = 1.0 + float(np.max(np.abs(P.b)))
    ok = ok and float(residual.max(initial=0.0)) <= ACCEPT_RTOL * scale
    if P.spring is not None:  # the half-body row, the frame's last
        ok = ok and float(np.max(np.abs(rows[:, -1] - P.spring.rhs))) <= ACCEPT_RTOL * (
            1.0 + float(np.max(np.abs(P.spring.rhs))))
    return JointWindowResult(ok, lam, f_world, wrench, W[:, :, 5].copy(), residual, status, x,
                             RF)


def shifted_start(x: Vec, n: int, shift: int) -> Vec:
    """A window's solution `x` (n frames, frame-major) moved `shift` frames on: the later
    frames first, the last frame repeated (DAQP's warm start for the next window)."""
    X = x.reshape(n, -1)
    return np.concatenate([X[shift:], np.repeat(X[-1:], min(shift, n), axis=0)]).ravel()


_LPS: dict[tuple[int, int], cs.Function] = {}


def frame_lp(P: JointWindowProblem, length_m: Vec) -> tuple[bool, float, Vec, Vec]:
    """The elastic feasibility LP of §4.3 on a one-frame window of several objects (P.n = 1):
    the rows of `assemble` with slack on every object's Newton–Euler rows (and on the spring's
    half-body row, weighed as a force),

        min Σ_o w_o·(s_o⁺ + s_o⁻)  s.t.  A [λ; w_J] + s⁺ − s⁻ = b  (each object's Eq. 1),
        f_min ≤ Σλ ≤ f_max, λ ≥ 0, the joints' friction-torque bounds,

    with w_o = (1, 1, 1, 1/L_o, 1/L_o, 1/L_o) weighing object o's torque slack as a force at
    its length L_o [m] (`length_m`, one per object). The optimum is 0 exactly when the frame
    is feasible. Returns (solved, optimum, unbalanced wrench (n_obj, 6) [N, N·m], λ (m, 4))."""
    if P.n != 1:
        raise ValueError(f"frame_lp needs a one-frame window, found n = {P.n}")
    M = assemble(P)
    n_obj, m = P.R.shape[0], P.F.shape[0]
    A = M["a"]
    na, nx = A.shape
    r = 6 * n_obj + int(P.spring is not None)
    slack = np.zeros((na, r))
    slack[:6 * n_obj, :6 * n_obj] = np.eye(6 * n_obj)
    if P.spring is not None:  # the spring's row, the frame's last, weighed as a force
        slack[-1, -1] = 1.0
    L = np.hstack([A, slack, -slack])
    w = np.concatenate([np.r_[1.0, 1.0, 1.0, 3 * [1.0 / max(float(ln), 1e-3)]]
                        for ln in length_m] + [np.ones(r - 6 * n_obj)])
    key = (na, nx)
    fun = _LPS.get(key)
    if fun is None:
        fun = cs.conic("joint_frame_lp", "highs",
                       {"a": cs.Sparsity.dense(na, nx + 2 * r),
                        "h": cs.Sparsity(nx + 2 * r, nx + 2 * r)},
                       {"error_on_fail": False, "highs": {"output_flag": False}})
        _LPS[key] = fun
    out = fun(a=cs.DM(L), g=cs.DM(np.concatenate([np.zeros(nx), w, w])),
              lba=cs.DM(M["lba"]), uba=cs.DM(M["uba"]),
              lbx=cs.DM(np.concatenate([M["lbx"], np.zeros(2 * r)])),
              ubx=cs.DM(np.concatenate([M["ubx"], np.full(2 * r, np.inf)])))
    ok = bool(fun.stats().get("success", False))
    x = np.asarray(out["x"]).ravel()
    unbalanced = (x[nx:nx + 6 * n_obj] - x[nx + r:nx + r + 6 * n_obj]).reshape(n_obj, 6)
    return ok, float(np.asarray(out["cost"]).ravel()[0]), unbalanced, \
        x[:4 * m].reshape(m, 4).copy()
