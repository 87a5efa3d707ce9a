"""One variant, on a worker: (regrasp,) plan, validate in physics, and say how it went.

`VariantRunner` is what a Ray actor holds: it keeps, for the life of its process, what is
expensive to build and the same for every variant (the hand loaded from its bundle, the planner's
compiled synthesis problems, and the force-QP assemblies the planner caches per process), so
only a worker's first variant pays for them. It never raises for a variant: every outcome is a
`VariantOutcome` with one of the statuses

    ok          planned, and validation met its targets;
    infeasible  the planner found no feasible forces or motion (`PlanningError`, e.g.
                `InfeasibleWrenchError`, a grasp beyond the torque caps, a synthesis failure),
                or, for a variant that changes the geometry, the grasp tool could not make
                the grasp (`GraspError`: which contact, how far, which limit);
    invalid     planned, but validation missed its targets (error beyond the target, dropped,
                playback faulted) or the driver's safety check refused the plan;
    error       anything else (a task the loader refuses after the regrasp, a bug), with the
                exception's type and message.
"""

from __future__ import annotations

import copy
import gc
import math
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import yaml

from dexbot.batch.bundle import BundleCache, HandBundle
from dexbot.batch.regrasp import regrasp_step
from dexbot.batch.sweep import PlanSettings, ValidationSettings
from dexbot.errors import PlanningError

_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""libyaml's safe loader where PyYAML has it: the same documents, 7× faster (3.5 ms a task)."""

OK, INFEASIBLE, INVALID, ERROR = "ok", "infeasible", "invalid", "error"
STATUSES = (OK, INFEASIBLE, INVALID, ERROR)
MAX_MESSAGE = 600
"""Longest message kept per variant [characters]."""


@dataclass(frozen=True)
class VariantJob:
    """What a worker needs for one variant, as data (no file of the driver's is read).

    Attributes:
        variant_id: the variant's stable hash (its plan file's name).
        index: its place in the sweep.
        params: parameter path -> value.
        task_yaml: the varied task as YAML text, `hand.name` as the driver resolved it.
        hand_folder: the hand folder on the driver's machine (recorded in the plan header).
        plan, validation: the sweep's settings.
        batch: what the plan header records of the batch (sweep name, variant).
        grasp_spec_text: the grasp spec a variant with geometric parameters is made again from.
        hand_folders: a task of several hands: role -> its hand folder on the driver's machine
            (`hand_folder` is then "").
    """

    variant_id: str
    index: int
    params: dict[str, Any]
    task_yaml: str
    hand_folder: str
    plan: PlanSettings
    validation: ValidationSettings
    batch: dict[str, Any] = field(default_factory=dict)
    grasp_spec_text: str | None = None  # the grasp spec, for a variant with geometric parameters
    hand_folders: dict[str, str] = field(default_factory=dict)


@dataclass
class VariantOutcome:
    """How a variant went; `trajectory` is the plan (ok and invalid variants: a `Trajectory`,
    or a `MultiPlan` for a task of several hands); `detail` is, for a task of several hands,
    the per-object, per-hand (and per-joint) figures (`MULTI_DETAIL`)."""

    variant_id: str
    status: str
    message: str = ""
    trajectory: Any = None
    metrics: dict[str, Any] = field(default_factory=dict)
    plan_stats: dict[str, Any] = field(default_factory=dict)
    plan_time_s: float = math.nan
    validate_time_s: float = math.nan
    worker: str = ""
    worker_variant: int = 0  # 1 for the first variant this worker process ran
    wall_s: float = 0.0  # the whole variant on the worker: regrasp, plan, validate [s]
    versions: dict[str, str] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)  # `PhaseClock.summary()` [s]
    environment: dict[str, Any] = field(default_factory=dict)  # first variant of a process
    detail: dict[str, Any] = field(default_factory=dict)


PHASES = ("load", "plan", "output", "validate")
"""The phases of a variant on its worker, timed apart: `load` the hand (the first variant of a
process: written from its bundle and parsed), the task YAML parsed, regrasped, checked; `plan`
`plan_task`; `output` the plan made into a trajectory with its header; `validate` the playback
in physics (its MuJoCo model compiled, the servo model, the metrics)."""


class PhaseClock:
    """Wall and CPU time of each phase of one variant, and the time Python's GC took in it.

    CPU time is this process's (`time.process_time`, every thread): CPU time well below the
    wall time means the process waited (for a core, for I/O, for a lock); CPU time above it,
    that other threads worked too (BLAS, OpenMP)."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.gc_s = 0.0
        self.gc_runs = 0
        self.extra: dict[str, float] = {}
        self._gc_t0 = 0.0
        self._t0 = time.perf_counter()
        self._c0 = time.process_time()
        self.started_at = time.time()

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._gc_t0 = time.perf_counter()
        else:
            self.gc_s += time.perf_counter() - self._gc_t0
            self.gc_runs += 1

    def __enter__(self) -> PhaseClock:
        gc.callbacks.append(self._on_gc)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        self.total_wall = time.perf_counter() - self._t0
        self.ended_at = time.time()
        self.total_cpu = time.process_time() - self._c0

    def phase(self, name: str) -> _Phase:
        return _Phase(self, name)

    def summary(self) -> dict[str, float]:
        """`<phase>_s` and `<phase>_cpu_s` per phase run, `total_s`, `total_cpu_s`, `gc_s`,
        `gc_runs` (wall and CPU seconds), `started_at` and `ended_at` (the worker's clock, s
        since the epoch), and the planner's build time and solver counts (`extra`)."""
        out: dict[str, float] = {}
        for name in self.wall:
            out[f"{name}_s"] = self.wall[name]
            out[f"{name}_cpu_s"] = self.cpu[name]
        out.update(started_at=self.started_at, ended_at=getattr(self, "ended_at", math.nan),
                   total_s=getattr(self, "total_wall", math.nan),
                   total_cpu_s=getattr(self, "total_cpu", math.nan), gc_s=self.gc_s,
                   gc_runs=float(self.gc_runs), **self.extra)
        return out


class _Phase:
    def __init__(self, clock: PhaseClock, name: str) -> None:
        self.clock, self.name = clock, name

    def __enter__(self) -> None:
        self._t0, self._c0 = time.perf_counter(), time.process_time()

    def __exit__(self, *exc: Any) -> None:
        c = self.clock
        c.wall[self.name] = c.wall.get(self.name, 0.0) + time.perf_counter() - self._t0
        c.cpu[self.name] = c.cpu.get(self.name, 0.0) + time.process_time() - self._c0


THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
"""The environment variables that set how many threads BLAS and OpenMP start."""


def process_environment() -> dict[str, Any]:
    """What decides this process's speed besides the code: the thread environment, the BLAS
    and OpenMP pools loaded (threadpoolctl), OS threads, niceness, the cores it may run on,
    the compiled-solver cache, whether generated C is on, and the GC's thresholds."""
    from dexbot.planner.synthesis.compiled import cache_dir

    out: dict[str, Any] = {k: os.environ.get(k) for k in THREAD_ENV}
    try:
        from threadpoolctl import threadpool_info

        out["threadpools"] = [f"{p.get('internal_api')}:{p.get('num_threads')}"
                              for p in threadpool_info()]
    except Exception as exc:  # pragma: no cover - threadpoolctl is a dependency of scipy's
        out["threadpools"] = f"unknown ({type(exc).__name__})"
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            out["os_threads"] = next((int(line.split()[1]) for line in f
                                      if line.startswith("Threads:")), None)
    except OSError:
        out["os_threads"] = None
    out["python_threads"] = sorted(t.name for t in threading.enumerate())
    out["nice"] = os.nice(0) if hasattr(os, "nice") else None
    out["cpus"] = (sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                   else None)
    out["synthesis_cache"] = str(cache_dir())
    out["jit"] = os.environ.get("DEXBOT_JIT", "1")
    out["gc_threshold"] = list(gc.get_threshold())
    out["gc_tracked_objects"] = len(gc.get_objects())
    out["gc_frozen_objects"] = gc.get_freeze_count()
    return out


def software_versions() -> dict[str, str]:
    """dexbot, Python and the libraries a variant's result depends on (with Ray)."""
    from dexbot.planner.output import software_versions as planner_versions

    out = dict(planner_versions())
    try:
        import ray

        out["ray"] = str(ray.__version__)
    except ImportError:  # pragma: no cover - ray is a dependency
        out["ray"] = "absent"
    return out


def fresh_warm_starts(cache: Any) -> None:
    """Forget the warm starts the cached synthesis solvers keep from the last plan.

    A compiled solver warm-starts each solve from its previous one, also across plans: without
    this, a variant's plan would depend on which variants its worker planned before (measured:
    0.26 rad apart on drag_box_light). The compiled problems themselves are kept.
    `tests/test_batch_sweep.py` checks that a variant planned after another is the same plan."""
    reset = getattr(cache, "reset_warm_starts", None)
    if callable(reset):
        reset()
        return
    for synthesizer in getattr(cache, "_cache", {}).values():
        synthesizer.reset_warm_start()


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    if len(text) > MAX_MESSAGE:
        text = text[: MAX_MESSAGE - 1] + "…"
    return text


def _stamp(header: dict[str, Any], job: VariantJob, stored: dict[str, Any]) -> None:
    """A plan header's task as the variant's YAML (`stored`: hands named as the driver named
    them; no file path) and what the batch records: sweep, variant, parameters."""
    header["task"]["path"] = None
    header["task"]["yaml"] = yaml.safe_dump(stored, sort_keys=False)
    header["batch"] = {**job.batch, "variant": job.variant_id, "params": job.params}


def _validated(job: VariantJob, out: VariantOutcome, clock: PhaseClock,
               call: Callable[[Any], Any]) -> Any:
    """`call(ValidationOptions of the sweep)` timed as the `validate` phase; None (the variant
    `invalid`) when the driver's safety check refuses the plan."""
    from dexbot.driver.safety import TrajectoryRefusedError
    from dexbot.validation.validate import ValidationOptions

    v = job.validation
    vopt = ValidationOptions(bus=v.bus, rate_hz=v.rate_hz, hold_s=v.hold_s,
                             max_pos_err_m=v.max_pos_err_mm * 1e-3,
                             max_rot_err_rad=math.radians(v.max_rot_err_deg))
    with clock.phase("validate"):
        t0 = time.perf_counter()
        try:
            return call(vopt)
        except TrajectoryRefusedError as exc:
            out.status = INVALID
            out.message = f"the driver's safety check refused the plan: {_one_line(exc)}"
            return None
        finally:
            out.validate_time_s = time.perf_counter() - t0


def _errors_missed(m: dict[str, Any], v: ValidationSettings, prefix: str = "") -> list[str]:
    """What of the validation's error targets the figures `m` miss, in words."""
    missed = []
    if m["max_pos_err_mm"] > v.max_pos_err_mm:
        missed.append(f"{prefix}max position error {m['max_pos_err_mm']:.2f} mm > "
                      f"{v.max_pos_err_mm:g} mm")
    if m["max_rot_err_deg"] > v.max_rot_err_deg:
        missed.append(f"{prefix}max rotation error {m['max_rot_err_deg']:.2f}° > "
                      f"{v.max_rot_err_deg:g}°")
    return missed


class VariantRunner:
    """Runs variants in this process, keeping the warm state between them."""

    def __init__(self) -> None:
        import dexbot.validation.validate  # noqa: F401  (imported with the worker, not in its
        from dexbot.planner.synthesis import SynthesizerCache  # first variant)

        self._bundles = BundleCache()
        self._hands: dict[str, Any] = {}
        self._caches: dict[str, SynthesizerCache] = {}
        # a task of several hands: per set of (role, hand digest), one cache per role (two
        # roles never share one, even of the same hand: `MultiPlanner`)
        self._multi_caches: dict[tuple[tuple[str, str], ...], dict[str, SynthesizerCache]] = {}
        self._cache_type = SynthesizerCache
        self._count = 0
        self._versions = software_versions()
        self.worker = f"{socket.gethostname()}:{os.getpid()}"
        # the ~150 000 objects the imports made live as long as the process: kept out of the
        # GC's full collections, which otherwise walk them all (measured: 27 collections,
        # 0.1-0.2 s, in a process's first variant)
        gc.collect()
        gc.freeze()

    def hand(self, bundle: HandBundle) -> Any:
        """The hand of `bundle`, loaded once from its files written in this process."""
        from dexbot.robot import Hand

        if bundle.digest not in self._hands:
            self._hands[bundle.digest] = Hand.load(self._bundles.folder(bundle))
            self._caches[bundle.digest] = self._cache_type()
        return self._hands[bundle.digest]

    def multi_caches(self, bundles: dict[str, HandBundle]) -> dict[str, Any]:
        """Role -> the synthesizer cache of that role's hand in tasks of these hands, kept
        across variants (a second variant builds no solver; `MultiPlanner` resets the warm
        starts, so a plan never depends on the variants planned before it)."""
        key = tuple(sorted((role, b.digest) for role, b in bundles.items()))
        if key not in self._multi_caches:
            self._multi_caches[key] = {role: self._cache_type() for role in bundles}
        return self._multi_caches[key]

    def run(self, job: VariantJob, bundle: HandBundle | dict[str, HandBundle]
            ) -> VariantOutcome:
        """Plan and validate one variant; never raises for the variant's own failures.

        `bundle` is the hand's, or for a task of several hands role -> each hand's."""
        self._count += 1
        out = VariantOutcome(job.variant_id, ERROR, worker=self.worker,
                             worker_variant=self._count, versions=dict(self._versions))
        if self._count == 1:
            out.environment = process_environment()
        with PhaseClock() as clock:
            try:
                if isinstance(bundle, dict):
                    self._run_multi(job, bundle, out, clock)
                else:
                    self._run(job, bundle, out, clock)
            except Exception as exc:  # the batch goes on: the variant records what happened
                out.status = ERROR
                out.message = f"{type(exc).__name__}: {_one_line(exc)}"
                out.trajectory = None
        out.timing = clock.summary()
        out.wall_s = out.timing["total_s"]
        return out

    def _run(self, job: VariantJob, bundle: HandBundle, out: VariantOutcome,
             clock: PhaseClock) -> None:
        from dexbot.planner.loop import PlanOptions, plan_task
        from dexbot.planner.output import to_trajectory
        from dexbot.planner.synthesis import SynthesisOptions
        from dexbot.task import task_from_dict
        from dexbot.validation.validate import validate

        with clock.phase("load"):
            hand = self.hand(bundle)
            folder = self._bundles.folder(bundle)
            raw = yaml.load(job.task_yaml, Loader=_YAML_LOADER)
            hand_name = raw["hand"]["name"]  # as the driver named it, for the plan header
            raw["hand"]["name"] = str(folder)
            source = f"variant {job.variant_id}"
            try:
                raw = regrasp_step(raw, job.params, hand, job.grasp_spec_text)
            except PlanningError as exc:  # the grasp tool's GraspError: no contacts made
                out.status, out.message = INFEASIBLE, "grasp: " + _one_line(exc)
                return
            task = task_from_dict(copy.deepcopy(raw), source)
        options = PlanOptions(max_frames=job.plan.frames,
                              synthesis=SynthesisOptions(solver=job.plan.solver))
        cache = self._caches[bundle.digest]
        fresh_warm_starts(cache)
        with clock.phase("plan"):
            t0 = time.perf_counter()
            try:
                result = plan_task(task, hand, options, cache=cache)
            except PlanningError as exc:
                out.plan_time_s = time.perf_counter() - t0
                out.status, out.message = INFEASIBLE, _one_line(exc)
                return
            out.plan_time_s = time.perf_counter() - t0
        out.plan_stats = {k: result.stats.get(k) for k in (
            "frames", "contacts_initial", "contacts_added", "max_residual", "ipopt_fallbacks")}
        for k in ("build_time_s", "synthesis_generated_c", "synthesis_compiling",
                  "solvers_compiled"):  # the solvers this process had: C, building, SX
            clock.extra[k] = float(result.stats.get(k) or 0.0)
        with clock.phase("output"):
            traj = to_trajectory(hand, task, result, options)
            stored = copy.deepcopy(raw)
            stored["hand"]["name"] = hand_name
            traj.header["hand_folder"] = job.hand_folder
            _stamp(traj.header, job, stored)
        out.trajectory = traj
        v = job.validation
        res = _validated(job, out, clock, lambda vopt: validate(traj, hand, task, vopt, source))
        if res is None:
            return
        m = res.metrics()
        out.metrics = {k: m.get(k) for k in (
            "max_pos_err_mm", "max_rot_err_deg", "final_pos_err_mm", "dropped", "slipped",
            "max_slip_mm", "targets_met", "playback")}
        if res.targets_met:
            out.status = OK
            return
        out.status = INVALID
        missed = []
        if not res.completed:
            missed.append(f"playback ended: {res.playback.status_line()}")
        if res.dropped:
            missed.append("dropped")
        missed += _errors_missed(m, v)
        out.message = "validation missed its targets: " + "; ".join(missed)

    def _run_multi(self, job: VariantJob, bundles: dict[str, HandBundle], out: VariantOutcome,
                   clock: PhaseClock) -> None:
        """A variant of a task of several hands: `MultiPlanner`, `validate_multi`, a v2 plan."""
        from dexbot.planner.loop import PlanOptions
        from dexbot.planner.multi import MultiPlanner
        from dexbot.planner.output import to_multi_plan
        from dexbot.planner.synthesis import SynthesisOptions
        from dexbot.task import task_from_dict
        from dexbot.validation.multi import validate_multi

        with clock.phase("load"):
            raw = yaml.load(job.task_yaml, Loader=_YAML_LOADER)
            entries = raw["hands"]
            roles = [str(e["role"]) for e in entries]
            if sorted(roles) != sorted(bundles):
                raise ValueError(f"the task's hands {roles} are not the bundled "
                                 f"{sorted(bundles)}")
            hands = {role: self.hand(bundles[role]) for role in roles}
            stored_names = {str(e["role"]): e["name"] for e in entries}
            for e in entries:
                e["name"] = str(self._bundles.folder(bundles[str(e["role"])]))
            try:
                raw = regrasp_step(raw, job.params, hands, job.grasp_spec_text)
            except PlanningError as exc:  # the grasp tool's GraspError: no contacts made
                out.status, out.message = INFEASIBLE, "grasp: " + _one_line(exc)
                return
            task = task_from_dict(copy.deepcopy(raw), f"variant {job.variant_id}")
        options = PlanOptions(max_frames=job.plan.frames,
                              synthesis=SynthesisOptions(solver=job.plan.solver))
        with clock.phase("plan"):
            t0 = time.perf_counter()
            try:
                result = MultiPlanner(task, hands, options,
                                      caches=self.multi_caches(bundles)).run()
            except PlanningError as exc:
                out.plan_time_s = time.perf_counter() - t0
                out.status, out.message = INFEASIBLE, _one_line(exc)
                return
            out.plan_time_s = time.perf_counter() - t0
        per_hand = {role: r.stats for role, r in result.hands.items()}
        out.plan_stats = {
            "frames": int(next(iter(per_hand.values()))["frames"]),
            "contacts_initial": sum(int(s["contacts_initial"]) for s in per_hand.values()),
            "contacts_added": sum(int(s["contacts_added"]) for s in per_hand.values()),
            "max_residual": max(float(s["max_residual"]) for s in per_hand.values()),
            "ipopt_fallbacks": sum(int(s["ipopt_fallbacks"]) for s in per_hand.values()),
        }
        for k in ("build_time_s", "synthesis_generated_c", "synthesis_compiling",
                  "solvers_compiled"):
            clock.extra[k] = float(sum(float(s.get(k) or 0.0) for s in per_hand.values()))
        out.detail = {"hands": {role: {
            "hand": hands[role].name, "object": result.object_of_role[role],
            **{k: s.get(k) for k in ("contacts_initial", "contacts_added", "max_residual",
                                     "ipopt_fallbacks", "equilibrium_cap_ratio")}}
            for role, s in per_hand.items()}}
        with clock.phase("output"):
            plan = to_multi_plan(hands, task, result, options)
            stored = copy.deepcopy(raw)
            for e in stored["hands"]:
                e["name"] = stored_names[str(e["role"])]
            for role, traj in plan.hands.items():
                traj.header["hand_folder"] = job.hand_folders.get(role, "")
                traj.header["task"]["path"] = None
            _stamp(plan.header, job, stored)
        out.trajectory = plan
        v = job.validation
        res = _validated(job, out, clock, lambda vopt: validate_multi(
            plan, hands, task, vopt, f"variant {job.variant_id}"))
        if res is None:
            return
        m = res.metrics()
        objects, hands_m = m["objects"], m["hands"]
        worst = max(objects, key=lambda n: objects[n]["max_pos_err_mm"])
        reasons = [h["playback"] for h in hands_m.values()]
        out.metrics = {
            "max_pos_err_mm": m["max_pos_err_mm"], "max_rot_err_deg": m["max_rot_err_deg"],
            "final_pos_err_mm": objects[worst]["final_pos_err_mm"],
            "dropped": bool(m["dropped"]), "slipped": None, "max_slip_mm": None,
            "targets_met": bool(m["targets_met"]),
            "playback": reasons[0] if len(set(reasons)) == 1 else ",".join(
                f"{k}:{h['playback']}" for k, h in hands_m.items()),
        }
        for role, h in hands_m.items():
            out.detail["hands"][role].update(
                {k: val for k, val in h.items() if k != "hand"})
        out.detail["objects"] = objects
        out.detail["worst_object"] = worst
        out.detail["bus"] = m["bus"]
        if m.get("joints"):
            out.detail["joints"] = m["joints"]
        if res.targets_met:
            out.status = OK
            return
        out.status = INVALID
        missed = []
        if not res.completed:
            missed.append("playback ended: " + ", ".join(
                f"{k} {h['playback']}" for k, h in hands_m.items()))
        dropped = [n for n, o in objects.items() if o["dropped"]]
        if dropped:
            missed.append(f"dropped {', '.join(dropped)}")
        for n, o in objects.items():
            missed += _errors_missed(o, v, f"{n}: ")
        out.message = "validation missed its targets: " + "; ".join(missed)
