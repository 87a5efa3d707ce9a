"""The synthesis SQP's QP with a convexified Hessian: per-solve CPU, SQP iterations and QP time
of the current solver (exact Hessian, qrqp) against sqpmethod's `convexify_strategy` variants
with qrqp or DAQP, on the same frames.

Each scenario is planned twice with the default options (the second run steady); every
`HandSynthesizer.solve` of the second run is recorded with its frame input and warm start, and
then replayed, each frame from the same recorded warm start, by each variant's solver (built
on the same NLP; casadi's SX machine evaluates the functions, the QP solvers and the
convexification are compiled C++ either way). Printed per scenario and variant: CPU per solve
(thread time, fastest of the passes), SQP iterations per solve, QP time per solve (casadi's
`t_proc_QP`), failed solves, and the largest difference of q and u against the current
solver. The approach frames (solved by the convexified SQP first, `synthesis_stage`) are
replayed separately.

    python benchmarks/bench_convexify.py [--scenarios turn_box_wrist,...] [--passes 3]

The last line is `convexify_best=<variant>`: over the scenarios run, the fastest variant that
fails on no more frames than the current solver (or "current"). Figures and conclusions:
docs/planner.md, "Sixth round (sqp)".
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as cs
import numpy as np

from dexbot.planner.synthesis import frame_numbers
from dexbot.planner.synthesis import synthesizer as syn_mod
from dexbot.planner.synthesis.compiled import _cwd
from dexbot.planner.synthesis.options import SQP_QP_MAX_ITER
from dexbot.planner.synthesis.solver import make_solver, solver_options
from dexbot.robot import Hand
from dexbot.task import load_task

SCENARIOS = ("turn_box_wrist", "tilt_box_wrist_joints", "bottle_twist", "lift_box_heavy")

QRQP = {"qpsol": "qrqp"}
DAQP = {"qpsol": "daqp", "qpsol_options": {"error_on_fail": False}}

VARIANTS: dict[str, dict[str, Any]] = {
    "current": {},
    "reflect+qrqp": {"convexify_strategy": "eigen-reflect", **QRQP},
    "clip+qrqp": {"convexify_strategy": "eigen-clip", **QRQP},
    "regularize+qrqp": {"convexify_strategy": "regularize", **QRQP},
    "reflect+daqp": {"convexify_strategy": "eigen-reflect", **DAQP},
    "clip+daqp": {"convexify_strategy": "eigen-clip", **DAQP},
    "regularize+daqp": {"convexify_strategy": "regularize", **DAQP},
    # the exact Hessian plus a Gauss-Newton penalty rho J_e^T J_e of the equality rows (the
    # frames' rows with lbg == ubg): on the QP's feasible set J_e d = -g_e the added term is
    # constant, so the step is the same; only the QP's equality multipliers are shifted, by
    # -rho g_e(x_k), which vanishes at convergence (`gauss_newton_hessian`)
    "gn10+daqp": {"gauss_newton": 10.0, **DAQP},
    "gn100+daqp": {"gauss_newton": 100.0, **DAQP},
    "gn10+qrqp": {"gauss_newton": 10.0, **QRQP},
    # the same Hessian with the objective augmented by rho/2 |g_e|^2 (equality rows with a
    # zero target): the QP's step and its multipliers are then exactly those of the exact
    # Hessian's QP (rho J_e^T (J_e d + g_e) = 0 on its feasible set), and the dropped
    # rho sum g_i hess(g_i) term of the augmented Lagrangian cannot make it indefinite
    "al0.1+daqp": {"gauss_newton": 0.1, "augmented": True, **DAQP},
    "al1+daqp": {"gauss_newton": 1.0, "augmented": True, **DAQP},
    "al10+daqp": {"gauss_newton": 10.0, "augmented": True, **DAQP},
    "al100+daqp": {"gauss_newton": 100.0, "augmented": True, **DAQP},
}


def record(name: str, jit: bool = False) -> list[tuple[Any, Any, Any]]:
    """(synthesizer, frame input, warm start) of every synthesis solve of a steady plan."""
    from dexbot.planner.loop import Planner, PlanOptions
    from dexbot.planner.synthesis import SynthesisOptions, SynthesizerCache

    task = load_task(name)
    rec: list[tuple[Any, Any, Any]] = []
    on = [False]
    orig = syn_mod.HandSynthesizer.solve

    def solve(self, fr):
        if on[0]:
            w = self._warm
            rec.append((self, fr, None if w is None else syn_mod._Warm(
                w.x.copy(), w.lam_x.copy(), w.lam_g.copy(),
                None if w.before is None else w.before.copy())))
        return orig(self, fr)

    syn_mod.HandSynthesizer.solve = solve
    opt = PlanOptions(synthesis=SynthesisOptions(jit=jit))
    try:
        if task.several:
            from dexbot.planner.multi import MultiPlanner
            first = MultiPlanner(task, options=opt)  # a fresh planner each run (new caches)
            first.run()
            for r in first.runs:
                r.cache.wait_compiled()
            on[0] = True
            MultiPlanner(task, options=opt).run()
        else:
            cache = SynthesizerCache()
            hand = Hand.load(task.hand.name)
            Planner(task, hand, opt, cache).run()
            cache.wait_compiled()
            on[0] = True
            Planner(task, hand, opt, cache).run()
    finally:
        syn_mod.HandSynthesizer.solve = orig
    return rec


class IterationCounter(cs.Callback):
    """sqpmethod's `iteration_callback`, counting its calls (with a convexified Hessian,
    casadi 3.8.2's sqpmethod throws on `stats()`, so its iterations are counted this way)."""

    def __init__(self, n_x: int, n_g: int, n_p: int):
        cs.Callback.__init__(self)
        self.count = 0
        self._sizes = {"x": n_x, "f": 1, "g": n_g, "lam_x": n_x, "lam_g": n_g, "lam_p": n_p}
        self.construct("iterations", {})

    def get_n_in(self):
        return cs.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return cs.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return cs.Sparsity.dense(self._sizes[cs.nlpsol_out(i)], 1)

    def eval(self, arg):
        self.count += 1
        return [0]


EQUALITY_ROWS: dict[int, np.ndarray] = {}
"""Per synthesizer (by id): its rows that are equalities in every recorded frame."""


JIT: dict[str, Any] = {}
"""casadi code-generation options of the variants' functions (`--jit`; empty: SX machine)."""


def _in_jit_folder() -> contextlib.AbstractContextManager:
    """casadi writes the generated sources to the working directory: build in the JIT
    folder (nothing where there is no JIT)."""
    if not JIT:
        return contextlib.nullcontext()
    return _cwd(Path(JIT["jit_options"]["directory"]))


def jit_options() -> dict[str, Any]:
    """Generated C at the planner's best level (`compiled.JIT_FLAGS`), built in a temporary
    folder."""
    from dexbot.planner.synthesis.compiled import JIT_FLAGS, find_compiler

    compiler = find_compiler()
    if compiler is None:
        raise SystemExit("--jit: no C compiler found")
    return {"jit": True, "compiler": "shell", "jit_temp_suffix": True, "jit_cleanup": True,
            "jit_options": {"compiler": compiler, "flags": list(JIT_FLAGS), "verbose": False,
                            "directory": tempfile.mkdtemp(prefix="bench_convexify_") + "/"}}


def gauss_newton_hessian(syn, rho: float) -> cs.Function:
    """The Hessian of the Lagrangian of `syn`'s NLP plus rho J_e^T J_e (J_e: the Jacobian of
    its equality rows, `EQUALITY_ROWS`), as sqpmethod's `hess_lag`."""
    exact = make_solver(syn.nlp.problem, syn.options).get_function("nlp_hess_l")  # SX
    prob = syn.nlp.problem
    x, p = prob["x"], prob["p"]
    lam_f = cs.SX.sym("lam_f")
    lam_g = cs.SX.sym("lam_g", prob["g"].numel())
    rows = EQUALITY_ROWS[id(syn)]
    J = cs.jacobian(prob["g"][[int(i) for i in rows]], x)
    H = exact(x, p, lam_f, lam_g) + rho * cs.mtimes(J.T, J)
    with _in_jit_folder():
        return cs.Function("nlp_hess_l", [x, p, lam_f, lam_g], [H],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"], JIT)


def variant_solver(syn: syn_mod.HandSynthesizer, extra: dict[str, Any],
                   counter: IterationCounter | None = None) -> cs.Function:
    """The synthesizer's SQP with the options `extra` on top of its own (and `counter` as its
    iteration callback)."""
    opts = solver_options(syn.options)
    extra = dict(extra)
    rho = extra.pop("gauss_newton", None)
    problem = syn.nlp.problem
    if rho is not None:  # on the exact Hessian (not convexified on the approach frames)
        opts.pop("convexify_strategy", None)
        opts["hess_lag"] = gauss_newton_hessian(syn, rho)
        if extra.pop("augmented", False):
            g_e = problem["g"][[int(i) for i in EQUALITY_ROWS[id(syn)]]]
            problem = {**problem, "f": problem["f"] + rho / 2 * cs.sumsqr(g_e)}
    if counter is not None:
        opts["iteration_callback"] = counter
    if extra:
        opts = {**opts, **extra}
        qp = {"max_iter": SQP_QP_MAX_ITER, "print_iter": False, "print_header": False,
              "print_info": False, "error_on_fail": False}
        if extra.get("qpsol") == "daqp":
            qp = dict(extra.get("qpsol_options", {}))
        opts["qpsol_options"] = qp
    with _in_jit_folder():
        return cs.nlpsol("variant", "sqpmethod", problem, {**opts, **JIT})


def _qp_seconds(call) -> float | None:
    """casadi's cumulative QP time of a solver's buffer (None: no statistics)."""
    try:
        return float(call.stats().get("t_proc_QP", 0.0))
    except RuntimeError:
        return None


def replay(rec, solvers: dict[int, cs.Function], passes: int) -> dict[str, Any]:
    """Solve every recorded frame (from its recorded warm start) with `solvers` (by
    synthesizer): CPU per solve (the fastest pass), QP time, failures and the solutions."""
    saved = {id(s): (s._solver, s._call) for s, _, _ in rec}
    out: dict[str, Any] = {"cpu": np.inf}
    try:
        for s, _, _ in rec:
            s._solver, s._call = solvers[id(s)], None
        for _ in range(passes):
            cpu = 0.0
            qp: float | None = 0.0
            fails = 0
            q, u = [], []
            for s, fr, w in rec:
                s._warm = w
                before = _qp_seconds(s._call) if s._call is not None else 0.0
                t = time.thread_time()
                r = s.solve(fr)
                cpu += time.thread_time() - t
                after = _qp_seconds(s._call)
                qp = None if qp is None or after is None or before is None else \
                    qp + after - before
                fails += not r.success
                q.append(r.q)
                u.append(r.u)
            if cpu < out["cpu"]:
                out = {"cpu": cpu, "qp": qp, "fails": fails, "q": q, "u": u}
    finally:
        for s, _, _ in rec:
            s._solver, s._call = saved[id(s)]
    n = max(len(rec), 1)
    return {**out, "cpu": out["cpu"] / n, "qp": None if out["qp"] is None else out["qp"] / n,
            "n": n}


def count_iterations(rec, extra: dict[str, Any]) -> float:
    """SQP iterations per solve of the variant `extra` on the recorded frames (the callback
    also runs at the initial point: one call more than sqpmethod's `iter_count`)."""
    counters = {}
    solvers = {}
    for s, _, _ in rec:
        if id(s) not in solvers:
            L = s.layout
            counters[id(s)] = IterationCounter(L.n_x, L.n_g, L.n_p)
            solvers[id(s)] = variant_solver(s, extra, counters[id(s)])
    replay(rec, solvers, 1)
    return sum(c.count for c in counters.values()) / max(len(rec), 1) - 1.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--jit", action="store_true",
                        help="generated C for every solver (the current one from the planner's "
                             "cache, compiled there if missing; the variants compiled now)")
    args = parser.parse_args()
    if args.jit:
        JIT.update(jit_options())
    names = [v for v in args.variants.split(",") if v]
    totals = {v: [0.0, 0, True] for v in names}  # cpu sum, fails beyond current, ok
    for scenario in args.scenarios.split(","):
        rec = record(scenario, args.jit)
        groups = {"steady": [r for r in rec if not r[0].options.convexify],
                  "approach": [r for r in rec if r[0].options.convexify]}
        for group, frames in groups.items():
            if not frames:
                continue
            syns = {id(s): s for s, _, _ in frames}
            for k, sy in syns.items():  # the rows that are equalities in every frame
                eq = None
                for s2, fr, _ in frames:
                    if s2 is sy:
                        a = frame_numbers.frame_arrays(sy.nlp, sy.slots, fr)
                        now = (a.lbg == a.ubg) & (a.lbg == 0.0)
                        eq = now if eq is None else eq & now
                EQUALITY_ROWS[k] = np.flatnonzero(eq)
            base = None
            for v in names:
                solvers = {k: variant_solver(s, VARIANTS[v] if v != "current" else {})
                           for k, s in syns.items()}
                if v == "current":  # the synthesizer's own options (convexified on approach)
                    solvers = {k: s._solver for k, s in syns.items()}
                try:
                    r = replay(frames, solvers, args.passes)
                    it = count_iterations(frames, VARIANTS[v])
                except RuntimeError as e:
                    print(f"{scenario:24s} {group:8s} {v:16s} error: {str(e)[:100]}")
                    totals[v][2] = False
                    continue
                if base is None:
                    base = r
                dq = max(float(np.abs(a - b).max()) for a, b in zip(r["q"], base["q"],
                                                                      strict=True))
                du = max(float(np.abs(a - b).max()) for a, b in zip(r["u"], base["u"],
                                                                      strict=True))
                qp = "   n/a   " if r["qp"] is None else f"{r['qp'] * 1e3:6.3f} ms"
                print(f"{scenario:24s} {group:8s} {v:16s} solve {r['cpu'] * 1e3:6.3f} ms  "
                      f"QP {qp}  it {it:5.2f}  fails {r['fails']:2d}"
                      f"/{r['n']}  max|dq| {dq:.1e}  max|du| {du:.1e}", flush=True)
                totals[v][0] += r["cpu"] * r["n"]
                if r["fails"] > base["fails"]:
                    totals[v][2] = False
    ok = {v: t[0] for v, t in totals.items() if t[2]}
    best = min(ok, key=ok.get) if ok else "current"
    for v, t in totals.items():
        print(f"total {v:16s} {t[0] * 1e3:8.1f} ms CPU{'' if t[2] else ' (fails)'}")
    print(f"convexify_best={best}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
