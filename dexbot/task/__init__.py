"""Manipulation tasks: the typed task description, its YAML loader, object shapes, trajectories.

    from dexbot.task import load_task
    task = load_task("lift_box")           # configs/lift_box.yaml, or any path
    states = task.object_states(range(task.n_frames))   # world frame
"""

from dexbot.task.environment import ContactPhase, EnvironmentContact, ExternalWrench, Spring
from dexbot.task.loader import load_task, resolve_task_path, task_from_dict
from dexbot.task.model import (
    SINGLE_ROLE,
    HandSetup,
    ObjectJoint,
    ObjectSpec,
    PlannerSettings,
    Pose,
    Task,
)
from dexbot.task.motion import (
    AngleProfile,
    JointedTrajectory,
    Keyframe,
    ObjectStates,
    ObjectTrajectory,
)
from dexbot.task.shapes import SHAPE_KINDS, Box, Capsule, Cylinder, Ellipsoid, Shape, Sphere

__all__ = [
    "SHAPE_KINDS",
    "SINGLE_ROLE",
    "AngleProfile",
    "Box",
    "Capsule",
    "ContactPhase",
    "Cylinder",
    "Ellipsoid",
    "EnvironmentContact",
    "ExternalWrench",
    "HandSetup",
    "JointedTrajectory",
    "Keyframe",
    "ObjectJoint",
    "ObjectSpec",
    "ObjectStates",
    "ObjectTrajectory",
    "PlannerSettings",
    "Pose",
    "Shape",
    "Sphere",
    "Spring",
    "Task",
    "load_task",
    "resolve_task_path",
    "task_from_dict",
]
