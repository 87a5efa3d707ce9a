"""The mock bus of several hands (`dexbot.mockbus.scene.MockScene`, `dexbot mockbus --task` of a
task of `hands:`): one pty per hand over one physics scene, talked to with the real
dynamixel-sdk: each pty is its own hand's chain (its goals move its own joints and no other
hand's), all in one time; and the command line's one `role=PORT` line per hand."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_SUCCESS

from dexbot.mockbus.scene import MockScene
from dexbot.mockbus.testing import fast_thread_switching, sdk_port
from dexbot.robot import Hand
from dexbot.task.loader import load_task
from dexbot.validation.multi import MultiPhysics

TASK = Path(__file__).parent / "data" / "two_hands_still.yaml"
XC330_M288 = 1240
TORQUE_ENABLE, GOAL_POSITION, PRESENT_POSITION, OPERATING_MODE = 64, 116, 132, 11


@pytest.fixture(scope="module")
def scene_parts(leap_hand):
    task = load_task(TASK)
    hands = {"right": leap_hand, "left": Hand.load("leap_hand_left")}
    physics = MultiPhysics.for_task(task, hands)
    return physics.scene().compile(), hands, physics.initial_q


@pytest.fixture
def mock(scene_parts):
    model, hands, q0 = scene_parts
    scene = MockScene(model, {role: (hand, q0[role]) for role, hand in hands.items()})
    with fast_thread_switching(), scene:
        yield scene
    scene.check()


def test_each_pty_is_its_own_hands_chain_in_one_scene(mock):
    """A goal written on the right hand's pty moves the right hand's joint in the shared scene;
    the left hand (torque off, its own pty) does not follow it; one simulated time."""
    right, left = mock.chains["right"], mock.chains["left"]
    assert right.sim.scene is left.sim.scene is mock.sim
    ticks = {}
    for role in ("right", "left"):
        with sdk_port(mock.chains[role]) as (port, ph):
            model, result, _ = ph.ping(port, 5)
            assert (model, result) == (XC330_M288, COMM_SUCCESS)
            ticks[role] = ph.read4ByteTxRx(port, 5, PRESENT_POSITION)[0]
    goal = ticks["right"] + 300  # ~0.46 rad
    with sdk_port(right) as (port, ph):
        assert ph.write1ByteTxRx(port, 5, OPERATING_MODE, 3)[0] == COMM_SUCCESS  # position
        assert ph.write1ByteTxRx(port, 5, TORQUE_ENABLE, 1)[0] == COMM_SUCCESS
        assert ph.write4ByteTxRx(port, 5, GOAL_POSITION, goal)[0] == COMM_SUCCESS
    mock.advance(1.0)
    with sdk_port(right) as (port, ph):
        moved = ph.read4ByteTxRx(port, 5, PRESENT_POSITION)[0]
    with sdk_port(left) as (port, ph):
        other = ph.read4ByteTxRx(port, 5, PRESENT_POSITION)[0]
        assert ph.read1ByteTxRx(port, 5, TORQUE_ENABLE)[0] == 0
    assert abs(moved - goal) < 20, (moved, goal)
    assert other - ticks["left"] < 50  # the left hand's joint 5 did not follow (it may sag)
    j = 5  # the same in the scene's own state, per role
    qr, ql = right.joint_positions()[j], left.joint_positions()[j]
    assert abs(qr - ql) > 0.3 and mock.time == pytest.approx(right.time) == left.time


def test_the_command_line_serves_one_labelled_pty_per_hand():
    proc = subprocess.Popen(
        [sys.executable, "-m", "dexbot.cli", "mockbus", "--task", str(TASK), "--duration",
         "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline().strip() for _ in range(2)]
        roles = [line.partition("=")[0] for line in lines]
        assert roles == ["right", "left"], (lines, proc.stderr.read() if proc.poll() else "")
        ports = [line.partition("=")[2] for line in lines]
        assert all(Path(p).exists() for p in ports) and ports[0] != ports[1]
        from dynamixel_sdk import PacketHandler, PortHandler

        for p in ports:
            port, ph = PortHandler(p), PacketHandler(2.0)
            assert port.openPort() and port.setBaudRate(4_000_000)
            try:
                for _ in range(20):  # a loaded machine may lose a reply: ask again
                    model, result, _ = ph.ping(port, 15)
                    if result == COMM_SUCCESS:
                        break
                assert model == XC330_M288
            finally:
                port.closePort()
    finally:
        proc.terminate()
        proc.wait(timeout=60)


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--fault", "close at=1"], "--fault ROLE: SPEC"),
        (["--fault", "middle: close at=1"], "ROLE one of right, left"),
        (["--hand", "leap_hand"], "--hand ROLE=HAND"),
        (["--link", "/tmp/x"], "one pty per hand"),
    ],
)
def test_bad_options_for_several_hands_are_one_line(extra, match):
    proc = subprocess.run(
        [sys.executable, "-m", "dexbot.cli", "mockbus", "--task", str(TASK), *extra],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 2 and match in proc.stderr.strip().splitlines()[-1], proc.stderr
    assert not proc.stdout
    assert "Traceback" not in proc.stderr
