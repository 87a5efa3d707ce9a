"""Validation: execute a plan in MuJoCo through the driver and measure how well the object follows.

How the plan is driven. Exactly as `dexbot play` drives the real hand: the driver's own `Player`
(the trajectory check, resampling at the stream rate, the torque model of the servo map's
operating mode, the command limiter, the minimum-jerk ramp-in, the read-back checks, the end
action and torque off) streams the plan to a simulated hand whose servos are the mock bus's servo
model, in a scene with the task's object as a free body (hand–object friction μ of the task, the
table with the task's environment friction, the deformable object's spring, the task's external
wrenches; `dexbot.sim.task_physics`), on the lock-step mock bus through dynamixel-sdk or on the
same servo model in-process (`dexbot.validation.execution`; `tests/test_sim_validate.py` checks
that both give the same motion): each control cycle advances the physics by one stream period,
so the result does not depend on the machine's load.

The object is held at its initial pose (pinned) until playback's ramp-in has established the
plan's first torques, and released when the first frame of the plan is written; plan time τ then
runs with simulated time. The measured window is the plan (τ from t₀ to t_end) and the end hold
after it (the last frame held for `hold_s`; the object should stay at the last planned pose).

On a moving wrist (a plan with `wrist_pos`/`wrist_quat` that move) the hand base is driven
along the plan's base poses (`dexbot.sim.task_physics.BaseDriver`) and its largest pose error
is reported. What is sampled each cycle is in `dexbot.validation.recording`; the summary
numbers and the definitions of `dropped` and `slipped` in `dexbot.validation.result`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dexbot.bus.base import Command, Feedback
from dexbot.bus.stepped_bus import SteppedBus
from dexbot.driver.playback import PlaybackConfig, PlaybackResult, Player
from dexbot.driver.safety import TrajectoryRefusedError, align_to_hand, validate_trajectory
from dexbot.driver.session import hand_mismatch_warnings, hand_names_of_roles, resolve_hand
from dexbot.driver.torque import TorqueModel
from dexbot.errors import BusError, DexbotError, TrajectoryError
from dexbot.robot import Hand
from dexbot.sim.task_physics import BaseDriver, ObjectMonitor, TaskPhysics
from dexbot.task.loader import task_from_plan_header
from dexbot.task.model import Task
from dexbot.trajectory import DEFAULT_ROLE, Trajectory, hand_of_plan
from dexbot.validation.execution import execution, servo_mode
from dexbot.validation.plan_reference import PlanReference
from dexbot.validation.recording import Recorder, validation_result
from dexbot.validation.result import (
    BUSES,
    CAP_SATURATION,
    DEFAULT_RATE_HZ,
    DROP_NO_CONTACT_S,
    DROP_POS_ERR_M,
    SLIP_M,
    TARGET_POS_ERR_M,
    TARGET_ROT_ERR_RAD,
    ValidationOptions,
    ValidationResult,
)

__all__ = [
    "BUSES",
    "CAP_SATURATION",
    "DEFAULT_RATE_HZ",
    "DROP_NO_CONTACT_S",
    "DROP_POS_ERR_M",
    "SLIP_M",
    "TARGET_POS_ERR_M",
    "TARGET_ROT_ERR_RAD",
    "PlanReference",
    "ValidationError",
    "ValidationOptions",
    "ValidationResult",
    "clip_torques",
    "load_for_validation",
    "validate",
]

FloatArray = NDArray[np.float64]

class ValidationError(DexbotError, RuntimeError):
    """Validation could not measure the plan (playback ended before the plan began)."""


CONNECT_ATTEMPTS = 2
"""Runs on the mock bus that fail before the plan begins (a register write at connect that got
no status packet: on a loaded machine the SDK's busy-polling read can starve the emulator's
thread in the same process) are repeated from the start this many times in all; the lock-step
run is deterministic, so a repeat measures the same thing (its note says so)."""
def plan_hand(
    traj: Trajectory,
    source: str,
    name: str | None = None,
    allow_hand_mismatch: bool = False,
    echo: Callable[[str], None] | None = None,
) -> Hand:
    """The hand to validate `traj` on: the one named (`--hand`: a bundled hand's name or a
    folder's path, as `dexbot play` takes it; HandMismatchError if the plan was made for another
    description, unless `allow_hand_mismatch`, then a warning to `echo`), else the one the plan
    records (`hand_of_plan`)."""
    if name is None:
        return hand_of_plan(traj.header, source)
    hand = resolve_hand(name)
    for line in hand_mismatch_warnings(traj, hand, source, allow_hand_mismatch, "validated"):
        if echo is not None:
            echo(f"warning: {line}")
    return hand


def load_for_validation(
    path: Path,
    hand: str | None = None,
    allow_hand_mismatch: bool = False,
    echo: Callable[[str], None] | None = None,
    hands: Mapping[str, str] | None = None,
) -> tuple[Trajectory, Hand, Task]:
    """The plan, its hand (`plan_hand`: the one named, as `hand` or as `hands[role]` for the
    plan's one role, else the plan's) and its task (a plan without a task cannot be
    validated)."""
    traj = Trajectory.load(path)
    if hands:
        role = str(traj.header.get("role") or DEFAULT_ROLE)
        hand = hand_names_of_roles(hand, hands, (role,))[role]
    hand_ = plan_hand(traj, str(path), hand, allow_hand_mismatch, echo)
    task = task_from_plan_header(traj.header, path)
    if task is None:
        found = traj.header.get("task")
        what = ("names no task (header['task'])" if found is None else
                f"has header['task'] = {str(found)[:60]!r} (a {type(found).__name__}), not the "
                "mapping of path and YAML text `dexbot plan` writes")
        raise TrajectoryError(
            f"{path}: the plan {what}; validation needs the task's object, friction and "
            "environment")
    return traj, hand_, task


def validate(
    traj: Trajectory,
    hand: Hand,
    task: Task,
    options: ValidationOptions | None = None,
    source: str = "trajectory",
) -> ValidationResult:
    """Execute `traj` in simulation through the driver and measure it (module docstring)."""
    options = options or ValidationOptions()
    clipped_Nm = 0.0
    if options.clip_to_caps:
        traj, clipped_Nm = clip_torques(traj, hand)
    report = validate_trajectory(traj, hand, source=source)
    if not report.ok:
        raise TrajectoryRefusedError(report)
    physics = TaskPhysics.for_task(task, hand, moving_base=traj.moving_base)
    ref = PlanReference(traj, hand, task)
    wrist = ((traj.t, traj.wrist_pos, traj.wrist_quat)
             if traj.moving_base and traj.wrist_pos is not None and traj.wrist_quat is not None
             else None)
    t, q, qd, u = align_to_hand(traj, hand)
    if not options.torque:
        u = np.zeros_like(u)
    if not np.allclose(q[0], physics.initial_q, atol=1e-3):
        worst = int(np.argmax(np.abs(q[0] - physics.initial_q)))
        raise TrajectoryError(
            f"{source}: frame 0 is not the task's grasp (joint {hand.joint_names[worst]!r}: "
            f"{q[0][worst]:.4f} rad in the plan, {physics.initial_q[worst]:.4f} rad in the task); "
            "expected a plan of this task"
        )
    t_wall = time.perf_counter()
    notes: list[str] = []
    for attempt in range(1, CONNECT_ATTEMPTS + 1):
        playback, recorder = _run(physics, options, ref, hand, t, q, qd, u, wrist)
        failed_at_connect = (
            not recorder.tau
            and playback.reason == "fault"
            and isinstance(playback.error, BusError)
            and options.bus == "mockbus"
        )
        if not failed_at_connect or attempt == CONNECT_ATTEMPTS:
            break
        notes.append(
            f"attempt {attempt} failed before the plan began ({playback.status_line()}); "
            "the lock-step run was repeated from the start"
        )
    wall = time.perf_counter() - t_wall
    if not recorder.tau:
        if playback.error is not None and not isinstance(playback.error, DexbotError):
            raise playback.error
        raise ValidationError(
            f"{source}: playback ended before the plan began ({playback.status_line()}); "
            "nothing was measured" + "".join(f"; {n}" for n in notes)
        ) from playback.error
    result = validation_result(
        source, task, options, hand, playback, recorder, ref, physics, t, wall
    )
    if recorder.base is not None:
        result.base_pos_err_m = recorder.base.max_pos_err_m
        result.base_rot_err_rad = recorder.base.max_rot_err_rad
    result.clipped_Nm = clipped_Nm
    result.notes = notes
    return result



def _run(
    physics: TaskPhysics,
    options: ValidationOptions,
    ref: PlanReference,
    hand: Hand,
    t: FloatArray,
    q: FloatArray,
    qd: FloatArray,
    u: FloatArray,
    wrist: tuple[FloatArray, FloatArray, FloatArray] | None = None,
) -> tuple[PlaybackResult, Recorder]:
    """One playback of (t, q, qd, u) on a fresh simulated hand, recorded; `wrist`: the plan's
    frame times and base poses (t, wrist_pos, wrist_quat) to drive a moving base along."""
    links = list(dict.fromkeys(ref.contact_links[c] for c in ref.contact_ids))
    mode = options.mode
    with execution(physics, options) as ex:
        monitor = ObjectMonitor(physics, ex.sim)
        recorder = Recorder(monitor=monitor, ref=ref, links=links)
        if wrist is not None:
            recorder.base = BaseDriver(physics, ex.sim, monitor, *wrist)
        model = TorqueModel.for_hand(hand, mode if mode is not None else servo_mode(hand))
        config = PlaybackConfig(
            rate_hz=options.rate_hz,
            progress=False,
            realtime=False,
            end="hold",
            on_fault="hold",
            hold_s=options.hold_s,
            ramp_min_s=options.ramp_min_s,
        )
        player_box: list[Player] = []

        def before_write(cmd: Command) -> None:
            player = player_box[0]
            if not monitor.released and player.phase == "play":
                with ex.lock:
                    monitor.release(float(t[0]))
            recorder.last_cap = cmd.current_A
            ex.expect(cmd)

        def after_read(fb: Feedback) -> None:
            if monitor.released and player_box[0].phase in ("play", "hold"):
                with ex.lock:
                    recorder.sample(fb)

        bus = SteppedBus(
            ex.bus,
            ex.advance,
            1.0 / options.rate_hz,
            before_write=before_write,
            after_read=after_read,
        )
        player = Player(bus, hand, model, config)
        player_box.append(player)
        playback = player.play(t, q, qd, u)
    return playback, recorder


def clip_torques(traj: Trajectory, hand: Hand) -> tuple[Trajectory, float]:
    """`traj` with u clipped to ± the hand's torque caps (the current limit through K_t, if
    lower), and the largest amount clipped [N·m]."""
    cap = np.minimum(
        np.asarray(hand.limits.torque_Nm, dtype=float),
        np.asarray(hand.limits.current_limit_A) * np.asarray(hand.units.torque_constant_Nm_per_A),
    )
    names = list(traj.joint_names)
    cap = cap[[hand.joint_names.index(n) for n in names]]
    u = np.clip(traj.u, -cap, cap)
    return dataclasses.replace(traj, u=u), float(np.max(np.abs(traj.u - u), initial=0.0))
