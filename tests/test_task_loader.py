"""Task YAML loading: typed fields, orientation formats, and clear errors on bad files."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from dexbot.errors import ConfigError, DexbotError, TaskError
from dexbot.task import Box, Cylinder, Ellipsoid, load_task, task_from_dict

GRASP = {str(i): 0.0 for i in range(16)}


def minimal(**changes) -> dict:
    raw = {
        "hand": {"name": "leap_hand"},
        "grasp": {"joint_angles_rad": dict(GRASP)},
        "object": {"shape": "box", "size_m": [0.04, 0.05, 0.06], "mass_kg": 0.2,
                   "friction": 0.5, "position_m": [0.1, 0.0, 0.0]},
        "trajectory": {"keyframes": [{"time_s": 1.0, "position_m": [0.1, 0.0, 0.05]}]},
    }
    raw.update(changes)
    return raw


def test_minimal_task_loads_with_defaults() -> None:
    task = task_from_dict(minimal())
    assert isinstance(task.object.shape, Box)
    assert task.planner.window == 6 and task.planner.frame_rate_hz == 30.0
    assert task.n_frames == 31
    # inertia of the uniform box, computed: m/12 (b² + c²), ...
    assert np.allclose(np.diag(task.object.inertia_kg_m2),
                       0.2 / 12 * np.array([0.05**2 + 0.06**2, 0.04**2 + 0.06**2,
                                            0.04**2 + 0.05**2]))
    # the initial pose is prepended at t = 0
    assert task.trajectory.keyframes[0].time_s == 0.0
    assert task.trajectory.keyframes[0].position_m == (0.1, 0.0, 0.0)


def test_lift_box_config_loads() -> None:
    task = load_task("lift_box")
    assert task.hand.name == "leap_hand"
    assert task.object.mass_kg == pytest.approx(0.1)
    _, c = task.object_pose_world(0)
    # the palm faces down: base +x is world -z
    assert np.allclose(task.hand.base.rotation @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    _, c_end = task.object_pose_world(task.n_frames - 1)
    assert c_end[2] - c[2] == pytest.approx(0.03, abs=1e-9)  # lifted 3 cm in the world


@pytest.mark.parametrize(
    "orientation",
    [
        {"quat_wxyz": [math.cos(0.3), 0.0, math.sin(0.3), 0.0]},
        {"rpy_rad": [0.0, 0.6, 0.0]},
        {"rpy_deg": [0.0, math.degrees(0.6), 0.0]},
        {"axis_angle": {"axis": [0, 2, 0], "angle_rad": 0.6}},
        {"axis_angle": {"axis": [0, 1, 0], "angle_deg": math.degrees(0.6)}},
        {"rotvec_rad": [0.0, 0.6, 0.0]},
    ],
)
def test_orientation_formats_agree(orientation: dict) -> None:
    raw = minimal()
    raw["object"]["orientation"] = orientation
    raw["trajectory"] = {}
    task = task_from_dict(raw)
    expected = Rotation.from_rotvec([0.0, 0.6, 0.0]).as_matrix()
    assert np.allclose(task.object.pose.rotation, expected, atol=1e-12)


def test_rpy_is_extrinsic_xyz() -> None:
    raw = minimal()
    raw["object"]["orientation"] = {"rpy_rad": [0.1, 0.2, 0.3]}
    task = task_from_dict(raw)
    Rx, Ry, Rz = (Rotation.from_rotvec(np.eye(3)[i] * a).as_matrix()
                  for i, a in enumerate([0.1, 0.2, 0.3]))
    assert np.allclose(task.object.pose.rotation, Rz @ Ry @ Rx, atol=1e-12)


def test_keyframe_without_pose_inherits_the_previous_one() -> None:
    raw = minimal()
    raw["trajectory"] = {"keyframes": [
        {"time_s": 0.5, "orientation": {"rpy_deg": [0, 0, 90]}}, {"time_s": 1.0}]}
    task = task_from_dict(raw)
    k = task.trajectory.keyframes
    assert k[2].position_m == k[1].position_m == (0.1, 0.0, 0.0)
    assert k[2].quat_wxyz == k[1].quat_wxyz


def test_shapes_and_given_inertia() -> None:
    raw = minimal()
    raw["object"] = {"shape": "cylinder", "radius_m": 0.02, "height_m": 0.01, "mass_kg": 0.1,
                     "friction": 1.0, "position_m": [0, 0, 0], "inertia_kg_m2": [1e-5, 1e-5, 2e-5]}
    task = task_from_dict(raw)
    assert isinstance(task.object.shape, Cylinder)
    assert np.allclose(task.object.inertia_kg_m2, np.diag([1e-5, 1e-5, 2e-5]))
    raw["object"] = {"shape": "ellipsoid", "semi_axes_m": [0.01, 0.02, 0.03], "mass_kg": 0.1,
                     "friction": 1.0, "position_m": [0, 0, 0]}
    assert isinstance(task_from_dict(raw).object.shape, Ellipsoid)


def test_environment_wrenches_spring_parse() -> None:
    raw = minimal(
        environment=[{"name": "table", "points_m": [[0.02, 0, 0]], "normal": [0, 0, 2],
                      "friction": 0.3, "phases": [{"start_s": 0.5, "end_s": 1.0,
                                                    "state": "sliding"},
                                                   {"start_s": 0.0, "end_s": 0.5,
                                                    "state": "resting"}]}],
        external_wrenches=[{"force_N": [0, 1, 0], "start_s": 0.2, "end_s": 0.4}],
    )
    raw["object"]["spring"] = {"stiffness_N_per_m": 100.0, "rest_length_m": 0.06,
                               "axis": [0, 0, 1], "length_keyframes": [
                                   {"time_s": 0.0, "length_m": 0.06},
                                   {"time_s": 1.0, "length_m": 0.05}]}
    task = task_from_dict(raw)
    env = task.environment[0]
    assert np.allclose(env.normal, [0, 0, 1])
    assert env.state_at(0.0) == "resting" and env.state_at(0.5) == "sliding"
    assert env.state_at(1.0) is None  # half-open ranges
    w = task.external_wrenches[0]
    assert w.active(0.2) and not w.active(0.4)
    spring = task.object.spring
    assert spring is not None
    assert spring.compression_force_N(1.0) == pytest.approx(100.0 * 0.01)
    assert spring.compression_force_N(0.0) == pytest.approx(0.0)


# -- bad files --------------------------------------------------------------------------------
def _without(raw: dict, *path: str) -> dict:
    raw = copy.deepcopy(raw)
    node = raw
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]
    return raw


def _with(raw: dict, value, *path: str) -> dict:
    raw = copy.deepcopy(raw)
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return raw


@pytest.mark.parametrize(
    ("raw", "words"),
    [
        (_without(minimal(), "object", "mass_kg"), ["object", "missing", "mass_kg"]),
        (_without(minimal(), "hand"), ["top level", "missing", "hand"]),
        (_with(minimal(), -0.2, "object", "mass_kg"), ["object.mass_kg", "positive", "-0.2"]),
        (_with(minimal(), "no_such_hand", "hand", "name"), ["hand.name", "no_such_hand",
                                                           "leap_hand"]),
        (_with(minimal(), [{"time_s": 1.0}, {"time_s": 0.5}], "trajectory", "keyframes"),
         ["increasing", "1.0", "0.5"]),
        (_with(minimal(), [{"time_s": 1.0}, {"time_s": 1.0}], "trajectory", "keyframes"),
         ["increasing"]),
        (_with(minimal(), {"quat_wxyz": [0, 0, 0, 0]}, "object", "orientation"),
         ["object.orientation.quat_wxyz", "zero norm"]),
        (_with(minimal(), {"quat_wxyz": [1, 1, 0, 0]}, "object", "orientation"),
         ["unit quaternion", "1.41"]),
        (_with(minimal(), {"quat_wxyz": [1, 0, 0, 0], "rpy_rad": [0, 0, 0]}, "object",
               "orientation"), ["exactly one"]),
        (_with(minimal(), 2, "object", "mass_g"), ["unknown key", "mass_g"]),
        (_with(minimal(), "torus", "object", "shape"), ["torus", "box"]),
        (_with(minimal(), 0.01, "object", "radius_m"), ["radius_m", "do not apply to a box"]),
        (_with(minimal(), [0.1, 0.1], "object", "size_m"), ["size_m", "3 numbers"]),
        (_with(minimal(), [0.1, 0.0, 0.1], "object", "size_m"), ["size_m[1]", "positive"]),
        (_with(minimal(), {"0": 0.0}, "grasp", "joint_angles_rad"), ["missing", "'15'"]),
        (_with(minimal(), {**GRASP, "17": 0.0}, "grasp", "joint_angles_rad"),
         ["unknown ['17']"]),
        (_with(minimal(), {**GRASP, "3": 90.0}, "grasp", "joint_angles_rad"), ["degrees"]),
        (_with(minimal(), [1e-4, 1e-4, 1e-3], "object", "inertia_kg_m2"), ["triangle"]),
        (_with(minimal(), [1e-4, -1e-4, 1e-4], "object", "inertia_kg_m2"), ["positive-definite"]),
        (_with(minimal(), {"window": 0}, "planner"), ["planner.window"]),
        (_with(minimal(), {"frame_rate_hz": -30}, "planner"), ["frame_rate_hz", "positive"]),
        (_with(minimal(), [{"time_s": -1.0}], "trajectory", "keyframes"), ["time ≥ 0"]),
        (_with(minimal(), [{"time_s": 0.0, "position_m": [0, 0, 0]}], "trajectory",
               "keyframes"), ["time_s = 0", "initial pose"]),
        (minimal(environment=[{"points_m": [[0, 0, 0]], "normal": [0, 0, 1], "friction": 0.5,
                               "phases": [{"start_s": 0, "end_s": 1, "state": "rolling"}]}]),
         ["state", "rolling", "resting"]),
        (minimal(environment=[{"points_m": [[0, 0, 0]], "normal": [0, 0, 1], "friction": 0.5,
                               "phases": [{"start_s": 0, "end_s": 1, "state": "resting"},
                                          {"start_s": 0.5, "end_s": 2, "state": "sliding"}]}]),
         ["overlap"]),
        (minimal(environment=[{"points_m": [[0, 0, 0]], "normal": [0, 0, 0], "friction": 0.5,
                               "phases": [{"start_s": 0, "end_s": 1, "state": "resting"}]}]),
         ["normal", "non-zero"]),
        (minimal(external_wrenches=[{"start_s": 0.0}]), ["force_N and/or torque_Nm"]),
        (minimal(external_wrenches=[{"force_N": [0, 0, 1], "start_s": 1.0, "end_s": 0.5}]),
         ["end_s > start_s"]),
    ],
)
def test_bad_task_gives_clear_error(raw: dict, words: list[str]) -> None:
    with pytest.raises(TaskError) as info:
        task_from_dict(raw, "bad.yaml")
    message = str(info.value)
    assert message.startswith("bad.yaml: ")
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


def test_task_errors_are_dexbot_and_value_errors(tmp_path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("hand: [unclosed\n")
    with pytest.raises(TaskError, match="not valid YAML") as info:
        load_task(path)
    assert isinstance(info.value, DexbotError) and isinstance(info.value, ValueError)
    assert isinstance(info.value, ConfigError)
    with pytest.raises(TaskError, match="available tasks"):
        load_task("no_such_task")


def test_yaml_roundtrip_of_a_file(tmp_path) -> None:
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(minimal()))
    task = load_task(path)
    assert task.name == "t" and task.path == path
