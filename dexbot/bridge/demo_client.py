"""`dexbot bridge --demo-client`: a sine on one finger joint, with the measured state printed.

The client a user would write first (README's example, with its edges covered): wait for the
bridge's first state (joint names and the present pose), then send a sine of `amplitude_rad`
at `frequency_hz` on one joint at `rate_hz` for `duration_s`, centred where the joint is
(shifted inside its range if the sine would leave it), print the target, the measured and the
commanded angle and the bridge's status four times a second, then disconnect (the bridge takes
its safe end) and print the bridge's last message.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

from dexbot.bridge.client import BridgeClient
from dexbot.bridge.messages import End, State
from dexbot.errors import ConfigError

FIRST_STATE_TIMEOUT_S = 120.0
"""How long the demo client waits for the bridge's first state [s] (the bridge may still be
connecting and probing its rate)."""
END_TIMEOUT_S = 30.0
"""How long it waits for the bridge's last message after disconnecting [s]."""


def pick_joint(state: State, name: str | None) -> str:
    """The joint to move: `name`, or the hand's second joint (on the LEAP Hand "1", the index
    finger's MCP flexion; the only joint of a one-joint hand)."""
    if name is not None:
        if name not in state.joint_names:
            raise ConfigError(
                f"--joint {name!r}: not a joint of this hand; its joints are "
                f"{list(state.joint_names)}"
            )
        return name
    return state.joint_names[min(1, len(state.joint_names) - 1)]


def run_demo_client(
    listen: str,
    publish: str,
    joint: str | None = None,
    amplitude_rad: float = 0.3,
    frequency_hz: float = 0.5,
    rate_hz: float = 50.0,
    duration_s: float = 10.0,
    out: Callable[[str], None] = print,
    limits: Mapping[str, tuple[float, float]] | None = None,
) -> int:
    """Run the demo client (module docstring); 0 when the bridge ended with torque off
    confirmed, 2 otherwise. `limits`: joint name → (lower, upper) [rad] of the hand, to keep
    the sine inside the joint's range."""
    if not (amplitude_rad >= 0 and frequency_hz > 0 and rate_hz > 0 and duration_s > 0):
        raise ConfigError(
            "demo client: expected amplitude ≥ 0 rad, frequency > 0 Hz, rate > 0 Hz and "
            f"duration > 0 s, found {amplitude_rad}, {frequency_hz}, {rate_hz}, {duration_s}"
        )
    with BridgeClient(listen, publish) as client:
        out(f"demo client: waiting for the bridge's state on {publish} ...")
        first = client.wait_ready(FIRST_STATE_TIMEOUT_S)
        name = pick_joint(first, joint)
        q0 = first.positions()[name]
        if not math.isfinite(q0):
            q0 = 0.0
        if limits is not None and name in limits:
            lo, hi = limits[name]
            q0 = min(max(q0, lo + amplitude_rad), hi - amplitude_rad)
        out(
            f"demo client: joint {name!r}: sine of {amplitude_rad} rad at {frequency_hz} Hz "
            f"around {q0:.3f} rad, {rate_hz:g} targets/s for {duration_s:g} s"
        )
        out(f"{'t [s]':>6} {'target':>8} {'measured':>9} {'command':>8}  status")
        j = first.joint_names.index(name)
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        next_print = 0.0
        k = 0
        while (t := time.monotonic() - t0) < duration_s:
            target = q0 + amplitude_rad * math.sin(2 * math.pi * frequency_hz * t)
            client.send({name: target})
            state = client.latest_state()
            if isinstance(state, End):
                out(f"demo client: the bridge ended: {state.message}")
                return 0 if state.exit_status == 0 and state.torque_off else 2
            if state is not None and t >= next_print:
                next_print += 0.25
                measured = state.q_rad[j] if state.q_rad is not None else math.nan
                command = state.q_cmd_rad[j] if state.q_cmd_rad is not None else math.nan
                extra = f" limited {state.limited}" if state.limited else ""
                out(f"{t:6.2f} {target:8.3f} {measured:9.3f} {command:8.3f}  {state.status}{extra}")
            k += 1
            time.sleep(max(0.0, t0 + k * period - time.monotonic()))
        client.stop_sending()  # disconnect: the bridge takes its safe end
        out("demo client: done; disconnected, waiting for the bridge's safe end ...")
        end = client.wait_until(lambda m: False, END_TIMEOUT_S)
    if not isinstance(end, End):
        out(f"demo client: no end message from the bridge within {END_TIMEOUT_S:.0f} s")
        return 2
    out(f"demo client: bridge: {end.message}")
    return 0 if end.torque_off else 2
