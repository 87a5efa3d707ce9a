"""A finished plan as the trajectory file (`dexbot.trajectory.Trajectory`) with its header.

The arrays are those of `dexbot.trajectory` (q, qd, u, the object's pose, the servo goals through
the servo tables, the per-frame contacts and the effective limits). The header (JSON) adds what
makes the file self-describing:

    task: name, source file, description, frame rate [Hz], frames, dt [s], object (shape, mass
        [kg], friction), the YAML text of the task file;
    planner: the objective ("equilibrium" ‖u − ū‖², Eq. 8, or "min_motion" ‖q − q^{k-1}‖²,
        the ablation), window n, solver settings, equilibrium torques ū [N·m];
    wrist: the hand base's mode (fixed, prescribed, planned; its poses are the arrays
        wrist_pos, wrist_quat);
    contacts: contact_id → name, link, whether added by §4.3, the frame it was added and
        established;
    statistics: frames, contacts added, largest scaled constraint residual, largest residual
        per constraint group (SI: m, N·m, 1), mean synthesis and force-planning time per frame
        [s], set-up/compile time [s], per-frame solver, status and iterations;
    software: versions of dexbot, python, numpy, casadi, mujoco.
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

import numpy as np

from dexbot.planner.loop import PlanOptions, PlanResult
from dexbot.robot.hand import Hand
from dexbot.task.model import Task
from dexbot.trajectory import ContactRecords, Trajectory


def software_versions() -> dict[str, str]:
    import casadi
    import mujoco

    import dexbot

    return {
        "dexbot": str(getattr(dexbot, "__version__", "unknown")),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "casadi": str(getattr(casadi, "__version__", "unknown")),
        "mujoco": str(getattr(mujoco, "__version__", "unknown")),
    }


def plan_header(task: Task, result: PlanResult, options: PlanOptions) -> dict[str, Any]:
    """The JSON header of a plan (see the module docstring)."""
    yaml_text = ""
    if task.path is not None and Path(task.path).is_file():
        yaml_text = Path(task.path).read_text()
    groups: dict[str, float] = {}
    for r in result.records[1:]:
        for g, v in r.residuals.items():
            groups[g] = max(groups.get(g, 0.0), float(v))
    contacts = {}
    for rec in result.records:
        for row in rec.contacts:
            cid = int(row["contact_id"])
            if cid not in contacts:
                name = result.contact_ids[cid]
                contacts[cid] = {"name": name, "link": row["link"],
                                 "added": name.startswith("added"),
                                 "first_frame": rec.frame}
    so = options.synthesis
    return {
        "task": {
            "name": task.name,
            "path": str(task.path) if task.path is not None else None,
            "description": task.description,
            "frame_rate_hz": float(task.planner.frame_rate_hz),
            "dt_s": float(task.dt_s),
            "frames_planned": int(result.t.shape[0]),
            "frames_in_task": int(task.n_frames),
            "object": {
                "shape": task.object.shape.kind,
                "mass_kg": float(task.object.mass_kg),
                "friction": float(task.object.friction),
                "deformable": task.object.spring is not None,
            },
            "yaml": yaml_text,
        },
        "planner": {
            "paper": "C. K. Liu, Dextrous Manipulation from a Grasping Pose, SIGGRAPH 2009",
            "objective": "equilibrium" if options.equilibrium_objective else "min_motion",
            "objective_formula": (
                ("sum(((u - ubar)/tau_cap)^2)" + (
                    f" + {float(task.planner.motion_weight):g}*sum((q - q_prev)^2) [rad^2]"
                    if task.planner.motion_weight > 0 else ""))
                if options.equilibrium_objective else "sum((q - q_prev)^2) [rad^2]"),
            "motion_weight": (float(task.planner.motion_weight) if options.equilibrium_objective
                              else None),
            "window": int(task.planner.window),
            "solver": so.solver_name,
            "tolerance": so.tol,
            "regularization": so.regularization,
            "jit": so.jit,
            "ubar_Nm": result.equilibrium.torque_Nm,
            "ubar_cap_ratio": result.equilibrium.cap_ratio,
        },
        "wrist": {"mode": result.wrist_mode},
        "contacts": {str(k): v for k, v in sorted(contacts.items())},
        "statistics": {
            **result.stats,
            "max_residual_by_group": groups,
            "per_frame": [
                {"frame": r.frame, "solver": r.solver, "status": r.status,
                 "iterations": r.iterations, "synthesis_s": r.synthesis_time_s,
                 "force_s": r.force_time_s, "max_residual": r.max_residual,
                 "added": r.added}
                for r in result.records
            ],
        },
        "software": software_versions(),
    }


def to_trajectory(hand: Hand, task: Task, result: PlanResult, options: PlanOptions) -> Trajectory:
    """The trajectory file object of a plan (servo goals computed through the servo tables)."""
    rows = [row for rec in result.records for row in rec.contacts]
    return Trajectory.from_plan(
        hand, result.t, result.q, result.qd, result.u,
        object_pos=result.object_pos, object_quat=result.object_quat,
        contacts=ContactRecords.from_rows(rows), header=plan_header(task, result, options),
        wrist_pos=result.wrist_pos if len(result.wrist_pos) else None,
        wrist_quat=result.wrist_quat if len(result.wrist_quat) else None,
    )
