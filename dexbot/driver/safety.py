"""The safety layer, one name away: what `dexbot.driver` checks, each in a module of its own.

- `trajectory_check`: `validate_trajectory` (and `check_plan_hand`, `read_trajectory`,
  `align_to_hand`): every violation of a plan against the hand's joint names, servo IDs and
  effective limits, NaN/Inf and time order, in one `ValidationReport`; playback refuses before
  opening a port if it fails.
- `limiter`: `CommandLimiter`, on every cycle: clamps (or stops on, as configured) goals outside
  the position limits, steps larger than the velocity limit allows, currents beyond the current
  limit; `validate_stream` checks a whole stream of goals in advance. The buses' stateless last
  guard is `dexbot.bus.guard`.
- `monitor`: `FeedbackMonitor`: tracking error, over-current, temperature, voltage, hardware
  errors and the Bus Watchdog on what is read back.
- `comm_budget`: `CommBudget`, a bounded budget of communication errors.
The limits are always the hand's effective `LimitArrays` (`Hand.limits`), those the planner used.
This module only gathers the names (for callers that import them from here).
"""

from __future__ import annotations

from dexbot.driver.comm_budget import CommBudget
from dexbot.driver.limiter import CommandLimiter, LimitAction, LimiterResult, validate_stream
from dexbot.driver.monitor import FeedbackMonitor, ReadbackLimits, WatchdogExpiredError
from dexbot.driver.trajectory_check import (
    REFUSAL_LISTED,
    HandMismatchError,
    TrajectoryRefusedError,
    ValidationReport,
    Violation,
    align_to_hand,
    check_plan_hand,
    read_trajectory,
    validate_trajectory,
)

__all__ = [
    "REFUSAL_LISTED",
    "CommBudget",
    "CommandLimiter",
    "FeedbackMonitor",
    "HandMismatchError",
    "LimitAction",
    "LimiterResult",
    "ReadbackLimits",
    "TrajectoryRefusedError",
    "ValidationReport",
    "Violation",
    "WatchdogExpiredError",
    "align_to_hand",
    "check_plan_hand",
    "read_trajectory",
    "validate_stream",
    "validate_trajectory",
]
