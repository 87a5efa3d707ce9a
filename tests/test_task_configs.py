"""The bundled tasks (configs/*.yaml): they load, their grasps touch their objects, and the
initial-contact detection (§3) is right on the default hand."""

from __future__ import annotations

import copy
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

from dexbot.errors import TaskError
from dexbot.grasp.pinch import solve_pinch
from dexbot.paths import configs_dir
from dexbot.planner.contacts import detect_contacts, surface_distances
from dexbot.robot import Hand
from dexbot.robot.tree import link_poses
from dexbot.sim.task_scene import to_scene_object
from dexbot.task import load_task, task_from_dict

CONFIGS = sorted(configs_dir().glob("*.yaml"))
PINCH = Path(__file__).parent / "data" / "pinch_lift_box.yaml"
"""The two-fingertip pinch that was configs/lift_box.yaml: the tests' two-contact task."""


def test_readme_lists_every_task() -> None:
    readme = (configs_dir() / "README.md").read_text()
    for path in CONFIGS:
        assert f"`{path.name}`" in readme, f"configs/README.md does not list {path.name}"


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_every_task_loads_and_its_grasp_touches(path) -> None:
    task = load_task(path)
    assert task.n_frames >= 2
    for role in task.roles:  # every hand's grasp touches one of the objects
        hand = Hand.load(task.hand_setup(role).name)
        contacts = []
        for name in task.object_names:
            try:
                contacts += detect_contacts(hand, task.for_hand(role, name))
            except TaskError as exc:
                assert "touches nothing" in str(exc) and len(task.objects) > 1, exc
        assert contacts, f"a bundled grasp must touch its object ({role})"
        for c in contacts:
            assert abs(c.gap_m) <= task.planner.contact_tolerance_m
            assert np.isclose(np.linalg.norm(c.normal), 1.0)
            assert abs(c.normal @ c.tangent) < 1e-12


def test_lift_box_grasp_is_a_tripod_above_the_centre_of_mass(leap_hand) -> None:
    """lift_box: thumb against index and middle fingertips, on opposite faces (object z), the
    thumb opposite the fingers' midpoint (the three points are not on one line), every contact
    above the centre of mass (object -x is world up), the box's world vertical the first
    tangent of each friction pyramid."""
    task = load_task("lift_box")
    contacts = detect_contacts(leap_hand, task)
    assert sorted(c.link for c in contacts) == ["fingertip", "fingertip_2", "thumb_fingertip"]
    by = {c.link: c for c in contacts}
    assert np.allclose(by["fingertip"].normal, [0, 0, 1])
    assert np.allclose(by["fingertip_2"].normal, [0, 0, 1])
    assert np.allclose(by["thumb_fingertip"].normal, [0, 0, -1])
    # index and middle 22 mm either side of the centre of mass, the thumb opposite their midpoint
    assert by["fingertip"].p[1] == pytest.approx(0.022, abs=1e-6)
    assert by["fingertip_2"].p[1] == pytest.approx(-0.022, abs=1e-6)
    assert by["thumb_fingertip"].p[1] == pytest.approx(0.0, abs=1e-6)
    R_o, _ = task.object_pose_world(0)
    for c in contacts:
        assert (R_o @ c.p)[2] > 0.01  # above the centre of mass, in the world
        assert np.allclose(R_o @ c.tangent, [0, 0, 1], atol=1e-9)
    # the grasp is the drag scenarios' input pose, re-derived from its spec (`dexbot grasp`)
    from dexbot.grasp import make_grasp, parse_spec
    from dexbot.robot.datafile import read_yaml

    spec_path = configs_dir() / "grasps" / "lift_box.yaml"
    sol = make_grasp(parse_spec(read_yaml(spec_path), str(spec_path), spec_path)).solution
    assert np.allclose(sol.q, task.grasp_vector(leap_hand.joint_names), atol=1e-6)
    assert np.allclose(sol.object_pos, task.object.pose.position_m, atol=1e-6)


def test_pinch_grasp_is_a_thumb_index_pinch(leap_hand) -> None:
    task = load_task(PINCH)
    contacts = detect_contacts(leap_hand, task)
    assert sorted(c.link for c in contacts) == ["fingertip", "thumb_fingertip"]
    by = {c.link: c for c in contacts}
    # opposite faces of the box, on one line along the pinch axis (object z)
    assert np.allclose(by["fingertip"].normal, [0, 0, 1])
    assert np.allclose(by["thumb_fingertip"].normal, [0, 0, -1])
    d = by["fingertip"].p - by["thumb_fingertip"].p
    assert np.allclose(d, [0, 0, 0.04], atol=1e-6)
    # independent check: MuJoCo's own collision distance between the capsules and a box geom
    model, data = _hand_with_object(leap_hand, task)
    box = model.geom("task_object").id
    for link, surface in (("fingertip", "fingertip_capsule0"),
                          ("thumb_fingertip", "thumb_fingertip_capsule0")):
        fromto = np.zeros(6)
        dist = mujoco.mj_geomDistance(model, data, model.geom(surface).id, box, 0.01, fromto)
        assert abs(dist) < 2e-6, (link, dist)
    # the hand points of the contacts are on the capsules, the object points on the box
    poses = link_poses(leap_hand, task.grasp_vector(leap_hand.joint_names), task.base_matrix())
    R_o, c_o = task.object_pose_world(0)
    for c in contacts:
        R, x = poses[c.link]
        assert np.allclose(R @ c.h + x, R_o @ c.p + c_o, atol=1e-6)
    # the box's world vertical is the pyramid's first tangent (the load direction)
    for c in contacts:
        assert np.allclose(R_o @ c.tangent, [0, 0, 1], atol=1e-9)


def _hand_with_object(hand, task):
    """The hand's MuJoCo model at the grasp with the task's box added (world = hand base)."""
    spec = mujoco.MjSpec.from_file(str(hand.urdf.path))
    spec.compiler.discardvisual = True
    R_o, c_o = task.object_pose_world(0)
    H = task.base_matrix()
    # express the object in the base frame (the URDF root sits at the model origin)
    R_b, x_b = H[:3, :3].T @ R_o, H[:3, :3].T @ (c_o - H[:3, 3])
    body = spec.worldbody.add_body(name="task_object_body", pos=x_b.tolist())
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R_b.ravel())
    body.quat = quat.tolist()
    geom = body.add_geom(name="task_object")
    kind, size = task.object.shape.mujoco_geom
    geom.type = getattr(mujoco.mjtGeom, f"mjGEOM_{kind.upper()}")
    geom.size = list(size) + [0.0] * (3 - len(size))
    model = spec.compile()
    data = mujoco.MjData(model)
    q = task.grasp_vector(hand.joint_names)
    for name, v in zip(hand.joint_names, q, strict=True):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = v
    mujoco.mj_forward(model, data)
    return model, data


def test_pinch_grasp_rederives_the_config(leap_hand) -> None:
    task = load_task(PINCH)
    g = solve_pinch(leap_hand, 0.04)
    assert np.allclose(g.q, task.grasp_vector(leap_hand.joint_names), atol=1e-6)
    # the config's box is centred 2 cm towards the palm of the contacts' midpoint
    assert np.allclose(g.center_m - np.array(task.object.pose.position_m), [0.019651437, 0, 0],
                       atol=1e-6)


def _pinch_raw() -> dict:
    return yaml.safe_load(PINCH.read_text())


def test_grasp_that_touches_nothing_is_an_error(leap_hand) -> None:
    raw = _pinch_raw()
    raw["object"]["position_m"][0] += 0.2  # 20 cm away from the hand
    raw.pop("trajectory")
    task = task_from_dict(raw, "far.yaml")
    with pytest.raises(TaskError, match="touches nothing") as info:
        detect_contacts(leap_hand, task)
    assert "closest is" in str(info.value) and "mm" in str(info.value)


def test_grasp_that_penetrates_is_an_error(leap_hand) -> None:
    raw = _pinch_raw()
    raw["object"]["size_m"][2] = 0.046  # 3 mm into each fingertip
    task = task_from_dict(raw, "deep.yaml")
    with pytest.raises(TaskError, match="penetrates") as info:
        detect_contacts(leap_hand, task)
    message = str(info.value)
    assert "fingertip_capsule0 by 3.00 mm" in message and "thumb_fingertip_capsule0" in message


def test_tolerance_decides_what_touches(leap_hand) -> None:
    raw = _pinch_raw()
    raw["object"]["size_m"][2] = 0.038  # 1 mm gap at each fingertip
    task = task_from_dict(copy.deepcopy(raw), "gap.yaml")
    rows, _ = surface_distances(leap_hand, task)
    gaps = {r.surface: r.distance_m for r in rows}
    assert gaps["fingertip_capsule0"] == pytest.approx(0.001, abs=1e-7)
    assert len(detect_contacts(leap_hand, task, tolerance_m=0.0015)) == 2
    with pytest.raises(TaskError, match="touches nothing"):
        detect_contacts(leap_hand, task, tolerance_m=0.0005)


def test_grasp_outside_the_joint_limits_is_an_error(leap_hand) -> None:
    raw = _pinch_raw()
    raw["grasp"]["joint_angles_rad"]["1"] = 3.0
    task = task_from_dict(raw, "limits.yaml")
    with pytest.raises(TaskError, match="joint limits"):
        detect_contacts(leap_hand, task)


def test_scene_object_has_mujoco_sizes_and_world_pose() -> None:
    task = load_task("lift_box")
    obj = to_scene_object(task)
    assert obj.shape == "box" and obj.size == pytest.approx((0.03, 0.05, 0.02))
    R, c = task.object_pose_world(0)
    assert obj.pos == pytest.approx(tuple(c))
    w, x, y, z = obj.quat_wxyz
    R_q = np.zeros(9)
    mujoco.mju_quat2Mat(R_q, np.array([w, x, y, z]))
    assert np.allclose(R_q.reshape(3, 3), R, atol=1e-12)
    assert obj.mass_kg == task.object.mass_kg and obj.friction == task.object.friction
