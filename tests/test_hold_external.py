"""hold_external (§6 Withstand external forces) and the opt-in `planner.motion_weight`.

The grasp: a tripod with the thumb opposite the midpoint of the index and middle tips. Measured
with the §4.3 LP (`ForcePlanner.feasibility`, joint torque caps on) against the earlier tripod
(drag_box_light's grasp held in the air, the thumb outside the fingers' span), which needed
almost all of μ with gravity alone and could not withstand the twisting torque within the caps.

The objective: Eq. 8 plus motion_weight·Σ(q − q_prev)² still reshapes the hand, but not at its
speed limit (the paper's Eq. 8 alone moves the thumb 0.2 rad per frame, 6 rad/s)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import yaml

from dexbot.errors import TaskError
from dexbot.paths import configs_dir
from dexbot.planner.contacts import detect_contacts
from dexbot.planner.forces import ForcePlanner
from dexbot.planner.loop import PlanOptions, plan_task
from dexbot.task import load_task, task_from_dict
from dexbot.task.model import PlannerSettings

PHASES = {"gravity": 3, "force": 15, "torque": 35}  # frames: held, 0.3 N sideways, 4 mN·m


def raw_task(name: str) -> dict:
    return yaml.safe_load((configs_dir() / f"{name}.yaml").read_text())


def old_tripod():
    """hold_external as it was: drag_box_light's grasp (`scenarios._PINCH3`), 5 cm higher."""
    raw = copy.deepcopy(raw_task("hold_external"))
    drag = raw_task("drag_box_light")
    raw["grasp"] = drag["grasp"]
    raw["hand"]["base_position_m"] = list(np.add(drag["hand"]["base_position_m"], [0, 0, 0.05]))
    raw["object"]["position_m"] = drag["object"]["position_m"]
    raw["trajectory"]["keyframes"][0]["position_m"] = drag["object"]["position_m"]
    return task_from_dict(raw, "old_hold_external.yaml")


def feasible(task, hand, margin: float, frames) -> dict[int, bool]:
    task = dataclasses.replace(task, planner=dataclasses.replace(
        task.planner, friction_margin=margin, min_normal_force_N=0.0, joint_torque_limits=True))
    planner = ForcePlanner(task, hand)
    contacts = detect_contacts(hand, task)
    return {f: planner.feasibility(f, contacts).feasible for f in frames}


def test_the_thumb_opposes_the_midpoint_of_the_fingers(leap_hand) -> None:
    contacts = {c.link: c.p for c in detect_contacts(leap_hand, load_task("hold_external"))}
    mid = (contacts["fingertip"] + contacts["fingertip_2"]) / 2
    assert abs(contacts["thumb_fingertip"][1] - mid[1]) < 1.5e-3  # along the 10 cm face [m]
    old = {c.link: c.p for c in detect_contacts(leap_hand, old_tripod())}
    assert old["thumb_fingertip"][1] > old["fingertip"][1] > old["fingertip_2"][1]  # outside


def test_the_grasp_holds_every_phase_within_the_torque_caps_with_margin(leap_hand) -> None:
    task = load_task("hold_external")
    assert task.planner.joint_torque_limits and task.planner.friction_margin == 0.5
    # the task's own margin at every frame, and a margin of 0.3 (measured limit 0.25) per phase
    assert all(feasible(task, leap_hand, 0.5, range(task.n_frames)).values())
    assert all(feasible(task, leap_hand, 0.3, PHASES.values()).values())


def test_the_old_tripod_needed_almost_all_of_mu(leap_hand) -> None:
    task = old_tripod()
    assert not feasible(task, leap_hand, 0.7, [PHASES["gravity"]])[PHASES["gravity"]]
    assert not feasible(task, leap_hand, 1.0, [PHASES["torque"]])[PHASES["torque"]]


# -- planner.motion_weight --------------------------------------------------------------------
def test_motion_weight_defaults_to_the_papers_objective() -> None:
    assert PlannerSettings().motion_weight == 0.0
    assert load_task("drag_box_light").planner.motion_weight == 0.0
    assert load_task("hold_external").planner.motion_weight == 1.0


def test_a_negative_motion_weight_is_refused() -> None:
    raw = copy.deepcopy(raw_task("hold_external"))
    raw["planner"]["motion_weight"] = -1.0
    with pytest.raises(TaskError, match=r"planner\.motion_weight"):
        task_from_dict(raw, "bad.yaml")


def test_motion_weight_slows_the_reshaping_without_freezing_the_hand(leap_hand) -> None:
    task = load_task("hold_external")
    options = PlanOptions(max_frames=14)  # the forces start changing at frame 4

    def run(w: float):
        t = dataclasses.replace(task, planner=dataclasses.replace(task.planner, motion_weight=w))
        r = plan_task(t, leap_hand, options)
        assert r.stats["max_residual"] < 1e-6
        return np.abs(np.diff(r.q, axis=0)).max(), np.abs(r.q - r.q[0]).max()

    step0, _ = run(0.0)
    step1, dev1 = run(1.0)
    speed_limit = 6.0 * task.dt_s  # hardware/leap_hand/servo_map.yaml: 6 rad/s
    assert step0 == pytest.approx(speed_limit, rel=1e-3)  # Eq. 8 alone: at the speed limit
    assert step1 < 0.2 * speed_limit
    assert dev1 > 0.05  # [rad]: the hand still reshapes (the ablation moves it < 1e-5 rad)


def test_the_plan_header_records_the_motion_weight(tmp_path, capsys) -> None:
    import json

    from dexbot.cli import main

    out = tmp_path / "hold.npz"
    assert main(["plan", "hold_external", "-o", str(out), "--frames", "3", "--quiet"]) == 0
    assert "planner.motion_weight" in capsys.readouterr().out
    header = json.loads(str(np.load(out)["header_json"]))
    assert header["planner"]["objective"] == "equilibrium"
    assert header["planner"]["motion_weight"] == 1.0
    assert "1*sum((q - q_prev)^2)" in header["planner"]["objective_formula"]
