"""Several hands as one chain of joints, for the driver's one cycle (see `dexbot.bus.multi_bus`).

`HandSet` puts the hands the user named, one per role (in the plan's role order), one after the
other: its joints are named `role/joint` (so every refusal, clamp and read-back fault names the
hand), its limits and servos are each hand's own, concatenated. Every check of the driver is
per joint, so on a HandSet it is per hand, against that hand's own limits. `stack_models` does
the same for the hands' torque models (one torque mode for all).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from dexbot.driver.torque import TorqueModel
from dexbot.errors import ConfigError
from dexbot.robot import Hand
from dexbot.robot.limits import LimitArrays
from dexbot.robot.servo_map import JointServo


class HandSet:
    """The hands of a several-hand plan, role → `Hand`, as one chain (module docstring).

    Duck-types what the driver's player and read-back checks use of a `Hand`: `name`,
    `joint_names`, `n_joints`, `servo_ids`, `servos`, `limits`; `slices[role]` are a hand's
    joints in it.
    """

    def __init__(self, hands: Mapping[str, Hand]):
        if not hands:
            raise ConfigError("HandSet: expected at least one hand, found none")
        self.hands = dict(hands)
        self.roles = tuple(self.hands)
        self.slices: dict[str, slice] = {}
        start = 0
        for role, hand in self.hands.items():
            self.slices[role] = slice(start, start + hand.n_joints)
            start += hand.n_joints
        self.n_joints = start
        self.name = " + ".join(f"{role}: {h.name}" for role, h in self.hands.items())
        self.joint_names = [f"{role}/{j}" for role, h in self.hands.items() for j in h.joint_names]
        self.servo_ids = [i for h in self.hands.values() for i in h.servo_ids]
        self.servos: tuple[JointServo, ...] = tuple(
            s for h in self.hands.values() for s in h.servos
        )
        parts = [h.limits for h in self.hands.values()]
        self.limits = LimitArrays(
            **{
                f.name: np.concatenate([getattr(p, f.name) for p in parts])
                for f in dataclasses.fields(LimitArrays)
            }
        )

    def split(self, values: np.ndarray) -> dict[str, np.ndarray]:
        """role → that hand's part of per-joint `values` (last axis)."""
        return {role: values[..., s] for role, s in self.slices.items()}


def stack_models(models: Mapping[str, TorqueModel]) -> TorqueModel:
    """One `TorqueModel` of several hands' (role order): per-joint arrays concatenated; the
    torque mode and the scalar settings must agree (ConfigError naming the roles)."""
    items = list(models.items())
    fields = dataclasses.fields(TorqueModel)
    arrays: dict[str, Any] = {}
    first_role, first = items[0]
    for f in fields:
        values = [getattr(m, f.name) for _, m in items]
        if isinstance(values[0], np.ndarray):
            arrays[f.name] = np.concatenate(values)
        elif values[0] is None:
            if any(v is not None for v in values):
                raise ConfigError(f"the hands' torque models differ in {f.name}")
        else:
            for role, m in items[1:]:
                if getattr(m, f.name) != getattr(first, f.name):
                    hint = " (pass --mode)" if f.name == "mode" else ""
                    raise ConfigError(
                        f"hand {role!r} has {f.name} {getattr(m, f.name)} and hand "
                        f"{first_role!r} {getattr(first, f.name)}; expected one for all "
                        f"hands{hint}"
                    )
    return dataclasses.replace(first, **arrays)
