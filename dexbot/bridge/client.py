"""A client of `dexbot bridge` (a teleoperation retargeter, a policy server, a test script).

    from dexbot.bridge.client import BridgeClient

    with BridgeClient("tcp://127.0.0.1:5555", "tcp://127.0.0.1:5556") as client:
        state = client.wait_state(timeout_s=30)          # the first state: joint names, pose
        client.send({"1": 0.6})                          # joint name → rad; seq and send time
        state = client.latest_state()                    # newest State (or End), None if none

Targets go out on a PUSH socket that keeps only the newest unsent one (a client that sends
faster than the network carries never queues stale targets); states come in on a SUB socket.
Closing the client (or the process ending) disconnects it: the bridge then takes its safe end.
Any language can do the same with its ZeroMQ binding and the JSON of `dexbot.bridge.messages`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Mapping, Sequence
from types import TracebackType
from typing import Any

import zmq

from dexbot.bridge.messages import End, JointValues, State, Target, decode_published
from dexbot.errors import DexbotError

DEFAULT_LISTEN = "tcp://127.0.0.1:5555"
DEFAULT_PUBLISH = "tcp://127.0.0.1:5556"


class BridgeUnreachableError(DexbotError, ConnectionError):
    """No state came from the bridge in time, or it had ended."""


class BridgeClient:
    """Sends targets to a bridge's `listen` endpoint and reads the states it publishes."""

    def __init__(
        self,
        listen: str = DEFAULT_LISTEN,
        publish: str = DEFAULT_PUBLISH,
        context: zmq.Context[Any] | None = None,
    ):
        ctx = context if context is not None else zmq.Context.instance()
        self._push = ctx.socket(zmq.PUSH)
        self._push.setsockopt(zmq.CONFLATE, 1)
        self._push.setsockopt(zmq.LINGER, 200)
        self._push.connect(listen)
        self._sub = ctx.socket(zmq.SUB)
        self._sub.setsockopt(zmq.LINGER, 0)
        self._sub.setsockopt(zmq.SUBSCRIBE, b"")
        self._sub.connect(publish)
        self.listen, self.publish = listen, publish
        self.seq = 0
        self.end: End | None = None

    def send(
        self,
        q_rad: JointValues,
        tau_Nm: JointValues | None = None,
        qd_rad_s: JointValues | None = None,
        seq: int | None = None,
    ) -> int:
        """Send one target (joint name → value mappings or lists in servo order; SI units);
        its sequence number (the next one unless given). Never waits."""
        if seq is None:
            seq = self.seq
        self.seq = seq + 1
        self.send_raw(Target(q_rad, seq, time.time(), tau_Nm, qd_rad_s).encode())
        return seq

    def send_raw(self, data: bytes) -> None:
        """Send bytes as one message (a hand-made or deliberately broken target)."""
        with contextlib.suppress(zmq.Again):  # not connected yet: dropped, as a stale one
            self._push.send(data, zmq.NOBLOCK)

    def _recv(self, timeout_s: float | None) -> State | End | None:
        ms = None if timeout_s is None else max(0, int(timeout_s * 1e3))
        if not self._sub.poll(ms, zmq.POLLIN):
            return None
        msg = decode_published(self._sub.recv())
        if isinstance(msg, End):
            self.end = msg
        return msg

    def latest_state(self) -> State | End | None:
        """The newest message published since the last call (None: none); never waits."""
        newest = None
        while (msg := self._recv(0.0)) is not None:
            newest = msg
        return newest

    def wait_state(self, timeout_s: float = 10.0) -> State | End | None:
        """The next message published, waiting up to `timeout_s` [s] (None: none came)."""
        return self._recv(timeout_s)

    def wait_ready(self, timeout_s: float = 60.0) -> State:
        """The first state of the bridge's play phase: from then on it takes targets (before,
        it connects and probes its rate). BridgeUnreachableError if none came in `timeout_s`
        [s] or the bridge had ended."""
        msg = self.wait_until(lambda m: isinstance(m, State) and m.phase == "play", timeout_s)
        if isinstance(msg, State):
            return msg
        if isinstance(msg, End):
            raise BridgeUnreachableError(f"the bridge has ended: {msg.message}")
        raise BridgeUnreachableError(
            f"no state from a bridge on {self.publish} within {timeout_s:g} s; is it running "
            f"(dexbot bridge --sim --publish {self.publish})?"
        )

    def wait_until(self, predicate: Any, timeout_s: float = 10.0) -> State | End | None:
        """Read messages until `predicate(message)` is true or an `End` arrives; that message
        (None: `timeout_s` [s] passed)."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self._recv(left)
            if msg is not None and (isinstance(msg, End) or predicate(msg)):
                return msg
        return None

    def stop_sending(self) -> None:
        """Close the target socket (the bridge sees this client go and takes its safe end);
        states can still be read."""
        if not self._push.closed:
            self._push.close()

    def close(self) -> None:
        self.stop_sending()
        self._sub.close()

    def __enter__(self) -> BridgeClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def around(state: State, offsets: Mapping[str, float] | Sequence[float]) -> dict[str, float]:
    """Measured positions of `state` plus `offsets` [rad] (by joint name, or in servo order)."""
    q = state.positions()
    if isinstance(offsets, Mapping):
        return {name: q[name] + float(d) for name, d in offsets.items()}
    return {name: q[name] + float(d) for name, d in zip(state.joint_names, offsets, strict=True)}
