"""The prepared bus cycle (`dexbot.bus.sdk_packets`) against dynamixel-sdk itself: the table CRC
is the SDK's `updateCRC`, the prepared SYNC WRITE is the packet the SDK's stuffing and CRC
build, the prepared requests are the SDK's `syncReadTx` packets, and the reply reader accepts
exactly the sound replies (on a pipe: no timing involved except for a reply that never
completes)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from dynamixel_sdk import PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from dexbot.bus.base import Command
from dexbot.bus.sdk_bus import SdkBus, SdkBusConfig
from dexbot.bus.sdk_packets import Crc16, FastReadPacket, SyncWritePacket, byte_table

PH = PacketHandler(2.0)
TABLE = byte_table(PH)


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=1, max_size=300))
def test_the_table_crc_is_the_sdks(data):
    arr = np.frombuffer(data, dtype=np.uint8)
    assert Crc16(len(data), TABLE)(arr) == PH.updateCRC(0, list(data), len(data))


def test_the_crc_check_value():
    """CRC-16/BUYPASS of "123456789" is 0xFEE8."""
    assert Crc16(9, TABLE)(np.frombuffer(b"123456789", dtype=np.uint8)) == 0xFEE8


RECORD = np.dtype([("id", "u1"), ("cur", "<i2"), ("pos", "<i4")])  # the indirect mode-5 write
ADDRESS = 224  # Indirect Data Write


def sdk_sync_write(records: np.ndarray) -> bytes:
    """The SYNC WRITE the SDK builds (its addStuffing and updateCRC, as in its txPacket)."""
    length = records.dtype.itemsize - 1
    params = [ADDRESS & 0xFF, ADDRESS >> 8, length & 0xFF, length >> 8]
    params += records.view(np.uint8).tolist()
    body = [0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0, 0, 0x83, *params, 0, 0]
    body[5], body[6] = (len(params) + 3) & 0xFF, (len(params) + 3) >> 8
    body = PH.addStuffing(body)
    total = body[5] + (body[6] << 8) + 7
    crc = PH.updateCRC(0, body, total - 2)
    return bytes([*body[: total - 2], crc & 0xFF, crc >> 8])


@settings(max_examples=100, deadline=None)
@given(
    cur=st.lists(st.integers(0, 2352), min_size=16, max_size=16),
    pos=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=16, max_size=16),
)
def test_the_prepared_sync_write_is_the_sdk_built_packet(cur, pos):
    """Any goal bytes, including those that need stuffing (FF FF FD: the SDK inserts FD)."""
    records = np.zeros(16, dtype=RECORD)
    records["id"] = np.arange(16)
    writer = SyncWritePacket(PH, ADDRESS, records, TABLE)
    records["cur"], records["pos"] = cur, pos
    assert writer.build() == sdk_sync_write(records)


def test_goal_bytes_that_need_stuffing_are_stuffed():
    records = np.zeros(16, dtype=RECORD)
    records["id"] = np.arange(16)
    writer = SyncWritePacket(PH, ADDRESS, records, TABLE)
    plain = len(writer.build())
    records["pos"][0] = int.from_bytes(b"\xff\xff\xfd\x00", "little")
    packet = writer.build()
    assert len(packet) == plain + 1 and b"\xff\xff\xfd\xfd" in packet
    assert packet == sdk_sync_write(records)


def test_the_bus_sends_the_packet_it_shows(leap_hand):
    """`SdkBus.sync_write_packet` (what --dry-run prints) is the prepared packet's layout."""
    bus = SdkBus(leap_hand, SdkBusConfig(port="/dev/null"))  # never opened
    lim = leap_hand.limits
    cmd = Command(0.5 * (lim.lower_rad + lim.upper_rad), 0.5 * lim.current_limit_A)
    packet = bus.sync_write_packet(cmd)
    records = np.frombuffer(packet[12:-2], dtype=RECORD)
    np.testing.assert_array_equal(records["pos"], bus.codec.goal_ticks(cmd.position_rad))
    assert packet == sdk_sync_write(records.copy())


@pytest.fixture(scope="module")
def bus(leap_hand):
    return SdkBus(leap_hand, SdkBusConfig(port="/dev/null"))  # never opened


def reader_for(bus) -> FastReadPacket:
    return FastReadPacket(PH, bus.read_address, bus.read_length, bus.ids, bus.block_dtype, TABLE)


class _CapturePort:
    """Enough of a PortHandler for the SDK's syncReadTx to write its packet here."""

    def __init__(self):
        self.is_using = False
        self.sent = b""

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.sent = bytes(packet)
        return len(packet)

    def setPacketTimeout(self, length):
        pass


@pytest.mark.parametrize("fast", [True, False])
def test_the_prepared_requests_are_the_sdks(bus, fast):
    port = _CapturePort()
    PH.syncReadTx(port, bus.read_address, bus.read_length, bus.ids, bus.n, fast)
    reader = reader_for(bus)
    assert (reader.request if fast else reader.sync_request) == port.sent


def _reply(reader: FastReadPacket, ids, length, corrupt_block=None) -> bytes:
    """A fast sync read reply as the e-manual builds it (cumulative CRC per block)."""
    n = len(ids)
    head = [0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0, 0, 0x55]
    size = 8 + n * (length + 4) - 7
    head[5], head[6] = size & 0xFF, size >> 8
    out = list(head)
    crc = PH.updateCRC(0, out, len(out))
    rng = np.random.default_rng(1)
    for k, sid in enumerate(ids):
        block = [0, sid, *rng.integers(0, 250, length).tolist()]
        crc = PH.updateCRC(crc, block, len(block))
        c = crc if k != corrupt_block else crc ^ 0x1
        block += [c & 0xFF, c >> 8]
        crc = PH.updateCRC(crc, block[-2:], 2)
        out += block
    return bytes(out)


def _receive(reader, data: bytes, timeout_s: float = 5.0) -> bool:
    r, w = os.pipe()
    try:
        os.write(w, data)
        return reader.receive(r, timeout_s)
    finally:
        os.close(r)
        os.close(w)


def test_a_sound_reply_is_taken_in_place(bus):
    reader = reader_for(bus)
    data = _reply(reader, bus.ids, bus.read_length)
    assert _receive(reader, data)
    np.testing.assert_array_equal(reader.fields["id"], bus.ids)
    assert reader.blocks.tobytes() == data[8:]
    assert _receive(reader, b"\x00\x12\xff" + data)  # bytes before the header are dropped
    stale = bytes([0xFF, 0xFF, 0xFD, 0x00, 4, 14, 0, 0x55, 0, *range(10), 0x12, 0x34])
    assert _receive(reader, stale + data)  # a late status packet of servo 4 is skipped


def test_an_unsound_reply_is_refused_and_kept_for_the_diagnosis(bus):
    reader = reader_for(bus)
    bad = _reply(reader, bus.ids, bus.read_length, corrupt_block=len(bus.ids) - 1)
    bad = bad[:-2] + bytes([bad[-2] ^ 0xFF, bad[-1]])  # the final CRC too
    assert not _receive(reader, bad)
    assert reader.received() == bad
    wrong_ids = list(bus.ids)
    wrong_ids[3], wrong_ids[4] = wrong_ids[4], wrong_ids[3]
    assert not _receive(reader, _reply(reader, wrong_ids, bus.read_length))
    short = _reply(reader, bus.ids, bus.read_length)[:100]
    assert not _receive(reader, short, timeout_s=0.05)  # never completes: waits its timeout
    assert reader.received() == short
