"""Hand against hand: whether the planned poses of several hands interpenetrate (issue 15).

The planner couples the hands only through the forces (`multi`): nothing in Eq. 5–8 keeps one
hand's links out of the other's. This check places every hand's MuJoCo model (its URDF's
collision geoms) at its base pose and planned q of a frame, in one model (each hand under a
mocap body, its names prefixed `role/`), and asks MuJoCo the signed distance of every pair of
geoms of two different hands (`mj_geomDistance`, after a bounding-sphere test): a negative
distance is a penetration of that depth.

The bounding-sphere test is staged so that it finds exactly the pairs a test of every pair
would: each hand's geoms get one enclosing sphere per frame (centre the mean of its geoms'
centres, radius the largest distance to it plus the geom's bounding radius); only a geom whose
own sphere reaches into the other hand's sphere can be in a near pair (if |x_a − x_b| < r_a +
r_b then |x_b − c_A| ≤ |x_b − x_a| + |x_a − c_A| < r_b + R_A), and only the pairs of those
geoms are tested geom against geom (two hands 16 cm apart: 1849 pairs, about 95 µs a frame for
the test of every pair; one sphere test now). A full check leaves a lower bound on the distance
between the hands (the sphere gaps, and MuJoCo's distance of the near pairs); the next frames
skip the check while the hands' geoms have moved, since then, less than that bound (bounded per
geom by its centre's displacement and its rotation times its bounding radius), so a skipped
frame cannot hide a penetration (bottle_twist: 3 full checks in 46 frames, about 35 µs a frame
in all; carry_box_two_hands, 2.4 mm between its hands' nearest geoms: 28, about 100 µs).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexbot.robot.hand import Hand

Vec = NDArray[np.float64]

MODES = ("refuse", "warn", "off")
"""What the planner does when two hands interpenetrate: raise a PlanningError, record a
warning per frame in the result's statistics, or not check."""


DISTANCE_MAX_M = 0.05
"""How far MuJoCo's distance of a near pair is computed [m] (beyond it, this value: still a lower
bound for the clearance that lets later frames skip the check)."""

SKIP_MARGIN_M = 1e-9
"""A check is skipped only while the clearance left exceeds this [m] (rounding)."""


@dataclass(frozen=True)
class Collision:
    """The deepest penetration between two hands at one frame."""

    frame: int
    link_a: str  # "role/link"
    link_b: str
    depth_m: float

    def message(self) -> str:
        """One line naming the frame, the links and the depth [mm]."""
        return (f"frame {self.frame}: hand links {self.link_a!r} and {self.link_b!r} "
                f"interpenetrate by {1e3 * self.depth_m:.2f} mm (the hands' planned poses "
                "collide)")


class HandCollisions:
    """One MuJoCo model of several hands for the collision query.

    Args:
        hands: role -> hand.
    """

    def __init__(self, hands: dict[str, Hand]):
        spec = mujoco.MjSpec()
        spec.modelname = "dexbot_hand_collisions"
        for role, hand in hands.items():
            mount = spec.worldbody.add_body(name=f"{role}/mount", mocap=True)
            spec.attach(hand.mj_spec(), prefix=f"{role}/", frame=mount.add_frame())
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.roles = list(hands)
        self._mocap = {role: int(m.body_mocapid[m.body(f"{role}/mount").id])
                       for role in self.roles}
        self._qpos = {role: np.array([m.jnt_qposadr[m.joint(f"{role}/{n}").id]
                                      for n in hand.joint_names])
                      for role, hand in hands.items()}
        owner = {}
        for g in range(m.ngeom):
            name = m.body(int(m.geom_bodyid[g])).name
            owner[g] = name.split("/", 1)[0] if "/" in name else None
        geoms = {role: [g for g in range(m.ngeom) if owner[g] == role
                        and m.geom_contype[g] | m.geom_conaffinity[g]]
                 for role in self.roles}
        self._geoms = {role: np.array(g, dtype=np.int64) for role, g in geoms.items()}
        self._rbound = {role: m.geom_rbound[g].copy() for role, g in self._geoms.items()}
        self._role_pairs = list(itertools.combinations(self.roles, 2))
        self._role_of = {int(g): role for role, gs in self._geoms.items() for g in gs}
        self._all = np.concatenate([self._geoms[r] for r in self.roles]).astype(np.int64)
        self._rbound_all = m.geom_rbound[self._all].copy()
        starts = np.cumsum([0] + [len(self._geoms[r]) for r in self.roles])
        self._slices = {r: slice(int(starts[i]), int(starts[i + 1]))
                        for i, r in enumerate(self.roles)}
        self._reference: tuple[Vec, Vec, dict[tuple[str, str], float]] | None = None
        self.checked = 0  # full checks made
        self.skipped = 0  # checks skipped by the motion bound
        self._pairs = np.array([(a, b) for ra, rb in self._role_pairs
                                for a in geoms[ra] for b in geoms[rb]],
                               dtype=np.int64).reshape(-1, 2)

    def near_pairs(self) -> NDArray[np.int64]:
        """(n, 2) the pairs of geoms of two hands whose bounding spheres overlap at the poses
        last set (`deepest`): the same pairs as the test of every pair in `_pairs`, through
        each hand's enclosing sphere first (module docstring)."""
        return self._broad_phase()[0]

    def _broad_phase(self) -> tuple[NDArray[np.int64], dict[tuple[str, str], float]]:
        """The near pairs (`near_pairs`) and, per pair of roles, a lower bound [m] on the
        distance between any geom of one hand and any of the other outside the near pairs
        (bounding spheres: a geom lies within its own, a hand's geoms within the hand's)."""
        m, d = self.model, self.data
        xpos = d.geom_xpos
        spheres = {}
        for role, g in self._geoms.items():
            if not len(g):
                continue
            x = xpos[g]
            c = x.mean(axis=0)
            spheres[role] = (x, c, float(np.max(np.linalg.norm(x - c, axis=1)
                                                + self._rbound[role])))
        out = []
        clear: dict[tuple[str, str], float] = {}
        for ra, rb in self._role_pairs:
            if ra not in spheres or rb not in spheres:
                clear[ra, rb] = np.inf
                continue
            xa, ca, Ra = spheres[ra]
            xb, cb, Rb = spheres[rb]
            gap = float(np.linalg.norm(ca - cb)) - Ra - Rb
            if gap >= 0.0:
                clear[ra, rb] = gap  # no geom of one can reach into the other's sphere
                continue
            ga = np.linalg.norm(xa - cb, axis=1) - self._rbound[ra] - Rb
            gb = np.linalg.norm(xb - ca, axis=1) - self._rbound[rb] - Ra
            ia, ib = np.flatnonzero(ga < 0.0), np.flatnonzero(gb < 0.0)
            bound = min(float(ga[ga >= 0.0].min(initial=np.inf)),
                        float(gb[gb >= 0.0].min(initial=np.inf)))
            if len(ia) and len(ib):
                a = np.repeat(self._geoms[ra][ia], len(ib))
                b = np.tile(self._geoms[rb][ib], len(ia))
                pair_gap = (np.linalg.norm(xpos[a] - xpos[b], axis=1)
                            - m.geom_rbound[a] - m.geom_rbound[b])
                near = pair_gap < 0.0
                bound = min(bound, float(pair_gap[~near].min(initial=np.inf)))
                out.append(np.stack([a[near], b[near]], axis=1))
            clear[ra, rb] = bound
        pairs = np.concatenate(out) if out else np.zeros((0, 2), dtype=np.int64)
        return pairs, clear

    def _moved(self) -> dict[str, float]:
        """Per hand, the most any point of one of its geoms has moved since the reference
        poses (the last full check) [m]: |Δx_g| + r_g·‖ΔR_g‖_F (a point x_g + R_g v with
        |v| ≤ r_g moves by Δx_g + ΔR_g v)."""
        assert self._reference is not None
        x0, R0, _ = self._reference
        d = self.data
        g = self._all
        delta = (np.linalg.norm(d.geom_xpos[g] - x0, axis=1)
                 + self._rbound_all * np.linalg.norm(d.geom_xmat[g] - R0, axis=1))
        return {role: float(delta[sl].max(initial=0.0)) for role, sl in self._slices.items()}

    def deepest(self, frame: int, bases: dict[str, Vec], q: dict[str, Vec]
                ) -> Collision | None:
        """The deepest penetration between two hands with each hand's base at `bases[role]`
        (4×4, world) and its joints at `q[role]` [rad]; None when no pair of geoms of two
        hands interpenetrates.

        A full check (broad phase, then MuJoCo's distance of each near pair) leaves a
        clearance per pair of hands, a lower bound on the distance between their geoms; while
        the hands' geoms have moved less since then than that clearance (`_moved`, bounded by
        the geoms' bounding spheres), no pair can have come into contact and the check is
        skipped (two hands 16 cm apart: every frame after the first)."""
        m, d = self.model, self.data
        for role in self.roles:
            H = np.asarray(bases[role], dtype=float)
            i = self._mocap[role]
            d.mocap_pos[i] = H[:3, 3]
            mujoco.mju_mat2Quat(d.mocap_quat[i], np.ascontiguousarray(H[:3, :3]).ravel())
            d.qpos[self._qpos[role]] = q[role]
        mujoco.mj_kinematics(m, d)
        if not len(self._pairs):
            return None
        if self._reference is not None:
            moved = self._moved()
            clear = self._reference[2]
            if all(clear[ra, rb] - moved[ra] - moved[rb] > SKIP_MARGIN_M
                   for ra, rb in self._role_pairs):
                self.skipped += 1
                return None
        self.checked += 1
        pairs, clear = self._broad_phase()
        worst: tuple[float, int, int] | None = None
        fromto = np.zeros(6)
        role_of = self._role_of
        for ga, gb in pairs:
            dist = mujoco.mj_geomDistance(m, d, int(ga), int(gb), DISTANCE_MAX_M, fromto)
            key = (role_of[int(ga)], role_of[int(gb)])
            clear[key] = min(clear[key], float(dist))  # ≤ the distance (capped at the max)
            if dist < 0.0 and (worst is None or dist < worst[0]):
                worst = (float(dist), int(ga), int(gb))
        self._reference = (d.geom_xpos[self._all].copy(), d.geom_xmat[self._all].copy(),
                           clear)
        if worst is None:
            return None
        dist, ga, gb = worst
        body = [m.body(int(m.geom_bodyid[g])).name for g in (ga, gb)]
        return Collision(frame, body[0], body[1], -dist)
