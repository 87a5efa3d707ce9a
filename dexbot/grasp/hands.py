"""Tasks of several hands from one spec: `dexbot grasp TASK_SPEC.yaml -o TASK.yaml`.

A task spec is a task of several hands (docs/scenarios.md, "Several hands and objects") whose
`hands:` entries name each hand's grasp spec instead of its grasp:

    name, description          as in a task (the name defaults to the spec file's name)
    hands:                     a list, one entry per hand:
      - role: right            the hand's role in the task (as in a task)
        spec: FILE.yaml        that hand's grasp spec (a path relative to this file, or the spec
                               mapping itself): its object at the world pose the task gives it
        wrist:                 optional: {mode: prescribed, follow_joint: JOINT}: the arm moves
                               the base rigidly with the joint's child object (a hand turning a
                               lid turns with it)
    object + trajectory, or objects (+ joints), environment, external_wrenches, planner:
                               as in the task, copied unchanged

Each hand's grasp and base pose are solved by `make_grasp` on its spec (the same IK and checks
as a single-hand task); the spec's object must be where the task's object of that name is at
t = 0 (within `OBJECT_AGREEMENT_M`), which is checked. A `follow_joint` wrist gets a prescribed
keyframe at t = 0, at every time of the joint's `angle_keyframes` and of the parent's
trajectory keyframes:

    H_base(t) = H_child(t) · H_child(0)⁻¹ · H_base(0)

with H_child the child object's world pose (the parent's pose composed with the joint's rotation
θ(t) about its axis, as the task loader computes it) and H_base(0) the grasp's base pose: for a
parent at rest, the base turned by θ(t) about the joint's world axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dexbot.errors import TaskError
from dexbot.grasp.author import (
    PLANNER_NOTES,
    GraspResult,
    hand_relative_to,
    made_by_header,
    make_grasp,
    write_atomically,
)
from dexbot.grasp.spec import parse_spec
from dexbot.grasp.writer import Commented, Computed, plain, task_text
from dexbot.robot.datafile import read_yaml
from dexbot.task import Task, task_from_dict
from dexbot.task.loader import Reader

_TOP = {"name", "description", "hands", "object", "objects", "trajectory", "joints",
        "environment", "external_wrenches", "planner"}
_ENTRY = {"role", "spec", "wrist"}
_WRIST = {"mode", "follow_joint"}
OBJECT_AGREEMENT_M = 1e-5
"""How far a hand spec's solved object may be from the task's object of that name [m]."""


def is_task_spec(raw: Any) -> bool:
    """A spec of several hands (a `hands:` list) rather than of one."""
    return isinstance(raw, dict) and "hands" in raw


@dataclass
class TaskResult:
    """What `make_task_of_hands` made: the task mapping and YAML, and each hand's grasp."""

    name: str
    task: dict
    wrapped: dict
    hands: dict[str, GraspResult]
    source: str

    def summary(self) -> str:
        lines = [f"task {self.name}: {len(self.hands)} hands {list(self.hands)}"]
        for role, result in self.hands.items():
            lines += [f"[{role}] {ln}" for ln in result.summary().splitlines()]
        return "\n".join(lines)

    @property
    def text(self) -> str:
        return task_text(self.wrapped)


def _quat_wxyz(R: np.ndarray) -> list[float]:
    q = Rotation.from_matrix(R).as_quat()
    x, y, z, w = q if q[3] >= 0 else -q  # w ≥ 0: one of the two quaternions of R
    return [float(w), float(x), float(y), float(z)]


def _object_world(task: Task, name: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (n, 3, 3) and positions (n, 3) of an object at times [s]."""
    obj = task.object_spec(name)
    base = task.object_frame
    if obj.trajectory is None:
        R, c = task.object_pose_world(0, name)
        return np.repeat(R[None], len(times), 0), np.repeat(c[None], len(times), 0)
    s = obj.trajectory.states(np.asarray(times, float))
    s = s.transformed(base.rotation, np.asarray(base.position_m))
    return np.asarray(s.rotation), np.asarray(s.position_m)


def _joint_times(r: Reader, joints: Any, objects: Any, joint: str, where: str
                 ) -> tuple[dict, list[float]]:
    """The joint's mapping and the wrist's keyframe times: 0, the joint's angle keyframes and
    the parent object's trajectory keyframes [s]."""
    entries = joints if isinstance(joints, list) else []
    names = [j.get("name") for j in entries if isinstance(j, dict)]
    found = next((j for j in entries if isinstance(j, dict) and j.get("name") == joint), None)
    if found is None:
        raise r.fail(where, f"expected the name of one of the spec's joints {names}, found "
                            f"{joint!r}")
    times = {0.0}
    kfs = found.get("angle_keyframes") or []
    for i, k in enumerate(kfs if isinstance(kfs, list) else []):
        if isinstance(k, dict) and "time_s" in k:
            times.add(r.time(k["time_s"], f"joints.{joint}.angle_keyframes[{i}].time_s"))
    listed = objects if isinstance(objects, list) else []
    parent = next((o for o in listed if isinstance(o, dict)
                   and o.get("name") == found.get("parent")), {})
    traj = parent.get("trajectory")
    kfs = traj.get("keyframes") if isinstance(traj, dict) else None
    for i, k in enumerate(kfs if isinstance(kfs, list) else []):
        if isinstance(k, dict) and "time_s" in k:
            times.add(r.time(k["time_s"], f"objects.{parent.get('name')}.trajectory."
                                          f"keyframes[{i}].time_s"))
    return found, sorted(times)


def _follow(task: Task, joint: dict, times: list[float], R_b: np.ndarray, t_b: np.ndarray
            ) -> list[dict]:
    """The wrist keyframes that carry the base with the joint's child (module docstring)."""
    Rc, xc = _object_world(task, str(joint["child"]), np.asarray(times))
    out = []
    for t, R, x in zip(times, Rc, xc, strict=True):
        R_rel = R @ Rc[0].T
        pos = R_rel @ (t_b - xc[0]) + x
        out.append({"time_s": Computed(t, 6), "position_m": Computed(pos, 7),
                    "orientation": {"quat_wxyz": Computed(_quat_wxyz(R_rel @ R_b), 9)}})
    return out


def make_task_of_hands(raw: Any, source: str = "<task spec>", path: Path | None = None
                       ) -> TaskResult:
    """The complete task of a spec of several hands (module docstring); `source` names it in
    errors and `path` (the spec file) anchors the hands' spec paths."""
    r = Reader(source)
    top = r.mapping(raw, "top level", _TOP, {"hands"})
    base_dir = Path(path).parent if path is not None else Path.cwd()
    entries = top["hands"]
    if not isinstance(entries, list) or not entries:
        raise r.fail("hands", f"expected a list of {{role, spec}}, found {entries!r}")
    name = r.string(r.text(top.get("name", Path(path).stem if path else "task"), "name"),
                    "name")
    results: dict[str, GraspResult] = {}
    hands_out: list[dict] = []
    follows: list[tuple[int, dict, list[float]]] = []
    for i, e in enumerate(entries):
        where = f"hands[{i}]"
        m = r.mapping(e, where, _ENTRY, {"role", "spec"})
        role = r.string(m["role"], f"{where}.role")
        if role in results:
            raise r.fail(f"{where}.role", f"expected a unique role, found {role!r} twice")
        spec_raw, spec_src, spec_path = m["spec"], f"{source} ({where}.spec)", None
        if isinstance(spec_raw, str):
            spec_path = base_dir / spec_raw
            if not spec_path.is_file():
                raise r.fail(f"{where}.spec", f"expected a grasp spec file, found no "
                                              f"{spec_path}")
            spec_src = str(spec_path)
            spec_raw = read_yaml(spec_path, TaskError, "grasp spec (docs/scenarios.md)")
        elif not isinstance(spec_raw, dict):
            raise r.fail(f"{where}.spec", f"expected a file name or a grasp spec mapping, "
                                          f"found {spec_raw!r}")
        else:
            spec_path = base_dir / f"{name}_{role}.yaml"
        spec = parse_spec(spec_raw, spec_src, spec_path)
        result = make_grasp(spec)
        results[role] = result
        hand = {"role": role, **result.wrapped["hand"]}
        if "wrist" in m:
            w = r.mapping(m["wrist"], f"{where}.wrist", _WRIST, {"follow_joint"})
            if "wrist" in hand:
                raise r.fail(f"{where}.wrist", f"expected one wrist: {spec_src} has its own")
            mode = w.get("mode", "prescribed")
            if mode != "prescribed":
                raise r.fail(f"{where}.wrist.mode", f"follow_joint makes a prescribed wrist; "
                                                    f"found mode {mode!r}")
            joint, times = _joint_times(r, top.get("joints"), top.get("objects"),
                                        w["follow_joint"],
                                        f"{where}.wrist.follow_joint")
            hand["wrist"] = Commented({"mode": "prescribed", "keyframes": []},
                                      f"follows joint {joint['name']}'s child "
                                      f"{joint.get('child')}")
            follows.append((len(hands_out), joint, times))
        hands_out.append({**hand, "grasp": result.wrapped["grasp"]})
    task: dict[str, Any] = {"name": name}
    if "description" in top:
        task["description"] = r.text(top["description"], "description")
    task["hands"] = hands_out
    for k in ("object", "trajectory", "objects", "joints", "environment", "external_wrenches"):
        if k in top:
            task[k] = top[k]
    if isinstance(top.get("planner"), dict):
        task["planner"] = {k: Commented(v, PLANNER_NOTES[k].format(v=v)) if k in PLANNER_NOTES
                           else v for k, v in top["planner"].items()}
    elif "planner" in top:
        task["planner"] = top["planner"]
    anchor = base_dir / f"{name}.yaml"
    first = plain(task)
    for idx, _, _ in follows:  # the task without the wrists it is to compute
        first["hands"][idx].pop("wrist")
    loaded = task_from_dict(first, source, anchor)
    for idx, joint, times in follows:
        h = loaded.hand_setup(hands_out[idx]["role"]).base
        kfs = _follow(loaded, joint, times, np.asarray(h.rotation), np.asarray(h.position_m))
        hands_out[idx]["wrist"].value["keyframes"] = kfs
    loaded = task_from_dict(plain(task), source, anchor)
    _check_objects(r, loaded, results)
    return TaskResult(name, plain(task), task, results, source)


def _check_objects(r: Reader, task: Task, results: dict[str, GraspResult]) -> None:
    """Each hand's spec must hold its object where the task has it at t = 0."""
    for i, (role, result) in enumerate(results.items()):
        mine = task_from_dict(result.task, result.spec.source)
        obj = mine.object.name
        if obj not in task.object_names:
            raise r.fail(f"hands[{i}].spec", f"{role}'s grasp holds object {obj!r}; expected "
                                             f"one of the task's objects {list(task.object_names)}")
        _, c_mine = mine.object_pose_world(0)
        _, c_task = task.object_pose_world(0, obj)
        d = float(np.linalg.norm(c_mine - c_task))
        if d > OBJECT_AGREEMENT_M:
            raise r.fail(f"hands[{i}].spec", f"{role}'s grasp puts {obj} at "
                         f"{np.round(c_mine, 6).tolist()} m, the task at "
                         f"{np.round(c_task, 6).tolist()} m ({d * 1e3:.3f} mm apart); expected "
                         "the spec's place/position at the task's object pose")


def write_task_of_hands(result: TaskResult, out: Path, spec_path: Path | None = None) -> Path:
    """Write the task YAML atomically (a temporary file renamed over `out`); hands given as
    folders are written relative to `out`'s folder."""
    wrapped = dict(result.wrapped)
    wrapped["hands"] = [hand_relative_to(h, out) for h in wrapped["hands"]]
    header = made_by_header(spec_path, "each hand's grasp by IK", "the specs")
    return write_atomically(task_text(wrapped, header), out)


__all__ = ["TaskResult", "is_task_spec", "make_task_of_hands", "write_task_of_hands"]
