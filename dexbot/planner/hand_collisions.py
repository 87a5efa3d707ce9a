"""Hand against hand: whether the planned poses of several hands interpenetrate (issue 15).

The planner couples the hands only through the forces (`multi`): nothing in Eq. 5–8 keeps one
hand's links out of the other's. This check places every hand's MuJoCo model (its URDF's
collision geoms) at its base pose and planned q of a frame, in one model (each hand under a
mocap body, its names prefixed `role/`), and asks MuJoCo the signed distance of every pair of
geoms of two different hands (`mj_geomDistance`, after a bounding-sphere test): a negative
distance is a penetration of that depth.

A full check takes every pair's bounding-sphere gap (one `cdist` per pair of hands: 1849 pairs
for two LEAP Hands) and MuJoCo's distance of the pairs whose spheres overlap, and leaves each
pair of geoms (a, b) a lower bound L_ab on its distance. A later frame measures only the pairs
whose bound is used up by the motion of their own two geoms since that check, L_ab − m_a − m_b
≤ 0 (m_g bounds how far any point of geom g has moved: its centre's displacement plus its
bounding radius times ‖ΔR_g‖_F), so the far links of two hands with touching fingertips are
not measured while the near ones are, each frame; a pair left unmeasured is provably apart (a
point on each, d(t) ≥ d(0) − m_a − m_b), so no frame hides a penetration a full check finds.
Each measured distance d (at motions m_a, m_b) tightens its pair's bound to at least
d − m_a − m_b (valid later too: a point's motion since the measurement is at most its motion
since the reference now plus then). A frame with more pairs to measure than
`FULL_CHECK_PAIRS_MIN` (or twice the last full check's near pairs) makes a full check instead,
the reference poses reset. Checked against MuJoCo's distance of every pair on random walks
into and out of contact (tests/test_loop_fast_paths.py). carry_box_two_hands: one full check
in 46 frames, the other frames skipped or measuring a few fingertip pairs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.distance import cdist

from dexbot.robot.hand import Hand

Vec = NDArray[np.float64]

MODES = ("refuse", "warn", "off")
"""What the planner does when two hands interpenetrate: raise a PlanningError, record a
warning per frame in the result's statistics, or not check."""


DISTANCE_MAX_M = 0.05
"""How far MuJoCo's distance of a near pair is computed [m] (beyond it, this value: still a lower
bound for the clearance that lets later frames skip the check)."""

SKIP_MARGIN_M = 1e-9
"""A pair is left unmeasured only while the clearance left exceeds this [m] (rounding)."""

FULL_CHECK_PAIRS_MIN = 8
"""A frame with more pairs to measure than this, or than twice the near pairs of the last full
check, makes a full check instead (new reference poses, the bounds reset)."""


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


def _as_slice(index: NDArray[np.int64]) -> slice | NDArray[np.int64]:
    """`index` as the equal slice where its entries are consecutive (a view, no copy)."""
    first = int(index[0]) if len(index) else 0
    if np.array_equal(index, np.arange(first, first + len(index))):
        return slice(first, first + len(index))
    return index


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
        self._all = np.concatenate([self._geoms[r] for r in self.roles]).astype(np.int64)
        self._rbound_all = m.geom_rbound[self._all].copy()
        starts = np.cumsum([0] + [len(self._geoms[r]) for r in self.roles])
        self._slices = {r: slice(int(starts[i]), int(starts[i + 1]))
                        for i, r in enumerate(self.roles)}
        self._sum_r = {(ra, rb): self._rbound[ra][:, None] + self._rbound[rb][None, :]
                       for ra, rb in self._role_pairs}
        self._index = _as_slice(self._all)
        self._pairs = np.array([(a, b) for ra, rb in self._role_pairs
                                for a in geoms[ra] for b in geoms[rb]],
                               dtype=np.int64).reshape(-1, 2)
        # MjData's arrays as views made once (each attribute access makes a new one)
        self._xpos, self._xmat = self.data.geom_xpos, self.data.geom_xmat
        self._qpos_all = self.data.qpos
        self._views = [(role, self.data.mocap_pos[self._mocap[role]],
                        self.data.mocap_quat[self._mocap[role]], _as_slice(self._qpos[role]))
                       for role in self.roles]
        self._reference: tuple[Vec, Vec] | None = None  # geoms' poses at the last full check
        self._bounds: dict[tuple[str, str], Vec] = {}  # per pair of roles, (n_a, n_b) [m]
        self._bound_min: dict[tuple[str, str], float] = {}
        self._full_after = FULL_CHECK_PAIRS_MIN
        self.checked = 0  # full checks made
        self.skipped = 0  # frames on which no pair of geoms could have come into contact
        self.partial = 0  # frames on which only the pairs that could have were measured
        self.tested = 0  # pairs measured on those frames

    def _gaps(self, ra: str, rb: str) -> Vec:
        """(n_a, n_b) the bounding-sphere gaps [m] between hand ra's geoms and hand rb's at
        the poses last set: a lower bound on each pair's distance, negative where the spheres
        overlap."""
        x = self._xpos
        return cdist(x[self._geoms[ra]], x[self._geoms[rb]]) - self._sum_r[ra, rb]

    def near_pairs(self) -> NDArray[np.int64]:
        """(n, 2) the pairs of geoms of two hands whose bounding spheres overlap at the poses
        last set (`deepest`), in the order of `_pairs`."""
        out = [np.zeros((0, 2), dtype=np.int64)]
        for ra, rb in self._role_pairs:
            ia, ib = np.nonzero(self._gaps(ra, rb) < 0.0)
            out.append(np.stack([self._geoms[ra][ia], self._geoms[rb][ib]], axis=1))
        return np.concatenate(out)

    def _moved(self) -> Vec:
        """Per geom of `_all`, the most any point of it has moved since the reference poses
        (the last full check) [m]: |Δx_g| + r_g·‖ΔR_g‖_F (a point x_g + R_g v with |v| ≤ r_g
        moves by Δx_g + ΔR_g v)."""
        assert self._reference is not None
        x0, R0 = self._reference
        dx = self._xpos[self._index] - x0
        dR = self._xmat[self._index] - R0
        return (np.sqrt(np.einsum("ij,ij->i", dx, dx))
                + self._rbound_all * np.sqrt(np.einsum("ij,ij->i", dR, dR)))

    def _full_check(self) -> tuple[float, int, int] | None:
        """Every pair: the bounding-sphere gaps, MuJoCo's distance of the pairs whose spheres
        overlap; the reference poses and the pairs' bounds set from them. The deepest
        penetration (distance, geom a, geom b), or None."""
        m, d = self.model, self.data
        self.checked += 1
        worst: tuple[float, int, int] | None = None
        fromto = np.zeros(6)
        n_near = 0
        for ra, rb in self._role_pairs:
            bound = self._gaps(ra, rb)
            ga, gb = self._geoms[ra], self._geoms[rb]
            ia, ib = np.nonzero(bound < 0.0)
            n_near += len(ia)
            for i, j in zip(ia.tolist(), ib.tolist(), strict=True):
                a, b = int(ga[i]), int(gb[j])
                dist = mujoco.mj_geomDistance(m, d, a, b, DISTANCE_MAX_M, fromto)
                bound[i, j] = dist  # ≤ the distance (capped at the max)
                if dist < 0.0 and (worst is None or dist < worst[0]):
                    worst = (float(dist), a, b)
            self._bounds[ra, rb] = bound
            self._bound_min[ra, rb] = float(bound.min(initial=np.inf))
        self._reference = (d.geom_xpos[self._index].copy(), d.geom_xmat[self._index].copy())
        self._full_after = max(FULL_CHECK_PAIRS_MIN, 2 * n_near)
        return worst

    def _since_reference(self) -> tuple[bool, tuple[float, int, int] | None]:
        """The pairs whose bounds, less both geoms' motion since the reference poses, leave
        no clearance: MuJoCo's distance of each, their bounds tightened by it. The deepest
        penetration as `_full_check`'s, after whether the frame was measured (not when more
        pairs than `_full_after` would be: a full check is then cheaper)."""
        moved = self._moved()
        near = []
        n = 0
        for ra, rb in self._role_pairs:
            ma, mb = moved[self._slices[ra]], moved[self._slices[rb]]
            if not len(ma) or not len(mb) or (self._bound_min[ra, rb] - ma.max() - mb.max()
                                              > SKIP_MARGIN_M):
                continue
            bound = self._bounds[ra, rb]
            ia, ib = np.nonzero(bound - ma[:, None] - mb[None, :] <= SKIP_MARGIN_M)
            if len(ia):
                near.append((ra, rb, ia.tolist(), ib.tolist(), ma, mb))
                n += len(ia)
        if n > self._full_after:
            return False, None
        if not n:
            self.skipped += 1
            return True, None
        self.partial += 1
        self.tested += n
        m, d = self.model, self.data
        worst: tuple[float, int, int] | None = None
        fromto = np.zeros(6)
        for ra, rb, ia, ib, ma, mb in near:
            bound = self._bounds[ra, rb]
            ga, gb = self._geoms[ra], self._geoms[rb]
            for i, j in zip(ia, ib, strict=True):
                a, b = int(ga[i]), int(gb[j])
                dist = mujoco.mj_geomDistance(m, d, a, b, DISTANCE_MAX_M, fromto)
                # valid from now on: the pair's distance later ≥ dist − (motion since now) ≥
                # dist − (moved now) − (moved then), each geom's motion since the reference
                bound[i, j] = max(bound[i, j], dist - ma[i] - mb[j])
                if dist < 0.0 and (worst is None or dist < worst[0]):
                    worst = (float(dist), a, b)
        return True, worst

    def set_poses(self, bases: dict[str, Vec], q: dict[str, Vec]) -> None:
        """Each hand's base at `bases[role]` (4×4, world) and its joints at `q[role]` [rad];
        the geoms' poses (`data.geom_xpos`, `geom_xmat`) from MuJoCo's kinematics."""
        for role, pos, quat, qpos in self._views:
            H = np.asarray(bases[role], dtype=float)
            pos[:] = H[:3, 3]
            mujoco.mju_mat2Quat(quat, np.ascontiguousarray(H[:3, :3]).ravel())
            self._qpos_all[qpos] = q[role]
        mujoco.mj_kinematics(self.model, self.data)

    def deepest(self, frame: int, bases: dict[str, Vec], q: dict[str, Vec]
                ) -> Collision | None:
        """The deepest penetration between two hands with each hand's base at `bases[role]`
        (4×4, world) and its joints at `q[role]` [rad]; None when no pair of geoms of two
        hands interpenetrates.

        A full check (every pair's bounding-sphere gap, MuJoCo's distance of the pairs whose
        spheres overlap) leaves each pair of geoms a lower bound on its distance; a later
        frame measures only the pairs whose bound is used up by their two geoms' motion since
        (`_moved`), each measurement tightening its pair's bound (module docstring)."""
        self.set_poses(bases, q)
        if not len(self._pairs):
            return None
        done, worst = (self._since_reference() if self._reference is not None
                       else (False, None))
        if not done:
            worst = self._full_check()
        if worst is None:
            return None
        dist, ga, gb = worst
        m = self.model
        body = [m.body(int(m.geom_bodyid[g])).name for g in (ga, gb)]
        return Collision(frame, body[0], body[1], -dist)
