"""The bridge's messages: what a client sends (`Target`) and what the bridge publishes (`State`,
`End`), versioned, as one UTF-8 JSON object per ZeroMQ frame (any language can speak them).

    {"v": 1, "type": "target", "seq": 17, "t_send_s": 1766412345.1234,
     "q_rad": {"1": 0.6, "5": 0.4},            # by joint name (a subset) or a list in servo order
     "tau_Nm": [0.0, ...], "qd_rad_s": {...}}   # optional, the same two forms

SI units throughout, each in its key. `t_send_s` is the sender's `time.time()` [s] (the bridge
measures latency against its own `time.time()`: exact on one host, as good as the clocks'
synchronisation across hosts). `seq` is a non-negative integer that grows with each target
(a target older than the newest one used is refused as out of order).

A target by joint name may name any subset of the hand's joints: the others keep their
previous target (at first, the pose the hand was in). A list gives every joint, in servo order
(ascending servo ID, `State.joint_names`). Torques [N·m] are realised as `dexbot play` realises
planned torques (`dexbot.driver.torque`; mode 5: a goal-position offset u/k and a goal-current
cap); omitted: zero. The velocity feed-forward [rad/s] goes to the same realisation as a plan's
q̇ (the current cap's speed floor in mode 5, damping in current mode); omitted: zero.

Decoding is strict: a message that is not a JSON object of this version and type, has a key it
should not, a value of the wrong type, a NaN or infinity, an unknown joint or the wrong number
of values is refused with one line (`MessageError`) saying what was expected and what was
found; nothing of it reaches the hand. Limits are not checked here (the bridge does that, against
the hand it drives): decoding needs only the joint names.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import DexbotError

FloatArray = NDArray[np.float64]

VERSION = 1
"""The message format's version (the "v" of every message)."""
MAX_MESSAGE_BYTES = 65536
"""The longest message the bridge accepts [B] (the transport drops longer ones unread)."""
MAX_JOINTS = 64
"""The most joints a message may carry (the driver's limit for a hand)."""

JointValues = Mapping[str, float] | Sequence[float]


class MessageError(DexbotError, ValueError):
    """A message that cannot be used: the one-line reason says what was expected and found."""


# ---------------------------------------------------------------------------------------------
# Target: client -> bridge
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """One target, as a client sends it (see the module docstring for the fields' meaning).

    q_rad [rad], tau_Nm [N·m], qd_rad_s [rad/s]: a mapping joint name → value (a subset of the
    joints) or a sequence in servo order; seq: sequence number (≥ 0, growing); t_send_s: the
    sender's time.time() when it sent the target [s].
    """

    q_rad: JointValues
    seq: int
    t_send_s: float
    tau_Nm: JointValues | None = None
    qd_rad_s: JointValues | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "v": VERSION,
            "type": "target",
            "seq": int(self.seq),
            "t_send_s": float(self.t_send_s),
            "q_rad": _values_json(self.q_rad),
        }
        if self.tau_Nm is not None:
            out["tau_Nm"] = _values_json(self.tau_Nm)
        if self.qd_rad_s is not None:
            out["qd_rad_s"] = _values_json(self.qd_rad_s)
        return out

    def encode(self) -> bytes:
        """The message's bytes (one ZeroMQ frame)."""
        return _dumps(self.to_json())


TARGET_KEYS = ("v", "type", "seq", "t_send_s", "q_rad", "tau_Nm", "qd_rad_s")
_TARGET_REQUIRED = ("v", "type", "seq", "t_send_s", "q_rad")
_JOINT_KEYS = (("q_rad", "rad"), ("tau_Nm", "N·m"), ("qd_rad_s", "rad/s"))


@dataclass(frozen=True)
class JointTarget:
    """A decoded target in the hand's servo order.

    q_rad [rad] has NaN where the message did not name the joint (`given` False: keep the
    previous target); tau_Nm [N·m] and qd_rad_s [rad/s] likewise (None: the message had none,
    i.e. zero for every joint).
    """

    seq: int
    t_send_s: float
    q_rad: FloatArray
    given: NDArray[np.bool_]
    tau_Nm: FloatArray | None = None
    tau_given: NDArray[np.bool_] | None = None
    qd_rad_s: FloatArray | None = None
    qd_given: NDArray[np.bool_] | None = None


class TargetDecoder:
    """Decodes target messages for one hand's joints (names in servo order)."""

    def __init__(self, joint_names: Sequence[str]):
        self.joint_names = [str(n) for n in joint_names]
        if not 0 < len(self.joint_names) <= MAX_JOINTS:
            raise MessageError(
                f"TargetDecoder: expected 1..{MAX_JOINTS} joint names, found "
                f"{len(self.joint_names)}"
            )
        self.index = {name: j for j, name in enumerate(self.joint_names)}
        if len(self.index) != len(self.joint_names):
            raise MessageError(f"TargetDecoder: duplicated joint names in {self.joint_names}")

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def decode(self, data: bytes) -> JointTarget:
        """A target message's bytes → `JointTarget`; MessageError (one line) if unusable."""
        obj = _loads(data, "target")
        return self.from_json(obj)

    def from_json(self, obj: Any) -> JointTarget:
        """A parsed target message (a dict) → `JointTarget`; MessageError if unusable."""
        _check_header(obj, "target", TARGET_KEYS, _TARGET_REQUIRED)
        seq = obj["seq"]
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 2**63:
            raise MessageError(
                f"target: 'seq' expected an integer in [0, 2**63), found {_show(seq)}"
            )
        t_send = _number(obj["t_send_s"], "target: 't_send_s' [s]")
        q, given = self._joints(obj["q_rad"], "q_rad", "rad")
        out: dict[str, Any] = {}
        for key, unit in _JOINT_KEYS[1:]:
            value = obj.get(key)
            if value is not None:
                out[key], out[key.split("_")[0] + "_given"] = self._joints(value, key, unit)
        return JointTarget(seq=seq, t_send_s=t_send, q_rad=q, given=given, **out)

    def _joints(self, value: Any, key: str, unit: str) -> tuple[FloatArray, NDArray[np.bool_]]:
        n = self.n
        out = np.full(n, np.nan)
        given = np.zeros(n, dtype=bool)
        if isinstance(value, dict):
            if not value:
                raise MessageError(
                    f"target: '{key}' is an empty mapping; expected joint name → {unit} for "
                    "one or more joints"
                )
            for name, v in value.items():
                j = self.index.get(name)
                if j is None:
                    raise MessageError(
                        f"target: '{key}' names joint {name!r}, unknown to this hand; its "
                        f"joints are {self.joint_names}"
                    )
                out[j] = _number(v, f"target: '{key}' of joint {name!r} [{unit}]")
                given[j] = True
            return out, given
        if isinstance(value, list):
            if len(value) != n:
                raise MessageError(
                    f"target: '{key}' has {len(value)} values; expected {n} (one per servo, "
                    f"in servo order {self.joint_names}) or a mapping joint name → {unit}"
                )
            for j, v in enumerate(value):
                out[j] = _number(v, f"target: '{key}' of joint {self.joint_names[j]!r} [{unit}]")
            given[:] = True
            return out, given
        raise MessageError(
            f"target: '{key}' expected a list of {n} numbers [{unit}] in servo order or a "
            f"mapping joint name → {unit}, found {_show(value)}"
        )


def decode_target(data: bytes, joint_names: Sequence[str]) -> JointTarget:
    """A target message's bytes → `JointTarget` for a hand with `joint_names` (servo order)."""
    return TargetDecoder(joint_names).decode(data)


# ---------------------------------------------------------------------------------------------
# State and End: bridge -> clients
# ---------------------------------------------------------------------------------------------
STATUSES = ("waiting", "ramping", "tracking", "stale", "ending")
"""What the bridge does with the targets this cycle: "waiting" (no target yet: holding the pose
the hand was in), "ramping" (approaching a far target), "tracking" (following the newest
target), "stale" (no target for the input timeout: holding), "ending" (the safe end)."""


@dataclass(frozen=True)
class State:
    """What the bridge publishes after every cycle (arrays in servo order, `joint_names`).

    cycle: the driver's cycle number; phase: the driver's phase ("probe", "ramp_in", "play",
    "ramp_out", "hold"); status: one of STATUSES; t_s: the bridge's clock since start [s];
    t_wall_s: time.time() at publication [s]; q_rad [rad], qd_rad_s [rad/s], i_A [A]: measured
    (None where this cycle's read failed); q_cmd_rad [rad], i_cmd_A [A]: the command sent after
    the limiter (None where nothing was sent); target_seq / target_t_send_s: the newest target
    the command came from (None before the first); t_write_s: time.time() just after this
    cycle's SYNC WRITE [s]; limited: joint name → what was limited ("position", "step",
    "current", "velocity", "torque", "nan"), on the target and on the command; faults: one line
    each, this cycle; rejected: one line per message refused since the last state;
    skipped: targets sent but never used (superseded by a newer one before a cycle took it,
    by the sequence numbers); input_age_s: time since the newest target arrived [s].
    """

    cycle: int
    phase: str
    status: str
    t_s: float
    t_wall_s: float
    joint_names: tuple[str, ...]
    q_rad: tuple[float, ...] | None
    qd_rad_s: tuple[float, ...] | None
    i_A: tuple[float, ...] | None
    q_cmd_rad: tuple[float, ...] | None
    i_cmd_A: tuple[float, ...] | None
    target_seq: int | None = None
    target_t_send_s: float | None = None
    t_write_s: float | None = None
    limited: dict[str, str] = field(default_factory=dict)
    faults: tuple[str, ...] = ()
    rejected: tuple[str, ...] = ()
    skipped: int = 0
    input_age_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"v": VERSION, "type": "state", **_fields_json(self)}

    def encode(self) -> bytes:
        return _dumps(self.to_json())

    def positions(self) -> dict[str, float]:
        """Measured position [rad] by joint name (empty where the read failed)."""
        if self.q_rad is None:
            return {}
        return dict(zip(self.joint_names, self.q_rad, strict=True))


@dataclass(frozen=True)
class End:
    """The bridge's last message: how the run ended (the same record as its log's end and its
    exit status). reason: "completed", "interrupted", "refused" or "fault"; message: the status
    line; torque_off: confirmed by read-back; log_path: the cycle log (None: none written)."""

    reason: str
    message: str
    exit_status: int
    torque_off: bool
    log_path: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"v": VERSION, "type": "end", **_fields_json(self)}

    def encode(self) -> bytes:
        return _dumps(self.to_json())


_STATE_KEYS = tuple(State.__dataclass_fields__)
_END_KEYS = tuple(End.__dataclass_fields__)


def decode_published(data: bytes) -> State | End:
    """A message the bridge published (`State` or `End`) from its bytes; MessageError if not."""
    obj = _loads(data, "published message")
    if not isinstance(obj, dict):
        raise MessageError(f"published message: expected a JSON object, found {_show(obj)}")
    kind = obj.get("type")
    if kind == "state":
        _check_header(obj, "state", ("v", "type", *_STATE_KEYS), ("v", "type", *_STATE_KEYS[:11]))
        values = {k: obj[k] for k in _STATE_KEYS if k in obj}
        for key in ("joint_names", "q_rad", "qd_rad_s", "i_A", "q_cmd_rad", "i_cmd_A"):
            if values.get(key) is not None:
                values[key] = tuple(_nan(v) for v in values[key])
        values["faults"] = tuple(values.get("faults", ()))
        values["rejected"] = tuple(values.get("rejected", ()))
        return State(**values)
    if kind == "end":
        _check_header(obj, "end", ("v", "type", *_END_KEYS), ("v", "type", *_END_KEYS[:4]))
        return End(**{k: obj[k] for k in _END_KEYS if k in obj})
    raise MessageError(f"published message: 'type' expected 'state' or 'end', found {_show(kind)}")


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise MessageError(f"key {key!r} appears twice in one object; expected it once")
        out[key] = value
    return out


def _loads(data: bytes, what: str) -> Any:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError(f"{what}: expected bytes, found {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise MessageError(f"{what}: {len(data)} bytes; expected at most {MAX_MESSAGE_BYTES} bytes")
    try:
        text = bytes(data).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageError(f"{what}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except MessageError as exc:
        raise MessageError(f"{what}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise MessageError(
            f"{what}: not JSON ({exc.msg} at line {exc.lineno} column {exc.colno}); expected "
            "one JSON object per message"
        ) from None
    except RecursionError:
        raise MessageError(f"{what}: JSON nested too deeply; expected a flat object") from None
    except ValueError as exc:  # e.g. an integer longer than Python converts (4300 digits)
        raise MessageError(f"{what}: unreadable JSON value ({exc}); expected numbers") from None


def _check_header(obj: Any, kind: str, allowed: Sequence[str], required: Sequence[str]) -> None:
    if not isinstance(obj, dict):
        raise MessageError(f"{kind}: expected a JSON object, found {_show(obj)}")
    version = obj.get("v")
    if version != VERSION or isinstance(version, bool):
        raise MessageError(
            f"{kind}: message version {_show(version)} ('v'); this bridge speaks version {VERSION}"
        )
    if obj.get("type") != kind:
        raise MessageError(f"{kind}: 'type' expected {kind!r}, found {_show(obj.get('type'))}")
    unknown = [k for k in obj if k not in allowed]
    if unknown:
        raise MessageError(f"{kind}: unknown key(s) {unknown}; expected only {list(allowed)}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise MessageError(f"{kind}: missing key(s) {missing}; expected {list(required)}")


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError(f"{what}: expected a number, found {_show(value)}")
    x = float(value) if not isinstance(value, int) or abs(value) < 2**1023 else math.inf
    if not math.isfinite(x):
        raise MessageError(f"{what}: expected a finite number, found {_show(value)}")
    return x


def _show(value: Any) -> str:
    """A short description of a found value, for error messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, int):
        text = str(value) if abs(value) < 10**30 else f"an integer of {len(str(abs(value)))} digits"
        return text
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, str):
        return f"string {value[:40]!r}" + ("…" if len(value) > 40 else "")
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return f"an object with keys {list(value)[:8]}"
    return type(value).__name__


def _values_json(values: JointValues) -> Any:
    if isinstance(values, Mapping):
        return {str(k): float(v) for k, v in values.items()}
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]


def _json_value(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, tuple):
        return [_json_value(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_value(v) for k, v in value.items()}
    return value


def _fields_json(obj: Any) -> dict[str, Any]:
    return {k: _json_value(getattr(obj, k)) for k in obj.__dataclass_fields__}


def _nan(value: Any) -> Any:
    return math.nan if value is None else value


def joint_tuple(values: FloatArray | None) -> tuple[float, ...] | None:
    """An array as the tuple a `State` holds (None stays None; non-finite values stay NaN and
    go out as JSON null)."""
    if values is None:
        return None
    return tuple(float(v) for v in values)
