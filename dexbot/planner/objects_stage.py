"""Step 1 of the loop (Fig. 2) for several objects, possibly joined (issue 15: a lid on its
bottle): the window's forces from the QP of `forces.joint_window` (one Newton–Euler block per
object, the joints' reactions as variables), with the forces applied at the last frame as
Eq. 3's anchor and sliding contacts made static again when kinetic friction cannot balance
the window (as `force_stage.ForceStage`).

When a window's QP is infeasible, §4.3 adds contacts: every frame of the window is tested by
the elastic LP of the joined objects (`joint_window.frame_lp`: each object's Eq. 1 with slack,
the joints' reactions and friction bounds, the grip rows), and `adder` (the planner loop's
`multi.HandsAdder`: each new contact on the hand of its source contact, on the object that
hand holds) adds contacts next to the most loaded ones until every frame is feasible; the
window is then planned again with them, each established at the first infeasible frame.

With planner.joint_torque_limits, each hand's servo torque caps linearised at its current
pose enter every frame as rows tq_lo ≤ Σ_c J_cᵀ f_c ≤ tq_hi (`torque_rows`, from
`multi.MultiPlanner.torque_rows`; Eq. 5 with the hand at rest), in the QP and §4.3's LP.

Environment contacts (on any object, `environment[].object`) enter as in one object's window
(§4.1): world-frame pyramids after the hand contacts, static, sliding along the object's
motion or off by their phases, in that object's Newton–Euler rows, with no grip limit.

A deformable object (one per task) adds its half-body row per frame (`WindowSpring`: the
axial forces on its + half, the joints' among them, against (m/2) a·(c̈ − g) − kδ − F_ext).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import InfeasibleWrenchError, PlanningError
from dexbot.planner.contacts import Contact, ContactState
from dexbot.planner.force_stage import plan_sticking_again
from dexbot.planner.forces import ForcePlan, PlanDiagnostics
from dexbot.planner.forces.addition import ContactAdder
from dexbot.planner.forces.joint_window import (
    JointWindowProblem,
    JointWindowResult,
    WindowJoint,
    WindowSpring,
    frame_lp,
    shifted_start,
    solve,
)
from dexbot.planner.forces.task_data import EnvPoint, EnvState, env_points, task_frames
from dexbot.planner.friction import pyramid_ratios, sliding_basis, static_bases, static_basis
from dexbot.planner.newton_euler import external_wrench, required_wrench
from dexbot.task.model import Task

Vec = NDArray[np.float64]

TorqueRows = Callable[[int, list[Contact]], tuple[Vec, Vec, Vec]]
"""(frame, contacts) -> the torque-cap rows (Jᵀ (m, n_torque, 3), lower, upper [N·m])."""

UNBALANCED_FIRST = 1e9
"""Added to the force [N] of a contact on an object the LP leaves unbalanced: §4.3's cycle
takes those contacts first."""


class ObjectsForceStage:
    """The force planning of one plan run over several objects.

    Args:
        task: the task (its objects, joints, settings).
        object_of: contact id -> the index of the object it touches.
        n_frames: frames of the plan.
        grip_force_limit_N: normal-force limit per hand contact [N].

    Attributes:
        applied: contact id -> the force applied at the last frame (object frame) [N].
        joint_wrench: frame -> (J, 6) each joint's wrench on its child at the first frame of
            that frame's window [N, N·m, world].
        fallbacks: windows the fallback solver planned.
        adder: §4.3's contact addition (None: an infeasible window raises at once); its
            `lp`, `tolerance` and `frame_index` are this stage's `frame_lp`, `lp_tolerance`
            and `frame_index`.
    """

    def __init__(self, task: Task, object_of: dict[str, int], n_frames: int,
                 grip_force_limit_N: float, solver: str = "daqp",
                 fallback: str | None = "highs", torque_rows: TorqueRows | None = None):
        springs = [o.name for o in task.objects if o.spring]
        if len(springs) > 1:
            raise PlanningError(f"task {task.name!r}: {springs} are deformable; expected at "
                                "most one deformable object in a task of several objects")
        if task.planner.joint_torque_limits and torque_rows is None:
            raise PlanningError(f"task {task.name!r}: planner.joint_torque_limits needs the "
                                "hands' torque rows (plan it with multi.MultiPlanner)")
        self.torque_rows = torque_rows if task.planner.joint_torque_limits else None
        self.task = task
        self.object_of = object_of
        self.n = int(task.planner.window)
        self.solver, self.fallback = solver, fallback
        self.fmax = float(grip_force_limit_N)
        self.fmin = float(task.planner.min_normal_force_N)
        margin = float(task.planner.friction_margin)
        self.mu = np.array([o.friction * margin for o in task.objects])
        count = int(n_frames) + self.n + 1
        frames = range(count)
        self.states = [task.object_states(frames, o.name) for o in task.objects]
        self._R = np.array([s.rotation for s in self.states])  # (n_obj, count, 3, 3)
        self._c = np.array([s.position_m for s in self.states])  # (n_obj, count, 3)
        self.b = np.array([
            required_wrench(s, o.mass_kg, o.inertia_kg_m2) - external_wrench(
                tuple(w for w in task.external_wrenches
                      if w.object_name in ("", o.name)), s)
            for s, o in zip(self.states, task.objects, strict=True)])
        names = list(task.object_names)
        self.joints = tuple(
            WindowJoint(names.index(j.parent), names.index(j.child), j.axis, j.point_m,
                        j.friction_torque_Nm) for j in task.joints)
        times = task.frame_time_s(np.arange(count, dtype=float))
        self.rates = np.array([j.angle.values(times)[1] for j in task.joints]).reshape(
            len(task.joints), count)
        self.applied: dict[str, Vec] = {}
        self.joint_wrench: dict[int, Vec] = {}
        self.fallbacks = 0
        self.adder: ContactAdder | None = None
        self.lengths = np.array([max(float(np.max(o.shape.half_extents_m())), 1e-3)
                                 for o in task.objects])
        self._environment(count)
        self._last: tuple[int, Vec] | None = None  # (k, solution) of the last window planned

    def _environment(self, count: int) -> None:
        """Each object's environment points (`forces.task_data`, the task reduced to that
        object, its environment contacts and wrenches): `env_points`, the object of each
        (`env_object`), their states (count, e) and world bases (count, e, 3, 4) per frame."""
        task = self.task
        points: list[EnvPoint] = []
        objects: list[int] = []
        states: list[NDArray[np.int64]] = []
        bases: list[NDArray[np.float64]] = []
        self.spring_object: int | None = None
        for o, spec in enumerate(task.objects):
            view = dataclasses.replace(
                task, objects=(spec,),
                environment=tuple(e for e in task.environment
                                  if e.object_name in ("", spec.name)),
                external_wrenches=tuple(w for w in task.external_wrenches
                                        if w.object_name in ("", spec.name)))
            mine = env_points(view)
            if not mine and spec.spring is None:
                continue
            fr = task_frames(view, mine, count)
            if spec.spring is not None:
                self.spring_object, self._spring_frames = o, fr
            if not mine:
                continue
            points += mine
            objects += [o] * len(mine)
            states.append(fr.env_state)
            bases.append(fr.env_basis)
        self.env_points = tuple(points)
        self.env_object = np.array(objects, dtype=np.int64)
        self.env_state = (np.concatenate(states, axis=1) if states
                          else np.zeros((count, 0), dtype=np.int64))
        self.env_basis = np.concatenate(bases, axis=1) if bases else np.zeros((count, 0, 3, 4))

    def _index(self, frames: NDArray[np.int64]) -> NDArray[np.int64]:
        return np.minimum(frames, len(self.b[0]) - 1).astype(np.int64)

    def frame_index(self, frame: int) -> int:
        """The frame whose object poses `frame` has (the objects rest after the last)."""
        return int(self._index(np.array([frame]))[0])

    def problem(self, k: int, contacts: list[Contact], n: int | None = None
                ) -> JointWindowProblem:
        """The window problem of frames k .. k+n-1 (default the window's n) with these hand
        contacts."""
        n = self.n if n is None else int(n)
        m = len(contacts)
        idx = self._index(np.arange(k, k + n, dtype=np.int64))
        obj = np.array([self.object_of[c.id] for c in contacts], dtype=np.int64)
        frames = np.arange(k, k + n)
        # every contact's static basis at once (the push moves with the contact each frame)
        push = np.array([c.push for c in contacts], dtype=float).reshape(m, 3)
        ref = np.array([(np.nan, np.nan, np.nan) if c.tangent is None else c.tangent
                        for c in contacts], dtype=float).reshape(m, 3)
        on = frames[None, :] >= np.array([c.established_frame for c in contacts],
                                         dtype=np.int64).reshape(m, 1)  # (m, n)
        F = np.where(on[:, :, None, None], static_bases(push, self.mu[obj], ref)[:, None],
                     0.0) if m else np.zeros((0, n, 3, 4))
        static = on.astype(float)
        free = np.repeat(static[:, :, None], 4, axis=2)
        for i, c in enumerate(contacts):
            if c.state is ContactState.SLIDING and c.active(k):
                assert c.slip_direction is not None
                F[i, 0] = 0.0
                F[i, 0, :, :1] = sliding_basis(c.push, float(self.mu[obj[i]]),
                                               c.slip_direction)
                free[i, 0] = (1.0, 0.0, 0.0, 0.0)
                static[i, 0] = 0.0
        JT = lo = hi = None
        if self.torque_rows is not None and m:
            JT, lo, hi = self.torque_rows(k, contacts)
        p = np.array([c.p for c in contacts]).reshape(m, 3)
        ids = [c.id for c in contacts]
        world = None
        if self.env_points:  # after the hand contacts: world bases, no grip limit (§4.1)
            e = len(self.env_points)
            st = self.env_state[idx].T  # (e, n)
            F = np.concatenate([F, self.env_basis[idx].transpose(1, 0, 2, 3)])
            free = np.concatenate([free, np.repeat((st == EnvState.STATIC)[..., None], 4, 2)
                                   * 1.0], axis=0)
            free[m:, :, 0] += st == EnvState.SLIDE
            static = np.concatenate([static, (st == EnvState.STATIC) * 1.0])
            obj = np.concatenate([obj, self.env_object])
            p = np.concatenate([p, [ep.p for ep in self.env_points]])
            ids += [ep.id for ep in self.env_points]
            world = np.arange(m + e) >= m
            if JT is not None:
                JT = np.concatenate([JT, np.zeros((e, *JT.shape[1:]))])
        return JointWindowProblem(
            R=self._R[:, idx], c=self._c[:, idx],
            b=self.b[:, idx], F=F, free=free, static=static, obj=obj, p=p,
            f_prev=np.array([self.applied.get(i, np.zeros(3)) for i in ids]).reshape(-1, 3),
            fmax=self.fmax, fmin=self.fmin, joints=self.joints,
            joint_rate=self.rates[:, idx], JT=JT, tq_lo=lo, tq_hi=hi, world=world,
            spring=self._spring_row(idx, contacts, obj))

    def _spring_row(self, idx: NDArray[np.int64], contacts: list[Contact],
                    obj: NDArray[np.int64]) -> WindowSpring | None:
        """The deformable object's half-body row (`joint_window.WindowSpring`): the side of
        each contact and environment point on it (0 elsewhere), of each joint's point."""
        o = self.spring_object
        if o is None:
            return None
        spec = self.task.objects[o]
        spring = spec.spring
        assert spring is not None
        fr = self._spring_frames
        p = [c.p for c in contacts] + [ep.p for ep in self.env_points]
        side = np.array([spring.side(np.asarray(x)) if obj[i] == o else 0.0
                         for i, x in enumerate(p)])
        joint = np.zeros(len(self.joints))
        for j, jt in enumerate(self.joints):
            if o == jt.parent:
                joint[j] = -spring.side(np.asarray(jt.point_m))
            elif o == jt.child:  # the joint point in the child's frame (fixed on the axis)
                R_p, R_c = self.states[jt.parent].rotation[0], self.states[o].rotation[0]
                x = self.states[jt.parent].position_m[0] + R_p @ jt.point_m
                joint[j] = spring.side(R_c.T @ (x - self.states[o].position_m[0]))
        return WindowSpring(axis=fr.spring_axis[idx],
                            rhs=fr.spring_rhs_base[idx] - fr.ext_plus_axial[idx],
                            side=side, joint=joint)

    def frame_lp(self, frame: int, contacts: list[Contact]) -> tuple[float, Vec, Vec]:
        """§4.3's elastic LP at one frame (`joint_window.frame_lp`): (the weighted shortfall,
        0 when the contacts balance every object; the unbalanced wrench of the object that
        misses most (6,) [N, N·m]; λ (m, 4))."""
        ok, value, unbalanced, lam = frame_lp(self.problem(frame, contacts, 1), self.lengths)
        if not ok:
            raise PlanningError(f"frame {frame}: the feasibility LP of the joined objects "
                                "failed")
        worst = int(np.argmax(np.abs(unbalanced).max(axis=1)))
        return value, unbalanced[worst], lam

    def lp_tolerance(self, frame: int) -> float:
        """The shortfall [N] under which a frame counts as feasible (as one object's)."""
        return 1e-7 * (1.0 + float(np.max(np.abs(self.b[:, self.frame_index(frame)]))))

    def _force_order(self, frame: int, contacts: list[Contact], lam: Vec) -> list[float]:
        """§4.3's cycle order: the contacts on the objects the LP leaves unbalanced at `frame`
        first (the hands that need a contact; the joint passes no more than its friction
        torque about its axis to the other object), each group by decreasing force: the one
        applied at the last frame, else the LP's (|F λ| [N], a rotation keeps the norm)."""
        _, _, unbalanced, _ = frame_lp(self.problem(frame, contacts, 1), self.lengths)
        short = np.abs(unbalanced).max(axis=1) > self.lp_tolerance(frame)
        out = []
        for i, c in enumerate(contacts):
            o = self.object_of[c.id]
            if c.id in self.applied:
                f = float(np.linalg.norm(self.applied[c.id]))
            else:
                f = float(np.linalg.norm(static_basis(c.push, float(self.mu[o]), c.tangent)
                                         @ lam[i]))
            out.append(f + (UNBALANCED_FIRST if short[o] else 0.0))
        return out

    def _solve(self, k: int, P: JointWindowProblem) -> JointWindowResult:
        start = None
        if self._last is not None and 0 <= k - self._last[0] <= 1:
            start = shifted_start(self._last[1], self.n, k - self._last[0])
        res = solve(P, self.solver, start)
        if not res.success and self.fallback:
            res = solve(P, self.fallback)
            self.fallbacks += int(res.success)
        return res

    def _raise_infeasible(self, k: int, contacts: list[Contact], res: JointWindowResult,
                          why: str = "") -> None:
        t = float(self.task.frame_time_s(k))
        worst = np.unravel_index(int(np.argmax(res.residual)), res.residual.shape)
        raise InfeasibleWrenchError(
            f"frame {k} (t = {t:.3f} s): the contacts {[c.id for c in contacts]} cannot "
            f"balance {self.task.objects[worst[0]].name!r} at frame {k + worst[1]}{why} "
            f"(Newton–Euler residual {res.residual.max():.3g}; grip limit {self.fmax:g} N, "
            f"joint friction {[j.friction_torque_Nm for j in self.joints]} N·m); the grasp "
            "is unsuitable for this motion")

    def _add_contacts(self, k: int, contacts: list[Contact], res: JointWindowResult
                      ) -> tuple[list[Contact], list[Contact], tuple[int, float],
                                 tuple[int, ...]]:
        """§4.3 on the window of k (module docstring): (contacts, added, (LP tests, LP time),
        infeasible frames); raises InfeasibleWrenchError naming the object and the wrench
        left unbalanced when no addition balances every frame."""
        assert self.adder is not None
        out = self.adder.add(k, range(k, k + self.n), contacts, dict, self._force_order)
        if out.failing:
            assert out.unbalanced is not None
            f = out.failing[0]
            shortfall = self.frame_lp(f, out.contacts)[1]
            why = (" (at the current frame, where no contact can be added in time"
                   if not out.added and f == k
                   else f" (even after adding {len(out.added)} contact(s)")
            t = float(self.task.frame_time_s(f))
            raise InfeasibleWrenchError(
                f"frame {f} (t = {t:.3f} s): the contacts {[c.id for c in out.contacts]} "
                f"cannot balance the joined objects{why}); unbalanced force "
                f"{np.round(shortfall[:3], 4).tolist()} N, torque "
                f"{np.round(shortfall[3:], 5).tolist()} N·m (grip limit {self.fmax:g} N, "
                f"joint friction {[j.friction_torque_Nm for j in self.joints]} N·m). The "
                "grasp is unsuitable for this motion.")
        if not out.added:
            self._raise_infeasible(k, contacts, res, " although every frame of the window is "
                                   "LP-feasible")
        return out.contacts, out.added, (out.lp_tests, out.lp_time_s), out.infeasible

    def plan_once(self, k: int, contacts: list[Contact], q: Vec | None = None) -> ForcePlan:
        """One window, anchored at the forces applied at k-1; the fallback solver when the
        first fails; §4.3 when neither balances every object (with an `adder`), else
        InfeasibleWrenchError."""
        P = self.problem(k, contacts)
        res = self._solve(k, P)
        added: list[Contact] = []
        lp_stats: tuple[int, float] = (0, 0.0)
        bad: tuple[int, ...] = ()
        if not res.success:
            if self.adder is None:
                self._raise_infeasible(k, contacts, res)
            contacts, added, lp_stats, bad = self._add_contacts(k, contacts, res)
            P = self.problem(k, contacts)
            res = self._solve(k, P)
            if not res.success:
                self._raise_infeasible(k, contacts, res, f" after adding "
                                       f"{[c.id for c in added]}, which the LP found feasible")
        n, m = self.n, len(contacts)
        # (m, n, 3, 4) the hand contacts' bases in world (the solve's, else made here)
        B = (P.bases_world() if res.bases_world is None else res.bases_world)[:m]
        lam = res.lam[:m]
        # sliding: on the cone; static: the pyramid's share from λ (`pyramid_ratios`)
        ratio = np.where(P.static[:m] > 0.5,
                         pyramid_ratios(lam, self.mu[P.obj[:m]][:, None]),
                         np.where(np.any(P.free[:m] > 0.5, axis=2), 1.0, 0.0))
        diag = PlanDiagnostics(
            residual=res.residual.max(axis=0), spring_residual=np.zeros(n),
            normal_force_N=lam.sum(axis=2), friction_ratio=ratio, qp_time_s=0.0,
            qp_iterations=-1, qp_status=res.status, objective=0.0, lp_tests=lp_stats[0],
            lp_time_s=lp_stats[1], infeasible_frames=tuple(bad))
        plan = ForcePlan(
            k=k, frames=np.arange(k, k + n), contacts=tuple(contacts), added=tuple(added),
            lambdas=lam, bases_world=B, forces_world=res.f_world[:m],
            env_points=self.env_points, env_lambdas=res.lam[m:],
            env_forces_world=res.f_world[m:], diagnostics=diag)
        self.applied = {c.id: P.R[int(P.obj[i]), 0].T @ res.f_world[i, 0]
                        for i, c in enumerate(contacts)}
        self.applied.update({ep.id: res.f_world[m + j, 0]  # world: an environment point's
                             for j, ep in enumerate(self.env_points)})
        self.joint_wrench[k] = res.joint_wrench[:, 0].copy()
        if res.x is not None:
            self._last = (k, res.x)
        return plan

    def plan(self, k: int, contacts: list[Contact], q: Vec | None = None
             ) -> tuple[ForcePlan, int]:
        """Frame k's window; sliding contacts stick again if kinetic friction cannot balance
        it (as `ForceStage.plan`). Returns the plan and how many contacts were made static."""
        return plan_sticking_again(self.plan_once, k, contacts, q)

    def line_wrench(self, k: int, contacts: list[Contact]) -> None:
        """No line rows with several objects (each hand holds its object with ≥ 3 contacts)."""
        return None
