"""`Bridge`: the bridge inside a Python program, with the guarantees of `dexbot bridge`.

    from dexbot.bridge import Bridge

    with Bridge.open(sim=True) as bridge:            # or port="/dev/ttyUSB0", dry_run=True
        state = bridge.wait_ready()                  # streaming: joint names, the pose
        bridge.send({"1": 0.6})                      # newest wins; seq and send time added
        state = bridge.state()                       # the newest State
    bridge.result.status_line()                      # leaving the block: the safe end

It is the same run as the command (`dexbot.bridge.session.run_bridge`: the hand's limits, the
driver's cycle with the live source, every check and every exit), fed by `send` through an
in-process mailbox instead of a socket; each target is decoded as strictly as a message. The
cycle runs in a thread of its own (the caller's thread would stall it); from `open` until
`stop` the signals SIGINT, SIGTERM and SIGHUP are recorded instead of raised (`dexbot.driver.
interrupts.deferred`), so the cycle takes them at its next safe point and ends safely, and
`send` then raises `BridgeClosedError` so that the caller's loop ends too. Leaving the block
(or `stop()`) is the client going away: the end action, torque off; an exception in the block
does the same before it propagates.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

from dexbot.bridge.inprocess import LatestState, Mailbox
from dexbot.bridge.messages import End, JointValues, State, Target
from dexbot.bridge.session import BridgeRequest, run_bridge
from dexbot.driver.interrupts import deferred
from dexbot.driver.playback import PlaybackResult
from dexbot.errors import DexbotError


class BridgeClosedError(DexbotError, RuntimeError):
    """The bridge has ended (or was never started): it takes no more targets."""


class Bridge:
    """The bridge in-process (see the module docstring). `request` (or its fields as keyword
    arguments: `BridgeRequest`) says where and how; `echo` receives the notes as they come."""

    def __init__(
        self,
        request: BridgeRequest | None = None,
        echo: Callable[[str], None] | None = None,
        **fields: Any,
    ):
        self.request = request if request is not None else BridgeRequest(**fields)
        self.echo = echo
        self._mailbox = Mailbox()
        self._states = LatestState()
        self._seq = 0
        self._thread: threading.Thread | None = None
        self._signals = contextlib.ExitStack()
        self.result: PlaybackResult | None = None
        self.error: BaseException | None = None

    @classmethod
    def open(
        cls,
        request: BridgeRequest | None = None,
        echo: Callable[[str], None] | None = None,
        **fields: Any,
    ) -> Bridge:
        """A started bridge (`start`)."""
        return cls(request, echo, **fields).start()

    def start(self) -> Bridge:
        """Start the run in its thread; returns self."""
        if self._thread is not None:
            return self
        self._signals.enter_context(deferred())
        self._thread = threading.Thread(target=self._run, name="dexbot-bridge")
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self.result = run_bridge(
                self.request, echo=self.echo, inbox=self._mailbox, outbox=self._states
            )
        except BaseException as exc:  # handed to the caller by stop()
            self.error = exc
        finally:
            self._mailbox.close()
            self._states.close()

    @property
    def running(self) -> bool:
        """True while the bridge takes targets."""
        return (
            self._thread is not None
            and self._thread.is_alive()
            and not self._mailbox.closed
            and not self._mailbox.client_gone
        )

    def send(
        self,
        q_rad: JointValues,
        tau_Nm: JointValues | None = None,
        qd_rad_s: JointValues | None = None,
    ) -> int:
        """Hand over one target (SI; joint name → value mappings or lists in servo order), the
        newest replacing any the cycle has not taken yet; its sequence number. Never waits.
        BridgeClosedError once the bridge has ended."""
        if not self.running:
            raise BridgeClosedError(f"the bridge takes no more targets ({self._why()})")
        seq = self._seq
        self._seq += 1
        self._mailbox.put(Target(q_rad, seq, time.time(), tau_Nm, qd_rad_s).to_json())
        return seq

    def _why(self) -> str:
        if self._thread is None:
            return "not started: call start() or use Bridge.open"
        if self.result is not None:
            return self.result.status_line()
        if self.error is not None:
            return f"{type(self.error).__name__}: {self.error}"
        return "stopping"

    def state(self) -> State | End | None:
        """The newest state published (`End` once the bridge has ended; None before any)."""
        return self._states.latest()

    def wait_state(self, timeout_s: float = 10.0) -> State | End | None:
        """The next state published after this call (None: none within `timeout_s` [s])."""
        return self._states.wait(self._states.count, timeout_s)

    def wait_ready(self, timeout_s: float = 60.0) -> State:
        """The first state of the play phase (from then on targets are taken; before, the
        bridge connects and probes its rate). BridgeClosedError if it ended first or none came
        within `timeout_s` [s]."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self._states.latest()
            if isinstance(msg, State) and msg.phase == "play":
                return msg
            if isinstance(msg, End) or not (self._thread and self._thread.is_alive()):
                break
            self._states.wait(self._states.count, min(left, 0.5))
        raise BridgeClosedError(f"the bridge is not streaming ({self._why()})")

    def stop(self, timeout_s: float | None = None) -> PlaybackResult:
        """The client goes away: the end action, torque off; the result (raises what the run
        raised, if it failed before it could end)."""
        self._mailbox.hang_up()
        try:
            if self._thread is not None:
                self._thread.join(timeout_s)
                if self._thread.is_alive():
                    raise BridgeClosedError(
                        f"the bridge did not end within {timeout_s} s; it is still running"
                    )
        finally:
            self._signals.close()
        if self.error is not None:
            raise self.error
        if self.result is None:
            raise BridgeClosedError(f"the bridge has no result ({self._why()})")
        return self.result

    def __enter__(self) -> Bridge:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
