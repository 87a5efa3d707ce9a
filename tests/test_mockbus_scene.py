"""The MuJoCo scene builder (dexbot/sim/scene.py): hand + table + objects, composed with MjSpec."""

from __future__ import annotations

import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dexbot.errors import ConfigError
from dexbot.robot import Hand
from dexbot.servo import servo_spec
from dexbot.sim.scene import (
    MENAGERIE_TIP_FRICTION,
    SceneObject,
    build_scene,
    hand_indices,
)

REPO = Path(__file__).resolve().parents[1]
MENAGERIE_LEAP_JOINT = {"damping": 0.03, "frictionloss": 0.001, "armature": 0.0}
"""MuJoCo Menagerie leap_hand/right_hand.xml: <joint damping="0.03" frictionloss="0.001"/> (no
armature), written here as the independent reference the LEAP defaults must reproduce."""

OBJECTS = [
    SceneObject("cube", "box", (0.02, 0.02, 0.02), 0.05, 0.8, (0.15, 0.0, 0.05)),
    SceneObject("ball", "sphere", (0.02,), 0.03, 0.6, (0.15, 0.08, 0.05)),
    SceneObject("can", "cylinder", (0.02, 0.03), 0.05, 0.6, (0.15, -0.08, 0.06)),
    SceneObject("pill", "capsule", (0.01, 0.02), 0.02, 0.6, (-0.15, 0.0, 0.05),
                quat_wxyz=(0.7071068, 0.7071068, 0.0, 0.0)),
    SceneObject("egg", "ellipsoid", (0.02, 0.015, 0.01), 0.02, 0.6, (-0.15, 0.08, 0.05)),
    SceneObject("post", "box", (0.01, 0.01, 0.02), 1.0, 1.0, (-0.15, -0.08, 0.02), free=False),
]


def _step_quietly(model, data, n):
    for _ in range(n):
        mujoco.mj_step(model, data)
    warned = [mujoco.mjtWarning(i).name for i, w in enumerate(data.warning) if w.number]
    assert warned == [], f"MuJoCo warned: {warned}"


def test_scene_has_the_hand_table_and_objects(leap_hand):
    model = build_scene(leap_hand, OBJECTS).compile()
    for tip in leap_hand.servo_map.fingertips:  # fixed links are kept as bodies
        assert model.body(tip).id > 0
    assert model.geom("table").size[2] > 0
    free = [model.joint(f"{o.name}_free") for o in OBJECTS if o.free]
    assert len(free) == 5 and all(j.type[0] == mujoco.mjtJoint.mjJNT_FREE for j in free)
    assert model.body("cube").mass[0] == pytest.approx(0.05)
    assert model.geom("cube").friction[0] == pytest.approx(0.8)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    tip_geoms = [g for g in range(model.ngeom)
                 if model.body(model.geom_bodyid[g]).name == "fingertip"]
    assert tip_geoms and all(model.geom_friction[g][0] == MENAGERIE_TIP_FRICTION
                             for g in tip_geoms)


def _joint_dynamics(model: mujoco.MjModel, hand: Hand) -> dict[str, list[float]]:
    dofs = [model.joint(name).dofadr[0] for name in hand.joint_names]
    return {
        "damping": [float(model.dof_damping[d]) for d in dofs],
        "frictionloss": [float(model.dof_frictionloss[d]) for d in dofs],
        "armature": [float(model.dof_armature[d]) for d in dofs],
    }


def test_leap_joints_get_menageries_damping_friction_loss_and_armature(leap_hand):
    got = _joint_dynamics(build_scene(leap_hand).compile(), leap_hand)
    for key, value in MENAGERIE_LEAP_JOINT.items():
        assert got[key] == [value] * leap_hand.n_joints, key


def test_a_servo_map_value_reaches_the_mujoco_model(tmp_path):
    folder = tmp_path / "hand"
    shutil.copytree(REPO / "hardware" / "leap_hand", folder)
    path = folder / "servo_map.yaml"
    text = path.read_text()
    old = '"3":  {id: 3}'
    assert old in text, "test setup: joint 3's entry not found in LEAP's servo map"
    path.write_text(text.replace(old, '"3":  {id: 3, damping_Nm_s_per_rad: 0.05, '
                                      'frictionloss_Nm: 0.002, armature_kg_m2: 1.0e-5}'))
    hand = Hand.load(folder)
    got = _joint_dynamics(build_scene(hand).compile(), hand)
    i = hand.joint_names.index("3")
    assert (got["damping"][i], got["frictionloss"][i], got["armature"][i]) == (0.05, 0.002, 1e-5)
    others = [j for j in range(hand.n_joints) if j != i]
    assert {got["damping"][j] for j in others} == {MENAGERIE_LEAP_JOINT["damping"]}


def test_dclaw_joints_get_the_xm430_w210_defaults():
    hand = Hand.load("dclaw")
    w210 = servo_spec("XM430-W210-T")
    got = _joint_dynamics(build_scene(hand).compile(), hand)
    assert got["damping"] == [w210.sim_damping_Nm_s_per_rad] * hand.n_joints
    assert got["frictionloss"] == [w210.sim_frictionloss_Nm] * hand.n_joints
    assert got["armature"] == [w210.sim_armature_kg_m2] * hand.n_joints
    assert w210.sim_armature_kg_m2 != MENAGERIE_LEAP_JOINT["armature"]  # not LEAP's any more


def test_hand_indices_agree_with_the_hand_model(leap_hand):
    model = build_scene(leap_hand, OBJECTS).compile()
    qpos, dof = hand_indices(model, leap_hand)
    np.testing.assert_array_equal(qpos, leap_hand.qpos_indices)
    np.testing.assert_array_equal(dof, leap_hand.dof_indices)


def test_no_contacts_at_rest_and_objects_settle_on_the_table(leap_hand):
    model = build_scene(leap_hand, OBJECTS).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root = model.body(leap_hand.urdf.root_link).id
    hand_bodies = {b for b in range(model.nbody) if model.body_rootid[b] == root}
    assert len(hand_bodies) == len(leap_hand.urdf.links)
    touching = [
        (model.geom(c.geom1).name, model.geom(c.geom2).name)
        for c in data.contact[: data.ncon]
        if model.geom_bodyid[c.geom1] in hand_bodies and model.geom_bodyid[c.geom2] in hand_bodies
    ]
    assert touching == []  # the self-collision filter leaves a hand at q = 0 free of contacts
    _step_quietly(model, data, 800)
    z_cube = data.body("cube").xpos[2]
    assert z_cube == pytest.approx(0.02, abs=1e-3)  # resting on the table top (z = 0)
    assert np.linalg.norm(data.body("ball").cvel) < 0.05
    assert data.body("post").xpos[2] == pytest.approx(0.02)  # fixed


def test_self_collision_filter_follows_the_tree(leap_hand):
    spec = build_scene(leap_hand)
    pairs = {(e.bodyname1, e.bodyname2) for e in spec.excludes}
    assert ("palm_lower", "dip") in pairs  # 3 joints apart: filtered (Menagerie: palm/md)
    assert ("palm_lower", "fingertip") not in pairs  # 4 apart: fingertip can touch the palm
    assert ("mcp_joint", "mcp_joint_2") in pairs  # finger bases against each other


def test_hand_pose_places_the_root(leap_hand):
    quat = (0.0, 1.0, 0.0, 0.0)
    model = build_scene(leap_hand, table=False, hand_pos=(0.1, 0.2, 0.5), hand_quat=quat).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root = model.body(leap_hand.urdf.root_link)
    np.testing.assert_allclose(data.xpos[root.id], (0.1, 0.2, 0.5))
    np.testing.assert_allclose(data.xquat[root.id], quat, atol=1e-12)
    with pytest.raises(KeyError):
        model.geom("table")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"shape": "torus", "size": (0.1,)}, "expected one of"),
        ({"shape": "box", "size": (0.1, 0.1)}, "takes 3 positive size"),
        ({"shape": "sphere", "size": (-0.1,)}, "takes 1 positive size"),
        ({"shape": "sphere", "size": (0.1,), "mass_kg": 0.0}, "mass_kg expected > 0"),
        ({"shape": "sphere", "size": (0.1,), "quat_wxyz": (1, 1, 0, 0)}, "unit quaternion"),
        ({"shape": "sphere", "size": (0.1,), "friction": -1.0}, "friction expected >= 0"),
    ],
)
def test_scene_object_validation_says_what_was_expected(kwargs, message):
    args = {"name": "x", "mass_kg": 0.1, **kwargs}
    with pytest.raises(ConfigError, match=message):
        SceneObject(**args)


def test_object_names_must_not_clash_with_the_hand(leap_hand):
    with pytest.raises(ConfigError, match="already a body"):
        build_scene(leap_hand, [SceneObject("fingertip", "sphere", (0.01,), 0.01)])
