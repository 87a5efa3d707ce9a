"""`dexbot demo` end to end, as a user runs it: a child process with no arguments but the report
folder, no display and no MUJOCO_GL (the CLI picks offscreen rendering by itself). The report's
plots, frames and video exist, are not blank, and have the sizes and frame counts they should.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from dexbot.cli.demo import DEFAULT_TASK, STILLS, VIDEO_FRAMES, VIDEO_SIZE
from dexbot.driver.log import read_log
from dexbot.trajectory import Trajectory

pytestmark = pytest.mark.e2e  # full runs: `pytest -m "not e2e and not slow"` skips them

DPI = 90  # dexbot.report.plots saves at 90 dots per inch


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "dexbot-report"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("MUJOCO_GL", None)
    # The installed console script, run from outside the checkout: what a user's `dexbot demo`
    # runs after `pip install .` (in CI: the fresh virtual environment of .ci/run).
    script = Path(sys.executable).with_name("dexbot")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "dexbot.cli"]
    proc = subprocess.run(
        [*command, "demo", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=out.parent,
    )
    return proc, out


def _size(path):
    img = iio.imread(path)
    return img.shape[1], img.shape[0]


def test_the_demo_runs_and_prints_its_summary_table(demo):
    proc, out = demo
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = (out / "summary.md").read_text()
    table = [line for line in summary.splitlines() if line.startswith("|")]
    assert len(table) >= 6
    for line in table:  # the table printed is the table written
        assert line in proc.stdout
    assert f"| task | {DEFAULT_TASK} |" in summary
    assert "validation, torque" in summary and "validation, positions only" in summary
    assert "play (dexbot play --sim, real time)" in summary


def test_the_demo_plan_is_validated_within_the_targets(demo):
    _, out = demo
    torque, positions = json.loads((out / "validation.json").read_text())
    assert torque["run"] == "torque" and positions["run"] == "positions only"
    assert torque["bus"] == "mockbus"
    assert torque["targets_met"] == 1 and torque["dropped"] == 0
    assert torque["max_pos_err_mm"] <= 5.0 and torque["max_rot_err_deg"] <= 5.0
    assert positions["max_pos_err_mm"] > 2 * torque["max_pos_err_mm"]
    text = (out / "validation.txt").read_text().splitlines()
    assert text[-1].startswith("max_pos_err_mm=") and text[-1].endswith("dropped=0")


def test_the_demo_played_the_plan_on_the_mock_bus(demo):
    _, out = demo
    log = read_log(out / "play.playlog")
    assert log.complete and log.end is not None and log.end["torque_off"]
    assert log.end["reason"] == "completed"
    traj = Trajectory.load(out / "plan.npz")
    assert log.header["trajectory"].endswith("plan.npz")
    assert len(log.cycles) > traj.n_frames  # streamed at the probed rate, above 30 Hz


def test_the_plots_have_their_sizes(demo):
    _, out = demo
    traj = Trajectory.load(out / "plan.npz")
    n_contacts = len(np.unique(traj.contacts.contact_id))
    cols = 4 if n_contacts > 4 else n_contacts
    rows = (n_contacts + cols - 1) // cols
    expected = {
        # 16 joints on a 4 × 4 grid of 3.2 × 2.2 in panels
        "joint_angles.png": (round(12.8 * DPI), round(8.8 * DPI)),
        "torques.png": (round(12.8 * DPI), round(8.8 * DPI)),
        # one 3.6 × 2.6 in panel per contact, at most 4 a row
        "contact_forces.png": (round(3.6 * cols * DPI), round(2.6 * rows * DPI)),
        "tracking_error.png": (round(12.8 * DPI), round(8.8 * DPI)),
        "object_error.png": (7 * DPI, 5 * DPI),
    }
    for name, size in expected.items():
        path = out / name
        assert path.stat().st_size > 10_000, name
        assert _size(path) == size, name
        img = iio.imread(path)
        assert img[..., :3].std() > 10, f"{name} is blank"


def test_the_frames_and_the_video_have_their_sizes_and_counts(demo):
    _, out = demo
    width, height = VIDEO_SIZE
    video = iio.imread(out / "plan.mp4")
    assert video.shape == (VIDEO_FRAMES, height, width, 3)
    assert (out / "plan.mp4").stat().st_size > 5_000
    assert video.std() > 10  # a picture, not a blank frame
    assert np.abs(video[0].astype(int) - video[-1].astype(int)).mean() > 0.1  # the hand moved
    stills = sorted((out / "frames").glob("frame_*.png"))
    assert len(stills) == STILLS
    for path in stills:
        assert _size(path) == (width, height)
        assert iio.imread(path).std() > 10
