"""Real `dexbot` processes for the driver's tests: start one, act when it reaches a phase
(its `dexbot: phase NAME` lines, DEXBOT_TRACE_PHASES) or a number of cycles of a phase (its
log), and read the mock bus's registers with dynamixel-sdk afterwards. Nothing here waits on
a fixed sleep: every wait is for an event, with a generous timeout as a safety net only."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dexbot.driver.interrupts import TRACE_ENV
from dexbot.driver.log import PHASE_INDEX, read_log
from dexbot.errors import ConfigError

WAIT_S = 300.0
"""Safety-net timeout of every wait [s] (a loaded machine is slow, never this slow)."""


class DexbotProcess:
    """`python -m dexbot.cli ARGS` with its stdout and stderr collected line by line."""

    def __init__(self, *args: str, log: Path | None = None, cwd: Path | None = None):
        env = {**os.environ, TRACE_ENV: "1", "PYTHONUNBUFFERED": "1"}
        self.log = log
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dexbot.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=cwd,
        )
        self.out: list[str] = []
        self.err: list[str] = []
        self._changed = threading.Condition()
        self._readers = [
            threading.Thread(target=self._read, args=(self.proc.stdout, self.out), daemon=True),
            threading.Thread(target=self._read, args=(self.proc.stderr, self.err), daemon=True),
        ]
        for r in self._readers:
            r.start()

    def _read(self, stream, into: list[str]) -> None:
        for line in stream:
            with self._changed:
                into.append(line.rstrip("\n"))
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    @property
    def phases(self) -> list[str]:
        return [x.split()[-1] for x in self.err if x.startswith("dexbot: phase ")]

    def wait_phase(self, name: str, timeout_s: float = WAIT_S) -> bool:
        """Until the process says it entered phase `name`; False if it ended first."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while name not in self.phases:
                if self.proc.poll() is not None and not any(r.is_alive() for r in self._readers):
                    return False
                if time.monotonic() > deadline:
                    raise AssertionError(f"no phase {name!r} within {timeout_s} s: {self.err}")
                self._changed.wait(0.05)
        return True

    def wait_cycles(self, phase: str, k: int, timeout_s: float = WAIT_S) -> bool:
        """Until its log holds `k` cycles of `phase`; False if it ended first."""
        assert self.log is not None
        deadline = time.monotonic() + timeout_s
        while self.proc.poll() is None:
            if self.log.exists():
                try:
                    cycles = read_log(self.log).cycles
                except ConfigError:  # the header may be half written
                    cycles = None
                in_phase = (
                    0 if cycles is None else np.count_nonzero(cycles["phase"] == PHASE_INDEX[phase])
                )
                if in_phase >= k:
                    return True
            if time.monotonic() > deadline:
                raise AssertionError(f"no {k} cycles of {phase} within {timeout_s} s: {self.err}")
            time.sleep(0.01)
        return False

    def finish(self, timeout_s: float = WAIT_S) -> int:
        rc = self.proc.wait(timeout=timeout_s)
        for r in self._readers:
            r.join(timeout=10)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=30)


class MockBusProcess:
    """`dexbot mockbus` in a process of its own (a pty any program can open), stopped on exit."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dexbot.cli", "mockbus", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        line = self.proc.stdout.readline().strip() if self.proc.stdout else ""
        if not line or not os.path.exists(line):
            self.stop()
            raise AssertionError(f"dexbot mockbus did not start: {line!r}")
        self.port = line

    def register(self, ids: list[int], address: int, size: int = 1) -> list[int]:
        """One register of each servo, read with dynamixel-sdk on the pty (after the driver)."""
        from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

        port, ph = PortHandler(self.port), PacketHandler(2.0)
        assert port.openPort() and port.setBaudRate(4_000_000)
        read = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[size]
        try:
            values = []
            for sid in ids:
                for _ in range(20):  # a busy machine may lose a status: ask again
                    value, result, _ = read(port, sid, address)
                    if result == COMM_SUCCESS:
                        break
                else:
                    raise AssertionError(f"servo ID {sid} did not answer a read of {address}")
                values.append(int(value))
            return values
        finally:
            port.closePort()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=30)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


class SceneMockProcess(MockBusProcess):
    """`dexbot mockbus --task T` of a task of several hands: one pty per hand over one scene,
    `ports[role]`; `register` reads on the pty of `role` (default: the first)."""

    def __init__(self, task: Path, roles: tuple[str, ...], *args: str):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dexbot.cli", "mockbus", "--task", str(task), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        assert self.proc.stdout is not None
        lines = [self.proc.stdout.readline().strip() for _ in roles]
        self.ports = dict(line.partition("=")[::2] for line in lines)
        if list(self.ports) != list(roles) or not all(map(os.path.exists, self.ports.values())):
            self.stop()
            raise AssertionError(f"dexbot mockbus --task did not start: {lines!r}")
        self.port = self.ports[roles[0]]

    def register_of(self, role: str, ids: list[int], address: int, size: int = 1) -> list[int]:
        self.port = self.ports[role]
        return self.register(ids, address, size)
