"""A plan as the reference of validation: what it says at any plan time τ [s]."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from dexbot.driver.safety import align_to_hand
from dexbot.robot import Hand
from dexbot.task.model import Task
from dexbot.task.motion import ObjectStates
from dexbot.trajectory import Trajectory

FloatArray = NDArray[np.float64]


class PlanReference:
    """The plan at plan time τ [s] (held at its ends): joint angles and contacts interpolated
    linearly between frames; the object's pose from the task's own (C²) trajectory when a task
    is given (the plan's object poses are that trajectory at the frames), else interpolated
    between the plan's frames (spherically for orientations)."""

    def __init__(self, traj: Trajectory, hand: Hand, task: Task | None = None) -> None:
        self.traj = traj
        self.task = task
        self.t, self.q, _, _ = align_to_hand(traj, hand)
        self._slerp = (
            Slerp(self.t, Rotation.from_quat(traj.object_quat[:, [1, 2, 3, 0]]))
            if traj.n_frames > 1
            else None
        )
        c = traj.contacts
        self.contact_ids = [int(i) for i in np.unique(c.contact_id)]
        self.contact_links = {
            int(i): str(c.link[np.flatnonzero(c.contact_id == i)[0]]) for i in self.contact_ids
        }
        self._established: dict[int, dict[int, int]] = {i: {} for i in self.contact_ids}
        for r in range(len(c.frame)):
            if str(c.state[r]) != "added":
                self._established[int(c.contact_id[r])][int(c.frame[r])] = r

    def clip(self, tau: FloatArray) -> FloatArray:
        return np.clip(np.asarray(tau, dtype=float), self.t[0], self.t[-1])

    def _task_states(self, tau: FloatArray) -> ObjectStates:
        assert self.task is not None
        base = self.task.hand.base
        states = self.task.trajectory.states(self.clip(tau))
        return states.transformed(base.rotation, np.asarray(base.position_m, dtype=float))

    def object_pos(self, tau: FloatArray) -> FloatArray:
        if self.task is not None:
            return np.asarray(self._task_states(tau).position_m, dtype=float)
        s = self.clip(tau)
        return np.column_stack(
            [np.interp(s, self.t, self.traj.object_pos[:, i]) for i in range(3)]
        )

    def object_rot(self, tau: FloatArray) -> Rotation:
        if self.task is not None:
            return Rotation.from_matrix(self._task_states(tau).rotation)
        s = self.clip(tau)
        if self._slerp is None:
            return Rotation.from_quat(np.repeat(self.traj.object_quat[:1, [1, 2, 3, 0]], len(s), 0))
        return self._slerp(s)

    def joints(self, tau: FloatArray) -> FloatArray:
        s = self.clip(tau)
        return np.column_stack([np.interp(s, self.t, self.q[:, j]) for j in range(self.q.shape[1])])

    def contact(self, cid: int, tau: float) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """(h [m, link frame], p [m, object frame], world normal) of contact `cid` at τ,
        linearly interpolated between the frames where it is established (not "added": a
        contact §4.3 added is still closing its gap); None where it is not."""
        rows = self._established[cid]
        s = float(self.clip(np.array([tau]))[0])
        k = int(np.clip(np.searchsorted(self.t, s, side="right") - 1, 0, len(self.t) - 1))
        a, b = rows.get(k), rows.get(k + 1)
        c = self.traj.contacts
        if a is None and b is None:
            return None
        if a is None or b is None:
            r = a if a is not None else b
            return c.h[r], c.p[r], c.normal[r]  # type: ignore[index]
        w = (s - self.t[k]) / (self.t[k + 1] - self.t[k])
        return (
            (1 - w) * c.h[a] + w * c.h[b],
            (1 - w) * c.p[a] + w * c.p[b],
            (1 - w) * c.normal[a] + w * c.normal[b],
        )

    def has_contacts(self, tau: float) -> bool:
        s = float(self.clip(np.array([tau]))[0])
        k = int(np.argmin(np.abs(self.t - s)))
        return bool(np.any(self.traj.contacts.frame == k))
