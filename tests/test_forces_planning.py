"""The force planner's behaviours on the LEAP Hand (Liu 2009, §4.2–4.3): lifting with the
grasp's own contacts, adding contacts for a heavy box, failing clearly on an impossible motion,
and smoother forces than the same constraints without Eq. 3."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml
from plan_checks import plan_all

from dexbot.errors import InfeasibleWrenchError, PlanningError
from dexbot.planner.contacts import detect_contacts, make_contact
from dexbot.planner.forces import ForcePlanner
from dexbot.robot import GRAVITY_M_S2 as G
from dexbot.task import load_task, task_from_dict

PINCH = Path(__file__).parent / "data" / "pinch_lift_box.yaml"
"""A thumb–index pinch lifting a 100 g box 5 cm (the former configs/lift_box.yaml)."""


def lift_raw() -> dict:
    return yaml.safe_load(PINCH.read_text())


def table_lift(mass: float, grip: float, rise_m: float = 0.05, rise_s: float = 1.0) -> dict:
    """The pinch lift, but the box starts on a table (its bottom face) and leaves it at 0.3 s."""
    raw = lift_raw()
    raw["object"]["mass_kg"] = mass
    raw["planner"]["grip_force_limit_N"] = grip
    c = raw["object"]["position_m"]
    up = [c[0] - rise_m, c[1], c[2]]  # world up is base -x
    raw["trajectory"]["keyframes"] = [{"time_s": 0.3, "position_m": c},
                                      {"time_s": 0.3 + rise_s, "position_m": up},
                                      {"time_s": 0.6 + rise_s, "position_m": up}]
    hx, hy, hz = (s / 2 for s in raw["object"]["size_m"])
    raw["environment"] = [{
        "name": "table", "normal": [0, 0, 1], "friction": 0.5,
        "points_m": [[hx, sy * hy, sz * hz] for sy in (-1, 1) for sz in (-1, 1)],
        "phases": [{"start_s": 0.0, "end_s": 0.3, "state": "resting"}]}]
    return raw



@pytest.mark.parametrize(("name", "n_contacts"), [(PINCH, 2), ("lift_box", 3)],
                         ids=["pinch", "lift_box"])
def test_light_box_lifts_with_its_initial_contacts(leap_hand, name, n_contacts: int) -> None:
    task = load_task(name)
    contacts = detect_contacts(leap_hand, task)
    planner = ForcePlanner(task, leap_hand)
    assert planner.grip_force_limit_N == leap_hand.servo_map.grip_force_limit_N == 30.0
    q = task.grasp_vector(leap_hand.joint_names)
    plans = plan_all(planner, contacts, q, range(task.n_frames))
    assert all(not p.added for p in plans)
    assert all(len(p.contacts) == n_contacts for p in plans)
    for p in plans:
        assert np.all(p.diagnostics.residual < 1e-9)
        # the fingertips carry the weight and the lift's inertia between them
        states = task.object_states(p.frames)
        need = task.object.mass_kg * (states.acceleration_m_s2[:, 2] + G)
        assert np.allclose(p.forces_world[:, :, 2].sum(axis=0), need, atol=1e-9)


def test_heavy_box_gets_contacts_next_to_the_most_loaded_one(leap_hand) -> None:
    light = task_from_dict(table_lift(0.05, 1.0), "light")
    heavy = task_from_dict(table_lift(0.2, 1.0), "heavy")
    # statics by hand: two fingertips hold at most 2 μ f_max = 1.6 N; the heavy box weighs 1.96
    assert 0.2 * G > 2 * 0.8 * 1.0 and 0.05 * G * 1.1 < 2 * 0.8 * 1.0
    q = light.grasp_vector(leap_hand.joint_names)
    light_plans = plan_all(ForcePlanner(light, leap_hand), detect_contacts(leap_hand, light), q,
                           range(light.n_frames))
    assert all(not p.added for p in light_plans)

    planner = ForcePlanner(heavy, leap_hand)
    contacts = detect_contacts(leap_hand, heavy)
    plans = plan_all(planner, contacts, q, range(heavy.n_frames))
    adding = [p for p in plans if p.added]
    assert adding, "the heavy box must make the planner add contacts"
    first = adding[0]
    lift_off = round(0.3 * heavy.planner.frame_rate_hz)  # the table lets go
    assert first.k == lift_off - planner.n + 1  # ... seen first at the window's last frame
    for c in first.added:
        assert c.is_added and c.added_frame == first.k
        assert c.established_frame == first.k + planner.n - 1  # added to the last frame
    # the most loaded contact just before: both fingertips carry the same load, and the
    # first added contact is on a link next to one of them (its parent, the middle phalanx)
    before = plans[first.k - 1]
    loads = np.linalg.norm(before.forces_world[:, -1], axis=1)
    loaded = {before.contacts[i].link for i in np.flatnonzero(loads >= loads.max() - 1e-9)}
    parent = leap_hand.link_parent
    neighbours = {parent[link] for link in loaded} | {child for child, par in parent.items()
                                                      if par in loaded}
    assert first.added[0].link in neighbours, (first.added[0].link, loaded)
    # the added contacts carry force from their established frame on, and the plan holds
    last = plans[-1]
    assert len(last.contacts) > 2
    assert np.all(last.diagnostics.normal_force_N[2:, 0] >= 0.0)
    assert last.diagnostics.normal_force_N[2:, 0].sum() > 0.1
    for p in plans:
        assert np.all(p.diagnostics.residual < 1e-9)
        assert np.all(p.diagnostics.normal_force_N <= 1.0 + 1e-9)


def test_impossible_motion_fails_naming_frame_and_wrench(leap_hand) -> None:
    task = task_from_dict(table_lift(3.0, 1.0), "impossible")
    planner = ForcePlanner(task, leap_hand)
    contacts = detect_contacts(leap_hand, task)
    q = task.grasp_vector(leap_hand.joint_names)
    with pytest.raises(InfeasibleWrenchError) as info:
        plan_all(planner, contacts, q, range(task.n_frames))
    message = str(info.value)
    assert "frame 9 (t = 0.300 s)" in message
    assert "unbalanced force" in message and "N·m" in message
    assert "even after adding" in message and "unsuitable" in message
    assert isinstance(info.value, PlanningError)


def test_a_grasp_that_cannot_hold_at_the_start_fails_at_frame_0(leap_hand) -> None:
    raw = lift_raw()
    raw["object"]["mass_kg"] = 10.0
    task = task_from_dict(raw, "too_heavy")
    with pytest.raises(InfeasibleWrenchError, match=r"frame 0 .*current frame"):
        ForcePlanner(task, leap_hand).plan(0, detect_contacts(leap_hand, task))


def _changes(forces: np.ndarray) -> float:
    """Σ_t ‖f^t - f^{t-1}‖² over a sequence (contacts × frames × 3)."""
    return float(np.sum(np.diff(forces, axis=1) ** 2))


def test_planned_forces_are_smoother_than_without_eq3() -> None:
    # a box turning and swaying, held at four faces: the load moves between the contacts
    keys = [{"time_s": float(t), "position_m": [0.1 + 0.02 * np.sin(4 * t), 0.0, 0.03 * t],
             "orientation": {"rotvec_rad": [0.3 * np.sin(3 * t), 0.2 * t, 0.0]}}
            for t in np.linspace(0.2, 1.2, 6)]
    raw = {"hand": {"name": "leap_hand"},
           "grasp": {"joint_angles_rad": {str(i): 0.0 for i in range(16)}},
           "object": {"shape": "box", "size_m": [0.04, 0.06, 0.08], "mass_kg": 0.3,
                      "friction": 0.6, "position_m": [0.1, 0.0, 0.0]},
           "trajectory": {"keyframes": keys}}
    task = task_from_dict(raw, "sway")
    R0, _ = task.object_pose_world(0)
    half = np.array([0.02, 0.03, 0.04])
    contacts = [make_contact(f"c{i}", "x", np.zeros(3), np.array(n) * half, task.object.shape,
                             R0) for i, n in enumerate([(1, 0, 0), (-1, 0, 0), (0, 1, 0),
                                                        (0, -1, 0)])]
    planner = ForcePlanner(task, grip_force_limit_N=10.0)
    applied = np.stack([planner.plan(k, contacts).forces_world[:, 0]
                        for k in range(task.n_frames)], axis=1)
    # the same constraints (Eq. 4) without the objective: a feasible point of each frame's LP
    lp = planner._lp(len(contacts))
    free = []
    for k in range(task.n_frames):
        blk = planner.problem(k, contacts, 1)
        ok, value, _, lam = lp.solve(blk, 0.05)
        assert ok and value < 1e-9
        R = blk.R[0]
        free.append([R @ blk.F[c, 0] @ lam[4 * c:4 * c + 4] for c in range(len(contacts))])
    free_forces = np.array(free).transpose(1, 0, 2)
    assert _changes(applied) < 0.2 * _changes(free_forces)
    # both satisfy Newton–Euler: the smoothness is not bought by violating physics
    states = task.object_states(range(task.n_frames))
    need = task.object.mass_kg * (states.acceleration_m_s2 + np.array([0, 0, G]))
    for seq in (applied, free_forces):
        assert np.allclose(seq.sum(axis=0), need, atol=1e-8)


@pytest.mark.parametrize("window", [5, 10])
def test_any_window_from_5_to_10_works(leap_hand, window: int) -> None:
    task = load_task(PINCH)
    planner = ForcePlanner(task, leap_hand, window=window)
    contacts = detect_contacts(leap_hand, task)
    plan = None
    for k in range(0, task.n_frames, 5):
        plan = planner.plan(k, contacts)
        assert plan.lambdas.shape == (2, window, 4)
        assert np.all(plan.diagnostics.residual < 1e-9)
    assert plan is not None and plan.frames[-1] == plan.k + window - 1


def test_replanning_is_repeatable_and_warm_start_changes_nothing(leap_hand) -> None:
    task = load_task(PINCH)
    contacts = detect_contacts(leap_hand, task)
    a = ForcePlanner(task, leap_hand)
    for k in range(12):
        plan_a = a.plan(k, contacts)
    again = a.plan(11, contacts)  # the same frame again: same anchor (frame 10), same answer
    assert np.allclose(again.forces_world, plan_a.forces_world, atol=1e-10)
    # a cold planner given the same anchor finds the same forces
    anchor = {c.id: f for c, f in zip(contacts, a._applied[10].values(), strict=True)}
    cold = ForcePlanner(task, leap_hand).plan(11, contacts, previous_forces=anchor)
    assert np.allclose(cold.forces_world, plan_a.forces_world, atol=1e-7)
    assert plan_a.diagnostics.qp_iterations <= cold.diagnostics.qp_iterations


def test_previous_forces_anchor_the_first_frame(leap_hand) -> None:
    task = load_task(PINCH)
    contacts = detect_contacts(leap_hand, task)
    planner = ForcePlanner(task, leap_hand)
    base = planner.plan(0, contacts, commit=False)
    # anchoring at a much larger squeeze keeps the first frame near it (Eq. 3)
    squeeze = {c.id: 5.0 * (-c.normal) for c in contacts}
    anchored = planner.plan(0, contacts, previous_forces=squeeze, commit=False)
    assert np.all(anchored.diagnostics.normal_force_N[:, 0] >
                  base.diagnostics.normal_force_N[:, 0] + 1.0)
    assert np.all(anchored.diagnostics.residual < 1e-9)
    with pytest.raises(PlanningError, match="duplicate"):
        planner.plan(0, [contacts[0], copy.copy(contacts[0])])


def test_candidate_contact_and_feasibility_api(leap_hand) -> None:
    task = task_from_dict(table_lift(0.2, 1.0), "heavy")
    planner = ForcePlanner(task, leap_hand)
    contacts = detect_contacts(leap_hand, task)
    q = task.grasp_vector(leap_hand.joint_names)
    index = next(c for c in contacts if c.link == "fingertip")
    cand = planner.candidate_contact(index, q, 0, 9)
    assert cand is not None and cand.is_added and cand.established_frame == 9
    assert cand.link == leap_hand.link_parent["fingertip"] == "dip"
    assert np.allclose(cand.normal, index.normal)  # the same face of the box (object +z)
    # on the table the two fingertips suffice; in the air they do not, by what their friction
    # cannot carry: m (g + a) - 2 μ f_max (the pyramids' edges are vertical)
    assert planner.feasibility(0, contacts).feasible
    lifted = planner.feasibility(9, contacts)
    assert not lifted.feasible
    a = task.object_states([9]).acceleration_m_s2[0, 2]
    assert a > 0.1
    assert lifted.unbalanced_wrench[2] == pytest.approx(0.2 * (G + a) - 2 * 0.8 * 1.0, abs=1e-7)
    thumb = next(c for c in contacts if c.link == "thumb_fingertip")
    second = planner.candidate_contact(thumb, q, 0, 9, exclude_links={"dip", "fingertip"})
    assert second is not None and second.link == "thumb_dip"
    assert planner.feasibility(9, [*contacts, cand, second]).feasible


def test_daqp_binding_solves_a_window_like_the_casadi_plugin_and_warm_starts(leap_hand):
    """The window QP through DAQP's own binding (dense, warm-started active set) gives the
    casadi DAQP plugin's forces, and restarted from its own solution needs fewer iterations."""
    from dexbot.planner.forces.problem import WarmStart
    from dexbot.planner.forces.window_qp import DaqpWindowQP, WindowQP

    task = load_task("drag_box_heavy")  # hand contacts and the table's sliding points
    contacts = detect_contacts(leap_hand, task)
    planner = ForcePlanner(task, leap_hand, qp_solver="daqp")
    problem = planner.problem(3, contacts, planner.n)
    layout = planner._layout(len(contacts), planner.n)
    dense, plugin = DaqpWindowQP(layout), WindowQP(layout, "daqp")
    cold, ref = dense.solve(problem), plugin.solve(problem)
    assert cold.success and ref.success and problem.accepts(cold, len(contacts))
    assert np.allclose(cold.f_world, ref.f_world, atol=1e-8)
    assert cold.objective == pytest.approx(ref.objective, rel=1e-9, abs=1e-12)
    warm = dense.solve(problem.replace(warm=WarmStart(cold.x, cold.lam_x, cold.lam_a)))
    assert warm.success and warm.stats["iter_count"] < cold.stats["iter_count"]
    assert np.allclose(warm.f_world, cold.f_world, atol=1e-9)


@pytest.mark.parametrize("frame", [3, 20])
def test_daqp_least_distance_form_gives_the_forces_of_daqp_own_factorisation(
        leap_hand, monkeypatch, frame):
    """The window QP factorised here (λ fixed at zero removed, R⁻¹ from LAPACK, DAQP on the
    identity Hessian) and factorised by DAQP itself give the same forces and objective, cold
    and warm-started, on drag windows with the table's sliding points (many fixed λ)."""
    from dexbot.planner.forces import window_qp
    from dexbot.planner.forces.problem import WarmStart

    task = load_task("drag_box_heavy")
    contacts = detect_contacts(leap_hand, task)
    planner = ForcePlanner(task, leap_hand, qp_solver="daqp")
    problem = planner.problem(frame, contacts, planner.n)
    layout = planner._layout(len(contacts), planner.n)
    results = {}
    for name, threshold in (("own", 10**6), ("ldp", 0)):
        monkeypatch.setattr(window_qp, "LDP_MIN_VARIABLES", threshold)
        qp = window_qp.DaqpWindowQP(layout)
        cold = qp.solve(problem)
        warm = qp.solve(problem.replace(warm=WarmStart(cold.x, cold.lam_x, cold.lam_a)))
        assert cold.success and warm.success and problem.accepts(cold, len(contacts))
        results[name] = (cold, warm)
    fixed = int(np.sum(problem.free == 0))
    assert fixed > 0  # the case the reduction is for
    (own, own_w), (ldp, ldp_w) = results["own"], results["ldp"]
    assert np.allclose(ldp.f_world, own.f_world, atol=1e-8)
    assert np.allclose(ldp_w.f_world, own_w.f_world, atol=1e-8)
    assert ldp.objective == pytest.approx(own.objective, rel=1e-9, abs=1e-12)
    assert ldp_w.stats["iter_count"] <= ldp.stats["iter_count"]
    assert np.all(ldp.x[problem.free.transpose(1, 0, 2).ravel() == 0] == 0.0)
