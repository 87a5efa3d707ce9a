"""The report plots of a plan of several hands and objects: per hand its joint angles, torques,
contact forces and tracking error (each hand's own figure, `<name>_<role>.png`), and one figure
of every object's position and orientation error per validation run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dexbot.report.plots import (
    MeasuredSeries,
    plot_contact_forces,
    plot_joint_angles,
    plot_joint_tracking,
    plot_object_error,
    plot_torques,
)
from dexbot.trajectory import MultiPlan
from dexbot.validation.multi import MultiValidationResult, ObjectOutcome
from dexbot.validation.result import TrackingSeries


def multi_plots(plan: MultiPlan, results: list[MultiValidationResult], out: Path,
                tracking_limit_rad: float | None = None) -> list[Path]:
    """Write the figures into `out`; the paths written, per hand then the objects'."""
    paths = []
    for role, traj in plan.hands.items():
        runs = [r.hands[role] for r in results if role in r.hands]
        names = tuple(traj.joint_names)
        q, torque, track = [], [], []
        for r, h in zip(results, runs, strict=True):
            label = f"sim ({r.options.label})"
            kt = np.asarray(h.hand.units.torque_constant_Nm_per_A, dtype=float)
            q.append(MeasuredSeries(label, h.t, h.q, names))
            torque.append(MeasuredSeries(label, h.t, h.current_A * kt, names))
            track.append(MeasuredSeries(label, h.t, h.q - h.q_plan, names))
        paths += [
            plot_joint_angles(traj, out / f"joint_angles_{role}.png", q[:1]),
            plot_torques(traj, out / f"torques_{role}.png", torque[:1]),
            plot_contact_forces(traj, out / f"contact_forces_{role}.png"),
            plot_joint_tracking(traj, out / f"tracking_error_{role}.png", track,
                                tracking_limit_rad),
        ]
    series = [(f"{name}, {r.options.label}", o_series)
              for r in results for name, o_series in
              ((n, _series(o)) for n, o in r.objects.items())]
    paths.append(plot_object_error(series, out / "object_error.png"))
    return paths


def _series(o: ObjectOutcome) -> TrackingSeries:
    return TrackingSeries(t=o.t, pos_err_m=o.pos_err_m, rot_err_rad=o.rot_err_rad)
