"""SIGINT, SIGTERM and SIGHUP: each means "stop, safely", and none is ever lost or doubled.

Two modes, one handler:
- raising (`handling_signals()`, installed by the `dexbot` command at start-up, before any
  subcommand module is imported): the first signal raises `Interrupted` wherever the program is
  (loading modules, reading files, starting the mock bus), which is safe because nothing has
  been sent to a servo yet; later signals are only recorded (the program is already stopping).
- deferred (`deferred()`, entered by playback from the moment it may open a port): signals are
  recorded, never raised, so no packet is cut in half and the safe end runs to completion;
  playback polls `pending()` at its safe points (between packets during set-up, between cycles).
  When the outermost deferred block ends and the process is in raising mode, a signal nobody
  took (`Deferral.consume()`) is raised there as `Interrupted`.
A raised `Interrupted` can land where Python swallows exceptions (a weakref callback of the
import machinery, a `__del__`: "Exception ignored in ..."). `handling_signals()` hooks
`sys.unraisablehook` to see that: the signal then stays pending and is raised again at the next
checkpoint (`checkpoint()`, called at each traced phase, on entering the outermost deferred
block, and by the `dexbot` command when its subcommand returns), so it is never lost.
Outside `handling_signals()` (a library caller), `deferred()` installs its own recording
handlers for the block and restores the previous ones after; the caller learns of a signal from
the playback result.

The exit status of a run stopped by a signal is 128 + its number: 130 (SIGINT), 143 (SIGTERM),
129 (SIGHUP). Python's default SIGTERM and SIGHUP actions kill the process without running any
`finally` block, which is why all three are handled here.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from types import FrameType

SIGNALS: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def signal_name(signum: int) -> str:
    """ "SIGINT", "SIGTERM", ... (with "(Ctrl-C)" for SIGINT)."""
    try:
        name = signal.Signals(signum).name
    except ValueError:
        name = f"signal {signum}"
    return f"{name} (Ctrl-C)" if signum == signal.SIGINT else name


def exit_status(signum: int) -> int:
    """The exit status of a run stopped by `signum`: 128 + its number."""
    return 128 + int(signum)


class Interrupted(KeyboardInterrupt):
    """A signal stopped the program (a KeyboardInterrupt, so cleanup that catches Ctrl-C runs).

    `context` says what state things were left in (set by whoever knows)."""

    def __init__(self, signum: int, context: str = ""):
        super().__init__(signal_name(signum))
        self.signum = int(signum)
        self.context = context

    @property
    def exit_status(self) -> int:
        return exit_status(self.signum)

    def describe(self) -> str:
        """One line: which signal, and the state it left."""
        text = f"interrupted by {signal_name(self.signum)}"
        return f"{text}; {self.context}" if self.context else text


class _State:
    def __init__(self) -> None:
        self.raising = False  # handling_signals() is active
        self.raised = False  # the one Interrupted of raising mode has been raised
        self.depth = 0  # nesting of deferred() blocks
        self.received: list[int] = []  # signals of the current outermost deferred block
        self.swallowed: int | None = None  # a raised Interrupted Python swallowed (raise again)


_state = _State()


def _handler(signum: int, frame: FrameType | None) -> None:
    _state.received.append(signum)
    if _state.depth == 0 and _state.raising and not _state.raised:
        _state.raised = True
        raise Interrupted(signum)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def handling_signals() -> Iterator[None]:
    """Raising mode for the block (see the module docstring); the previous handlers after."""
    if not _in_main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in SIGNALS}
    was_raising, was_raised = _state.raising, _state.raised
    _state.raising, _state.raised, _state.swallowed = True, False, None
    _state.received = []
    previous_hook = sys.unraisablehook

    def hook(unraisable: sys.UnraisableHookArgs) -> None:
        if isinstance(unraisable.exc_value, Interrupted) and _state.raising:
            _state.swallowed = unraisable.exc_value.signum  # raised again at the next checkpoint
            return
        previous_hook(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:  # raising mode off first: a signal arriving from here on is recorded, not raised
        _state.raising, _state.raised = was_raising, was_raised
        sys.unraisablehook = previous_hook
        _state.swallowed = None
        for s, handler in previous.items():
            signal.signal(s, handler)


def checkpoint() -> None:
    """Raise `Interrupted` for a signal whose first raise Python swallowed (raising mode, outside
    any deferred block); otherwise nothing."""
    signum = _state.swallowed
    if signum is not None and _state.raising and _state.depth == 0:
        _state.swallowed = None
        raise Interrupted(signum)


def swallowed() -> int | None:
    """The signal whose raise Python swallowed and no checkpoint has raised yet (None if none);
    taken: it is not raised again. For an exit path that ends the program on an error of its
    own before the next checkpoint, so that it still reports the signal."""
    signum, _state.swallowed = _state.swallowed, None
    return signum


class Deferral:
    """The handle of one `deferred()` block."""

    def __init__(self) -> None:
        self.consumed = False
        self.context = ""  # what state a signal raised at the block's end leaves things in

    def consume(self) -> int | None:
        """Take responsibility for the signal received (if any): it will not be raised when
        the block ends. Returns its number."""
        self.consumed = True
        return pending()


@contextmanager
def deferred() -> Iterator[Deferral]:
    """Record signals instead of raising them for the block (see the module docstring)."""
    checkpoint()  # a swallowed signal stops here, before the block (and any port) begins
    installed: dict[int, object] | None = None
    if _in_main_thread() and not _state.raising and _state.depth == 0:
        installed = {s: signal.signal(s, _handler) for s in SIGNALS}
    outer = _state.depth == 0
    if outer:
        _state.received = []
    _state.depth += 1
    handle = Deferral()
    try:
        yield handle
    except BaseException:
        _state.depth -= 1
        _restore(installed)
        raise
    _state.depth -= 1
    _restore(installed)
    if outer and _state.raising and _state.received and not handle.consumed and not _state.raised:
        _state.raised = True
        raise Interrupted(_state.received[0], handle.context)


def _restore(installed: dict[int, object] | None) -> None:
    if installed is not None:
        for s, handler in installed.items():
            signal.signal(s, handler)  # type: ignore[arg-type]


def pending() -> int | None:
    """The first signal received in the current deferred block (None if none)."""
    return _state.received[0] if _state.received else None


def received() -> list[int]:
    """Every signal received in the current deferred block, in order."""
    return list(_state.received)


TRACE_ENV = "DEXBOT_TRACE_PHASES"
"""Set (to anything but "" or "0") to have `dexbot` print `dexbot: phase NAME` on stderr as it
enters each phase (import, load, connect, configure, torque_on, probe, ramp_in, play, ramp_out,
hold, torque_off): for scripts and tests that act at a given phase (deliver a signal, say)."""


def trace_phase(name: str) -> None:
    """Print `dexbot: phase NAME` on stderr if TRACE_ENV is set (see there)."""
    if os.environ.get(TRACE_ENV, "") not in ("", "0"):
        with suppress(OSError, ValueError):
            print(f"dexbot: phase {name}", file=sys.stderr, flush=True)
    checkpoint()
