"""What a validation run samples each cycle, and the result made of the samples.

At each control cycle of the measured window, against the task's object trajectory and the plan
at the same plan time τ: the object's pose, the read-back joint angles and currents, the goal
currents sent, the hand's contacts on the object and their normal forces, the contact links'
poses (for slip) and a deformable object's length. The summary numbers and the definitions of
`dropped` and `slipped` are in `dexbot.validation.result`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dexbot.bus.base import Feedback
from dexbot.driver.playback import PlaybackResult
from dexbot.errors import DexbotError
from dexbot.robot import Hand
from dexbot.sim.task_physics import BaseDriver, ObjectMonitor, TaskPhysics
from dexbot.task.model import Task
from dexbot.validation.plan_reference import PlanReference
from dexbot.validation.result import ValidationOptions, ValidationResult

FloatArray = NDArray[np.float64]


@dataclass
class Recorder:
    """Per-cycle samples of the measured window (plan time, object, joints, currents)."""

    monitor: ObjectMonitor
    ref: PlanReference
    links: list[str]
    tau: list[float] = field(default_factory=list)
    pos: list[FloatArray] = field(default_factory=list)
    quat: list[FloatArray] = field(default_factory=list)
    q: list[FloatArray] = field(default_factory=list)
    current: list[FloatArray] = field(default_factory=list)
    cap: list[FloatArray] = field(default_factory=list)
    contacts: list[int] = field(default_factory=list)
    link_force: list[FloatArray] = field(default_factory=list)
    link_pos: list[FloatArray] = field(default_factory=list)
    link_rot: list[FloatArray] = field(default_factory=list)
    spring_length: list[float] = field(default_factory=list)
    plan_contacts: list[bool] = field(default_factory=list)
    last_cap: FloatArray | None = None
    base: BaseDriver | None = None  # the moving base's driver, if the wrist moves

    def sample(self, fb: Feedback) -> None:
        m = self.monitor
        self.tau.append(m.plan_time())
        pos, quat = m.pose()
        self.pos.append(pos)
        self.quat.append(quat)
        self.q.append(fb.position_rad.copy())
        self.current.append(fb.current_A.copy())
        self.cap.append(
            self.last_cap.copy()
            if self.last_cap is not None
            else np.full_like(fb.current_A, np.nan)
        )
        hc = m.hand_contacts()
        self.contacts.append(hc.count)
        self.link_force.append(np.array([hc.normal_force_N.get(k, 0.0) for k in self.links]))
        poses = [m.link_pose(k) for k in self.links]
        self.link_pos.append(np.array([p for p, _ in poses]).reshape(len(self.links), 3))
        self.link_rot.append(np.array([R for _, R in poses]).reshape(len(self.links), 3, 3))
        length = m.spring_length_m()
        self.spring_length.append(math.nan if length is None else length)
        self.plan_contacts.append(self.ref.has_contacts(self.tau[-1]))


def validation_result(
    source: str,
    task: Task,
    options: ValidationOptions,
    hand: Hand,
    playback: PlaybackResult,
    rec: Recorder,
    ref: PlanReference,
    physics: TaskPhysics,
    t: FloatArray,
    wall: float,
) -> ValidationResult:
    """The result of a run from its samples (`dexbot.validation.result` defines the numbers)."""
    n = hand.n_joints
    S = len(rec.tau)
    tau = np.asarray(rec.tau, dtype=float)
    pos = np.asarray(rec.pos, dtype=float).reshape(S, 3)
    quat = np.asarray(rec.quat, dtype=float).reshape(S, 4)
    if S:
        planned = ref.object_pos(tau)
        pos_err = np.linalg.norm(pos - planned, axis=1)
        R_plan = ref.object_rot(tau)
        R_sim = Rotation.from_quat(quat[:, [1, 2, 3, 0]])
        rot_err = (R_plan.inv() * R_sim).magnitude()
        q_plan = ref.joints(tau)
    else:
        planned = np.zeros((0, 3))
        pos_err = rot_err = np.zeros(0)
        q_plan = np.zeros((0, n))
        R_plan = R_sim = None
    slip: dict[int, FloatArray] = {}
    link_index = {k: i for i, k in enumerate(rec.links)}
    if S and R_plan is not None and R_sim is not None:
        Rs = R_sim.as_matrix()
        Rp = R_plan.as_matrix()
        for cid in ref.contact_ids:
            li = link_index[ref.contact_links[cid]]
            drift = np.full(S, np.nan)
            for s in range(S):
                c = ref.contact(cid, float(tau[s]))
                if c is None:
                    continue
                h, p, normal = c
                x = rec.link_pos[s][li] + rec.link_rot[s][li] @ h
                p_sim = Rs[s].T @ (x - pos[s])
                n_obj = Rp[s].T @ normal
                norm = float(np.linalg.norm(n_obj))
                d = p_sim - p
                if norm > 0:
                    n_obj = n_obj / norm
                    d = d - float(d @ n_obj) * n_obj
                drift[s] = float(np.linalg.norm(d))
            slip[cid] = drift
    spring_plan = np.array(
        [physics.spring_length_m(float(x)) or math.nan for x in tau], dtype=float
    )
    result = ValidationResult(
        source=source,
        task_name=str(task.name),
        options=options,
        hand=hand,
        playback=playback,
        t=tau,
        object_pos=pos,
        object_quat=quat,
        planned_pos=planned,
        pos_err_m=pos_err,
        rot_err_rad=np.asarray(rot_err, dtype=float),
        q=np.asarray(rec.q, dtype=float).reshape(S, n),
        q_plan=q_plan,
        current_A=np.asarray(rec.current, dtype=float).reshape(S, n),
        cap_A=np.asarray(rec.cap, dtype=float).reshape(S, n),
        hand_contacts=np.asarray(rec.contacts, dtype=float),
        plan_has_contacts=np.asarray(rec.plan_contacts, dtype=bool),
        contact_links=list(rec.links),
        link_normal_force_N=np.asarray(rec.link_force, dtype=float).reshape(S, len(rec.links)),
        slip_m=slip,
        spring_length_m=np.asarray(rec.spring_length, dtype=float),
        spring_length_plan_m=spring_plan,
        contact_link_by_id=dict(ref.contact_links),
        plan_start_s=float(t[0]),
        plan_end_s=float(t[-1]),
        wall_s=wall,
    )
    if playback.error is not None and not isinstance(playback.error, DexbotError):
        raise playback.error
    return result
