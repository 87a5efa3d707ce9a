"""Reading a hand URDF: MuJoCo compiles it (the reference model), the XML gives what MuJoCo drops.

MuJoCo turns the effort limit into `actuatorfrcrange` and drops the velocity limit, so joint
limits are read from the XML itself; the compiled model (with fixed links kept as bodies, so
fingertip frames survive) is what kinematics and collision geometry are checked against.

Public URDFs are taken as they are. Flaws MuJoCo refuses are repaired where that leaves the
kinematics unchanged, each with a warning that names the link (`CompiledUrdf.warnings`):

* principal moments that violate the triangle inequality I1 + I2 ≥ I3: MuJoCo's
  `balanceinertia` (the three moments replaced by their mean);
* a moving link with zero or no mass (or a zero inertia): the mass and inertia MuJoCo computes
  from the link's collision geometry at 1000 kg/m³, or 1 g with a 1 cm sphere's inertia when
  the link has no geometry either;
* visual geometry, including missing visual meshes: dropped (dexbot never uses it; absent
  visual meshes are listed in `CompiledUrdf.notes`, not warned about).

The repaired inertials are also what the casadi dynamics get (`CompiledUrdf.inertials`), so
MuJoCo and adam keep agreeing. What cannot be repaired (a missing collision mesh, a `package://`
URI, a malformed element) is an error that names the file, the link and what was expected;
MuJoCo's own compiler messages are translated, never passed on raw.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexbot.errors import HandDescriptionError

Vec = NDArray[np.float64]

MIN_MASS_KG = 1e-3
"""Mass given to a moving link that has none and no collision geometry to infer it from [kg]."""
_MIN_INERTIA_KG_M2 = 0.4 * MIN_MASS_KG * 0.01**2  # a 1 cm solid sphere of MIN_MASS_KG
_MJ_MINVAL = 1e-15  # MuJoCo's mjMINVAL: below it a moving body's mass or inertia is refused


@dataclass(frozen=True)
class UrdfJoint:
    """An actuated (revolute or prismatic) URDF joint and its declared limits."""

    name: str
    kind: str  # "revolute" | "prismatic"
    parent: str
    child: str
    lower: float  # [rad] or [m]
    upper: float
    effort: float  # [N·m] or [N]
    velocity: float  # [rad/s] or [m/s]


@dataclass(frozen=True)
class LinkInertial:
    """A link's <inertial> as written: mass [kg] and the inertia tensor about its centre of
    mass in the inertial frame [kg·m²] (None where the URDF gives none)."""

    mass_kg: float | None
    inertia_kg_m2: Vec | None


@dataclass(frozen=True)
class UrdfInfo:
    """What dexbot reads off a URDF's XML."""

    path: Path
    robot_name: str
    links: tuple[str, ...]
    joints: dict[str, UrdfJoint]  # actuated joints by name
    root_link: str
    parent_link: dict[str, str] = field(default_factory=dict)  # child link -> parent link
    moving_links: frozenset[str] = frozenset()  # children of a non-fixed joint (own a DOF)
    inertials: dict[str, LinkInertial] = field(default_factory=dict)  # links with <inertial>
    collision_meshes: dict[str, tuple[str, ...]] = field(default_factory=dict)  # as written
    visual_meshes: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def mesh_path(self, filename: str) -> Path:
        """Where a mesh `filename` of this URDF is: relative paths are relative to the URDF."""
        p = Path(filename).expanduser()
        return p if p.is_absolute() else self.path.parent / p


@dataclass(frozen=True)
class CompiledUrdf:
    """The URDF compiled by MuJoCo, with what was repaired.

    Attributes:
        model: the compiled model.
        warnings: one line per repair, naming the link and what was done.
        inertials: for each repaired link, the inertial MuJoCo uses: (mass [kg], centre of mass
            [m] and orientation (w, x, y, z) of the principal axes in the link frame, principal
            moments [kg·m²]), for the casadi dynamics to use as well.
        notes: what was dropped that changes nothing dexbot computes (absent visual meshes).
    """

    model: mujoco.MjModel
    warnings: tuple[str, ...]
    inertials: dict[str, tuple[float, Vec, Vec, Vec]]
    notes: tuple[str, ...] = ()


def _float(elem: ET.Element, attr: str, where: str, path: Path) -> float:
    text = elem.get(attr)
    if text is None:
        raise HandDescriptionError(f"{path}: {where} has no '{attr}' attribute")
    try:
        value = float(text)
    except ValueError:
        raise HandDescriptionError(f"{path}: {where} {attr}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise HandDescriptionError(f"{path}: {where} {attr}={text!r} is not finite")
    return value


def _inertial(elem: ET.Element | None, link: str, path: Path) -> LinkInertial | None:
    if elem is None:
        return None
    where = f"link {link!r} <inertial>"
    mass_elem = elem.find("mass")
    mass = None if mass_elem is None else _float(mass_elem, "value", f"{where} <mass>", path)
    inertia_elem = elem.find("inertia")
    inertia = None
    if inertia_elem is not None:
        v = {k: _float(inertia_elem, k, f"{where} <inertia>", path)
             for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]],
                            [v["ixy"], v["iyy"], v["iyz"]],
                            [v["ixz"], v["iyz"], v["izz"]]])
    return LinkInertial(mass, inertia)


def _meshes(link: ET.Element, tag: str) -> tuple[str, ...]:
    out = []
    for elem in link.findall(tag):
        mesh = elem.find("geometry/mesh")
        if mesh is not None:
            out.append(mesh.get("filename", ""))
    return tuple(out)


def parse_urdf_xml(path: Path) -> ET.Element:
    """The URDF's <robot> element; errors name the file."""
    if not path.is_file():
        raise HandDescriptionError(f"URDF not found: expected a file at {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise HandDescriptionError(f"{path} is not well-formed XML: {exc}") from None
    if root.tag != "robot":
        raise HandDescriptionError(f"{path}: expected a <robot> root element, found <{root.tag}>")
    return root


def read_urdf(path: Path) -> UrdfInfo:
    """Parse the URDF's links and actuated joints; errors name the file and the element."""
    path = Path(path)
    root = parse_urdf_xml(path)
    link_elems = root.findall("link")
    links = tuple(link.get("name", "") for link in link_elems)
    if not links:
        raise HandDescriptionError(f"{path}: expected at least one <link>, found none")
    parent_of: dict[str, str] = {}
    moving_joint_children: set[str] = set()
    joints: dict[str, UrdfJoint] = {}
    for elem in root.findall("joint"):
        name = elem.get("name", "")
        kind = elem.get("type", "")
        parent = elem.find("parent")
        child = elem.find("child")
        if parent is None or child is None:
            raise HandDescriptionError(f"{path}: joint {name!r} lacks <parent> or <child>")
        parent_of[child.get("link", "")] = parent.get("link", "")
        if kind != "fixed":
            moving_joint_children.add(child.get("link", ""))
        if kind not in ("revolute", "prismatic"):
            continue
        limit = elem.find("limit")
        where = f"joint {name!r} <limit>"
        if limit is None:
            raise HandDescriptionError(f"{path}: joint {name!r} is {kind} but has no <limit>")
        lower = _float(limit, "lower", where, path)
        upper = _float(limit, "upper", where, path)
        if lower > upper:
            raise HandDescriptionError(
                f"{path}: {where} has lower={lower} > upper={upper}; expected lower <= upper"
            )
        effort = _float(limit, "effort", where, path)
        velocity = _float(limit, "velocity", where, path)
        if effort <= 0 or velocity <= 0:
            raise HandDescriptionError(
                f"{path}: {where} expected positive effort and velocity, found "
                f"effort={effort}, velocity={velocity}"
            )
        joints[name] = UrdfJoint(
            name=name,
            kind=kind,
            parent=parent.get("link", ""),
            child=child.get("link", ""),
            lower=lower,
            upper=upper,
            effort=effort,
            velocity=velocity,
        )
    roots = [link for link in links if link not in parent_of]
    if len(roots) != 1:
        raise HandDescriptionError(f"{path}: expected exactly one root link, found {roots}")

    inertials = {}
    for elem in link_elems:
        name = elem.get("name", "")
        inertial = _inertial(elem.find("inertial"), name, path)
        if inertial is not None:
            inertials[name] = inertial
    return UrdfInfo(
        path=path,
        robot_name=root.get("name", ""),
        links=links,
        joints=joints,
        root_link=roots[0],
        parent_link=parent_of,
        moving_links=frozenset(moving_joint_children),
        inertials=inertials,
        collision_meshes={e.get("name", ""): _meshes(e, "collision") for e in link_elems
                          if _meshes(e, "collision")},
        visual_meshes={e.get("name", ""): _meshes(e, "visual") for e in link_elems
                       if _meshes(e, "visual")},
    )


def _check_collision_meshes(info: UrdfInfo) -> None:
    for link, files in info.collision_meshes.items():
        for name in files:
            if "://" in name:
                raise HandDescriptionError(
                    f"{info.path}: link {link!r}: collision mesh {name!r} is a URI; expected a "
                    "path relative to the URDF (package:// is not resolved)"
                )
            if not info.mesh_path(name).is_file():
                raise HandDescriptionError(
                    f"{info.path}: link {link!r}: collision mesh {name!r} not found; expected "
                    f"a file at {info.mesh_path(name)}"
                )


def _unbalanced(inertia: Vec) -> Vec | None:
    """The principal moments if they violate I1 + I2 ≥ I3 (as MuJoCo checks them), else None."""
    eig = np.sort(np.linalg.eigvalsh(inertia))
    return eig if eig[0] + eig[1] < eig[2] * (1 - 1e-9) - _MJ_MINVAL else None


def _fmt(v: Vec) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"


def missing_visuals(info: UrdfInfo) -> dict[str, list[str]]:
    """Visual meshes the URDF names but that are not there, by link (they are dropped with the
    rest of the visual geometry, which dexbot does not use)."""
    out = {}
    for link, files in info.visual_meshes.items():
        missing = [f for f in files if "://" in f or not info.mesh_path(f).is_file()]
        if missing:
            out[link] = missing
    return out


def urdf_spec(info: UrdfInfo, keep_fixed_links: bool = True
              ) -> tuple[mujoco.MjSpec, tuple[str, ...], set[str]]:
    """A fresh `MjSpec` of the URDF with the repairs of the module docstring applied; also the
    warnings and the names of the links whose inertial was repaired. Visuals are discarded
    (`missing_visuals` lists the visual meshes that are not there)."""
    _check_collision_meshes(info)
    warnings: list[str] = []
    try:
        spec = mujoco.MjSpec.from_file(str(info.path))
    except Exception as exc:  # MuJoCo raises ValueError with its parser's message
        raise HandDescriptionError(f"{info.path}: MuJoCo cannot read it: "
                                   f"{_mujoco_message(exc)}") from None
    spec.compiler.fusestatic = not keep_fixed_links
    spec.compiler.discardvisual = True
    repaired: set[str] = set()
    massless = []
    for link in info.links:
        inertial = info.inertials.get(link)
        if inertial is not None and inertial.inertia_kg_m2 is not None:
            eig = _unbalanced(inertial.inertia_kg_m2)
            if eig is not None:
                spec.compiler.balanceinertia = True
                repaired.add(link)
                warnings.append(
                    f"{info.path.name}: link {link!r}: principal moments {_fmt(eig)} kg·m² "
                    "violate I1 + I2 ≥ I3; replaced by their mean (MuJoCo's balanceinertia; "
                    "kinematics unchanged)")
        if link not in info.moving_links:
            continue
        mass = None if inertial is None else inertial.mass_kg
        tensor = None if inertial is None else inertial.inertia_kg_m2
        if mass is None or mass <= _MJ_MINVAL or tensor is None or (
                np.max(np.abs(tensor)) <= _MJ_MINVAL):
            massless.append((link, "no <inertial>" if inertial is None else
                             "no mass" if mass is None else
                             "zero mass" if mass <= _MJ_MINVAL else "zero inertia"))
    if massless:
        _infer_inertials(info, spec, massless, warnings)
        repaired.update(link for link, _ in massless)
    return spec, tuple(warnings), repaired


def _infer_inertials(info: UrdfInfo, spec: mujoco.MjSpec, links: list[tuple[str, str]],
                     warnings: list[str]) -> None:
    """Give each (link, flaw) the mass and inertia MuJoCo computes from its collision geometry
    (or the minimal ones when it has none), written explicitly into `spec`."""
    probe = mujoco.MjSpec.from_file(str(info.path))
    probe.compiler.fusestatic = False
    probe.compiler.discardvisual = True
    probe.compiler.balanceinertia = True
    probe.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE
    try:
        model = probe.compile()
    except Exception:
        model = None
    for link, flaw in links:
        body = spec.body(link)
        b = -1 if model is None else model.body(link).id
        if model is not None and model.body_mass[b] > _MJ_MINVAL:
            mass = float(model.body_mass[b])
            body.mass = mass
            body.fullinertia = [np.nan] * 6
            body.inertia = model.body_inertia[b].copy()
            body.ipos = model.body_ipos[b].copy()
            body.iquat = model.body_iquat[b].copy()
            how = (f"the mass and inertia of its collision geometry at 1000 kg/m³ are used "
                   f"({mass * 1e3:.3g} g)")
        else:
            body.mass = MIN_MASS_KG
            body.fullinertia = [np.nan] * 6
            body.inertia = [_MIN_INERTIA_KG_M2] * 3
            body.ipos = [0.0, 0.0, 0.0]
            body.iquat = [1.0, 0.0, 0.0, 0.0]
            how = (f"it has no collision geometry either: {MIN_MASS_KG * 1e3:g} g at the link "
                   "origin is used")
        warnings.append(f"{info.path.name}: link {link!r} moves but has {flaw}; {how} "
                        "(kinematics unchanged)")


_ELEMENT = re.compile(r"Element name '([^']*)'")


def _mujoco_message(exc: Exception) -> str:
    """MuJoCo's compiler message on one line, with the element it names as a link."""
    text = str(exc)
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    head = lines[0].removeprefix("Error:").strip() if lines else text
    m = _ELEMENT.search(text)
    return f"link {m.group(1)!r}: {head}" if m and m.group(1) else head


def compile_urdf(info: UrdfInfo, keep_fixed_links: bool = True) -> CompiledUrdf:
    """Compile the URDF with MuJoCo (repairs of the module docstring applied); fixed links stay
    bodies unless `keep_fixed_links` is False."""
    spec, warnings, repaired = urdf_spec(info, keep_fixed_links)
    try:
        model = spec.compile()
    except Exception as exc:
        raise HandDescriptionError(
            f"{info.path}: MuJoCo cannot compile it: {_mujoco_message(exc)}; expected a URDF "
            "MuJoCo accepts (see docs/hands.md, 'Bring your own hand')") from None
    inertials = {}
    names = {model.body(b).name for b in range(model.nbody)}
    for link in sorted(repaired & names):
        b = model.body(link).id
        inertials[link] = (float(model.body_mass[b]), model.body_ipos[b].copy(),
                           model.body_iquat[b].copy(), model.body_inertia[b].copy())
    missing = missing_visuals(info)
    notes = ((f"{info.path.name}: visual mesh(es) of link(s) {sorted(missing)} not found; "
              "visuals are dropped (dexbot does not use them)",) if missing else ())
    return CompiledUrdf(model, warnings, inertials, notes)
