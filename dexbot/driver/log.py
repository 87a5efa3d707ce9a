"""The playback log: every cycle, commanded and measured per servo, written as it happens.

File layout (little-endian):
    b"DEXLOG1\\n"
    header: one line of JSON (hand, joints, servo IDs, rate, bus, configuration, limits, the
            numpy description of the cycle record), then b"\\n"
    frames: [kind: u8][length: u32][payload]
        kind 1: one cycle, a record of `cycle_dtype(n)` (SI units, see below)
        kind 2: one event, UTF-8 JSON {"t_s", "cycle", "level", "kind", "message", ...}
Every frame is in the file (the kernel's page cache, through a shared memory map) when the
call that writes it returns, without a system call per cycle, so a crash, a kill or an
unplugged cable loses at most the cycle in progress; the reader reports a truncated last frame
(or the zeros allocated past the last frame of a run that never closed its log) instead of
failing. The file is created by the first frame: a run that never opened its port leaves no
log. The last event of a complete log has kind "end": the run's status line (`message`), its
`reason`, `exit_status`, `torque_off` and `stats`.

Cycle record fields: cycle, phase (see PHASES), flags (FLAG_*), t_plan_s [s] (trajectory time),
t_s [s] (host time since start), period_s [s] (since the previous cycle's start), busy_s [s]
(this cycle's work), per servo: q_ref_rad (planned, behind the goal sent this cycle),
q_track_rad (planned, behind the goals in force when the read-back was taken: what the tracking
check compares q_rad with), q_cmd_rad and i_cmd_A (sent), q_rad, qd_rad_s, i_A (read back),
hw_error, temperature_C, voltage_V, limited (limiter acted). Version 1 logs lack q_track_rad.

`RunStats` is the one computation of a run's statistics from its cycle records: playback feeds
it each record as it writes it, `summarise` feeds it the records read back, so the summary
printed at the end of a run and the summary of its log are the same numbers.
"""

from __future__ import annotations

import dataclasses
import enum
import io
import json
import math
import mmap
import os
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import ConfigError

MAGIC = b"DEXLOG1\n"
KIND_CYCLE = 1
KIND_EVENT = 2
_FRAME = struct.Struct("<BI")
_LENGTH = struct.Struct("<I")

PHASES = ("probe", "ramp_in", "play", "ramp_out", "hold")
PHASE_INDEX = {name: i for i, name in enumerate(PHASES)}
FLAG_COMM_OK = 1
FLAG_DEADLINE_MISS = 2
FLAG_LIMITED = 4


LOG_VERSION = 2
MAX_EVENT_BYTES = 2**20
"""Longest event frame a log may hold [B] (a longer one is corruption, not a cut)."""
_REQUIRED_FIELDS = ("cycle", "phase", "flags", "t_plan_s", "t_s", "period_s", "q_ref_rad", "q_rad")


def cycle_dtype(n: int) -> np.dtype:
    """The numpy dtype of one cycle record for `n` servos."""
    f4 = ("<f4", (n,))
    return np.dtype(
        [
            ("cycle", "<u4"),
            ("phase", "u1"),
            ("flags", "u1"),
            ("t_plan_s", "<f8"),
            ("t_s", "<f8"),
            ("period_s", "<f4"),
            ("busy_s", "<f4"),
            ("q_ref_rad", *f4),
            ("q_track_rad", *f4),
            ("q_cmd_rad", *f4),
            ("i_cmd_A", *f4),
            ("q_rad", *f4),
            ("qd_rad_s", *f4),
            ("i_A", *f4),
            ("hw_error", "u1", (n,)),
            ("temperature_C", *f4),
            ("voltage_V", *f4),
            ("limited", "u1", (n,)),
        ]
    )


CHUNK_BYTES = 1 << 20
"""File space a log maps at a time [B] (about 1400 cycles of 16 servos); allocated on the disk
(posix_fallocate) before it is mapped, so a full disk is an OSError there, never a SIGBUS."""


class CycleLog:
    """Writes a playback log; each cycle and event is in the file when the call returns.

    Frames go into a shared memory map of the file (the kernel's page cache): no system call
    per cycle, and a crash, a kill or an unplugged cable still loses at most the frame in
    progress, since the page cache belongs to the kernel, not to the process. A frame's kind
    byte is written last, so a reader never takes a half-written frame for a whole one; the
    file is mapped in chunks of CHUNK_BYTES allocated ahead (zeros past the last frame until
    `close()`, which cuts the file to its frames and syncs it to the disk; a reader stops at
    the first zero kind byte). The file is created (and the header written) by the first
    `event` or `write_cycle`, so a log that is never written leaves no file; `discard()`
    removes one that should not stay."""

    def __init__(self, path: str | Path, header: dict[str, Any]):
        self.path = Path(path)
        n = len(header["joint_names"])
        self.dtype = cycle_dtype(n)
        self._record = np.zeros((), dtype=self.dtype)
        self._header = {
            "format": "dexbot playback log",
            "version": LOG_VERSION,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            **header,
            "record_dtype": self.dtype.descr,
        }
        self._fh: io.RawIOBase | None = None
        self._closed = False
        self._map: mmap.mmap | None = None
        self._map_base = 0  # file offset of the map's first byte
        self._map_end = 0  # file offset just past the map
        self._allocated = 0  # file bytes allocated on the disk
        self._pos = 0  # file offset of the next frame
        self.cycles = 0
        self.t0 = time.perf_counter()

    @property
    def record(self) -> np.ndarray:
        """The record to fill for the next `write_cycle()` (a 0-d structured array)."""
        return self._record

    @property
    def created(self) -> bool:
        """True once the file exists (something was written)."""
        return self._fh is not None or (self._closed and self.path.exists())

    def _open(self) -> io.RawIOBase:
        if self._closed:
            raise ConfigError(f"log {self.path} is closed")
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "wb+", buffering=0)  # noqa: SIM115
            head = json.dumps(self._header, default=_json_default).encode()
            data = memoryview(MAGIC + head + b"\n")
            while data:
                written = self._fh.write(data)
                if written is None:
                    raise OSError(f"could not write to {self.path}")
                data = data[written:]
            self._pos = self._allocated = self._fh.tell()
        return self._fh

    def _room(self, size: int) -> tuple[mmap.mmap, int]:
        """The map and the offset in it where the next `size` bytes go (mapping the next chunk
        of the file, allocated first, when the current one is full)."""
        fh = self._open()
        if self._map is None or self._pos + size > self._map_end:
            if self._map is not None:
                self._map.close()
                self._map = None
            base = self._pos - self._pos % mmap.ALLOCATIONGRANULARITY
            end = base + max(
                CHUNK_BYTES, -(-(self._pos + size - base) // CHUNK_BYTES) * CHUNK_BYTES
            )
            if end > self._allocated:
                _allocate(fh.fileno(), self._allocated, end - self._allocated)
                self._allocated = end
            self._map = mmap.mmap(fh.fileno(), end - base, flags=_MAP_FLAGS, offset=base)
            self._map_base, self._map_end = base, end
        return self._map, self._pos - self._map_base

    def _frame(self, kind: int, payload: Any, size: int) -> None:
        """Append one frame: length and payload first, the kind byte last."""
        mm, off = self._room(_FRAME.size + size)
        mm[off + _FRAME.size : off + _FRAME.size + size] = payload
        _LENGTH.pack_into(mm, off + 1, size)
        mm[off] = kind
        self._pos += _FRAME.size + size

    def write_cycle(self) -> None:
        """Append the current `record`."""
        self.write_records(self._record.tobytes())

    def write_records(self, data: Any) -> None:
        """Append one cycle record given as its bytes (anything with the buffer protocol, e.g.
        a row of a uint8 view of a record array)."""
        size = self.dtype.itemsize
        if memoryview(data).nbytes != size:
            raise ConfigError(
                f"log {self.path}: a cycle record of {memoryview(data).nbytes} bytes; expected "
                f"{size}"
            )
        self._frame(KIND_CYCLE, data, size)
        self.cycles += 1

    def event(self, kind: str, message: str, level: str = "info", **data: Any) -> None:
        """Append an event (a phase change, a warning, a fault, the end)."""
        entry = {
            "t_s": time.perf_counter() - self.t0,
            "cycle": self.cycles,
            "level": level,
            "kind": kind,
            "message": message,
            **data,
        }
        payload = json.dumps(entry, default=_json_default).encode()
        self._frame(KIND_EVENT, payload, len(payload))

    def close(self) -> None:
        """Cut the file to its frames, sync it to the disk and close (nothing happens to a log
        never written)."""
        self._closed = True
        if self._map is not None:
            self._map.close()
            self._map = None
        if self._fh is not None:
            try:
                os.ftruncate(self._fh.fileno(), self._pos)
                os.fsync(self._fh.fileno())
            finally:
                self._fh.close()
                self._fh = None

    def discard(self) -> None:
        """Close, and remove the file if one was written."""
        had_file = self._fh is not None
        self.close()
        if had_file:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> CycleLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_MAP_FLAGS = mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0)
"""Shared with the page cache; populated when mapped (no page fault inside a cycle)."""


def _allocate(fd: int, offset: int, length: int) -> None:
    """Allocate file space on the disk (OSError, e.g. ENOSPC, if there is none)."""
    if hasattr(os, "posix_fallocate"):
        os.posix_fallocate(fd, offset, length)
    else:  # no fallocate (macOS): a sparse extension
        os.ftruncate(fd, offset + length)


@dataclass
class PlaybackLog:
    """A log read back: its header, the cycles as a structured array, the events."""

    path: Path
    header: dict[str, Any]
    cycles: NDArray[Any]
    events: list[dict[str, Any]] = field(default_factory=list)
    truncated_bytes: int = 0

    @property
    def complete(self) -> bool:
        """True if the run wrote its end event (False after a crash or a kill)."""
        return any(e.get("kind") == "end" for e in self.events)

    @property
    def end(self) -> dict[str, Any] | None:
        for e in reversed(self.events):
            if e.get("kind") == "end":
                return e
        return None


def read_log(path: str | Path) -> PlaybackLog:
    """Read a playback log; a truncated last frame is counted, not an error. Anything else
    amiss (not a log, a header without `record_dtype`, a corrupt frame) is a ConfigError that
    names the file, the place and what was expected."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"Playback log not found: {path}")
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise ConfigError(
            f"{path} is not a dexbot playback log: expected it to start with {MAGIC!r}, "
            f"found {data[: len(MAGIC)]!r}"
        )
    end = data.find(b"\n", len(MAGIC))
    if end < 0:
        raise ConfigError(f"{path}: the header line is incomplete (the run died at start?)")
    try:
        header = json.loads(data[len(MAGIC) : end])
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ConfigError(f"{path}: the header is not valid JSON: {exc}") from None
    if not isinstance(header, dict):
        raise ConfigError(f"{path}: header: expected a JSON object, found {type(header).__name__}")
    dtype = _record_dtype(path, header)
    pos = end + 1
    chunks: list[bytes] = []
    events: list[dict[str, Any]] = []
    truncated = 0
    while pos < len(data):
        if pos + _FRAME.size > len(data):
            truncated = len(data) - pos
            break
        kind, length = _FRAME.unpack_from(data, pos)
        start = pos + _FRAME.size
        if kind == 0:  # space allocated ahead by a run that never closed its log
            tail = data[pos:].rstrip(b"\0")
            truncated = len(tail)  # a frame in progress (its kind byte comes last)
            break
        if kind not in (KIND_CYCLE, KIND_EVENT):
            raise ConfigError(f"{path}: unknown frame kind {kind} at byte {pos}; expected 1 or 2")
        limit = dtype.itemsize if kind == KIND_CYCLE else MAX_EVENT_BYTES
        if (kind == KIND_CYCLE and length != dtype.itemsize) or length > limit:
            raise ConfigError(
                f"{path}: a {'cycle' if kind == KIND_CYCLE else 'event'} frame at byte {pos} "
                f"says {length} bytes, expected "
                + (f"{dtype.itemsize}" if kind == KIND_CYCLE else f"at most {limit}")
                + " (a corrupt frame)"
            )
        if start + length > len(data):
            truncated = len(data) - pos
            break
        payload = data[start : start + length]
        if kind == KIND_CYCLE:
            chunks.append(payload)
        else:
            try:
                event = json.loads(payload)
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
                raise ConfigError(
                    f"{path}: the event frame at byte {pos} is not valid JSON ({exc}); expected "
                    "a JSON object (a corrupt frame)"
                ) from None
            if not isinstance(event, dict):
                raise ConfigError(
                    f"{path}: the event frame at byte {pos}: expected a JSON object, found "
                    f"{type(event).__name__}"
                )
            events.append(event)
        pos = start + length
    cycles = np.frombuffer(b"".join(chunks), dtype=dtype) if chunks else np.zeros(0, dtype)
    return PlaybackLog(
        path=path, header=header, cycles=cycles, events=events, truncated_bytes=truncated
    )


def _record_dtype(path: Path, header: dict[str, Any]) -> np.dtype:
    """The cycle record's dtype from the header's `record_dtype` (checked)."""
    descr = header.get("record_dtype")
    if not isinstance(descr, list) or not descr:
        raise ConfigError(
            f"{path}: header 'record_dtype': expected the numpy description of the cycle record "
            f"(a list of [name, type(, shape)]), found {type(descr).__name__}"
        )
    try:
        dtype = np.dtype([tuple(x) if len(x) == 2 else (x[0], x[1], tuple(x[2])) for x in descr])
    except (TypeError, ValueError, IndexError) as exc:
        raise ConfigError(
            f"{path}: header 'record_dtype' is not a numpy record description: {exc}"
        ) from None
    missing = [f for f in _REQUIRED_FIELDS if f not in (dtype.names or ())]
    if dtype.hasobject or missing or dtype.itemsize > 2**20:
        raise ConfigError(
            f"{path}: header 'record_dtype': expected a record of plain numbers with fields "
            f"{list(_REQUIRED_FIELDS)}; missing {missing}"
            + (", holds Python objects" if dtype.hasobject else "")
        )
    return dtype


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, enum.Enum):
        return obj.name.lower()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# ---------------------------------------------------------------------------------------------
# Statistics and summary
# ---------------------------------------------------------------------------------------------
def period_stats(periods_s: NDArray[Any]) -> dict[str, float]:
    """p50, p99 and max of cycle periods [s] (NaN where there are none)."""
    p = np.asarray(periods_s, dtype=float)
    p = p[np.isfinite(p) & (p > 0)]
    if p.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "p50": float(np.percentile(p, 50)),
        "p99": float(np.percentile(p, 99)),
        "max": float(p.max()),
    }


_PROBE = PHASE_INDEX["probe"]
_PLAY = PHASE_INDEX["play"]


class RunStats:
    """A run's statistics, accumulated from its cycle records (arrays of `cycle_dtype`).

    Playback adds each record as it is written and `summarise` adds those of a log, so both
    give the same numbers. Definitions: deadline misses count every cycle after the rate
    probe; the period statistics are those of the play phase (from its second cycle on); the
    tracking error is |q_rad − q_track_rad| (the check playback applies) on every cycle with a
    read-back; cycles without read-back are the communication errors.
    """

    def __init__(self, joint_names: list[str]):
        self.joint_names = list(joint_names)
        n = len(self.joint_names)
        self.cycles = 0
        self.phase_cycles = np.zeros(len(PHASES), dtype=np.int64)
        self.deadline_misses = 0
        self.cycles_without_readback = 0
        self._periods: list[NDArray[Any]] = []
        self.max_tracking_error_rad = 0.0
        self.max_tracking_joint: int | None = None
        self.max_tracking_t_s = float("nan")
        self.max_tracking_phase: str | None = None
        self.limited = np.zeros(n, dtype=np.int64)
        self.max_current_A = np.full(n, -np.inf)
        self.max_temperature_C = -np.inf
        self.voltage_V = [np.inf, -np.inf]
        self.hardware_error_cycles = 0

    def add(self, records: NDArray[Any]) -> None:
        """Account for a 1-d array of cycle records."""
        if not len(records):
            return
        phase = records["phase"]
        flags = records["flags"]
        first_play = self.phase_cycles[_PLAY] == 0
        self.cycles += len(records)
        self.phase_cycles += np.bincount(phase, minlength=len(PHASES))[: len(PHASES)]
        self.deadline_misses += int(
            np.count_nonzero((flags & FLAG_DEADLINE_MISS != 0) & (phase != _PROBE))
        )
        ok = (flags & FLAG_COMM_OK) != 0
        self.cycles_without_readback += int(len(records) - np.count_nonzero(ok))
        play = phase == _PLAY
        if play.any():
            periods = records["period_s"][play]
            self._periods.append(periods[1:] if first_play else periods)
        if ok.any():
            seen = records[ok]
            ref = seen["q_track_rad"] if "q_track_rad" in (seen.dtype.names or ()) else None
            if ref is None:
                ref = seen["q_ref_rad"]
            err = np.abs(seen["q_rad"] - ref)
            err = np.where(np.isfinite(err), err, 0.0)
            k, j = np.unravel_index(int(np.argmax(err)), err.shape)
            if err[k, j] > self.max_tracking_error_rad:
                self.max_tracking_error_rad = float(err[k, j])
                self.max_tracking_joint = int(j)
                self.max_tracking_t_s = float(seen["t_plan_s"][k])
                self.max_tracking_phase = PHASES[int(seen["phase"][k])]
            names = seen.dtype.names or ()
            if "i_A" in names:
                np.fmax(self.max_current_A, np.abs(seen["i_A"]).max(axis=0), out=self.max_current_A)
            if "temperature_C" in names:
                temp = seen["temperature_C"]
                if np.isfinite(temp).any():
                    self.max_temperature_C = max(self.max_temperature_C, float(np.nanmax(temp)))
            if "voltage_V" in names:
                volt = seen["voltage_V"]
                if np.isfinite(volt).any():
                    self.voltage_V[0] = min(self.voltage_V[0], float(np.nanmin(volt)))
                    self.voltage_V[1] = max(self.voltage_V[1], float(np.nanmax(volt)))
            if "hw_error" in names:
                self.hardware_error_cycles += int(np.count_nonzero(seen["hw_error"].any(axis=1)))
        if "limited" in (records.dtype.names or ()):
            self.limited += records["limited"].astype(np.int64).sum(axis=0)

    @property
    def play_periods_s(self) -> NDArray[Any]:
        return np.concatenate(self._periods) if self._periods else np.zeros(0, dtype=np.float32)

    def period(self) -> dict[str, float]:
        """p50, p99, max of the play phase's periods [s]."""
        return period_stats(self.play_periods_s)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (for the log's end record)."""
        names = self.joint_names
        current = np.where(np.isfinite(self.max_current_A), self.max_current_A, np.nan)
        jc = int(np.nanargmax(current)) if np.isfinite(current).any() else None
        return {
            "cycles": self.cycles,
            "phases": {p: int(c) for p, c in zip(PHASES, self.phase_cycles, strict=True) if c},
            "deadline_misses": self.deadline_misses,
            "cycles_without_readback": self.cycles_without_readback,
            "period_s": self.period(),
            "max_tracking_error_rad": self.max_tracking_error_rad,
            "max_tracking_joint": (
                names[self.max_tracking_joint] if self.max_tracking_joint is not None else None
            ),
            "max_tracking_t_s": self.max_tracking_t_s,
            "max_tracking_phase": self.max_tracking_phase,
            "limited": {names[j]: int(c) for j, c in enumerate(self.limited) if c},
            "max_current_A": float(current[jc]) if jc is not None else None,
            "max_current_joint": names[jc] if jc is not None else None,
            "max_temperature_C": (
                self.max_temperature_C if np.isfinite(self.max_temperature_C) else None
            ),
            "voltage_V": self.voltage_V if np.isfinite(self.voltage_V[0]) else None,
            "hardware_error_cycles": self.hardware_error_cycles,
        }

    def lines(self, rate_hz: float | None) -> list[str]:
        """The statistics as text: the same lines at the end of a run and in its log summary."""
        out = []
        if not self.cycles:
            return ["no cycle ran (torque never came on)"]
        counts = ", ".join(
            f"{p} {int(c)}" for p, c in zip(PHASES, self.phase_cycles, strict=True) if c
        )
        out.append(f"cycles: {self.cycles} ({counts})")
        st = self.period()
        if math.isfinite(st["p50"]):
            nominal = f" (nominal {1e3 / rate_hz:.3f} ms)" if rate_hz else ""
            out.append(
                f"play period p50 {st['p50'] * 1e3:.3f} ms, p99 {st['p99'] * 1e3:.3f} ms, max "
                f"{st['max'] * 1e3:.3f} ms{nominal}"
            )
        out.append(f"deadline misses: {self.deadline_misses}")
        j = self.max_tracking_joint
        out.append(
            f"largest tracking error: {self.max_tracking_error_rad:.4f} rad"
            + (
                f" (joint {self.joint_names[j]!r} at t={self.max_tracking_t_s:.3f} s, "
                f"{self.max_tracking_phase})"
                if j is not None
                else ""
            )
        )
        out.append(
            f"communication errors (cycles without read-back): {self.cycles_without_readback}"
        )
        out.append(
            "limited commands: "
            + (
                ", ".join(
                    f"{self.joint_names[j]!r}: {int(c)}" for j, c in enumerate(self.limited) if c
                )
                or "none"
            )
        )
        d = self.as_dict()
        if d["max_current_A"] is not None:
            out.append(
                f"largest current: {d['max_current_A']:.3f} A (joint {d['max_current_joint']!r})"
            )
        if d["max_temperature_C"] is not None:
            out.append(f"highest temperature: {d['max_temperature_C']:.0f} °C")
        if d["voltage_V"] is not None:
            out.append(f"input voltage: {d['voltage_V'][0]:.2f}..{d['voltage_V'][1]:.2f} V")
        if self.hardware_error_cycles:
            out.append(f"hardware errors in {self.hardware_error_cycles} cycles")
        return out


def stats_of(log: PlaybackLog) -> RunStats:
    """The `RunStats` of a log's cycle records."""
    names = log.header.get("joint_names")
    if not isinstance(names, list):
        names = [str(j) for j in range(log.cycles["q_rad"].shape[1] if len(log.cycles) else 0)]
    stats = RunStats([str(x) for x in names])
    stats.add(log.cycles)
    return stats


def summarise(log: PlaybackLog) -> str:
    """A human summary of a playback log."""
    h = log.header
    names = h.get("joint_names", [])
    stream: dict[str, Any] = next((e for e in log.events if e.get("kind") == "stream"), {})
    bus: dict[str, Any] = stream.get("bus") or next(
        (e.get("info", {}) for e in log.events if e.get("kind") == "bus"), {}
    )
    if not isinstance(bus, dict):
        bus = {}
    rate = stream.get("rate_hz")
    rate = float(rate) if isinstance(rate, (int, float)) else None
    lines = [
        f"log {log.path}",
        f"  hand {h.get('hand')}, {len(names) if isinstance(names, list) else '?'} servos; "
        f"trajectory {h.get('trajectory')}",
        f"  bus: {bus.get('kind', '?')} on {bus.get('port', '?')} at "
        f"{bus.get('baud_rate_bps', '?')} bps, {bus.get('read_method', '?')}, "
        f"{bus.get('layout', '?')} layout; mode {stream.get('torque_mode', '?')}; "
        + (f"stream rate {rate:.0f} Hz" if rate else "never streamed"),
    ]
    lines += [f"  {line}" for line in stats_of(log).lines(rate)]
    for e in log.events:
        if e.get("level") in ("note", "warning", "error") and e.get("kind") != "end":
            lines.append(f"  {e['level']} (cycle {e.get('cycle')}): {e.get('message')}")
    end = log.end
    if end is None:
        tail = f", {log.truncated_bytes} bytes of a cut-off record" if log.truncated_bytes else ""
        lines.append(f"  INCOMPLETE: no end record (the run was killed or crashed{tail})")
    else:
        status = end.get("exit_status")
        lines.append(
            f"  end: {end.get('message')}"
            + (f" (exit status {status})" if status is not None else "")
        )
    return "\n".join(lines)
