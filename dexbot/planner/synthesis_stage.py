"""Step 2 of the loop (Fig. 2): frame k's hand-motion synthesis (§5), static friction first,
sliding where it must, each attempt through the solvers in turn (the SQP, its convexified
retry, Ipopt)."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import PlanningError
from dexbot.planner.contact_book import ContactBook
from dexbot.planner.contact_update import contact_input
from dexbot.planner.contacts import Contact
from dexbot.planner.force_stage import ForceStage
from dexbot.planner.forces import ForcePlan
from dexbot.planner.plan_types import PlanOptions
from dexbot.planner.synthesis import (
    ContactInput,
    ContactSlot,
    FrameInput,
    FrameResult,
    HandSynthesizer,
    NLPSolver,
    SynthesisOptions,
    SynthesizerCache,
)

Vec = NDArray[np.float64]

BUILD_LOCK = threading.Lock()
"""Held while a synthesizer is looked up or built: casadi builds its expressions with the GIL
held but is not safe to build two graphs from two threads (the hands of
`MultiPlanner(parallel_hands=True)` run on threads), so builds never overlap."""

CONVEXIFIED_SUFFIX = "+convexified"
"""Appended to the solver name of a frame solved by the SQP's convexified retry."""


class SynthesisStage:
    """The synthesis of the frames of one plan run.

    Args:
        book: the plan's contacts.
        forces: the plan's force stage (the wrench of a two-contact hold).
        cache: the synthesizers, one per contact structure and solver.
        options: the run's settings.
    """

    def __init__(self, book: ContactBook, forces: ForceStage, cache: SynthesizerCache,
                 options: PlanOptions):
        self.book = book
        self.forces = forces
        self.cache = cache
        self.options = options
        self._solvers: dict[bool, list[SynthesisOptions]] = {}  # approaching -> `solvers`
        self._synthesizers: dict[tuple[Any, ...], HandSynthesizer] = {}  # (ids, options)

    def synthesizer(self, contacts: list[Contact], slots: list[ContactSlot],
                    options: SynthesisOptions) -> tuple[HandSynthesizer, float]:
        """The cache's synthesizer of these contacts' structure and `options`, and the time [s]
        spent building it (0 when it existed). Memoised by the contacts' ids: a contact's slot
        is fixed when it is made (`ContactBook.register`), so the ids fix the cache's key,
        whose patch keys would otherwise be rounded and hashed again every frame."""
        memo = (tuple(c.id for c in contacts), id(options))
        syn = self._synthesizers.get(memo)
        if syn is not None:
            return syn, 0.0
        book, wrist = self.book, self.book.wrist
        with BUILD_LOCK:
            n_cached = len(self.cache)
            syn = self.cache.get([book.hand], 1, slots, options,
                                 (wrist.base_mode,) if wrist.moving else None)
        self._synthesizers[memo] = syn
        return syn, syn.build_time_s if len(self.cache) > n_cached else 0.0

    def solvers(self, inputs: list[ContactInput]) -> list[SynthesisOptions]:
        """The solvers a frame is tried with, in order: the SQP, its convexified retry, Ipopt
        (`fallback_ipopt`). While an added contact approaches (its receding slack open) the
        convexified SQP goes first: there the exact Hessian is indefinite and the plain SQP
        stalls (measured on the heavy lift: it failed on 2 of the 6 approach frames before,
        4 of 6 after the retry, each failure 7-13 iterations; convexified: 4-7 iterations, all
        six)."""
        approaching = any((ci.gap != 0).any() for ci in inputs)
        solvers = self._solvers.get(approaching)
        if solvers is not None:  # made once per run (options are frozen)
            return solvers
        opt = self.options
        solvers = [opt.synthesis]
        if opt.synthesis.solver is NLPSolver.SQP and not opt.synthesis.convexify:
            solvers.append(opt.synthesis.convexified())
            if approaching:
                solvers.reverse()
        if opt.fallback_ipopt and opt.synthesis.solver is not NLPSolver.IPOPT:
            solvers.append(SynthesisOptions(solver=NLPSolver.IPOPT,
                                            regularization=opt.synthesis.regularization,
                                            tol=opt.synthesis.tol, max_iter=200))
        self._solvers[approaching] = solvers
        return solvers

    def solve(self, k: int, contacts: list[Contact], plan: ForcePlan, q_prev: Vec,
              q_prev2: Vec, ubar: Vec, w_u: float, w_q: float, x_h: dict[str, Vec]
              ) -> tuple[FrameResult, list[ContactInput], str, float]:
        """Solve frame k. Static friction holds wherever it can: the frame is first solved with
        every established contact sticking; only if that is infeasible may the contacts that
        are sliding or whose planned force lies on the cone's boundary slide (§5.2). Each
        attempt tries the solvers of `solvers` in turn; `x_h`: contact id -> the world
        position of h at the last frame. Returns (result, inputs, solver, build
        time)."""
        opt, book = self.options, self.book
        slots = book.slots(contacts)
        line_wrench = self.forces.line_wrench(k, contacts)
        built = 0.0
        attempts: list[str] = []
        last: FrameResult | None = None
        for allow_slide in (False, True):
            inputs, may = [], []
            for i, c in enumerate(contacts):
                ci, m = contact_input(self.book, c, i, plan, k, q_prev, allow_slide, x_h)
                inputs.append(ci)
                may.append(m)
            if allow_slide and not any(may):
                break
            wrist = book.wrist
            frame = FrameInput(
                dt=book.dt, q_prev=q_prev, q_prev2=q_prev2, ubar=ubar,
                base_poses=[wrist.pose(k)],
                object_rot=[book.states.rotation[k]], object_pos=[book.states.position_m[k]],
                contacts=inputs, w_u=w_u, w_q=w_q, line_wrench=line_wrench,
                bases=[wrist.input(k)] if wrist.moving else None,
            )
            for so in self.solvers(inputs):
                syn, build_s = self.synthesizer(contacts, slots, so)
                built += build_s
                res = syn.solve(frame)
                if last is not None:
                    res.solve_time_s += last.solve_time_s
                last = res
                mode = "slide allowed" if allow_slide else "stick"
                label = so.solver_name + (CONVEXIFIED_SUFFIX if so.convexify else "")
                attempts.append(f"{label}/{mode}: {res.status}, violation "
                                f"{res.max_residual:.3g}")
                if res.success and res.max_residual <= opt.residual_tol:
                    return res, inputs, label, built
                syn.reset_warm_start()
        assert last is not None
        worst = max(last.residuals, key=lambda g: last.residuals[g]) if last.residuals else ""
        raise PlanningError(
            f"frame {k} (t = {float(book.task.frame_time_s(k)):.3f} s): hand synthesis failed; "
            f"attempts {attempts}; worst constraint group {worst!r} "
            f"({last.residuals.get(worst)}); expected a violation ≤ {opt.residual_tol:g}. "
            f"Contacts {[c.id for c in contacts]}; the motion may ask more than the hand's "
            "joint, speed or torque limits allow"
        )
