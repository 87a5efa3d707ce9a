"""Checks of the repository itself: lint, types, and the data folders inside a built wheel."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _tool(name: str) -> str:
    path = BIN / name
    if path.exists():
        return str(path)
    found = shutil.which(name)
    if found is None:
        pytest.fail(f"{name} is not installed; install the project with its [test] extra")
    return found


def test_ruff_is_clean():
    result = subprocess.run(
        [_tool("ruff"), "check", "dexbot", "tests", "benchmarks"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.e2e
def test_mypy_is_clean():
    result = subprocess.run(
        [_tool("mypy"), "dexbot"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.e2e
def test_wheel_carries_the_data_folders(tmp_path):
    """`pip install .` gives a package that finds hardware/, configs/ and sim/ from anywhere."""
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(REPO)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    (wheel,) = tmp_path.glob("dexbot-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        zf.extractall(site)
    assert "dexbot/_data/hardware/leap_hand/servo_map.yaml" in names
    assert "dexbot/_data/hardware/leap_hand/leap_hand.urdf" in names
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = (
        "import dexbot.paths as p, dexbot.robot as r;"
        "print(p.hardware_dir()); print(r.Hand.load().n_joints)"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=elsewhere, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[0] == str(site / "dexbot" / "_data" / "hardware")
    assert lines[1] == "16"
