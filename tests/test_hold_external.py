"""hold_external (§6 Withstand external forces): its grasp (the scenario's `planner.motion_weight`
is tested in tests/test_motion_weight.py).

The grasp: a tripod with the thumb opposite the midpoint of the index and middle tips. Measured
with the §4.3 LP (`ForcePlanner.feasibility`, joint torque caps on) against the earlier tripod
(drag_box_light's grasp held in the air, the thumb outside the fingers' span), which needed
almost all of μ with gravity alone and could not withstand the twisting torque within the caps."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import yaml

from dexbot.paths import configs_dir
from dexbot.planner.contacts import detect_contacts
from dexbot.planner.forces import ForcePlanner
from dexbot.task import load_task, task_from_dict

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
