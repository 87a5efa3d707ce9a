"""Servo tables: specs as data, addresses from the SDK's tables, conversions both ways."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dexbot.errors import UnknownServoModelError
from dexbot.servo import (
    ServoUnits,
    control_table,
    servo_spec,
    supported_models,
    to_signed,
    to_unsigned,
)

REQUIRED = [
    "XC330-M288-T",
    "XC330-M181-T",
    "XL330-M288-T",
    "XL330-M077-T",
    "XM430-W350-T",
    "XM430-W210-T",
    "XH430-W350-T",
]


@pytest.mark.parametrize("name", REQUIRED)
def test_every_required_model_has_specs_and_a_control_table(name):
    spec = servo_spec(name)
    assert spec.source.startswith("https://emanual.robotis.com/")
    assert spec.torque_constant_Nm_per_A == pytest.approx(
        spec.stall_torque_Nm / spec.stall_current_A
    )
    table = control_table(spec.model_number)
    # Addresses are the SDK's, identical across the X series for these items.
    assert table["Goal Position"].address == 116 and table["Goal Position"].size == 4
    assert table["Present Current"].address == 126
    assert table["Bus Watchdog"].address == 98
    assert table.zero_position_raw == 2048


def test_model_number_lookup_and_aliases():
    assert servo_spec(1240).name == "XC330-M288-T"
    assert servo_spec("xc330-m288").name == "XC330-M288-T"
    assert control_table(1240).file_name == "xc330_m288.model"
    assert set(REQUIRED) <= set(supported_models())


@pytest.mark.parametrize("model", [1240, 1230, 1200, 1190])  # the X330 models dexbot knows
def test_firmware_52_tables_differ_from_the_default_only_in_indirect_data(model):
    """The SDK's `_fw52` table, parsed here, against its default table parsed by the SDK:
    the same items at the same addresses, but for Indirect Data (224 -> 208); firmware below
    52, or a model without such a table, keeps the default table."""
    default, fw52 = control_table(model), control_table(model, 52)
    assert fw52.file_name == default.file_name.replace(".model", "_fw52.model")
    assert set(fw52.registers) == set(default.registers)
    moved = {n for n in default.registers if default[n] != fw52[n]}
    assert moved == {"Indirect Data 1", "Indirect Data Write", "Indirect Data Read"}
    assert (default["Indirect Data 1"].address, fw52["Indirect Data 1"].address) == (224, 208)
    assert control_table(model, 46) == default
    assert control_table(1020, 52).file_name == "xm430_w350.model"  # X430: one table


def test_known_facts_of_xc330_m288():
    spec = servo_spec("XC330-M288-T")
    assert spec.torque_constant_Nm_per_A == pytest.approx(0.5167, abs=1e-4)  # FACTS.md
    assert spec.current_unit_mA == 1.0 and spec.current_limit_max_raw == 2352
    assert servo_spec("XM430-W350-T").current_unit_mA == 2.69
    assert control_table(1240).velocity_unit_rad_s == pytest.approx(
        0.229 * 2 * math.pi / 60, rel=1e-3
    )


def test_unknown_models_are_clear_errors():
    with pytest.raises(UnknownServoModelError, match="supported models"):
        servo_spec("XC330-Z999")
    with pytest.raises(UnknownServoModelError, match="model number 4242"):
        servo_spec(4242)
    with pytest.raises(UnknownServoModelError, match="bundled control tables"):
        control_table(4242)


def _units(direction=1, offset=0, model="XC330-M288-T", n=1):
    return ServoUnits.for_servos([servo_spec(model)] * n, [direction] * n, [offset] * n)


@given(
    q=st.floats(-3.0, 3.0),
    direction=st.sampled_from([1, -1]),
    offset=st.integers(-500, 500),
)
def test_position_round_trip_within_half_a_tick(q, direction, offset):
    u = _units(direction, offset)
    ticks, saturated = u.rad_to_ticks(np.array([q]), return_saturated=True)
    if not saturated[0]:
        assert abs(u.ticks_to_rad(ticks)[0] - q) <= 0.5 / u.ticks_per_rad[0] + 1e-12


def test_position_conversion_values_and_saturation():
    u = _units()
    assert u.rad_to_ticks(np.array([0.0]))[0] == 2048
    assert u.rad_to_ticks(np.array([math.pi / 2]))[0] == 2048 + 1024
    assert _units(-1).rad_to_ticks(np.array([math.pi / 2]))[0] == 2048 - 1024
    u2 = _units(n=2)
    ticks, sat = u2.rad_to_ticks(np.array([4.0, -4.0]), return_saturated=True)
    assert list(ticks) == [4095, 0] and list(sat) == [True, True]


def test_velocity_and_current_conversions():
    u = _units()
    raw = u.rad_s_to_velocity_raw(np.array([1.0]))
    assert raw[0] == round(1.0 / 0.0239691227)
    assert u.velocity_raw_to_rad_s(raw)[0] == pytest.approx(1.0, abs=0.0239691227 / 2)
    kt = servo_spec("XC330-M288-T").torque_constant_Nm_per_A
    cur = u.torque_to_current_raw(np.array([0.1]), limit_raw=np.array([2352]))
    assert cur[0] == round(0.1 / kt / 1e-3)
    assert u.current_raw_to_torque(cur)[0] == pytest.approx(0.1, abs=kt * 1e-3)
    cur, sat = u.torque_to_current_raw(
        np.array([-1.0]), limit_raw=np.array([350]), return_saturated=True
    )
    assert cur[0] == -350 and sat[0]
    # XM430: 2.69 mA per unit
    xm = _units(model="XM430-W350-T")
    kt_xm = servo_spec("XM430-W350-T").torque_constant_Nm_per_A
    assert xm.torque_to_current_raw(np.array([1.0]), np.array([1193]))[0] == round(
        1.0 / kt_xm / 2.69e-3
    )


@given(st.integers(-(2**31), 2**31 - 1))
def test_signed_unsigned_round_trip_4_bytes(v):
    raw = to_unsigned(np.array([v]), 4)
    assert 0 <= raw[0] < 2**32
    assert to_signed(raw, 4)[0] == v


def test_signed_conversion_uses_two_to_the_n():
    # The bug of several drivers: adding 2^n - 1 instead of 2^n.
    assert to_signed(np.array([0xFFFF]), 2)[0] == -1
    assert to_signed(np.array([0xFFFFFFFF]), 4)[0] == -1
    assert to_unsigned(np.array([-1]), 2)[0] == 0xFFFF
    with pytest.raises(ValueError):
        to_unsigned(np.array([40000]), 2)
