"""Settings of the per-frame synthesis solver."""

from __future__ import annotations

import dataclasses
import enum
import os
from dataclasses import dataclass
from typing import Any

from dexbot.errors import PlanningError


class NLPSolver(str, enum.Enum):
    """The per-frame NLP solver."""

    SQP = "sqp"
    """casadi sqpmethod with the qrqp active-set QP and the exact Hessian."""
    IPOPT = "ipopt"
    """Ipopt, warm-started (warm_start_init_point, μ₀ 1e-6)."""


SQP_QP_MAX_ITER = 50
"""Active-set iterations allowed to the QP of one SQP step (qrqp's default: 1000): a QP on a
nearly singular KKT system can take hundreds; the cap ends such a solve early and the loop
fails over to Ipopt."""


@dataclass(frozen=True)
class SynthesisOptions:
    """Solver settings.

    Attributes:
        solver: "sqp" (default) or "ipopt" (an `NLPSolver` or its name; stored as NLPSolver).
        regularization: ε of the proximal term (`rows.objective`).
        tol: tolerance on the scaled constraint violation and on stationarity (rows in
            mm, in torque caps and in 1; the SQP's tol_pr and tol_du, Ipopt's tol). 1e-7 is
            1e-10 m on Eq. 6 and 1e-7 τ̄ on Eq. 5, four orders inside the plan checks' 1e-6;
            the SQP converges quadratically, so its last step usually lands far inside it
            (with 1e-8, 47 % of turn_box_wrist's frames took a third SQP iteration for a
            step of ~1e-7 that 1e-7 does without).
        max_iter: iteration cap per frame.
        jit: generate the SQP's functions as C (`compiled`: once per contact structure,
            cached on disk): True, False, or None (default) for "when a C compiler exists,
            unless $DEXBOT_JIT is 0". Without a compiler the SX virtual machine runs them.
        convexify: the SQP's Hessian made positive definite before each QP (casadi's
            "eigen-reflect": negative eigenvalues reflected). The retry of a frame the plain
            SQP fails on (an added contact's approach, where the exact Hessian is indefinite);
            as the first solver it fails more often than it helps.
    """

    solver: NLPSolver | str = NLPSolver.SQP
    regularization: float = 1e-6
    tol: float = 1e-7
    max_iter: int = 60
    jit: bool | None = None
    convexify: bool = False

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "solver", NLPSolver(self.solver))
        except ValueError:
            raise PlanningError(f"unknown synthesis solver {self.solver!r}; expected one of "
                                f"{[s.value for s in NLPSolver]}") from None

    @property
    def solver_name(self) -> str:
        """The solver's name ("sqp", "ipopt")."""
        return NLPSolver(self.solver).value

    def wants_jit(self) -> bool:
        """Whether generated C is asked for (the SQP only; Ipopt always runs on SX)."""
        if self.solver is not NLPSolver.SQP:
            return False
        if self.jit is None:
            return os.environ.get("DEXBOT_JIT", "1").strip() not in ("0", "false", "no")
        return bool(self.jit)

    def key(self) -> tuple[Any, ...]:
        return (self.solver_name, self.regularization, self.tol, self.max_iter, self.jit,
                self.convexify)

    def convexified(self) -> SynthesisOptions:
        """These settings with the Hessian convexified (the SQP's retry)."""
        return dataclasses.replace(self, convexify=True)
