"""The planning loop's fast paths (issue 14) against the plain forms they replace: the
hand-against-hand check's staged bounding spheres against the test of every geom pair and
against MuJoCo's signed distance of every pair (no sphere test at all)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dexbot.planner.hand_collisions import HandCollisions
from dexbot.robot import Hand


@pytest.fixture(scope="module")
def two_hands() -> HandCollisions:
    hand = Hand.load("leap_hand")
    return HandCollisions({"right": hand, "left": hand})


def _random_poses(check: HandCollisions, rng: np.random.Generator, spread_m: float
                  ) -> tuple[dict, dict]:
    """Both hands at random joint angles within their limits, the second hand's base at a
    random rotation and an offset of up to `spread_m` from the first's."""
    m = check.model
    bases, q = {}, {}
    for i, role in enumerate(check.roles):
        H = np.eye(4)
        if i:
            H[:3, :3] = Rotation.random(random_state=rng).as_matrix()
            H[:3, 3] = rng.uniform(-spread_m, spread_m, 3)
        bases[role] = H
        adr = check._qpos[role]
        jnt = [int(np.flatnonzero(m.jnt_qposadr == a)[0]) for a in adr]
        lo, hi = m.jnt_range[jnt, 0], m.jnt_range[jnt, 1]
        q[role] = rng.uniform(lo, hi)
    return bases, q


def test_staged_spheres_find_every_near_pair_and_the_deepest_penetration(two_hands):
    check = two_hands
    m, d = check.model, check.data
    rng = np.random.default_rng(7)
    fromto = np.zeros(6)
    hits = misses = 0
    for trial in range(60):
        spread = (0.02, 0.08, 0.2, 0.5)[trial % 4]
        bases, q = _random_poses(check, rng, spread)
        hit = check.deepest(trial, bases, q)
        a, b = check._pairs[:, 0], check._pairs[:, 1]
        every = (np.linalg.norm(d.geom_xpos[a] - d.geom_xpos[b], axis=1)
                 < m.geom_rbound[a] + m.geom_rbound[b])
        assert check.near_pairs().tolist() == check._pairs[every].tolist()
        # independent truth: MuJoCo's signed distance of every pair, no sphere test
        dist = np.array([mujoco.mj_geomDistance(m, d, int(ga), int(gb), 1.0, fromto)
                         for ga, gb in check._pairs])
        if dist.min() < 0.0:
            hits += 1
            assert hit is not None and hit.depth_m == pytest.approx(-dist.min(), abs=1e-12)
            ga, gb = check._pairs[int(np.argmin(dist))]
            assert (hit.link_a, hit.link_b) == (m.body(int(m.geom_bodyid[ga])).name,
                                                m.body(int(m.geom_bodyid[gb])).name)
        else:
            misses += 1
            assert hit is None
    assert hits >= 10 and misses >= 10  # both cases exercised
