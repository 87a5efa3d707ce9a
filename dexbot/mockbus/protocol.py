"""Dynamixel Protocol 2.0 framing: CRC, byte stuffing, instruction parsing, status packets.

Packet: `FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H`, where LEN counts the
instruction, the (stuffed) parameters and the CRC; the CRC covers everything before it. Stuffing
inserts an extra `FD` after every `FF FF FD` inside instruction + parameters and is applied before
LEN and CRC are computed (e-manual, Protocol 2.0, "Packet Process"). The CRC is dynamixel-sdk's own
`updateCRC` (CRC-16/BUYPASS, polynomial 0x8005), so the mock and the SDK cannot disagree on it.

Fast Sync Read / Fast Bulk Read replies are one packet from ID 0xFE whose parameters are blocks
`[ERR, ID, data..., CRC_L, CRC_H]`, each CRC covering the whole packet up to it (checked against the
e-manual's example bytes in the tests); they are sent unstuffed.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from dynamixel_sdk import PacketHandler

from dexbot.servo.facts import STATUS_ALERT

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

# Instructions.
INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_FAST_BULK_READ = 0x9A

INSTRUCTION_NAMES = {
    INST_PING: "ping",
    INST_READ: "read",
    INST_WRITE: "write",
    INST_REG_WRITE: "reg write",
    INST_ACTION: "action",
    INST_FACTORY_RESET: "factory reset",
    INST_REBOOT: "reboot",
    INST_CLEAR: "clear",
    INST_STATUS: "status",
    INST_SYNC_READ: "sync read",
    INST_SYNC_WRITE: "sync write",
    INST_FAST_SYNC_READ: "fast sync read",
    INST_BULK_READ: "bulk read",
    INST_BULK_WRITE: "bulk write",
    INST_FAST_BULK_READ: "fast bulk read",
}

# Status packet error field: bit 7 Alert, low bits one error number.
ERR_NONE = 0x00
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = STATUS_ALERT

_SDK = PacketHandler(2.0)
MAX_PACKET_BYTES = 1024  # the SDK's RXPACKET_MAX_LEN: longer LEN fields are treated as noise
# The SDK's own CRC table, read back through `updateCRC` (one byte from 0 gives table[byte]),
# so the table-driven loop below computes exactly what the SDK computes, only faster.
_CRC_TABLE = tuple(int(_SDK.updateCRC(0, [b], 1)) for b in range(256))


def _word_table() -> list[int]:
    """The CRC register after two bytes `w >> 8, w & 0xFF` from register 0, for every 16-bit w:
    a 16-bit register is shifted out entirely by two bytes, so from register c the two bytes
    give `table[c ^ w]` (one look-up per two bytes)."""
    t8 = np.array(_CRC_TABLE, dtype=np.int64)
    w = np.arange(1 << 16, dtype=np.int64)
    c1 = t8[w >> 8]
    return [int(v) for v in ((c1 << 8) & 0xFFFF) ^ t8[(c1 >> 8) ^ (w & 0xFF)]]


_CRC_WORD_TABLE = _word_table()
_WORDS = {n: struct.Struct(f">{n}H") for n in range(1, 129)}


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 of `data` continuing from `crc`: dynamixel-sdk's `updateCRC`, table-driven (two
    bytes a look-up)."""
    n = len(data)
    half = n >> 1
    if half:
        table = _CRC_WORD_TABLE
        words = _WORDS.get(half) or struct.Struct(f">{half}H")
        for w in words.unpack_from(data):
            crc = table[crc ^ w]
    if n & 1:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[(crc >> 8) ^ data[n - 1]]
    return crc


def crc16_sdk(data: bytes | bytearray, crc: int = 0) -> int:
    """The same CRC computed by the SDK's `PacketHandler.updateCRC` itself (reference)."""
    return int(_SDK.updateCRC(crc, data, len(data)))


def stuff(payload: bytes) -> bytes:
    """Insert an `FD` after every `FF FF FD` of instruction + parameters."""
    if b"\xff\xff\xfd" not in payload:
        return payload
    out = bytearray()
    for i, b in enumerate(payload):
        out.append(b)
        if b == 0xFD and i >= 2 and payload[i - 1] == 0xFF and payload[i - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    """Remove the stuffing `FD` that follows every `FF FF FD` (inverse of `stuff`)."""
    if b"\xff\xff\xfd\xfd" not in payload:
        return payload
    out = bytearray()
    i = 0
    while i < len(payload):
        out.append(payload[i])
        if (
            payload[i] == 0xFD
            and i >= 2
            and payload[i - 1] == 0xFF
            and payload[i - 2] == 0xFF
            and i + 1 < len(payload)
            and payload[i + 1] == 0xFD
        ):
            i += 1  # skip the stuffed byte
        i += 1
    return bytes(out)


def packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet (instruction or status) with stuffing and CRC."""
    body = stuff(bytes([instruction]) + bytes(params))
    head = HEADER + bytes([servo_id]) + (len(body) + 2).to_bytes(2, "little")
    frame = head + body
    return frame + crc16(frame).to_bytes(2, "little")


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet: instruction 0x55, the error byte, then `params` (the bytes `packet`
    makes, built in one buffer: a reply of every read goes through here)."""
    n = len(params) + 4  # LEN: instruction, error, parameters, CRC
    buf = bytearray(HEADER)
    buf += bytes((servo_id, n & 0xFF, n >> 8, INST_STATUS, error))
    buf += params
    if b"\xff\xff\xfd" in buf[7:]:  # stuffing needed (rare: the data holds FF FF FD)
        return packet(servo_id, INST_STATUS, bytes([error]) + bytes(params))
    crc = crc16(buf)
    buf.append(crc & 0xFF)
    buf.append(crc >> 8)
    return bytes(buf)


def fast_status_parts(
    blocks: list[tuple[int, int, bytes]], declared_length: int | None = None
) -> list[bytes]:
    """The one-packet reply of Fast Sync/Bulk Read, as the part each servo puts on the wire.

    `blocks` are (error, id, data) in reply order; the first part carries the header. Each block
    ends in the CRC of everything sent so far, so the last block's CRC is the packet CRC. The
    reply is not stuffed. `declared_length` is the LEN the first servo announces (default: that of
    these blocks); it is larger when later servos of the request stay silent.
    """
    length = 1 + sum(len(data) + 4 for _, _, data in blocks)
    if declared_length is not None:
        length = declared_length
    head = HEADER + bytes([BROADCAST_ID]) + length.to_bytes(2, "little") + bytes([INST_STATUS])
    crc = crc16(head)
    table = _CRC_WORD_TABLE
    parts = []
    for error, servo_id, data in blocks:
        block = bytes((error, servo_id)) + bytes(data)
        n = len(block)
        if n & 1 or n > 256:
            crc = crc16(block, crc)
        else:  # crc16, inline
            for w in _WORDS[n >> 1].unpack_from(block):
                crc = table[crc ^ w]
        tail = crc.to_bytes(2, "little")
        crc = table[crc ^ (((crc & 0xFF) << 8) | (crc >> 8))]  # the two bytes of `tail`
        parts.append(block + tail)
    if parts:
        parts[0] = head + parts[0]
    return parts


_FAST_HEADS: dict[int, tuple[bytes, int]] = {}
"""Fast Sync/Bulk Read reply header and its CRC, by LEN."""


def fast_status_packet(
    blocks: list[tuple[int, int, bytes]], declared_length: int | None = None
) -> bytes:
    """The complete Fast Sync/Bulk Read reply for blocks (error, id, data): the parts of
    `fast_status_parts` joined, built in one buffer (no blocks: no bytes)."""
    if not blocks:
        return b""
    if declared_length is None:
        declared_length = 1 + sum(len(data) + 4 for _, _, data in blocks)
    head = _FAST_HEADS.get(declared_length)
    if head is None:  # the header and its CRC depend on the length only
        frame = HEADER + bytes(
            (BROADCAST_ID, declared_length & 0xFF, (declared_length >> 8) & 0xFF, INST_STATUS)
        )
        head = _FAST_HEADS[declared_length] = (frame, crc16(frame))
    buf = bytearray(head[0])
    crc = head[1]
    table = _CRC_WORD_TABLE
    for error, servo_id, data in blocks:
        start = len(buf)
        buf.append(error)
        buf.append(servo_id)
        buf += data
        n = len(buf) - start
        if n & 1 or n > 256:
            crc = crc16(buf[start:], crc)
        else:  # crc16 of the block, inline
            for w in _WORDS[n >> 1].unpack_from(buf, start):
                crc = table[crc ^ w]
        buf.append(crc & 0xFF)
        buf.append(crc >> 8)
        crc = table[crc ^ (((crc & 0xFF) << 8) | (crc >> 8))]  # the two bytes just appended
    return bytes(buf)


@dataclass(frozen=True)
class Instruction:
    """A received instruction packet, unstuffed."""

    servo_id: int
    instruction: int
    params: bytes
    wire_bytes: int  # its length on the wire [bytes]

    @property
    def name(self) -> str:
        return INSTRUCTION_NAMES.get(self.instruction, f"0x{self.instruction:02X}")


@dataclass(frozen=True)
class CorruptPacket:
    """A framed packet whose CRC did not match (a servo answers it with a CRC error)."""

    servo_id: int
    instruction: int
    wire_bytes: int


class PacketParser:
    """Incremental Protocol 2.0 parser: feed bytes, iterate over complete packets.

    Like a servo's receiver it hunts for `FF FF FD 00`, skips noise, waits for LEN bytes, and
    reports CRC mismatches instead of dropping them silently.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes received but not yet framed into a packet."""
        return len(self._buf)

    def clear(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> Iterator[Instruction | CorruptPacket]:
        self._buf += data
        while True:
            start = self._buf.find(HEADER[:3])
            if start < 0:
                # Keep a possible partial header at the end.
                keep = 2 if self._buf.endswith(b"\xff\xff") else int(self._buf[-1:] == b"\xff")
                del self._buf[: len(self._buf) - keep]
                return
            if start:
                del self._buf[:start]
            if len(self._buf) < 7:
                return
            if self._buf[3] != 0x00:  # reserved byte: not a header (e.g. FF FF FD FD)
                del self._buf[:1]
                continue
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > MAX_PACKET_BYTES:
                del self._buf[:1]
                continue
            total = 7 + length
            if len(self._buf) < total:
                return
            frame = bytes(self._buf[:total])
            del self._buf[:total]
            servo_id, instruction = frame[4], frame[7]
            if crc16(frame[:-2]) != int.from_bytes(frame[-2:], "little"):
                yield CorruptPacket(servo_id, instruction, total)
                continue
            yield Instruction(servo_id, instruction, unstuff(frame[8:-2]), total)


COLLISION_OFFSET_BITS = 3
"""How far apart two servos answering at once start their replies [bit times] (chosen: their
clocks and Return Delay Times never match to the bit; any offset but 0 garbles the packet)."""


def collide(frames: list[bytes], offset_bits: int = COLLISION_OFFSET_BITS) -> bytes:
    """What a UART receives when several servos send `frames` at once on the half-duplex TTL
    line: the line is low while any transmitter drives it low (wired AND of the 8N1 bit streams,
    each frame `offset_bits` after the one before), decoded as a receiver does (a start bit,
    8 data bits LSB first, a stop bit; a byte with a framing error is kept)."""
    if len(frames) == 1:
        return frames[0]
    streams = []
    for k, frame in enumerate(frames):
        data = np.frombuffer(frame, dtype=np.uint8)
        uart = np.ones((len(data), 10), dtype=np.uint8)
        uart[:, 0] = 0  # start bit
        uart[:, 1:9] = (data[:, None] >> np.arange(8)) & 1
        streams.append((k * offset_bits, uart.ravel()))
    length = max(start + len(bits) for start, bits in streams) + 10
    line = np.ones(length, dtype=np.uint8)
    for start, bits in streams:
        line[start : start + len(bits)] &= bits
    out = bytearray()
    i = 0
    while i + 10 <= length:
        if line[i]:  # idle or stop level: wait for a start bit
            i += 1
            continue
        out.append(int(np.dot(line[i + 1 : i + 9], 1 << np.arange(8))))
        i += 10
    return bytes(out)
