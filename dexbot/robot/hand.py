"""A robot hand: URDF + servo map, loaded, checked and ready for the planner and the driver."""

from __future__ import annotations

import functools
import hashlib
import warnings
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexbot.errors import DexbotWarning, HandDescriptionError
from dexbot.paths import hardware_dir
from dexbot.robot.kinematics import HandKinematics
from dexbot.robot.limits import JointLimits, LimitArrays, effective_limits, stack
from dexbot.robot.servo_map import JointServo, ServoMap, load_servo_map
from dexbot.robot.surfaces import ContactSurface, SurfaceSet, surfaces_from_model
from dexbot.robot.urdf import CompiledUrdf, UrdfInfo, compile_urdf, read_urdf, urdf_spec
from dexbot.servo.units import ServoUnits

DEFAULT_HAND = "leap_hand"
SERVO_MAP_FILE = "servo_map.yaml"


class HandDescriptionWarning(DexbotWarning):
    """A hand description was taken with a repair (a URDF flaw) or gives a collision geom no
    contact surface; the message names the link."""


def resolve_hand_dir(hand: str | Path) -> Path:
    """A hand folder: a path, or a folder name under `hardware/`."""
    path = Path(hand)
    if path.is_dir():
        return path.resolve()
    candidate = hardware_dir() / str(hand)
    if candidate.is_dir():
        return candidate
    known = sorted(p.name for p in hardware_dir().iterdir() if (p / SERVO_MAP_FILE).is_file())
    raise HandDescriptionError(
        f"Hand {str(hand)!r} is neither a folder nor a hand under {hardware_dir()}; "
        f"available hands: {known}"
    )


@dataclass(frozen=True)
class Hand:
    """A hand description, checked for consistency between its URDF and its servo map.

    Joint order everywhere in dexbot is the servo order (ascending servo ID) of `joint_names`;
    MuJoCo's qpos order differs (it follows the body tree), see `qpos_indices`.
    """

    name: str
    folder: Path
    urdf: UrdfInfo
    servo_map: ServoMap

    @classmethod
    def load(cls, hand: str | Path = DEFAULT_HAND) -> Hand:
        """Load a hand folder (name under hardware/ or a path) and check it."""
        folder = resolve_hand_dir(hand)
        servo_map = load_servo_map(folder / SERVO_MAP_FILE)
        urdf = read_urdf(servo_map.urdf_path)
        mapped = set(servo_map.joint_names)
        actuated = set(urdf.joints)
        if mapped - actuated:
            raise HandDescriptionError(
                f"{servo_map.path}: names joint(s) {sorted(mapped - actuated)} that "
                f"{urdf.path.name} lacks; its actuated joints are {sorted(actuated)}"
            )
        if actuated - mapped:
            raise HandDescriptionError(
                f"{servo_map.path}: misses actuated joint(s) {sorted(actuated - mapped)} of "
                f"{urdf.path.name}; expected one servo per actuated joint"
            )
        for tip in servo_map.fingertips:
            if tip not in urdf.links:
                raise HandDescriptionError(
                    f"{servo_map.path}: fingertip frame {tip!r} is not a link of "
                    f"{urdf.path.name}; links: {list(urdf.links)}"
                )
        unknown = sorted(set(servo_map.contact_surfaces) - set(urdf.links))
        if unknown:
            raise HandDescriptionError(
                f"{servo_map.path}: contact_surfaces names link(s) {unknown} that "
                f"{urdf.path.name} lacks; links: {list(urdf.links)}"
            )
        hand_obj = cls(name=folder.name, folder=folder, urdf=urdf, servo_map=servo_map)
        for message in hand_obj.compiled.warnings:  # compiled now: a broken URDF fails here
            warnings.warn(message, HandDescriptionWarning, stacklevel=2)
        return hand_obj

    # -- joints and servos ------------------------------------------------------------------
    @property
    def joint_names(self) -> list[str]:
        """Actuated joints in servo order."""
        return self.servo_map.joint_names

    @property
    def n_joints(self) -> int:
        return len(self.servo_map.servos)

    @property
    def servos(self) -> tuple[JointServo, ...]:
        return self.servo_map.servos

    @property
    def servo_ids(self) -> list[int]:
        return [s.servo_id for s in self.servos]

    @functools.cached_property
    def units(self) -> ServoUnits:
        """Unit conversions of every joint's servo, in joint order."""
        return ServoUnits.for_servos(
            [s.spec for s in self.servos],
            [s.direction for s in self.servos],
            [s.zero_offset_ticks for s in self.servos],
        )

    @functools.cached_property
    def description_digest(self) -> str:
        """"sha256:<hex>" of the hand description: its URDF and servo map files, byte for byte.

        A plan records the digest of the hand it was made for, so that playback can refuse a
        plan for another hand or for a description changed since (limits, IDs, gains). The
        collision meshes count too (they give contact surfaces); visual meshes do not."""
        h = hashlib.sha256()
        # a composed hand counts its source URDFs, not the composed file (it names absolute
        # paths, so the same hand in two checkouts would differ)
        sources = self.servo_map.source_urdfs if self.servo_map.attach else (self.urdf.path,)
        files = [("urdf" if i == 0 else f"attach:{i}", p) for i, p in enumerate(sources)]
        files.append(("servo_map", self.servo_map.path))
        files += [(f"mesh:{name}", self.urdf.mesh_path(name))
                  for names in self.urdf.collision_meshes.values() for name in names]
        for label, path in files:
            data = Path(path).read_bytes()
            h.update(f"{label}:{len(data)}:".encode())
            h.update(data)
        return "sha256:" + h.hexdigest()

    @functools.cached_property
    def joint_limits(self) -> tuple[JointLimits, ...]:
        """Effective limits per joint (URDF ∩ servo ∩ soft), with their sources."""
        out = []
        for i, servo in enumerate(self.servos):
            one = ServoUnits(**{k: v[i : i + 1] for k, v in vars(self.units).items()})
            out.append(effective_limits(self.urdf.joints[servo.joint], servo, one))
        return tuple(out)

    @functools.cached_property
    def limits(self) -> LimitArrays:
        """Effective limits as arrays in joint order: what planner and driver both use."""
        return stack(list(self.joint_limits))

    # -- MuJoCo reference model -------------------------------------------------------------
    @functools.cached_property
    def compiled(self) -> CompiledUrdf:
        """The URDF compiled by MuJoCo (fixed links kept as bodies), with its repairs."""
        return compile_urdf(self.urdf, keep_fixed_links=True)

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The URDF compiled by MuJoCo, fixed links kept as bodies (fingertip frames)."""
        return self.compiled.model

    def mj_spec(self) -> mujoco.MjSpec:
        """A fresh `MjSpec` of the URDF with the same repairs as `mj_model` (visuals dropped,
        fixed links kept), for composing scenes."""
        return urdf_spec(self.urdf, keep_fixed_links=True)[0]

    @property
    def root_link(self) -> str:
        """The URDF's root link: the frame `H_base` places in the world."""
        return self.urdf.root_link

    @property
    def warnings(self) -> tuple[str, ...]:
        """What was repaired in the URDF, and the collision geoms that give no contact
        surface (each names its link)."""
        return self.compiled.warnings + self.surface_set.warnings

    @functools.cached_property
    def qpos_indices(self) -> NDArray[np.int64]:
        """For each joint in dexbot's order, its index in MuJoCo's qpos."""
        m = self.mj_model
        return np.array(
            [m.jnt_qposadr[m.joint(name).id] for name in self.joint_names], dtype=np.int64
        )

    @functools.cached_property
    def dof_indices(self) -> NDArray[np.int64]:
        """For each joint in dexbot's order, its index in MuJoCo's qvel / qfrc."""
        m = self.mj_model
        return np.array(
            [m.jnt_dofadr[m.joint(name).id] for name in self.joint_names], dtype=np.int64
        )

    # -- geometry and dynamics --------------------------------------------------------------
    @functools.cached_property
    def surface_set(self) -> SurfaceSet:
        """Contact surfaces with their sources, and warnings (`dexbot.robot.surfaces`)."""
        mesh_files = {Path(name).stem: name for names in self.urdf.collision_meshes.values()
                      for name in names}
        out = surfaces_from_model(self.mj_model, self.servo_map.fingertips,
                                  self.servo_map.contact_surfaces, mesh_files)
        for message in out.warnings:
            warnings.warn(f"{self.name}: {message}", HandDescriptionWarning, stacklevel=3)
        return out

    @property
    def contact_surfaces(self) -> tuple[ContactSurface, ...]:
        """Contact surfaces of every link (link frames): URDF primitives, fits of the other
        collision geometry, or the servo map's (`dexbot.robot.surfaces`)."""
        return self.surface_set.surfaces

    def surfaces_of(self, link: str) -> list[ContactSurface]:
        """The contact surfaces fixed to one link."""
        return [s for s in self.contact_surfaces if s.link == link]

    @functools.cached_property
    def kinematics(self) -> HandKinematics:
        """CasADi kinematics and dynamics (built on first use)."""
        return HandKinematics(self.urdf.path, self.joint_names, self.urdf.links,
                              self.compiled.inertials)

    @property
    def link_parent(self) -> dict[str, str]:
        """Parent link of each non-root link (through any joint)."""
        m = self.mj_model
        return {
            m.body(b).name: m.body(int(m.body_parentid[b])).name
            for b in range(1, m.nbody)
            if m.body_parentid[b] > 0
        }

    def clip_to_limits(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """q clipped into the effective position limits [rad]."""
        return np.clip(q, self.limits.lower_rad, self.limits.upper_rad)
