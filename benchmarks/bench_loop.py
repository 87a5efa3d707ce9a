"""The planning loop's own CPU time per steady frame, outside the force plan and the synthesis
solves (issue 14): contact registrations, contact inputs and updates, the forces used, the
records, splitting a shared force plan between hands, the wrist's numbers, the hand-against-
hand collision check.

For each scenario: a first plan builds every solver and the benchmark waits for the
background compiles; then `--runs` plans measure, on the planning thread (`time.thread_time`),
each steady frame's CPU time (as `bench_plan.py`: the frames that built no solver) and,
inside it, the time spent in the force stage's `plan` and in `HandSynthesizer.solve` (the
synthesis's own Python and its C). `loop ms` = frame − forces − synthesis solves. Printed:
the fastest run's figures (the least disturbed by other load) and the median's.

Usage: python benchmarks/bench_loop.py [NAME ...] [--runs N]
Last line: loop_cpu_ms_max=<number> (the largest loop ms over the scenarios, fastest runs).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from dexbot.paths import configs_dir
from dexbot.planner import force_stage, objects_stage
from dexbot.planner.loop import Planner
from dexbot.planner.synthesis import SynthesizerCache, synthesizer
from dexbot.task import load_task


class _Meter:
    """CPU time [s] of the planning thread inside wrapped methods, per frame."""

    def __init__(self) -> None:
        self.force: dict[int, float] = {}
        self.synth: dict[int, float] = {}
        self.frame = -1
        self.depth = 0

    def wrap(self, cls: type, name: str, into: str) -> None:
        orig = getattr(cls, name)
        meter = self

        def wrapped(obj, *a, **kw):  # type: ignore[no-untyped-def]
            if meter.depth:
                return orig(obj, *a, **kw)
            meter.depth += 1
            t0 = time.thread_time()
            try:
                return orig(obj, *a, **kw)
            finally:
                meter.depth -= 1
                d = getattr(meter, into)
                d[meter.frame] = d.get(meter.frame, 0.0) + time.thread_time() - t0

        setattr(cls, name, wrapped)


METER = _Meter()


def _install() -> None:
    for cls in (force_stage.ForceStage, objects_stage.ObjectsForceStage):
        orig = cls.plan
        METER.wrap(cls, "plan", "force")
        wrapped = cls.plan

        def plan(self, k, *a, _w=wrapped, **kw):  # type: ignore[no-untyped-def]
            METER.frame = k
            return _w(self, k, *a, **kw)

        plan.__wrapped__ = orig  # type: ignore[attr-defined]
        cls.plan = plan  # type: ignore[method-assign]
    METER.wrap(synthesizer.HandSynthesizer, "solve", "synth")


def _plan_once(task, cache_or_planner):  # type: ignore[no-untyped-def]
    """One plan: (steady frames' frame CPU [s] by frame)."""
    METER.force.clear()
    METER.synth.clear()
    if task.several:
        from dexbot.planner.multi import MultiPlanner

        mp = MultiPlanner(task)
        if cache_or_planner is not None:  # reuse the first plan's synthesizers
            for r, cache in zip(mp.runs, cache_or_planner, strict=True):
                r.cache = cache
        result = mp.run()
        built = {rec.frame for h in result.hands.values() for rec in h.records[1:]
                 if rec.build_time_s}
        cpu = {k: c for k, c in enumerate(mp._frame_cpu, start=1) if k not in built}
        return cpu, [r.cache for r in mp.runs]
    cache = cache_or_planner or SynthesizerCache()
    result = Planner(task, cache=cache).run()
    cpu = {rec.frame: rec.frame_thread_s for rec in result.records[1:] if not rec.build_time_s}
    return cpu, cache


def measure(name: str, runs: int) -> dict[str, list[float]]:
    task = load_task(name)
    _, caches = _plan_once(task, None)
    for c in caches if isinstance(caches, list) else [caches]:
        c.wait_compiled()
    out: dict[str, list[float]] = {"frame": [], "force": [], "synth": [], "loop": []}
    for _ in range(runs):
        cpu, caches = _plan_once(task, caches)
        frames = sorted(cpu)
        f = np.array([cpu[k] for k in frames])
        fo = np.array([METER.force.get(k, 0.0) for k in frames])
        sy = np.array([METER.synth.get(k, 0.0) for k in frames])
        for key, v in (("frame", f), ("force", fo), ("synth", sy), ("loop", f - fo - sy)):
            out[key].append(1e3 * float(v.mean()))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("names", nargs="*", help="scenarios (default: every configs/*.yaml)")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    _install()
    names = args.names or sorted(p.stem for p in configs_dir().glob("*.yaml"))
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; CPU ms per "
          "steady frame, planning thread; fastest run (median)")
    print(f"{'scenario':<22} {'frame':>13} {'forces':>13} {'synthesis':>13} {'loop':>13}")
    worst = 0.0
    for name in names:
        m = measure(name, args.runs)
        best = int(np.argmin(m["frame"]))
        cells = [f"{m[k][best]:6.3f} ({np.median(m[k]):5.3f})"
                 for k in ("frame", "force", "synth", "loop")]
        print(f"{name:<22} " + " ".join(f"{c:>13}" for c in cells), flush=True)
        worst = max(worst, min(m["loop"]))
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    print(f"loop_cpu_ms_max={worst:.3f}")


if __name__ == "__main__":
    main()
