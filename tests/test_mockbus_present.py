"""Present values: the mock servo's one present-register path against the register definitions.

`dexbot.mockbus.present.PresentTable` computes the rows servo by servo in plain floats; the
reference here is the definition in its docstring written independently, vectorised with numpy
(the form the mock used to keep as a second path), checked on random states of a bank: frames
(normal/reverse, Homing Offset), every operating mode, torque on and off, saturated currents,
PWM and temperatures, profiles ongoing or done.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexbot.mockbus.present import (
    IN_POSITION_TICKS,
    PRESENT_ITEMS,
    PresentTable,
    SimulationDivergedError,
)
from dexbot.servo.facts import VELOCITY_UNIT_RAD_S
from dexbot.servo.specs import servo_spec
from dexbot.sim.servo_command import PWM_FULL_SCALE, SUPPORTED_MODES, MotorParams
from dexbot.sim.servo_model import ServoBank

MODELS = ("XC330-M288-T", "XL330-M288-T", "XM430-W210-T")


@dataclass
class Horn:
    """A physics state for the table: horn positions [ticks] and velocities [rad/s]."""

    horn_ticks: np.ndarray
    horn_velocity: np.ndarray
    steps: int
    time: float


def reference_rows(table: PresentTable) -> list[tuple[int, ...]]:
    """The register values of PRESENT_ITEMS by their definitions, vectorised."""
    bank, horn, c = table.bank, table.horn, table.bank.command
    s = table.sign
    ticks = np.asarray(horn.horn_ticks, dtype=float)
    vel_units = s * np.asarray(horn.horn_velocity, dtype=float) / VELOCITY_UNIT_RAD_S
    positional = np.isin(c.mode, (3, 4, 5))
    ongoing = positional & c.torque_on & (np.abs(bank.traj_position - c.goal_position) > 0.5)
    moving = ongoing | (np.abs(vel_units) > table.moving_threshold)
    in_position = positional & ~ongoing & (np.abs(c.goal_position - ticks) <= IN_POSITION_TICKS)
    base = table.mirror + table.offset
    columns = (
        s * ticks + base,
        vel_units,
        np.clip(s * bank.current / table.current_unit_A, -32768, 32767),
        np.clip(s * bank.duty * PWM_FULL_SCALE, -32768, 32767),
        s * bank.traj_position + base,
        s * (bank.traj_velocity / bank.params.ticks_per_rad) / VELOCITY_UNIT_RAD_S,
        table.volts * 10,
        np.clip(bank.temperature, 0, 255),
        np.full(bank.n, int(horn.time * 1000) % 32768),
        moving,
        in_position | (ongoing << 1) | (table.profile_type << 4),
    )
    return [tuple(row) for row in np.rint(np.column_stack(columns)).astype(np.int64).tolist()]




def bounded(limit: float) -> st.SearchStrategy[float]:
    """Finite floats within ±limit."""
    return st.floats(-limit, limit, allow_nan=False, allow_infinity=False)


@st.composite
def servo_state(draw: st.DrawFn) -> dict:
    reverse = draw(st.booleans())
    goal = draw(bounded(2e6))
    traj = draw(st.one_of(st.just(goal), bounded(2e6)))
    return {
        "model": draw(st.sampled_from(MODELS)),
        "sign": -1.0 if reverse else 1.0,
        "mirror": 4096.0 if reverse else 0.0,
        "offset": float(draw(st.integers(-1_044_479, 1_044_479))),
        "threshold": float(draw(st.integers(0, 1023))),
        "profile": draw(st.integers(0, 3)),
        "volts": draw(st.sampled_from((3.7, 5.0, 6.0, 11.1, 12.0))),
        "ticks": draw(st.one_of(st.just(goal), bounded(2e6))),
        "velocity": draw(bounded(1e3)),
        "current": draw(bounded(1e3)),
        "duty": draw(bounded(1e2)),
        "traj": traj,
        "traj_velocity": draw(bounded(1e7)),
        "goal": goal,
        "temperature": draw(st.floats(-100.0, 1000.0)),
        "mode": draw(st.sampled_from(SUPPORTED_MODES)),
        "on": draw(st.booleans()),
    }


def fixed_state(k: int) -> dict:
    """A servo of the LEAP Hand in mode 5, torque on, tracking its goal."""
    return {"model": "XC330-M288-T", "sign": 1.0, "mirror": 0.0, "offset": 0.0,
            "threshold": 10.0, "profile": 0, "volts": 5.0, "ticks": 2048.0 + k,
            "velocity": 0.1 * k, "current": 0.05 * k, "duty": 0.1, "traj": 2050.0,
            "traj_velocity": 0.0, "goal": 2050.0, "temperature": 30.0, "mode": 5, "on": True}


def make_table(states: list[dict], time_s: float) -> PresentTable:
    specs = [servo_spec(s["model"]) for s in states]
    bank = ServoBank(MotorParams.from_specs(specs))
    c = bank.command

    def column(key: str) -> np.ndarray:
        return np.array([s[key] for s in states], dtype=float)

    bank.current, bank.duty, bank.temperature = column("current"), column("duty"), column(
        "temperature"
    )
    bank.traj_position, bank.traj_velocity = column("traj"), column("traj_velocity")
    c.goal_position[:] = column("goal")
    c.mode[:] = [s["mode"] for s in states]
    c.torque_on[:] = [s["on"] for s in states]
    horn = Horn(column("ticks"), column("velocity"), steps=1, time=time_s)
    units = [sp.current_unit_A if sp.has_current_sensing else 1e-3 for sp in specs]
    table = PresentTable(bank, horn, units, servo_ids=[10 + k for k in range(len(states))])
    table.sign[:], table.mirror[:], table.offset[:] = (
        column("sign"), column("mirror"), column("offset")
    )
    table.moving_threshold[:] = column("threshold")
    table.profile_type[:] = [s["profile"] for s in states]
    table.volts[:] = column("volts")
    table.frame_changed()
    return table


@settings(max_examples=300, deadline=None)
@given(st.lists(servo_state(), min_size=1, max_size=16), st.floats(0.0, 1e4))
def test_present_rows_are_the_register_definitions(states, time_s):
    table = make_table(states, time_s)
    rows = table.rows()
    assert len(rows) == len(states) and all(len(r) == len(PRESENT_ITEMS) for r in rows)
    assert rows == reference_rows(table)


def test_present_rows_are_cached_until_a_step_or_a_register_change():
    states = [fixed_state(k) for k in range(3)]
    table = make_table(states, 1.0)
    first = table.rows()
    table.bank.current = table.bank.current + 1.0  # not seen: same step, same version
    assert table.rows() is first
    table.version += 1
    assert table.rows() == reference_rows(table)


@pytest.mark.parametrize("field", ["ticks", "velocity", "current", "temperature"])
def test_a_diverged_simulation_is_an_error_naming_the_servo(field):
    states = [fixed_state(k) for k in range(4)]
    states[2][field] = float("nan")
    table = make_table(states, 1.0)
    with pytest.raises(SimulationDivergedError, match="servo ID 12: present values are not finite"):
        table.rows()
