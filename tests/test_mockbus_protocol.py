"""Protocol 2.0 framing of the mock bus, against dynamixel-sdk and the e-manual's example bytes."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from dexbot.mockbus import protocol as p

SDK = PacketHandler(2.0)


def _sdk_stuffed(servo_id: int, instruction: int, params: bytes) -> list[int]:
    """What the SDK puts on the wire for an instruction packet (its own stuffing and CRC)."""
    n = len(params)
    pkt = [0] * (n + 10)
    pkt[4], pkt[5], pkt[6], pkt[7] = servo_id, (n + 3) & 0xFF, (n + 3) >> 8, instruction
    pkt[8 : 8 + n] = list(params)
    pkt = SDK.addStuffing(pkt)
    total = pkt[5] + (pkt[6] << 8) + 7
    pkt[0:4] = [0xFF, 0xFF, 0xFD, 0x00]
    crc = SDK.updateCRC(0, pkt, total - 2)
    pkt[total - 2], pkt[total - 1] = crc & 0xFF, crc >> 8
    return pkt[:total]


def test_crc_check_value_and_ping_bytes():
    """CRC-16/BUYPASS check value, and the e-manual's ping of ID 1 ending in 19 4E."""
    assert p.crc16(b"123456789") == 0xFEE8
    assert p.packet(1, p.INST_PING) == bytes.fromhex("ff ff fd 00 01 03 00 01 19 4e")


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_equals_the_sdk_update_crc(data, start):
    assert p.crc16(data, start) == p.crc16_sdk(data, start)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0xFC), st.integers(0, 0xFF),
       st.binary(max_size=40) | st.binary(max_size=12).map(lambda b: b + b"\xff\xff\xfd" + b))
def test_a_status_packet_is_the_general_packet_with_the_sdk_stuffing(servo_id, error, params):
    """`status_packet`'s one-buffer build is `packet` of INST_STATUS + error + params, whose
    stuffing and CRC are the SDK's (the data may hold FF FF FD)."""
    pkt = p.status_packet(servo_id, error, params)
    assert pkt == p.packet(servo_id, p.INST_STATUS, bytes([error]) + params)
    assert list(pkt) == _sdk_stuffed(servo_id, p.INST_STATUS, bytes([error]) + params)


def test_emanual_status_packets():
    """Status packets from the e-manual (Protocol 2.0): ping reply and read reply."""
    ping = p.status_packet(1, 0, bytes([0x06, 0x04, 0x26]))
    assert ping == bytes.fromhex("ff ff fd 00 01 07 00 55 00 06 04 26 65 5d")
    read = p.status_packet(1, 0, (166).to_bytes(4, "little"))
    assert read == bytes.fromhex("ff ff fd 00 01 08 00 55 00 a6 00 00 00 8c c0")


def test_fast_sync_and_fast_bulk_read_replies_match_the_emanual():
    """The e-manual's Fast Sync Read (3 × Present Position) and Fast Bulk Read examples."""
    fsr = p.fast_status_packet(
        [(0, 3, (166).to_bytes(4, "little")), (0, 7, (2079).to_bytes(4, "little")),
         (0, 4, (1023).to_bytes(4, "little"))]
    )
    assert fsr == bytes.fromhex(
        "ff ff fd 00 fe 19 00 55 00 03 a6 00 00 00 84 08 00 07 1f 08 00 00 16 ca "
        "00 04 ff 03 00 00 d1 9e"
    )
    fbr = p.fast_status_packet(
        [(0, 3, (166).to_bytes(4, "little")), (0, 7, (421).to_bytes(2, "little")),
         (0, 4, bytes([31]))]
    )
    assert fbr == bytes.fromhex(
        "ff ff fd 00 fe 14 00 55 00 03 a6 00 00 00 67 a4 00 07 a5 01 24 74 00 04 1f d9 c1"
    )


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 0xFE),
    st.sampled_from([p.INST_WRITE, p.INST_SYNC_WRITE, p.INST_BULK_WRITE]),
    st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x01]), max_size=40).map(bytes),
)
def test_stuffing_equals_the_sdk_and_parses_back(servo_id, instruction, params):
    """Our packets are byte-identical to the SDK's (stuffing included) and parse back."""
    ours = p.packet(servo_id, instruction, params)
    assert list(ours) == _sdk_stuffed(servo_id, instruction, params)
    parsed = list(p.PacketParser().feed(ours))
    assert parsed == [p.Instruction(servo_id, instruction, params, len(ours))]
    assert p.unstuff(p.stuff(params)) == params


def test_sdk_removes_our_status_stuffing():
    """A status packet whose data contains FF FF FD is unstuffed by the SDK to the data."""
    data = bytes([0xFF, 0xFF, 0xFD, 0x07])
    pkt = p.status_packet(5, 0, data)
    assert pkt.count(b"\xff\xff\xfd\xfd") == 1
    unstuffed = SDK.removeStuffing(list(pkt))
    assert bytes(unstuffed[9:13]) == data


def test_parser_resynchronises_on_noise_and_split_packets():
    parser = p.PacketParser()
    a, b = p.packet(1, p.INST_PING), p.packet(2, p.INST_READ, bytes([132, 0, 4, 0]))
    stream = b"\x00\xff\x12" + a + b"\xff\xff\xfd\xfd" + b
    out = []
    for k in range(0, len(stream), 3):  # delivered 3 bytes at a time
        out += list(parser.feed(stream[k : k + 3]))
    assert [(x.servo_id, x.instruction) for x in out] == [(1, p.INST_PING), (2, p.INST_READ)]
    assert parser.pending == 0


def test_parser_reports_a_bad_crc_instead_of_dropping_it():
    good = p.packet(7, p.INST_WRITE, bytes([64, 0, 1]))
    bad = good[:-1] + bytes([good[-1] ^ 0x55])
    (out,) = list(p.PacketParser().feed(bad))
    assert out == p.CorruptPacket(7, p.INST_WRITE, len(bad))


@pytest.mark.parametrize("length", [0, 2, 2000])
def test_parser_skips_headers_with_impossible_lengths(length):
    junk = p.HEADER + bytes([1]) + length.to_bytes(2, "little") + b"\x01\x00\x00"
    good = p.packet(3, p.INST_PING)
    out = list(p.PacketParser().feed(junk + good))
    assert out == [p.Instruction(3, p.INST_PING, b"", len(good))]
