"""The casadi solver of a `SynthesisNLP`: sqpmethod with qrqp (exact Hessian) or Ipopt."""

from __future__ import annotations

from typing import Any

import casadi as cs

from dexbot.planner.synthesis.options import SQP_QP_MAX_ITER, NLPSolver, SynthesisOptions

CONVEXIFY_STRATEGY = "eigen-reflect"
"""How `SynthesisOptions.convexify` makes the SQP's Hessian positive definite (measured on the
heavy lift's approach frames: "eigen-reflect" converges where the exact Hessian and
"regularize" stall; "eigen-clip" fails on the next frame)."""


def solver_options(o: SynthesisOptions) -> dict[str, Any]:
    """nlpsol options of `o` (without any code generation)."""
    common: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    if o.solver is NLPSolver.IPOPT:
        return {
            **common,
            "ipopt": {
                "print_level": 0, "sb": "yes", "tol": o.tol, "constr_viol_tol": o.tol,
                "max_iter": o.max_iter, "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9,
                "mu_init": 1e-6, "mu_strategy": "adaptive",
                # Ipopt relaxes bounds by 1e-8 internally; project the final point back
                # into them (the default since 3.14 is "no"), so |u| ≤ τ̄ holds exactly
                "honor_original_bounds": "yes",
            },
        }
    convexify = {"convexify_strategy": CONVEXIFY_STRATEGY} if o.convexify else {}
    return {
        **common,
        **convexify,
        "qpsol": "qrqp",
        "qpsol_options": {"max_iter": SQP_QP_MAX_ITER,
                          "print_iter": False, "print_header": False,
                          "print_info": False, "error_on_fail": False},
        "print_header": False, "print_iteration": False, "print_status": False,
        "max_iter": o.max_iter, "tol_pr": o.tol, "tol_du": o.tol,
        "min_step_size": 1e-14,
    }


def plugin(o: SynthesisOptions) -> str:
    """The nlpsol plugin of `o`."""
    return "ipopt" if o.solver is NLPSolver.IPOPT else "sqpmethod"


def make_solver(problem: dict[str, Any], o: SynthesisOptions) -> cs.Function:
    """The nlpsol of `problem` with the settings `o`, evaluated by casadi's SX virtual machine
    (`compiled` generates C instead)."""
    return cs.nlpsol("synthesis", plugin(o), problem, solver_options(o))
