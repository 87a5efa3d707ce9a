"""The in-process ends of the bridge: a mailbox for targets, a slot for the newest state.

`Bridge` (`dexbot.bridge.api`) uses these instead of sockets when a Python program drives the
hand itself; the messages are the same objects and pass the same strict decoding.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from dexbot.bridge.messages import End, State, decode_published


class Mailbox:
    """Newest target wins: `put` replaces what waits, `take` empties it (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._newest: Any = None
        self._gone = False
        self.closed = False

    def put(self, item: Any) -> None:
        """A target message (its JSON object, or its bytes)."""
        with self._lock:
            self._newest = item

    def take(self) -> Any:
        with self._lock:
            item, self._newest = self._newest, None
        return item

    def hang_up(self) -> None:
        """The client goes away: the bridge takes its safe end."""
        self._gone = True

    @property
    def client_gone(self) -> bool:
        return self._gone

    def close(self) -> None:
        self.closed = True


class LatestState:
    """Keeps the newest published message; readers may wait for a newer one."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._data: bytes | None = None
        self.count = 0
        self.closed = False

    def publish(self, data: bytes) -> None:
        with self._cond:
            self._data = data
            self.count += 1
            self._cond.notify_all()

    def latest(self) -> State | End | None:
        with self._cond:
            data = self._data
        return None if data is None else decode_published(data)

    def wait(self, after: int, timeout_s: float) -> State | End | None:
        """The newest message once more than `after` have been published (None: `timeout_s`
        [s] passed, or the bridge ended without one)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self.count <= after and not self.closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            data = self._data if self.count > after else None
        return None if data is None else decode_published(data)

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()
