"""Torque realisation in mode 5 (issue 13, item 6): a planned torque u is a goal offset u/k; how
many ticks that is, and a warning when the planned contact torques are too few ticks."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from dexbot.robot import Hand
from dexbot.robot.stiffness import MIN_TICKS, position_stiffness, torque_ticks

REPO = Path(__file__).resolve().parents[1]


def _dclaw_with(tmp_path: Path, old: str, new: str) -> Hand:
    folder = tmp_path / "dclaw"
    shutil.copytree(REPO / "hardware" / "dclaw", folder)
    path = folder / "servo_map.yaml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))
    return Hand.load(folder)


def test_the_stiffness_is_the_datasheets(leap_hand, tmp_path):
    # K_t · P/128 · current unit · ticks/rad, from the e-manual's numbers
    kt = 0.93 / 1.80
    expected = kt * 600 / 128 * 1e-3 * 4096 / (2 * math.pi)
    k = position_stiffness(leap_hand)
    assert k[1] == pytest.approx(expected, rel=1e-12) == pytest.approx(1.5788, abs=1e-4)
    stiff = _dclaw_with(tmp_path, "position_p_gain: 100", "position_p_gain: 800")
    k800 = position_stiffness(stiff)
    assert k800[0] == pytest.approx(14.3, abs=0.05)  # issue 13: 14.3 N·m/rad, 22 mN·m a tick
    assert k800[0] * 2 * math.pi / 4096 == pytest.approx(0.022, abs=0.0005)


def _grip(hand: Hand, joints: list[int], torque: float) -> tuple[np.ndarray, np.ndarray]:
    """30 frames at a fixed pose: gravity plus `torque` on `joints` (a grip)."""
    q = np.tile(np.linspace(0.1, 0.4, hand.n_joints), (30, 1))
    G = np.array([np.asarray(hand.kinematics.gravity(np.eye(4), qk)).ravel() for qk in q])
    u = G.copy()
    u[:, joints] += torque * np.linspace(0.5, 1.0, 30)[:, None]
    return q, u


def test_a_stiff_xm430_grip_of_a_few_ticks_is_warned_about(tmp_path):
    """P 800 on an XM430-W210: a 50 mN·m grip is 2.3 ticks: warned, on the gripping joints
    only (the others hold their own weight: their contact torque is zero); P 100 (the bundled
    D'Claw) makes it 18 ticks: no warning."""
    stiff = _dclaw_with(tmp_path, "position_p_gain: 100", "position_p_gain: 800")
    grip = [1, 2, 4, 5, 7, 8]
    q, u = _grip(stiff, grip, 0.05)
    r = torque_ticks(stiff, u, q)
    assert list(np.flatnonzero(r.loaded)) == grip
    assert r.contact_ticks[grip] == pytest.approx(0.05 / (14.3 * 2 * math.pi / 4096), rel=0.01)
    assert len(r.warnings) == len(grip)
    assert all("fewer than" in w and "P gain 800" in w for w in r.warnings)
    assert "joint joint_f1_1" in r.warnings[0]
    # the goal offset is all of u / k (gravity included), in ticks
    tick = 14.3 * 2 * math.pi / 4096
    assert r.offset_ticks == pytest.approx(np.abs(u).max(axis=0) / tick, rel=0.01)
    soft = Hand.load("dclaw")
    q, u = _grip(soft, grip, 0.05)
    r = torque_ticks(soft, u, q)
    assert not r.warnings and np.all(r.contact_ticks[grip] > MIN_TICKS)
    assert "0 joint(s) below" in r.summary()


def test_without_joint_angles_all_of_u_counts_and_position_mode_is_named(tmp_path):
    hand = _dclaw_with(tmp_path, "operating_mode: 5", "operating_mode: 3")
    _, u = _grip(hand, [1], 0.2)
    r = torque_ticks(hand, u)
    assert np.all(np.isnan(r.offset_ticks))  # no joint in mode 5
    assert any("position mode (3) does not realise" in w for w in r.warnings)
    with pytest.raises(ValueError, match="expected finite torques of shape"):
        torque_ticks(hand, np.full((3, 2), 0.1))


def test_dexbot_plan_says_the_ticks_and_warns_on_a_stiff_hand(tmp_path, capsys):
    """`dexbot plan` prints the tick summary; with P 800 on the D'Claw's XM430s the planned
    grip of the bundled can lift is too few ticks and each loaded joint is warned about."""
    from dexbot.cli import main

    stiff = _dclaw_with(tmp_path, "position_p_gain: 100", "position_p_gain: 800")
    out = tmp_path / "plan.npz"
    code = main(["plan", "dclaw_lift_can", "--hand", str(stiff.folder), "--frames", "3",
                 "--quiet", "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 0 and out.exists()
    assert "planned contact torques as goal offsets (mode 5)" in captured.out
    warned = [line for line in captured.err.splitlines() if "fewer than 5 ticks" in line
              or ("fewer than" in line and "P gain 800" in line)]
    assert warned, captured.err
    assert all(line.startswith("warning: joint ") for line in warned)
    # the dry run of the same plan on the same hand says the same, before anything is sent
    code = main(["play", str(out), "--hand", str(stiff.folder), "--dry-run"])
    dry = capsys.readouterr().out
    assert code == 0
    summary = [ln for ln in captured.out.splitlines() if "goal offsets (mode 5)" in ln]
    assert summary and summary[0].strip() in dry
    assert sum(ln.startswith("warning: joint ") for ln in dry.splitlines()) == len(warned)
