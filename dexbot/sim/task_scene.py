"""The task's object as a MuJoCo scene object (`dexbot.sim.scene.SceneObject`)."""

from __future__ import annotations

from scipy.spatial.transform import Rotation

from dexbot.sim.scene import HandPlacement, SceneObject
from dexbot.task.model import Task


def to_scene_object(task: Task, frame: int = 0, free: bool = True) -> SceneObject:
    """The object at its world pose of `frame`, with MuJoCo's geom size semantics (half sizes).

    The scene derives the inertia from a uniform density; a task that gives its own
    `inertia_kg_m2` keeps it only in the planner.
    """
    R, c = task.object_pose_world(frame)
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    kind, size = task.object.shape.mujoco_geom
    return SceneObject(
        name=task.object.name,
        shape=kind,
        size=size,
        mass_kg=task.object.mass_kg,
        friction=task.object.friction,
        pos=(float(c[0]), float(c[1]), float(c[2])),
        quat_wxyz=(float(w), float(x), float(y), float(z)),
        free=free,
    )


def scene_options(task: Task) -> HandPlacement:
    """`dexbot.sim.scene.build_scene` keyword arguments placing the hand at the task's base."""
    base = task.hand.base
    return {"hand_pos": tuple(base.position_m), "hand_quat": tuple(base.quat_wxyz)}
