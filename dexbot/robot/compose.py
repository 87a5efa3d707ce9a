"""A hand description composed of several URDFs, by reference: a servo map's `attach:` puts
another URDF's tree (e.g. the LEAP Hand) under a link of its own URDF (e.g. two Dynamixel wrist
joints) with a fixed joint, so that a hand on a wrist is one longer chain without copying the
other description.

    urdf: wrist.urdf
    attach:
      - {urdf: ../leap_hand/leap_hand.urdf, parent_link: wrist_flange,
         xyz_m: [0, 0, 0.03], rpy_rad: [0, 0, 0]}

The composed URDF is generated on load, from the files as they are, into dexbot's cache
(`$DEXBOT_CACHE_DIR/urdf`, `$XDG_CACHE_HOME/dexbot/urdf` or `~/.cache/dexbot/urdf`), named by
the SHA-256 of its text and written atomically; mesh file names are made absolute (relative to
the URDF that names them). Link or joint names that occur in two of the files are an error.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from dexbot.errors import HandDescriptionError
from dexbot.robot.urdf import parse_urdf_xml


@dataclass(frozen=True)
class Attachment:
    """One URDF attached under a link (servo map `attach[i]`).

    Attributes:
        urdf: the attached URDF, relative to the servo map's folder (or absolute).
        parent_link: the link of the composed tree it hangs from.
        xyz_m, rpy_rad: the fixed joint's origin (URDF convention) [m], [rad].
    """

    urdf: str
    parent_link: str
    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)


def cache_dir() -> Path:
    """Where composed URDFs are written (module docstring)."""
    env = os.environ.get("DEXBOT_CACHE_DIR")
    if env:
        return Path(env) / "urdf"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "dexbot" / "urdf"


def _parse(path: Path) -> ET.Element:
    root = parse_urdf_xml(path)
    for mesh in root.iter("mesh"):  # absolute, since the composed file lives elsewhere
        name = mesh.get("filename", "")
        if name and "://" not in name and not Path(name).is_absolute():
            mesh.set("filename", str((path.parent / name).resolve()))
    return root


def _root_link(root: ET.Element, path: Path) -> str:
    children = {c.get("link") for j in root.findall("joint") for c in j.findall("child")}
    roots = [ln.get("name", "") for ln in root.findall("link") if ln.get("name") not in children]
    if len(roots) != 1:
        raise HandDescriptionError(f"{path}: expected one root link to attach, found {roots}")
    return roots[0]


def compose_urdf(base: Path, attachments: list[tuple[Path, Attachment]]) -> Path:
    """The composed URDF of `base` with each (path, attachment), written to the cache."""
    base = Path(base)
    root = _parse(base)
    links = {ln.get("name", "") for ln in root.findall("link")}
    joints = {j.get("name", "") for j in root.findall("joint")}
    sources = [str(base.resolve())]
    for path, att in attachments:
        other = _parse(path)
        if att.parent_link not in links:
            raise HandDescriptionError(f"attach {path.name}: parent_link {att.parent_link!r} is "
                                       f"not a link of the composed tree; links: {sorted(links)}")
        child = _root_link(other, path)
        new_links = {ln.get("name", "") for ln in other.findall("link")}
        name = f"{att.parent_link}_to_{child}"
        new_joints = {j.get("name", "") for j in other.findall("joint")} | {name}
        clash = sorted((links & new_links) | (joints & new_joints))
        if clash:
            raise HandDescriptionError(f"attach {path}: names {clash} already used in the "
                                       "composed tree; expected distinct link and joint names")
        joint = ET.SubElement(root, "joint", name=name, type="fixed")
        ET.SubElement(joint, "parent", link=att.parent_link)
        ET.SubElement(joint, "child", link=child)
        ET.SubElement(joint, "origin", xyz=" ".join(repr(float(v)) for v in att.xyz_m),
                      rpy=" ".join(repr(float(v)) for v in att.rpy_rad))
        for elem in other:
            root.append(elem)
        links |= new_links
        joints |= new_joints
        sources.append(str(path.resolve()))
    root.insert(0, ET.Comment(" composed by dexbot from " + ", ".join(sources)
                              + " (generated: edit those files, not this one) "))
    text = ET.tostring(root, encoding="unicode")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = cache_dir()
    out = folder / f"{base.stem}-{digest}.urdf"
    if not out.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".partial", dir=folder)
        with os.fdopen(fd, "w") as f:
            f.write('<?xml version="1.0"?>\n' + text + "\n")
        os.replace(tmp, out)
    return out
