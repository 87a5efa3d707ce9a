"""Validation of a plan of several hands and objects (a `MultiPlan`, format_version 2).

One scene (`dexbot.sim.scene.build_multi_scene`) holds every hand at its task base pose (on a
free joint driven along its planned base poses when its wrist moves, as `BaseDriver` does for
one hand), every object of the task as a free body with the task's friction (priority 1: the
object's μ governs its hand contacts), a joint's child on its hinge under its parent (friction
loss = the joint's friction torque), and the table with the task's environment friction.

Each hand is driven exactly as `dexbot validate` drives one: the driver's own `Player` (the
trajectory check, resampling, the torque model of its operating mode, the limiter, the ramp-in,
the read-back checks) streams that hand's plan to its own in-process servo model
(`ServoModelBus` on its `HandServos`), each Player in its own thread; the players share one
lock-step clock (`SharedClock`): the physics advances by one stream period when every hand still
playing has asked for it, so all hands run in one clock whatever the machine's load. The objects
are pinned at their initial poses until the first frame of the plan is written (both hands have
then ramped in their first torques) and released together; plan time τ runs from there.

Measured per object: position error |c_sim − c_plan| and orientation error ∠(R_planᵀ R_sim)
against the plan's object track at τ (linear / spherical interpolation between frames), and
`dropped` (the position error beyond DROP_POS_ERR_M at some time, or for DROP_NO_CONTACT_S no
hand touching it, nor an object joined to it, while the plan has hand contacts); per hand: its
playback's outcome, joint tracking error, peak current against its limit and its base's
largest pose error; per joint: the child's angle relative to the parent (the hinge's) against
the plan's relative rotation about the axis.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from dexbot.bus.base import Command, Feedback
from dexbot.bus.servo_model_bus import ServoModelBus
from dexbot.bus.stepped_bus import SteppedBus
from dexbot.driver.playback import PlaybackConfig, PlaybackResult, Player
from dexbot.driver.safety import TrajectoryRefusedError, align_to_hand, validate_trajectory
from dexbot.driver.torque import TorqueModel
from dexbot.errors import ConfigError, DexbotError, TrajectoryError
from dexbot.robot import Hand
from dexbot.sim.physics import PhysicsRunner, SceneSimulation
from dexbot.sim.scene import (
    BASE_JOINT,
    MultiScene,
    SceneHand,
    SceneJoint,
    SceneObject,
    build_multi_scene,
)
from dexbot.sim.servo_command import MotorParams
from dexbot.sim.servo_model import ServoBank
from dexbot.sim.task_physics import OBJECT_PRIORITY, BaseDriver, PlanClock, descends
from dexbot.task.model import Task
from dexbot.trajectory import FORMAT_VERSION_MULTI, MultiPlan, Trajectory
from dexbot.validation.execution import servo_mode
from dexbot.validation.result import (
    CAP_SATURATION,
    DROP_NO_CONTACT_S,
    DROP_POS_ERR_M,
    ValidationOptions,
)

FloatArray = NDArray[np.float64]

CLOCK_WAIT_S = 60.0
"""How long a hand's player waits for the others at the shared clock before the run is
abandoned as stuck [s] (a lock-step cycle takes milliseconds)."""


# ---------------------------------------------------------------------------------------------
# The scene of a task of several hands
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MultiPhysics:
    """A task of several hands and objects as scene pieces (see the module docstring)."""

    task: Task
    hands: dict[str, Hand]
    scene_hands: tuple[SceneHand, ...]
    objects: tuple[SceneObject, ...]
    joints: tuple[SceneJoint, ...]
    table_friction: float | None
    initial_q: dict[str, FloatArray]

    @classmethod
    def for_task(cls, task: Task, hands: dict[str, Hand],
                 moving: dict[str, bool] | None = None) -> MultiPhysics:
        """The task's scene; `moving[role]`: that hand's root on a free joint."""
        moving = moving or {}
        missing = [r for r in task.roles if r not in hands]
        if missing:
            raise ConfigError(f"task {task.name!r}: no hand given for role(s) {missing}; "
                              f"given {sorted(hands)}")
        scene_hands = []
        initial_q = {}
        for setup in task.hands:
            hand = hands[setup.role]
            task.check_hand(hand, setup.role)
            scene_hands.append(SceneHand(setup.role, hand, setup.base.position_m,
                                         setup.base.quat_wxyz,
                                         base_free=bool(moving.get(setup.role))))
            initial_q[setup.role] = task.grasp_vector(hand.joint_names, setup.role)
        objects = []
        for spec in task.objects:
            if spec.spring is not None:
                raise ConfigError(f"task {task.name!r}: object {spec.name!r} is deformable; a "
                                  "task of several hands validates rigid objects only")
            R, c = task.object_pose_world(0, spec.name)
            x, y, z, w = Rotation.from_matrix(R).as_quat()
            kind, size = spec.shape.mujoco_geom
            objects.append(SceneObject(
                name=spec.name, shape=kind, size=size, mass_kg=spec.mass_kg,
                friction=spec.friction, pos=(float(c[0]), float(c[1]), float(c[2])),
                quat_wxyz=(float(w), float(x), float(y), float(z)), priority=OBJECT_PRIORITY))
        joints = tuple(
            SceneJoint(name=j.name, parent=j.parent, child=j.child,
                       axis=tuple(float(v) for v in j.axis),  # type: ignore[arg-type]
                       point_m=tuple(float(v) for v in j.point_m),  # type: ignore[arg-type]
                       friction_torque_Nm=float(j.friction_torque_Nm))
            for j in task.joints)
        if task.external_wrenches:
            raise ConfigError(f"task {task.name!r}: external wrenches are not simulated yet in "
                              "a task of several hands")
        frictions = {float(e.friction) for e in task.environment}
        if len(frictions) > 1:
            raise ConfigError(f"task {task.name!r}: the table has one friction in simulation; "
                              f"the environment contacts give {sorted(frictions)}")
        return cls(task=task, hands=dict(hands), scene_hands=tuple(scene_hands),
                   objects=tuple(objects), joints=joints,
                   table_friction=frictions.pop() if frictions else None, initial_q=initial_q)

    def scene(self) -> MultiScene:
        return build_multi_scene(self.scene_hands, self.objects, self.joints,
                                 table_friction=self.table_friction)


# ---------------------------------------------------------------------------------------------
# One clock for several players
# ---------------------------------------------------------------------------------------------
class SharedClock:
    """Lock-step time for several players: each asks `advance_for(role)(dt)` once per cycle;
    the physics advances (by the largest dt asked) when every role still taking part has asked.
    A player that ends `leave`s; the others go on alone."""

    def __init__(self, advance: Callable[[float], None], roles: tuple[str, ...],
                 after: Callable[[], None] | None = None) -> None:
        self._advance = advance
        self._after = after
        self._active = set(roles)
        self._asked: dict[str, float] = {}
        self._generation = 0
        self._cond = threading.Condition()
        self.error: BaseException | None = None

    def advance_for(self, role: str) -> Callable[[float], None]:
        def advance(dt: float) -> None:
            with self._cond:
                if self.error is not None:
                    raise self.error
                generation = self._generation
                self._asked[role] = dt
                if self._asked.keys() >= self._active:
                    self._step()
                    return
                deadline = time.monotonic() + CLOCK_WAIT_S
                while self._generation == generation:
                    if self.error is not None:
                        raise self.error
                    if not self._cond.wait(timeout=max(0.0, deadline - time.monotonic())):
                        self.error = TimeoutError(
                            f"hand {role!r} waited {CLOCK_WAIT_S:g} s for the other hands at "
                            "the shared clock")
                        self._cond.notify_all()
                        raise self.error
        return advance

    def leave(self, role: str) -> None:
        with self._cond:
            self._active.discard(role)
            self._asked.pop(role, None)
            if self._asked and self._asked.keys() >= self._active:
                self._step()

    def _step(self) -> None:
        try:
            self._advance(max(self._asked.values()))
            if self._after is not None:
                self._after()
        except BaseException as exc:  # a physics failure stops every player
            self.error = exc
            self._cond.notify_all()
            raise
        self._asked.clear()
        self._generation += 1
        self._cond.notify_all()


# ---------------------------------------------------------------------------------------------
# The objects in a running scene
# ---------------------------------------------------------------------------------------------
class SceneObjects(PlanClock):
    """Every object of a running scene: pinned until `release`, then measured."""

    def __init__(self, sim: SceneSimulation, physics: MultiPhysics) -> None:
        m = sim.model
        self.sim = sim
        self.names = tuple(o.name for o in physics.objects)
        self.body = {n: int(m.body(n).id) for n in self.names}
        q_idx: list[int] = []
        v_idx: list[int] = []
        for name in self.names:
            adr = int(m.body_jntadr[self.body[name]])
            if adr < 0:
                continue
            size = 7 if m.jnt_type[adr] == mujoco.mjtJoint.mjJNT_FREE else 1
            q0, v0 = int(m.jnt_qposadr[adr]), int(m.jnt_dofadr[adr])
            q_idx += range(q0, q0 + size)
            v_idx += range(v0, v0 + (6 if size == 7 else 1))
        self._q = np.array(q_idx, dtype=np.int64)
        self._v = np.array(v_idx, dtype=np.int64)
        self._pin = sim.data.qpos[self._q].copy()
        self.hinge = {j.name: (int(m.joint(j.name).qposadr[0]), j) for j in physics.joints}
        self.hand_bodies: dict[str, frozenset[int]] = {}
        for role in sim.hands:
            root = m.body(f"{role}/{physics.hands[role].urdf.root_link}").id
            self.hand_bodies[role] = frozenset(
                b for b in range(m.nbody) if descends(m, b, root))
        sim.after_step.append(self._after_step)

    def _after_step(self) -> None:
        if not self.released:
            d = self.sim.data
            d.qpos[self._q] = self._pin
            d.qvel[self._v] = 0.0

    def pose(self, name: str) -> tuple[FloatArray, FloatArray]:
        d = self.sim.data
        b = self.body[name]
        return d.xpos[b].copy(), d.xquat[b].copy()

    def hinge_angle(self, joint: str) -> float:
        return float(self.sim.data.qpos[self.hinge[joint][0]])

    def contacts(self) -> dict[str, dict[str, int]]:
        """Per object, per role: the number of that hand's contacts on it."""
        m, d = self.sim.model, self.sim.data
        out = {n: dict.fromkeys(self.hand_bodies, 0) for n in self.names}
        by_body = {b: n for n, b in self.body.items()}
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            for ob, hb in ((b1, b2), (b2, b1)):
                name = by_body.get(ob)
                if name is None:
                    continue
                for role, bodies in self.hand_bodies.items():
                    if hb in bodies:
                        out[name][role] += 1
        return out


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------
@dataclass
class ObjectOutcome:
    """One object over the measured window (arrays over the samples)."""

    name: str
    t: FloatArray  # plan time τ [s]
    pos: FloatArray  # (S, 3) [m]
    quat: FloatArray  # (S, 4) (w, x, y, z)
    planned_pos: FloatArray  # (S, 3) [m]
    pos_err_m: FloatArray  # (S,) [m]
    rot_err_rad: FloatArray  # (S,) [rad]
    touched: NDArray[np.bool_]  # (S,) a hand touches it or an object joined to it
    plan_has_contacts: NDArray[np.bool_]  # (S,)
    period_s: float

    @property
    def max_pos_err_m(self) -> float:
        return float(self.pos_err_m.max()) if self.pos_err_m.size else math.inf

    @property
    def max_rot_err_rad(self) -> float:
        return float(self.rot_err_rad.max()) if self.rot_err_rad.size else math.inf

    @property
    def longest_no_contact_s(self) -> float:
        best = run = 0
        for touched, planned in zip(self.touched, self.plan_has_contacts, strict=True):
            run = run + 1 if (not touched and planned) else 0
            best = max(best, run)
        return best * self.period_s

    @property
    def dropped(self) -> bool:
        if not self.pos_err_m.size:
            return True
        return (self.max_pos_err_m > DROP_POS_ERR_M
                or self.longest_no_contact_s >= DROP_NO_CONTACT_S)


@dataclass
class HandOutcome:
    """One hand over the measured window."""

    role: str
    hand: Hand
    playback: PlaybackResult
    t: FloatArray
    q: FloatArray  # (S, n) read back [rad]
    q_plan: FloatArray  # (S, n) [rad]
    current_A: FloatArray  # (S, n)
    contacts: FloatArray  # (S,) its contacts on any object
    base_pos_err_m: float | None = None
    base_rot_err_rad: float | None = None

    @property
    def completed(self) -> bool:
        return self.playback.reason == "completed"

    @property
    def tracking_error_rad(self) -> FloatArray:
        return self.q - self.q_plan

    @property
    def max_joint_err_rad(self) -> float:
        e = np.abs(self.tracking_error_rad)
        return float(e.max()) if e.size else math.nan

    @property
    def peak_current_ratio(self) -> FloatArray:
        limit = np.asarray(self.hand.limits.current_limit_A, dtype=float)
        if not self.current_A.size:
            return np.zeros(self.hand.n_joints)
        return np.max(np.abs(self.current_A), axis=0) / limit


@dataclass
class JointOutcome:
    """A joint's relative angle: the child on its hinge against the plan's."""

    name: str
    parent: str
    child: str
    t: FloatArray
    angle_rad: FloatArray  # (S,) the simulated hinge angle (0 at the start)
    planned_rad: FloatArray  # (S,) the plan's relative rotation about the axis

    @property
    def max_err_rad(self) -> float:
        e = np.abs(self.angle_rad - self.planned_rad)
        return float(e.max()) if e.size else math.nan


@dataclass
class MultiValidationResult:
    """What a validation run of several hands measured (module docstring)."""

    source: str
    task_name: str
    options: ValidationOptions
    objects: dict[str, ObjectOutcome]
    hands: dict[str, HandOutcome]
    joints: dict[str, JointOutcome]
    plan_start_s: float
    plan_end_s: float
    wall_s: float
    clipped_Nm: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def max_pos_err_m(self) -> float:
        return max(o.max_pos_err_m for o in self.objects.values())

    @property
    def max_rot_err_rad(self) -> float:
        return max(o.max_rot_err_rad for o in self.objects.values())

    @property
    def dropped(self) -> bool:
        return any(o.dropped for o in self.objects.values())

    @property
    def completed(self) -> bool:
        return all(h.completed for h in self.hands.values())

    @property
    def targets_met(self) -> bool:
        o = self.options
        return (self.completed and not self.dropped
                and all(x.max_pos_err_m <= o.max_pos_err_m
                        and x.max_rot_err_rad <= o.max_rot_err_rad
                        for x in self.objects.values()))

    def metrics(self) -> dict[str, Any]:
        """The summary as plain numbers (for tables and JSON)."""
        return {
            "task": self.task_name,
            "run": self.options.label,
            "bus": "inprocess",
            "rate_hz": self.options.rate_hz,
            "targets_met": int(self.targets_met),
            "max_pos_err_mm": 1e3 * self.max_pos_err_m,
            "max_rot_err_deg": math.degrees(self.max_rot_err_rad),
            "dropped": int(self.dropped),
            "objects": {
                n: {"max_pos_err_mm": 1e3 * o.max_pos_err_m,
                    "max_rot_err_deg": math.degrees(o.max_rot_err_rad),
                    "final_pos_err_mm": 1e3 * float(o.pos_err_m[-1]) if o.pos_err_m.size
                    else None,
                    "dropped": int(o.dropped),
                    "longest_no_contact_s": o.longest_no_contact_s}
                for n, o in self.objects.items()},
            "hands": {
                r: {"hand": h.hand.name, "playback": h.playback.reason,
                    "max_joint_err_rad": h.max_joint_err_rad,
                    "peak_current_ratio": float(h.peak_current_ratio.max(initial=0.0)),
                    "joints_at_cap": int(np.sum(h.peak_current_ratio >= CAP_SATURATION)),
                    "max_base_pos_err_mm": None if h.base_pos_err_m is None
                    else 1e3 * h.base_pos_err_m,
                    "max_base_rot_err_deg": None if h.base_rot_err_rad is None
                    else math.degrees(h.base_rot_err_rad),
                    "clipped_Nm": self.clipped_Nm.get(r, 0.0)}
                for r, h in self.hands.items()},
            "joints": {
                n: {"parent": j.parent, "child": j.child,
                    "final_angle_deg": math.degrees(float(j.angle_rad[-1])) if j.t.size
                    else None,
                    "planned_final_angle_deg": math.degrees(float(j.planned_rad[-1]))
                    if j.t.size else None,
                    "max_angle_err_deg": math.degrees(j.max_err_rad)}
                for n, j in self.joints.items()},
            "wall_s": self.wall_s,
        }

    def last_line(self) -> str:
        return (f"max_pos_err_mm={1e3 * self.max_pos_err_m:.3f} "
                f"max_rot_err_deg={math.degrees(self.max_rot_err_rad):.3f} "
                f"dropped={int(self.dropped)}")

    def lines(self) -> list[str]:
        """The human report, without the last line."""
        o = self.options
        out = [
            f"validate {self.source}: task {self.task_name}, hands "
            f"{', '.join(self.hands)}, objects {', '.join(self.objects)}, plan "
            f"{self.plan_start_s:.2f}..{self.plan_end_s:.2f} s, then {o.hold_s:g} s holding "
            "the last frame",
            f"each hand driven by its own Player through its in-process servo model at "
            f"{o.rate_hz:g} Hz, one lock-step clock, "
            + ("with the planned torques" if o.torque else "positions only (u = 0)"),
        ]
        for name, x in self.objects.items():
            met = (x.max_pos_err_m <= o.max_pos_err_m and x.max_rot_err_rad <= o.max_rot_err_rad
                   and not x.dropped)
            out.append(
                f"  object {name}: position error max {1e3 * x.max_pos_err_m:.2f} mm "
                f"(target {1e3 * o.max_pos_err_m:g}), rotation error max "
                f"{math.degrees(x.max_rot_err_rad):.2f}° (target "
                f"{math.degrees(o.max_rot_err_rad):g}), dropped {int(x.dropped)}: "
                + ("within targets" if met else "TARGETS MISSED"))
        for role, h in self.hands.items():
            ratio = h.peak_current_ratio
            j = int(np.argmax(ratio)) if ratio.size else 0
            base = ("" if h.base_pos_err_m is None else
                    f", base error max {1e3 * h.base_pos_err_m:.2f} mm / "
                    f"{math.degrees(h.base_rot_err_rad or 0.0):.2f}°")
            out.append(
                f"  hand {role} ({h.hand.name}): playback {h.playback.reason}, joint "
                f"tracking error max {math.degrees(h.max_joint_err_rad):.2f}°, peak current "
                f"{100 * float(ratio[j]) if ratio.size else 0:.0f} % of the limit (joint "
                f"{h.hand.joint_names[j]}), {int(np.sum(ratio >= CAP_SATURATION))} joint(s) "
                f"at the cap{base}")
        for name, jo in self.joints.items():
            if jo.t.size:
                out.append(
                    f"  joint {name} ({jo.child} on {jo.parent}): turned "
                    f"{math.degrees(float(jo.angle_rad[-1])):.1f}° (planned "
                    f"{math.degrees(float(jo.planned_rad[-1])):.1f}°), largest difference "
                    f"{math.degrees(jo.max_err_rad):.2f}°")
        out += [f"  note: {n}" for n in self.notes]
        out.append("targets met" if self.targets_met else "targets NOT met")
        return out


# ---------------------------------------------------------------------------------------------
# The plan as reference
# ---------------------------------------------------------------------------------------------
class _Track:
    """An object's planned pose at plan time τ (linear / spherical between frames)."""

    def __init__(self, t: FloatArray, pos: FloatArray, quat: FloatArray) -> None:
        self.t = np.asarray(t, dtype=float)
        self.pos = np.asarray(pos, dtype=float)
        rot = Rotation.from_quat(np.asarray(quat, dtype=float)[:, [1, 2, 3, 0]])
        self.rot0 = rot[0]
        self._slerp = Slerp(self.t, rot) if len(self.t) > 1 else None

    def at(self, tau: FloatArray) -> tuple[FloatArray, Rotation]:
        s = np.clip(np.asarray(tau, dtype=float), self.t[0], self.t[-1])
        pos = np.column_stack([np.interp(s, self.t, self.pos[:, i]) for i in range(3)])
        rot = (self._slerp(s) if self._slerp is not None
               else Rotation.from_quat(np.repeat(self.rot0.as_quat()[None], len(s), 0)))
        return pos, rot


def _has_contacts(traj: Trajectory, tau: float) -> bool:
    k = int(np.argmin(np.abs(traj.t - tau)))
    return bool(np.any(traj.contacts.frame == k))


# ---------------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------------
def validate_multi(
    plan: MultiPlan,
    hands: dict[str, Hand],
    task: Task,
    options: ValidationOptions | None = None,
    source: str = "plan",
) -> MultiValidationResult:
    """Execute every hand of `plan` in one simulated scene and measure (module docstring)."""
    from dexbot.validation.validate import clip_torques

    options = options or ValidationOptions()
    if options.bus != "inprocess":
        options = dataclasses.replace(options, bus="inprocess")
        notes = ["a plan of several hands is validated on the in-process servo model (one "
                 "mock bus per hand over one scene is the driver's `dexbot mockbus --task`)"]
    else:
        notes = []
    unknown = [r for r in plan.roles if r not in task.roles]
    if unknown or set(plan.roles) != set(task.roles):
        raise TrajectoryError(f"{source}: the plan's hands {list(plan.roles)} are not the "
                              f"task's {list(task.roles)}")
    streams: dict[str, tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = {}
    clipped: dict[str, float] = {}
    for role in plan.roles:
        hand, traj = hands[role], plan.hands[role]
        if options.clip_to_caps:
            traj, clipped[role] = clip_torques(traj, hand)
        report = validate_trajectory(traj, hand, source=f"{source} (hand {role})")
        if not report.ok:
            raise TrajectoryRefusedError(report)
        t, q, qd, u = align_to_hand(traj, hand)
        if not options.torque:
            u = np.zeros_like(u)
        grasp = task.grasp_vector(hand.joint_names, role)
        if not np.allclose(q[0], grasp, atol=1e-3):
            worst = int(np.argmax(np.abs(q[0] - grasp)))
            raise TrajectoryError(
                f"{source}: hand {role}: frame 0 is not the task's grasp (joint "
                f"{hand.joint_names[worst]!r}: {q[0][worst]:.4f} rad in the plan, "
                f"{grasp[worst]:.4f} rad in the task); expected a plan of this task")
        streams[role] = (t, q, qd, u)
    moving = {r: plan.hands[r].moving_base for r in plan.roles}
    physics = MultiPhysics.for_task(task, hands, moving)
    scene = physics.scene()
    model = scene.compile()
    sim = SceneSimulation(model, {
        r: (hands[r], ServoBank(MotorParams.from_specs([s.spec for s in hands[r].servos])),
            physics.initial_q[r]) for r in plan.roles})
    objects = SceneObjects(sim, physics)
    drivers = {}
    for r in plan.roles:
        traj = plan.hands[r]
        if moving[r] and traj.wrist_pos is not None and traj.wrist_quat is not None:
            drivers[r] = BaseDriver(None, sim, objects, traj.t, traj.wrist_pos, traj.wrist_quat,
                                    joint=f"{r}/{BASE_JOINT}")
    lock = threading.RLock()
    runner = PhysicsRunner(sim, lock)  # type: ignore[arg-type]
    tracks = {n: _Track(plan.t, o.pos, o.quat) for n, o in plan.objects.items()}
    joined: dict[str, set[str]] = {n: set() for n in objects.names}
    for j in physics.joints:
        joined[j.parent].add(j.child)
        joined[j.child].add(j.parent)
    rec: dict[str, list[Any]] = {"tau": [], "pos": [], "quat": [], "contacts": [], "hinge": []}
    hand_rec: dict[str, dict[str, list[Any]]] = {r: {"tau": [], "q": [], "i": []}
                                                 for r in plan.roles}
    players: dict[str, Player] = {}
    measuring = threading.Event()

    def sample_scene() -> None:
        if not objects.released or not measuring.is_set():
            return
        rec["tau"].append(objects.plan_time())
        poses = [objects.pose(n) for n in objects.names]
        rec["pos"].append(np.array([p for p, _ in poses]))
        rec["quat"].append(np.array([q for _, q in poses]))
        rec["contacts"].append(objects.contacts())
        rec["hinge"].append([objects.hinge_angle(j.name) for j in physics.joints])

    clock = SharedClock(runner.advance, plan.roles, after=sample_scene)
    results: dict[str, PlaybackResult] = {}
    errors: dict[str, BaseException] = {}
    t0 = float(plan.t[0])

    def run(role: str) -> None:
        hand = hands[role]
        mode = options.mode if options.mode is not None else servo_mode(hand)
        bus_inner = ServoModelBus(hand, sim.hands[role], mode)  # type: ignore[arg-type]
        config = PlaybackConfig(rate_hz=options.rate_hz, progress=False, realtime=False,
                                end="hold", on_fault="hold", hold_s=options.hold_s,
                                ramp_min_s=options.ramp_min_s)

        def before_write(cmd: Command) -> None:
            if players[role].phase == "play" and not objects.released:
                with lock:
                    objects.release(t0)
                    measuring.set()

        def after_read(fb: Feedback) -> None:
            if objects.released and players[role].phase in ("play", "hold"):
                hr = hand_rec[role]
                hr["tau"].append(objects.plan_time())
                hr["q"].append(fb.position_rad.copy())
                hr["i"].append(fb.current_A.copy())

        bus = SteppedBus(bus_inner, clock.advance_for(role), 1.0 / options.rate_hz,
                         before_write=before_write, after_read=after_read)
        player = Player(bus, hand, TorqueModel.for_hand(hand, mode), config)
        players[role] = player
        try:
            results[role] = player.play(*streams[role])
        except BaseException as exc:  # reported after the other hands have ended
            errors[role] = exc
        finally:
            clock.leave(role)

    wall0 = time.perf_counter()
    threads = [threading.Thread(target=run, args=(r,), name=f"validate-{r}", daemon=True)
               for r in plan.roles]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    wall = time.perf_counter() - wall0
    for role, exc in errors.items():
        if isinstance(exc, DexbotError):
            raise type(exc)(f"{source}: hand {role}: {exc}") from exc
        raise exc
    for res in results.values():
        if res.error is not None and not isinstance(res.error, DexbotError):
            raise res.error
    if not rec["tau"]:
        from dexbot.validation.validate import ValidationError

        status = "; ".join(f"{r}: {res.status_line()}" for r, res in results.items())
        raise ValidationError(f"{source}: playback ended before the plan began ({status}); "
                              "nothing was measured")
    return _result(source, task, options, plan, hands, physics, objects, tracks, joined, rec,
                   hand_rec, results, drivers, clipped, notes, wall)


def _result(source: str, task: Task, options: ValidationOptions, plan: MultiPlan,
            hands: dict[str, Hand], physics: MultiPhysics, objects: SceneObjects,
            tracks: dict[str, _Track], joined: dict[str, set[str]], rec: dict[str, list[Any]],
            hand_rec: dict[str, dict[str, list[Any]]], results: dict[str, PlaybackResult],
            drivers: dict[str, BaseDriver], clipped: dict[str, float], notes: list[str],
            wall: float) -> MultiValidationResult:
    tau = np.asarray(rec["tau"], dtype=float)
    S = len(tau)
    period = 1.0 / options.rate_hz
    any_contacts = np.array([any(_has_contacts(plan.hands[r], float(x)) for r in plan.roles)
                             for x in tau], dtype=bool)
    outcomes = {}
    for i, name in enumerate(objects.names):
        pos = np.array([p[i] for p in rec["pos"]]).reshape(S, 3)
        quat = np.array([q[i] for q in rec["quat"]]).reshape(S, 4)
        if name in tracks:
            planned, R_plan = tracks[name].at(tau)
            R_sim = Rotation.from_quat(quat[:, [1, 2, 3, 0]])
            rot_err = (R_plan.inv() * R_sim).magnitude()
        else:
            planned, rot_err = np.full((S, 3), np.nan), np.full(S, np.nan)
        group = {name} | joined[name]
        touched = np.array([any(sum(c[g].values()) > 0 for g in group) for c in rec["contacts"]],
                           dtype=bool)
        outcomes[name] = ObjectOutcome(
            name=name, t=tau, pos=pos, quat=quat, planned_pos=planned,
            pos_err_m=np.linalg.norm(pos - planned, axis=1), rot_err_rad=np.asarray(rot_err),
            touched=touched, plan_has_contacts=any_contacts, period_s=period)
    hand_out = {}
    for role in plan.roles:
        hand = hands[role]
        hr = hand_rec[role]
        ht = np.asarray(hr["tau"], dtype=float)
        n = hand.n_joints
        t_plan, q_plan_frames, _, _ = align_to_hand(plan.hands[role], hand)
        s = np.clip(ht, t_plan[0], t_plan[-1])
        q_plan = (np.column_stack([np.interp(s, t_plan, q_plan_frames[:, j]) for j in range(n)])
                  if ht.size else np.zeros((0, n)))
        contacts = np.array([sum(c[o][role] for o in objects.names) for c in rec["contacts"]],
                            dtype=float)
        drv = drivers.get(role)
        hand_out[role] = HandOutcome(
            role=role, hand=hand, playback=results[role], t=ht,
            q=np.asarray(hr["q"], dtype=float).reshape(len(ht), n), q_plan=q_plan,
            current_A=np.asarray(hr["i"], dtype=float).reshape(len(ht), n), contacts=contacts,
            base_pos_err_m=None if drv is None else drv.max_pos_err_m,
            base_rot_err_rad=None if drv is None else drv.max_rot_err_rad)
    joint_out = {}
    for k, j in enumerate(physics.joints):
        angle = np.array([h[k] for h in rec["hinge"]], dtype=float)
        planned = np.full(S, np.nan)
        if j.parent in tracks and j.child in tracks:
            _, Rp = tracks[j.parent].at(tau)
            _, Rc = tracks[j.child].at(tau)
            rel = Rp.inv() * Rc
            _, Rp0 = tracks[j.parent].at(np.array([plan.t[0]]))
            _, Rc0 = tracks[j.child].at(np.array([plan.t[0]]))
            rel0 = Rp0.inv() * Rc0
            planned = (rel * rel0.inv()).as_rotvec() @ np.asarray(j.axis, dtype=float)
        joint_out[j.name] = JointOutcome(name=j.name, parent=j.parent, child=j.child, t=tau,
                                         angle_rad=angle, planned_rad=planned)
    return MultiValidationResult(
        source=source, task_name=str(task.name), options=options, objects=outcomes,
        hands=hand_out, joints=joint_out, plan_start_s=float(plan.t[0]),
        plan_end_s=float(plan.t[-1]), wall_s=wall, clipped_Nm=clipped, notes=notes)


def load_multi_for_validation(path: Path) -> tuple[MultiPlan, dict[str, Hand], Task] | None:
    """A plan of several hands or objects (format_version 2) with each role's hand (the one
    its header names) and its task; None for a format_version 1 plan (`load_for_validation`)."""
    from dexbot.task.loader import task_from_plan_header
    from dexbot.trajectory import load_plan

    plan = load_plan(path)
    if plan.header.get("format_version") != FORMAT_VERSION_MULTI:
        return None
    hands = {role: Hand.load(traj.header.get("hand_folder") or traj.header.get("hand")
                             or "leap_hand")
             for role, traj in plan.hands.items()}
    task = task_from_plan_header(plan.header, path)
    if task is None:
        raise TrajectoryError(
            f"{path}: the plan names no task (header['task']); validation needs the task's "
            "objects, friction and environment")
    return plan, hands, task
