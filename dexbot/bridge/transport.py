"""The bridge's ZeroMQ sockets: a latest-target mailbox in, a state publisher out.

    inbox = TargetInbox("tcp://127.0.0.1:5555")     # PULL, bound; clients PUSH to it
    data = inbox.take()                              # the newest message, or None (never waits)
    inbox.client_gone                                # every client that connected has gone
    outbox = StatePublisher("tcp://127.0.0.1:5556")  # PUB, bound; clients SUB to it
    outbox.publish(state.encode())                   # never waits: a slow subscriber loses
                                                     # messages, the cycle never stalls

Nothing here queues without bound or blocks the cycle:
- The inbox's socket keeps one message per connected client (ZMQ_CONFLATE: each newer message
  replaces the one waiting, inside libzmq's I/O thread, without the interpreter lock), drops
  messages longer than MAX_MESSAGE_BYTES unread (ZMQ_MAXMSGSIZE disconnects such a peer), and
  `take` only looks at what has arrived (no wait). A burst faster than the cycle costs nothing:
  the cycle takes the newest; the sequence numbers say how many were superseded.
- The publisher's socket holds at most PUBLISH_HWM messages per subscriber and drops beyond (a
  PUB socket never blocks); `publish` does not wait. Only `close` lingers, CLOSE_LINGER_S at
  most, so that the last (`End`) message leaves.
- Client presence comes from the socket monitor (accepted and disconnected TCP/IPC peers):
  `client_gone` is True once at least one client connected and none is connected now.

Endpoints are ZeroMQ's: `tcp://127.0.0.1:5555`, `ipc:///tmp/dexbot-bridge`, `tcp://127.0.0.1:*`
(any free port: `endpoint` says which was bound). Binding anywhere but the loopback exposes the
hand to the network: the bridge says so.
"""

from __future__ import annotations

import contextlib
from typing import Any

import zmq
from zmq.utils.monitor import recv_monitor_message

from dexbot.bridge.messages import MAX_MESSAGE_BYTES
from dexbot.errors import ConfigError

PUBLISH_HWM = 100
"""Messages the state publisher holds per subscriber before it drops [messages]."""
CLOSE_LINGER_S = 0.5
"""How long closing the publisher waits for the last messages to leave [s]."""
_MONITOR_EVENTS = zmq.EVENT_ACCEPTED | zmq.EVENT_DISCONNECTED
_LOCAL_HOSTS = ("127.", "localhost", "[::1]", "::1")


def is_local(endpoint: str) -> bool:
    """True for an endpoint only this machine can reach (loopback TCP, IPC, in-process)."""
    scheme, _, rest = endpoint.partition("://")
    if scheme in ("ipc", "inproc"):
        return True
    return scheme == "tcp" and rest.startswith(_LOCAL_HOSTS)


def _context(context: zmq.Context[Any] | None) -> zmq.Context[Any]:
    return context if context is not None else zmq.Context.instance()


def _bind(sock: zmq.Socket[Any], endpoint: str, what: str) -> str:
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as exc:
        sock.close(linger=0)
        hint = " (is another bridge running?)" if exc.errno == zmq.EADDRINUSE else ""
        raise ConfigError(f"{what} {endpoint!r}: cannot bind ({exc}){hint}") from None
    return str(sock.getsockopt_string(zmq.LAST_ENDPOINT))


class TargetInbox:
    """The listening socket (PULL, bound at `endpoint`): newest target wins (module docstring)."""

    def __init__(self, endpoint: str, context: zmq.Context[Any] | None = None):
        ctx = _context(context)
        sock = ctx.socket(zmq.PULL)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.CONFLATE, 1)
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        self._monitor = sock.get_monitor_socket(_MONITOR_EVENTS)
        self.endpoint = _bind(sock, endpoint, "--listen")
        self._sock = sock
        self._connected = 0  # clients connected now
        self.ever_connected = 0  # clients that connected since the start
        self._closed = False

    def take(self) -> bytes | None:
        """The newest message that has arrived (None: none since the last call); never waits.

        With several clients, each has one message waiting; the last one read is returned (the
        bridge orders targets by their sequence numbers, not by arrival)."""
        self._watch()
        newest = None
        sock = self._sock
        while sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            newest = sock.recv(copy=True)
        return newest

    def wait(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` [s] for a message; True if one is there (for clients and tests:
        the bridge's cycle never waits here)."""
        return bool(self._sock.poll(int(max(0.0, timeout_s) * 1e3), zmq.POLLIN))

    @property
    def connected(self) -> int:
        """How many clients are connected now."""
        self._watch()
        return self._connected

    @property
    def client_gone(self) -> bool:
        """At least one client connected, and none is connected now."""
        self._watch()
        return self.ever_connected > 0 and self._connected <= 0

    def _watch(self) -> None:
        mon = self._monitor
        while mon.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            event = recv_monitor_message(mon)["event"]
            if event == zmq.EVENT_ACCEPTED:
                self._connected += 1
                self.ever_connected += 1
            elif event == zmq.EVENT_DISCONNECTED:
                self._connected -= 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(zmq.ZMQError):
            self._sock.disable_monitor()
        self._monitor.close(linger=0)
        self._sock.close(linger=0)


class StatePublisher:
    """The publishing socket (PUB, bound at `endpoint`); `publish` never waits."""

    def __init__(self, endpoint: str, context: zmq.Context[Any] | None = None):
        ctx = _context(context)
        sock = ctx.socket(zmq.PUB)
        sock.setsockopt(zmq.SNDHWM, PUBLISH_HWM)
        sock.setsockopt(zmq.LINGER, int(CLOSE_LINGER_S * 1e3))
        self.endpoint = _bind(sock, endpoint, "--publish")
        self._sock = sock
        self.sent = 0
        self.dropped = 0
        self._closed = False

    def publish(self, data: bytes) -> None:
        """Send one message to every subscriber that keeps up (the others lose it)."""
        try:
            self._sock.send(data, zmq.NOBLOCK, copy=True)
            self.sent += 1
        except zmq.Again:  # (a PUB socket drops rather than raise; kept for other transports)
            self.dropped += 1

    def close(self) -> None:
        """Close, waiting at most CLOSE_LINGER_S for the last messages to leave."""
        if not self._closed:
            self._closed = True
            self._sock.close()
