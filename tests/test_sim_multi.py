"""The scene of several hands and objects (dexbot.sim.scene.build_multi_scene) and its
simulation (dexbot.sim.physics.SceneSimulation): per-role addresses in each hand's joint order
against the hand's own kinematics and the single-hand scene, the hinge's friction torque
against MuJoCo's dynamics, and two hands under their servos stepping as each does alone."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexbot.errors import ConfigError
from dexbot.robot import Hand
from dexbot.sim.physics import SceneSimulation, Simulation
from dexbot.sim.scene import (
    SceneHand,
    SceneJoint,
    SceneObject,
    build_multi_scene,
    build_scene,
    hand_indices,
)
from dexbot.sim.servo_model import MotorParams, ServoBank

RIGHT_POSE = ((0.0, -0.12, 0.12), (0.9238795, 0.0, 0.0, 0.3826834))
LEFT_POSE = ((0.02, 0.12, 0.10), (0.7071068, 0.7071068, 0.0, 0.0))


@pytest.fixture(scope="module")
def left() -> Hand:
    return Hand.load("leap_hand_left")


def _scene(right: Hand, left: Hand, **kw):
    hands = [SceneHand("right", right, *RIGHT_POSE), SceneHand("left", left, *LEFT_POSE)]
    return build_multi_scene(hands, **kw)


def _H(pose) -> np.ndarray:
    H = np.eye(4)
    m = np.zeros(9)
    quat = np.asarray(pose[1], dtype=float)
    mujoco.mju_quat2Mat(m, quat / np.linalg.norm(quat))  # as MuJoCo normalises it
    H[:3, :3], H[:3, 3] = m.reshape(3, 3), pose[0]
    return H


def test_each_roles_addresses_and_actuators_follow_its_joint_order(leap_hand, left):
    scene = _scene(leap_hand, left, motors=True)
    model = scene.compile()
    data = mujoco.MjData(model)
    idx = scene.indices(model)
    assert scene.roles == ("right", "left") and set(idx) == {"right", "left"}
    rng = np.random.default_rng(0)
    q = {r: rng.uniform(h.limits.lower_rad, h.limits.upper_rad)
         for r, h in (("right", leap_hand), ("left", left))}
    qd = {r: rng.uniform(-2, 2, 16) for r in q}
    for role in q:
        data.qpos[idx[role].qpos] = q[role]
        data.qvel[idx[role].dof] = qd[role]
    mujoco.mj_forward(model, data)
    for role, hand, pose in (("right", leap_hand, RIGHT_POSE), ("left", left, LEFT_POSE)):
        i = idx[role]
        assert [model.joint(j).name for j in i.joint] == [f"{role}/{n}" for n in hand.joint_names]
        # motors in joint order: each drives its own joint
        assert [model.actuator(a).name for a in i.actuator] == [f"{role}/{n}"
                                                                for n in hand.joint_names]
        assert np.array_equal(model.actuator_trnid[i.actuator, 0], i.joint)
        H = _H(pose)
        for link in ("fingertip", "fingertip_3", "thumb_fingertip", "dip_2"):
            body = model.body(f"{role}/{link}").id
            T = np.array(hand.kinematics.link_pose(link)(H, q[role]))  # the hand's own model
            assert np.abs(data.xpos[body] - T[:3, 3]).max() < 1e-9, (role, link)
            # velocity: J(q)·q̇ of the hand's model against MuJoCo's body velocity
            J = np.array(hand.kinematics.point_jacobian(link)(H, q[role], np.zeros(3)))
            v = np.zeros(6)
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, v, 0)
            assert np.abs(v[3:] - J @ qd[role]).max() < 1e-9, (role, link)


def test_each_hand_keeps_its_own_self_collision_filter_and_the_hands_collide(leap_hand, left):
    model = _scene(leap_hand, left).compile()
    single = {r: build_scene(h, table=False).compile() for r, h in
              (("right", leap_hand), ("left", left))}
    pairs = set()
    for k in range(model.nexclude):
        a, b = (model.body(model.exclude_signature[k] >> 16).name,
                model.body(model.exclude_signature[k] & 0xFFFF).name)
        pairs.add((a, b))
        assert a.split("/")[0] == b.split("/")[0]  # never between two hands
    assert model.nexclude == sum(m.nexclude for m in single.values())


def test_a_lid_turns_on_its_hinge_only_above_its_friction_torque(leap_hand):
    """Bottle fixed, lid on a hinge with frictionloss 0.05 N·m; a torque about the axis of
    0.8× the friction torque leaves it still, 1.5× turns it with (τ − τ_f)/I (MuJoCo's dynamics:
    its body inertia about the axis)."""
    tau_f = 0.05
    bottle = SceneObject("bottle", "cylinder", (0.03, 0.06), 0.3, pos=(0.2, 0.0, 0.06),
                         free=False)
    lid = SceneObject("lid", "cylinder", (0.032, 0.01), 0.03, pos=(0.2, 0.0, 0.13))
    hinge = SceneJoint("lid_hinge", "bottle", "lid", axis=(0, 0, 1), point_m=(0, 0, 0.07),
                       friction_torque_Nm=tau_f)
    hand = SceneHand("right", leap_hand)
    model = build_multi_scene([hand], [bottle, lid], [hinge]).compile()
    j = model.joint("lid_hinge")
    assert j.frictionloss[0] == pytest.approx(tau_f) and j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
    lid_id = model.body("lid").id
    I_axis = model.body_inertia[lid_id][2]  # principal z: the cylinder's axis
    assert I_axis == pytest.approx(0.5 * 0.03 * 0.032**2, rel=1e-6)
    T = 0.3
    for ratio in (0.8, 1.5):
        data = mujoco.MjData(model)
        data.xfrc_applied[lid_id, 3:] = [0.0, 0.0, ratio * tau_f]
        for _ in range(round(T / model.opt.timestep)):
            mujoco.mj_step(model, data)
        angle = float(data.qpos[j.qposadr[0]])
        if ratio < 1:
            assert abs(angle) < 2e-3, angle  # held by friction (MuJoCo's soft constraint creeps)
        else:
            expected = 0.5 * (ratio - 1) * tau_f / I_axis * T**2
            assert angle == pytest.approx(expected, rel=0.05), (angle, expected)


def test_a_jointed_pair_on_the_table_keeps_its_relative_pose(leap_hand):
    bottle = SceneObject("bottle", "cylinder", (0.03, 0.06), 0.3, pos=(0.2, 0.0, 0.0605))
    lid = SceneObject("lid", "cylinder", (0.032, 0.01), 0.03, pos=(0.2, 0.0, 0.131),
                      quat_wxyz=(0.9659258, 0.0, 0.0, 0.258819))
    hinge = SceneJoint("lid_hinge", "bottle", "lid", (0, 0, 1), (0, 0, 0.07), 0.05)
    scene = build_multi_scene([SceneHand("right", leap_hand)], [bottle, lid], [hinge])
    model = scene.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lid_id = model.body("lid").id
    assert np.allclose(data.xpos[lid_id], lid.pos, atol=1e-12)
    assert np.allclose(data.xquat[lid_id], lid.quat_wxyz, atol=1e-7)
    for _ in range(300):
        mujoco.mj_step(model, data)
    b = model.body("bottle").id
    in_bottle = data.xmat[b].reshape(3, 3).T @ (data.xpos[lid_id] - data.xpos[b])
    assert np.allclose(in_bottle, [0, 0, 0.0705], atol=1e-9)  # rigidly on its hinge
    assert abs(data.qpos[model.joint("lid_hinge").qposadr[0]]) < 1e-6


def _bank(hand: Hand) -> ServoBank:
    return ServoBank(MotorParams.from_specs([s.spec for s in hand.servos]))


def test_two_hands_under_their_servos_step_as_each_does_alone(leap_hand, left):
    """Each hand's servos drive its own joints: stepping both in one scene gives each hand the
    motion it has alone in its single-hand scene (no contact between them)."""
    rng = np.random.default_rng(3)
    q0 = {"right": 0.3 * rng.uniform(leap_hand.limits.lower_rad, leap_hand.limits.upper_rad),
          "left": 0.3 * rng.uniform(left.limits.lower_rad, left.limits.upper_rad)}
    goal = {r: q + rng.uniform(-0.2, 0.2, 16) for r, q in q0.items()}
    model = _scene(leap_hand, left, table=False).compile()
    sim = SceneSimulation(model, {"right": (leap_hand, _bank(leap_hand), q0["right"]),
                                  "left": (left, _bank(left), q0["left"])})
    for role, servos in sim.hands.items():
        servos.configure_servos()
        servos.set_goal_positions(goal[role])
    sim.step(150)
    for role, hand, pose in (("right", leap_hand, RIGHT_POSE), ("left", left, LEFT_POSE)):
        alone = Simulation(hand, build_scene(hand, table=False, hand_pos=pose[0],
                                             hand_quat=pose[1]).compile(), _bank(hand), q0[role])
        alone.configure_servos()
        alone.set_goal_positions(goal[role])
        alone.step(150)
        moved = np.abs(alone.joint_positions() - q0[role]).max()
        assert moved > 0.05  # the servos moved it
        assert np.abs(sim.hands[role].joint_positions() - alone.joint_positions()).max() < 1e-6
        assert np.allclose(sim.hands[role].horn_ticks, alone.horn_ticks, atol=1e-3)


@pytest.mark.parametrize("build, match", [
    (lambda r, lf: build_multi_scene([SceneHand("a", r), SceneHand("a", lf)]),
     r"expected distinct names .* found \['a', 'a'\]"),
    (lambda r, lf: build_multi_scene([SceneHand("Right", r)]), r"found \['Right'\]"),
    (lambda r, lf: build_multi_scene([]), "at least one hand"),
    (lambda r, lf: build_multi_scene(
        [SceneHand("a", r)], [SceneObject("b", "box", (0.01,) * 3, 0.1)],
        [SceneJoint("j", "b", "c", (0, 0, 1))]),
     r"SceneJoint 'j': object 'c' is not among the scene's objects \['b'\]"),
    (lambda r, lf: build_multi_scene(
        [SceneHand("a", r)], [SceneObject("b", "box", (0.01,) * 3, 0.1),
                              SceneObject("c", "box", (0.01,) * 3, 0.1)],
        [SceneJoint("j", "b", "c", (0, 0, 1)), SceneJoint("k", "c", "b", (0, 0, 1))]),
     r"cycle among \['b', 'c'\]"),
    (lambda r, lf: SceneJoint("j", "b", "c", (0, 0, 0)), r"axis expected 3 finite values"),
    (lambda r, lf: SceneJoint("j", "b", "c", (0, 0, 1), friction_torque_Nm=-1),
     r"friction_torque_Nm expected >= 0, found -1"),
])
def test_bad_scenes_say_what_was_expected(leap_hand, left, build, match):
    with pytest.raises(ConfigError, match=match):
        build(leap_hand, left)


def test_hand_indices_with_a_prefix(leap_hand, left):
    model = _scene(leap_hand, left).compile()
    qpos, dof = hand_indices(model, left, "left/")
    joints = [model.joint(f"left/{j}") for j in left.joint_names]
    assert [j.qposadr[0] for j in joints] == list(qpos)
    assert [j.dofadr[0] for j in joints] == list(dof)
    with pytest.raises(ConfigError, match="lacks a joint of hand leap_hand"):
        hand_indices(model, leap_hand)
