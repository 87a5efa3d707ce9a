"""The `Bus` over dynamixel-sdk 4.1.0: a real hand on USB serial, or the mock bus on a pty.

Connect: open the port at the hand's baud rate; ask for 1 ms USB latency (FTDI latency_timer in
sysfs, else pyserial's low-latency mode; warn where neither applies); ping every servo and check
its model number against the servo map; torque off; then configure each servo (EEPROM only where
the value differs): Status Return Level 2, Return Delay Time, Drive Mode 0 (no reverse, no
time-based profile, no torque-on-by-goal: the servo map's direction/offset are applied here),
Homing Offset 0, Operating Mode, Current Limit, Velocity Limit, Min/Max Position Limit (only
position mode 3 obeys them; in mode 5 the host limiter is the position limit), P/I/D gains,
Profile Velocity/Acceleration 0 (the host streams the trajectory), the Bus Watchdog, and the
indirect addresses that make each cycle one contiguous block per direction:
    write: Goal Current(102) + Goal Position(116)          (6 bytes, mode 5)
    read:  Hardware Error Status(70) + Present Current(126) + Velocity(128, low 16 bits)
           + Position(132) + Input Voltage(144, low byte) + Temperature(146)
           + Bus Watchdog(98)                                                      (12 bytes)
Without indirect addressing ("direct" layout) the write covers 102..119 and the read 126..146;
the hardware error is then read when a status packet carries the Alert bit, and an expired
Bus Watchdog shows only as tracking error.

Per cycle: one SYNC WRITE of the goals and one FAST SYNC READ (0x8A) of the read block; after
`fast_fallback_after` consecutive failures it tries a plain SYNC READ and, if that works, keeps
using it and says so. The SDK's fast-read parser is not used: it ignores each servo's error byte
and raises IndexError on a short reply; this module parses the reply the SDK's `rxPacket`
returns (header and final CRC checked by the SDK; each block's CRC is cumulative, so the final
one covers the whole reply); on a failure it walks the blocks' CRCs to name the corrupt block,
or the servo a cut-short reply stops at. Register reads check the reply's length (the SDK takes
any status packet from the right ID, so a late status would be read as register bytes).
Reads block in the serial driver instead of busy-polling (the SDK opens the port with timeout
0). Timeouts, a documented setting (`SdkBusConfig`): a cycle's read waits `read_timeout_s`
(default 2 × wire time + 2 ms, what a real chain needs) and a register access or ping waits
`packet_timeout_s` (default the SDK's own per-transfer timeout, its wire time + 2 × its 16 ms
LATENCY_TIMER + 2 ms ≈ 34 ms); a mock bus on a loaded host may need more of both
(`dexbot play --packet-timeout-ms`), real servos keep the short defaults.

Exclusive access: the port is locked before it is opened (`dexbot.bus.port_lock`: a lock file
naming the PID, and pyserial's exclusive open), so a second program is refused at once with
"port busy: ... held by PID N", before it sends a byte or changes the port's settings.

Every value written during configuration is range-checked when the bus is made, before any
port is opened (the control table's register size, the e-manual's range of each item:
`REGISTER_RANGES`, the servo's current limit and position range from dexbot's servo tables),
and every configured register is read back once configuration is done: a value the servo did
not keep is an error, never a silent difference from what the torque model assumes.
"""

from __future__ import annotations

import math
import os
import termios
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import serial
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    COMM_TX_FAIL,
    INST_READ,
    PacketHandler,
    PortHandler,
)

from dexbot.bus.base import Bus, BusInfo, Command, Feedback, TorqueMode
from dexbot.bus.codec import RawCodec
from dexbot.bus.guard import CommandGuard
from dexbot.bus.port_lock import PortLock, busy_error
from dexbot.bus.sdk_cycle import (
    INST_SYNC_WRITE,
    FastReadPacket,
    SyncWritePacket,
    byte_table,
    sdk_packet,
    write_all,
)
from dexbot.errors import BusError, BusTimeoutError, ConfigError, PortError, ServoRefusedError
from dexbot.robot import Hand
from dexbot.servo import control_table, servo_spec
from dexbot.servo.control_table import ControlTable
from dexbot.servo.facts import (
    STATUS_ALERT,
    VOLTAGE_UNIT_V,
    WATCHDOG_UNIT_S,
    describe_hardware_error,
)

PROTOCOL_VERSION = 2.0
BITS_PER_BYTE = 10  # start + 8 data + stop
# What a vanished or broken port raises through pyserial (termios.error is no OSError).
_PORT_ERRORS = (serial.SerialException, OSError, termios.error)

# The indirect read block: (register, bytes taken from its low end), in order. Velocity keeps
# its low 16 bits (±32767 × 0.229 rpm, far beyond any servo's speed), the input voltage its low
# byte (≤ 25.5 V, above every X model's range), so the Bus Watchdog fits in the 14 entries.
_READ_ITEMS = (
    ("Hardware Error Status", 1),
    ("Present Current", 2),
    ("Present Velocity", 2),
    ("Present Position", 4),
    ("Present Input Voltage", 1),
    ("Present Temperature", 1),
    ("Bus Watchdog", 1),
)
_INDIRECT_READ_DTYPE = np.dtype(
    [
        ("hw", "u1"),
        ("cur", "<i2"),
        ("vel", "<i2"),
        ("pos", "<i4"),
        ("volt", "u1"),
        ("temp", "u1"),
        ("wdog", "i1"),
    ]
)
_DIRECT_READ_START = "Present Current"  # 126..146

REGISTER_RANGES: dict[str, tuple[int, int]] = {
    "Return Delay Time": (0, 254),
    "Drive Mode": (0, 13),
    "Homing Offset": (-1_044_479, 1_044_479),
    "Position P Gain": (0, 16_383),
    "Position I Gain": (0, 16_383),
    "Position D Gain": (0, 16_383),
    "Profile Acceleration": (0, 32_767),
    "Profile Velocity": (0, 32_767),
    "Bus Watchdog": (0, 127),
    "Status Return Level": (0, 2),
    "Torque Enable": (0, 1),
}
"""Ranges of the registers the driver configures, as the X-series e-manual control tables give
them (ROBOTIS e-manual, XC330-M288 / XM430-W350 control tables; the same for every X model).
dynamixel-sdk's tables hold no ranges; these belong with the servo tables (dexbot/servo) once
they carry ranges. Current Limit takes the model's maximum from dexbot's servo specs, the
position limits the SDK table's position range, Velocity Limit VELOCITY_LIMIT_MAX."""
VELOCITY_LIMIT_MAX = {"330": 2047, "430": 1023}
"""Velocity Limit(44) maximum [0.229 rpm] by X family (the digits of the model name; e-manual)."""
EEPROM_ITEMS = (
    "Return Delay Time",
    "Drive Mode",
    "Operating Mode",
    "Homing Offset",
    "Current Limit",
    "Velocity Limit",
    "Min Position Limit",
    "Max Position Limit",
)
"""Configured EEPROM items: written only where the servo's value differs (EEPROM wear)."""
_DIRECT_READ_DTYPE = np.dtype(
    [
        ("cur", "<i2"),
        ("vel", "<i4"),
        ("pos", "<i4"),
        ("vtraj", "<i4"),
        ("ptraj", "<i4"),
        ("volt", "<u2"),
        ("temp", "u1"),
    ]
)


@dataclass(frozen=True)
class SdkBusConfig:
    """Settings of the SDK bus.

    port: serial device (/dev/ttyUSB0, a pty path); baud_rate_bps: None = the hand's;
    mode: torque realisation (None = the servo map's operating mode); watchdog_ms: Bus Watchdog
    [ms] (20 ms steps, 0 = off); read_timeout_s: how long a cycle's read waits for its reply [s]
    (None = 2 × wire time + 2 ms); packet_timeout_s: how long a register access or a ping waits
    for its status packet [s] (None = the SDK's per-transfer timeout, ≈ 34 ms; a mock bus on a
    loaded host may need 100 ms or more); exclusive: lock the port (refuse if another process
    holds it); indirect: use indirect addressing (fall back to direct if a servo refuses);
    fast_read: use FAST SYNC READ; fast_fallback_after: consecutive fast-read failures before
    trying SYNC READ; serial_block_s: how long one serial read may block [s];
    write_attempts: tries of a register write whose status packet did not come (a lost status
    is retried after draining the input; register writes are idempotent).
    """

    port: str
    baud_rate_bps: int | None = None
    mode: TorqueMode | None = None
    watchdog_ms: int = 100
    read_timeout_s: float | None = None
    packet_timeout_s: float | None = None
    exclusive: bool = True
    indirect: bool = True
    fast_read: bool = True
    fast_fallback_after: int = 3
    ping_attempts: int = 3
    write_attempts: int = 3
    serial_block_s: float = 0.002
    latency: bool = True
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for key in ("read_timeout_s", "packet_timeout_s"):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and 0 < value <= 10.0):
                raise ConfigError(f"SdkBusConfig.{key}={value}; expected 0 < timeout ≤ 10 s")
        if not 0 <= self.watchdog_ms <= 127 * 20:
            raise ConfigError(
                f"watchdog_ms={self.watchdog_ms}; expected 0 (off) or up to 2540 ms (127 × 20 ms)"
            )


class _Port(PortHandler):  # type: ignore[misc]
    """dynamixel-sdk's PortHandler, opened exclusively (pyserial's flock) with a blocking read
    timeout, and with the register-access timeout as a setting (None: the SDK's own)."""

    def __init__(
        self, name: str, exclusive: bool, packet_timeout_s: float | None, block_s: float
    ) -> None:
        super().__init__(name)
        self.exclusive = exclusive
        self.packet_timeout_ms = None if packet_timeout_s is None else packet_timeout_s * 1e3
        self.block_s = block_s

    def setupPort(self, cflag_baud: int) -> bool:
        if self.is_open:  # type: ignore[has-type]
            self.closePort()
        self.ser = serial.Serial(
            port=self.port_name,
            baudrate=self.baudrate,
            bytesize=serial.EIGHTBITS,
            timeout=self.block_s,
            exclusive=True if self.exclusive else None,
        )
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def setPacketTimeout(self, packet_length: int) -> None:
        if self.packet_timeout_ms is None:
            super().setPacketTimeout(packet_length)
            return
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.packet_timeout_ms


def wire_time_s(
    n: int, write_bytes: int, read_bytes: int, baud_bps: int, fast: bool, return_delay_s: float
) -> float:
    """Line time of one cycle [s]: sync write + (fast) sync read request and replies.

    Packet sizes: sync write 14 + n(1 + w); sync read request 14 + n; fast reply
    8 + n(r + 4) after one return delay; plain replies n(11 + r), each after its return delay.
    """
    write = 14 + n * (1 + write_bytes)
    request = 14 + n
    if fast:
        reply = 8 + n * (read_bytes + 4)
        delay = return_delay_s
    else:
        reply = n * (11 + read_bytes)
        delay = n * return_delay_s
    return (write + request + reply) * BITS_PER_BYTE / baud_bps + delay


def _result_error(what: str, result: int, error: int, ph: PacketHandler) -> BusError | None:
    if result == COMM_SUCCESS:
        if error & ~STATUS_ALERT:
            return ServoRefusedError(f"{what}: the servo refused: {ph.getRxPacketError(error)}")
        return None
    text = ph.getTxRxResult(result)
    if result == COMM_RX_TIMEOUT:
        return BusTimeoutError(f"{what}: no reply ({text})")
    if result == COMM_TX_FAIL:
        return PortError(f"{what}: could not send ({text})")
    if result == COMM_RX_CORRUPT:
        return BusError(f"{what}: corrupt reply ({text})")
    return BusError(f"{what}: {text or f'SDK result {result}'}")


class SdkBus(Bus):
    """A hand's servos on one serial port, through dynamixel-sdk (Protocol 2.0)."""

    def __init__(self, hand: Hand, config: SdkBusConfig):
        self.hand = hand
        self.config = config
        self.ids = [int(i) for i in hand.servo_ids]
        self.n = len(self.ids)
        modes = {s.operating_mode for s in hand.servos}
        if config.mode is None:
            if len(modes) != 1:
                raise ConfigError(
                    f"hand {hand.name!r}: the servos use operating modes {sorted(modes)}; "
                    "expected one mode for the whole hand (or pass a torque mode)"
                )
            self.mode = TorqueMode.from_operating_mode(modes.pop())
        else:
            self.mode = config.mode
        for s in hand.servos:
            if self.mode.operating_mode not in s.spec.operating_modes:
                raise ConfigError(
                    f"joint {s.joint!r}: {s.spec.name} has no operating mode "
                    f"{self.mode.operating_mode}; it supports {list(s.spec.operating_modes)}"
                )
        self.baud = int(config.baud_rate_bps or hand.servo_map.baud_rate_bps)
        self.codec = RawCodec(hand, self.mode)
        self.guard = CommandGuard(hand.limits, self.mode)
        self.table = self._common_table()
        self.ph = PacketHandler(PROTOCOL_VERSION)
        self.port: PortHandler | None = None
        self.layout = "indirect" if config.indirect else "direct"
        self.fast = config.fast_read
        self._fast_failures = 0
        self._opened_read = False  # a cycle's read has worked once (connect is done with it)
        self._notes: list[str] = list(config.notes)
        self._latency = "not set"
        self._ids_list = list(self.ids)
        self._id_array = np.array(self.ids, dtype=np.uint8)
        self._none_expired = np.zeros(self.n, dtype=bool)
        self._setup_layout()
        self._info: BusInfo | None = None
        self._opened = False
        self._lock: PortLock | None = None
        self._notes_given = 0
        self.settings = self._planned_settings()

    # -- what configuration writes, checked before any port is opened ------------------------
    def _planned_settings(self) -> list[list[tuple[str, int, bool]]]:
        """Per servo, (register, value, signed) of everything `connect` configures, each
        checked against the register's size and range; ConfigError names the first bad one."""
        lim = self.hand.limits
        out = []
        problems = []
        for j, servo in enumerate(self.hand.servos):
            table = control_table(servo.spec.model_number)
            wanted: list[tuple[str, int, bool]] = [
                ("Return Delay Time", round(servo.return_delay_time_us / 2), False),
                ("Drive Mode", 0, False),
                ("Operating Mode", self.mode.operating_mode, False),
                ("Homing Offset", 0, True),
            ]
            if self.mode.writes_current:
                wanted.append(("Current Limit", int(self.codec.current_limit_raw[j]), False))
            vlim = math.floor(lim.velocity_rad_s[j] / self.hand.units.velocity_unit_rad_s[j])
            wanted.append(("Velocity Limit", vlim, False))
            if table.min_position_raw <= self.codec.tick_min[j] and (
                self.codec.tick_max[j] <= table.max_position_raw
            ):
                wanted += [
                    ("Min Position Limit", int(self.codec.tick_min[j]), False),
                    ("Max Position Limit", int(self.codec.tick_max[j]), False),
                ]
            wanted += [
                ("Position P Gain", int(servo.position_p_gain), False),
                ("Position I Gain", int(servo.position_i_gain), False),
                ("Position D Gain", int(servo.position_d_gain), False),
                ("Profile Acceleration", 0, False),
                ("Profile Velocity", 0, False),
                ("Bus Watchdog", self._watchdog_units(), True),
            ]
            for name, value, signed in wanted:
                why = self._out_of_range(servo, table, name, value, signed)
                if why:
                    problems.append(
                        f"servo ID {servo.servo_id} (joint {servo.joint!r}): {name} = {value} {why}"
                    )
            out.append(wanted)
        if problems:
            raise ConfigError(
                f"hand {self.hand.name!r}: configuration refused before opening "
                f"{self.config.port}: " + "; ".join(problems)
            )
        return out

    def _out_of_range(
        self, servo: Any, table: ControlTable, name: str, value: int, signed: bool
    ) -> str:
        """Why `value` cannot go to register `name` of this servo ("" if it can)."""
        if name not in table:
            return f"has no register in the {table.file_name} control table"
        size = table[name].size
        lo, hi = (
            (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1)
            if signed
            else (0, (1 << (8 * size)) - 1)
        )
        source = f"{size}-byte register"
        if name in REGISTER_RANGES:
            lo, hi = REGISTER_RANGES[name]
            source = "the X-series e-manual range"
        elif name == "Current Limit" and servo.spec.current_limit_max_raw is not None:
            lo, hi = 0, int(servo.spec.current_limit_max_raw)
            source = f"{servo.spec.name}'s range"
        elif name in ("Min Position Limit", "Max Position Limit"):
            lo, hi = table.min_position_raw, table.max_position_raw
            source = f"the {table.file_name} position range"
        elif name == "Velocity Limit":
            family = next((f for f in VELOCITY_LIMIT_MAX if f in servo.spec.name), None)
            if family is not None:
                lo, hi = 0, VELOCITY_LIMIT_MAX[family]
                source = f"the X{family} e-manual range"
        elif name == "Operating Mode" and value not in servo.spec.operating_modes:
            modes = list(servo.spec.operating_modes)
            return f"is not one of {servo.spec.name}'s operating modes {modes}"
        if not lo <= value <= hi:
            return f"outside {lo}..{hi} ({source})"
        return ""

    # -- static layout ----------------------------------------------------------------------
    def _common_table(self) -> ControlTable:
        tables = [control_table(s.spec.model_number) for s in self.hand.servos]
        names = [
            "Goal Position",
            "Goal Current",
            "Present Position",
            "Present Current",
            "Torque Enable",
            "Hardware Error Status",
        ]
        first = tables[0]
        for t in tables[1:]:
            for name in names:
                if name in first and (name not in t or t[name] != first[name]):
                    raise ConfigError(
                        f"servo models {first.file_name} and {t.file_name} place {name!r} at "
                        "different addresses; one sync write/read needs a common layout"
                    )
        return first

    def _setup_layout(self) -> None:
        t = self.table
        mode = self.mode
        if self.layout == "indirect":
            needed = (
                "Indirect Address Write",
                "Indirect Data Write",
                "Indirect Address Read",
                "Indirect Data Read",
            )
            if not all(name in t for name in needed):
                self._notes.append(
                    f"{t.file_name} has no indirect addressing in the SDK table; direct layout"
                )
                self.layout = "direct"
        if self.layout == "indirect":
            writes: list[tuple[str, int]] = []
            if mode.writes_current:
                writes.append(("Goal Current", 2))
            if mode.writes_position:
                writes.append(("Goal Position", 4))
            self.write_items = writes
            self.write_address = t["Indirect Data Write"].address
            self.read_address = t["Indirect Data Read"].address
            self.read_length = _INDIRECT_READ_DTYPE.itemsize
            self.read_dtype = _INDIRECT_READ_DTYPE
        else:
            if mode is TorqueMode.CURRENT_POSITION:
                start = t["Goal Current"].address
                end = t["Goal Position"].address + 4
                self.write_items = [
                    ("Goal Current", 2),
                    ("__span__", end - start - 6),
                    ("Goal Position", 4),
                ]
                self.write_address = start
            elif mode is TorqueMode.POSITION:
                self.write_items = [("Goal Position", 4)]
                self.write_address = t["Goal Position"].address
            else:
                self.write_items = [("Goal Current", 2)]
                self.write_address = t["Goal Current"].address
            self.read_address = t[_DIRECT_READ_START].address
            self.read_length = _DIRECT_READ_DTYPE.itemsize
            self.read_dtype = _DIRECT_READ_DTYPE
        fields: list[tuple[str, str]] = [("id", "u1")]
        for name, size in self.write_items:
            if name == "Goal Current":
                fields.append(("cur", "<i2"))
            elif name == "Goal Position":
                fields.append(("pos", "<i4"))
            else:
                fields.append(("pad", f"V{size}"))
        self.block_dtype = np.dtype(
            [("err", "u1"), ("id", "u1"), *self.read_dtype.descr, ("crc", "<u2")]
        )
        self.write_dtype = np.dtype(fields)
        self.write_length = self.write_dtype.itemsize - 1
        self._write_buf = np.zeros(self.n, dtype=self.write_dtype)
        self._write_buf["id"] = self._id_array
        names = self.write_dtype.names or ()
        self._write_pos = self._write_buf["pos"] if "pos" in names else None
        self._write_cur = self._write_buf["cur"] if "cur" in names else None
        table = byte_table(self.ph)
        self._writer = SyncWritePacket(self.ph, self.write_address, self._write_buf, table)
        self._reader = FastReadPacket(
            self.ph, self.read_address, self.read_length, self.ids, self.block_dtype, table
        )

    def wire_time(self) -> float:
        """This layout's line time per cycle at the baud rate [s]."""
        delay = max(s.return_delay_time_us for s in self.hand.servos) * 1e-6
        return wire_time_s(self.n, self.write_length, self.read_length, self.baud, self.fast, delay)

    @property
    def info(self) -> BusInfo:
        if self._info is None:
            return self._make_info()
        return self._info

    def _make_info(self) -> BusInfo:
        return BusInfo(
            kind="sdk",
            port=self.config.port,
            baud_rate_bps=self.baud,
            torque_mode=self.mode,
            read_method="fast sync read" if self.fast else "sync read",
            layout=self.layout,
            latency=self._latency,
            wire_time_s=self.wire_time(),
            notes=tuple(self._notes),
            watchdog_s=self._watchdog_units() * WATCHDOG_UNIT_S or None,
        )

    def _watchdog_units(self) -> int:
        """Bus Watchdog(98) value for `watchdog_ms` (20 ms units, 1..127; 0 = off)."""
        ms = self.config.watchdog_ms
        return max(1, min(127, round(ms * 1e-3 / WATCHDOG_UNIT_S))) if ms else 0

    @property
    def opened(self) -> bool:
        return self._opened

    def pop_notes(self) -> list[str]:
        new = self._notes[self._notes_given :]
        self._notes_given = len(self._notes)
        return new

    # -- SDK calls, translated into dexbot's errors -----------------------------------------
    def _port(self) -> PortHandler:
        if self.port is None or not self.port.is_open:
            raise PortError(f"port {self.config.port} is not open; call connect() first")
        return self.port

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        port = self._port()
        port.is_using = False  # single user; a Ctrl-C inside an earlier call must not wedge it
        try:
            return fn(*args)
        except _PORT_ERRORS as exc:
            raise PortError(f"{what}: port {self.config.port} failed: {exc!r}") from exc
        except (IndexError, TypeError, ValueError) as exc:
            raise BusError(f"{what}: the SDK could not handle the reply ({exc!r})") from exc

    def _write_reg(self, sid: int, name: str, value: int) -> None:
        reg = self.table[name]
        data = int(value) & ((1 << (8 * reg.size)) - 1)
        what = f"servo ID {sid}: write {name}({reg.address}) = {value}"
        self._write_bytes(sid, reg.address, data.to_bytes(reg.size, "little"), what)

    def _write_bytes(self, sid: int, address: int, data: bytes, what: str) -> None:
        """WRITE `data` at `address` of servo `sid` (the packet of the SDK's write{1,2,4}Byte
        helpers for 1, 2, 4 bytes), retried when its status packet is lost: writing the same
        bytes again is idempotent (`config.write_attempts` in all)."""
        attempts = max(1, self.config.write_attempts)
        for attempt in range(attempts):
            result, error = self._call(
                what, self.ph.writeTxRx, self.port, sid, address, len(data), list(data)
            )
            exc = _result_error(what, result, error, self.ph)
            if exc is None:
                return
            if not isinstance(exc, BusTimeoutError) or attempt == attempts - 1:
                if attempts > 1 and isinstance(exc, BusTimeoutError):
                    raise BusTimeoutError(f"{exc} after {attempts} attempts") from None
                raise exc
            self._call("drain", self._port().clearPort)

    def _read_bytes(self, sid: int, address: int, length: int, what: str) -> bytes:
        """READ `length` bytes at `address` of servo `sid`, checking the reply's length.

        The SDK's read helpers take the first status packet from the servo's ID, whatever its
        length: a late status of an earlier instruction would be read as register bytes (its
        CRC). Here a reply of the wrong length, or none, is dropped, the input drained, and the
        read tried again (up to 3 times).
        """
        port = self._port()
        tx = [0] * 14
        tx[4], tx[5], tx[6], tx[7] = sid, 7, 0, INST_READ
        tx[8], tx[9], tx[10], tx[11] = address & 0xFF, address >> 8, length & 0xFF, length >> 8
        stale = 0
        for attempt in range(3):
            rx, result, error = self._call(what, self.ph.txRxPacket, port, list(tx))
            exc = _result_error(what, result, error, self.ph)
            if isinstance(exc, BusTimeoutError) and attempt < 2:
                self._call("drain", port.clearPort)  # a lost status: reads are idempotent
                continue
            if exc is not None:
                raise exc
            if rx is not None and rx[5] | (rx[6] << 8) == length + 4:
                return bytes(rx[9 : 9 + length])
            stale += 1
            time.sleep(0.005)
            self._call("drain", port.clearPort)
        raise BusError(
            f"{what}: {stale} replies of the wrong length (late replies to earlier instructions?)"
        )

    def _read_reg(self, sid: int, name: str, signed: bool = False) -> int:
        reg = self.table[name]
        what = f"servo ID {sid}: read {name}({reg.address})"
        data = self._read_bytes(sid, reg.address, reg.size, what)
        value = int.from_bytes(data, "little", signed=signed)
        return value

    def _ensure(self, sid: int, name: str, value: int, signed: bool = False) -> bool:
        """Write `name` only if it differs (EEPROM wear); verify; True if it changed."""
        if self._read_reg(sid, name, signed) == value:
            return False
        self._write_reg(sid, name, value)
        found = self._read_reg(sid, name, signed)
        if found != value:
            raise BusError(
                f"servo ID {sid}: {name} reads {found} after writing {value}; expected {value}"
            )
        return True

    # -- connect ----------------------------------------------------------------------------
    def connect(self) -> BusInfo:
        self._open()
        self.checkpoint("connect")
        self._set_latency()
        self._ping_all()
        self._configure()
        self._check_read_path()
        self._info = self._make_info()
        self._notes_given = len(self._notes)
        return self._info

    def _open(self) -> None:
        """Lock the port (PortBusyError if another process holds it), then open it."""
        path = self.config.port
        if self.baud > 4_000_000:
            raise PortError(
                f"baud rate {self.baud} bps: dynamixel-sdk 4.1.0 refuses rates above 4,000,000"
            )
        if not os.path.exists(path):
            raise PortError(f"could not open {path}: no such device")
        lock = PortLock(path) if self.config.exclusive else None
        if lock is not None:
            lock.acquire()  # PortBusyError if another process holds the port
            if lock.unavailable:
                self._notes.append(f"{path}: {lock.unavailable}")
        port = _Port(
            path, self.config.exclusive, self.config.packet_timeout_s, self.config.serial_block_s
        )
        port.baudrate = self.baud  # opened once, at the hand's rate
        try:
            ok = port.openPort()
        except _PORT_ERRORS as exc:
            if lock is not None:
                lock.release()
            if "exclusively lock" in str(exc):
                raise busy_error(path, exc) from exc
            raise PortError(f"could not open {path}: {exc}") from exc
        if not ok:
            if lock is not None:
                lock.release()
            raise PortError(
                f"could not open {path} at {self.baud} bps; the SDK accepts "
                "9600 … 4000000 bps (standard rates)"
            )
        self.port = port
        self._lock = lock
        self._opened = True

    def _set_latency(self) -> None:
        """Ask for 1 ms USB latency where the port allows it; say what happened."""
        if not self.config.latency:
            self._latency = "left as is (disabled)"
            return
        path = os.path.realpath(self.config.port)
        name = os.path.basename(path)
        sysfs = Path("/sys/bus/usb-serial/devices") / name / "latency_timer"
        if sysfs.exists():
            try:
                current = int(sysfs.read_text().strip())
                if current > 1:
                    sysfs.write_text("1")
                    current = int(sysfs.read_text().strip())
                self._latency = f"FTDI latency timer {current} ms ({sysfs})"
                if current > 1:
                    self._notes.append(
                        f"the FTDI latency timer of {name} is {current} ms, not 1 ms: each read "
                        f"may wait up to {current} ms (write 1 to {sysfs} as root)"
                    )
                return
            except (OSError, ValueError) as exc:
                self._notes.append(f"could not set {sysfs} to 1 ms ({exc}); trying low-latency")
        ser = self._port().ser
        try:
            ser.set_low_latency_mode(True)
            self._latency = "low-latency mode (ASYNC_LOW_LATENCY)"
        except (ValueError, OSError, AttributeError, NotImplementedError) as exc:
            kind = "a pseudo-terminal" if "/pts/" in path else "this port"
            self._latency = f"not applicable ({kind}: {exc})"
            self._notes.append(
                f"USB latency: {path} accepts neither an FTDI latency timer nor low-latency "
                f"mode ({exc}); on a real USB adapter reads could wait up to 16 ms"
            )

    def _ping_all(self) -> None:
        problems = []
        for servo in self.hand.servos:
            self.checkpoint("connect")
            sid = servo.servo_id
            last = ""
            model = None
            for _ in range(self.config.ping_attempts):
                number, result, _error = self._call(f"ping ID {sid}", self.ph.ping, self.port, sid)
                if result == COMM_SUCCESS:
                    model = int(number)
                    break
                last = self.ph.getTxRxResult(result)
            if model is None:
                problems.append(
                    f"servo ID {sid} (joint {servo.joint!r}) did not answer "
                    f"{self.config.ping_attempts} pings ({last})"
                )
                continue
            if model != servo.spec.model_number:
                try:
                    found = servo_spec(model).name
                except ConfigError:
                    found = "unknown to dexbot"
                problems.append(
                    f"servo ID {sid} (joint {servo.joint!r}) is model {model} ({found}); the "
                    f"servo map expects {servo.spec.name} ({servo.spec.model_number})"
                )
        if problems:
            err_cls = BusTimeoutError if all("did not answer" in p for p in problems) else BusError
            raise err_cls(f"{self.config.port} at {self.baud} bps: " + "; ".join(problems))

    def _configure(self) -> None:
        """Write `settings` (EEPROM only where it differs), map the indirect addresses, arm the
        Bus Watchdog; then read every configured register back (`_verify_settings`)."""
        cfg = self.config
        eeprom_changes: dict[str, list[int]] = {}
        for servo, wanted in zip(self.hand.servos, self.settings, strict=True):
            self.checkpoint("configure")
            sid = servo.servo_id
            self._status_return_level(sid)
            self._write_reg(sid, "Torque Enable", 0)
            self._write_reg(sid, "Bus Watchdog", 0)
            changed = []
            for name, value, signed in wanted:
                if name == "Bus Watchdog":
                    continue  # armed last, after the indirect addresses
                if name in EEPROM_ITEMS:
                    if self._ensure(sid, name, value, signed):
                        changed.append(f"{name}={value}")
                else:
                    self._write_reg(sid, name, value)
            if changed:
                eeprom_changes.setdefault(", ".join(changed), []).append(sid)
            hw = self._read_reg(sid, "Hardware Error Status")
            if hw:
                raise BusError(
                    f"servo ID {sid} (joint {servo.joint!r}) reports hardware error 0x{hw:02x} "
                    f"({describe_hardware_error(hw)}) before any motion; find the cause, then "
                    "reboot it (power cycle)"
                )
        if eeprom_changes:
            sids = sorted({sid for ids in eeprom_changes.values() for sid in ids})
            names = sorted({c.split("=")[0] for ch in eeprom_changes for c in ch.split(", ")})
            self._notes.append(
                f"EEPROM written on servo ID(s) {sids} (it differed from the servo map): "
                + ", ".join(names)
            )
        if self.layout == "indirect":
            self._map_indirect()
        if cfg.watchdog_ms:
            units = self._watchdog_units()
            for sid in self.ids:
                self.checkpoint("configure")
                self._write_reg(sid, "Bus Watchdog", units)
        else:
            self._notes.append(
                "Bus Watchdog disabled (--watchdog-ms 0): servos keep their last "
                "goal if the host dies"
            )
        self._verify_settings()

    def _verify_settings(self) -> None:
        """Read back every configured register of every servo; BusError listing each one that
        does not hold what was written (so the torque model's gains are the servos' gains)."""
        wrong = []
        for servo, wanted in zip(self.hand.servos, self.settings, strict=True):
            self.checkpoint("configure")
            for name, value, signed in wanted:
                found = self._read_reg(servo.servo_id, name, signed)
                if found != value:
                    wrong.append(f"servo ID {servo.servo_id}: {name} reads {found}, wrote {value}")
        if wrong:
            raise BusError(
                "configuration not kept (read back after configuring): " + "; ".join(wrong)
            )

    def _status_return_level(self, sid: int) -> None:
        """Status Return Level 2 (a status for every instruction), verified.

        Written without waiting (a servo at level 0 or 1 does not answer writes); a servo that
        does answer puts its status on the wire a little later, so the input is drained before
        the read-back, else that status would be taken for the next reply.
        """
        srl = self.table["Status Return Level"]
        port = self._port()
        self._call("status return level", self.ph.write1ByteTxOnly, port, sid, srl.address, 2)
        time.sleep(0.005 + 2 * self.wire_time())
        self._call("drain", port.clearPort)  # a late status left is skipped by _read_bytes
        found = self._read_reg(sid, "Status Return Level")
        if found != 2:
            raise BusError(f"servo ID {sid}: Status Return Level reads {found}; expected 2")

    def _map_indirect(self) -> None:
        """Point the indirect addresses at the goal and present registers; verify."""
        t = self.table
        write_addrs = []
        for name, size in self.write_items:
            write_addrs += [t[name].address + k for k in range(size)]
        read_addrs = []
        for name, size in _READ_ITEMS:
            read_addrs += [t[name].address + k for k in range(size)]
        plan = [
            (t["Indirect Address Write"].address, write_addrs),
            (t["Indirect Address Read"].address, read_addrs),
        ]
        for sid in self.ids:
            self.checkpoint("configure")
            try:
                for base, addrs in plan:
                    data = b"".join(int(a).to_bytes(2, "little") for a in addrs)
                    what = f"servo ID {sid}: indirect addresses at {base}"
                    found = self._read_bytes(sid, base, len(data), what)
                    if found != data:
                        self._write_bytes(sid, base, data, what)
                        found = self._read_bytes(sid, base, len(data), what)
                        if found != data:
                            raise ServoRefusedError(
                                f"{what}: read back {found.hex()} after writing {data.hex()}"
                            )
                # The data path: the indirect position mirrors Present Position.
                direct = self._read_reg(sid, "Present Position", signed=True)
                what = f"servo ID {sid}: indirect read block"
                raw = self._read_bytes(sid, self.read_address, self.read_length, what)
                block = np.frombuffer(raw, dtype=_INDIRECT_READ_DTYPE)[0]
                if abs(int(block["pos"]) - direct) > 8:
                    raise ServoRefusedError(
                        f"{what}: position {int(block['pos'])} does not mirror Present Position "
                        f"{direct}"
                    )
            except ServoRefusedError as exc:  # not a lost or garbled reply: those propagate
                self._notes.append(f"indirect addressing refused ({exc}); using the direct layout")
                self.layout = "direct"
                self._setup_layout()
                return

    def _check_read_path(self) -> None:
        """A first read; if fast sync read fails `fast_fallback_after` times in a row, the same
        fallback as during a run (`_fast_failed`): sync read, or an error naming both."""
        if not self.fast:
            self.read()
            return
        for _ in range(max(1, self.config.fast_fallback_after)):
            try:
                self._read_fields()
                return
            except PortError:
                raise
            except BusError:
                if not self.fast:  # switched to sync read and that failed too
                    raise
                continue

    # -- per cycle --------------------------------------------------------------------------
    def _goal_params(self, cmd: Command, buf: np.ndarray) -> None:
        """Fill `buf` (the SYNC WRITE records) with `cmd`'s goals, checked by the guard."""
        self.guard.check(cmd)
        if buf is self._write_buf:  # the cycle's own buffer: its field views, made once
            pos, cur = self._write_pos, self._write_cur
        else:
            names = buf.dtype.names or ()
            pos = buf["pos"] if "pos" in names else None
            cur = buf["cur"] if "cur" in names else None
        if pos is not None:
            pos[...] = self.codec.goal_ticks(cmd.position_rad)
        if cur is not None:
            cur[...] = self.codec.goal_current_raw(cmd.current_A)

    def write(self, cmd: Command) -> None:
        """One SYNC WRITE of the goals: the packet prepared at connect, its goal bytes and CRC
        filled in (`dexbot.bus.sdk_cycle.SyncWritePacket`)."""
        self._goal_params(cmd, self._write_buf)
        port = self._port()
        data = self._writer.build()
        try:
            write_all(port.ser.fileno(), data, self._write_timeout_s)
        except _PORT_ERRORS as exc:
            raise PortError(f"sync write: port {self.config.port} failed: {exc!r}") from exc

    def sync_write_packet(self, cmd: Command) -> bytes:
        """The exact SYNC WRITE instruction packet `write(cmd)` sends (stuffed, with CRC)."""
        buf = self._write_buf.copy()
        self._goal_params(cmd, buf)
        params = [self.write_address & 0xFF, self.write_address >> 8]
        params += [self.write_length & 0xFF, self.write_length >> 8, *buf.tobytes()]
        return sdk_packet(self.ph, INST_SYNC_WRITE, params)

    @property
    def _write_timeout_s(self) -> float:
        """How long a cycle's packet may wait for room in the port's output buffer [s]."""
        return max(0.1, self._read_timeout_ms() * 1e-3)

    def _read_timeout_ms(self) -> float:
        if self.config.read_timeout_s is not None:
            return self.config.read_timeout_s * 1e3
        return (2.0 * self.wire_time() + 0.002) * 1e3

    def read(self) -> Feedback:
        return self._decode(self._read_fields())

    def _read_fields(self) -> dict[str, np.ndarray]:
        """One read of the read block (fast, falling back to sync read): the blocks' fields."""
        if not self.fast:
            return self._sync_read()
        try:
            fields = self._fast_read()
        except PortError:
            raise
        except BusError as exc:
            return self._fast_failed(exc)
        self._fast_failures = 0
        return fields

    def _fast_failed(self, cause: BusError) -> dict[str, np.ndarray]:
        """A fast sync read failed: after `fast_fallback_after` failures in a row, try SYNC
        READ; if it works, keep it (said in the notes) and return its blocks; else re-raise.
        The one fallback, at connect and during a run."""
        self._fast_failures += 1
        if self._fast_failures < self.config.fast_fallback_after:
            raise cause
        self._fast_failures = 0
        try:
            fields = self._sync_read()
        except PortError:
            raise
        except BusError as exc:
            if not self._opened_read:  # the first read at connect: neither works
                self.fast = False
                raise BusError(
                    f"neither fast sync read ({cause}) nor sync read ({exc}) works on "
                    f"{self.config.port}"
                ) from exc
            raise  # fast read stays on
        self.fast = False
        self._notes.append(
            f"fast sync read failed {self.config.fast_fallback_after} times in a row "
            f"({cause}); switched to sync read"
        )
        self._info = self._make_info()
        return fields

    def _fast_read(self) -> dict[str, np.ndarray]:
        """One FAST SYNC READ: the prepared request, the reply read into its buffer and checked
        there (`dexbot.bus.sdk_cycle.FastReadPacket`); its blocks' fields (views)."""
        port = self._port()
        reader = self._reader
        try:
            port.ser.reset_input_buffer()  # what the SDK's txPacket does before each packet
            write_all(port.ser.fileno(), reader.request, self._write_timeout_s)
            ok = reader.receive(port.ser.fileno(), self._read_timeout_ms() * 1e-3)
        except _PORT_ERRORS as exc:
            raise PortError(f"fast sync read: port {self.config.port} failed: {exc!r}") from exc
        if ok:
            self._opened_read = True
            return reader.fields
        raise self._diagnose_fast(reader.received(), reader.expected)

    def _diagnose_fast(self, data: bytes, expected: int) -> BusError:
        """Name what went wrong with a fast reply: silent servo, bad block, short packet."""
        length = self.read_length
        timeout = self._read_timeout_ms()
        if not data:
            return BusTimeoutError(f"fast sync read: no reply within {timeout:.1f} ms")
        good: list[int] = []
        if len(data) >= 8:
            crc = self.ph.updateCRC(0, list(data[:8]), 8)
            pos = 8
            for sid in self.ids:
                end = pos + length + 4
                if end > len(data):
                    break
                crc = self.ph.updateCRC(crc, list(data[pos : end - 2]), length + 2)
                if data[pos + 1] != sid or int.from_bytes(data[end - 2 : end], "little") != crc:
                    return BusError(
                        f"fast sync read: the block of servo ID {sid} is corrupt (CRC or ID "
                        f"mismatch); blocks before it were intact: {good}"
                    )
                crc = self.ph.updateCRC(crc, list(data[end - 2 : end]), 2)
                good.append(sid)
                pos = end
        missing = [sid for sid in self.ids if sid not in good]
        if missing and len(data) < expected:
            return BusTimeoutError(
                f"fast sync read: reply cut short after {len(data)} of {expected} bytes within "
                f"{timeout:.1f} ms; servo ID {missing[0]} did not answer (answered: {good})"
            )
        if len(data) == expected and data[4] == 0xFE and not missing:
            return BusError(
                f"fast sync read: reply blocks from IDs {list(data[9 :: length + 4])}; "
                f"expected {self.ids}"
            )
        text = self.ph.getTxRxResult(COMM_RX_CORRUPT)
        return BusError(f"fast sync read: {text} ({len(data)} of {expected} bytes)")

    def _sync_read(self) -> dict[str, np.ndarray]:
        """One SYNC READ (a status packet per servo, through the SDK), as the same fields."""
        port = self._port()
        result = self._call(
            "sync read request",
            self.ph.syncReadTx,
            port,
            self.read_address,
            self.read_length,
            self._ids_list,
            self.n,
            False,
        )
        exc = _result_error("sync read request", result, 0, self.ph)
        if exc is not None:
            raise exc
        port.setPacketTimeoutMillis(self._read_timeout_ms())
        n, length = self.n, self.read_length
        blocks = np.zeros(n, dtype=self.block_dtype)
        raw = blocks.view(np.uint8).reshape(n, length + 4)
        for k, sid in enumerate(self.ids):
            data, result, error = self._call(
                f"sync read of servo ID {sid}", self.ph.readRx, port, sid, length
            )
            exc = _result_error(f"sync read of servo ID {sid}", result, error, self.ph)
            if exc is not None:
                raise exc
            if len(data) != length:
                raise BusError(f"sync read of servo ID {sid}: {len(data)} bytes; expected {length}")
            raw[k, 0], raw[k, 1] = error, sid
            raw[k, 2 : 2 + length] = data
        self._opened_read = True
        return {name: blocks[name] for name in self.block_dtype.names or ()}

    def _decode(self, rec: dict[str, np.ndarray]) -> Feedback:
        """The blocks' register values in SI (new arrays: a Feedback is the caller's to keep)."""
        now = time.perf_counter()
        errors = rec["err"]
        if (errors & 0x7F).any():
            k = int(np.flatnonzero(errors & 0x7F)[0])
            raise BusError(
                f"read of servo ID {self.ids[k]}: {self.ph.getRxPacketError(int(errors[k]))}"
            )
        alert = (errors & STATUS_ALERT) != 0
        if "hw" in rec:
            hw = rec["hw"].astype(np.int64)
        else:
            hw = np.zeros(self.n, dtype=np.int64)
            for j in np.flatnonzero(alert).tolist():
                hw[j] = self._read_reg(self.ids[j], "Hardware Error Status")
        expired = rec["wdog"] < 0 if "wdog" in rec else self._none_expired
        return Feedback(
            watchdog_expired=expired,
            position_rad=self.codec.position_rad(rec["pos"]),
            velocity_rad_s=self.codec.velocity_rad_s(rec["vel"]),
            current_A=self.codec.current_A(rec["cur"]),
            hardware_error=hw,
            alert=alert,
            voltage_V=rec["volt"] * VOLTAGE_UNIT_V,
            temperature_C=rec["temp"].astype(float),
            time_s=now,
        )

    # -- torque -----------------------------------------------------------------------------
    def torque_on(self, hold: Command) -> None:
        """Write `hold` to every servo with a confirmed write, then Torque Enable = 1 each."""
        self.guard.check(hold)
        ticks = self.codec.goal_ticks(hold.position_rad)
        cur = self.codec.goal_current_raw(hold.current_A)
        for k, sid in enumerate(self.ids):
            self.checkpoint("torque_on")
            if self.mode.writes_current:
                self._write_reg(sid, "Goal Current", int(cur[k]))
            if self.mode.writes_position:
                self._write_reg(sid, "Goal Position", int(ticks[k]))
        for sid in self.ids:
            self.checkpoint("torque_on")  # a signal here: no further servo is switched on
            self._write_reg(sid, "Torque Enable", 1)
        on = self.torque_enabled()
        if not on.all():
            off = [sid for sid, o in zip(self.ids, on, strict=True) if not o]
            raise BusError(f"torque on: servo ID(s) {off} still read Torque Enable = 0")

    def torque_off(self) -> None:
        """Torque Enable = 0: one broadcast sync write, then a confirmed write to each servo."""
        reg = self.table["Torque Enable"]
        param = []
        for sid in self.ids:
            param += [sid, 0]
        failed = []
        broadcast: BusError | None = None
        try:
            self._call(
                "torque off (sync write)",
                self.ph.syncWriteTxOnly,
                self.port,
                reg.address,
                1,
                param,
                len(param),
            )
        except PortError:
            raise
        except BusError as exc:
            broadcast = exc  # reported below if a confirmed write fails too
        for sid in self.ids:
            try:
                self._write_reg(sid, "Torque Enable", 0)
            except PortError:
                raise
            except BusError as exc:
                failed.append(f"ID {sid}: {exc}")
        expired = []
        for sid in self.ids:
            try:
                if self._read_reg(sid, "Bus Watchdog", signed=True) < 0:
                    expired.append(sid)
                self._write_reg(sid, "Bus Watchdog", 0)  # clear the watchdog error state
            except PortError:
                raise
            except BusError as exc:
                failed.append(f"ID {sid} (watchdog): {exc}")
        if expired:
            self._notes.append(f"the Bus Watchdog had expired on servo ID(s) {expired}")
        if failed:
            if broadcast is not None:
                failed.append(f"broadcast: {broadcast}")
            raise BusError("torque off not confirmed: " + "; ".join(failed))

    def torque_enabled(self) -> np.ndarray:
        return np.array([self._read_reg(sid, "Torque Enable") == 1 for sid in self.ids])

    def close(self) -> None:
        try:
            if self.port is not None and self.port.is_open:
                try:
                    self.port.closePort()
                except _PORT_ERRORS as exc:
                    raise PortError(f"closing {self.config.port}: {exc}") from exc
        finally:
            self.port = None
            if self._lock is not None:
                self._lock.release()
                self._lock = None
