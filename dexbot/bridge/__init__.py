"""The live bridge: targets streamed by another program through the driver's safety layer.

`from dexbot.bridge import Bridge` (`dexbot.bridge.api`) runs it in-process; `dexbot bridge`
runs it behind ZeroMQ sockets. One concept per module:
    messages     the versioned messages (Target in; State and End out), strict decoding
    transport    the ZeroMQ sockets: a latest-target mailbox, a publisher that never blocks
    follow       live targets → one reference per cycle (checks, ramps, interpolation, staleness)
    bridge       the driver's player with the live target source, the bus tap, the state sink
    session      a bridge run on a port, the mock bus or the logic fake (the command, as an API)
    api          `Bridge`, in-process; inprocess: its mailbox and state slot
    client       `BridgeClient`, for programs that stream targets; demo_client: the demo
Importing a module of this package loads only what that module needs (a client does not load
the driver).
"""

from __future__ import annotations

from typing import Any

__all__ = ["Bridge"]


def __getattr__(name: str) -> Any:
    if name == "Bridge":
        from dexbot.bridge.api import Bridge

        return Bridge
    raise AttributeError(f"module 'dexbot.bridge' has no attribute {name!r}")
