"""From a grasp spec to a complete task: `dexbot grasp SPEC.yaml -o TASK.yaml`.

    result = make_grasp(spec)         # a parsed GraspSpec, or a spec mapping
    result.task                       # the task mapping (what TASK.yaml reads back as)
    result.text                       # the task YAML
    make_task(spec_dict) -> dict      # the same, for programs (batch sweeps, bimanual)

Steps: the spec's object and hand are read as the task loader reads them (errors name the spec
file); each requested contact becomes a hand surface patch and an object patch; the inverse
kinematics (`dexbot.grasp.ik`) finds joint angles with every contact tangent from outside,
within the joint limits (and, for a fitted surface, inside its cone of normals). The grasp is
then checked as the planner and the simulation will see it:

  * the planner's contact surfaces (`dexbot.planner.contacts.surface_distances`): every other
    hand surface must stay farther from the object than the contact tolerance (else the planner
    would take it for a contact, or a penetration);
  * MuJoCo's collision of the hand's own geometry (meshes as their convex hulls) placed as the
    simulated scene places it, with the object: no other geom may penetrate the object, and no
    two links each other (the scene's self-collision filter applies).

A link found too close gets a separation row at its deepest point, and the IK is solved again
(a few rounds at most). The result is checked once more with the planner's own contact detection
(`detect_contacts`), which must find exactly the requested contacts. Failures say which link,
how far and which joint limit.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dexbot.errors import ConfigError, TaskError
from dexbot.grasp.ik import GraspContact, GraspError, GraspSolution, Separation, solve_grasp
from dexbot.grasp.spec import BOX_FACES, CYLINDER_FACES, ContactRequest, GraspSpec, parse_spec
from dexbot.grasp.writer import Commented, Computed, plain, task_text
from dexbot.paths import hardware_dir
from dexbot.planner.contacts import Contact, detect_contacts, surface_distances
from dexbot.planner.patches import Patch, object_patch, patch_from_surface
from dexbot.robot import ContactSurface, Hand
from dexbot.robot.tree import link_poses
from dexbot.task import Task, task_from_dict
from dexbot.task.loader import Reader

if TYPE_CHECKING:
    from dexbot.task.shapes import Shape

Vec = NDArray[np.float64]

SEPARATION_MARGIN_M = 5e-4
"""How much farther than the contact tolerance a link found too close is pushed [m]."""
HULL_AGREEMENT_M = 1e-4
"""Where a contact on a fitted surface may be: the fitted surface and the mesh's hull (what the
simulation collides) agree to this [m] in the contact's normal direction."""
MAX_ROUNDS = 8
"""Most IK solves while links are being pushed off the object or each other."""
_GRASP_KEYS = ("free_position",)
PLANNER_NOTES = {
    "friction_margin": "hand-contact forces planned inside μ·{v} (configs/README.md)",
    "min_normal_force_N": "every hand contact carries at least {v} N",
    "motion_weight": "Eq. 8 + {v}·Σ(q − q_prev)² in the hand synthesis",
    "joint_torque_limits": "forces planned within the servos' torque caps",
}
"""Comments the task file gets on the planner's opt-in keys."""


@dataclass(frozen=True)
class ContactReport:
    """One made contact, as the planner and the simulation see it.

    Attributes:
        link, surface: the hand link and its contact surface.
        face: the object patch (e.g. "+z", "rim").
        p_obj: contact point on the object, object frame [m].
        h_link: contact point on the link, link frame [m].
        gap_m: the planner's signed distance of the surface (0: tangent; the clearance for a
            link held off) [m].
        sim_gap_m: MuJoCo's signed distance between the link's own collision geom (a mesh's
            hull for a fitted surface) and the object [m]; None where it is not a geom.
        cone_deg: angle of the hand normal from a fitted surface's tip axis [°] (None: not fit).
    """

    link: str
    surface: str
    face: str
    p_obj: Vec
    h_link: Vec
    gap_m: float
    sim_gap_m: float | None
    cone_deg: float | None
    clearance_m: float = 0.0


@dataclass
class GraspResult:
    """What `make_grasp` made (module docstring)."""

    spec: GraspSpec
    hand: Hand
    task: dict
    text: str
    solution: GraspSolution
    contacts: list[ContactReport]
    rounds: int
    notes: list[str] = field(default_factory=list)
    wrapped: dict = field(default_factory=dict, repr=False)

    def summary(self) -> str:
        """A few lines: the contacts made, how the simulation will see them, joint margins."""
        lines = [f"grasp {self.spec.name}: {len(self.contacts)} contact(s) on {self.hand.name}, "
                 f"IK in {self.rounds} round(s)"]
        for c in self.contacts:
            sim = ("" if c.sim_gap_m is None else
                   f", simulated geometry {c.sim_gap_m * 1e3:+.2f} mm")
            cone = "" if c.cone_deg is None else f", normal {c.cone_deg:.0f}° off its tip axis"
            what = (f"held {c.clearance_m * 1e3:g} mm off" if c.clearance_m else "touches")
            lines.append(
                f"  {c.link} ({c.surface}) {what} {c.face} at object "
                f"[{', '.join(f'{v * 1e3:.1f}' for v in c.p_obj)}] mm: gap "
                f"{c.gap_m * 1e3:+.3f} mm{sim}{cone}")
        lines += [f"  {n}" for n in self.notes]
        return "\n".join(lines)


# -- geometry helpers -----------------------------------------------------------------------------
def _face_point(shape: Shape, face: str, where: str, spec: GraspSpec) -> Vec:
    """A point on the named patch of the object (its centre)."""
    kind = getattr(shape, "kind", "")
    if kind == "box":
        if face not in BOX_FACES:
            raise _error(spec, where, f"a box's faces are {list(BOX_FACES)}, found {face!r}")
        axis = "xyz".index(face[1])
        p = np.zeros(3)
        p[axis] = (1.0 if face[0] == "+" else -1.0) * float(shape.half[axis])  # type: ignore[attr-defined]
        return p
    if kind == "cylinder":
        if face not in CYLINDER_FACES:
            raise _error(spec, where, f"a cylinder's patches are {list(CYLINDER_FACES)}, "
                                      f"found {face!r}")
        if face == "rim":
            return np.array([float(shape.radius_m), 0.0, 0.0])  # type: ignore[attr-defined]
        h = float(shape.height_m) / 2  # type: ignore[attr-defined]
        return np.array([0.0, 0.0, h if face == "+z" else -h])
    if face != "surface":
        raise _error(spec, where, f"a {kind} has one smooth patch, 'surface'; found {face!r}")
    return np.asarray(shape.closest_point(np.array([1.0, 0.0, 0.0])), float)


def _face_name(shape: Shape, p: Vec) -> str:
    kind = getattr(shape, "kind", "")
    if kind == "box":
        half = np.asarray(getattr(shape, "half"), dtype=float)  # noqa: B009 (a Box)
        axis = int(np.argmax(np.abs(p) / half))
        return ("+" if p[axis] >= 0 else "-") + "xyz"[axis]
    if kind == "cylinder":
        n = shape.surface_normal(p)
        if abs(n[2]) > 0.5:
            return "+z" if n[2] > 0 else "-z"
        return "rim"
    return "surface"


def _face_corners(shape: Shape, face: str, where: str, spec: GraspSpec) -> list[Vec]:
    if getattr(shape, "kind", "") != "box" or face not in BOX_FACES:
        raise _error(spec, where, f"object_face: expected one of {list(BOX_FACES)} of a box "
                                  f"object, found {face!r} on a {getattr(shape, 'kind', '?')}")
    half = np.asarray(getattr(shape, "half"), dtype=float)  # noqa: B009 (a Box)
    axis = "xyz".index(face[1])
    b, c = (a for a in range(3) if a != axis)
    out = []
    for sc in (-1.0, 1.0):
        for sb in (-1.0, 1.0):
            p = np.zeros(3)
            p[axis] = (1.0 if face[0] == "+" else -1.0) * half[axis]
            p[b], p[c] = sb * half[b], sc * half[c]
            out.append(p)
    return out


def _error(spec: GraspSpec, where: str, message: str) -> TaskError:
    return TaskError(f"{spec.source}: {where}: {message}")


def _quat(R: Vec) -> list[float]:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return [float(w), float(x), float(y), float(z)]


# -- contacts -------------------------------------------------------------------------------------
@dataclass
class _Setup:
    request: ContactRequest
    surface: ContactSurface
    contact: GraspContact
    face: str


def _hull_points(hand: Hand, surface: ContactSurface) -> Vec:
    """The points of the geom a surface was fitted to (link frame) that are the support in some
    direction of the surface's cone of normals (and 10° beyond): all the hull that can touch."""
    from dexbot.robot.mesh_fit import _fibonacci
    from dexbot.robot.surfaces import geom_points

    points = geom_points(hand.mj_model, surface.geom)
    assert points is not None
    dirs = _fibonacci(20000)
    if surface.normal_axis is not None:
        cone = min(180.0, surface.normal_cone_deg + 10.0)
        dirs = dirs[dirs @ surface.normal_axis >= math.cos(math.radians(cone))]
    return np.asarray(points[np.unique(np.argmax(dirs @ points.T, axis=1))])


def _fingertip_links(hand: Hand) -> list[str]:
    """The link carrying each fingertip frame (itself, or the nearest ancestor with a smooth
    contact surface)."""
    parent = hand.link_parent
    out = []
    for tip in hand.servo_map.fingertips:
        link = tip
        while link and not any(s.smooth for s in hand.surfaces_of(link)):
            link = parent.get(link, "")
        if link and link not in out:
            out.append(link)
    return out


def _nearest_surface(hand: Hand, link: str, poses: dict, R_o: Vec, o: Vec, shape: Shape,
                     name: str | None, where: str, spec: GraspSpec, near_obj: Vec | None
                     ) -> tuple[ContactSurface, Vec, Vec]:
    """(surface, its point nearest the object target (link frame), the object target (object
    frame)) for a link: the named surface, else its smooth surfaces first, the one nearest."""
    surfaces = hand.surfaces_of(link)
    if not surfaces:
        with_surfaces = sorted({s.link for s in hand.contact_surfaces})
        raise _error(spec, f"{where}.link", f"{link!r} has no contact surfaces; links that "
                                            f"have: {with_surfaces}")
    if name is not None:
        surfaces = [s for s in surfaces if s.name == name]
        if not surfaces:
            raise _error(spec, f"{where}.surface", f"{link!r} has no surface {name!r}; it has "
                         f"{[s.name for s in hand.surfaces_of(link)]}")
    smooth = [s for s in surfaces if s.smooth]
    candidates = smooth or surfaces
    R_l, x_l = poses[link]
    best = None
    for s in candidates:
        if near_obj is None:  # automatic: the object point nearest the surface's centre
            centre_obj = R_o.T @ (R_l @ s.pos + x_l - o)
            target = np.asarray(shape.closest_point(centre_obj), float)
        else:
            target = near_obj
        x_link = R_l.T @ (R_o @ target + o - x_l)
        h = s.closest_point(x_link)
        d = float(np.linalg.norm(R_l @ h + x_l - (R_o @ target + o)))
        if best is None or d < best[0]:
            best = (d, s, h, target)
    assert best is not None
    return best[1], best[2], best[3]


def _setups(spec: GraspSpec, hand: Hand, shape: Shape, R_o: Vec, o: Vec, q_nom: Vec
            ) -> list[_Setup]:
    poses = link_poses(hand, q_nom)
    requests = spec.contacts
    if requests is None:
        requests = _auto_requests(spec, hand, shape, R_o, o, poses)
    out = []
    seen = set()
    for req in requests:
        where = req.where or "grasp.contacts"
        if req.link not in hand.urdf.links:
            known = sorted({s.link for s in hand.contact_surfaces})
            raise _error(spec, f"{where}.link", f"{req.link!r} is not a link of "
                                                f"{hand.urdf.path.name}; links with contact "
                                                f"surfaces: {known}")
        if req.link in seen:
            raise _error(spec, f"{where}.link", f"{req.link!r} is requested twice; expected "
                                                "one contact per link")
        seen.add(req.link)
        target = req.target_m
        if target is None and req.face is not None:
            target = _face_point(shape, req.face, f"{where}.face", spec)
        surface, h0, target = _nearest_surface(hand, req.link, poses, R_o, o, shape,
                                               req.surface, where, spec, target)
        face = req.face or _face_name(shape, shape.closest_point(target))
        p_face = _face_point(shape, face, f"{where}.face", spec)
        obj_patch = object_patch(shape, p_face)
        hand_point = req.hand_point_m if req.hand_point_m is not None else h0
        hand_patch: Patch = patch_from_surface(surface, hand_point)
        axis, cos = None, -1.0
        if surface.normal_axis is not None and surface.normal_cone_deg < 180:
            axis, cos = surface.normal_axis, math.cos(math.radians(surface.normal_cone_deg))
        hull = None
        if surface.source == "fit" and not req.clearance_m:
            hull = _hull_points(hand, surface)
        contact = GraspContact(
            link=req.link, hand_patch=hand_patch, object_patch=obj_patch,
            target=np.asarray(target, float),
            hand_target=None if req.hand_point_m is None else np.asarray(req.hand_point_m, float),
            exact_axes=req.exact, clearance=req.clearance_m, normal_axis=axis, normal_cos=cos,
            hull_points=hull, hull_tol=HULL_AGREEMENT_M if hull is not None else 0.0)
        out.append(_Setup(req, surface, contact, face))
    return out


def _auto_requests(spec: GraspSpec, hand: Hand, shape: Shape, R_o: Vec, o: Vec, poses: dict
                   ) -> tuple[ContactRequest, ...]:
    links = _fingertip_links(hand)
    if not links:
        raise _error(spec, "grasp.contacts", f"auto: {hand.name} names no fingertip frames "
                                             "with smooth contact surfaces (servo map "
                                             "fingertips); list the contacts instead")
    n = spec.fingertips or len(links)
    if n > len(links):
        raise _error(spec, "grasp.fingertips", f"expected at most {len(links)} (the fingertips "
                                               f"of {hand.name}: {links}), found {n}")
    dist = []
    for link in links:
        R_l, x_l = poses[link]
        s = next(x for x in hand.surfaces_of(link) if x.smooth)
        c = R_o.T @ (R_l @ s.pos + x_l - o)
        dist.append(float(shape.signed_distance(c)))
    chosen = [links[i] for i in np.argsort(dist)[:n]]
    return tuple(ContactRequest(link=link, where=f"grasp.contacts (auto: {link})")
                 for link in chosen)


# -- the task mapping -----------------------------------------------------------------------------
@dataclass
class _Frame:
    """The fixed quantities of one spec: base rotation, object rotation (base frame), shape."""

    R_b: Vec
    base_given: Vec | None
    R_o: Vec
    o_guess: Vec
    shape: Shape
    tolerance: float
    object_frame: str
    traj_frame: str


def _base_position(spec: GraspSpec, f: _Frame, o: Vec) -> Vec:
    if f.base_given is not None:
        return f.base_given
    assert spec.place is not None
    if spec.place.object_face is not None:
        point = _face_point(f.shape, spec.place.object_face, "hand.place.object_face", spec)
    else:
        point = np.asarray(spec.place.object_point_m, float)
    in_base = o + f.R_o @ point
    return np.asarray(spec.place.world_point_m, float) - f.R_b @ in_base


def _keyframes(spec: GraspSpec, raw: Any, p0: Vec, R0: Vec) -> Any:
    """The spec's keyframes with the relative forms (offset_m, rotation, pivot_m) turned into
    positions and orientations, in the trajectory's frame (p0, R0: the grasp pose there)."""
    if not isinstance(raw, list):
        return raw
    r = Reader(spec.source)
    out = []
    for i, kf in enumerate(raw):
        if not isinstance(kf, dict) or not ({"offset_m", "rotation", "pivot_m"} & set(kf)):
            out.append(kf)
            continue
        where = f"trajectory.keyframes[{i}]"
        if {"position_m", "orientation"} & set(kf):
            raise r.fail(where, "expected position_m/orientation or offset_m/rotation/pivot_m, "
                                "not both")
        new = {k: v for k, v in kf.items() if k not in ("offset_m", "rotation", "pivot_m")}
        R_rel = np.eye(3)
        if "rotation" in kf:
            w, x, y, z = r.orientation(kf["rotation"], f"{where}.rotation")
            R_rel = Rotation.from_quat([x, y, z, w]).as_matrix()
        R = R0 @ R_rel
        if "offset_m" in kf or "pivot_m" in kf:
            offset = r.position(kf.get("offset_m", [0, 0, 0]), f"{where}.offset_m")
            pivot = r.position(kf.get("pivot_m", [0, 0, 0]), f"{where}.pivot_m")
            new["position_m"] = Computed(p0 + offset + R0 @ pivot - R @ pivot, 6)
        if "rotation" in kf:
            new["orientation"] = {"quat_wxyz": Computed(_quat(R), 9)}
        out.append(new)
    return out


def _environment(spec: GraspSpec, raw: Any, shape: Shape) -> Any:
    if not isinstance(raw, list):
        return raw
    out = []
    for i, e in enumerate(raw):
        if not isinstance(e, dict) or "object_face" not in e:
            out.append(e)
            continue
        where = f"environment[{i}]"
        if "points_m" in e:
            raise _error(spec, where, "expected points_m or object_face, not both")
        corners = _face_corners(shape, e["object_face"], f"{where}.object_face", spec)
        new: dict[str, Any] = {}
        for k, v in e.items():
            if k == "object_face":
                new["points_m"] = Commented(Computed([c.tolist() for c in corners], 6),
                                            f"object frame: the corners of face {v}")
            else:
                new[k] = v
        out.append(new)
    return out


def _task_mapping(spec: GraspSpec, hand_name: str, f: _Frame, sol: GraspSolution,
                  names: list[str]) -> dict:
    """The complete task (with `Computed` wrappers for the solved numbers)."""
    raw = spec.raw
    o = np.asarray(sol.object_pos, float)
    t_b = _base_position(spec, f, o)
    task: dict[str, Any] = {"name": spec.name}
    if spec.description:
        task["description"] = spec.description
    hand_raw = raw["hand"]
    hand: dict[str, Any] = {"name": hand_name,
                            "base_position_m": (hand_raw["base_position_m"]
                                                if "base_position_m" in hand_raw
                                                else Computed(t_b, 6))}
    if "base_orientation" in hand_raw:
        hand["base_orientation"] = hand_raw["base_orientation"]
    if isinstance(hand_raw.get("wrist"), dict):  # keyframes relative to the base at the grasp
        hand["wrist"] = {k: (_keyframes(spec, v, np.asarray(t_b, float), f.R_b)
                             if k == "keyframes" else v) for k, v in hand_raw["wrist"].items()}
    elif "wrist" in hand_raw:
        hand["wrist"] = hand_raw["wrist"]
    task["hand"] = hand
    task["grasp"] = {"joint_angles_rad": Commented(
        {n: Computed(float(v), 6, fixed=True) for n, v in zip(names, sol.q, strict=True)},
        "found by dexbot grasp (IK)")}
    obj: dict[str, Any] = {}
    for k, v in raw["object"].items():
        if k in _GRASP_KEYS:
            continue
        if k == "position_m" and spec.free_position:
            world = f.object_frame == "world"
            value = f.R_b @ o + t_b if world else o
            v = Commented(Computed(value, 6), "world frame" if world else "hand-base frame")
        obj[k] = v
    task["object"] = obj
    if "trajectory" in raw:
        traj = raw["trajectory"]
        if isinstance(traj, dict):
            world = f.traj_frame == "world"
            p0 = f.R_b @ o + t_b if world else o
            R0 = f.R_b @ f.R_o if world else f.R_o
            traj = {k: (_keyframes(spec, v, p0, R0) if k == "keyframes" else v)
                    for k, v in traj.items()}
        task["trajectory"] = traj
    if "environment" in raw:
        task["environment"] = _environment(spec, raw["environment"], f.shape)
    if "external_wrenches" in raw:
        task["external_wrenches"] = raw["external_wrenches"]
    if isinstance(raw.get("planner"), dict):
        task["planner"] = {k: Commented(v, PLANNER_NOTES[k].format(v=v)) if k in PLANNER_NOTES
                           else v for k, v in raw["planner"].items()}
    elif "planner" in raw:
        task["planner"] = raw["planner"]
    return task


# -- the checks -----------------------------------------------------------------------------------
def _scene_model(hand: Hand, task: Task) -> mujoco.MjModel:
    from dexbot.sim.scene import build_scene
    from dexbot.sim.task_scene import scene_options, to_scene_object

    spec = build_scene(hand, [to_scene_object(task, free=False)], table=False,
                       **scene_options(task))  # type: ignore[arg-type]
    return spec.compile()


def _scene_contacts(hand: Hand, task: Task, q: Vec) -> tuple[mujoco.MjModel, mujoco.MjData]:
    from dexbot.sim.scene import hand_indices

    model = _scene_model(hand, task)
    data = mujoco.MjData(model)
    qpos, _ = hand_indices(model, hand)
    data.qpos[qpos] = q
    mujoco.mj_forward(model, data)
    return model, data


def _scene_geom(model: mujoco.MjModel, hand: Hand, g: int) -> int:
    """The scene's geom for the hand model's geom g (same body, same place among its geoms)."""
    hm = hand.mj_model
    body = hm.body(int(hm.geom_bodyid[g])).name
    b = model.body(body).id
    return int(model.body_geomadr[b] + (g - hm.body_geomadr[hm.body(body).id]))


def _checks(hand: Hand, task: Task, q: Vec, setups: list[_Setup]
            ) -> tuple[list[Separation], dict[str, float], dict[str, float]]:
    """Separation rows for links found too close, the planner's distance of each requested
    surface, and the simulated geometry's distance of each requested surface's geom."""
    tol = task.planner.contact_tolerance_m
    wanted = {s.surface.name for s in setups}
    rows, pairs = surface_distances(hand, task, q)
    gaps = {r.surface: r.distance_m for r in rows if r.surface in wanted}
    seps: list[Separation] = []
    H_b = task.base_matrix()
    for s, h_link, _, d in pairs:
        if s.name not in wanted and d <= tol:
            seps.append(Separation(s.link, h_link, tol + SEPARATION_MARGIN_M,
                                   label=f"{s.name} ({d * 1e3:+.2f} mm)"))
    model, data = _scene_contacts(hand, task, q)
    obj_geom = model.geom(task.object.name).id
    geom_of = {_scene_geom(model, hand, s.surface.geom): s.surface.name
               for s in setups if s.surface.geom >= 0}
    sim_gaps: dict[str, float] = {}
    fromto = np.zeros(6)
    for g, name in geom_of.items():  # MuJoCo's own distance of the contact geoms to the object
        sim_gaps[name] = float(mujoco.mj_geomDistance(model, data, g, obj_geom, 0.01, fromto))
    R_b = H_b[:3, :3]
    for c in data.contact[: data.ncon]:  # MuJoCo lists pairs closer than 0 (margin 0)
        g1, g2 = int(c.geom1), int(c.geom2)
        n = np.asarray(c.frame[:3], float)
        p1 = np.asarray(c.pos, float) - 0.5 * c.dist * n  # geom1's deepest point
        p2 = np.asarray(c.pos, float) + 0.5 * c.dist * n
        if obj_geom in (g1, g2):
            g = g2 if g1 == obj_geom else g1
            if g in geom_of:
                continue
            point = p2 if g1 == obj_geom else p1
            body = int(model.geom_bodyid[g])
            seps.append(Separation(model.body(body).name, _in_body(data, body, point),
                                   tol + SEPARATION_MARGIN_M,
                                   label=f"{model.body(body).name} geom (simulated, "
                                         f"{c.dist * 1e3:+.2f} mm)"))
        elif c.dist < -tol:
            b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
            seps.append(Separation(
                model.body(b1).name, _in_body(data, b1, p1), SEPARATION_MARGIN_M,
                other=model.body(b2).name, h_other=_in_body(data, b2, p2),
                direction=R_b.T @ n,
                label=f"{model.body(b1).name} against {model.body(b2).name} "
                      f"({c.dist * 1e3:+.2f} mm)"))
    return seps, gaps, sim_gaps


def _in_body(data: mujoco.MjData, body: int, x: Vec) -> Vec:
    R = data.xmat[body].reshape(3, 3)
    return np.asarray(R.T @ (x - data.xpos[body]))


# -- the pipeline ---------------------------------------------------------------------------------
def _load_hand(spec: GraspSpec, hand: Hand | str | Path | None) -> Hand:
    if isinstance(hand, Hand):
        return hand
    try:
        return Hand.load(hand if hand is not None else spec.hand_ref)
    except ConfigError as exc:
        raise _error(spec, "hand.name", f"unknown or broken hand {spec.hand_name!r}: {exc}"
                     ) from exc


def _hand_name_for_task(spec: GraspSpec, hand: Hand, override: Any) -> str:
    if override is None and (hardware_dir() / spec.hand_ref).is_dir():
        return spec.hand_ref
    if isinstance(override, str) and (hardware_dir() / override).is_dir():
        return override
    return str(hand.folder)


def make_grasp(spec: GraspSpec | dict, hand: Hand | str | Path | None = None,
               source: str = "<grasp spec>", path: Path | None = None) -> GraspResult:
    """Solve the grasp of a spec and write its task (module docstring). `spec` is a parsed
    `GraspSpec` or a spec mapping (then `source` names it in errors and `path` anchors its
    relative paths); `hand` overrides the spec's hand (a `Hand`, a name or a folder)."""
    if not isinstance(spec, GraspSpec):
        spec = parse_spec(spec, source, path)
    hand_obj = _load_hand(spec, hand)
    names = list(hand_obj.joint_names)
    unknown = sorted(set(spec.nominal) - set(names))
    if unknown:
        raise _error(spec, "grasp.nominal_joint_angles_rad",
                     f"joint(s) {unknown} are not joints of {hand_obj.name}; its joints: {names}")
    q_nom = np.array([spec.nominal.get(n, 0.0) for n in names])
    q_nom = hand_obj.clip_to_limits(q_nom)
    hand_name = _hand_name_for_task(spec, hand_obj, hand)
    raw = spec.raw
    hand_raw = dict(raw["hand"])
    hand_raw.pop("place", None)
    hand_raw.pop("wrist", None)  # the grasp is at t = 0; the wrist's keyframes are relative
    hand_raw["name"] = str(hand_obj.folder)
    provisional = {
        "name": spec.name, "hand": hand_raw,
        "grasp": {"joint_angles_rad": dict(zip(names, q_nom.tolist(), strict=True))},
        "object": {k: v for k, v in raw["object"].items() if k not in _GRASP_KEYS},
    }
    if "planner" in raw:
        provisional["planner"] = raw["planner"]
    anchor = None if spec.base_dir is None else spec.base_dir / f"{spec.name}.yaml"
    task0 = task_from_dict(provisional, spec.source, anchor)
    traj_raw: dict = raw["trajectory"] if isinstance(raw.get("trajectory"), dict) else {}
    frame = _Frame(
        R_b=task0.hand.base.rotation,
        base_given=(np.asarray(task0.hand.base.position_m, float)
                    if "base_position_m" in raw["hand"] else None),
        R_o=task0.object.pose.rotation, o_guess=np.asarray(task0.object.pose.position_m, float),
        shape=task0.object.shape, tolerance=task0.planner.contact_tolerance_m,
        object_frame=raw["object"].get("frame", "hand_base"),
        traj_frame=traj_raw.get("frame", raw["object"].get("frame", "hand_base")),
    )
    if frame.base_given is None and spec.place is None:
        raise _error(spec, "hand", "expected base_position_m or place (where the hand base is)")
    setups = _setups(spec, hand_obj, frame.shape, frame.R_o, frame.o_guess, q_nom)
    seps: list[Separation] = []
    notes: list[str] = []
    for rounds in range(1, MAX_ROUNDS + 1):
        sol = solve_grasp(hand_obj, np.eye(4), frame.R_o, frame.o_guess,
                          [s.contact for s in setups], q_nom, target_weight=spec.target_weight,
                          free_object=spec.free_position, separations=seps, shape=frame.shape)
        wrapped = _task_mapping(spec, str(hand_obj.folder), frame, sol, names)
        task = task_from_dict(plain(wrapped), spec.source, anchor)
        new, gaps, sim_gaps = _checks(hand_obj, task, sol.q, setups)
        if not new:
            break
        notes += [f"round {rounds}: kept {s.label} off" for s in new]
        seps += new
    else:
        raise GraspError(
            f"{spec.source}: the grasp keeps touching what it must not after {MAX_ROUNDS} IK "
            f"rounds: {', '.join(s.label for s in new)}; expected a nominal pose and targets "
            "that keep the other links off the object and each other")
    contacts = _verify(spec, hand_obj, task, sol, setups, gaps, sim_gaps)
    wrapped = _task_mapping(spec, hand_name, frame, sol, names)
    text = task_text(wrapped)
    return GraspResult(spec, hand_obj, plain(wrapped), text, sol, contacts, rounds,
                       notes + _limit_notes(hand_obj, sol.q), wrapped)


def _verify(spec: GraspSpec, hand: Hand, task: Task, sol: GraspSolution, setups: list[_Setup],
            gaps: dict[str, float], sim_gaps: dict[str, float]) -> list[ContactReport]:
    """The planner's own contact detection must find exactly the requested touching contacts."""
    found: list[Contact] = detect_contacts(hand, task, sol.q)
    touching = {s.surface.name for s in setups if not s.request.clearance_m}
    got = {c.surface for c in found}
    if got != touching:
        raise GraspError(
            f"{spec.source}: the planner's contact detection finds {sorted(got)}; expected "
            f"exactly {sorted(touching)} (contact tolerance "
            f"{task.planner.contact_tolerance_m * 1e3:g} mm)")
    out = []
    for i, s in enumerate(setups):
        cone = None
        if s.surface.normal_axis is not None:
            n = s.contact.hand_patch.normal_np(sol.h[i])
            cone = math.degrees(math.acos(float(np.clip(n @ s.surface.normal_axis, -1, 1))))
        out.append(ContactReport(
            link=s.request.link, surface=s.surface.name, face=s.face, p_obj=sol.p[i],
            h_link=sol.h[i], gap_m=gaps.get(s.surface.name, math.nan),
            sim_gap_m=sim_gaps.get(s.surface.name) if not s.request.clearance_m else None,
            cone_deg=cone, clearance_m=s.request.clearance_m))
    return out


def _limit_notes(hand: Hand, q: Vec) -> list[str]:
    lim = hand.limits
    near = [f"{n} {v:.3f} rad ({'lower' if v - lo < hi - v else 'upper'} limit "
            f"{lo if v - lo < hi - v else hi:.3f})"
            for n, v, lo, hi in zip(hand.joint_names, q, lim.lower_rad, lim.upper_rad,
                                    strict=True) if min(v - lo, hi - v) < 0.02]
    return [f"joints within 0.02 rad of a limit: {', '.join(near)}"] if near else []


def make_task(spec: dict, base_dir: Path | str | None = None,
              hand: Hand | str | Path | None = None) -> dict:
    """The task mapping of a grasp spec mapping (`dexbot grasp` without files), ready for
    `dexbot.task.task_from_dict` (or to be dumped as YAML). `base_dir` anchors the spec's
    relative paths (default: the working directory); `hand` overrides the spec's hand. A hand
    given as a path comes back as an absolute path."""
    anchor = None if base_dir is None else Path(base_dir) / "spec.yaml"
    return make_grasp(spec, hand, "<grasp spec>", anchor).task


def hand_relative_to(hand: dict, out: Path) -> dict:
    """A task's hand mapping with a hand given as an absolute folder made relative to the
    folder of the task file `out`."""
    name = hand["name"]
    if not Path(name).is_absolute():
        return hand
    rel = os.path.relpath(name, Path(out).resolve().parent)
    return {**hand, "name": rel if rel.startswith(".") else f"./{rel}"}


def made_by_header(spec_path: Path | None, how: str, what: str) -> str:
    """The written task's first comment lines: the command that made it (the spec's path from
    the working directory where it is below it)."""
    if spec_path is None:
        return ""
    rel = os.path.relpath(Path(spec_path).resolve(), Path.cwd())
    shown = rel if not rel.startswith("..") else str(Path(spec_path).resolve())
    return (f"Made by `dexbot grasp {Path(shown).as_posix()}` ({how}):\n"
            f"edit {what} and run it again.")


def write_atomically(text: str, out: Path) -> Path:
    """Write `text` to a temporary file beside `out` and rename it over `out` (a reader never
    sees a partial task; a failed write leaves no temporary file)."""
    out = Path(out)
    tmp = out.with_name(out.name + ".partial")
    try:
        tmp.write_text(text)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out


def write_task(result: GraspResult, out: Path, spec_path: Path | None = None) -> Path:
    """Write the task YAML to `out` atomically; a hand given as a folder is written as a path
    relative to `out`'s folder. With the spec's path, the file's first line says how it was
    made."""
    wrapped = dict(result.wrapped)
    wrapped["hand"] = hand_relative_to(wrapped["hand"], out)
    header = made_by_header(spec_path, "grasp by IK", "the spec")
    return write_atomically(task_text(wrapped, header), out)
