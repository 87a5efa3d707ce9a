"""`dexbot mockbus` as a user runs it: the port path alone on the first line, any Dynamixel
program can connect, Ctrl-C stops it cleanly."""

from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import serial
import yaml
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler, PortHandler

from dexbot.cli.mockbus import task_scene
from dexbot.mockbus.testing import with_timeout_margin

TASK = {
    "name": "cube_on_palm",
    "hand": {"name": "leap_hand", "base_position_m": [0.0, 0.0, 0.12]},
    "grasp": {"joint_angles_rad": {str(j): 0.1 for j in range(16)}},
    "object": {"name": "cube", "shape": "box", "size_m": [0.04, 0.04, 0.04], "mass_kg": 0.05,
               "friction": 0.7, "position_m": [0.05, 0.0, 0.02]},
}


def _start(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "dexbot.cli", "mockbus", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    ready, _, _ = select.select([proc.stdout], [], [], 60)
    if not ready:
        proc.kill()
        pytest.fail("dexbot mockbus printed no port path within 60 s")
    assert proc.stdout is not None
    return proc, proc.stdout.readline().rstrip("\n")


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=120)  # a loaded host: seconds to wind the physics down
    except subprocess.TimeoutExpired:
        proc.kill()  # never leave a mock bus behind the test
        _, err = proc.communicate()
        pytest.fail(f"dexbot mockbus did not end within 120 s of SIGINT; stderr: {err[-2000:]}")
    return proc.returncode, err


def test_cli_serves_the_port_until_interrupted(tmp_path):
    link = tmp_path / "ttyDXL"
    proc, path = _start("--link", str(link), "--status-every", "0.2")
    try:
        assert path == str(link)  # the first line is the path alone
        assert os.path.realpath(path).startswith("/dev/pts/")
        port = PortHandler(path)
        with_timeout_margin(port)
        assert port.openPort() and port.setBaudRate(4_000_000)
        ph = PacketHandler(2.0)
        for sid in (0, 15):
            assert ph.ping(port, sid)[:2] == (1240, COMM_SUCCESS)
        port.closePort()
    finally:
        code, err = _stop(proc)
    assert code == 0, err
    assert "real-time factor" in err
    assert not link.is_symlink()  # cleaned up


def test_cli_baud_option_and_wire_timing(tmp_path):
    proc, path = _start("--baud", "1000000", "--wire-timing")
    try:
        port = PortHandler(path)
        with_timeout_margin(port)
        assert port.openPort() and port.setBaudRate(1_000_000)
        assert PacketHandler(2.0).ping(port, 3)[1] == COMM_SUCCESS
        port.closePort()
    finally:
        code, err = _stop(proc)
    assert code == 0, err


def test_cli_refuses_a_baud_rate_the_servos_lack():
    result = subprocess.run(
        [sys.executable, "-m", "dexbot.cli", "mockbus", "--baud", "12345"],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert "no baud rate 12345 bps" in result.stderr.splitlines()[-1]


def test_task_option_adds_the_object_and_starts_at_the_grasp(tmp_path: Path, leap_hand):
    path = tmp_path / "task.yaml"
    path.write_text(yaml.safe_dump(TASK))
    objects, options, q0 = task_scene(path, leap_hand)
    (cube,) = objects
    assert (cube.name, cube.shape, cube.mass_kg) == ("cube", "box", 0.05)
    np.testing.assert_allclose(cube.size, (0.02, 0.02, 0.02))  # MuJoCo half-sizes
    np.testing.assert_allclose(cube.pos, (0.05, 0.0, 0.14))  # hand-base frame -> world
    assert options["hand_pos"] == (0.0, 0.0, 0.12)
    np.testing.assert_allclose(q0, np.full(16, 0.1))
    proc, _ = _start("--task", str(path))
    code, err = _stop(proc)
    assert code == 0, err


def _collect(stream) -> tuple[list[str], threading.Thread]:
    """Lines of `stream` as they come, gathered by a thread."""
    lines: list[str] = []
    thread = threading.Thread(target=lambda: lines.extend(iter(stream.readline, "")), daemon=True)
    thread.start()
    return lines, thread


def _wait_for(condition, what: str, timeout_s: float = 120.0) -> None:
    """Poll `condition` (a liveness bound only, not a speed requirement)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:.0f} s")
        time.sleep(0.05)


def test_cli_faults_at_a_cycle_and_the_chain_runs_on_after_the_port_closes():
    """`--fault` from the command line: a drop at the 4th instruction, then the port closes
    at the 6th; the process keeps its physics running, the watchdog of the servo the host set
    up expires, and the faults are announced on stderr."""
    proc, path = _start(
        "--fault", "drop cycle=4 ids=2", "--fault", "close cycle=6", "--status-every", "0.2"
    )
    assert proc.stderr is not None
    err, reader = _collect(proc.stderr)
    try:
        port = PortHandler(path)
        with_timeout_margin(port)
        assert port.openPort() and port.setBaudRate(4_000_000)
        ph = PacketHandler(2.0)
        assert ph.write1ByteTxRx(port, 2, 64, 1) == (COMM_SUCCESS, 0)  # 1: Torque Enable
        assert ph.write1ByteTxRx(port, 2, 98, 5) == (COMM_SUCCESS, 0)  # 2: Bus Watchdog
        assert ph.ping(port, 2)[1] == COMM_SUCCESS  # 3
        assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT  # 4: dropped
        assert ph.ping(port, 2)[1] == COMM_SUCCESS  # 5
        with pytest.raises(serial.SerialException):
            ph.ping(port, 2)  # 6: the port closes under it

        def after_close() -> list[str]:
            text = "".join(err)
            return text.split("port closed", 1)[1].splitlines() if "port closed" in text else []

        def expired_and_ran_on() -> bool:
            sims = [float(m.group(1)) for line in after_close()
                    if (m := re.search(r"sim\s+([0-9.]+) s.*watchdog expired 1", line))]
            return len(sims) >= 2 and sims[-1] > sims[0]

        _wait_for(expired_and_ran_on, "status lines after the close with the watchdog expired")
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=120)
        reader.join(timeout=10)
    text = "".join(err)
    assert code == 0, text
    assert "fault armed at" in text and "drop cycle=4 ids=2" in text and "close cycle=6" in text


def test_cli_refuses_a_malformed_fault():
    result = subprocess.run(
        [sys.executable, "-m", "dexbot.cli", "mockbus", "--fault", "drop at=soon"],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == (
        "dexbot: error: fault 'drop at=soon': at: expected a number >= 0, found 'soon'"
    )
