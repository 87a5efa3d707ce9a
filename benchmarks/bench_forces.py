"""Force-planning benchmark: one window step (4 hand contacts, n = 6) and the §4.3 LP test.

Scenario: tests/data/pinch_lift_box.yaml (a thumb–index pinch, the box lifted 5 cm; it was
configs/lift_box.yaml before that scenario became a tripod) held by four contacts, the grasp's two
fingertips plus the two contacts §4.3 proposes next to them (index middle phalanx, thumb
middle phalanx), all carrying force from frame 0. The planner steps through every frame as the
hand synthesis would call it (each step warm-started from the last); the median excludes
nothing but the first pass, which compiles the solvers.

    python benchmarks/bench_forces.py [--passes 5]

The last line is `force_step_median_ms=<number>` (goal: ≤ 1 ms).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from dexbot.planner.contacts import detect_contacts
from dexbot.planner.forces import ForcePlanner
from dexbot.robot import Hand
from dexbot.task import load_task

PINCH_TASK = Path(__file__).resolve().parents[1] / "tests" / "data" / "pinch_lift_box.yaml"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--passes", type=int, default=5, help="passes over the task's frames")
    args = parser.parse_args()

    hand = Hand.load("leap_hand")
    task = load_task(PINCH_TASK)
    planner = ForcePlanner(task, hand, window=6)
    q = task.grasp_vector(hand.joint_names)
    contacts = detect_contacts(hand, task)
    links = {c.link for c in contacts}
    for source in list(contacts):
        extra = planner.candidate_contact(source, q, 0, 0, exclude_links=links)
        assert extra is not None
        links.add(extra.link)
        contacts.append(extra)
    assert len(contacts) == 4

    planner.plan(0, contacts)  # compile
    steps, qps, iters = [], [], []
    for _ in range(args.passes):
        planner.reset()
        for k in range(task.n_frames):
            t0 = time.perf_counter()
            plan = planner.plan(k, contacts)
            steps.append(time.perf_counter() - t0)
            qps.append(plan.diagnostics.qp_time_s)
            iters.append(plan.diagnostics.qp_iterations)
            assert np.all(plan.diagnostics.residual < 1e-9)

    # The LP test of §4.3: one frame, the four contacts (after a first, compiling call).
    planner.feasibility(task.n_frames // 2, contacts)
    lps = [planner.feasibility(k, contacts).time_s for _ in range(args.passes)
           for k in range(task.n_frames)]

    print(f"task {task.name}: {len(contacts)} contacts {[c.link for c in contacts]}, "
          f"window n = {planner.n}, {len(steps)} steps")
    print(f"force_step: median {np.median(steps) * 1e3:.3f} ms, p90 "
          f"{np.percentile(steps, 90) * 1e3:.3f} ms (QP solve alone: median "
          f"{np.median(qps) * 1e3:.3f} ms, {np.median(iters):.0f} active-set iterations)")
    print(f"lp_test: median {np.median(lps) * 1e3:.3f} ms per frame "
          f"(lp_test_median_ms={np.median(lps) * 1e3:.3f})")
    print(f"force_step_median_ms={np.median(steps) * 1e3:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
