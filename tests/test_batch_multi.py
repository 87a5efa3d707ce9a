"""`dexbot batch` on tasks of several hands and objects: parameter paths by role and name, one
bundle (and plan-header digest) per hand, the planner of several hands and its validation in one
scene, v2 plan files and the index's `detail` column, through the in-process runner (no Ray: the
workers run the same `VariantRunner.run`; tests/test_batch_ray.py covers the Ray dispatch)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from dexbot.batch import run_batch
from dexbot.batch.bundle import HandBundle
from dexbot.batch.regrasp import is_geometric
from dexbot.batch.runner import hand_references, jobs_for, pack_bundles
from dexbot.batch.sweep import SweepError, sweep_from_dict
from dexbot.batch.tree import parse_path, resolve_steps
from dexbot.paths import configs_dir
from dexbot.robot.hand import Hand
from dexbot.trajectory import load_plan

REPO = Path(__file__).resolve().parents[1]
CARRY = "carry_box_two_hands"
MASS = "objects.box.mass_kg"


def carry_sweep(parameters: dict, **top) -> object:
    return sweep_from_dict({"task": CARRY, "parameters": parameters, **top}, source="s.yaml")


def refusal(parameters: dict, task: str = CARRY) -> str:
    with pytest.raises(SweepError) as info:
        sweep_from_dict({"task": task, "parameters": parameters}, source="s.yaml")
    message = str(info.value)
    assert "\n" not in message
    return message


# -- paths ----------------------------------------------------------------------------------------
def test_paths_name_hands_by_role_objects_and_joints_by_name():
    bottle = yaml.safe_load((configs_dir() / "bottle_twist.yaml").read_text())
    assert [h["role"] for h in bottle["hands"]] == ["left", "right"]
    assert resolve_steps(bottle, parse_path("hands.right.grasp.joint_angles_rad.3")) == [
        "hands", 1, "grasp", "joint_angles_rad", "3"]
    assert resolve_steps(bottle, parse_path("objects.lid.mass_kg")) == ["objects", 1, "mass_kg"]
    assert resolve_steps(bottle, parse_path("joints.thread.friction_torque_Nm")) == [
        "joints", 0, "friction_torque_Nm"]
    assert resolve_steps(bottle, parse_path("hands[0].base_position_m")) == [
        "hands", 0, "base_position_m"]
    carry = yaml.safe_load((configs_dir() / f"{CARRY}.yaml").read_text())
    assert resolve_steps(carry, parse_path(MASS)) == ["object", "mass_kg"]  # its one object
    s = carry_sweep({MASS: [0.1, 0.2], "hands.left.grasp.joint_angles_rad.0": [-0.116044]})
    variants = s.variants()
    assert [v.task["object"]["mass_kg"] for v in variants] == [0.1, 0.2]
    assert variants[0].task["hands"][1]["grasp"]["joint_angles_rad"]["0"] == -0.116044
    assert variants[0].task["hands"][0] == s.base["hands"][0]  # the right hand untouched


def test_geometric_paths_of_several_hands_are_recognised():
    assert is_geometric("hands.left.base_position_m[2]")
    assert is_geometric("hands[1].base_orientation")
    assert is_geometric("objects.box.size_m[1]")
    assert not is_geometric("objects.box.mass_kg")
    assert not is_geometric("hands.left.grasp.joint_angles_rad.0")


@pytest.mark.parametrize(("path", "words"), [
    ("hands.middle.base_position_m", ["no hand of role 'middle'", "['right', 'left']"]),
    ("objects.cup.mass_kg", ["no object named 'cup'", "'box'"]),
    ("hands.left.name", ["a hand's name is not swept"]),
    ("hands.right.role", ["a hand's role is not swept"]),
    ("hands.left.base_position_m[2]", ["a hand's base pose is not swept in a task of several"]),
    ("objects.box.position_m[2]", ["an object's pose or a hand's base pose is not swept"]),
    ("hands.left.mass_kg", ["the task refuses"]),
])
def test_bad_paths_are_refused_in_one_line(path, words):
    message = refusal({path: [0.3]})
    for w in words:
        assert w in message, message
    assert f"parameters.{path}" in message or "parameters:" in message


def test_bad_paths_into_several_objects_and_joints_are_refused():
    assert "no object named 'cap'; expected one of ['bottle', 'lid']" in refusal(
        {"objects.cap.mass_kg": [0.1]}, "bottle_twist")
    assert "no joint named 'hinge'; expected one of ['thread']" in refusal(
        {"joints.hinge.friction_torque_Nm": [0.1]}, "bottle_twist")
    assert "no objects: list" not in refusal({"objects.cap.mass_kg": [0.1]}, "bottle_twist")


def test_every_hand_is_bundled_and_named_by_role_in_the_jobs():
    s = carry_sweep({MASS: [0.1]})
    refs = hand_references(s)
    assert {r: f.name for r, (_, f) in refs.items()} == {"right": "leap_hand",
                                                         "left": "leap_hand_left"}
    bundles, digest = pack_bundles(refs)
    assert set(bundles) == {"right", "left"}
    assert bundles["left"].digest == HandBundle.pack(refs["left"][1]).digest
    assert bundles["left"].digest != bundles["right"].digest
    assert digest == f"left={bundles['left'].digest}+right={bundles['right'].digest}"
    (v,) = s.variants(digest)
    job = jobs_for(s, [v], refs)[v.id]
    assert job.hand_folder == ""
    assert job.hand_folders == {r: str(f) for r, (_, f) in refs.items()}
    task = yaml.safe_load(job.task_yaml)
    assert [(h["role"], h["name"]) for h in task["hands"]] == [("right", "leap_hand"),
                                                               ("left", "leap_hand_left")]
    # another hand description, another variant id
    assert s.variants("left=x+right=y")[0].id != v.id


# -- a batch --------------------------------------------------------------------------------------
def test_a_batch_of_two_hands_in_process(tmp_path):
    """Two variants of carry_box_two_hands, 4 frames: one light box (planned, validated, a v2
    plan with each hand's digest), one beyond the fingers' torque caps (infeasible, no plan)."""
    s = carry_sweep({MASS: [0.1, 3.0]}, plan={"frames": 4}, validation={"bus": "inprocess"})
    out = tmp_path / "out"
    report = run_batch(s, out, progress=False, in_process=True)
    assert report.counts == {"ok": 1, "infeasible": 1, "invalid": 0, "error": 0}
    ok, heavy = report.rows
    assert heavy["status"] == "infeasible" and heavy["plan_file"] == ""
    assert "torque cap" in heavy["message"] and "\n" not in heavy["message"]
    assert heavy["detail"] is None

    plan = load_plan(out / ok["plan_file"])
    assert plan.roles == ("right", "left") and plan.object_names == ("box",)
    assert plan.n_frames == 4
    for role, name in (("right", "leap_hand"), ("left", "leap_hand_left")):
        header = plan.hands[role].header
        hand = Hand.load(name)
        assert header["hand_digest"] == hand.description_digest
        assert header["hand_folder"] == str(hand.folder)
    assert plan.header["batch"]["variant"] == ok["variant"]
    assert plan.header["batch"]["params"] == {MASS: 0.1}
    stored = yaml.safe_load(plan.header["task"]["yaml"])
    assert stored["object"]["mass_kg"] == 0.1
    assert [h["name"] for h in stored["hands"]] == ["leap_hand", "leap_hand_left"]

    detail = ok["detail"]
    assert set(detail["hands"]) == {"right", "left"} and set(detail["objects"]) == {"box"}
    assert detail["worst_object"] == "box"
    box = detail["objects"]["box"]
    assert ok["max_pos_err_mm"] == pytest.approx(box["max_pos_err_mm"])
    assert ok["final_pos_err_mm"] == pytest.approx(box["final_pos_err_mm"])
    assert ok["max_pos_err_mm"] < 5.0 and ok["targets_met"] is True
    assert ok["contacts_initial"] == sum(h["contacts_initial"]
                                         for h in detail["hands"].values()) == 6
    assert {h["hand"] for h in detail["hands"].values()} == {"leap_hand", "leap_hand_left"}

    table = pq.read_table(out / "index.parquet").to_pylist()
    assert [r[MASS] for r in table] == [0.1, 3.0]
    assert [r["status"] for r in table] == ["ok", "infeasible"]
    assert json.loads(table[0]["detail"]) == detail and table[1]["detail"] is None

    again = run_batch(s, out, progress=False, in_process=True)  # done: nothing runs again
    assert again.skipped == 2 and again.done_now == 0


def test_a_second_variant_of_the_same_hands_builds_nothing_and_plans_as_a_fresh_worker():
    """`VariantRunner` keeps each set of hands' synthesizer caches (one per role) across
    variants: the second variant of carry_box_two_hands builds no solver, and every variant
    plans bit for bit what a new runner (new caches, nothing planned before) plans for it."""
    from dexbot.batch.worker import VariantRunner

    s = carry_sweep({MASS: [0.1, 0.2]}, plan={"frames": 4}, validation={"bus": "inprocess"})
    refs = hand_references(s)
    bundles, digest = pack_bundles(refs)
    variants = s.variants(digest)
    jobs = jobs_for(s, variants, refs)
    runner = VariantRunner()
    first, second = (runner.run(jobs[v.id], bundles) for v in variants)
    assert first.timing["build_time_s"] > 0.0
    assert second.timing["build_time_s"] == 0.0 and second.worker_variant == 2
    caches = runner.multi_caches(bundles)
    assert set(caches) == {"right", "left"} and caches["right"] is not caches["left"]
    for v, out in zip(variants, (first, second), strict=True):
        fresh = VariantRunner().run(jobs[v.id], bundles)
        assert out.trajectory is not None and fresh.trajectory is not None
        for role in ("right", "left"):
            a, b = out.trajectory.hands[role], fresh.trajectory.hands[role]
            assert np.array_equal(a.q, b.q) and np.array_equal(a.u, b.u)
    assert not np.array_equal(first.trajectory.hands["right"].u,
                              second.trajectory.hands["right"].u)  # two different plans


def test_the_grasps_of_two_hands_made_again_for_a_thicker_box(tmp_path):
    """A geometric parameter of a task of several hands: each variant's task made again from
    the task spec (the hand specs inlined; the box's thickness set in the task spec's object
    and in both hands' specs). At the base thickness the grasp tool finds the bundled task's
    grasps again (they were made by it); a thicker box gets other grasps, planned and
    validated; a box thicker than the hands open is an infeasible grasp."""
    path = "objects.box.size_m[2]"
    s = carry_sweep({path: [0.04, 0.05, 0.12]}, plan={"frames": 4})
    assert s.grasp_spec is not None and s.grasp_spec.name == f"{CARRY}.yaml"
    spec = yaml.safe_load(s.grasp_spec_text)
    assert [e["spec"]["object"]["size_m"] for e in spec["hands"]] == [[0.06, 0.3, 0.04]] * 2
    report = run_batch(s, tmp_path / "out", progress=False, in_process=True)
    base, thick, too_thick = report.rows
    assert [r["status"] for r in report.rows] == ["ok", "ok", "infeasible"], report.rows
    assert too_thick["message"].startswith("grasp: ")
    grasps = {}
    for rec in (base, thick):
        task = yaml.safe_load(load_plan(tmp_path / "out" / rec["plan_file"]).header["task"]["yaml"])
        assert [h["name"] for h in task["hands"]] == ["leap_hand", "leap_hand_left"]
        grasps[rec["params"][path]] = {h["role"]: h["grasp"]["joint_angles_rad"]
                                       for h in task["hands"]}
        assert task["object"]["size_m"][2] == rec["params"][path]
    bundled = {h["role"]: h["grasp"]["joint_angles_rad"] for h in s.base["hands"]}
    for role in ("right", "left"):
        for joint, angle in bundled[role].items():
            assert grasps[0.04][role][joint] == pytest.approx(angle, abs=2e-3)
    moved = max(abs(grasps[0.05][r][j] - bundled[r][j]) for r in bundled for j in bundled[r])
    assert moved > 0.02  # 1 cm thicker: the fingers open


def test_several_objects_and_a_joint_validated_on_the_mock_bus(tmp_path):
    """bottle_twist (two hands, a bottle and its lid on a thread) over the thread's friction,
    validated on the mock bus (the SDK's packets to one pty per hand): each object's and the
    joint's figures in `detail`, the worst object's in the usual columns."""
    s = sweep_from_dict({"task": "bottle_twist",
                         "parameters": {"joints.thread.friction_torque_Nm": [0.03]},
                         "plan": {"frames": 4}, "validation": {"bus": "mockbus"}},
                        source="s.yaml")
    (row,) = run_batch(s, tmp_path / "out", progress=False, in_process=True).rows
    assert row["status"] == "ok", row["message"]
    detail = row["detail"]
    assert detail["bus"] == "mockbus"
    assert set(detail["objects"]) == {"bottle", "lid"} and set(detail["joints"]) == {"thread"}
    worst = max(detail["objects"].values(), key=lambda o: o["max_pos_err_mm"])
    assert detail["objects"][detail["worst_object"]] == worst
    assert row["max_pos_err_mm"] == pytest.approx(worst["max_pos_err_mm"])
    assert row["max_rot_err_deg"] == pytest.approx(
        max(o["max_rot_err_deg"] for o in detail["objects"].values()))
    plan = load_plan(tmp_path / "out" / row["plan_file"])
    assert plan.object_names == ("bottle", "lid") and set(plan.roles) == {"left", "right"}
    assert yaml.safe_load(plan.header["task"]["yaml"])["joints"][0]["friction_torque_Nm"] == 0.03


def test_the_bundled_sweep_on_the_command_line_and_its_plans_validated_again(tmp_path):
    """`dexbot batch configs/sweeps/carry_box_two_hands_mass.yaml --in-process --frames 4`; a
    stored plan validated again by `dexbot validate` (another process, from the file alone)
    gives the figures the index recorded."""
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    out = tmp_path / "carry"
    r = subprocess.run(
        [sys.executable, "-m", "dexbot.cli", "batch",
         str(REPO / "configs" / "sweeps" / "carry_box_two_hands_mass.yaml"), "-o", str(out),
         "--in-process", "--frames", "4", "--quiet"],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-1500:]
    assert "in this process (no Ray)" in r.stdout.splitlines()[0]
    table = pq.read_table(out / "index.parquet").to_pylist()
    assert [row[MASS] for row in table] == [0.1, 0.2, 0.3, 0.4]
    assert table[-1]["status"] == "infeasible"  # beyond joint 14's torque cap
    row = table[0]
    assert row["status"] == "ok"
    r = subprocess.run(
        [sys.executable, "-m", "dexbot.cli", "validate", str(out / row["plan_file"]), "--bus",
         "inprocess"], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-1500:]
    last = dict(kv.split("=") for kv in r.stdout.strip().splitlines()[-1].split())
    assert float(last["max_pos_err_mm"]) == pytest.approx(row["max_pos_err_mm"], abs=1e-3)
    assert float(last["max_rot_err_deg"]) == pytest.approx(row["max_rot_err_deg"], abs=1e-3)


def test_a_one_hand_sweep_names_its_object_by_name_too():
    s = sweep_from_dict({"task": "drag_box_light",
                         "parameters": {"objects.box.size_m[2]": [0.03]}}, source="s.yaml")
    (v,) = s.variants()
    assert v.task["object"]["size_m"][2] == 0.03 and "objects" not in v.task
    assert v.geometric == ["objects.box.size_m[2]"]
    assert "no object named 'cup'" in refusal({"objects.cup.mass_kg": [0.1]}, "drag_box_light")
