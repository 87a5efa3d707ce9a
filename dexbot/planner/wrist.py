"""The hand base's pose at every frame of a plan: fixed, prescribed by the task's wrist
keyframes, or planned frame by frame by the synthesis (Liu 2009's arm DOFs, §1, §6).

A prescribed base enters each frame's synthesis as its pose, twist and twist rate (exact, from
the task's C² interpolation); a planned base as its last two poses and its bounds, the
synthesis choosing its position, and its orientation too where the task gives the wrist an
orientation range (`dexbot.planner.synthesis.nlp`, "planned_pose": R_k = exp([δ]×)R_{k−1}).
Until a planned frame is solved, the later frames hold the last solved pose (what the force
planner's torque rows and §4.3's candidate points use at the start of frame k)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from numpy.typing import NDArray

from dexbot.planner.synthesis import BaseInput
from dexbot.planner.synthesis.rotation import left_jacobian_inverse, rotations_of, rotvecs_of
from dexbot.task.model import Task

Vec = NDArray[np.float64]


def _frozen(a: Vec) -> Vec:
    """`a` made read-only (shared by the frames' inputs)."""
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


class WristTrack:
    """The base poses of one plan's frames (see the module docstring).

    Attributes:
        mode: "fixed", "prescribed" or "planned" (the task's wrist mode).
        base_mode: the synthesis's base mode: `mode`, or "planned_pose" for a planned wrist
            with an orientation range.
        poses: (F, 4, 4) world poses of the base, one per frame.
    """

    def __init__(self, task: Task, n_frames: int):
        wrist = task.hand.wrist
        self.task = task
        self.mode = "fixed" if wrist is None else wrist.mode
        self.base_mode = "planned_pose" if wrist is not None and wrist.plans_orientation \
            else self.mode
        self.n_frames = int(n_frames)
        if self.mode == "fixed":
            H = np.asarray(task.base_matrix(), float)
            self.poses = np.repeat(H[None], self.n_frames, axis=0)
            self.states = None
            return
        self.states = task.base_states(range(self.n_frames))
        poses = np.zeros((self.n_frames, 4, 4))
        poses[:, :3, :3] = self.states.rotation
        poses[:, :3, 3] = self.states.position_m
        poses[:, 3, 3] = 1.0
        self.poses = poses
        self._p0 = self.states.position_m[0].copy()
        self._R0 = self.states.rotation[0].copy()
        s = self.states
        # Frame by frame the same numbers, made once (read-only: the frames' inputs share
        # them): the prescribed twists and rates, and a planned base's fixed bounds.
        self._twist = _frozen(np.concatenate([s.velocity_m_s, s.angular_velocity_rad_s], 1))
        self._rate = _frozen(np.concatenate([s.acceleration_m_s2,
                                             s.angular_acceleration_rad_s2], 1))
        self._template = BaseInput()
        for f in dataclasses.fields(BaseInput):
            value = getattr(self._template, f.name)
            if isinstance(value, np.ndarray):
                setattr(self._template, f.name, _frozen(value))
        if self.mode == "planned":
            w = wrist
            assert w is not None
            t = self._template
            t.lower = _frozen(self._p0 + np.asarray(w.position_lower_m, float))
            t.upper = _frozen(self._p0 + np.asarray(w.position_upper_m, float))
            t.max_speed_m_s = float(w.max_speed_m_s)
            t.max_acceleration_m_s2 = float(w.max_acceleration_m_s2)
            t.weight = float(w.weight)
            if self.base_mode == "planned_pose":
                t.orientation_lower = _frozen(np.asarray(w.orientation_lower_rad, float))
                t.orientation_upper = _frozen(np.asarray(w.orientation_upper_rad, float))
                t.max_angular_speed_rad_s = float(w.max_angular_speed_rad_s)
                t.max_angular_acceleration_rad_s2 = float(w.max_angular_acceleration_rad_s2)
                t.orientation_weight = float(w.orientation_weight)

    @property
    def moving(self) -> bool:
        return self.mode != "fixed"

    def pose(self, k: int) -> Vec:
        """The base's 4×4 world pose at frame k (the last frame's after the end)."""
        return self.poses[min(max(k, 0), self.n_frames - 1)]

    def input(self, k: int) -> BaseInput | None:
        """Frame k's base numbers for the synthesis (None for a fixed base)."""
        if self.mode == "fixed":
            return None
        b = copy.copy(self._template)
        if self.mode == "prescribed":
            b.twist, b.rate = self._twist[k], self._rate[k]
            return b
        b.prev = self.pose(k - 1)[:3, 3].copy()
        b.prev2 = self.pose(k - 2)[:3, 3].copy()
        if self.base_mode != "planned_pose":
            return b
        R1, R2 = self.pose(k - 1)[:3, :3], self.pose(k - 2)[:3, :3]
        phi1, delta1 = rotvecs_of(np.stack([self._R0.T @ R1, R1 @ R2.T]))
        b.rot_prev = R1.copy()
        b.delta_prev = delta1
        b.phi_prev = phi1
        b.phi_map = left_jacobian_inverse(phi1) @ self._R0.T
        return b

    def motion(self, k: int) -> tuple[Vec, Vec]:
        """The base's twist v_b and its rate a_b at frame k (world, (linear, angular)):
        prescribed, the task's; planned, backward differences of the poses known so far
        (frame k's is the last solved one until it is solved): ṗ = (p − p¹)/Δt,
        ω = log(R R¹ᵀ)/Δt, and their backward differences."""
        if self.mode == "fixed":
            return np.zeros(6), np.zeros(6)
        if self.mode == "prescribed":
            return self._twist[k], self._rate[k]
        dt = float(self.task.dt_s)
        H, H1, H2 = (self.pose(k - i) for i in range(3))
        p, p1, p2 = H[:3, 3], H1[:3, 3], H2[:3, 3]
        w = w1 = np.zeros(3)
        if self.base_mode == "planned_pose":  # else the orientation is held: exactly 0
            w, w1 = rotvecs_of(np.stack([H[:3, :3] @ H1[:3, :3].T,
                                         H1[:3, :3] @ H2[:3, :3].T])) / dt
        return (np.concatenate([(p - p1) / dt, w]),
                np.concatenate([(p - 2 * p1 + p2) / dt**2, (w - w1) / dt]))

    def record(self, k: int, base: Vec) -> None:
        """A planned base's solved pose at frame k (4×4, world; or its position [m] alone),
        held by the later frames until they are solved."""
        base = np.asarray(base, float)
        if base.shape == (4, 4):
            self.poses[k:] = base
        else:
            self.poses[k:, :3, 3] = base

    def positions(self) -> Vec:
        """(F, 3) the base's world positions [m]."""
        return self.poses[:, :3, 3].copy()

    def quaternions(self) -> Vec:
        """(F, 4) the base's world orientations (w, x, y, z)."""
        xyzw = rotations_of(self.poses[:, :3, :3]).as_quat()
        return np.ascontiguousarray(xyzw[:, [3, 0, 1, 2]])
