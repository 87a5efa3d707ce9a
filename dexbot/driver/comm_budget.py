"""The communication budget: how many communication errors a run may have."""

from __future__ import annotations

from dexbot.errors import BusError, SafetyError


class CommBudget:
    """A bounded budget of communication errors: consecutive, and in total over a run."""

    def __init__(self, max_consecutive: int = 5, max_total: int = 50):
        if max_consecutive < 1 or max_total < 1:
            raise SafetyError(
                f"CommBudget: expected limits ≥ 1, found consecutive={max_consecutive}, "
                f"total={max_total}"
            )
        self.max_consecutive = max_consecutive
        self.max_total = max_total
        self.consecutive = 0
        self.total = 0

    def success(self) -> None:
        self.consecutive = 0

    def failure(self, exc: BaseException) -> None:
        """Count one error; raise BusError (from `exc`) once the budget is exhausted."""
        self.consecutive += 1
        self.total += 1
        if self.consecutive >= self.max_consecutive or self.total >= self.max_total:
            raise BusError(
                f"communication error budget exhausted: {self.consecutive} consecutive "
                f"(limit {self.max_consecutive}), {self.total} in total (limit "
                f"{self.max_total}); last: {exc}"
            ) from exc
