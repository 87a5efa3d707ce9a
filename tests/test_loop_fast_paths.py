"""The planning loop's fast paths (issue 14) against the plain forms they replace: the
hand-against-hand check's staged bounding spheres against the test of every geom pair and
against MuJoCo's signed distance of every pair (no sphere test at all)."""

from __future__ import annotations

import dataclasses
import itertools

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dexbot.planner import hand_collisions
from dexbot.planner.hand_collisions import Collision, HandCollisions
from dexbot.robot import Hand
from dexbot.task import load_task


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
        if _agrees_with_truth(check, hit):
            hits += 1
        else:
            misses += 1
    assert hits >= 10 and misses >= 10  # both cases exercised


def _truth(check: HandCollisions) -> np.ndarray:
    """MuJoCo's signed distance of every pair of geoms of two hands at the poses last set."""
    m, d = check.model, check.data
    fromto = np.zeros(6)
    return np.array([mujoco.mj_geomDistance(m, d, int(ga), int(gb), 1.0, fromto)
                     for ga, gb in check._pairs])


def _agrees_with_truth(check: HandCollisions, hit: Collision | None) -> bool:
    """Assert that `hit` (the check's answer at the poses last set) is MuJoCo's deepest
    penetration of every pair (`_truth`): its depth and its two links, or None when no pair
    penetrates; whether one does."""
    m, dist = check.model, _truth(check)
    if dist.min() >= 0.0:
        assert hit is None
        return False
    assert hit is not None and hit.depth_m == pytest.approx(-dist.min(), abs=1e-12)
    ga, gb = check._pairs[int(np.argmin(dist))]
    assert (hit.link_a, hit.link_b) == (m.body(int(m.geom_bodyid[ga])).name,
                                        m.body(int(m.geom_bodyid[gb])).name)
    return True


@pytest.mark.parametrize("roles,refresh", [(("right", "left"), True),
                                           (("right", "left", "third"), True),
                                           (("right", "left"), False)])
def test_skipped_checks_never_miss_a_penetration(roles, refresh, monkeypatch):
    """Hands walking into each other and apart in small random steps (base and joints), with
    each pair of geoms' bound leaving most pairs unmeasured: every frame's result is the full
    check's (MuJoCo's distance of every pair), penetrations found, and frames skipped, frames
    measuring only some pairs and full checks all met on the way (two hands; three, the
    third walking into the first from the other side; two with no full check after the
    first, the bounds carried through all four walks, away from the reference and back)."""
    if not refresh:
        monkeypatch.setattr(hand_collisions, "FULL_CHECK_PAIRS_MIN", 10**9)
    check = HandCollisions({r: Hand.load("leap_hand") for r in roles})
    m = check.model
    rng = np.random.default_rng(11)
    bases, q = _random_poses(check, rng, 0.0)
    walk = {"left": 1, "third": -1}
    for role, side in walk.items():
        if role in bases:
            bases[role] = np.eye(4)
            bases[role][:3, 3] = (0.0, 0.3 * side, 0.0)
    lo = {r: m.jnt_range[[int(np.flatnonzero(m.jnt_qposadr == a)[0]) for a in check._qpos[r]]]
          for r in check.roles}
    hits = 0
    for step in range(400):
        phase = (step // 100) % 2  # in, out, in, out
        for role, side in walk.items():
            if role not in bases:
                continue
            H = bases[role].copy()
            H[1, 3] += side * (-1 if phase == 0 else 1) * rng.uniform(0.0, 0.004)
            H[:3, 3] += rng.normal(scale=5e-4, size=3)
            H[:3, :3] = (Rotation.from_rotvec(rng.normal(scale=0.01, size=3)).as_matrix()
                         @ H[:3, :3])
            bases[role] = H
        for r in check.roles:
            q[r] = np.clip(q[r] + rng.normal(scale=0.01, size=q[r].shape), lo[r][:, 0],
                           lo[r][:, 1])
        hit = check.deepest(step, bases, q)
        hits += _agrees_with_truth(check, hit)
    assert hits >= 20
    assert check.skipped >= 50 and check.partial >= 50
    assert check.checked >= 5 if refresh else check.checked == 1
    assert check.skipped + check.partial + check.checked == 400


def _geom_points(m: mujoco.MjModel, g: int) -> np.ndarray:
    """(n, 3) points on geom g in its own frame: a box's corners, a capsule's end caps in 26
    directions, a mesh's vertices."""
    t = m.geom_type[g]
    cube = np.array([c for c in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(c)])
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return cube[np.all(cube != 0.0, axis=1)] * m.geom_size[g]
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        r, half = m.geom_size[g][:2]
        u = r * cube / np.linalg.norm(cube, axis=1)[:, None]
        axis = np.array([0.0, 0.0, half])
        return np.concatenate([u + axis, u - axis])
    assert t == mujoco.mjtGeom.mjGEOM_MESH, t
    i = int(m.geom_dataid[g])
    start, n = int(m.mesh_vertadr[i]), int(m.mesh_vertnum[i])
    return np.asarray(m.mesh_vert[start:start + n], float)


def test_each_geoms_motion_bound_covers_its_points(two_hands):
    """`_moved` against independent truth: points on every geom (`_geom_points`)
    placed by MuJoCo at the reference poses and at new ones, turned about its own centre
    as well as moved: no point moves further than its geom's bound."""
    check = two_hands
    m, d = check.model, check.data
    rng = np.random.default_rng(13)
    points = {int(g): _geom_points(m, int(g)) for g in check._all}
    for trial in range(8):
        bases, q = _random_poses(check, rng, 0.1)
        check.set_poses(bases, q)
        check._full_check()  # the reference poses here
        x0, R0 = d.geom_xpos.copy(), d.geom_xmat.copy()
        step = (1e-3, 1e-2, 0.1, 1.0)[trial % 4]
        for role in check.roles:  # a turn of each base, and of every joint
            H = bases[role].copy()
            H[:3, :3] = Rotation.from_rotvec(rng.normal(scale=step, size=3)).as_matrix() @ H[:3, :3]
            bases[role] = H
            q[role] = q[role] + rng.normal(scale=step, size=q[role].shape)
        check.set_poses(bases, q)
        bound = check._moved()
        for i, g in enumerate(check._all.tolist()):
            v = points[g]
            before = x0[g] + v @ R0[g].reshape(3, 3).T
            after = d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T
            moved = float(np.max(np.linalg.norm(after - before, axis=1)))
            assert moved <= bound[i] + 1e-12


def test_bounds_hold_when_the_geoms_come_back_towards_the_reference(monkeypatch):
    """The hands just touching at the reference (the first full check), then one hand moving
    away and back by a few mm again and again, the joints wandering, no further full check:
    a measured pair's bound must discount the motion before its measurement too (the pair
    moved away, then back past where it was measured), so every frame is still the full
    check's result, penetrations and clear frames both met."""
    monkeypatch.setattr(hand_collisions, "FULL_CHECK_PAIRS_MIN", 10**9)
    check = HandCollisions({"right": Hand.load("leap_hand"), "left": Hand.load("leap_hand")})
    m = check.model
    rng = np.random.default_rng(5)
    bases, q = _random_poses(check, rng, 0.0)
    q["left"] = q["right"].copy()

    def at(y: float) -> dict:
        H = np.eye(4)
        H[1, 3] = y
        return {"right": bases["right"], "left": H}

    lo, hi = 0.0, 0.4  # the base offset at which the hands first touch, by bisection
    probe = HandCollisions({"right": Hand.load("leap_hand"), "left": Hand.load("leap_hand")})
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        probe.deepest(0, at(mid), q)
        lo, hi = (mid, hi) if _truth(probe).min() < 0.0 else (lo, mid)
    touch = hi + 0.002
    jnt = [int(np.flatnonzero(m.jnt_qposadr == a)[0]) for a in check._qpos["left"]]
    lim = m.jnt_range[jnt]
    q0 = {r: v.copy() for r, v in q.items()}
    hits = clear = 0
    for step in range(240):
        y = touch + 0.004 * np.sin(2 * np.pi * step / 24) + rng.normal(scale=3e-4)
        for r in check.roles:
            q[r] = np.clip(q0[r] + rng.normal(scale=0.003, size=q[r].shape), lim[:, 0],
                           lim[:, 1])
        hit = check.deepest(step, at(y if step else touch), q)
        dist = _truth(check)
        if dist.min() < 0.0:
            hits += 1
            assert hit is not None and hit.depth_m == pytest.approx(-dist.min(), abs=1e-12)
        else:
            clear += 1
            assert hit is None
    assert hits >= 20 and clear >= 20 and check.checked == 1 and check.partial >= 100


def test_the_book_memoises_each_contacts_normal_without_changing_it():
    """`ContactBook.object_normal` against the patch's own `normal_np` on a moving point of
    the bottle's cylinder side and of a box face: equal to the bit, read-only, and a third
    point evicts the oldest of the two kept."""
    from dexbot.planner.contact_book import ContactBook
    from dexbot.planner.contacts import detect_contacts
    from dexbot.planner.multi import MultiPlanner

    task = load_task("bottle_twist")
    mp = MultiPlanner(task)
    run = mp.runs[0]
    book: ContactBook = run.book
    q0 = task.grasp_vector(run.hand.joint_names, run.role)
    contacts = [book.register(c, 0, q0) for c in detect_contacts(run.hand, run.task)]
    rng = np.random.default_rng(3)
    for c in contacts:
        patch = book.geometry[c.id].object_patch
        points = [np.asarray(c.p, float) + rng.normal(scale=2e-3, size=3) for _ in range(3)]
        for p in points + points[1:] + points[:1]:
            n = book.object_normal(c.id, p)
            assert n.tobytes() == np.asarray(patch.normal_np(p), float).tobytes()
            assert not n.flags.writeable
        assert len(book._normals[c.id]) == 2
    assert [book.number(i) for i in book.ids] == list(range(len(book.ids)))


def test_contact_updated_is_dataclasses_replace():
    from dexbot.planner.contacts import Contact, ContactState

    c = Contact("a", "link", np.zeros(3), np.ones(3), np.array([0.0, 0.0, 1.0]),
                np.array([1.0, 0.0, 0.0]), surface="s", is_added=True, added_frame=2,
                established_frame=5, gap_m=0.01)
    changes = {"h": np.full(3, 0.5), "state": ContactState.SLIDING,
               "slip_direction": np.array([0.0, 1.0, 0.0])}
    new, ref = c.updated(**changes), dataclasses.replace(c, **changes)
    assert type(new) is Contact
    for f in dataclasses.fields(Contact):
        a, b = getattr(new, f.name), getattr(ref, f.name)
        assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), f.name
    assert c.state is ContactState.STATIC and np.array_equal(c.h, np.zeros(3))  # unchanged
    with pytest.raises(TypeError, match="no field"):
        c.updated(colour="red")
    with pytest.raises(ValueError, match="needs a slip_direction"):
        c.updated(state=ContactState.SLIDING)
    with pytest.raises(dataclasses.FrozenInstanceError):
        new.h = np.zeros(3)  # type: ignore[misc]


def test_several_hands_reuse_their_caches_for_the_same_plan():
    """`MultiPlanner(caches=...)`: a second plan with the first plan's per-role caches builds
    no solver and plans the same frames bit for bit as a plan with new caches; one cache for
    two roles, or a role the task lacks, is refused."""
    from dexbot.errors import PlanningError
    from dexbot.planner.multi import MultiPlanner
    from dexbot.planner.plan_types import PlanOptions

    task = load_task("carry_box_two_hands")
    hands = {h.role: Hand.load(h.name) for h in task.hands}
    options = PlanOptions(max_frames=4)
    first = MultiPlanner(task, hands, options)
    fresh = first.run()
    caches = {r.role: r.cache for r in first.runs}
    again = MultiPlanner(task, hands, options, caches=caches).run()
    for role, h in fresh.hands.items():
        assert h.stats["build_time_s"] > 0.0
        assert again.hands[role].stats["build_time_s"] == 0.0
        assert np.array_equal(again.hands[role].q, h.q)
        assert np.array_equal(again.hands[role].u, h.u)
    one = next(iter(caches.values()))
    with pytest.raises(PlanningError, match="one SynthesizerCache per role"):
        MultiPlanner(task, hands, options, caches={role: one for role in caches})
    with pytest.raises(PlanningError, match="no hand of role"):
        MultiPlanner(task, hands, options, caches={"third": one})


def _force_used_numpy(book, c, ci, p_new, k):
    """The numpy form `contact_update.force_used` replaced (main before issue 14's sixth
    round), the reference."""
    from dexbot.planner.friction import tangent_frame

    R = book.states.rotation[k]
    patch = book.geometry[c.id].object_patch
    n0, a0, b0 = tangent_frame(-(R @ patch.normal_np(ci.p_prev)), ci.tangent)
    fhat = np.array([n0 @ ci.force, a0 @ ci.force, b0 @ ci.force])
    n1, a1, b1 = tangent_frame(-(R @ patch.normal_np(p_new)), ci.tangent)
    return n1 * fhat[0] + a1 * fhat[1] + b1 * fhat[2]


def test_force_used_is_the_planned_force_rotated_with_the_normal():
    """On every contact and frame of a short bottle twist (cylinder sides: the normal moves
    with p) and at random solved points: equal to the numpy form to 1e-15 relative, the
    force's magnitude kept, and its normal component on the new push the old one's."""
    from dexbot.planner import multi
    from dexbot.planner.contact_update import force_used
    from dexbot.planner.plan_types import PlanOptions

    seen = []
    orig = multi.force_used

    def spy(book, c, ci, p_new, k):
        seen.append((book, c, ci, np.array(p_new), k))
        return orig(book, c, ci, p_new, k)

    multi.force_used = spy
    try:
        multi.MultiPlanner(load_task("bottle_twist"), options=PlanOptions(max_frames=4)).run()
    finally:
        multi.force_used = orig
    assert len(seen) >= 12
    rng = np.random.default_rng(5)
    for book, c, ci, p_new, k in seen:
        for p in (p_new, p_new + rng.normal(scale=3e-3, size=3), np.array(ci.p_prev)):
            got, ref = force_used(book, c, ci, p, k), _force_used_numpy(book, c, ci, p, k)
            scale = max(float(np.linalg.norm(ref)), 1e-300)
            assert np.max(np.abs(got - ref)) <= 1e-15 * scale + 1e-300
            assert np.linalg.norm(got) == pytest.approx(np.linalg.norm(ci.force), rel=1e-12)
            R = book.states.rotation[k]
            push_old = -(R @ book.object_normal(c.id, ci.p_prev))
            push_new = -(R @ book.object_normal(c.id, p))
            assert got @ push_new == pytest.approx(ci.force @ push_old, rel=1e-12, abs=1e-12)


def _split_plain(runs, plan):
    """The plain form `MultiPlanner._split` replaced: fancy indices and dataclasses.replace."""
    from dexbot.planner.multi import role_of

    out = {}
    for r in runs:
        idx = [i for i, c in enumerate(plan.contacts) if role_of(c.id) == r.role]
        d = plan.diagnostics
        out[r.role] = dataclasses.replace(
            plan, contacts=tuple(plan.contacts[i] for i in idx),
            added=tuple(c for c in plan.added if role_of(c.id) == r.role),
            lambdas=plan.lambdas[idx], bases_world=plan.bases_world[idx],
            forces_world=plan.forces_world[idx],
            diagnostics=dataclasses.replace(d, normal_force_N=d.normal_force_N[idx],
                                            friction_ratio=d.friction_ratio[idx]))
    return out


def _same(a, b) -> bool:
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(x is y or _same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_split_gives_each_hand_its_part_of_the_force_plan():
    """`MultiPlanner._split` against the plain form, on the first force plan of the two-hand
    carry with its hands' contacts in plan order and interleaved (as after §4.3 appends an
    added contact), twice each (the rows' memo)."""
    from dexbot.planner.multi import MultiPlanner
    from dexbot.planner.plan_types import PlanOptions

    task = load_task("carry_box_two_hands")
    mp = MultiPlanner(task, options=PlanOptions(max_frames=2))
    mp.run()
    forces = mp._force_stage()
    plan = forces.plan_once(0, [c for r in mp.runs for c in r.contacts], None)
    m = len(plan.contacts)
    order = [i for j in range(m // 2) for i in (j, m - 1 - j)] + ([m // 2] if m % 2 else [])
    d = plan.diagnostics
    mixed = dataclasses.replace(
        plan, contacts=tuple(plan.contacts[i] for i in order), added=plan.contacts[-1:],
        lambdas=plan.lambdas[order], bases_world=plan.bases_world[order],
        forces_world=plan.forces_world[order],
        diagnostics=dataclasses.replace(d, normal_force_N=d.normal_force_N[order],
                                        friction_ratio=d.friction_ratio[order]))
    for p in (plan, mixed, plan, mixed):
        got, ref = mp._split(p), _split_plain(mp.runs, p)
        assert list(got) == list(ref) == [r.role for r in mp.runs]
        for role in ref:
            assert _same(got[role], ref[role])
            assert len(got[role].contacts) >= 2


@pytest.mark.parametrize("name", ["carry_box_wrist", "lift_box_wrist", "turn_box_wrist"])
def test_wrist_inputs_made_once_are_the_tasks_numbers(name):
    """`WristTrack.input`/`motion` with the numbers made once per plan: a prescribed base's
    twist and rate are the task's base states at the frame, a planned base's bounds its
    start plus the task's range, every field not set by the mode BaseInput's default; the
    shared arrays are read-only."""
    from dexbot.planner.synthesis import BaseInput
    from dexbot.planner.wrist import WristTrack

    task = load_task(name)
    track = WristTrack(task, 12)
    s = task.base_states(range(12))
    w = task.hand.wrist
    default = BaseInput()
    for k in (2, 7, 11):
        b = track.input(k)
        assert b is not None
        if track.mode == "prescribed":
            assert np.array_equal(b.twist, np.r_[s.velocity_m_s[k], s.angular_velocity_rad_s[k]])
            assert np.array_equal(b.rate, np.r_[s.acceleration_m_s2[k],
                                                s.angular_acceleration_rad_s2[k]])
            twist, rate = track.motion(k)
            assert np.array_equal(twist, b.twist) and np.array_equal(rate, b.rate)
            assert not twist.flags.writeable
            same = [f.name for f in dataclasses.fields(BaseInput)
                    if f.name not in ("twist", "rate")]
        else:
            p0 = s.position_m[0]
            assert np.array_equal(b.lower, p0 + np.asarray(w.position_lower_m, float))
            assert np.array_equal(b.upper, p0 + np.asarray(w.position_upper_m, float))
            assert b.max_speed_m_s == w.max_speed_m_s and b.weight == w.weight
            assert np.array_equal(b.prev, track.pose(k - 1)[:3, 3])
            assert np.array_equal(b.prev2, track.pose(k - 2)[:3, 3])
            assert b.prev.flags.writeable and not b.lower.flags.writeable
            same = ["twist", "rate"]
            if track.base_mode == "planned_pose":
                assert np.array_equal(b.orientation_lower, w.orientation_lower_rad)
                assert b.orientation_weight == w.orientation_weight
            else:
                same += ["rot_prev", "delta_prev", "phi_prev", "phi_map", "orientation_lower",
                         "orientation_upper", "orientation_weight"]
        for f in same:
            a, d = getattr(b, f), getattr(default, f)
            assert np.array_equal(a, d) if isinstance(d, np.ndarray) else a == d, f
