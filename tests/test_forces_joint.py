"""The window QP of two objects joined by a revolute joint (a lid turning on its bottle): each
object's Newton–Euler rows with the joint's reaction, the reaction equal and opposite (the two
bodies together balance without it), the friction torque within its bound at rest and kinetic
while the lid turns; all recomputed here from the task's states (not the QP's matrices)."""

from __future__ import annotations

import numpy as np
import pytest

from dexbot.planner.contacts import make_contact
from dexbot.planner.forces.joint_window import JointWindowProblem, WindowJoint, solve
from dexbot.planner.friction import static_basis
from dexbot.robot import GRAVITY_M_S2
from dexbot.task import task_from_dict

GRASP = {str(i): 0.0 for i in range(16)}
G = np.array([0.0, 0.0, -GRAVITY_M_S2])


def _task():
    return task_from_dict({
        "hands": [{"role": "left", "name": "leap_hand", "grasp": {"joint_angles_rad": GRASP}},
                  {"role": "right", "name": "leap_hand", "base_position_m": [0, -0.2, 0],
                   "grasp": {"joint_angles_rad": GRASP}}],
        "objects": [
            {"name": "bottle", "shape": "cylinder", "radius_m": 0.03, "height_m": 0.12,
             "mass_kg": 0.3, "friction": 0.8, "position_m": [0.0, 0.0, 0.2],
             "trajectory": {"keyframes": [{"time_s": 1.5, "position_m": [0.0, 0.01, 0.21],
                                           "orientation": {"rpy_deg": [5, 0, 0]}}]}},
            {"name": "lid", "shape": "cylinder", "radius_m": 0.032, "height_m": 0.02,
             "mass_kg": 0.03, "friction": 0.8, "position_m": [0.0, 0.0, 0.27]},
        ],
        "joints": [{"name": "thread", "type": "revolute", "parent": "bottle", "child": "lid",
                    "axis": [0, 0, 1], "point_m": [0, 0, 0.06], "friction_torque_Nm": 0.05,
                    "angle_keyframes": [{"time_s": 0.3, "angle_deg": 0},
                                        {"time_s": 1.3, "angle_deg": 100}]}],
    })


def _contacts(task):
    """Eight contacts around the bottle (two rings), three on the lid's rim: (object index,
    Contact) with the world-vertical tangent reference of `make_contact`."""
    out = []
    for o, name, rings, count in ((0, "bottle", (-0.03, 0.03), 4), (1, "lid", (0.0,), 3)):
        obj = task.object_spec(name)
        R0, _ = task.object_pose_world(0, name)
        radius = obj.shape.radius_m
        for z in rings:
            for i in range(count):
                phi = 2 * np.pi * i / count + 0.3 * o
                p = np.array([radius * np.cos(phi), radius * np.sin(phi), z])
                out.append((o, make_contact(f"{name}{len(out)}", "link", np.zeros(3), p,
                                            obj.shape, R0)))
    return out


def _problem(task, k, n=6):
    frames = list(range(k, k + n))
    names = ("bottle", "lid")
    states = [task.object_states(frames, nm) for nm in names]
    from dexbot.planner.newton_euler import required_wrench

    b = np.array([required_wrench(s, task.object_spec(nm).mass_kg,
                                  task.object_spec(nm).inertia_kg_m2)
                  for s, nm in zip(states, names, strict=True)])
    cons = _contacts(task)
    mu = 0.8
    F = np.array([[static_basis(c.push, mu, c.tangent)] * n for _, c in cons])
    m = len(cons)
    joint = task.joints[0]
    theta_dot = joint.angle.values(task.frame_time_s(np.array(frames)))[1]
    P = JointWindowProblem(
        R=np.array([s.rotation for s in states]), c=np.array([s.position_m for s in states]),
        b=b, F=F, free=np.ones((m, n, 4)), static=np.ones((m, n)),
        obj=np.array([o for o, _ in cons]), p=np.array([c.p for _, c in cons]),
        f_prev=np.zeros((m, 3)), fmax=30.0, fmin=0.2,
        joints=(WindowJoint(0, 1, joint.axis, joint.point_m, joint.friction_torque_Nm),),
        joint_rate=theta_dot[None, :])
    return P, states, cons, theta_dot


@pytest.mark.parametrize("k", [0, 20, 27])
def test_each_object_balances_with_the_joint_reaction(k):
    task = _task()
    P, states, cons, theta_dot = _problem(task, k)
    res = solve(P)
    assert res.success, res.status
    masses = [task.object_spec(nm).mass_kg for nm in ("bottle", "lid")]
    inertia = [task.object_spec(nm).inertia_kg_m2 for nm in ("bottle", "lid")]
    joint = task.joints[0]
    for t in range(P.n):
        need = []
        for o, s in enumerate(states):
            R, w = s.rotation[t], s.angular_velocity_rad_s[t]
            Iw = R @ inertia[o] @ R.T
            need.append(np.concatenate([masses[o] * (s.acceleration_m_s2[t] - G),
                                        Iw @ s.angular_acceleration_rad_s2[t]
                                        + np.cross(w, Iw @ w)]))
        Rp, cp = states[0].rotation[t], states[0].position_m[t]
        x_joint = cp + Rp @ joint.point_m
        wj = res.joint_wrench[0, t]
        for o, s in enumerate(states):
            got = np.zeros(6)
            for i, (oc, c) in enumerate(cons):
                if oc == o:
                    f = res.f_world[i, t]
                    got += np.concatenate([f, np.cross(s.rotation[t] @ c.p, f)])
            sign = 1.0 if o == 1 else -1.0  # the joint acts on the lid, the reaction on the bottle
            arm = x_joint - s.position_m[t]
            got += sign * np.concatenate([wj[:3], np.cross(arm, wj[:3]) + wj[3:]])
            assert np.max(np.abs(got - need[o])) < 1e-9 * (1 + np.max(np.abs(need[o]))), (o, t)
        # equal and opposite: both bodies together balance with the contacts alone (moments
        # about the world origin)
        total_f = sum(n[:3] for n in need)
        total_m = sum(np.cross(s.position_m[t], n[:3]) + n[3:]
                      for s, n in zip(states, need, strict=True))
        f_all = res.f_world[:, t]
        x_all = np.array([states[o].rotation[t] @ c.p + states[o].position_m[t]
                          for o, c in cons])
        assert np.allclose(f_all.sum(axis=0), total_f, atol=1e-9)
        assert np.allclose(np.cross(x_all, f_all).sum(axis=0), total_m, atol=1e-9)
        # the friction torque: the joint torque's axial part, bounded at rest, kinetic turning
        axis = Rp @ joint.axis
        tau_f = res.friction_torque[0, t]
        assert wj[3:] @ axis == pytest.approx(tau_f, abs=1e-12)
        if abs(theta_dot[t]) > 1e-6:
            assert tau_f == pytest.approx(-np.sign(theta_dot[t]) * 0.05, abs=1e-12)
        else:
            assert abs(tau_f) <= 0.05 + 1e-12
    assert np.all(res.lam >= 0)
    assert np.all(res.lam.sum(axis=2) <= 30.0 + 1e-9)
    assert np.all(res.lam.sum(axis=2) >= 0.2 - 1e-9)


def test_the_lid_contacts_overcome_the_kinetic_friction():
    """While the lid turns, its contacts' moment about the axis is what its own motion needs
    (about the joint point) plus the kinetic friction torque, 0.05 N·m against the turn; the
    bottle's contacts hold the opposite."""
    task = _task()
    P, states, cons, theta_dot = _problem(task, 20)
    assert np.all(theta_dot > 0)
    res = solve(P)
    assert res.success
    joint, lid = task.joints[0], task.object_spec("lid")
    for t in range(P.n):
        Rp = states[0].rotation[t]
        axis = Rp @ joint.axis
        x_joint = states[0].position_m[t] + Rp @ joint.point_m
        s = states[1]
        R, w = s.rotation[t], s.angular_velocity_rad_s[t]
        Iw = R @ lid.inertia_kg_m2 @ R.T
        need = (Iw @ s.angular_acceleration_rad_s2[t] + np.cross(w, Iw @ w)
                + np.cross(s.position_m[t] - x_joint, lid.mass_kg * (s.acceleration_m_s2[t] - G)))
        lid_torque = sum(np.cross(R @ c.p + s.position_m[t] - x_joint, res.f_world[i, t])
                         for i, (o, c) in enumerate(cons) if o == 1)
        assert lid_torque @ axis == pytest.approx(need @ axis + 0.05, abs=1e-9)
