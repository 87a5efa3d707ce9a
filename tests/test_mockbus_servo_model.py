"""The emulated control tables (data) and the servo model used alone, without a bus."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexbot.mockbus.registers import _ALIASES, register_map
from dexbot.servo.control_table import control_table
from dexbot.servo.specs import servo_spec, supported_models
from dexbot.sim.servo_command import (
    MODE_CURRENT,
    MODE_CURRENT_POSITION,
    MODE_POSITION,
    MODE_VELOCITY,
    MotorParams,
)
from dexbot.sim.servo_model import ServoBank

MODELS = [servo_spec(name).model_number for name in supported_models()]


@pytest.mark.parametrize("model", MODELS)
def test_every_sdk_item_has_data_and_the_sdk_address(model):
    regmap = register_map(model)
    table = control_table(model)
    for name, reg in table.registers.items():
        if name in _ALIASES:
            continue
        item = regmap[name]
        assert (item.address, item.size) == (reg.address, reg.size), name
    assert regmap["Model Number"].default == model
    assert regmap["Present Position"].signed and not regmap["Present Position"].writable
    assert regmap["Operating Mode"].eeprom and not regmap["Torque Enable"].eeprom
    spec = servo_spec(model)
    assert regmap["Current Limit"].default == spec.current_limit_default_raw
    assert regmap["Current Limit"].range == (0, spec.current_limit_max_raw)
    assert regmap.baud_rates[regmap["Baud Rate"].range[1]] == spec.max_baud_bps


def test_indirect_items_are_expanded_to_the_family_count():
    x330, x430 = register_map(1240), register_map(1020)
    assert len(x330.indirect) == 20 and len(x430.indirect) == 56  # X430: two banks of 28
    assert x430.indirect_banks == ((224, 252), (634, 662))
    for regmap in (x330, x430):
        for addr, data in regmap.indirect:
            assert addr.default == data.address  # initial value: its own data byte (e-manual)


def _bank(mode: int, **gains: float) -> ServoBank:
    bank = ServoBank(MotorParams.from_specs([servo_spec("XC330-M288-T")]))
    c = bank.command
    c.torque_on[:] = True
    c.mode[:] = mode
    c.current_limit[:] = 2.352
    c.goal_current[:] = 2.352
    for name, value in gains.items():
        getattr(c, name)[:] = value
    bank.command_changed()
    return bank


@pytest.mark.parametrize(
    ("mode", "gains"),
    [
        (MODE_CURRENT_POSITION, {"p_gain": 600, "d_gain": 200}),
        (MODE_POSITION, {"p_gain": 800, "d_gain": 400}),
        (MODE_VELOCITY, {"velocity_p_gain": 100, "goal_velocity": 0.5}),
    ],
)
def test_velocity_feedback_is_the_slope_of_the_torque(mode, gains):
    """velocity_feedback() (what the simulator integrates implicitly) equals -dτ/dω of the
    model's own torque, by central finite differences, away from saturation."""
    bank = _bank(mode, **gains)
    bank.reset_trajectory(0, 2048.0)
    bank.command.goal_position[:] = 2050.0
    h = 1e-4
    torques = []
    for w in (0.1 - h, 0.1 + h):
        bank.reset_trajectory(0, 2048.0)
        torques.append(bank.step(np.array([2048.0]), np.array([w]), 1e-3)[0])
    slope = -(torques[1] - torques[0]) / (2 * h)
    assert slope == pytest.approx(bank.velocity_feedback()[0], rel=1e-6)


def test_current_mode_torque_and_the_voltage_ceiling():
    """Mode 0: τ = k_t·I at rest; at speed the supply cannot push I past (V - k_t·ω)/R."""
    spec = servo_spec("XC330-M288-T")
    bank = _bank(MODE_CURRENT)
    bank.command.goal_current[:] = 1.0
    bank.command_changed()
    tau = bank.step(np.array([2048.0]), np.array([0.0]), 1e-3)[0]
    assert tau == pytest.approx(1.0 * spec.torque_constant_Nm_per_A)
    w = 6.0  # [rad/s]
    tau = bank.step(np.array([2048.0]), np.array([w]), 1e-3)[0]
    R = spec.stall_voltage_V / spec.stall_current_A
    ceiling = (spec.stall_voltage_V - spec.torque_constant_Nm_per_A * w) / R
    assert tau == pytest.approx(ceiling * spec.torque_constant_Nm_per_A)
    assert bank.duty[0] == pytest.approx(1.0)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(60, 400),  # Profile Velocity [0.229 rpm]
    st.integers(30, 300),  # Profile Acceleration [214.577 rpm²]
    st.floats(-1500, 1500),  # move [ticks]
)
def test_trapezoidal_profile_respects_its_limits_and_arrives(pv, pa, move):
    """Velocity within Profile Velocity, acceleration within Profile Acceleration (the last
    step may stop the residual creep of a fraction of a tick), arrival in the trapezoid's
    time."""
    bank = _bank(MODE_CURRENT_POSITION, p_gain=0, profile_velocity=pv, profile_acceleration=pa)
    bank.reset_trajectory(0, 2048.0)
    bank.command.goal_position[:] = 2048.0 + move
    vmax = pv * 0.229 / 60 * 4096  # [ticks/s]
    amax = pa * 214.577 / 3600 * 4096  # [ticks/s²]
    dt = 1e-3
    # Trapezoid (or triangle) duration, plus a few steps of discretisation.
    t_move = abs(move) / vmax + vmax / amax if abs(move) > vmax**2 / amax else (
        2 * math.sqrt(abs(move) / amax)
    )
    for _ in range(int(t_move / dt) + 5):
        v_before = bank.traj_velocity[0]
        bank.step(np.array([2048.0]), np.array([0.0]), dt)
        v = bank.traj_velocity[0]
        assert abs(v) <= vmax * (1 + 1e-9)
        arrived = bank.traj_position[0] == 2048.0 + move and v == 0.0
        assert arrived or abs(v - v_before) <= amax * dt * (1 + 1e-9)
    assert bank.traj_position[0] == 2048.0 + move


def test_torque_off_gives_no_torque_and_cools():
    bank = _bank(MODE_CURRENT_POSITION, p_gain=600)
    bank.command.torque_on[:] = False
    bank.command_changed()
    bank.temperature[:] = 60.0
    tau = bank.step(np.array([1000.0]), np.array([3.0]), 1e-3)
    assert tau[0] == 0.0 and bank.velocity_feedback()[0] == 0.0
    assert bank.temperature[0] < 60.0
    assert bank.traj_position[0] == 1000.0  # the profile follows the horn


def test_winding_heats_with_current_and_cools_back():
    """First-order thermal model: T → T_ambient + I²·R·R_th, with time constant τ."""
    from dexbot.sim.servo_model import (
        AMBIENT_C,
        THERMAL_RESISTANCE_K_PER_W,
        THERMAL_TIME_CONSTANT_S,
    )

    spec = servo_spec("XC330-M288-T")
    bank = _bank(MODE_CURRENT)
    bank.command.goal_current[:] = 0.5
    bank.command_changed()
    dt = 0.05
    for _ in range(round(5 * THERMAL_TIME_CONSTANT_S / dt)):
        bank.step(np.array([2048.0]), np.array([0.0]), dt)
    rise = 0.5**2 * (spec.stall_voltage_V / spec.stall_current_A) * THERMAL_RESISTANCE_K_PER_W
    assert bank.temperature[0] == pytest.approx(AMBIENT_C + rise, rel=0.01)
