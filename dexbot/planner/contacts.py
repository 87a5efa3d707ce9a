"""Hand–object contacts: the `Contact` record shared by force planning and hand synthesis, and
the detection of the initial contacts from the grasp pose (Liu 2009, §3).

A contact pairs a point h on a hand link (link frame) with a point p on the object (object frame).
Its `normal` is the object's outward surface normal at p (object frame), so the hand's normal
force pushes along `push = -normal`. The friction basis of the contact is
`friction.static_basis(push, μ, tangent)` in the object frame (rotate by the object's R for the
world): the planner's λ and the synthesis' B(p)λ then mean the same force.

Contact state (§4.1): `state` is static unless the hand synthesis found the contact sliding at
the last synthesised frame; then it sets `state=ContactState.SLIDING` and `slip_direction`, and
the force planner models only the first force of its next window as sliding (one basis vector
push + μ slip_direction); the later frames of the window are static.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize, minimize_scalar

from dexbot.errors import TaskError
from dexbot.planner.friction import default_tangent
from dexbot.robot.tree import link_poses

if TYPE_CHECKING:
    from dexbot.robot import ContactSurface, Hand
    from dexbot.task.model import Task
    from dexbot.task.shapes import Shape

Vec = NDArray[np.float64]



class ContactState(str, enum.Enum):
    """State of a hand contact (§4.1), as the synthesis left it; its value is what plan files
    record."""

    STATIC = "static"
    SLIDING = "sliding"


@dataclass(frozen=True, eq=False)
class Contact:
    """One hand–object contact.

    Attributes:
        id: stable identity across frames (the planner matches previous forces by it).
        link: the hand link h is fixed to (URDF link name).
        h: contact point on the hand, link frame [m].
        p: contact point on the object, object frame [m].
        normal: outward unit normal of the object surface at p, object frame.
        tangent: unit reference tangent (object frame, ⟂ normal) fixing the friction pyramid's
            orientation; chosen along the world vertical when the contact is made.
        surface: name of the hand `ContactSurface` h lies on ("" if unknown).
        state: static or sliding (set by the hand synthesis, see the module docstring).
        slip_direction: for a sliding contact, the unit tangent (object frame) along which the
            hand point moves relative to the object surface; the kinetic friction force on the
            object points the same way (the hand drags the object surface along).
        is_added: True for a contact added by §4.3 (not present in the grasp).
        added_frame: frame at which §4.3 added it (None for initial contacts).
        established_frame: first frame at which the contact carries force. For an added
            contact the synthesis closes the gap with a receding slack that reaches zero here.
        gap_m: distance between h and p when the contact was made (≤ tolerance for detected
            contacts; possibly larger for added ones, which the synthesis then closes) [m].
    """

    id: str
    link: str
    h: Vec
    p: Vec
    normal: Vec
    tangent: Vec
    surface: str = ""
    state: ContactState = ContactState.STATIC
    slip_direction: Vec | None = None
    is_added: bool = False
    added_frame: int | None = None
    established_frame: int = 0
    gap_m: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.state, ContactState):
            raise ValueError(f"contact {self.id}: state must be a ContactState (static or "
                             f"sliding), found {self.state!r}")
        if self.state is ContactState.SLIDING and self.slip_direction is None:
            raise ValueError(f"contact {self.id}: a sliding contact needs a slip_direction")

    @property
    def push(self) -> Vec:
        """Direction of the normal force on the object, object frame (= -normal)."""
        return -np.asarray(self.normal, dtype=float)

    def active(self, frame: int) -> bool:
        """True if the contact carries force at `frame`."""
        return frame >= self.established_frame

    def updated(self, **changes: object) -> Contact:
        """A copy with some fields replaced, e.g. after the hand synthesis moved the contact:
        `c.updated(h=h_new, p=p_new, state=ContactState.SLIDING, slip_direction=d)`.

        As `dataclasses.replace` (unknown fields refused, `__post_init__`'s checks run), without
        its field-by-field `__init__` (the loop updates every contact every frame: 3.6 → 1.2 µs)."""
        unknown = changes.keys() - _CONTACT_FIELDS
        if unknown:
            raise TypeError(f"Contact.updated: no field(s) {sorted(unknown)}; expected some of "
                            f"{sorted(_CONTACT_FIELDS)}")
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.__dict__.update(changes)
        new.__post_init__()
        return new


_CONTACT_FIELDS = frozenset(f.name for f in dataclasses.fields(Contact))


# -- geometry helpers ---------------------------------------------------------------------------
def _surface_object_distance(
    surface: ContactSurface, R_so: Vec, x_so: Vec, shape: Shape
) -> tuple[float, Vec, Vec]:
    """Signed distance between a hand surface and the object, and the closest pair.

    The surface's pose in the object frame is (R_so, x_so) (geom frame). The surface is its core
    (point, segment, or solid box) swollen by a radius; the object's signed distance is convex,
    so its minimum over the core (minus the radius) is the distance when they are apart and
    minus the depth of the deepest hand point when they overlap. A tiny pull towards the core's
    centre picks the middle of a flat contact patch. Returns (distance [m], hand point, object
    point), the points in the object frame.
    """
    size = surface.size
    pull = 1e-3  # [1/m]: moves the optimum by < 1e-7 m on these sizes, breaks ties

    def along(u: Vec) -> Vec:
        return x_so + R_so @ u

    if surface.kind == "sphere":
        core = x_so.copy()
        radius = float(size[0])
    elif surface.kind == "capsule":
        half = float(size[1])
        axis = R_so[:, 2]

        def f1(s: float) -> float:
            return shape.signed_distance(x_so + s * axis) + pull * s * s

        res = minimize_scalar(f1, bounds=(-half, half), method="bounded",
                              options={"xatol": 1e-10})
        s_best = float(res.x)
        for s in (-half, half):  # bounded Brent never evaluates the ends exactly
            if f1(s) < f1(s_best):
                s_best = s
        core = x_so + s_best * axis
        radius = float(size[0])
    else:  # box: minimise over the solid box in its own coordinates
        h = np.asarray(size, dtype=float)
        u0 = np.clip(R_so.T @ (-x_so), -h, h)

        def f3(u: Vec) -> tuple[float, Vec]:
            x = along(u)
            return (shape.signed_distance(x) + pull * float(u @ u),
                    R_so.T @ shape.normal(x) + 2 * pull * u)

        best = None
        starts = [u0, np.zeros(3)]
        for start in starts:
            res = minimize(f3, start, jac=True, method="L-BFGS-B",
                           bounds=list(zip(-h, h, strict=True)),
                           options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 500})
            if best is None or res.fun < best.fun:
                best = res
        assert best is not None
        core = along(best.x)
        radius = 0.0
    d_core = shape.signed_distance(core)
    n = shape.normal(core)
    hand_point = core - radius * n
    object_point = shape.closest_point(core)
    return d_core - radius, hand_point, object_point


@dataclass(frozen=True)
class SurfaceDistance:
    """Distance of one hand surface to the object (diagnostics of `detect_contacts`)."""

    surface: str
    link: str
    distance_m: float
    exact: bool = True  # False: only a lower bound (the surface is far from the object)


def surface_distances(
    hand: Hand, task: Task, q: Vec | None = None, frame: int = 0
) -> tuple[list[SurfaceDistance], list[tuple[ContactSurface, Vec, Vec, float]]]:
    """Signed distance [m] of every hand surface to the object at joint angles q (default the
    grasp) and the object pose of `frame`; also the closest pairs (surface, h_link, p_obj, d)."""
    q = task.grasp_vector(hand.joint_names) if q is None else np.asarray(q, dtype=float)
    poses = link_poses(hand, q, task.base_matrix())
    R_o, c_o = task.object_pose_world(frame)
    shape = task.object.shape
    reach = float(np.linalg.norm(shape.half_extents_m()))
    rows, pairs = [], []
    for s in hand.contact_surfaces:
        R_l, x_l = poses[s.link]
        R_so = R_o.T @ R_l @ s.rot
        x_so = R_o.T @ (R_l @ s.pos + x_l - c_o)
        # A lower bound from bounding spheres: farther than 2 cm for sure, skip the minimisation.
        bound = float(np.linalg.norm(x_so)) - reach - float(np.linalg.norm(s.size))
        if bound > 0.02:
            rows.append(SurfaceDistance(s.name, s.link, bound, exact=False))
            continue
        d, h_obj, p_obj = _surface_object_distance(s, R_so, x_so, shape)
        h_link = R_l.T @ (R_o @ h_obj + c_o - x_l)
        rows.append(SurfaceDistance(s.name, s.link, d))
        pairs.append((s, h_link, p_obj, d))
    return rows, pairs


def make_contact(
    id: str, link: str, h_link: Vec, p_obj: Vec, shape: Shape, R_obj: Vec, **fields: object
) -> Contact:
    """A Contact at object point p_obj with the object's normal there and a tangent along the
    world vertical (projected), given the object's world rotation R_obj."""
    normal = shape.normal(p_obj)
    up_obj = np.asarray(R_obj, dtype=float).T @ np.array([0.0, 0.0, 1.0])
    tangent = default_tangent(-normal, up=up_obj)
    return Contact(id=id, link=link, h=np.asarray(h_link, dtype=float),
                   p=np.asarray(p_obj, dtype=float), normal=normal, tangent=tangent,
                   **fields)  # type: ignore[arg-type]


def detect_contacts(
    hand: Hand, task: Task, q: Vec | None = None, tolerance_m: float | None = None
) -> list[Contact]:
    """The hand–object contacts of the grasp (§3): every hand surface within `tolerance_m`
    (default the task's `planner.contact_tolerance_m`) of the object at frame 0 gives one
    contact at its closest pair.

    Raises:
        TaskError: if the grasp is outside the hand's joint limits, touches nothing, or some
            surface penetrates the object deeper than the tolerance.
    """
    task.check_hand(hand)
    tol = task.planner.contact_tolerance_m if tolerance_m is None else float(tolerance_m)
    rows, pairs = surface_distances(hand, task, q)
    deep = [(s.name, d) for s, _, _, d in pairs if d < -tol]
    if deep:
        worst = min(deep, key=lambda x: x[1])
        raise TaskError(
            f"{task._where()}the grasp penetrates the object: surface(s) "
            f"{[f'{n} by {-d * 1e3:.2f} mm' for n, d in deep]} (deepest {worst[0]}); "
            f"expected at most the contact tolerance {tol * 1e3:.2f} mm"
        )
    R_o, _ = task.object_pose_world(0)
    contacts = [
        make_contact(s.name, s.link, h, p, task.object.shape, R_o, surface=s.name, gap_m=d)
        for s, h, p, d in pairs
        if d <= tol
    ]
    if not contacts:
        closest = min(rows, key=lambda r: r.distance_m)
        at = "" if closest.exact else "more than "
        raise TaskError(
            f"{task._where()}the grasp touches nothing: no hand surface is within "
            f"{tol * 1e3:.2f} mm of the object; the closest is {closest.surface} "
            f"({closest.link}) at {at}{closest.distance_m * 1e3:.2f} mm"
        )
    return contacts
