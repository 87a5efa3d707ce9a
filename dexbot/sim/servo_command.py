"""The servo model's inputs: what a bank of Dynamixel X servos is told, and what they are made of.

`ServoCommand` holds the register values that drive the model (`dexbot.sim.servo_model.ServoBank`)
in SI units and the servo's *actual* frame (before Homing Offset and Drive Mode, which the
register layer applies); `MotorParams` the electromechanical constants of each servo's model
(`dexbot/servo/specs.yaml`). Operating modes are the e-manual's Operating Mode(11) values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dexbot.servo.specs import ServoSpec

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

PWM_FULL_SCALE = 885.0
"""Goal/Present PWM units at 100 % duty (e-manual: PWM Limit(36) 0 ~ 885, 0.113 %)."""
MODE_CURRENT = 0
MODE_VELOCITY = 1
MODE_POSITION = 3
MODE_EXTENDED_POSITION = 4
MODE_CURRENT_POSITION = 5
MODE_PWM = 16
SUPPORTED_MODES = (0, 1, 3, 4, 5, 16)



@dataclass(frozen=True)
class MotorParams:
    """Constant electromechanical parameters of each servo of a bank (arrays of length n)."""

    torque_constant_Nm_per_A: FloatArray
    resistance_ohm: FloatArray
    current_unit_A: FloatArray
    ticks_per_rad: FloatArray
    nominal_voltage_V: FloatArray

    @classmethod
    def from_specs(cls, specs: list[ServoSpec]) -> MotorParams:
        """Parameters from the specification of each servo's model."""
        return cls(
            torque_constant_Nm_per_A=np.array([s.torque_constant_Nm_per_A for s in specs]),
            resistance_ohm=np.array([s.stall_voltage_V / s.stall_current_A for s in specs]),
            current_unit_A=np.array(
                [s.current_unit_A if s.has_current_sensing else 1e-3 for s in specs]
            ),
            ticks_per_rad=np.array([s.position_resolution / (2 * math.pi) for s in specs]),
            nominal_voltage_V=np.array([s.stall_voltage_V for s in specs]),
        )

    @property
    def n(self) -> int:
        return len(self.torque_constant_Nm_per_A)


def _zeros(n: int) -> FloatArray:
    return np.zeros(n)


@dataclass
class ServoCommand:
    """What each servo is told to do, in the actual frame (arrays of length n).

    Attributes:
        torque_on: Torque Enable.
        mode: Operating Mode (0, 1, 3, 4, 5, 16).
        goal_position: [ticks].
        goal_velocity: velocity mode's goal [rad/s].
        goal_current: mode 0's current, mode 5's cap (magnitude) [A].
        goal_pwm: PWM mode's duty, other modes' duty cap (magnitude) [fraction].
        current_limit: Current Limit(38) [A].
        pwm_limit: PWM Limit(36) [fraction].
        velocity_limit: Velocity Limit(44) [rad/s].
        p_gain, i_gain, d_gain: Position P/I/D Gain registers [raw].
        velocity_p_gain, velocity_i_gain: Velocity P/I Gain registers [raw].
        ff1_gain, ff2_gain: Feedforward 1st/2nd Gain registers [raw].
        profile_velocity: Profile Velocity(112) [raw: 0.229 rpm, or ms when time-based].
        profile_acceleration: Profile Acceleration(108) [raw: 214.577 rpm², or ms].
        time_based_profile: Drive Mode bit 2.
        supply_voltage: input voltage [V].
    """

    n: int
    torque_on: BoolArray = field(init=False)
    mode: IntArray = field(init=False)
    goal_position: FloatArray = field(init=False)
    goal_velocity: FloatArray = field(init=False)
    goal_current: FloatArray = field(init=False)
    goal_pwm: FloatArray = field(init=False)
    current_limit: FloatArray = field(init=False)
    pwm_limit: FloatArray = field(init=False)
    velocity_limit: FloatArray = field(init=False)
    p_gain: FloatArray = field(init=False)
    i_gain: FloatArray = field(init=False)
    d_gain: FloatArray = field(init=False)
    velocity_p_gain: FloatArray = field(init=False)
    velocity_i_gain: FloatArray = field(init=False)
    ff1_gain: FloatArray = field(init=False)
    ff2_gain: FloatArray = field(init=False)
    profile_velocity: FloatArray = field(init=False)
    profile_acceleration: FloatArray = field(init=False)
    time_based_profile: BoolArray = field(init=False)
    supply_voltage: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        n = self.n
        self.torque_on = np.zeros(n, dtype=bool)
        self.mode = np.full(n, MODE_POSITION, dtype=np.int64)
        for name in (
            "goal_position", "goal_velocity", "goal_current", "p_gain", "i_gain", "d_gain",
            "velocity_p_gain", "velocity_i_gain", "ff1_gain", "ff2_gain", "profile_velocity",
            "profile_acceleration",
        ):
            setattr(self, name, _zeros(n))
        self.goal_pwm = np.ones(n)
        self.pwm_limit = np.ones(n)
        self.current_limit = np.full(n, np.inf)
        self.velocity_limit = np.full(n, np.inf)
        self.time_based_profile = np.zeros(n, dtype=bool)
        self.supply_voltage = np.zeros(n)
