"""Fig. 2 for several hands on one object (issue 15): one force plan of the object with every
hand's contacts, one hand-motion synthesis per hand.

The window QP of §4 does not care whose contact it is: its Newton–Euler rows sum the forces of
all the contacts on the object, so the hands' contacts enter one QP side by side (ids prefixed
by the hand's role, "right/fingertip_capsule0"), with the smallest of the hands' grip limits.
§4.3 adds a contact next to the most loaded ones on the hand that holds the source contact,
through that hand's link poses (`HandsAdder`). Each hand then solves its own frame problem
(Eq. 5–8, `SynthesisStage`) with its contacts' planned forces: the hands couple only through
the planned forces. Each hand keeps its own contact book, wrist track, warm starts, equilibrium
torques ū and records, and the result is one `PlanResult` per hand (`MultiPlanResult`), which
`output.to_multi_plan` writes as a plan file of format_version 2.

A task of one hand is planned by `loop.Planner`, unchanged.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexbot.errors import PlanningError, TaskError
from dexbot.planner.contact_book import ContactBook
from dexbot.planner.contact_update import contact_row, force_used, updated_contact
from dexbot.planner.contacts import Contact, detect_contacts
from dexbot.planner.equilibrium import Equilibrium, equilibrium_torques
from dexbot.planner.force_stage import ForceStage
from dexbot.planner.forces import ForcePlan, ForcePlanner
from dexbot.planner.forces.addition import Addition, ContactAdder, Poses
from dexbot.planner.forces.planner import torque_rows
from dexbot.planner.hand_collisions import MODES as COLLISION_MODES
from dexbot.planner.hand_collisions import HandCollisions
from dexbot.planner.objects_stage import ObjectsForceStage
from dexbot.planner.plan_types import FrameRecord, PlanOptions, PlanResult
from dexbot.planner.synthesis import SynthesizerCache
from dexbot.planner.synthesis_stage import SynthesisStage
from dexbot.planner.threads import single_threaded_blas
from dexbot.planner.wrist import WristTrack
from dexbot.robot.hand import Hand
from dexbot.robot.tree import finger_root, link_poses
from dexbot.task.model import Task

Vec = NDArray[np.float64]

SEPARATOR = "/"
"""Between a hand's role and its contact's own id in the shared force plan."""

UNBOUNDED_NM = 1e9
"""The bounds [N·m] of a hand's torque-cap rows while it has no contact in the window."""

def _replaced(record: Any, **changes: Any) -> Any:
    """`dataclasses.replace` of a frozen dataclass without `__post_init__` (none to run),
    by copying its fields (the loop splits every force plan between the hands)."""
    new = copy.copy(record)
    for name, value in changes.items():
        object.__setattr__(new, name, value)
    return new


def role_of(contact_id: str) -> str:
    """The role of the hand a contact id of the shared force plan belongs to."""
    return contact_id.split(SEPARATOR, 1)[0]


def own_id(contact_id: str) -> str:
    """A contact id without its role prefix (the hand's own plan file names it so)."""
    return contact_id.split(SEPARATOR, 1)[-1]


@dataclass
class HandRun:
    """One hand's part of a plan run: its single-hand view of the task, its contacts and
    their book, its wrist, its synthesis, the frames it has produced."""

    role: str
    hand: Hand
    task: Task
    wrist: WristTrack
    book: ContactBook
    cache: SynthesizerCache
    synthesis: SynthesisStage | None = None
    contacts: list[Contact] = field(default_factory=list)
    q_hist: list[Vec] = field(default_factory=list)
    records: list[FrameRecord] = field(default_factory=list)
    x_h: dict[str, Vec] = field(default_factory=dict)
    ubar: Vec | None = None
    equilibrium: Equilibrium | None = None
    n_added: int = 0
    n_initial: int = 0
    torque_functions: dict = field(default_factory=dict)  # links -> Jᵀ, G (torque rows)


class _ObjectOf(dict):
    """contact id -> the index of its hand's object (by the id's role prefix)."""

    def __init__(self, by_role: dict[str, int]):
        super().__init__()
        self.by_role = by_role

    def __getitem__(self, contact_id: str) -> int:
        return self.by_role[role_of(contact_id)]


class _HandForces:
    """What one hand's synthesis asks of the force stage: the wrench of a two-contact hold
    (the line rows) only when this hand alone holds the object with two contacts."""

    def __init__(self, forces: ForceStage | ObjectsForceStage, runs: list[HandRun], role: str):
        self.forces, self.runs, self.role = forces, runs, role

    def line_wrench(self, k: int, contacts: list[Contact]) -> list[Vec | None] | None:
        if any(r.contacts for r in self.runs if r.role != self.role):
            return None
        return self.forces.line_wrench(k, contacts)


class HandsAdder(ContactAdder):
    """§4.3 over several hands: a new contact is made on the hand of its source contact, on a
    link of that hand not yet in contact, through that hand's link poses at its current pose
    (`poses_of(role)`), on the object that hand holds (`tasks[role]`, its one-object view;
    default `task`); its id carries the role. A link of a finger that holds no contact yet
    is preferred (the closest of those to the source's point), then any link not in contact
    (the palm among them):
    a second contact on a finger already holding one must bend the chain that holds the
    first (measured on the bottle twist with torque caps and a 0.06 N·m lid,
    tests/test_plan_several.py: the thumb's middle link, 4.1 cm from the bottle behind its
    pinching tip, failed the synthesis at the first approach frame; the free ring fingertip,
    2.6 cm away, closed in five frames and the whole plan went through)."""

    def __init__(self, task: Task, hands: dict[str, Hand], poses_of: Callable[[str], Poses],
                 base: ContactAdder, tasks: dict[str, Task] | None = None):
        super().__init__(task, base.hand, base.lp, base.tolerance, base.frame_index)
        self.hands = hands
        self.poses_of = poses_of
        self.tasks = dict(tasks or {})
        self._contacts: list[Contact] = []

    def candidate(self, source: Contact, excluded: set[str], poses: Poses, frame: int, k: int,
                  established: int, hand: Hand | None = None, task: Task | None = None
                  ) -> Contact | None:
        """As `ContactAdder.candidate`, on the hand of `source` (its role) with that hand's
        poses and its links in contact, on the object that hand holds; `excluded`, `poses`,
        `hand` and `task` are replaced so."""
        role = role_of(source.id)
        hand = self.hands[role]
        mine = {c.link for c in self._contacts if role_of(c.id) == role}
        busy = {finger_root(hand, link) for link in mine}
        off_free = {s.link for s in hand.contact_surfaces  # the palm, and fingers in contact
                    if finger_root(hand, s.link) in busy | {hand.root_link}}
        c = None
        for excluded in (mine | off_free, mine):  # a free finger first, then any free link
            c = super().candidate(source, excluded, self.poses_of(role), frame, k,
                                  established, hand, self.tasks.get(role))
            if c is not None:
                break
        if c is None:
            return None
        c = dataclasses.replace(c, id=f"{role}{SEPARATOR}{c.id}")
        self._contacts.append(c)
        return c

    def add(self, k: int, frames: range, contacts: list[Contact],
            poses: Callable[[], Poses],
            order_by: Callable[[int, list[Contact], Vec], list[float]]) -> Addition:
        self._contacts = list(contacts)
        return super().add(k, frames, contacts, poses, order_by)


@dataclass
class MultiPlanResult:
    """A finished plan of several hands: one `PlanResult` per role (its q, u, records,
    contacts, wrist; its object_pos/quat the object it holds), each object's world track
    name -> (pos (F, 3) [m], quat (F, 4) wxyz), the object each hand holds, each joint's wrench
    on its child per frame (F, J, 6) [N, N·m, world; NaN where not planned], and the run's
    shared statistics."""

    t: Vec
    hands: dict[str, PlanResult]
    objects: dict[str, tuple[Vec, Vec]]
    object_of_role: dict[str, str]
    joint_wrench: Vec
    stats: dict


class MultiPlanner:
    """Runs Fig. 2 for a task of several hands holding one object (module docstring).

    Args:
        task: a loaded task with several hands and one object.
        hands: role -> the hand (loaded from each `HandSetup.name` where missing).
        options: run settings (as `loop.Planner`).
        parallel_hands: synthesise the hands of a frame on threads of their own (the
            solvers' generated C runs without the GIL, so two hands' SQPs overlap on two
            cores); the plan is the same either way (the hands share nothing in step 2).
        caches: role -> the synthesizers to reuse for that hand (as `loop.Planner`'s
            `cache`: repeated plans of the same hands skip building and loading each
            structure's solver; a plan never depends on an earlier one, the warm starts are
            reset). One cache per role: two hands never share one (their warm starts would
            mix). Roles left out get a new cache.
    """

    def __init__(self, task: Task, hands: dict[str, Hand] | None = None,
                 options: PlanOptions | None = None, parallel_hands: bool = False,
                 caches: dict[str, SynthesizerCache] | None = None):
        hands = dict(hands or {})
        caches = dict(caches or {})
        roles = [setup.role for setup in task.hands]
        unknown = sorted(set(caches) - set(roles))
        if unknown:
            raise PlanningError(f"caches: no hand of role(s) {unknown}; the task's roles are "
                                f"{roles}")
        if len({id(c) for c in caches.values()}) < len(caches):
            raise PlanningError("caches: expected one SynthesizerCache per role, found one "
                                "cache given for several roles (their warm starts would mix)")
        self.task = task
        self.options = options or PlanOptions()
        self.parallel_hands = parallel_hands
        self.dt = float(task.dt_s)
        self.n_frames = self.options.frames_of(task.name, int(task.n_frames))
        self.states = {o.name: task.object_states(range(self.n_frames), o.name)
                       for o in task.objects}
        self.runs: list[HandRun] = []
        self.object_of_role: dict[str, str] = {}
        for setup in task.hands:
            hand = hands.get(setup.role) or Hand.load(setup.name)
            name = self._held_object(setup.role, hand)
            self.object_of_role[setup.role] = name
            view = task.for_hand(setup.role, name)
            wrist = WristTrack(view, self.n_frames)
            self.runs.append(HandRun(setup.role, hand, view, wrist,
                                     ContactBook(view, hand, self.states[name], wrist),
                                     caches[setup.role] if setup.role in caches
                                     else SynthesizerCache()))
        grips = [task.planner.grip_force_limit_N
                 if task.planner.grip_force_limit_N is not None
                 else float(r.hand.servo_map.grip_force_limit_N) for r in self.runs]
        self.grip_force_limit_N = float(min(grips))
        self._split_rows: dict[tuple[str, ...], dict[str, slice | NDArray[np.intp]]] = {}
        self.force_task = dataclasses.replace(
            self.runs[0].task, planner=dataclasses.replace(
                task.planner, grip_force_limit_N=self.grip_force_limit_N))

    def _held_object(self, role: str, hand: Hand) -> str:
        """The one object a hand's grasp touches (a task of one object: that one)."""
        task = self.task
        if len(task.objects) == 1:
            return task.objects[0].name
        touched = []
        for o in task.objects:
            try:
                if detect_contacts(hand, task.for_hand(role, o.name)):
                    touched.append(o.name)
            except TaskError as exc:
                if "touches nothing" not in str(exc):
                    raise
        if len(touched) != 1:
            raise PlanningError(
                f"task {task.name!r}: hand {role!r} touches {touched or 'no object'}; expected "
                "each hand's grasp to hold exactly one object")
        return touched[0]

    def run_of(self, role: str) -> HandRun:
        for r in self.runs:
            if r.role == role:
                return r
        raise PlanningError(f"no hand of role {role!r}; roles {[r.role for r in self.runs]}")

    def _poses(self, role: str) -> Poses:
        r = self.run_of(role)
        k = len(r.q_hist) - 1
        return link_poses(r.hand, r.q_hist[-1], r.wrist.pose(max(k, 0)))

    def run(self, progress: Callable[[int, int], None] | None = None) -> MultiPlanResult:
        """Plan every frame; `progress(k, n_frames)` after each one."""
        workers = len(self.runs) - 1 if self.parallel_hands else 0
        with single_threaded_blas():
            if not workers:
                self._pool = None
                return self._run(progress)
            with ThreadPoolExecutor(workers, thread_name_prefix="dexbot-hand") as pool:
                self._pool = pool
                try:
                    return self._run(progress)
                finally:
                    self._pool = None

    def _parallel(self) -> bool:
        """Whether this frame's hands may run on threads: a pool exists and no synthesizer
        waits for a background compile (adopting a compiled solver loads a casadi Function,
        which must not overlap another hand's build or load)."""
        return self._pool is not None and not any(
            s.compiling for r in self.runs for s in r.cache.synthesizers())

    def _synthesise_all(self, k: int, parts: list[ForcePlan], w_u: float, w_q: float,
                        force_t: float) -> float:
        """Step 2–3 of frame k for every hand (`_synthesise`), the hands after the first on
        the pool's threads when `_parallel`; returns the CPU time [s] the pool's threads
        spent on it (the planning thread's own is measured by the caller)."""
        pairs = list(zip(self.runs, parts, strict=True))
        if not self._parallel():
            for r, part in pairs:
                self._synthesise(r, k, part, w_u, w_q, force_t)
            return 0.0
        assert self._pool is not None

        def job(r: HandRun, part: ForcePlan) -> float:
            t0 = time.thread_time()
            self._synthesise(r, k, part, w_u, w_q, force_t)
            return time.thread_time() - t0

        futures = [self._pool.submit(job, r, part) for r, part in pairs[1:]]
        try:
            self._synthesise(pairs[0][0], k, pairs[0][1], w_u, w_q, force_t)
        except BaseException:
            wait(futures)  # no hand still running when the error leaves the planner
            raise
        return sum(f.result() for f in futures)  # re-raises a hand's error

    def _split(self, plan: ForcePlan) -> dict[str, ForcePlan]:
        """Each hand's part of a force plan (its contacts, in plan order). The hands' rows are
        found once per set of contact ids (a slice where they are consecutive: views, no
        copies), and the parts are made without `dataclasses.replace`'s `__init__` (the two
        frozen records have no checks of their own)."""
        ids = tuple(c.id for c in plan.contacts)
        rows = self._split_rows.get(ids)
        if rows is None:
            rows = {}
            for r in self.runs:
                idx = [i for i, cid in enumerate(ids) if role_of(cid) == r.role]
                consecutive = bool(idx) and idx == list(range(idx[0], idx[-1] + 1))
                rows[r.role] = (slice(idx[0], idx[-1] + 1) if consecutive
                                else np.array(idx, dtype=np.intp))
            self._split_rows[ids] = rows
        out = {}
        d = plan.diagnostics
        for r in self.runs:
            at = rows[r.role]
            contacts = plan.contacts[at] if isinstance(at, slice) else tuple(
                plan.contacts[i] for i in at)
            out[r.role] = _replaced(
                plan, contacts=contacts,
                added=tuple(c for c in plan.added if role_of(c.id) == r.role),
                lambdas=plan.lambdas[at], bases_world=plan.bases_world[at],
                forces_world=plan.forces_world[at],
                diagnostics=_replaced(d, normal_force_N=d.normal_force_N[at],
                                      friction_ratio=d.friction_ratio[at]))
        return out

    def _run(self, progress: Callable[[int, int], None] | None) -> MultiPlanResult:
        task, opt = self.task, self.options
        t_start = time.perf_counter()
        forces = self._force_stage()
        for r in self.runs:
            q0 = task.grasp_vector(r.hand.joint_names, r.role)
            r.q_hist = [q0.copy(), q0.copy()]
            r.contacts = [dataclasses.replace(c, id=f"{r.role}{SEPARATOR}{c.id}")
                          for c in detect_contacts(r.hand, r.task)]
            r.n_initial = len(r.contacts)
            r.cache.reset_warm_starts()
            r.synthesis = SynthesisStage(r.book, _HandForces(  # type: ignore[arg-type]
                forces, self.runs, r.role), r.cache, opt)
        t0 = time.perf_counter()
        plan0 = forces.plan_once(0, [c for r in self.runs for c in r.contacts], None)
        force_t0 = time.perf_counter() - t0
        w_u, w_q = ((1.0, float(task.planner.motion_weight)) if opt.equilibrium_objective
                    else (0.0, 1.0))
        for r, part in zip(self.runs, self._split(plan0).values(), strict=True):
            q0 = r.q_hist[0]
            r.contacts = [r.book.register(c, 0, q0) for c in part.contacts]
            active = [i for i, c in enumerate(r.contacts) if c.active(0)]
            r.equilibrium = equilibrium_torques(
                r.hand, r.wrist.pose(0), q0, [r.contacts[i].link for i in active],
                [r.contacts[i].h for i in active], [part.forces_world[i, 0] for i in active])
            r.ubar = r.equilibrium.torque_Nm
            rows0 = [contact_row(r.book, c, 0, part.lambdas[i, 0], part.forces_world[i, 0],
                                 "added" if not c.active(0) else c.state.value)
                     for i, c in enumerate(r.contacts)]
            r.records = [FrameRecord(0, q0.copy(), r.ubar.copy(), rows0, "equilibrium", "grasp",
                                     0, 0.0, force_t0, 0.0, {},
                                     [own_id(c.id) for c in part.added])]
            r.n_added = len(part.added)
        self._collisions: list[str] = []
        self._collider = self._collision_model()
        self._check_collisions(0)
        if progress is not None:
            progress(0, self.n_frames)
        n_restuck = 0
        self._frame_times: list[float] = []
        self._frame_cpu: list[float] = []
        for k in range(1, self.n_frames):
            t_frame, cpu_frame = time.perf_counter(), time.thread_time()
            plan, restuck = forces.plan(k, [c for r in self.runs for c in r.contacts], None)
            force_t = time.perf_counter() - t_frame
            n_restuck += restuck
            pool_cpu = self._synthesise_all(k, list(self._split(plan).values()), w_u, w_q,
                                            force_t)
            self._check_collisions(k)  # part of planning a frame: inside its timings
            self._frame_times.append(time.perf_counter() - t_frame)
            self._frame_cpu.append(time.thread_time() - cpu_frame + pool_cpu)
            if progress is not None:
                progress(k, self.n_frames)
        return self._result(plan0, n_restuck, forces, time.perf_counter() - t_start)

    def _collision_model(self) -> HandCollisions | None:
        mode = self.options.hand_collisions
        if mode not in COLLISION_MODES:
            raise PlanningError(f"hand_collisions: expected one of {COLLISION_MODES}, found "
                                f"{mode!r}")
        if mode == "off" or len(self.runs) < 2:
            return None
        return HandCollisions({r.role: r.hand for r in self.runs})

    def _check_collisions(self, k: int) -> None:
        """Frame k's hands against each other at their planned q and base poses: a
        PlanningError ("refuse") or a line in the statistics ("warn") when they
        interpenetrate."""
        if self._collider is None:
            return
        hit = self._collider.deepest(k, {r.role: r.wrist.pose(k) for r in self.runs},
                                     {r.role: r.q_hist[-1] for r in self.runs})
        if hit is None:
            return
        if self.options.hand_collisions == "refuse":
            raise PlanningError(f"task {self.task.name!r}: {hit.message()}; move a hand's "
                                "base or grasp apart, or plan with hand_collisions='warn' "
                                "(dexbot plan --hand-collisions warn)")
        self._collisions.append(hit.message())

    def _force_stage(self) -> ForceStage | ObjectsForceStage:
        """One object: the force stage of `loop` with every hand's contacts (§4.3 per hand,
        `HandsAdder`); several: `ObjectsForceStage` (a Newton–Euler block per object, the
        joints' reactions; §4.3 per hand on the object each hand holds, `HandsAdder`)."""
        if len(self.task.objects) > 1:
            names = list(self.task.object_names)
            object_of = _ObjectOf({r.role: names.index(self.object_of_role[r.role])
                                   for r in self.runs})
            stage = ObjectsForceStage(self.task, object_of, self.n_frames,  # type: ignore[arg-type]
                                      self.grip_force_limit_N, torque_rows=self.torque_rows)
            first = self.runs[0]
            stage.adder = HandsAdder(
                first.task, {r.role: r.hand for r in self.runs}, self._poses,
                ContactAdder(first.task, first.hand, stage.frame_lp, stage.lp_tolerance,
                             stage.frame_index),
                tasks={r.role: r.task for r in self.runs})
            return stage
        name = self.task.objects[0].name
        forces = ForceStage(self.force_task, self.runs[0].hand, self.options,
                            self.states[name], None)

        def configure(fp: ForcePlanner) -> None:
            fp._adder = HandsAdder(self.force_task, {r.role: r.hand for r in self.runs},
                                   self._poses, fp.adder)
            if self.task.planner.joint_torque_limits:
                fp.set_torque_rows(self.torque_rows, self.n_torque)

        forces.configure = configure
        forces.force_planners()
        return forces

    @property
    def n_torque(self) -> int:
        """Torque-cap rows of the window: every hand's joints, stacked in hand order."""
        return sum(int(r.hand.n_joints) for r in self.runs)

    def torque_rows(self, k: int, contacts: list[Contact]) -> tuple[Vec, Vec, Vec]:
        """The torque caps of Eq. 5 linearised at each hand's current pose (its last planned
        q) and its base at frame k (`forces.planner.torque_rows`, each hand from its own servo
        tables), stacked: Jᵀ (m, `n_torque`, 3), zero outside the hand of each contact, and
        the bounds −τ̄ − G, τ̄ − G [N·m] of each hand's joints (±`UNBOUNDED_NM` for a hand
        without contacts in `contacts`: no force of the window loads it)."""
        JT = np.zeros((len(contacts), self.n_torque, 3))
        lo = np.full(self.n_torque, -UNBOUNDED_NM)
        hi = np.full(self.n_torque, UNBOUNDED_NM)
        start = 0
        for r in self.runs:
            nj = int(r.hand.n_joints)
            idx = [i for i, c in enumerate(contacts) if role_of(c.id) == r.role]
            if idx:
                pose = np.asarray(r.wrist.pose(k), dtype=float)
                q = r.q_hist[-1] if r.q_hist else self.task.grasp_vector(r.hand.joint_names,
                                                                          r.role)
                J, lo[start:start + nj], hi[start:start + nj] = torque_rows(
                    r.hand, pose.ravel(order="F"), q, [contacts[i] for i in idx],
                    r.torque_functions, r.wrist.motion(k) if r.wrist.moving else None, pose)
                JT[idx, start:start + nj] = J
            start += nj
        return JT, lo, hi

    def _synthesise(self, r: HandRun, k: int, part: ForcePlan, w_u: float, w_q: float,
                    force_t: float) -> None:
        """Frame k of one hand: its synthesis with its contacts' planned forces, then its
        contacts' new points and states (Fig. 2, steps 2–3)."""
        assert r.synthesis is not None and r.ubar is not None
        t0 = time.perf_counter()
        q_prev, q_prev2 = r.q_hist[-1], r.q_hist[-2]
        contacts = [r.book.register(c, k, q_prev) for c in part.contacts]
        r.n_added += len(part.added)
        res, inputs, solver_used, built = r.synthesis.solve(
            k, contacts, part, q_prev, q_prev2, r.ubar, w_u, w_q, r.x_h)
        if 0 in res.base:
            r.wrist.record(k, res.base[0])
        rows, new_contacts = [], []
        r.x_h = {c.id: res.x_h[i] for i, c in enumerate(contacts)}
        for i, c in enumerate(contacts):
            c_new = updated_contact(r.book, c, res, i, k, inputs[i], self.options.slide_speed_m_s)
            f_used = force_used(r.book, c, inputs[i], res.p[i], k)
            geo = r.book.geometry[c.id]
            st = "added" if k < geo.established_frame else c_new.state.value
            rows.append(contact_row(r.book, c_new, k, part.lambdas[i, 0], f_used, st))
            new_contacts.append(c_new)
        r.contacts = new_contacts
        r.q_hist.append(res.q.copy())
        r.records.append(FrameRecord(k, res.q.copy(), res.u.copy(), rows, solver_used,
                                     res.status, res.iterations, res.solve_time_s, force_t,
                                     res.max_residual, res.residuals,
                                     [own_id(c.id) for c in part.added],
                                     time.perf_counter() - t0 + force_t, built))

    def _result(self, plan0: ForcePlan, n_restuck: int, forces: ForceStage | ObjectsForceStage,
                total: float) -> MultiPlanResult:
        from dexbot.planner.loop import _rot_to_quat_wxyz

        t = np.asarray(self.task.frame_time_s(np.arange(self.n_frames, dtype=np.float64)),
                       dtype=np.float64)
        tracks = {name: (np.array(s.position_m),
                         _rot_to_quat_wxyz(np.asarray(s.rotation, float)))
                  for name, s in self.states.items()}
        out: dict[str, PlanResult] = {}
        for r in self.runs:
            assert r.equilibrium is not None
            q = np.array([rec.q for rec in r.records])
            u = np.array([rec.u for rec in r.records])
            qd = np.zeros_like(q)
            qd[1:] = np.diff(q, axis=0) / self.dt
            syn = np.array([rec.synthesis_time_s for rec in r.records[1:]])
            stats = {
                "frames": self.n_frames,
                "contacts_initial": r.n_initial,
                "contacts_added": r.n_added,
                "max_residual": float(max((rec.max_residual for rec in r.records), default=0)),
                "synthesis_time_s_mean": float(syn.mean()) if syn.size else 0.0,
                "force_time_s_mean": float(np.mean([rec.force_time_s
                                                    for rec in r.records[1:]])),
                "frame_time_s_mean": float(np.mean([rec.frame_time_s - rec.build_time_s
                                                    for rec in r.records[1:]])),
                "total_time_s": total,
                "startup_time_s": 0.0,
                "build_time_s": float(sum(rec.build_time_s for rec in r.records)),
                "solvers_compiled": len(r.cache),
                "synthesis_generated_c": sum(1 for s in r.cache.synthesizers() if s.compiled),
                "synthesis_compiling": sum(1 for s in r.cache.synthesizers() if s.compiling),
                "ipopt_fallbacks": sum(1 for rec in r.records[1:] if rec.solver == "ipopt"),
                "equilibrium_cap_ratio": r.equilibrium.cap_ratio,
                "sliding_contacts_restuck": n_restuck,
                "force_qp_fallbacks": forces.fallbacks,
            }
            pos, quat = tracks[self.object_of_role[r.role]]
            out[r.role] = PlanResult(
                t=t, q=q, qd=qd, u=u, object_pos=pos, object_quat=quat, records=r.records,
                equilibrium=r.equilibrium,
                contact_ids=[own_id(i) for i in r.book.ids], stats=stats,
                wrist_pos=r.wrist.positions(), wrist_quat=r.wrist.quaternions(),
                wrist_mode=r.wrist.mode)
        built = sum(rec.build_time_s for r in self.runs for rec in r.records)
        steady = (sum(self._frame_times) - built) / max(len(self._frame_times), 1)
        built_frames = {rec.frame for r in self.runs for rec in r.records[1:] if rec.build_time_s}
        cpu = [c for k, c in enumerate(self._frame_cpu, start=1) if k not in built_frames]
        wrenches = getattr(forces, "joint_wrench", {})
        joint_wrench = np.array([wrenches.get(k, np.full((len(self.task.joints), 6), np.nan))
                                 for k in range(self.n_frames)]).reshape(
                                     self.n_frames, len(self.task.joints), 6)
        return MultiPlanResult(
            t=t, hands=out, objects=tracks, object_of_role=dict(self.object_of_role),
            joint_wrench=joint_wrench,
            stats={"frames": self.n_frames, "total_time_s": total,
                   "frame_time_s_mean": float(steady),
                   "frame_cpu_s_mean": float(np.mean(cpu)) if cpu else 0.0,
                   "contacts_initial": sum(r.n_initial for r in self.runs),
                   "contacts_added": sum(r.n_added for r in self.runs),
                   "max_residual": max(h.stats["max_residual"] for h in out.values()),
                   "force_qp_fallbacks": forces.fallbacks,
                   "hand_collisions": list(self._collisions)})
