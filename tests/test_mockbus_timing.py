"""Wire timing: byte times at the baud rate (10 bits a byte) and each servo's Return Delay Time,
so a cycle through the mock takes at least what it takes on a real bus."""

from __future__ import annotations

import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite
from mockbus_tables import IDS, A, present_current_group

from dexbot.mockbus.pty_server import wire_time_s
from dexbot.mockbus.testing import sdk_port


def _mean_time(read, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        assert read() == COMM_SUCCESS
    return (time.perf_counter() - t0) / n


@pytest.mark.parametrize("wire_timing", [True, False])
def test_return_delay_time_and_byte_times_of_a_sync_read(mock_bus_factory, leap_hand, wire_timing):
    """16 servos at 1 Mbps with the factory Return Delay Time (250 × 2 µs): a normal sync read
    needs 16 × 0.5 ms of delays plus 366 bytes of line time, ≈ 11.7 ms."""
    bus = mock_bus_factory(leap_hand, baud=1_000_000, wire_timing=wire_timing)
    with sdk_port(bus) as (port, ph):
        for sid in IDS:
            assert ph.write1ByteTxRx(port, sid, A["Return Delay Time"], 250) == (COMM_SUCCESS, 0)
        floor = 16 * 500e-6 + wire_time_s(30 + 16 * 21, 1_000_000)
        elapsed = _mean_time(present_current_group(port, ph).txRxPacket, 5)
    if wire_timing:
        assert floor <= elapsed < 0.037  # under the SDK's own timeout for this read
    else:
        assert elapsed < floor / 2


def test_fast_sync_read_at_4_mbps_takes_its_line_time(mock_bus_factory, leap_hand):
    bus = mock_bus_factory(leap_hand, wire_timing=True)
    with sdk_port(bus) as (port, ph):
        elapsed = _mean_time(present_current_group(port, ph).fastSyncRead, 20)
    assert elapsed >= wire_time_s(30 + 232, 4_000_000)  # request + one 232-byte reply


def test_a_sync_write_holds_the_line_before_the_read_behind_it(mock_bus_factory, leap_hand):
    """The host's line carries one packet after the other: a fast sync read sent right after a
    SYNC WRITE of 16 goals is answered no sooner than all three packets' line time (57600 bps,
    so the sync write's own 16 ms stand out from the host's and the emulator's overheads)."""
    bus = mock_bus_factory(leap_hand, baud=57_600, wire_timing=True)
    with sdk_port(bus) as (port, ph):
        write = GroupSyncWrite(port, ph, A["Goal Position"], 4)
        for sid in IDS:
            write.addParam(sid, list((2048).to_bytes(4, "little")))
        read = present_current_group(port, ph)

        def cycle() -> int:
            assert write.txPacket() == COMM_SUCCESS
            return read.fastSyncRead()

        elapsed = _mean_time(cycle, 5)
    sync_write, request, reply = 14 + 16 * 5, 14 + 16, 8 + 16 * (10 + 4)
    assert elapsed >= wire_time_s(sync_write + request + reply, 57_600)
