"""The planned-trajectory file: a self-describing `.npz` written atomically.

Arrays (frame-major, joints in the hand's joint order = servo order):
    t [s] (F,), q [rad] (F,n), qd [rad/s] (F,n), u [N·m] (F,n),
    object_pos [m] (F,3), object_quat (w, x, y, z) (F,4),
    wrist_pos [m] (F,3), wrist_quat (w, x, y, z) (F,4): the hand base's (the URDF root link's)
    world pose per frame, for the arm's controller (constant for a fixed base; optional: a file
    without them has the task's fixed base),
    joint_names (n,) str, servo_ids (n,) int,
    goal_position [ticks] (F,n) int, goal_current [servo current units] (F,n) int,
    limit_lower_rad, limit_upper_rad, limit_velocity_rad_s, limit_torque_Nm,
    limit_current_A (n,): the effective limits the plan was made within,
    contact_frame (K,) int, contact_id (K,) int, contact_link (K,) str,
    contact_h [m, link frame] (K,3), contact_p [m, object frame] (K,3),
    contact_lambda (K,4) (unused basis coefficients NaN), contact_force [N, world] (K,3),
    contact_normal (K,3): the friction-cone axis in the world, i.e. the unit direction in which
    the contact pushes the object (the object's inward surface normal at p),
    contact_mu (K,): the friction coefficient of the contact's cone,
    contact_state (K,) str ("static" | "sliding" | "added"),
    header_json: a JSON string with the task, the hand, software versions, solver statistics.
A file is complete only once renamed into place: a failed or interrupted write leaves at most a
`*.partial` file, never a file under the requested name.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import TrajectoryError

FORMAT_VERSION = 1
_FRAME_ARRAYS = ("q", "qd", "u")
_LIMIT_KEYS = (
    "limit_lower_rad",
    "limit_upper_rad",
    "limit_velocity_rad_s",
    "limit_torque_Nm",
    "limit_current_A",
)


@dataclass
class ContactRecords:
    """Per-frame contacts, flattened: one row per (frame, contact)."""

    frame: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    contact_id: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    link: NDArray[np.str_] = field(default_factory=lambda: np.zeros(0, dtype="<U64"))
    h: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    p: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    lam: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 4)))
    force: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    normal: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    mu: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    state: NDArray[np.str_] = field(default_factory=lambda: np.zeros(0, dtype="<U16"))

    @classmethod
    def from_rows(cls, rows: list[dict[str, Any]]) -> ContactRecords:
        """Rows with keys frame, contact_id, link, h, p, lam (≤4), force, normal, mu, state."""
        if not rows:
            return cls()
        lam = np.full((len(rows), 4), np.nan)
        for i, r in enumerate(rows):
            values = np.asarray(r["lam"], dtype=float).ravel()
            lam[i, : len(values)] = values
        return cls(
            frame=np.array([r["frame"] for r in rows], dtype=np.int64),
            contact_id=np.array([r["contact_id"] for r in rows], dtype=np.int64),
            link=np.array([r["link"] for r in rows], dtype="<U64"),
            h=np.array([r["h"] for r in rows], dtype=float).reshape(-1, 3),
            p=np.array([r["p"] for r in rows], dtype=float).reshape(-1, 3),
            lam=lam,
            force=np.array([r["force"] for r in rows], dtype=float).reshape(-1, 3),
            normal=np.array([r.get("normal", [np.nan] * 3) for r in rows], dtype=float).reshape(
                -1, 3
            ),
            mu=np.array([r.get("mu", np.nan) for r in rows], dtype=float),
            state=np.array([r["state"] for r in rows], dtype="<U16"),
        )


@dataclass
class Trajectory:
    """A planned hand trajectory with its servo goals, contacts and provenance."""

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    u: NDArray[np.float64]
    joint_names: list[str]
    servo_ids: list[int]
    goal_position: NDArray[np.int64]
    goal_current: NDArray[np.int64]
    limits: dict[str, NDArray[np.float64]]
    object_pos: NDArray[np.float64]
    object_quat: NDArray[np.float64]
    contacts: ContactRecords
    header: dict[str, Any]
    wrist_pos: NDArray[np.float64] | None = None
    wrist_quat: NDArray[np.float64] | None = None

    @property
    def moving_base(self) -> bool:
        """The hand base moves during the plan (a prescribed or planned wrist)."""
        if self.wrist_pos is None or self.wrist_quat is None:
            return False
        return bool(np.ptp(self.wrist_pos, axis=0).max(initial=0.0) > 0
                    or np.ptp(self.wrist_quat, axis=0).max(initial=0.0) > 0)

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @classmethod
    def from_plan(
        cls,
        hand: Any,
        t: NDArray[np.float64],
        q: NDArray[np.float64],
        qd: NDArray[np.float64],
        u: NDArray[np.float64],
        object_pos: NDArray[np.float64] | None = None,
        object_quat: NDArray[np.float64] | None = None,
        contacts: ContactRecords | None = None,
        header: dict[str, Any] | None = None,
        wrist_pos: NDArray[np.float64] | None = None,
        wrist_quat: NDArray[np.float64] | None = None,
    ) -> Trajectory:
        """Build a trajectory for `hand` (a `dexbot.robot.Hand`), computing the servo goals.

        goal_position = the joint angles through the servo tables [ticks]; goal_current = the
        planned torque through the torque constant [current units], saturated at the current
        limit (the driver decides how it is realised, see `dexbot.driver`).
        """
        t = np.asarray(t, dtype=float)
        q = np.asarray(q, dtype=float)
        F = t.shape[0]
        units = hand.units
        goal_position = units.rad_to_ticks(q)
        lim = hand.limits
        if np.all(np.isfinite(units.current_unit_A)):
            goal_current = units.torque_to_current_raw(
                u, units.amps_to_current_raw(lim.current_limit_A)
            )
        else:
            goal_current = np.zeros_like(goal_position)
        traj = cls(
            t=t,
            q=q,
            qd=np.asarray(qd, dtype=float),
            u=np.asarray(u, dtype=float),
            joint_names=list(hand.joint_names),
            servo_ids=list(hand.servo_ids),
            goal_position=np.asarray(goal_position, dtype=np.int64),
            goal_current=np.asarray(goal_current, dtype=np.int64),
            limits={
                "limit_lower_rad": lim.lower_rad,
                "limit_upper_rad": lim.upper_rad,
                "limit_velocity_rad_s": lim.velocity_rad_s,
                "limit_torque_Nm": lim.torque_Nm,
                "limit_current_A": lim.current_limit_A,
            },
            object_pos=np.zeros((F, 3)) if object_pos is None else np.asarray(object_pos, float),
            object_quat=(
                np.tile([1.0, 0, 0, 0], (F, 1))
                if object_quat is None
                else np.asarray(object_quat, float)
            ),
            contacts=contacts or ContactRecords(),
            header={
                "format_version": FORMAT_VERSION,
                "hand": hand.name,
                "hand_folder": str(hand.folder),
                "hand_digest": hand.description_digest,
                "hand_files": hand_file_digests(hand),
                **(header or {}),
            },
            wrist_pos=None if wrist_pos is None else np.asarray(wrist_pos, float),
            wrist_quat=None if wrist_quat is None else np.asarray(wrist_quat, float),
        )
        traj.check_structure()
        return traj

    # -- checks -----------------------------------------------------------------------------
    def check_structure(self, source: str = "trajectory") -> None:
        """Shapes agree, values are finite, time strictly increases; raises TrajectoryError."""
        F, n = self.n_frames, self.n_joints
        if F < 1:
            raise TrajectoryError(f"{source}: expected at least one frame, found none")
        if len(self.servo_ids) != n:
            raise TrajectoryError(f"{source}: {n} joint names but {len(self.servo_ids)} servo IDs")
        for name in (*_FRAME_ARRAYS, "goal_position", "goal_current"):
            arr = getattr(self, name)
            if arr.shape != (F, n):
                raise TrajectoryError(
                    f"{source}: '{name}' expected shape ({F}, {n}), found {arr.shape}"
                )
        wrist = [k for k in ("wrist_pos", "wrist_quat") if getattr(self, k) is not None]
        if len(wrist) == 1:
            raise TrajectoryError(f"{source}: '{wrist[0]}' without its companion; expected both "
                                  "wrist_pos and wrist_quat or neither")
        for name, shape in (("object_pos", (F, 3)), ("object_quat", (F, 4)),
                            *((k, (F, 3 if k == "wrist_pos" else 4)) for k in wrist)):
            if getattr(self, name).shape != shape:
                raise TrajectoryError(
                    f"{source}: '{name}' expected shape {shape}, found {getattr(self, name).shape}"
                )
        for name in ("t", *_FRAME_ARRAYS, "object_pos", "object_quat", *wrist):
            arr = getattr(self, name)
            bad = np.argwhere(~np.isfinite(arr))
            if bad.size:
                idx = tuple(bad[0])
                frame = idx[0]
                col = f", joint {self.joint_names[idx[1]]!r}" if name in _FRAME_ARRAYS else ""
                raise TrajectoryError(
                    f"{source}: '{name}' has a non-finite value {arr[idx]} at frame {frame} "
                    f"(t={self.t[frame] if np.isfinite(self.t[frame]) else 'nan'} s){col}; "
                    "expected finite numbers"
                )
        dt = np.diff(self.t)
        if np.any(dt <= 0):
            k = int(np.argmax(dt <= 0))
            raise TrajectoryError(
                f"{source}: time must strictly increase; t[{k}]={self.t[k]} s, "
                f"t[{k + 1}]={self.t[k + 1]} s"
            )
        for key in _LIMIT_KEYS:
            if key not in self.limits or np.asarray(self.limits[key]).shape != (n,):
                raise TrajectoryError(f"{source}: limit array {key!r} of shape ({n},) missing")
        if self.wrist_quat is not None:
            norm = np.linalg.norm(self.wrist_quat, axis=1)
            if np.any(np.abs(norm - 1.0) > 1e-6):
                k = int(np.argmax(np.abs(norm - 1.0)))
                raise TrajectoryError(f"{source}: 'wrist_quat' at frame {k} has norm "
                                      f"{norm[k]:.6g}; expected unit quaternions (w, x, y, z)")

    # -- file I/O ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write atomically: to `<path>.partial` in the same folder, then rename into place."""
        self.check_structure()
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            "t": self.t,
            "q": self.q,
            "qd": self.qd,
            "u": self.u,
            "object_pos": self.object_pos,
            "object_quat": self.object_quat,
            **({"wrist_pos": self.wrist_pos, "wrist_quat": self.wrist_quat}
               if self.wrist_pos is not None and self.wrist_quat is not None else {}),
            "joint_names": np.array(self.joint_names),
            "servo_ids": np.array(self.servo_ids, dtype=np.int64),
            "goal_position": self.goal_position,
            "goal_current": self.goal_current,
            "contact_frame": self.contacts.frame,
            "contact_id": self.contacts.contact_id,
            "contact_link": self.contacts.link,
            "contact_h": self.contacts.h,
            "contact_p": self.contacts.p,
            "contact_lambda": self.contacts.lam,
            "contact_force": self.contacts.force,
            "contact_normal": self.contacts.normal,
            "contact_mu": self.contacts.mu,
            "contact_state": self.contacts.state,
            "header_json": np.array(json.dumps(self.header, default=_json_default)),
            **{k: np.asarray(v, dtype=float) for k, v in self.limits.items()},
        }
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".partial", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez_compressed(fh, **arrays)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path, check: bool = True) -> Trajectory:
        """Read and structurally check a trajectory file; TrajectoryError on anything amiss.

        Before any array is read, each one's stored shape and type are checked (real numbers
        where numbers are expected, integers for IDs and goals, text for names; object arrays
        are never loaded) and its size is bounded (MAX_FRAMES, MAX_JOINTS, MAX_ARRAY_BYTES in
        all), so a crafted file (a zip bomb, a 1e9 s time span) is refused by name, not
        allocated. The header must be a JSON object of format_version FORMAT_VERSION.
        `check=False` skips the value checks (finite values, time order, shapes), for callers
        that report every violation themselves; the type, size and duration bounds still hold.
        """
        path = Path(path)
        if not path.is_file():
            raise TrajectoryError(f"Trajectory file not found: {path}")
        _refuse_non_zip(path)
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise TrajectoryError(f"{path} is not a readable .npz trajectory: {exc}") from exc
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise TrajectoryError(f"{path}: expected a .npz archive of arrays, found one array")
        with data:
            reader = _ArchiveReader(path, data)
            arrays = reader.read_all()
        header = _parse_header(path, arrays.pop("header_json"))
        t = arrays["t"]
        F = t.shape[0]
        traj = cls(
            t=t.astype(float),
            q=arrays["q"].astype(float),
            qd=arrays["qd"].astype(float),
            u=arrays["u"].astype(float),
            joint_names=[str(x) for x in arrays["joint_names"]],
            servo_ids=[int(x) for x in arrays["servo_ids"]],
            goal_position=arrays["goal_position"].astype(np.int64),
            goal_current=arrays["goal_current"].astype(np.int64),
            limits={k: arrays[k].astype(float) for k in _LIMIT_KEYS},
            object_pos=arrays.get("object_pos", np.zeros((F, 3))).astype(float),
            object_quat=arrays.get("object_quat", np.tile([1.0, 0, 0, 0], (F, 1))).astype(float),
            contacts=ContactRecords(
                frame=arrays.get("contact_frame", np.zeros(0, np.int64)).astype(np.int64),
                contact_id=arrays.get("contact_id", np.zeros(0, np.int64)).astype(np.int64),
                link=arrays.get("contact_link", np.zeros(0, "<U64")),
                h=arrays.get("contact_h", np.zeros((0, 3))).astype(float),
                p=arrays.get("contact_p", np.zeros((0, 3))).astype(float),
                lam=arrays.get("contact_lambda", np.zeros((0, 4))).astype(float),
                force=arrays.get("contact_force", np.zeros((0, 3))).astype(float),
                normal=arrays.get("contact_normal", np.zeros((0, 3))).astype(float),
                mu=arrays.get("contact_mu", np.zeros(0)).astype(float),
                state=arrays.get("contact_state", np.zeros(0, "<U16")),
            ),
            header=header,
            wrist_pos=arrays["wrist_pos"].astype(float) if "wrist_pos" in arrays else None,
            wrist_quat=arrays["wrist_quat"].astype(float) if "wrist_quat" in arrays else None,
        )
        _check_duration(path, traj.t)
        if check:
            traj.check_structure(source=str(path))
        return traj


# ---------------------------------------------------------------------------------------------
# Reading a plan file safely
# ---------------------------------------------------------------------------------------------
MAX_FRAMES = 1_000_000
"""Frames a plan file may hold (a 1-hour plan at 250 frames/s)."""
MAX_JOINTS = 64
"""Joints a plan file may hold."""
MAX_ARRAY_BYTES = 512 * 2**20
"""Bytes all the arrays of a plan file may take once loaded [B] (checked before reading)."""
MAX_HEADER_BYTES = 2**20
"""Bytes of the header's JSON text [B]."""
MAX_DURATION_S = 3600.0
"""Time span of a plan, t[-1] − t[0] [s]."""

_REAL = "fiu"  # float or integer: angles, speeds, torques, times, limits
_INT = "iu"
_TEXT = "U"
_ARRAY_SPECS: dict[str, tuple[str, str, str]] = {
    # key: (kinds accepted, shape in F frames / n joints / K contacts, what it holds), in the
    # order checked: t and joint_names define F and n, against which the others are judged
    "t": (_REAL, "F", "times [s]"),
    "joint_names": (_TEXT, "n", "joint names"),
    "servo_ids": (_INT, "n", "servo IDs"),
    "q": (_REAL, "F,n", "joint angles [rad]"),
    "qd": (_REAL, "F,n", "joint speeds [rad/s]"),
    "u": (_REAL, "F,n", "joint torques [N·m]"),
    "goal_position": (_INT, "F,n", "goal positions [ticks]"),
    "goal_current": (_INT, "F,n", "goal currents [current units]"),
    "header_json": (_TEXT, "", "the header's JSON text"),
    **{k: (_REAL, "n", "per-joint limits") for k in _LIMIT_KEYS},
    "object_pos": (_REAL, "F,3", "object positions [m]"),
    "object_quat": (_REAL, "F,4", "object orientations (w, x, y, z)"),
    "wrist_pos": (_REAL, "F,3", "hand base positions [m]"),
    "wrist_quat": (_REAL, "F,4", "hand base orientations (w, x, y, z)"),
    "contact_frame": (_INT, "K", "contact frame indices"),
    "contact_id": (_INT, "K", "contact IDs"),
    "contact_link": (_TEXT, "K", "contact link names"),
    "contact_h": (_REAL, "K,3", "contact points on the hand [m]"),
    "contact_p": (_REAL, "K,3", "contact points on the object [m]"),
    "contact_lambda": (_REAL, "K,4", "friction-cone coefficients"),
    "contact_force": (_REAL, "K,3", "contact forces [N]"),
    "contact_normal": (_REAL, "K,3", "contact normals"),
    "contact_mu": (_REAL, "K", "friction coefficients"),
    "contact_state": (_TEXT, "K", "contact states"),
}
_REQUIRED = (
    "t",
    "q",
    "qd",
    "u",
    "joint_names",
    "servo_ids",
    "goal_position",
    "goal_current",
    "header_json",
    *_LIMIT_KEYS,
)
_KIND_NAMES = {
    "f": "floating-point",
    "i": "integer",
    "u": "unsigned integer",
    "b": "boolean",
    "c": "complex",
    "U": "text",
    "S": "bytes",
    "O": "Python object",
    "V": "raw/structured",
    "M": "datetime",
    "m": "timedelta",
}


def _refuse_non_zip(path: Path) -> None:
    """A plan is a zip archive (.npz); name what else the file seems to be."""
    with open(path, "rb") as fh:
        head = fh.read(512)
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        return
    text = head.lstrip()
    looks_yaml = path.suffix.lower() in (".yaml", ".yml") or (
        bool(text) and b":" in text and all(32 <= b < 127 or b in b"\t\r\n" for b in text[:200])
    )
    if looks_yaml:
        raise TrajectoryError(
            f"{path} is a task (YAML), not a plan: plan it first, e.g. `dexbot plan {path} "
            f"-o plan.npz`, then play plan.npz"
        )
    if head.startswith(b"\x93NUMPY"):
        raise TrajectoryError(f"{path} is a single .npy array; expected a .npz plan archive")
    raise TrajectoryError(
        f"{path} is not a plan: expected a .npz archive written by `dexbot plan` (a zip file), "
        f"found {head[:8]!r}"
    )


def _kinds(kinds: str) -> str:
    return " or ".join(_KIND_NAMES[k] for k in kinds if k in _KIND_NAMES)


class _ArchiveReader:
    """Reads the arrays of a plan archive after checking each one's stored header."""

    def __init__(self, path: Path, data: Any):
        self.path = path
        self.data = data
        self.dims: dict[str, int] = {}
        self.total_bytes = 0

    def _fail(self, key: str, message: str) -> TrajectoryError:
        return TrajectoryError(f"{self.path}: array {key!r}: {message}")

    def _stored_header(self, key: str) -> tuple[tuple[int, ...], np.dtype]:
        try:
            with self.data.zip.open(key + ".npy") as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                else:
                    shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        except Exception as exc:  # a broken member: zipfile, format or value errors
            raise self._fail(key, f"unreadable ({exc})") from None
        return tuple(int(d) for d in shape), dtype

    def _check(self, key: str) -> None:
        kinds, layout, what = _ARRAY_SPECS[key]
        shape, dtype = self._stored_header(key)
        if dtype.kind not in kinds or dtype.hasobject or dtype.fields is not None:
            found = _KIND_NAMES.get(dtype.kind, dtype.kind)
            raise self._fail(
                key,
                f"expected {what} as {_kinds(kinds)} values, found {found} values "
                f"(dtype {dtype.str})",
            )
        dims = [d for d in layout.split(",") if d]
        if len(shape) != len(dims):
            expected = f"({', '.join(dims)})" if dims else "a single value"
            raise self._fail(
                key,
                f"expected {what} of shape {expected}, found a {len(shape)}-d array of shape "
                f"{shape}",
            )
        for dim, size in zip(dims, shape, strict=True):
            if dim.isdigit():
                if size != int(dim):
                    raise self._fail(key, f"expected {dim} columns, found shape {shape}")
                continue
            bound = {"F": MAX_FRAMES, "n": MAX_JOINTS, "K": MAX_FRAMES * 8}[dim]
            if size > bound:
                raise self._fail(
                    key, f"{size} along {dim} (shape {shape}); expected at most {bound}"
                )
            known = self.dims.setdefault(dim, size)
            if size != known:
                raise self._fail(
                    key, f"shape {shape}: {dim} = {size}, but other arrays have {dim} = {known}"
                )
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if key == "header_json" and nbytes > MAX_HEADER_BYTES * 4:
            raise self._fail(key, f"{nbytes} bytes of text; expected at most {MAX_HEADER_BYTES}")
        self.total_bytes += nbytes
        if self.total_bytes > MAX_ARRAY_BYTES:
            raise self._fail(
                key,
                f"the arrays would take {self.total_bytes / 2**20:.0f} MiB once loaded; expected "
                f"at most {MAX_ARRAY_BYTES / 2**20:.0f} MiB (a damaged or crafted file?)",
            )

    def read_all(self) -> dict[str, NDArray[Any]]:
        files = set(self.data.files)
        missing = [k for k in _REQUIRED if k not in files]
        if missing:
            raise TrajectoryError(f"{self.path}: missing array(s) {missing}; found {sorted(files)}")
        keys = [k for k in _ARRAY_SPECS if k in files]
        for key in keys:  # every header first: nothing is allocated before all are bounded
            self._check(key)
        out: dict[str, NDArray[Any]] = {}
        for key in keys:
            try:
                out[key] = np.asarray(self.data[key])
            except Exception as exc:  # truncated or corrupt member data
                raise self._fail(key, f"unreadable ({exc})") from None
        if out["t"].shape[0] < 1:
            raise self._fail("t", "expected at least one frame, found none")
        ids = out["servo_ids"]
        if ids.size and (ids.min() < 0 or ids.max() > 252):
            raise self._fail("servo_ids", f"expected IDs in 0..252, found {ids.tolist()}")
        return out


def _parse_header(path: Path, raw: NDArray[Any]) -> dict[str, Any]:
    text = str(raw)
    if len(text.encode("utf-8", "surrogatepass")) > MAX_HEADER_BYTES:
        raise TrajectoryError(f"{path}: header_json is longer than {MAX_HEADER_BYTES} bytes")
    try:
        header = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise TrajectoryError(f"{path}: header_json is not valid JSON: {exc}") from None
    if not isinstance(header, dict):
        raise TrajectoryError(
            f"{path}: header_json: expected a JSON object, found a JSON {type(header).__name__}"
        )
    version = header.get("format_version")
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise TrajectoryError(
            f"{path}: header 'format_version': expected {FORMAT_VERSION}, found {version!r}"
            + (" (written by a newer dexbot?)" if isinstance(version, int) else "")
        )
    for key in ("hand", "hand_digest", "hand_folder"):
        if key in header and not isinstance(header[key], str):
            raise TrajectoryError(
                f"{path}: header {key!r}: expected text, found {type(header[key]).__name__} "
                f"{header[key]!r}"
            )
    files = header.get("hand_files")
    if files is not None and not (
        isinstance(files, dict)
        and all(isinstance(v, dict) and isinstance(v.get("sha256"), str) for v in files.values())
    ):
        raise TrajectoryError(
            f"{path}: header 'hand_files': expected {{role: {{file, sha256}}}}, found {files!r}"
        )
    return header


def _check_duration(path: Path, t: NDArray[np.float64]) -> None:
    finite = t[np.isfinite(t)]
    if finite.size and float(finite.max() - finite.min()) > MAX_DURATION_S:
        raise TrajectoryError(
            f"{path}: array 't' spans {float(finite.max() - finite.min()):.6g} s; expected at "
            f"most {MAX_DURATION_S:g} s (split a longer plan)"
        )


# ---------------------------------------------------------------------------------------------
# The hand a plan was made for
# ---------------------------------------------------------------------------------------------
def hand_file_digests(hand: Any) -> dict[str, dict[str, str]]:
    """{"urdf": {"file", "sha256"}, "servo_map": {...}}: the digest of each file of a hand's
    description (recorded in a plan beside `Hand.description_digest`, so that a refusal can
    say which file differs)."""
    out = {}
    for role, file in (("urdf", hand.urdf.path), ("servo_map", hand.servo_map.path)):
        data = Path(file).read_bytes()
        out[role] = {"file": Path(file).name, "sha256": hashlib.sha256(data).hexdigest()}
    return out


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer, np.floating)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
