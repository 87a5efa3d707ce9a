"""`dexbot bridge` as a user runs it: real processes over a `dexbot mockbus` pty (read back with
dynamixel-sdk afterwards), the demo client, signals, a vanished port, refused endpoints.

Every wait is for an event (a phase line, a number of cycles in the log, a process's end), with
a generous timeout as a safety net only."""

from __future__ import annotations

import signal
import socket

import numpy as np
import pytest
from driver_processes import DexbotProcess, MockBusProcess

from dexbot.driver.log import PHASE_INDEX, read_log, summarise

pytestmark = pytest.mark.e2e

IDS = list(range(16))
TORQUE_ENABLE = 64
MOCK_SETTINGS = ("--packet-timeout-ms", "1000", "--watchdog-ms", "1000")
"""For a mock bus on a busy machine (see tests/test_driver_signals.py)."""


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def bridge_args(port: str, log, listen: str, publish: str, *extra: str) -> list[str]:
    return [
        "bridge", "--port", port, "--rate", "100", "--log", str(log), "--listen", listen,
        "--publish", publish, "--tracking-limit", "3", "--hold-s", "0.2", *MOCK_SETTINGS, *extra,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def pty_mock():
    mock = MockBusProcess()
    yield mock
    mock.stop()


def test_the_demo_client_moves_a_finger_and_the_bridge_ends_safely(pty_mock, tmp_path):
    listen, publish = free_endpoint(), free_endpoint()
    log = tmp_path / "demo.playlog"
    bridge = DexbotProcess(*bridge_args(pty_mock.port, log, listen, publish))
    try:
        client = DexbotProcess(
            "bridge", "--demo-client", "--listen", listen, "--publish", publish,
            "--duration", "2", "--amplitude", "0.2",
        )  # fmt: skip
        assert client.finish() == 0, client.out + client.err
        assert bridge.finish() == 0, bridge.err
    finally:
        bridge.kill()
    assert any(line.startswith(" ") and "tracking" in line for line in client.out), client.out
    assert "bridge: completed: the client went away" in client.out[-1]
    assert bridge.out[-1].startswith("completed: the client went away") and bridge.out[-1].endswith(
        "; torque off"
    )
    assert pty_mock.register(IDS, TORQUE_ENABLE) == [0] * 16
    text = summarise(read_log(log))
    assert "end: completed: the client went away" in text and "(exit status 0)" in text
    cycles = read_log(log).cycles
    moved = cycles[cycles["phase"] == PHASE_INDEX["play"]]["q_cmd_rad"][:, 1]
    assert np.ptp(moved[np.isfinite(moved)]) > 0.1  # the finger followed the sine


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_ends_the_bridge_safely(pty_mock, tmp_path, signum):
    log = tmp_path / "signal.playlog"
    proc = DexbotProcess(
        *bridge_args(pty_mock.port, log, free_endpoint(), free_endpoint()), log=log
    )
    try:
        assert proc.wait_phase("play") and proc.wait_cycles("play", 20)
        proc.proc.send_signal(signum)
        rc = proc.finish()
    finally:
        proc.kill()
    assert rc == 128 + signum, proc.err
    assert proc.err[-1].startswith("dexbot: interrupted") and proc.err[-1].endswith("torque off")
    assert not any("Traceback" in line for line in proc.err), proc.err
    end = read_log(log).end
    assert end is not None and end["exit_status"] == 128 + signum and end["torque_off"]
    assert pty_mock.register(IDS, TORQUE_ENABLE) == [0] * 16


def test_a_vanished_port_ends_with_one_line_and_a_complete_log(tmp_path):
    mock = MockBusProcess()
    log = tmp_path / "vanished.playlog"
    proc = DexbotProcess(*bridge_args(mock.port, log, free_endpoint(), free_endpoint()), log=log)
    try:
        assert proc.wait_phase("play") and proc.wait_cycles("play", 20)
        mock.stop()
        rc = proc.finish()
    finally:
        proc.kill()
        mock.stop()
    assert rc == 2, proc.err
    assert proc.err[-1].startswith("dexbot: error: fault:"), proc.err
    assert not any("Traceback" in line for line in proc.err), proc.err
    parsed = read_log(log)
    assert parsed.end is not None and parsed.end["exit_status"] == 2


@pytest.mark.parametrize(
    "flag, endpoint, expected",
    [
        ("--listen", "tcp://0.0.0.0:5555", "reachable from other machines"),
        ("--publish", "tcp://*:5556", "reachable from other machines"),
    ],
)
def test_an_endpoint_other_machines_reach_is_refused_before_any_port(
    tmp_path, flag, endpoint, expected
):
    log = tmp_path / "never.playlog"
    args = ["bridge", "--port", "/dev/nonexistent", "--log", str(log), flag, endpoint]
    proc = DexbotProcess(*args)
    assert proc.finish() == 2
    assert proc.err[-1].startswith("dexbot: error:") and expected in proc.err[-1], proc.err
    assert not log.exists()


def test_a_dry_run_serves_a_client_without_any_port(tmp_path):
    listen, publish = free_endpoint(), free_endpoint()
    log = tmp_path / "dry.playlog"
    bridge = DexbotProcess(
        "bridge", "--dry-run", "--rate", "100", "--log", str(log), "--listen", listen,
        "--publish", publish,
    )  # fmt: skip
    try:
        client = DexbotProcess(
            "bridge", "--demo-client", "--listen", listen, "--publish", publish,
            "--duration", "1",
        )  # fmt: skip
        assert client.finish() == 0, client.out + client.err
        assert bridge.finish() == 0, bridge.err
    finally:
        bridge.kill()
    assert "fake" in summarise(read_log(log))
