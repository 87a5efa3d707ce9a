"""The servo map of a hand: which Dynamixel drives which URDF joint, and its settings.

A hand folder holds `servo_map.yaml` beside its URDF (or names a URDF elsewhere: `urdf:` is a
path relative to the servo map's folder). Keys that carry a unit say it in their name
(`current_limit_mA`, `lower_rad`); an unknown key is an error, so a limit in the wrong unit
(`lower_deg`) never passes silently. Every value is checked for its type and range, and an
error names the file, the key and what was expected. The format is documented in docs/hands.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dexbot.errors import HandDescriptionError, UnknownServoModelError
from dexbot.robot.compose import Attachment, compose_urdf
from dexbot.robot.datafile import read_yaml
from dexbot.robot.mesh_fit import frame_with_z
from dexbot.robot.surfaces import ContactSurface
from dexbot.servo.specs import ServoSpec, servo_spec

_SIM_KEYS = {"damping_Nm_s_per_rad", "frictionloss_Nm", "armature_kg_m2"}
_SERVO_KEYS = {
    "id",
    "model",
    "operating_mode",
    "current_limit_mA",
    "position_p_gain",
    "position_i_gain",
    "position_d_gain",
    "direction",
    "zero_offset_ticks",
    "return_delay_time_us",
} | _SIM_KEYS
_SOFT_KEYS = {"lower_rad", "upper_rad", "velocity_rad_s", "torque_Nm"}
_TOP_KEYS = {
    "hand",
    "urdf",
    "baud_rate_bps",
    "protocol_version",
    "grip_force_limit_N",
    "defaults",
    "joints",
    "soft_limits",
    "fingertips",
    "contact_surfaces",
    "attach",
}
_ATTACH_KEYS = {"urdf", "parent_link", "xyz_m", "rpy_rad"}
_SURFACE_KEYS = {
    "sphere": {"center_m", "radius_m"},
    "capsule": {"center_m", "axis", "radius_m", "half_length_m"},
    "box": {"center_m", "half_extents_m", "rpy_rad"},
}
OPERATING_MODES = {0: "current", 3: "position", 5: "current-based position"}
"""Operating Mode(11) values dexbot drives (`dexbot.bus.base.TorqueMode`)."""
BAUD_RATES_BPS = (9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000,
                  4_500_000, 10_500_000)
"""The Baud Rate(8) options of X-series servos [bps]."""
GAIN_MAX = 16_383
"""Largest Position P/I/D Gain (84/82/80) of X-series servos."""
RETURN_DELAY_MAX_US = 508
"""Largest Return Delay Time(9): 254 units of 2 µs."""
GRIP_FORCE_MAX_N = 1_000.0
"""Largest grip force limit accepted [N]: a sanity bound, far above any Dynamixel hand."""


@dataclass(frozen=True)
class SoftLimits:
    """The hand description's own limits for one joint; None where it sets none."""

    lower_rad: float | None = None
    upper_rad: float | None = None
    velocity_rad_s: float | None = None
    torque_Nm: float | None = None


@dataclass(frozen=True)
class JointServo:
    """One joint's servo and its configuration.

    The simulation keys (`damping_Nm_s_per_rad`, `frictionloss_Nm`, `armature_kg_m2`: the
    joint's viscous damping, dry friction and reflected rotor inertia in the simulated scene) are
    the servo map's, else the servo model's defaults (`dexbot/servo/specs.yaml`).
    """

    joint: str
    servo_id: int
    spec: ServoSpec
    operating_mode: int
    current_limit_A: float
    position_p_gain: int
    position_i_gain: int
    position_d_gain: int
    direction: int
    zero_offset_ticks: int
    return_delay_time_us: int
    soft: SoftLimits = field(default_factory=SoftLimits)
    damping_Nm_s_per_rad: float = 0.0
    frictionloss_Nm: float = 0.0
    armature_kg_m2: float = 0.0


@dataclass(frozen=True)
class ServoMap:
    """A hand's servo map, in servo order (ascending ID)."""

    path: Path
    hand: str
    urdf: str
    baud_rate_bps: int
    grip_force_limit_N: float
    servos: tuple[JointServo, ...]
    fingertips: tuple[str, ...]
    contact_surfaces: dict[str, tuple[ContactSurface, ...]] = field(default_factory=dict)
    attach: tuple[Attachment, ...] = ()

    @property
    def joint_names(self) -> list[str]:
        return [s.joint for s in self.servos]

    def _path(self, name: str) -> Path:
        p = Path(name).expanduser()
        return p if p.is_absolute() else self.path.parent / p

    @property
    def source_urdfs(self) -> tuple[Path, ...]:
        """The URDF files the hand is made of: `urdf`, then each attached one, as written."""
        return (self._path(self.urdf), *(self._path(a.urdf) for a in self.attach))

    @property
    def urdf_path(self) -> Path:
        """The URDF: `urdf` relative to the servo map's folder (or absolute); with `attach`,
        the URDF composed of it and the attached ones (`dexbot.robot.compose`)."""
        if not self.attach:
            return self._path(self.urdf)
        return compose_urdf(self._path(self.urdf),
                            [(self._path(a.urdf), a) for a in self.attach])


def _check_keys(found: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(map(str, found)) - allowed)
    if unknown:
        raise HandDescriptionError(
            f"{where}: unknown key(s) {unknown}; expected only {sorted(allowed)}"
        )


def _mapping(raw: Any, where: str, what: str) -> dict:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise HandDescriptionError(f"{where}: expected {what}, found {raw!r}")
    return raw


def _number(value: Any, where: str, integer: bool = False, lo: float = -math.inf,
            hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise HandDescriptionError(f"{where}: expected {kind}, found {value!r}")
    if not math.isfinite(value):
        raise HandDescriptionError(f"{where}: expected a finite number, found {value!r}")
    if integer and int(value) != value:
        raise HandDescriptionError(f"{where}: expected an integer, found {value!r}")
    if not lo <= value <= hi:
        raise HandDescriptionError(f"{where}: expected {lo:g} .. {hi:g}, found {value!r}")
    return value


def _int(value: Any, where: str, lo: int, hi: int) -> int:
    return int(_number(value, where, integer=True, lo=lo, hi=hi))


def _vector(raw: Any, where: str) -> np.ndarray:
    if not isinstance(raw, (list, tuple)) or len(raw) != 3:
        raise HandDescriptionError(f"{where}: expected a list of 3 numbers, found {raw!r}")
    return np.array([_number(v, f"{where}[{i}]", lo=-10.0, hi=10.0) for i, v in enumerate(raw)])


def _soft(raw: Any, where: str) -> SoftLimits:
    raw = _mapping(raw, where, "a mapping of soft limits")
    _check_keys(raw, _SOFT_KEYS, where)
    values = {k: float(_number(v, f"{where}.{k}")) for k, v in raw.items()}
    for key in ("lower_rad", "upper_rad"):
        if key in values and abs(values[key]) > 2 * math.pi:
            raise HandDescriptionError(
                f"{where}.{key}={values[key]}: expected radians within ±2π; is it in degrees?"
            )
    if values.get("lower_rad", -math.inf) > values.get("upper_rad", math.inf):
        raise HandDescriptionError(
            f"{where}: lower_rad={values['lower_rad']} > upper_rad={values['upper_rad']}; "
            "expected lower <= upper"
        )
    for key in ("velocity_rad_s", "torque_Nm"):
        if key in values and values[key] <= 0:
            raise HandDescriptionError(f"{where}.{key}: expected > 0, found {values[key]}")
    return SoftLimits(**values)


def _surface(raw: Any, link: str, i: int, where: str) -> ContactSurface:
    raw = _mapping(raw, where, "a mapping with kind: sphere | capsule | box")
    kind = raw.get("kind")
    if kind not in _SURFACE_KEYS:
        raise HandDescriptionError(
            f"{where}.kind: expected one of {sorted(_SURFACE_KEYS)}, found {kind!r}")
    allowed = _SURFACE_KEYS[kind] | {"kind", "name"}
    _check_keys(raw, allowed, where)
    required = _SURFACE_KEYS[kind] - {"rpy_rad"}
    missing = sorted(required - set(raw))
    if missing:
        raise HandDescriptionError(f"{where}: a {kind} needs {missing}")
    center = _vector(raw["center_m"], f"{where}.center_m")
    rot = np.eye(3)
    if kind == "sphere":
        size = np.array([_number(raw["radius_m"], f"{where}.radius_m", lo=1e-5, hi=1.0), 0, 0])
    elif kind == "capsule":
        axis = _vector(raw["axis"], f"{where}.axis")
        if np.linalg.norm(axis) < 1e-9:
            raise HandDescriptionError(f"{where}.axis: expected a non-zero direction")
        rot = frame_with_z(axis)
        size = np.array([_number(raw["radius_m"], f"{where}.radius_m", lo=1e-5, hi=1.0),
                         _number(raw["half_length_m"], f"{where}.half_length_m", lo=0, hi=1.0),
                         0.0])
    else:
        size = _vector(raw["half_extents_m"], f"{where}.half_extents_m")
        if np.any(size <= 0):
            raise HandDescriptionError(f"{where}.half_extents_m: expected positive numbers")
        if "rpy_rad" in raw:
            rot = Rotation.from_euler("xyz", _vector(raw["rpy_rad"], f"{where}.rpy_rad")
                                      ).as_matrix()
    name = raw.get("name", f"{link}_{kind}{i}")
    if not isinstance(name, str) or not name:
        raise HandDescriptionError(f"{where}.name: expected a non-empty string, found {name!r}")
    return ContactSurface(name=name, link=link, kind=str(kind), pos=center, rot=rot,
                          size=np.asarray(size, dtype=float), source="servo_map",
                          note="stated in the servo map")


def _surfaces(raw: Any, where: str) -> dict[str, tuple[ContactSurface, ...]]:
    raw = _mapping(raw, where, "a mapping link -> list of surfaces")
    out = {}
    for link, entries in raw.items():
        w = f"{where}.{link}"
        if entries is None:
            entries = []
        if not isinstance(entries, list):
            raise HandDescriptionError(f"{w}: expected a list of surfaces (or []), found "
                                       f"{entries!r}")
        out[str(link)] = tuple(_surface(e, str(link), i, f"{w}[{i}]")
                               for i, e in enumerate(entries))
    return out


def _sim_value(merged: dict, key: str, default: float, where: str) -> float:
    if key not in merged:
        return default
    return float(_number(merged[key], f"{where}.{key}", lo=0.0, hi=100.0))


def load_servo_map(path: Path) -> ServoMap:
    """Read and check `servo_map.yaml` (IDs unique, models known, keys with their units)."""
    path = Path(path)
    if not path.is_file():
        raise HandDescriptionError(f"Servo map not found: expected a file at {path}")
    raw = read_yaml(path, HandDescriptionError, "servo map (docs/hands.md)")
    if not isinstance(raw, dict):
        raise HandDescriptionError(f"{path}: expected a mapping at top level, found {raw!r}")
    _check_keys(raw, _TOP_KEYS, str(path))
    for key in ("urdf", "joints"):
        if key not in raw:
            raise HandDescriptionError(f"{path}: missing required key {key!r}")
    if not isinstance(raw["urdf"], str) or not raw["urdf"]:
        raise HandDescriptionError(f"{path}: urdf: expected a file name or path, found "
                                   f"{raw['urdf']!r}")
    defaults = _mapping(raw.get("defaults"), f"{path}: defaults", "a mapping of servo settings")
    _check_keys(defaults, _SERVO_KEYS - {"id"}, f"{path}: defaults")
    joints = raw["joints"]
    if not isinstance(joints, dict) or not joints:
        raise HandDescriptionError(f"{path}: 'joints' must map joint names to servo settings")
    soft_raw = _mapping(raw.get("soft_limits"), f"{path}: soft_limits",
                        "a mapping joint (or default) -> limits")
    soft_default = soft_raw.get("default", {})
    servos = []
    seen_ids: dict[int, str] = {}
    for joint, entry in joints.items():
        joint = str(joint)
        where = f"{path}: joints.{joint}"
        entry = _mapping(entry, where, "a mapping of servo settings")
        _check_keys(entry, _SERVO_KEYS, where)
        merged = {**defaults, **entry}
        if "id" not in merged:
            raise HandDescriptionError(f"{where}: missing 'id'")
        servo_id = _int(merged["id"], f"{where}.id", 0, 252)
        if servo_id in seen_ids:
            raise HandDescriptionError(
                f"{path}: duplicate servo ID {servo_id} for joints {seen_ids[servo_id]!r} "
                f"and {joint!r}; expected each ID once"
            )
        seen_ids[servo_id] = joint
        if "model" not in merged:
            raise HandDescriptionError(f"{where}: missing 'model'")
        if not isinstance(merged["model"], (str, int)) or isinstance(merged["model"], bool):
            raise HandDescriptionError(f"{where}.model: expected a model name such as "
                                       f"XC330-M288-T, found {merged['model']!r}")
        try:
            spec = servo_spec(str(merged["model"]))
        except UnknownServoModelError as exc:
            raise UnknownServoModelError(f"{where}: {exc}") from None
        mode = _int(merged.get("operating_mode", 3), f"{where}.operating_mode", 0, 255)
        if mode not in OPERATING_MODES or mode not in spec.operating_modes:
            usable = [m for m in OPERATING_MODES if m in spec.operating_modes]
            raise HandDescriptionError(
                f"{where}.operating_mode={mode}: expected one of {usable} "
                f"({', '.join(OPERATING_MODES[m] for m in usable)}) that dexbot drives on "
                f"a {spec.name}"
            )
        current_mA = merged.get("current_limit_mA")
        if current_mA is None:
            if spec.current_limit_default_raw is None or spec.current_unit_mA is None:
                current_A = math.inf
            else:
                current_A = spec.current_limit_default_raw * spec.current_unit_mA * 1e-3
        else:
            current_mA = _number(current_mA, f"{where}.current_limit_mA")
            if spec.current_limit_max_raw is None or spec.current_unit_mA is None:
                raise HandDescriptionError(
                    f"{where}.current_limit_mA: {spec.name} has no current sensing"
                )
            max_mA = spec.current_limit_max_raw * spec.current_unit_mA
            if not 0 < current_mA <= max_mA:
                raise HandDescriptionError(
                    f"{where}.current_limit_mA={current_mA}: expected 0 < value <= {max_mA:g} "
                    f"({spec.name}'s maximum)"
                )
            current_A = current_mA * 1e-3
        direction = _int(merged.get("direction", 1), f"{where}.direction", -1, 1)
        if direction not in (1, -1):
            raise HandDescriptionError(f"{where}.direction: expected 1 or -1, found {direction}")
        delay = _int(merged.get("return_delay_time_us", 0), f"{where}.return_delay_time_us",
                     0, RETURN_DELAY_MAX_US)
        if delay % 2:
            raise HandDescriptionError(f"{where}.return_delay_time_us: expected a multiple of "
                                       f"2 µs (the register's unit), found {delay}")
        soft_entry = soft_raw.get(joint)
        soft_all = {**_mapping(soft_default, f"{path}: soft_limits.default", "a mapping"),
                    **_mapping(soft_entry, f"{path}: soft_limits.{joint}", "a mapping")}
        servos.append(
            JointServo(
                joint=joint,
                servo_id=servo_id,
                spec=spec,
                operating_mode=mode,
                current_limit_A=current_A,
                position_p_gain=_int(merged.get("position_p_gain", 800),
                                     f"{where}.position_p_gain", 0, GAIN_MAX),
                position_i_gain=_int(merged.get("position_i_gain", 0),
                                     f"{where}.position_i_gain", 0, GAIN_MAX),
                position_d_gain=_int(merged.get("position_d_gain", 0),
                                     f"{where}.position_d_gain", 0, GAIN_MAX),
                direction=direction,
                zero_offset_ticks=_int(merged.get("zero_offset_ticks", 0),
                                       f"{where}.zero_offset_ticks", -spec.position_resolution,
                                       spec.position_resolution),
                return_delay_time_us=delay,
                soft=_soft(soft_all, f"{path}: soft_limits.{joint}"),
                damping_Nm_s_per_rad=_sim_value(merged, "damping_Nm_s_per_rad",
                                                spec.sim_damping_Nm_s_per_rad, where),
                frictionloss_Nm=_sim_value(merged, "frictionloss_Nm", spec.sim_frictionloss_Nm,
                                           where),
                armature_kg_m2=_sim_value(merged, "armature_kg_m2", spec.sim_armature_kg_m2,
                                          where),
            )
        )
    unknown_soft = {str(k) for k in soft_raw} - {str(j) for j in joints} - {"default"}
    if unknown_soft:
        raise HandDescriptionError(
            f"{path}: soft_limits names joints not in 'joints': {sorted(unknown_soft)}"
        )
    servos.sort(key=lambda s: s.servo_id)
    baud = _int(raw.get("baud_rate_bps", 1_000_000), f"{path}: baud_rate_bps", 1, 10**8)
    if baud not in BAUD_RATES_BPS:
        raise HandDescriptionError(f"{path}: baud_rate_bps={baud}: expected one of "
                                   f"{list(BAUD_RATES_BPS)} (Dynamixel Baud Rate options)")
    slowest = min(servos, key=lambda s: s.spec.max_baud_bps)
    if baud > slowest.spec.max_baud_bps:
        raise HandDescriptionError(
            f"{path}: baud_rate_bps={baud}: {slowest.spec.name} (joint {slowest.joint!r}) "
            f"runs at most {slowest.spec.max_baud_bps} bps")
    version = _number(raw.get("protocol_version", 2.0), f"{path}: protocol_version")
    if version != 2.0:
        raise HandDescriptionError(f"{path}: protocol_version={version!r}: expected 2.0 "
                                   "(dexbot speaks Dynamixel Protocol 2.0)")
    fingertips = raw.get("fingertips", [])
    if not isinstance(fingertips, list) or not all(isinstance(f, str) for f in fingertips):
        raise HandDescriptionError(f"{path}: fingertips: expected a list of link names, "
                                   f"found {fingertips!r}")
    hand = raw.get("hand", path.parent.name)
    if not isinstance(hand, str) or not hand:
        raise HandDescriptionError(f"{path}: hand: expected a name, found {hand!r}")
    return ServoMap(
        path=path,
        hand=hand,
        urdf=str(raw["urdf"]),
        baud_rate_bps=baud,
        grip_force_limit_N=float(_number(raw.get("grip_force_limit_N", 30.0),
                                         f"{path}: grip_force_limit_N", lo=1e-6,
                                         hi=GRIP_FORCE_MAX_N)),
        servos=tuple(servos),
        fingertips=tuple(fingertips),
        contact_surfaces=_surfaces(raw.get("contact_surfaces"), f"{path}: contact_surfaces"),
        attach=_attachments(raw.get("attach"), f"{path}: attach"),
    )


def _attachments(raw: Any, where: str) -> tuple[Attachment, ...]:
    """`attach:`, a list of {urdf, parent_link, xyz_m, rpy_rad} (`dexbot.robot.compose`)."""
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise HandDescriptionError(f"{where}: expected a list of attached URDFs, found {raw!r}")
    out = []
    for i, item in enumerate(raw):
        w = f"{where}[{i}]"
        item = _mapping(item, w, "a mapping {urdf, parent_link, xyz_m, rpy_rad}")
        _check_keys(item, _ATTACH_KEYS, w)
        for key in ("urdf", "parent_link"):
            if not isinstance(item.get(key), str) or not item[key]:
                raise HandDescriptionError(f"{w}: {key}: expected a name, found "
                                           f"{item.get(key)!r}")
        vec = {}
        for key, hi in (("xyz_m", 10.0), ("rpy_rad", 10.0)):
            v = item.get(key, [0.0, 0.0, 0.0])
            if not isinstance(v, list) or len(v) != 3:
                raise HandDescriptionError(f"{w}: {key}: expected 3 numbers, found {v!r}")
            vec[key] = tuple(float(_number(x, f"{w}: {key}", lo=-hi, hi=hi)) for x in v)
        out.append(Attachment(item["urdf"], item["parent_link"], vec["xyz_m"],  # type: ignore[arg-type]
                              vec["rpy_rad"]))  # type: ignore[arg-type]
    return tuple(out)
