"""What an emulated servo's control table tells the servo model: its entry of the bank's command.

The servo model (`dexbot.sim.servo_model.ServoBank`) works in the servo's actual frame and SI
units; the registers are in the register frame and servo units. `BankEntry` converts: goal
positions through the register frame (Present = s·A + c + offset, `dexbot.mockbus.servo`),
velocities in 0.229 rpm, currents in the model's current unit, PWM in 885ths of the supply, and
fills the per-servo constants of the present-value table (`dexbot.mockbus.present`).
"""

from __future__ import annotations

from collections.abc import Collection

from dexbot.mockbus.present import PresentTable
from dexbot.servo.facts import VELOCITY_UNIT_RAD_S
from dexbot.sim.servo_command import PWM_FULL_SCALE
from dexbot.sim.servo_model import ServoBank

Frame = tuple[int, int, int]
"""(s, c, offset) of the register frame: Present = s·A + c + offset."""

GOAL_CAPS = frozenset({"Goal PWM", "Goal Current", "Goal Velocity"})
"""Goals whose change the bank takes without deriving its constants again (`goals_changed`)."""
DERIVED_ITEMS = frozenset({
    "Torque Enable", "Operating Mode", "Goal PWM", "Goal Current", "Goal Velocity",
    "Current Limit", "PWM Limit", "Velocity Limit", "Position P Gain", "Position I Gain",
    "Position D Gain", "Velocity P Gain", "Velocity I Gain", "Feedforward 1st Gain",
    "Feedforward 2nd Gain", "Profile Velocity", "Profile Acceleration", "Drive Mode",
    "Homing Offset",
})
"""Items whose change alters the servo model's derived constants (else: a goal-only update)."""
PRESENT_CONSTANT_ITEMS = frozenset({"Moving Threshold"})
"""Items that change present values without being part of the servo model's command."""


def goals_only(names: set[str]) -> bool:
    """Whether a change of items `names` reaches the servo model as goals only (`goals`)."""
    return not (names & DERIVED_ITEMS) - GOAL_CAPS and not names & PRESENT_CONSTANT_ITEMS


class BankEntry:
    """Entry `index` of `bank`'s command, driven by one servo's register values.

    Args:
        bank: the servo bank.
        index: this servo's entry.
        present: the bank's present-value table (its per-servo constants are filled here).
        current_unit_A: the model's current unit [A] (1 mA for a model without current sensing).
    """

    def __init__(
        self, bank: ServoBank, index: int, present: PresentTable, current_unit_A: float
    ) -> None:
        self.bank, self.index, self.present = bank, index, present
        self.current_unit_A = current_unit_A
        self.velocity_unit_rad_s = VELOCITY_UNIT_RAD_S

    def goals(self, values: dict[str, int], names: Collection[str], frame: Frame) -> None:
        """Take the goals among `names` from `values` (no other item changed the command)."""
        c, i = self.bank.command, self.index
        s, mirror, offset = frame
        caps = False
        for name in names:
            if name == "Goal Position":  # register frame -> actual frame
                c.goal_position[i] = s * (values[name] - mirror - offset)
            elif name == "Goal Current":
                c.goal_current[i] = s * values[name] * self.current_unit_A
                caps = True
            elif name == "Goal PWM":
                c.goal_pwm[i] = s * values[name] / PWM_FULL_SCALE
                caps = True
            elif name == "Goal Velocity":
                c.goal_velocity[i] = s * values[name] * self.velocity_unit_rad_s
                caps = True
        if caps:
            self.bank.goals_changed()

    def full(self, values: dict[str, int], frame: Frame, input_voltage_V: float) -> None:
        """Take the whole command, and the present-value constants, from `values`."""
        c, i, table = self.bank.command, self.index, self.present
        s, mirror, offset = frame
        table.sign[i], table.mirror[i], table.offset[i] = s, mirror, offset
        table.moving_threshold[i] = values["Moving Threshold"]
        pv, pa = values["Profile Velocity"], values["Profile Acceleration"]
        table.profile_type[i] = (0 if pa == 0 else 2) if pv == 0 else (1 if pa == 0 else 3)
        table.volts[i] = input_voltage_V
        table.frame_changed()
        velocity_unit, current_unit = self.velocity_unit_rad_s, self.current_unit_A
        c.torque_on[i] = values["Torque Enable"] == 1
        c.mode[i] = values["Operating Mode"]
        c.goal_position[i] = s * (values["Goal Position"] - mirror - offset)
        c.goal_velocity[i] = s * values["Goal Velocity"] * velocity_unit
        c.goal_current[i] = s * values["Goal Current"] * current_unit
        c.goal_pwm[i] = s * values["Goal PWM"] / PWM_FULL_SCALE
        c.current_limit[i] = values["Current Limit"] * current_unit
        c.pwm_limit[i] = values["PWM Limit"] / PWM_FULL_SCALE
        c.velocity_limit[i] = values["Velocity Limit"] * velocity_unit
        c.p_gain[i] = values["Position P Gain"]
        c.i_gain[i] = values["Position I Gain"]
        c.d_gain[i] = values["Position D Gain"]
        c.velocity_p_gain[i] = values["Velocity P Gain"]
        c.velocity_i_gain[i] = values["Velocity I Gain"]
        c.ff1_gain[i] = values["Feedforward 1st Gain"]
        c.ff2_gain[i] = values["Feedforward 2nd Gain"]
        c.profile_velocity[i] = values["Profile Velocity"]
        c.profile_acceleration[i] = values["Profile Acceleration"]
        c.time_based_profile[i] = bool(values["Drive Mode"] & 0x04)
        c.supply_voltage[i] = input_voltage_V
        self.bank.command_changed()
