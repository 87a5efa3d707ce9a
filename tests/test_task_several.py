"""Tasks of several hands and objects: the `hands:` / `objects:` / `joints:` layout, the model's
views, a joint child's motion against finite differences, and one-line loader errors."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dexbot.errors import TaskError
from dexbot.task import JointedTrajectory, task_from_dict

GRASP = {str(i): 0.0 for i in range(16)}


def bottle_task(**changes) -> dict:
    """Two hands (both the bundled right LEAP model: the loader does not care), a bottle that
    rises 2 cm and a lid turning 90° on it about its axis."""
    raw = {
        "name": "bottle",
        "hands": [
            {"role": "left", "name": "leap_hand", "base_position_m": [0.0, 0.2, 0.1],
             "base_orientation": {"rpy_deg": [90, 0, 0]},
             "grasp": {"joint_angles_rad": dict(GRASP)}},
            {"role": "right", "name": "leap_hand", "base_position_m": [0.0, -0.2, 0.15],
             "grasp": {"joint_angles_rad": dict(GRASP)}},
        ],
        "objects": [
            {"name": "bottle", "shape": "cylinder", "radius_m": 0.03, "height_m": 0.12,
             "mass_kg": 0.3, "friction": 0.8, "position_m": [0.0, 0.0, 0.06],
             "trajectory": {"keyframes": [
                 {"time_s": 1.0, "position_m": [0.0, 0.0, 0.08],
                  "orientation": {"rpy_deg": [0, 10, 0]}}]}},
            {"name": "lid", "shape": "cylinder", "radius_m": 0.032, "height_m": 0.02,
             "mass_kg": 0.02, "friction": 0.8, "position_m": [0.0, 0.0, 0.13]},
        ],
        "joints": [
            {"name": "thread", "type": "revolute", "parent": "bottle", "child": "lid",
             "axis": [0, 0, 1], "point_m": [0.0, 0.0, 0.07], "friction_torque_Nm": 0.05,
             "angle_keyframes": [{"time_s": 1.5, "angle_deg": 90}]},
        ],
        "environment": [
            {"object": "bottle", "points_m": [[0, 0, -0.06]], "normal": [0, 0, 1],
             "friction": 0.5, "phases": [{"start_s": 0, "end_s": 0.2, "state": "resting"}]},
        ],
    }
    raw.update(changes)
    return raw


def test_several_hands_and_objects_load() -> None:
    task = task_from_dict(bottle_task())
    assert task.roles == ("left", "right") and task.object_names == ("bottle", "lid")
    assert task.several and len(task.joints) == 1
    j = task.joints[0]
    assert (j.parent, j.child, j.friction_torque_Nm) == ("bottle", "lid", 0.05)
    assert task.n_frames == 46  # 1.5 s at 30 Hz: the joint's last keyframe counts
    assert task.environment[0].object_name == "bottle"
    assert np.allclose(task.hand_setup("left").base.rotation @ [0, 1, 0], [0, 0, 1])
    # the old single-hand attributes name the roles / objects
    with pytest.raises(TaskError, match=r"2 hands \['left', 'right'\]"):
        _ = task.hand
    with pytest.raises(TaskError, match=r"2 objects \['bottle', 'lid'\]"):
        _ = task.object
    with pytest.raises(TaskError, match="no hand of role 'middle'"):
        task.hand_setup("middle")


def test_lid_follows_bottle_and_joint_angle() -> None:
    task = task_from_dict(bottle_task())
    frames = range(task.n_frames)
    bottle = task.object_states(frames, "bottle")
    lid = task.object_states(frames, "lid")
    theta = task.joint_angles("thread", frames)
    assert theta[0] == 0.0 and theta[-1] == pytest.approx(np.pi / 2)
    for k in (0, 20, 45):
        # the lid's pose in the bottle's frame: turned by θ about the bottle's z axis, its
        # centre on the axis 7 cm above the bottle's
        rel = bottle.rotation[k].T @ lid.rotation[k]
        assert np.allclose(rel, Rotation.from_rotvec([0, 0, theta[k]]).as_matrix(), atol=1e-12)
        assert np.allclose(bottle.rotation[k].T @ (lid.position_m[k] - bottle.position_m[k]),
                           [0, 0, 0.07], atol=1e-12)


def test_jointed_states_are_the_derivatives_of_the_poses() -> None:
    """Velocities and accelerations of a child off its axis against central differences of
    its poses (independent of the composition formulas)."""
    raw = bottle_task()
    raw["joints"][0]["point_m"] = [0.01, 0.0, 0.07]  # the lid's centre off the axis
    raw["joints"][0]["axis"] = [0.2, 0.1, 1.0]
    task = task_from_dict(raw)
    lid = task.object_spec("lid")
    assert isinstance(lid.trajectory, JointedTrajectory)
    t = np.array([0.3, 0.7, 1.2])
    h = 1e-5
    s, sp, sm = (lid.trajectory.states(t + d) for d in (0.0, h, -h))
    assert np.allclose((sp.position_m - sm.position_m) / (2 * h), s.velocity_m_s, atol=1e-7)
    assert np.allclose((sp.velocity_m_s - sm.velocity_m_s) / (2 * h), s.acceleration_m_s2,
                       atol=1e-5)
    for i in range(len(t)):
        dR = (sp.rotation[i] - sm.rotation[i]) / (2 * h) @ s.rotation[i].T
        omega = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        assert np.allclose(omega, s.angular_velocity_rad_s[i], atol=1e-7)
    assert np.allclose((sp.angular_velocity_rad_s - sm.angular_velocity_rad_s) / (2 * h),
                       s.angular_acceleration_rad_s2, atol=1e-5)


def test_for_hand_view_is_a_single_hand_task_in_its_base_frame() -> None:
    task = task_from_dict(bottle_task())
    left = task.for_hand("left")
    assert left.hand.role == "left" and left.grasp_rad == GRASP
    frames = [0, 17, 40]
    for name in task.object_names:
        a, b = task.object_states(frames, name), left.object_states(frames, name)
        for key in ("position_m", "rotation", "velocity_m_s", "acceleration_m_s2",
                    "angular_velocity_rad_s", "angular_acceleration_rad_s2"):
            assert np.allclose(getattr(a, key), getattr(b, key), atol=1e-12), key


def test_one_hand_list_layout_matches_the_single_layout() -> None:
    """`hands:` of one hand with a world-frame object is the same task as `hand:` with it."""
    world = {"shape": "box", "size_m": [0.04, 0.05, 0.06], "mass_kg": 0.2, "friction": 0.5,
             "position_m": [0.1, 0.0, 0.2], "frame": "world"}
    single = task_from_dict({
        "hand": {"name": "leap_hand", "base_position_m": [0, 0, 0.1]},
        "grasp": {"joint_angles_rad": dict(GRASP)},
        "object": dict(world, name="box"),
        "trajectory": {"frame": "world", "keyframes": [
            {"time_s": 1.0, "position_m": [0.1, 0.0, 0.25]}]},
    })
    listed = task_from_dict({
        "hands": [{"role": "right", "name": "leap_hand", "base_position_m": [0, 0, 0.1],
                   "grasp": {"joint_angles_rad": dict(GRASP)}}],
        "objects": [dict(world, name="box", trajectory={"keyframes": [
            {"time_s": 1.0, "position_m": [0.1, 0.0, 0.25]}]})],
    })
    assert not listed.several and listed.hand.role == "right" and single.hand.role == "hand"
    a, b = single.object_states(range(31)), listed.object_states(range(31))
    assert np.array_equal(a.position_m, b.position_m)
    assert single.object.pose == listed.object.pose


def _broken(path: list, value) -> dict:
    raw = copy.deepcopy(bottle_task())
    node = raw
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return raw


@pytest.mark.parametrize(("path", "value", "message"), [
    (["hands", 1, "role"], "left", r"hands\[1\]\.role: duplicate role 'left'"),
    (["hands", 0, "role"], "Left", r"hands\[0\]\.role: expected lower-case"),
    (["hands", 0, "role"], KeyError, r"hands\[0\]: missing required field\(s\) \['role'\]"),
    (["hands", 0, "grasp"], KeyError, r"hands\[0\]: missing required field\(s\) \['grasp'\]"),
    (["hands", 0, "grasp", "joint_angles_rad", "3"], KeyError,
     r"hands\[0\]\.grasp\.joint_angles_rad: expected exactly the joints"),
    (["hands"], [], r"hands: expected a non-empty list"),
    (["objects", 1, "name"], "bottle", r"objects\[1\]\.name: duplicate object name 'bottle'"),
    (["objects", 1, "name"], KeyError, r"objects\[1\]: missing required field\(s\) \['name'\]"),
    (["objects", 0, "frame"], "hand_base", r"objects\[0\]\.frame: hand_base is ambiguous"),
    (["joints", 0, "child"], "cap", r"joints\[0\]\.child: no object 'cap'; the task's objects "
                                    r"are \['bottle', 'lid'\]"),
    (["joints", 0, "parent"], "lid", r"joints\[0\]\.child: a joint joins two objects"),
    (["joints", 0, "type"], "prismatic", r"joints\[0\]\.type: expected one of \['revolute'\]"),
    (["joints", 0, "axis"], [0, 0, 0], r"joints\[0\]\.axis: expected a non-zero direction"),
    (["joints", 0, "friction_torque_Nm"], -1, r"friction_torque_Nm: expected a number ≥ 0"),
    (["joints", 0, "angle_keyframes"], [{"time_s": 1, "angle_deg": 1, "angle_rad": 1}],
     r"angle_keyframes\[0\]: expected exactly one of angle_deg, angle_rad"),
    (["environment", 0, "object"], KeyError, r"environment\[0\]: with several objects name"),
    (["environment", 0, "object"], "cup", r"environment\[0\]\.object: no object 'cup'"),
    (["grasp"], {"joint_angles_rad": GRASP}, r"grasp: with hands: each hand carries its own"),
    (["trajectory"], {}, r"trajectory: with objects: each object carries its own"),
    (["hand"], {"name": "leap_hand"}, r"hands: expected either hand:"),
])
def test_several_errors_are_one_line(path, value, message) -> None:
    with pytest.raises(TaskError, match=message) as info:
        task_from_dict(_broken(path, value), source="bottle.yaml")
    assert "\n" not in str(info.value) and str(info.value).startswith("bottle.yaml: ")


def test_joint_child_with_its_own_trajectory_and_loops_are_refused() -> None:
    raw = bottle_task()
    raw["objects"][1]["trajectory"] = {"keyframes": [{"time_s": 1.0}]}
    with pytest.raises(TaskError, match=r"objects\[1\]\.trajectory: 'lid' is the child of joint "
                                        r"'thread'"):
        task_from_dict(raw)
    raw = bottle_task()
    raw["joints"].append({"name": "back", "type": "revolute", "parent": "lid",
                          "child": "bottle", "axis": [0, 0, 1], "point_m": [0, 0, 0]})
    with pytest.raises(TaskError, match="the joints form a loop"):
        task_from_dict(raw)
    raw = bottle_task()
    raw["joints"].append(dict(raw["joints"][0], name="again"))
    with pytest.raises(TaskError, match=r"joints\[1\]\.child: object 'lid' is already the "
                                        "child of a joint"):
        task_from_dict(raw)
