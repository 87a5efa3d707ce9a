"""The contacts of one plan: the geometry fixed when each contact is made (the smooth patches
it stays on, the gap an added contact closes and its frames, its slot in the synthesis NLP),
in the order they were made, and the world positions of their points."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs
import numpy as np
from numpy.typing import NDArray

from dexbot.errors import PlanningError
from dexbot.planner.contacts import Contact
from dexbot.planner.friction import default_tangent
from dexbot.planner.patches import Patch, box_face, object_patch, patch_from_surface
from dexbot.planner.synthesis import ContactSlot
from dexbot.planner.wrist import WristTrack
from dexbot.robot.hand import Hand
from dexbot.robot.surfaces import ContactSurface
from dexbot.task.model import Task
from dexbot.task.motion import ObjectStates
from dexbot.task.shapes import Box

Vec = NDArray[np.float64]


@dataclass
class ContactGeometry:
    """Per-contact data fixed when the contact is made."""

    hand_patch: Patch
    object_patch: Patch
    gap0: Vec  # world gap vector when added [m]
    added_frame: int
    established_frame: int
    slot: ContactSlot  # its structure in the synthesis NLP


class ContactBook:
    """The contacts one plan has made, and where their points are.

    Args:
        task, hand: the problem.
        states: the object's states at the plan's frames.
        wrist: the hand base's pose at each frame (world).

    Attributes:
        geometry: contact id -> its `ContactGeometry`.
        ids: the contact ids in the order the contacts were made (the plan file's numbering).
        mu_plan: μ of the planned hand-contact cones (the force planner's,
            `planner.friction_margin`).
    """

    def __init__(self, task: Task, hand: Hand, states: ObjectStates, wrist: WristTrack):
        self.task = task
        self.hand = hand
        self.states = states
        self.wrist = wrist
        self.H = wrist.pose(0)
        self.kin = hand.kinematics
        self.shape = task.object.shape
        self.spring = task.object.spring
        self.dt = float(task.dt_s)
        self.mu_plan = float(task.object.friction) * float(task.planner.friction_margin)
        self._surfaces = {s.name: s for s in hand.contact_surfaces}
        self.geometry: dict[str, ContactGeometry] = {}
        self.ids: list[str] = []
        self._pos_fun: dict[str, cs.Function] = {}
        self._deformation: dict[int, float] = {}
        self._normals: dict[str, list[tuple[bytes, Vec]]] = {}
        self._index: dict[str, int] = {}
        self._rotation_rows: dict[int, list[list[float]]] = {}

    def object_normal(self, contact_id: str, p: Vec) -> Vec:
        """The outward unit normal of a contact's object patch at p (object frame; its
        `Patch.normal_np`), read-only, memoised per contact for its last two points: a frame
        asks it at the contact's last point and at its solved one, which is the next frame's
        last point (four calls a contact a frame become one; the same numbers)."""
        key = np.asarray(p, dtype=np.float64).tobytes()
        memo = self._normals.setdefault(contact_id, [])
        for k, n in memo:
            if k == key:
                return n
        n = np.array(self.geometry[contact_id].object_patch.normal_np(p), dtype=np.float64)
        n.flags.writeable = False
        memo.append((key, n))
        if len(memo) > 2:
            del memo[0]
        return n

    def rotation_rows(self, k: int) -> list[list[float]]:
        """The object's rotation at frame k as nested Python floats (row-major; for the loop's
        arithmetic on single 3-vectors), made once per frame."""
        rows = self._rotation_rows.get(k)
        if rows is None:
            rows = np.asarray(self.states.rotation[k], dtype=np.float64).tolist()
            self._rotation_rows[k] = rows
        return rows

    def number(self, contact_id: str) -> int:
        """A contact's position in `ids` (the plan file's contact number)."""
        return self._index[contact_id]

    def x_link(self, link: str, q: Vec, h: Vec, k: int) -> Vec:
        """World position of the link point h at joint angles q, the base at frame k [m]."""
        f = self._pos_fun.get(link)
        if f is None:
            f = self.kin.point_position(link)
            self._pos_fun[link] = f
        return np.asarray(f(self.wrist.pose(k), q, h)).ravel()

    def p_offset(self, p: Vec, k: int) -> Vec:
        """Displacement of object point p by the spring's deformation at frame k
        (`Spring.deformed_point`, with the spring length computed once per frame) [m]."""
        if self.spring is None:
            return np.zeros(3)
        delta = self._deformation.get(k)
        if delta is None:
            t = float(self.task.frame_time_s(k))
            delta = float(self.spring.rest_length_m - self.spring.length_m(t))
            self._deformation[k] = delta
        side = self.spring.side(p) * 2 - 1
        return np.asarray(-side * 0.5 * delta * np.asarray(self.spring.axis, float))

    def x_obj(self, p: Vec, k: int) -> Vec:
        R = self.states.rotation[k]
        return np.asarray(R @ (np.asarray(p, float) + self.p_offset(p, k))
                          + self.states.position_m[k])

    def nearest_pair(self, surface: ContactSurface, q: Vec, k: int
                      ) -> tuple[Vec, Vec, Patch, Patch] | None:
        """Where an added contact starts: a point h on a sphere or on a capsule's nearer rounded
        end (link frame) facing the object, and the point p below it on the object (object
        frame), at joint angles q and the object pose of frame k; None for other surfaces.

        On a box the face is chosen whose plane the surface is nearest to with its foot point
        inside the face (a contact then starts on one smooth face, not on an edge); on other
        shapes p is the closest surface point. A capsule contributes its end nearer to the
        object, whose sphere can roll, rather than its side (parallel to a face, the side would
        also fix the link's tilt)."""
        if surface.kind not in ("sphere", "capsule"):
            return None
        T = np.asarray(self.kin.link_pose(surface.link)(self.wrist.pose(k), q))
        R, o = self.states.rotation[k], self.states.position_m[k]
        centre = R.T @ (T[:3, :3] @ surface.pos + T[:3, 3] - o)  # object frame
        axis = R.T @ T[:3, :3] @ surface.rot[:, 2]
        half = float(surface.size[1]) if surface.kind == "capsule" else 0.0
        radius = float(surface.size[0])
        ends = [centre + half * axis, centre - half * axis] if half > 0 else [centre]
        shape = self.shape
        best: tuple[float, Vec, Vec, Patch] | None = None
        margin = 2e-3  # [m] start an added contact this far inside its face's edges
        if isinstance(shape, Box):
            hb = np.asarray(shape.half, dtype=np.float64)
            for ax in range(3):
                for sign in (1.0, -1.0):
                    n = np.zeros(3)
                    n[ax] = sign
                    dists = [float(n @ e - hb[ax]) for e in ends]
                    starts = list(ends)
                    if len(ends) == 2 and abs(dists[0] - dists[1]) < 1e-4:
                        starts = [centre]
                    for e in starts:
                        d = float(n @ e - hb[ax])
                        foot = e - (n @ e - hb[ax]) * n
                        others = [i for i in range(3) if i != ax]
                        if d < -radius or np.any(np.abs(foot[others]) > hb[others] + radius):
                            continue
                        if best is None or d < best[0] - 1e-9:
                            inner = np.maximum(hb[others] - margin, 0.0)
                            foot[others] = np.clip(foot[others], -inner, inner)
                            face = box_face(np.zeros(3), np.eye(3), hb, n * hb)
                            best = (d, e - radius * n, foot, face)
        if best is None:
            e = min(ends, key=lambda x: shape.signed_distance(x))
            n = shape.normal(e)
            pc = np.asarray(shape.closest_point(e), float)
            best = (0.0, e - radius * n, pc, object_patch(shape, pc))
        _, h_obj, p, patch = best
        h_link = T[:3, :3].T @ (R @ h_obj + o - T[:3, 3])
        return h_link, p, patch_from_surface(surface), patch

    def register(self, c: Contact, k: int, q: Vec) -> Contact:
        """Fix a new contact's patches (the smooth surfaces it stays on) and, for one added by
        §4.3, its gap to close. An added contact's points are moved to the closest pair of its
        link surface and the object (§4.3 only chooses the link; the synthesis then places the
        points)."""
        if c.id in self.geometry:
            return c
        surface = self._surfaces.get(c.surface)
        if surface is None:
            cands = self.hand.surfaces_of(c.link)
            if len(cands) != 1:
                raise PlanningError(
                    f"contact {c.id!r} on link {c.link!r} names surface {c.surface!r}, which the "
                    f"hand lacks; the link has surfaces {[s.name for s in cands]}"
                )
            surface = cands[0]
        op: Patch | None = None
        hp: Patch | None = None
        if c.is_added:
            pair = self.nearest_pair(surface, q, k)
            if pair is not None:
                h, p, hp, op = pair
                normal = self.shape.surface_normal(p)
                up = self.states.rotation[k].T @ np.array([0.0, 0.0, 1.0])
                c = c.updated(h=h, p=p, normal=normal,
                              tangent=default_tangent(-normal, up=up))
        if hp is None:
            hp = patch_from_surface(surface, c.h)
        if op is None:
            op = object_patch(self.shape, c.p)
        gap0 = self.x_link(c.link, q, c.h, k) - self.x_obj(c.p, k)
        est = int(c.established_frame)
        self.geometry[c.id] = ContactGeometry(hp, op, gap0, k, est,
                                                ContactSlot(c.link, hp, op))
        self._index[c.id] = len(self.ids)
        self.ids.append(c.id)
        return c

    def slots(self, contacts: list[Contact]) -> list[ContactSlot]:
        return [self.geometry[c.id].slot for c in contacts]
