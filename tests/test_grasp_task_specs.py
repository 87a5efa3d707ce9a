"""`dexbot grasp` on a task spec of several hands (issue 15): the bundled bimanual tasks are
what it writes (every hand's grasp and base pose, the followed wrist's keyframes), the wrist
follows its joint's child by the formula of docs/scenarios.md, bad specs are one line and leave
no file."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from dexbot.cli import main
from dexbot.task import task_from_dict

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
TASK_SPECS = [p for p in sorted((CONFIGS / "grasps").glob("*.yaml"))
              if "hands" in yaml.safe_load(p.read_text())]


def _numbers_close(got, want, where: str, atol: float = 1e-6) -> None:
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), where
        for k in want:
            _numbers_close(got[k], want[k], f"{where}.{k}", atol)
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _numbers_close(g, w, f"{where}[{i}]", atol)
    elif isinstance(want, (int, float)) and not isinstance(want, bool):
        assert isinstance(got, (int, float)) and abs(got - want) <= atol, (where, got, want)
    else:
        assert got == want, (where, got, want)


def test_both_bimanual_tasks_have_a_task_spec():
    assert {p.stem for p in TASK_SPECS} == {"bottle_twist", "carry_box_two_hands"}


@pytest.mark.parametrize("spec", TASK_SPECS, ids=[p.stem for p in TASK_SPECS])
def test_the_bundled_bimanual_task_is_what_dexbot_grasp_writes(spec, tmp_path, monkeypatch,
                                                               capsys):
    """Every key of the bundled task, the grasps, bases and wrist keyframes within 1e-6."""
    monkeypatch.chdir(REPO)
    out = tmp_path / f"{spec.stem}.yaml"
    assert main(["grasp", str(spec.relative_to(REPO)), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"task {spec.stem}: 2 hands" in printed and f"wrote {out}" in printed
    got = yaml.safe_load(out.read_text())
    want = yaml.safe_load((CONFIGS / f"{spec.stem}.yaml").read_text())
    _numbers_close(got, want, spec.stem)
    assert out.read_text().startswith(f"# Made by `dexbot grasp {spec.relative_to(REPO)}`")
    task_from_dict(got, str(out), CONFIGS / out.name)  # the loader takes it
    assert not list(tmp_path.glob("*.partial"))


def test_the_followed_wrist_turns_the_base_about_the_joint_axis(tmp_path):
    """bottle_twist's right base: R_z(θ(t))·(base at t = 0) about the bottle's axis (world z
    through the bottle, at rest), θ the joint's keyframes, computed here independently."""
    out = tmp_path / "bt.yaml"
    assert main(["grasp", str(CONFIGS / "grasps" / "bottle_twist.yaml"), "-o", str(out),
                 "--quiet"]) == 0
    task = yaml.safe_load(out.read_text())
    right = next(h for h in task["hands"] if h["role"] == "right")
    angles = {k["time_s"]: np.radians(k["angle_deg"])
              for k in task["joints"][0]["angle_keyframes"]}
    p0 = np.array(right["base_position_m"])
    w, x, y, z = right["base_orientation"]["quat_wxyz"]
    R0 = Rotation.from_quat([x, y, z, w])
    kfs = right["wrist"]["keyframes"]
    assert right["wrist"]["mode"] == "prescribed"
    assert [k["time_s"] for k in kfs] == sorted(angles)
    for k in kfs:
        Rz = Rotation.from_euler("z", angles[k["time_s"]])
        assert np.allclose(k["position_m"], Rz.apply(p0), atol=1e-6)
        w, x, y, z = k["orientation"]["quat_wxyz"]
        assert (Rotation.from_quat([x, y, z, w]) * (Rz * R0).inv()).magnitude() < 1e-6
    assert np.degrees(np.arctan2(kfs[-1]["position_m"][1], kfs[-1]["position_m"][0])
                      - np.arctan2(p0[1], p0[0])) == pytest.approx(100.0, abs=1e-3)


def _spec(name: str) -> dict:
    return yaml.safe_load((CONFIGS / "grasps" / f"{name}.yaml").read_text())


def _set(path: list, value):
    def edit(s):
        d = s
        for p in path[:-1]:
            d = d[p]
        d[path[-1]] = value
    return edit


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (_set(["hands", 1, "wrist", "follow_joint"], "hinge"),
         r"hands\[1\].wrist.follow_joint: expected the name of one of the spec's joints "
         r"\['thread'\], found 'hinge'"),
        (_set(["hands", 1, "role"], "left"), r"hands\[1\].role: expected a unique role"),
        (_set(["hands", 0, "spec"], "nowhere.yaml"),
         r"hands\[0\].spec: expected a grasp spec file, found no .*nowhere.yaml"),
        (_set(["hands", 1, "wrist", "mode"], "planned"),
         r"hands\[1\].wrist.mode: follow_joint makes a prescribed wrist"),
        (_set(["objects", 1, "position_m"], [0.0, 0.0, 0.42]),
         r"hands\[1\].spec: right's grasp puts lid at \[0.0, 0.0, 0.415\] m, the task at "
         r"\[0.0, 0.0, 0.42\] m \(5.000 mm apart\)"),
        (_set(["hands"], []), r"hands: expected a list of \{role, spec\}"),
        (_set(["hands", 0, "grip"], 1), r"hands\[0\]"),
    ],
)
def test_a_bad_task_spec_is_one_line_naming_the_key_and_writes_nothing(tmp_path, capsys, edit,
                                                                       expected):
    spec = copy.deepcopy(_spec("bottle_twist"))
    for h in spec["hands"]:  # the hand specs stay where they are
        if isinstance(h.get("spec"), str):
            h["spec"] = str(CONFIGS / "grasps" / h["spec"])
    edit(spec)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(spec, allow_unicode=True))
    out = tmp_path / "out.yaml"
    assert main(["grasp", str(path), "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0], err
    assert re.search(expected, err[0]), err[0]
    assert not out.exists() and not list(tmp_path.glob("*.partial"))


def test_an_inline_hand_spec_and_hand_option(tmp_path, capsys):
    """A hand's spec may be written inline; --hand is refused for a task spec."""
    spec = _spec("carry_box_two_hands")
    spec["hands"][0]["spec"] = _spec("carry_box_two_hands_right")
    spec["hands"][1]["spec"] = str(CONFIGS / "grasps" / spec["hands"][1]["spec"])
    path = tmp_path / "carry.yaml"
    path.write_text(yaml.safe_dump(spec, allow_unicode=True))
    out = tmp_path / "out.yaml"
    assert main(["grasp", str(path), "-o", str(out), "--quiet"]) == 0
    _numbers_close(yaml.safe_load(out.read_text())["hands"],
                   yaml.safe_load((CONFIGS / "carry_box_two_hands.yaml").read_text())["hands"],
                   "hands")
    assert main(["grasp", str(path), "-o", str(out), "--hand", "leap_hand"]) == 2
    assert "--hand applies to a one-hand spec" in capsys.readouterr().err


def test_a_task_spec_where_a_one_hand_spec_is_expected_says_so():
    """E.g. a geometric sweep of a bimanual task finds its task spec beside it."""
    from dexbot.errors import TaskError
    from dexbot.grasp import parse_spec

    with pytest.raises(TaskError, match=r"x.yaml: hands: this is a task spec of several hands"):
        parse_spec(_spec("bottle_twist"), "x.yaml")


def test_a_followed_wrist_keeps_its_pose_on_the_child_while_the_parent_moves(tmp_path):
    """The bottle rises 2 cm and turns while the lid turns on it: at every wrist keyframe the
    right base's pose relative to the lid (as the task loader moves the lid) is the grasp's."""
    spec = _spec("bottle_twist")
    for h in spec["hands"]:
        h["spec"] = str(CONFIGS / "grasps" / h["spec"])
    spec["objects"][0]["trajectory"] = {"keyframes": [
        {"time_s": 0.8, "position_m": [0.0, 0.0, 0.31]},
        {"time_s": 1.6, "position_m": [0.0, 0.0, 0.32],
         "orientation": {"quat_wxyz": [0.996194698, 0.0, 0.0, 0.0871557427]}}]}
    path = tmp_path / "moving.yaml"
    path.write_text(yaml.safe_dump(spec, allow_unicode=True))
    out = tmp_path / "moving_task.yaml"
    assert main(["grasp", str(path), "-o", str(out), "--quiet"]) == 0
    task = task_from_dict(yaml.safe_load(out.read_text()), str(out), out)
    times = [k["time_s"] for k in yaml.safe_load(out.read_text())["hands"][1]["wrist"]
             ["keyframes"]]
    assert 0.8 in times and 1.6 in times and 0.75 in times
    frames = [k for k in range(task.n_frames) if np.isclose(task.frame_time_s(k), times).any()]
    assert len(frames) >= 5
    rel0 = None
    for k in frames:
        R_l, c_l = task.object_pose_world(k, "lid")
        H_b = task.base_matrix(k, "right")
        rel = np.linalg.inv(np.block([[R_l, c_l[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
                            ) @ H_b
        rel0 = rel if rel0 is None else rel0
        assert np.allclose(rel, rel0, atol=2e-6), task.frame_time_s(k)
