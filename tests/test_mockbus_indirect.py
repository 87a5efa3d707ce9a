"""Indirect addressing of the emulated servos as the e-manual gives it, through the real
dynamixel-sdk: the X430 family's second bank (Indirect Address 29-56 at 578, Indirect Data
29-56 at 634, every address 64 ~ 661) on the D'Claw's XM430-W210s, and the XC330's firmware-52
layout (Indirect Data 1-20 at 208 instead of 224) beside firmware 46."""

from __future__ import annotations

import pytest
from dynamixel_sdk import COMM_SUCCESS

from dexbot.bus.sdk_bus import SdkBus, SdkBusConfig
from dexbot.errors import ConfigError
from dexbot.mockbus import protocol as p
from dexbot.mockbus.bus import MockBus
from dexbot.mockbus.registers import register_map
from dexbot.mockbus.testing import running_mock_bus, sdk_port
from dexbot.robot import Hand
from dexbot.servo.control_table import control_table

XM430_W210 = 1030
XC330_M288 = 1240
DCLAW_ID = 21
TIMEOUT_S = 1.0  # lock-step bus: nothing has a deadline, a busy host may answer late


@pytest.fixture(scope="module")
def dclaw() -> Hand:
    return Hand.load("dclaw")


def _ok(result_error, expected_error=0):
    result, error = result_error[-2], result_error[-1]
    assert (result, error) == (COMM_SUCCESS, expected_error)


def _map_present_position(ph, port, sid, address_item, present_position):
    for k in range(4):
        _ok(ph.write2ByteTxRx(port, sid, address_item + 2 * k, present_position + k))


def test_the_x430_second_bank_is_where_the_e_manual_puts_it(mock_bus_factory, dclaw):
    bus = mock_bus_factory(dclaw)
    regs = control_table(XM430_W210)
    present = regs["Present Position"].address
    # The SDK's table names the second bank only through its read-block aliases.
    assert (regs["Indirect Address Read"].address, regs["Indirect Data Read"].address) == (578, 634)
    with sdk_port(bus) as (port, ph):
        # Initial values (e-manual): each Indirect Address names its own data byte.
        assert ph.read2ByteTxRx(port, DCLAW_ID, 168)[:2] == (224, COMM_SUCCESS)  # 1
        assert ph.read2ByteTxRx(port, DCLAW_ID, 578)[:2] == (634, COMM_SUCCESS)  # 29
        assert ph.read2ByteTxRx(port, DCLAW_ID, 632)[:2] == (661, COMM_SUCCESS)  # 56
        _map_present_position(ph, port, DCLAW_ID, 578, present)
        via, result, error = ph.read4ByteTxRx(port, DCLAW_ID, 634)
        assert (result, error) == (COMM_SUCCESS, 0)
        assert via == ph.read4ByteTxRx(port, DCLAW_ID, present)[0]
        # Range 64 ~ 661 for both banks: an address may name the other bank's data.
        _ok(ph.write2ByteTxRx(port, DCLAW_ID, 168, 661))
        _ok(ph.write2ByteTxRx(port, DCLAW_ID, 578, 662), p.ERR_DATA_RANGE)
        _ok(ph.write2ByteTxRx(port, DCLAW_ID, 578, 63), p.ERR_DATA_RANGE)
        assert ph.read2ByteTxRx(port, DCLAW_ID, 578)[0] == present  # a refused write: unchanged
        # Between the banks (252 .. 577) nothing is defined.
        assert ph.readTxRx(port, DCLAW_ID, 252, 1)[1:] == (COMM_SUCCESS, p.ERR_ACCESS)
        assert ph.readTxRx(port, DCLAW_ID, 577, 2)[1:] == (COMM_SUCCESS, p.ERR_ACCESS)
        # Writing through the second bank lands in the item it names.
        goal = regs["Goal Position"].address
        _map_present_position(ph, port, DCLAW_ID, 586, goal)  # Indirect Address 33..36
        _ok(ph.write4ByteTxRx(port, DCLAW_ID, 638, 2100))
        assert ph.read4ByteTxRx(port, DCLAW_ID, goal)[0] == 2100
        # A re-mapped address is followed at once (no stale access plan).
        _map_present_position(ph, port, DCLAW_ID, 586, present)
        assert ph.read4ByteTxRx(port, DCLAW_ID, 638)[0] == ph.read4ByteTxRx(
            port, DCLAW_ID, present)[0]


def test_the_driver_streams_the_dclaw_through_the_indirect_layout(dclaw):
    """With the second bank emulated, the driver's indirect layout (write block at 168/224,
    read block at the SDK's 578/634) is taken on X430 servos, not the direct fallback."""
    with running_mock_bus(dclaw) as mock:
        bus = SdkBus(dclaw, SdkBusConfig(port=mock.port, read_timeout_s=TIMEOUT_S,
                                         packet_timeout_s=TIMEOUT_S))
        info = bus.connect()
        try:
            assert info.layout == "indirect", info.notes
            fb = bus.read()
            assert fb.position_rad.shape == (9,)
            assert mock.register(DCLAW_ID, "Indirect Address 29") == 70  # Hardware Error Status
        finally:
            bus.close()


@pytest.mark.parametrize(("firmware", "data_1"), [(46, 224), (52, 208)])
def test_xc330_firmware_46_and_52_layouts(mock_bus_factory, leap_hand, firmware, data_1):
    bus = mock_bus_factory(leap_hand, firmware=firmware)
    assert control_table(XC330_M288, firmware)["Indirect Data 1"].address == data_1
    present = control_table(XC330_M288)["Present Position"].address
    with sdk_port(bus) as (port, ph):
        assert ph.read1ByteTxRx(port, 3, 6)[:2] == (firmware, COMM_SUCCESS)  # Firmware Version
        assert ph.read2ByteTxRx(port, 3, 168)[:2] == (data_1, COMM_SUCCESS)
        assert ph.read2ByteTxRx(port, 3, 206)[:2] == (data_1 + 19, COMM_SUCCESS)  # 20
        _map_present_position(ph, port, 3, 168, present)
        via, result, error = ph.read4ByteTxRx(port, 3, data_1)
        assert (result, error) == (COMM_SUCCESS, 0)
        assert via == ph.read4ByteTxRx(port, 3, present)[0]
        _ok(ph.write2ByteTxRx(port, 3, 168, data_1 + 20), p.ERR_DATA_RANGE)  # past Data 20
        other = 224 if firmware == 52 else 208  # the other firmware's Indirect Data 1
        _, result, error = ph.readTxRx(port, 3, other, 4)
        if firmware == 52:  # 224 is Indirect Data 17-20 there, at their own bytes
            assert (result, error) == (COMM_SUCCESS, 0)
        else:  # 208 .. 223 is reserved on firmware 46
            assert (result, error) == (COMM_SUCCESS, p.ERR_ACCESS)


def test_a_firmware_the_model_does_not_have_is_refused(dclaw):
    with pytest.raises(ConfigError, match=r"firmware 47 is not emulated; expected one of \[46"):
        register_map(XC330_M288, 47)
    with pytest.raises(ConfigError, match=r"XM430-W210-T: firmware 52 is not emulated"):
        MockBus(dclaw, firmware=52)
