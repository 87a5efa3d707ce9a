"""Grasp specs: what `dexbot grasp` reads (docs/scenarios.md, "Write your own task").

A spec is a task file without the grasp's joint angles, plus what the grasp is made of:

    name, description               as in a task (the name defaults to the spec file's name)
    hand:     name, base_orientation, and base_position_m or
              place: {object_face | object_point_m, world_point_m}   (base placed so that this
                     object point, at the grasp, is at this world point: a box on a table),
              optional wrist: as in a task, its keyframes also relative to the base's pose at
                     the grasp ({time_s, offset_m (world axes), rotation (base axes)})
    object:   as in a task; free_position: true lets the grasp move the object to where the
              hand holds it (position_m is then a guess)
    grasp:    nominal_joint_angles_rad (a pose to stay near; joints not named: 0),
              target_weight, and contacts: a list of {link, face, target_m, exact, hand_point_m,
              surface, clearance_m} (only link is required), or `auto` with fingertips: N
    trajectory, environment, external_wrenches, planner: as in a task, where keyframes may be
              relative to the grasp ({time_s, offset_m, rotation, pivot_m}) and an environment
              contact may name object_face (its corners) instead of points_m.

`parse_spec` checks the grasp-specific keys; the task keys are checked by the task loader on the
task the spec becomes, with errors that name the spec file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import TaskError
from dexbot.task.loader import Reader, resolve_task_hand

Vec = NDArray[np.float64]

_TOP = {"name", "description", "hand", "object", "grasp", "trajectory", "environment",
        "external_wrenches", "planner"}
_HAND = {"name", "base_position_m", "base_orientation", "place", "wrist"}
_PLACE = {"object_point_m", "object_face", "world_point_m"}
_GRASP = {"nominal_joint_angles_rad", "contacts", "fingertips", "target_weight"}
_CONTACT = {"link", "face", "target_m", "exact", "hand_point_m", "surface", "clearance_m"}
_AXES = {"x": 0, "y": 1, "z": 2}
BOX_FACES = ("+x", "-x", "+y", "-y", "+z", "-z")
CYLINDER_FACES = ("rim", "+z", "-z")


@dataclass(frozen=True)
class ContactRequest:
    """One requested contact (spec `grasp.contacts[i]`)."""

    link: str
    face: str | None = None
    target_m: Vec | None = None
    exact: tuple[int, ...] = ()
    hand_point_m: Vec | None = None
    surface: str | None = None
    clearance_m: float = 0.0
    where: str = ""


@dataclass(frozen=True)
class Placement:
    """The hand base's position from the grasp: `object_point_m` (object frame), or the centre
    of `object_face`, lands at `world_point_m`."""

    world_point_m: Vec
    object_point_m: Vec | None = None
    object_face: str | None = None


@dataclass(frozen=True)
class GraspSpec:
    """A parsed grasp spec (module docstring); `raw` keeps the sections passed to the task."""

    name: str
    description: str
    source: str
    base_dir: Path | None
    hand_name: str
    hand_ref: str
    place: Placement | None
    free_position: bool
    nominal: dict[str, float]
    target_weight: float
    contacts: tuple[ContactRequest, ...] | None  # None: automatic
    fingertips: int | None
    raw: dict


def _axes(r: Reader, raw: Any, where: str) -> tuple[int, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise r.fail(where, f"expected a list of axes (x, y, z), found {raw!r}")
    out = []
    for i, a in enumerate(raw):
        if a in _AXES:
            out.append(_AXES[a])
        elif isinstance(a, int) and not isinstance(a, bool) and 0 <= a <= 2:
            out.append(a)
        else:
            raise r.fail(f"{where}[{i}]", f"expected x, y or z, found {a!r}")
    return tuple(out)


def _contact(r: Reader, raw: Any, where: str) -> ContactRequest:
    m = r.mapping(raw, where, _CONTACT, {"link"})
    face = m.get("face")
    if face is not None:
        face = r.string(face, f"{where}.face")
    return ContactRequest(
        link=r.string(m["link"], f"{where}.link"),
        face=face,
        target_m=r.position(m["target_m"], f"{where}.target_m") if "target_m" in m else None,
        exact=_axes(r, m.get("exact"), f"{where}.exact"),
        hand_point_m=(r.position(m["hand_point_m"], f"{where}.hand_point_m")
                      if "hand_point_m" in m else None),
        surface=r.string(m["surface"], f"{where}.surface") if "surface" in m else None,
        clearance_m=r.number(m.get("clearance_m", 0.0), f"{where}.clearance_m", nonneg=True,
                             most=0.05, unit="m"),
        where=where,
    )


def parse_spec(raw: Any, source: str = "<grasp spec>", path: Path | None = None) -> GraspSpec:
    """Check a grasp spec's own keys (module docstring); `path` (the spec file) names it and
    anchors a relative hand path."""
    r = Reader(source)
    if isinstance(raw, dict) and "hands" in raw:
        raise r.fail("hands", "this is a task spec of several hands (`dexbot grasp` writes its "
                              "task, dexbot.grasp.hands); expected a one-hand grasp spec here")
    top = r.mapping(raw, "top level", _TOP, {"hand", "object", "grasp"})
    hand = r.mapping(top["hand"], "hand", _HAND, {"name"})
    hand_name = r.string(hand["name"], "hand.name")
    base_dir = None if path is None else Path(path).parent
    place = None
    if "place" in hand:
        if "base_position_m" in hand:
            raise r.fail("hand", "expected base_position_m or place, not both")
        pm = r.mapping(hand["place"], "hand.place", _PLACE, {"world_point_m"})
        if ("object_point_m" in pm) == ("object_face" in pm):
            raise r.fail("hand.place", "expected exactly one of object_point_m, object_face")
        place = Placement(
            world_point_m=r.position(pm["world_point_m"], "hand.place.world_point_m"),
            object_point_m=(r.position(pm["object_point_m"], "hand.place.object_point_m")
                            if "object_point_m" in pm else None),
            object_face=(r.string(pm["object_face"], "hand.place.object_face")
                         if "object_face" in pm else None),
        )
    obj = top["object"]
    if not isinstance(obj, dict):
        raise r.fail("object", f"expected a mapping, found {obj!r}")
    free = obj.get("free_position", False)
    if not isinstance(free, bool):
        raise r.fail("object.free_position", f"expected true or false, found {free!r}")
    if obj.get("frame") == "world" and place is not None:
        raise r.fail("hand.place", "a world-frame object needs the hand's base_position_m "
                                   "(place derives the base from the object)")
    grasp = r.mapping(top["grasp"], "grasp", _GRASP, {"contacts"})
    nominal_raw = grasp.get("nominal_joint_angles_rad") or {}
    if not isinstance(nominal_raw, dict):
        raise r.fail("grasp.nominal_joint_angles_rad",
                     f"expected a mapping joint -> angle [rad], found {nominal_raw!r}")
    nominal = {str(k): r.number(v, f"grasp.nominal_joint_angles_rad.{k}", most=2 * np.pi,
                                unit="rad") for k, v in nominal_raw.items()}
    contacts_raw = grasp["contacts"]
    fingertips = None
    if contacts_raw == "auto":
        contacts = None
        if "fingertips" in grasp:
            fingertips = int(r.number(grasp["fingertips"], "grasp.fingertips", integer=True,
                                      positive=True, most=20))
    else:
        if not isinstance(contacts_raw, list) or not contacts_raw:
            raise r.fail("grasp.contacts", f"expected a list of contacts or auto, found "
                                           f"{contacts_raw!r}")
        if "fingertips" in grasp:
            raise r.fail("grasp.fingertips", "applies to contacts: auto only")
        contacts = tuple(_contact(r, c, f"grasp.contacts[{i}]")
                         for i, c in enumerate(contacts_raw))
    name = top.get("name", Path(path).stem if path is not None else "grasp")
    description = top.get("description", "")
    return GraspSpec(
        name=r.string(r.text(name, "name"), "name"),
        description=r.text(description, "description"),
        source=source,
        base_dir=base_dir,
        hand_name=hand_name,
        hand_ref=resolve_task_hand(hand_name, base_dir),
        place=place,
        free_position=free,
        nominal=nominal,
        target_weight=r.number(grasp.get("target_weight", 1e-2), "grasp.target_weight",
                               positive=True, most=1e3),
        contacts=contacts,
        fingertips=fingertips,
        raw=top,
    )


def spec_error(spec: GraspSpec, where: str, message: str) -> TaskError:
    """An error about the spec, naming its file and the key."""
    return TaskError(f"{spec.source}: {where}: {message}")
