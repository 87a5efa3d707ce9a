"""`dexbot view TRAJ.npz`: replay a plan in MuJoCo's interactive viewer.

Contact points are drawn as spheres and the planned contact forces on the object as arrows
from them (1 cm per newton), through the object, which is drawn translucent.
A plan of several hands or objects shows every hand and object. Where no display exists (no
DISPLAY or WAYLAND_DISPLAY), it says so and exits non-zero.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dexbot.errors import DexbotError
from dexbot.report.replay import MultiPlanScene, PlanScene, draw_contacts, has_display
from dexbot.trajectory import FORMAT_VERSION_MULTI, Trajectory, load_plan


class NoDisplayError(DexbotError, RuntimeError):
    """The interactive viewer needs a display."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trajectory", type=Path, help="a plan written by `dexbot plan`")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed (1 = real time)")
    parser.add_argument("--loop", action="store_true", help="replay until the window is closed")


def run(args: argparse.Namespace) -> int:
    if not args.speed > 0:
        raise DexbotError(f"--speed: expected > 0, found {args.speed}")
    plan = load_plan(args.trajectory)
    if not has_display():
        raise NoDisplayError(
            "`dexbot view` needs a display for MuJoCo's interactive viewer, and none exists "
            "(DISPLAY and WAYLAND_DISPLAY are unset); `dexbot demo` renders frames and a video "
            "offscreen instead"
        )
    import mujoco.viewer

    scene: PlanScene | MultiPlanScene
    if plan.header.get("format_version") == FORMAT_VERSION_MULTI:  # every hand and object
        scene = MultiPlanScene.for_plan(plan, args.trajectory)
    else:
        scene = PlanScene.for_trajectory(Trajectory.load(args.trajectory), args.trajectory)
    t = plan.t
    scene.style_for_pictures()
    data = mujoco.MjData(scene.model)
    with mujoco.viewer.launch_passive(scene.model, data) as viewer:
        while viewer.is_running():
            start = time.perf_counter()
            for k in range(len(t)):
                if not viewer.is_running():
                    break
                scene.set_frame(data, k)
                mujoco.mj_forward(scene.model, data)
                with viewer.lock():
                    draw_contacts(viewer.user_scn, scene, data, k)
                viewer.sync()
                due = start + (t[k] - t[0]) / args.speed
                time.sleep(max(0.0, due - time.perf_counter()))
            if not args.loop:
                break
    return 0
