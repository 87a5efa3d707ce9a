"""`HandSynthesizer`: the NLP of one contact structure with its solver, solved frame after
frame, each solve warm-started from the last; `SynthesizerCache` keeps one per structure."""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dexbot.errors import PlanningError
from dexbot.planner.buffered import BufferedFunction
from dexbot.planner.synthesis import frame_numbers
from dexbot.planner.synthesis.compiled import (
    JIT_LEVELS,
    BackgroundCompile,
    Notify,
    cache_keys,
    compile_in_background,
    find_compiler,
    load_cached,
)
from dexbot.planner.synthesis.frame_data import ContactSlot, FrameInput, FrameResult
from dexbot.planner.synthesis.nlp import build_nlp
from dexbot.planner.synthesis.options import SynthesisOptions
from dexbot.planner.synthesis.rows import LENGTH_SCALE_M
from dexbot.planner.synthesis.solver import make_solver
from dexbot.robot.hand import Hand

Vec = NDArray[np.float64]


@dataclass
class _Warm:
    x: Vec
    lam_x: Vec
    lam_g: Vec
    before: Vec | None = None  # x of the solve before this one


class HandSynthesizer:
    """The compiled per-frame NLP for one contact structure; warm-starts itself frame to frame.

    Args:
        hands: the hands of the problem (one for now; joint vectors are concatenated).
        n_objects: number of objects.
        slots: the contacts' structure.
        options: solver settings.
        notify: called with a line of progress (compiling) or a note (no C compiler).
        bases: each hand's base mode ("fixed", "prescribed", "planned", "planned_pose";
            default all fixed).

    Attributes:
        compiled: the solver's functions run as generated C (else on the SX machine).
        compiling: a background compile of this structure is pending; `solve` switches to the
            compiled solver when it is ready (the frames are the same either way).
        compile_started: this synthesizer started that compile (the cache lacked it).
    """

    def __init__(self, hands: Sequence[Hand], n_objects: int, slots: Sequence[ContactSlot],
                 options: SynthesisOptions | None = None, notify: Notify | None = None,
                 bases: Sequence[str] | None = None):
        self.hands = list(hands)
        self.bases = tuple(bases) if bases is not None else ("fixed",) * len(self.hands)
        self.n_objects = int(n_objects)
        self.slots = list(slots)
        self.options = options or SynthesisOptions()
        t0 = time.perf_counter()
        self.nlp = build_nlp(self.hands, self.n_objects, self.slots,
                             self.options.regularization, self.bases)
        self.layout = self.nlp.layout
        self.compiled = self.compile_started = False
        self._pending: BackgroundCompile | None = None
        compiler = find_compiler() if self.options.wants_jit() else None
        cached = None
        if compiler is not None:
            keys = cache_keys(self.nlp.problem, self.options, compiler)
            have = -1  # the best level in the cache
            for i in range(len(keys) - 1, -1, -1):
                cached = load_cached(keys[i])
                if cached is not None:
                    have = i
                    break
            if have < len(keys) - 1:  # compile the levels above it (in the background)
                self._pending = compile_in_background(self.hands, self.n_objects,
                                                      self.slots, self.options, compiler,
                                                      keys[have + 1:], self.bases,
                                                      JIT_LEVELS[have + 1:])
                self.compile_started = self._pending.process is not None
                if notify is not None and cached is None:
                    notify(f"compiling the synthesis of a new contact structure in the "
                           f"background ({len(self.slots)} contacts; once, cached): SX until "
                           "it is ready")
        elif self.options.wants_jit() and notify is not None:
            notify("no C compiler found ($CC, gcc or cc): the synthesis runs on casadi's "
                   "SX virtual machine (slower)")
        if cached is not None:
            self._solver = cached
            self.compiled = True
        else:
            self._solver = make_solver(self.nlp.problem, self.options)
        self._call: BufferedFunction | None = None
        self._groups = self._residual_groups()
        self._h_index = _index(self.layout.h)
        self._p_index = _index(self.layout.p)
        self._coincidence_index = _index([r["coincidence"] for r in self.layout.contact_rows])
        self._contacts_of_object = [
            (j, np.array([i for i, sl in enumerate(self.slots) if sl.object_index == j]))
            for j in sorted({sl.object_index for sl in self.slots})]
        self.build_time_s = time.perf_counter() - t0
        self._warm: _Warm | None = None

    @property
    def compiling(self) -> bool:
        """A background compile of a better level than the solver's is pending."""
        return self._pending is not None

    def _adopt_compiled(self, solver) -> None:
        self._solver = solver
        self.compiled = True

    def _poll_compiled(self, solver) -> None:
        """Take `solver` (the pending compile's next level) if there is one; drop the pending
        compile once its best level is in or its worker has failed or ended."""
        pending = self._pending
        if pending is None:
            return
        if solver is not None:
            self._adopt_compiled(solver)
        if pending.done:
            self._pending = None
        elif pending.exited():  # finished (or failed): take what it completed, poll no more
            solver = pending.ready()
            if solver is not None:
                self._adopt_compiled(solver)
            self._pending = None

    def wait_compiled(self, timeout_s: float | None = None) -> bool:
        """Wait for a pending background compile (every level); True if the solver is
        compiled now."""
        if self._pending is not None:
            self._poll_compiled(self._pending.wait(timeout_s))
        return self.compiled

    def initial_guess(self, fr: FrameInput) -> Vec:
        """x0 from the previous frame: q^{t-1}, ū, and the previous contact points."""
        return frame_numbers.initial_guess(self.nlp, fr)

    def reset_warm_start(self) -> None:
        self._warm = None

    def _residual_groups(self) -> list[tuple[str, np.ndarray, Vec | None, float]]:
        """Per residual group: its rows of g, the weights of its violations (the torque caps
        for Eq. 5's rows, which are scaled by them; None for 1) and the scale to SI units."""
        out = []
        for name, sls in self.layout.groups.items():
            rows = np.concatenate([np.arange(s.start, s.stop) for s in sls]) if sls else \
                np.zeros(0, dtype=int)
            weight = np.concatenate([self.nlp.tau] * len(sls)) if name == "eq5" and sls else None
            scale = 1.0 if name in ("tangency", "eq5", "wrist") else LENGTH_SCALE_M
            out.append((name, rows, weight, scale))
        return out

    def _residuals(self, viol: Vec) -> dict[str, float]:
        """Largest violation per constraint group, SI units (m, N·m, 1): every group's rows
        gathered and weighted at once, one maximum per group (`np.maximum.reduceat`)."""
        names, rows, weights, starts, filled, scales = self._group_arrays
        out = dict.fromkeys(names, 0.0)
        if rows.size:
            largest = np.maximum.reduceat(viol[rows] * weights, starts)
            for i, v, scale in zip(filled, largest, scales, strict=True):
                out[names[i]] = float(max(v, 0.0) * scale)
        return out

    @functools.cached_property
    def _group_arrays(self) -> tuple[list[str], np.ndarray, Vec, np.ndarray, list[int], Vec]:
        """`_groups` as arrays: the names, every row in group order, their weights (1 where a
        group has none), and for the groups with rows their first row's position in that
        order, their indices and their scales."""
        names = [g[0] for g in self._groups]
        filled = [i for i, g in enumerate(self._groups) if len(g[1])]
        rows = [self._groups[i][1] for i in filled]
        weights = [np.ones(len(self._groups[i][1])) if self._groups[i][2] is None
                   else np.asarray(self._groups[i][2], float) for i in filled]
        sizes = np.array([len(r) for r in rows], dtype=int)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        all_rows = np.concatenate(rows).astype(int) if rows else np.zeros(0, dtype=int)
        all_w = np.concatenate(weights) if weights else np.zeros(0)
        scales = np.array([self._groups[i][3] for i in filled], float)
        return names, all_rows, all_w, starts, filled, scales

    def solve(self, fr: FrameInput) -> FrameResult:
        """Solve one frame, warm-started from the last solve of this solver (if any)."""
        if len(fr.contacts) != len(self.slots):
            raise PlanningError(
                f"frame has {len(fr.contacts)} contact inputs; the solver was built for "
                f"{len(self.slots)} contacts"
            )
        if self._pending is not None:  # switch to a (better) compiled solver once it is ready
            self._poll_compiled(self._pending.ready())
        L = self.layout
        arrays = frame_numbers.frame_arrays(self.nlp, self.slots, fr)
        P, lbx, ubx, lbg, ubg, x0 = (arrays.P, arrays.lbx, arrays.ubx, arrays.lbg, arrays.ubg,
                                     arrays.x0)
        lam_x0: Vec | float = 0.0
        lam_g0: Vec | float = 0.0
        if self._warm is not None:
            w = self._warm
            x0[L.u] = w.x[L.u]
            if arrays.approaching:
                x0[L.q] = np.clip(w.x[L.q], lbx[L.q], ubx[L.q])
            else:  # the joints at constant velocity (SQP iterations over the eight scenarios:
                # 990 -> 895); not while a contact approaches (there it stalled once more)
                x0[L.q] = np.clip(2.0 * fr.q_prev - fr.q_prev2, lbx[L.q], ubx[L.q])
                if (w.before is not None and np.array_equal(w.x[L.q], fr.q_prev)
                        and np.array_equal(w.before[L.q], fr.q_prev2)):
                    # the last two solves were the last two frames: the hand points at
                    # constant velocity too (SQP iterations over the twelve scenarios 1299 ->
                    # 1170; extrapolating p as well: no fewer)
                    for sl in L.h:
                        x0[sl] = w.x[sl] + (w.x[sl] - w.before[sl])
            lam_x0, lam_g0 = w.lam_x, w.lam_g
        if self._call is None or self._call.function is not self._solver:
            self._call = BufferedFunction(self._solver)
        t0 = time.perf_counter()
        sol = self._call(x0=x0, p=P, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, lam_x0=lam_x0,
                         lam_g0=lam_g0)
        dt_solve = time.perf_counter() - t0
        o = self.options
        try:
            stats = self._call.stats()
        except RuntimeError:  # casadi leaves no status when the solve threw inside
            stats = {"success": False, "return_status": "no solver statistics"}
        x = sol["x"].copy()
        g = sol["g"].copy()
        x_h = self._hand_points(fr, x, g)
        for i, sl in L.s.items():  # judge Eq. 7 itself, not its elastic relaxation
            g[L.contact_rows[i]["slip"]] -= x[sl]
        viol = np.maximum(lbg - g, 0.0) + np.maximum(g - ubg, 0.0)
        xv = np.maximum(lbx - x, 0.0) + np.maximum(x - ubx, 0.0)
        max_res = float(max(viol.max(initial=0.0), xv.max(initial=0.0)))
        # a solve the SQP did not call converged still counts when it is within 1e2 × tol
        # (1e-5 scaled at the default tol)
        success = bool(stats.get("success", False)) or max_res < 1e2 * o.tol
        self._warm = _Warm(x, sol["lam_x"].copy(), sol["lam_g"].copy(),
                           None if self._warm is None else self._warm.x)
        iterations = stats.get("iter_count")
        if iterations is None:
            it = stats.get("iterations")
            iterations = it.get("iter", [0])[-1] if isinstance(it, dict) else 0
        return FrameResult(
            q=x[L.q].copy(),
            u=x[L.u].copy(),
            h=x[self._h_index].reshape(-1, 3),
            p=x[self._p_index].reshape(-1, 3),
            success=success,
            status=str(stats.get("return_status", "")),
            iterations=int(iterations),
            solve_time_s=dt_solve,
            max_residual=max_res,
            residuals=self._residuals(viol),
            x_h=x_h,
            base={k: self._base_pose(fr, k, x) for k in L.b},
        )

    def _hand_points(self, fr: FrameInput, x: Vec, g: Vec) -> Vec:
        """The solved hand points E(q)h (m×3, world [m]) from the solve's own outputs: Eq. 6's
        rows are (E(q)h − E(s)(p + δ))/1 mm, so E(q)h = 1 mm·g_eq6 + R_s(p + δ) + o_s (no second
        casadi call; equal to `SynthesisNLP.points` to rounding), every contact of an object
        at once."""
        out = LENGTH_SCALE_M * g[self._coincidence_index].reshape(-1, 3)
        local = x[self._p_index].reshape(-1, 3) + np.array([c.p_offset for c in fr.contacts],
                                                            float).reshape(-1, 3)
        for j, on in self._contacts_of_object:
            R = np.asarray(fr.object_rot[j], float).reshape(3, 3)
            out[on] += local[on] @ R.T + np.asarray(fr.object_pos[j], float)
        return out

    def _base_pose(self, fr: FrameInput, k: int, x: Vec) -> Vec:
        """Hand k's solved base pose (4×4, world): its position b, its rotation exp([δ]×)R¹
        (planned pose) or the frame's base rotation (planned position)."""
        L = self.layout
        H = np.array(fr.base_poses[k], float).reshape(4, 4)
        H[:3, 3] = x[L.b[k]]
        if k in L.d:
            b = frame_numbers.base_input(fr, k)
            H[:3, :3] = Rotation.from_rotvec(x[L.d[k]]).as_matrix() @ np.asarray(
                b.rot_prev, float).reshape(3, 3)
        return H


def _index(slices: Sequence[slice]) -> np.ndarray:
    """The positions of `slices`, concatenated (to gather them with one fancy index)."""
    if not slices:
        return np.zeros(0, dtype=int)
    return np.concatenate([np.arange(s.start, s.stop) for s in slices])


class SynthesizerCache:
    """Synthesizers keyed by their hands, contact structure and options.

    Args:
        notify: passed to every synthesizer built (progress while compiling).
    """

    def __init__(self, notify: Notify | None = None) -> None:
        self._cache: dict[tuple[Any, ...], HandSynthesizer] = {}
        self.build_time_s = 0.0
        self.notify = notify

    def get(self, hands: Sequence[Hand], n_objects: int, slots: Sequence[ContactSlot],
            options: SynthesisOptions, bases: Sequence[str] | None = None) -> HandSynthesizer:
        bases = tuple(bases) if bases is not None else ("fixed",) * len(hands)
        key = (tuple(h.description_digest for h in hands), n_objects,
               tuple(s.key for s in slots), options.key(), bases)
        syn = self._cache.get(key)
        if syn is None:
            syn = HandSynthesizer(hands, n_objects, slots, options, self.notify, bases)
            self._cache[key] = syn
            self.build_time_s += syn.build_time_s
        return syn

    def __len__(self) -> int:
        return len(self._cache)

    def synthesizers(self) -> list[HandSynthesizer]:
        """The synthesizers built so far."""
        return list(self._cache.values())

    def reset_warm_starts(self) -> None:
        """Start every synthesizer cold (a new plan must not depend on an earlier one)."""
        for syn in self._cache.values():
            syn.reset_warm_start()

    def wait_compiled(self, timeout_s: float | None = None) -> int:
        """Wait for the pending background compiles; returns how many solvers are compiled."""
        return sum(s.wait_compiled(timeout_s) for s in self._cache.values())
