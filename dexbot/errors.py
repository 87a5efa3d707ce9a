"""The exceptions of dexbot: one root, `DexbotError`, and specific kinds beneath it.

Each specific error also inherits the builtin it corresponds to where one fits, so callers can
catch either (a bus timeout is a `TimeoutError` too).
"""

from __future__ import annotations


class DexbotError(Exception):
    """Root of every error dexbot raises on purpose."""


class ConfigError(DexbotError, ValueError):
    """A data file (URDF, servo map, task, trajectory) is missing, malformed or inconsistent."""


class HandDescriptionError(ConfigError):
    """A hand folder (URDF + servo map) is broken or inconsistent."""


class UnknownServoModelError(ConfigError, KeyError):
    """A servo model name or number that dexbot has no data for."""

    def __str__(self) -> str:  # KeyError would quote the message otherwise.
        return str(self.args[0]) if self.args else ""


class TaskError(ConfigError):
    """A manipulation task file is malformed or physically meaningless."""


class PlanningError(DexbotError, RuntimeError):
    """The planner could not produce a plan (infeasible forces, failed synthesis)."""


class InfeasibleWrenchError(PlanningError):
    """No contact forces balance the object's wrench over the whole window."""


class TrajectoryError(ConfigError):
    """A trajectory file fails validation (NaN, limit violation, unknown joint ...)."""


class BusError(DexbotError, OSError):
    """Communication with the servos failed."""


class BusTimeoutError(BusError, TimeoutError):
    """A servo did not answer in time."""


class PortError(BusError):
    """The serial port could not be opened or vanished."""


class ServoFaultError(BusError):
    """A servo reported a hardware error or a read-back check tripped."""


class ServoRefusedError(BusError):
    """A servo answered, but refused an instruction (an error status: access, data range,
    instruction) or did not take what was written."""


class SafetyError(DexbotError, RuntimeError):
    """A command or a read-back violated a safety limit."""


class DexbotWarning(UserWarning):
    """Root of dexbot's warnings: something was taken with a repair or may not be realised; the
    command line prints each as one line `dexbot: warning: ...`."""
