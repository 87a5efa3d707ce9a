"""The force planner's opt-in safety margins (`planner.friction_margin`,
`planner.min_normal_force_N`): loading and validation of the keys, forces planned strictly
inside the full-μ friction cone, a floor on every active contact's normal force, and the
defaults reproducing the paper's formulation exactly."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import yaml
from plan_checks import plan_all

from dexbot.errors import PlanningError, TaskError
from dexbot.paths import configs_dir
from dexbot.planner.contacts import detect_contacts
from dexbot.planner.forces import ForcePlanner
from dexbot.planner.friction import friction_ratio, tangent_frame
from dexbot.task import load_task, task_from_dict
from dexbot.task.model import PlannerSettings


def raw_task(name: str) -> dict:
    return yaml.safe_load((configs_dir() / f"{name}.yaml").read_text())


def with_margins(task, margin: float = 1.0, fmin: float = 0.0):
    return dataclasses.replace(task, planner=dataclasses.replace(
        task.planner, friction_margin=margin, min_normal_force_N=fmin))



def full_mu_ratios(task, plans) -> np.ndarray:
    """|f_t| / (μ f_n) of every active hand contact and frame, against the object's full μ
    (the pyramid's diamond norm, as `friction.friction_ratio`)."""
    out = []
    mu = task.object.friction
    for p in plans:
        R = task.object_states(p.frames).rotation
        for i, c in enumerate(p.contacts):
            for t in range(len(p.frames)):
                f = R[t].T @ p.forces_world[i, t]  # object frame
                if np.linalg.norm(f) > 1e-9:
                    out.append(friction_ratio(f, c.push, mu, c.tangent))
    return np.array(out)


# -- the task keys ----------------------------------------------------------------------------
def test_defaults_are_the_papers_formulation() -> None:
    d = PlannerSettings()
    assert d.friction_margin == 1.0 and d.min_normal_force_N == 0.0
    task = load_task("drag_box_light")
    assert task.planner.friction_margin == 1.0 and task.planner.min_normal_force_N == 0.0


def test_margin_keys_load() -> None:
    raw = raw_task("lift_box")
    raw["planner"].update(friction_margin=0.7, min_normal_force_N=0.2)
    task = task_from_dict(raw, "m.yaml")
    assert task.planner.friction_margin == 0.7
    assert task.planner.min_normal_force_N == 0.2


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("friction_margin", 0.0, ["planner.friction_margin", "positive"]),
        ("friction_margin", 1.2, ["planner.friction_margin", "(0, 1]"]),
        ("friction_margin", "0.7", ["planner.friction_margin", "number"]),
        ("min_normal_force_N", -0.1, ["planner.min_normal_force_N", "≥ 0"]),
        ("min_normal_force_N", 3.0, ["planner.min_normal_force_N", "grip_force_limit_N"]),
    ],
)
def test_bad_margin_keys_give_clear_errors(key: str, value, words: list[str]) -> None:
    raw = copy.deepcopy(raw_task("pivot_box"))  # grip_force_limit_N: 2.0
    raw["planner"][key] = value
    with pytest.raises(TaskError) as info:
        task_from_dict(raw, "bad.yaml")
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


def test_planner_rejects_a_minimum_above_the_grip_limit(leap_hand) -> None:
    task = with_margins(load_task("lift_box"), fmin=2.0)
    with pytest.raises(PlanningError, match="min_normal_force_N"):
        ForcePlanner(task, leap_hand, grip_force_limit_N=1.0)


# -- friction_margin --------------------------------------------------------------------------
def test_friction_margin_plans_inside_the_full_cone(leap_hand) -> None:
    base = with_margins(load_task("lift_box"))  # the tripod lift with the paper's cones
    contacts = detect_contacts(leap_hand, base)
    q = base.grasp_vector(leap_hand.joint_names)
    frames = range(0, base.n_frames, 3)
    paper = plan_all(ForcePlanner(base, leap_hand), contacts, q, frames)
    # the paper's minimal-change forces sit on the cone
    assert full_mu_ratios(base, paper).max() > 1 - 1e-6

    margin = 0.7
    task = with_margins(base, margin=margin)
    planner = ForcePlanner(task, leap_hand)
    assert planner.mu_hand == pytest.approx(margin * base.object.friction)
    plans = plan_all(planner, contacts, q, frames)
    ratios = full_mu_ratios(task, plans)
    assert ratios.max() <= margin * (1 + 1e-6)
    for p in plans:
        assert np.all(p.diagnostics.residual < 1e-9)
        # the diagnostics judge against the planned (margin) cone: its boundary is ratio 1
        assert p.diagnostics.friction_ratio.max() <= 1 + 1e-6
        for i, c in enumerate(p.contacts):
            _, t1, t2 = tangent_frame(c.push, c.tangent)
            R = task.object_states(p.frames).rotation
            for t in range(len(p.frames)):
                f = R[t].T @ p.forces_world[i, t]
                fn = f @ np.asarray(c.push) / np.linalg.norm(c.push)
                assert abs(f @ t1) + abs(f @ t2) <= margin * task.object.friction * fn + 1e-9
    # the worst contact uses the whole margin cone (the QP still takes the minimal change)
    assert max(p.diagnostics.friction_ratio.max() for p in plans) > 1 - 1e-6


# -- min_normal_force_N -----------------------------------------------------------------------
def test_min_normal_force_bounds_every_active_contact(leap_hand) -> None:
    base = with_margins(load_task("pinch_disc"))  # the paper's formulation (the YAML sets 0.6 N)
    contacts = detect_contacts(leap_hand, base)
    q = base.grasp_vector(leap_hand.joint_names)
    frames = range(0, base.n_frames, 4)
    paper = plan_all(ForcePlanner(base, leap_hand), contacts, q, frames)
    fmin = 0.2
    # without the bound, some contact carries less than the servos resolve
    assert min(float(p.diagnostics.normal_force_N.min()) for p in paper) < fmin

    task = with_margins(base, fmin=fmin)
    plans = plan_all(ForcePlanner(task, leap_hand), contacts, q, frames)
    for p in plans:
        assert np.all(p.diagnostics.residual < 1e-9)
        assert np.all(p.diagnostics.normal_force_N >= fmin * (1 - 1e-9))
        assert np.all(p.diagnostics.normal_force_N <= task.planner.grip_force_limit_N + 1e-9
                      if task.planner.grip_force_limit_N is not None else True)


def test_the_feasibility_lp_sees_the_minimum(leap_hand) -> None:
    task = with_margins(load_task("pinch_disc"), fmin=0.2)
    contacts = detect_contacts(leap_hand, task)
    planner = ForcePlanner(task, leap_hand)
    feas = planner.feasibility(0, contacts)
    assert feas.feasible
    assert np.all(feas.lambdas.sum(axis=1) >= 0.2 * (1 - 1e-9))


def test_both_margins_together(leap_hand) -> None:
    base = load_task("lift_box")
    contacts = detect_contacts(leap_hand, base)
    q = base.grasp_vector(leap_hand.joint_names)
    task = with_margins(base, margin=0.7, fmin=0.3)
    plans = plan_all(ForcePlanner(task, leap_hand), contacts, q, range(0, task.n_frames, 5))
    assert full_mu_ratios(task, plans).max() <= 0.7 * (1 + 1e-6)
    assert all(np.all(p.diagnostics.normal_force_N >= 0.3 * (1 - 1e-9)) for p in plans)


def test_explicit_defaults_change_nothing(leap_hand) -> None:
    base = load_task("drag_box_light")  # no margin keys
    contacts = detect_contacts(leap_hand, base)
    q = base.grasp_vector(leap_hand.joint_names)
    a = plan_all(ForcePlanner(base, leap_hand), contacts, q, range(6))
    b = plan_all(ForcePlanner(with_margins(base, 1.0, 0.0), leap_hand), contacts, q, range(6))
    for pa, pb in zip(a, b, strict=True):
        assert np.array_equal(pa.forces_world, pb.forces_world)
        assert np.array_equal(pa.lambdas, pb.lambdas)
