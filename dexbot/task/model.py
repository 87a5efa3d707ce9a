"""The typed task description: hand, grasp, object, trajectory, environment, planner settings.

Frames: the hand's base frame (the URDF's root link) has pose `hand.base` in the world;
the world has gravity along -z (`dexbot.robot.GRAVITY_M_S2`). The object's initial pose and its
keyframes are held in the hand-base frame (a task file may give them in the world frame,
`frame: world`; the loader converts them); environment normals and external wrenches are in the
world frame. `Task.object_states(frames)` gives the object trajectory in the world frame, which
is what the force planner uses.

Frame k is at time k / frame_rate_hz [s]; the task has frames 0 .. n_frames - 1, the last one at
the last keyframe (of the object or the wrist, whichever is later).

A moving wrist (`hand.wrist`, `Wrist`): an arm carries the hand base. "prescribed": the base
follows world-frame keyframes (`Task.base_states`, interpolated as the object's: cubic splines
and scipy's rotation spline). "hand_base" then means the base's pose at t = 0 (`hand.base`, the
grasp's frame), a fixed frame: the object's keyframes do not follow the wrist by themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dexbot.errors import TaskError
from dexbot.task.environment import EnvironmentContact, ExternalWrench, Spring
from dexbot.task.motion import Keyframe, ObjectStates, ObjectTrajectory
from dexbot.task.shapes import Shape

if TYPE_CHECKING:
    from dexbot.robot import Hand

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class Pose:
    """A rigid pose: position [m] and unit quaternion (w, x, y, z)."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    @property
    def rotation(self) -> Vec:
        """3×3 rotation matrix."""
        w, x, y, z = self.quat_wxyz
        return Rotation.from_quat([x, y, z, w]).as_matrix()

    @property
    def matrix(self) -> Vec:
        """4×4 homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position_m
        return T

    def compose(self, other: Pose) -> Pose:
        """self ∘ other (other expressed in self's frame)."""
        R = self.rotation
        p = R @ np.asarray(other.position_m) + np.asarray(self.position_m)
        w, x, y, z = self.quat_wxyz
        ow, ox, oy, oz = other.quat_wxyz
        q = (Rotation.from_quat([x, y, z, w]) * Rotation.from_quat([ox, oy, oz, ow])).as_quat()
        quat = (float(q[3]), float(q[0]), float(q[1]), float(q[2]))
        return Pose((float(p[0]), float(p[1]), float(p[2])), quat)


WRIST_MODES = ("prescribed", "planned")


@dataclass(frozen=True)
class Wrist:
    """How the hand base moves (the arm's degrees of freedom, Liu 2009 §1, §6).

    Attributes:
        mode: "prescribed" (the base follows `trajectory`, the arm's own controller drives it)
            or "planned" (the base pose is a variable of the synthesis, within the bounds below).
        trajectory: prescribed: the base's world pose over time (its keyframes in the world
            frame, the first at t = 0 equal to `HandSetup.base`).
        position_lower_m, position_upper_m: planned: the base's position offsets from its pose
            at t = 0, world axes [m].
        max_speed_m_s: planned: bound on each component of the base's velocity [m/s].
        max_acceleration_m_s2: planned: bound on each component of its acceleration [m/s²].
        weight: planned: w_b of the objective's base-motion term w_b Σ(Δp/1 cm)² per frame.
    """

    mode: str
    trajectory: ObjectTrajectory | None = None
    position_lower_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_upper_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_speed_m_s: float = 0.0
    max_acceleration_m_s2: float = 0.0
    weight: float = 0.0

    @property
    def end_s(self) -> float:
        """The last keyframe's time (0 for a planned wrist) [s]."""
        return self.trajectory.end_s if self.trajectory is not None else 0.0


@dataclass(frozen=True)
class HandSetup:
    """Which hand (a folder name under hardware/ or a path), its base pose in the world at
    t = 0, and how the base moves (None: fixed)."""

    name: str
    base: Pose = field(default_factory=Pose)
    wrist: Wrist | None = None


@dataclass(frozen=True)
class ObjectSpec:
    """The manipulated object.

    Attributes:
        name: label (also the MuJoCo body name of the scene object).
        shape: geometry in the object frame (origin = centre of mass).
        mass_kg: mass [kg].
        inertia_kg_m2: 3×3 inertia about the centre of mass, object frame [kg·m²]; the uniform
            solid's unless the task gives one.
        friction: Coulomb friction coefficient between the hand and the object.
        pose: pose in the hand-base frame at t = 0.
        spring: the linear-spring model of a deformable object, or None for a rigid one.
    """

    name: str
    shape: Shape
    mass_kg: float
    inertia_kg_m2: Vec
    friction: float
    pose: Pose
    spring: Spring | None = None


@dataclass(frozen=True)
class PlannerSettings:
    """Planner parameters.

    Attributes:
        frame_rate_hz: frames per second of the plan [Hz].
        window: n, frames per force-planning window (Liu 2009 uses 6; 5 to 10 all work).
        contact_tolerance_m: a hand surface within this distance of the object is in contact;
            a penetration deeper than this is an error [m].
        grip_force_limit_N: largest normal force of one hand contact [N]; None = the hand's
            `servo_map.grip_force_limit_N`.
        max_added_contacts: most contacts §4.3 may add in one window before giving up.
        joint_torque_limits: also bound the planned forces by the joint torque caps,
            linearised at the current pose (|G(q) + Σ J_iᵀ f_i| ≤ τ̄, `dexbot.planner.forces`),
            so that the grip a contact can give follows from the servos, not one number.
        friction_margin: fraction of the object's μ used for the hand contacts' planned
            friction pyramids (0 < margin ≤ 1): the force planner and the stick/slide decision
            of the synthesis use μ·margin, so a planned force lies inside the full-μ cone and
            Coulomb friction holds it when the hand realises only part of the planned grip.
            1 (default) is the paper's formulation.
        min_normal_force_N: lower bound on the normal force of every active hand contact at
            every frame of the force window [N] (a standard grasp-force margin: no contact
            carries less than the servos resolve). 0 (default) is the paper's formulation.
        motion_weight: w_q ≥ 0 of a joint-motion term added to Eq. 8's objective,
            Σ((u − ū)/τ̄)² + w_q Σ(q − q^{k-1})²/(1 rad)² (`dexbot.planner.synthesis`): the hand
            still reshapes towards the equilibrium torques, but no faster than the torque saving
            is worth; servos of low position stiffness realise the planned torques only while
            they track the planned angles. 0 (default) is the paper's formulation; ignored by the
            minimal-motion ablation (w_u = 0, w_q = 1).
    """

    frame_rate_hz: float = 30.0
    window: int = 6
    contact_tolerance_m: float = 1e-3
    grip_force_limit_N: float | None = None
    max_added_contacts: int = 8
    joint_torque_limits: bool = False
    friction_margin: float = 1.0
    min_normal_force_N: float = 0.0
    motion_weight: float = 0.0


@dataclass(frozen=True)
class Task:
    """A manipulation task (see the module docstring for frames and units)."""

    name: str
    hand: HandSetup
    grasp_rad: dict[str, float]
    object: ObjectSpec
    trajectory: ObjectTrajectory
    environment: tuple[EnvironmentContact, ...] = ()
    external_wrenches: tuple[ExternalWrench, ...] = ()
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    path: Path | None = None
    description: str = ""

    # -- time -------------------------------------------------------------------------------
    @property
    def dt_s(self) -> float:
        """Frame period [s]."""
        return 1.0 / self.planner.frame_rate_hz

    @property
    def n_frames(self) -> int:
        """Number of frames, 0 .. last keyframe."""
        end = self.trajectory.end_s
        if self.hand.wrist is not None:
            end = max(end, self.hand.wrist.end_s)
        span = end - self.trajectory.start_s
        return math.floor(span * self.planner.frame_rate_hz + 1e-9) + 1

    def frame_time_s(self, k: int | Vec) -> Vec:
        """Time of frame(s) k [s]."""
        return self.trajectory.start_s + np.asarray(k, dtype=float) * self.dt_s

    # -- object -----------------------------------------------------------------------------
    def object_states(self, frames: Vec | list[int] | range) -> ObjectStates:
        """The object's world-frame states at `frames` (frames past the end: held at rest)."""
        base = self.hand.base
        states = self.trajectory.states(self.frame_time_s(np.asarray(list(frames))))
        return states.transformed(base.rotation, np.asarray(base.position_m))

    def object_pose_world(self, k: int = 0) -> tuple[Vec, Vec]:
        """(R, c): world rotation and centre-of-mass position [m] of the object at frame k."""
        s = self.object_states([k])
        return s.rotation[0], s.position_m[0]

    # -- hand -------------------------------------------------------------------------------
    def grasp_vector(self, joint_names: list[str]) -> Vec:
        """The grasp joint angles [rad] in the order of `joint_names`."""
        missing = [j for j in joint_names if j not in self.grasp_rad]
        if missing:
            raise TaskError(f"{self._where()}grasp lacks joint(s) {missing}")
        return np.array([self.grasp_rad[j] for j in joint_names], dtype=float)

    def check_hand(self, hand: Hand) -> None:
        """Check the grasp against the hand: the same joints, within the effective limits."""
        names = list(hand.joint_names)
        unknown = sorted(set(self.grasp_rad) - set(names))
        missing = [j for j in names if j not in self.grasp_rad]
        if unknown or missing:
            raise TaskError(
                f"{self._where()}grasp.joint_angles_rad: expected exactly the joints of "
                f"{hand.name} {names}; unknown {unknown}, missing {missing}"
            )
        q = self.grasp_vector(names)
        lo, hi = hand.limits.lower_rad, hand.limits.upper_rad
        bad = [
            f"{n}={v:.4f} not in [{a:.3f}, {b:.3f}]"
            for n, v, a, b in zip(names, q, lo, hi, strict=True)
            if not a - 1e-9 <= v <= b + 1e-9
        ]
        if bad:
            raise TaskError(f"{self._where()}grasp outside the joint limits [rad]: {bad}")

    @property
    def moving_base(self) -> bool:
        """The hand base moves (a prescribed or planned wrist)."""
        return self.hand.wrist is not None

    def base_states(self, frames: Vec | list[int] | range) -> ObjectStates:
        """The hand base's world-frame states at `frames` (its pose, twist and its rate; the
        base's origin is the URDF root's). A fixed base, or a planned wrist before planning, is
        at rest at `hand.base`."""
        times = self.frame_time_s(np.asarray(list(frames)))
        wrist = self.hand.wrist
        if wrist is not None and wrist.trajectory is not None:
            return wrist.trajectory.states(times)
        base = self.hand.base
        still = ObjectTrajectory([Keyframe(0.0, base.position_m, base.quat_wxyz)])
        return still.states(times)

    def base_matrix(self, k: int = 0) -> Vec:
        """4×4 world pose of the hand base at frame k: the H_base of `HandKinematics`."""
        wrist = self.hand.wrist
        if wrist is None or wrist.trajectory is None:
            return self.hand.base.matrix
        s = self.base_states([k])
        T = np.eye(4)
        T[:3, :3] = s.rotation[0]
        T[:3, 3] = s.position_m[0]
        return T

    def _where(self) -> str:
        return f"{self.path}: " if self.path else f"task {self.name!r}: "
