"""One program per serial port: a lock file naming the holder's PID, and the OS's exclusive open.

Two programs on one servo chain interleave their packets (one reads the other's replies as
model numbers), so a second `dexbot play` on a port must be refused at once, before it sends a
byte or touches the port's settings. `PortLock` takes, without waiting:
1. an `flock` on a lock file (`<tmp>/dexbot-port-locks/<device>.lock`, named by the device's
   real path) that holds the holder's PID and command line; the kernel drops the lock when the
   process dies, however it dies, so a stale file never blocks anyone;
2. then the port is opened with pyserial's `exclusive=True` (an `flock` on the device itself,
   taken before pyserial changes any setting), which also keeps out other programs that lock
   their ports that way.
Either failing is `PortBusyError`: "port busy: ... held by PID N (...)". The PID comes from the
lock file, else from /proc/locks (the kernel's table of locks: the holder of the device's
flock, whoever it is).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import sys
import tempfile
from pathlib import Path

from dexbot.errors import PortError


class PortBusyError(PortError):
    """Another process holds the serial port."""


def lock_dir() -> Path:
    """Where the lock files are (shared by every user of the machine)."""
    return Path(tempfile.gettempdir()) / "dexbot-port-locks"


def lock_path(port: str) -> Path:
    """The lock file of a port (by the device's real path: a symlink locks its target)."""
    real = os.path.realpath(port)
    name = re.sub(r"[^A-Za-z0-9._-]", "_", real.strip("/")) or "port"
    return lock_dir() / f"{name}.lock"


def _holder_from_proc_locks(port: str) -> int | None:
    """The PID holding an flock on the device `port`, from /proc/locks (Linux), or None."""
    try:
        st = os.stat(port)
        text = Path("/proc/locks").read_text()
    except OSError:
        return None
    major, minor = os.major(st.st_dev), os.minor(st.st_dev)
    wanted = f"{major:02x}:{minor:02x}:{st.st_ino}"
    for line in text.splitlines():
        parts = line.split()
        # "1: FLOCK  ADVISORY  WRITE 1234 00:1a:5 0 EOF" (blocked waiters have "->")
        if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
            continue
        if parts[5].lower() == wanted or parts[5].lower().endswith(f":{st.st_ino}"):
            try:
                return int(parts[4])
            except ValueError:
                return None
    return None


def _describe_pid(pid: int) -> str:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except OSError:
        return f"PID {pid}"
    return f"PID {pid} ({cmd[:120]})" if cmd else f"PID {pid}"


class PortLock:
    """The lock file of one port, held while the port is in use (see the module docstring)."""

    def __init__(self, port: str):
        self.port = port
        self.path = lock_path(port)
        self._fd: int | None = None
        self.unavailable = ""

    def acquire(self) -> None:
        """Take the lock or raise PortBusyError naming the holder (never waits). Where no lock
        file can be made (a read-only temporary folder), `unavailable` says why and the port
        relies on its exclusive open alone."""
        self.unavailable = ""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with contextlib.suppress(OSError):
                os.chmod(self.path.parent, 0o1777)  # every user's dexbot locks here
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            except PermissionError:
                fd = os.open(self.path, os.O_RDONLY)
        except OSError as exc:
            self.unavailable = f"no lock file ({exc}); the exclusive open alone guards the port"
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = self._pid_in_file(fd) or _holder_from_proc_locks(str(self.path))
            os.close(fd)
            raise PortBusyError(
                f"port busy: {self.port} is held by "
                + (_describe_pid(holder) if holder else "another process")
                + f" (lock file {self.path}); stop it first"
            ) from None
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            command = " ".join(sys.argv)[:200]
            os.pwrite(fd, f"{os.getpid()}\n{command}\n".encode(), 0)
        self._fd = fd

    @staticmethod
    def _pid_in_file(fd: int) -> int | None:
        try:
            text = os.pread(fd, 256, 0).decode(errors="replace")
            return int(text.split()[0])
        except (OSError, ValueError, IndexError):
            return None

    def release(self) -> None:
        """Drop the lock (the file stays: removing it could race with the next holder)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __del__(self) -> None:
        self.release()


def busy_error(port: str, exc: BaseException) -> PortBusyError:
    """The PortBusyError for an exclusive open of `port` that failed (the device's flock)."""
    holder = _holder_from_proc_locks(port)
    return PortBusyError(
        f"port busy: {port} is held by "
        + (_describe_pid(holder) if holder else "another process")
        + f" (its exclusive lock: {exc}); stop it first"
    )
