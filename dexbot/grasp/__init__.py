"""Grasp authoring: joint angles that put the hand's links on an object, and the tasks made
from them (`dexbot grasp`, docs/scenarios.md).

    from dexbot.grasp import make_task, make_grasp
    task = make_task(spec_dict)          # a grasp spec mapping -> a task mapping
    result = make_grasp(spec_dict)       # ... with the solution and a report (result.summary())
    many = make_task_of_hands(task_spec_dict, path=spec_path)   # a task of several hands

    spec     the grasp spec format and its parser
    hands    a task spec of several hands -> each hand's grasp -> the whole task (wrists that
             follow a joint's child computed)
    author   spec -> IK -> checks (the planner's contact detection, MuJoCo's collisions) -> task
    ik       `solve_grasp`: tangent contacts on the object's surfaces by inverse kinematics
    writer   task YAML text in the bundled configs' layout
    pinch    a two-fingertip pinch of a box, found numerically (a test task's grasp)
"""

from dexbot.grasp.author import GraspResult, make_grasp, make_task, write_task
from dexbot.grasp.hands import TaskResult, make_task_of_hands, write_task_of_hands
from dexbot.grasp.ik import GraspError
from dexbot.grasp.spec import GraspSpec, parse_spec

__all__ = ["GraspError", "GraspResult", "GraspSpec", "TaskResult", "make_grasp", "make_task",
           "make_task_of_hands", "parse_spec", "write_task", "write_task_of_hands"]
