"""`dexbot mockbus`: serve a hand's simulated Dynamixel chain on a pseudo-terminal.

The first line on stdout is the port path alone (then the command serves until interrupted),
so a script can do `PORT=$(dexbot mockbus | head -n1)` or read one line from a subprocess. The
real-time factor goes to stderr every `--status-every` seconds.

`--fault SPEC` (repeatable) injects a fault at a simulated time or an instruction count, so a
program of one's own can be tested against a failing bus, e.g.

    dexbot mockbus --fault "drop at=2 ids=3 count=5" --fault "silence cycle=500 ids=7 for=0.5"
    dexbot mockbus --fault "hardware-error at=3 ids=2 bits=overload" --fault "close at=10"

(the forms: `dexbot.mockbus.faults`; each fault is announced on stderr as it is armed). After
`close` the port is gone but the chain keeps its time: the physics runs on and a Bus Watchdog
expires, until Ctrl-C or `--duration`.

A task of several hands (`--task`, `hands:`): one pty per hand over one physics scene (every
hand at its base pose and grasp, every object, the joints between objects), one `role=PORT`
line per hand first on stdout (in the task's order); each hand is the one its task names;
`--fault "ROLE: SPEC"` injects into that hand's chain.
"""

from __future__ import annotations

import argparse
import gc
import math
import re
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from dexbot.cli.playback_options import by_role
from dexbot.errors import ConfigError, PortError
from dexbot.mockbus.bus import MockBus
from dexbot.mockbus.faults import FAULT_KINDS, parse_fault
from dexbot.robot.hand import DEFAULT_HAND, Hand
from dexbot.sim.scene import DEFAULT_HAND_POS, SceneObject, SceneOptions


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--hand",
        action="append",
        metavar="[ROLE=]HAND",
        help="hand name under hardware/ or folder (default leap_hand); a task of several hands: "
        "--hand ROLE=HAND for a role whose hand is not the one the task names",
    )
    parser.add_argument(
        "--task",
        type=Path,
        default=None,
        help="task YAML: adds its object as a free body and starts the hand at its grasp",
    )
    parser.add_argument(
        "--baud",
        type=int,
        default=None,
        help="the servos' baud rate [bps] (default: the hand's servo map, 4000000 for LEAP)",
    )
    parser.add_argument(
        "--firmware",
        type=int,
        default=None,
        help="the Firmware Version the servos report, with its control table (X330: 46 or 52, "
        "52 with Indirect Data at 208; default 46)",
    )
    parser.add_argument(
        "--wire-timing",
        action="store_true",
        help="emulate byte times at the baud rate (10 bits a byte) and Return Delay Time",
    )
    parser.add_argument(
        "--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)"
    )
    parser.add_argument(
        "--link", default=None, help="also create this symlink to the pty (e.g. /tmp/ttyDXL)"
    )
    parser.add_argument(
        "--status-every",
        type=float,
        default=0.0,
        help="print the real-time factor to stderr every this many seconds (0: never)",
    )
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help=f"inject a fault: '{{{','.join(FAULT_KINDS)}}} [at=SECONDS|cycle=N] "
        "[ids=ID,...] [count=N|all] [by=SECONDS] [keep=BYTES] [bits=NAME,...] [for=SECONDS] "
        "[after=BYTES]' (repeatable; see docs/mockbus.md)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=math.inf,
        help="stop after this many wall seconds (default: serve until interrupted)",
    )


def task_scene(path: Path, hand: Hand) -> tuple[list[SceneObject], SceneOptions, list[float]]:
    """The scene pieces of a task: its object, the hand's pose and its grasp [rad]."""
    from dexbot.sim.task_scene import scene_options, to_scene_object
    from dexbot.task import loader

    task = loader.load_task(path)
    task.check_hand(hand)
    return (
        [to_scene_object(task)],
        {**scene_options(task)},
        [float(v) for v in task.grasp_vector(hand.joint_names)],
    )


def _status(bus: MockBus) -> None:
    on = sum(s.torque_on for s in bus.servos)
    expired = sum(s.watchdog_expired for s in bus.servos)
    late = sorted(bus.server.lateness)  # the last 1000 replies: written after their time [s]
    late_us = (
        f"{late[len(late) // 2] * 1e6:.0f}/{late[(len(late) * 99) // 100] * 1e6:.0f} us"
        if late else "-"
    )
    print(
        f"sim {bus.time:9.3f} s  real-time factor {bus.real_time_factor:5.2f}  "
        f"capacity {bus.runner.capacity:5.1f}x  packets {bus.server.packets}  "
        f"torque on {on}  watchdog expired {expired}  reply late p50/p99 {late_us}",
        file=sys.stderr,
        flush=True,
    )


def run(args: argparse.Namespace) -> int:
    if not args.speed > 0:
        raise ConfigError(f"--speed: expected > 0, found {args.speed}")
    if args.task is not None:
        from dexbot.task import loader

        task = loader.load_task(args.task)
        if len(task.hands) > 1:
            return _serve(*_scene_of(args, task))
    bare, roles = by_role("--hand", args.hand)
    if roles:
        raise ConfigError(
            f"--hand {next(iter(roles))}=...: a role names a hand of a task of several hands; "
            "expected --hand HAND"
        )
    hand = Hand.load(bare or DEFAULT_HAND)
    objects: list[SceneObject] = []
    scene_options: SceneOptions = {"hand_pos": DEFAULT_HAND_POS}
    initial_q: list[float] | None = None
    if args.task is not None:
        objects, scene_options, initial_q = task_scene(args.task, hand)
    faults = [parse_fault(spec) for spec in args.fault]  # bad text: one line, exit 2
    bus = MockBus(
        hand,
        objects=objects,
        baud=args.baud,
        wire_timing=args.wire_timing,
        realtime=True,
        speed=args.speed,
        initial_q=initial_q,
        link=args.link,
        scene_options=scene_options,
        faults=faults,
        firmware=args.firmware,
    )
    return _serve(args, {"": bus}, bus)


ROLE_FAULT = re.compile(r"([a-z0-9_]+):\s*(.+)")
"""`--fault ROLE: SPEC` of a task of several hands."""


def _scene_of(args: argparse.Namespace, task: Any) -> tuple[argparse.Namespace, dict, Any]:
    """The chains of a task of several hands over one scene: (args, role → MockBus, the
    MockScene)."""
    from dexbot.mockbus.scene import MockScene
    from dexbot.validation.multi import MultiPhysics

    if args.link is not None:
        raise ConfigError(
            f"--link: a task of several hands ({', '.join(task.roles)}) serves one pty per hand; "
            "link them yourself from the role=PORT lines"
        )
    bare, given = by_role("--hand", args.hand)
    unknown = [r for r in given if r not in task.roles]
    if bare is not None or unknown:
        raise ConfigError(
            f"--hand {bare or unknown[0] + '=...'}: a task of several hands takes --hand "
            f"ROLE=HAND with ROLE one of {', '.join(task.roles)}"
        )
    faults: dict[str, list[Any]] = {}
    for spec in args.fault:
        match = ROLE_FAULT.fullmatch(spec.strip())
        if match is None or match.group(1) not in task.roles:
            raise ConfigError(
                f"--fault {spec!r}: a task of several hands takes '--fault ROLE: SPEC' with ROLE "
                f"one of {', '.join(task.roles)}"
            )
        faults.setdefault(match.group(1), []).append(parse_fault(match.group(2)))
    hands = {setup.role: Hand.load(given.get(setup.role, setup.name)) for setup in task.hands}
    physics = MultiPhysics.for_task(task, hands)
    scene = MockScene(
        physics.scene().compile(),
        {role: (hand, list(physics.initial_q[role])) for role, hand in hands.items()},
        baud=args.baud,
        wire_timing=args.wire_timing,
        realtime=True,
        speed=args.speed,
        faults=faults,
        firmware=args.firmware,
    )
    return args, scene.chains, scene


def _serve(args: argparse.Namespace, chains: dict[str, MockBus], served: Any) -> int:
    """Serve `served` (a MockBus, or a MockScene of `chains`) until a signal or --duration:
    the port line(s) first (`PORT`, or `role=PORT` per hand), status on stderr."""
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with served:
            # Everything built so far lives as long as the process: out of the collector's way,
            # so that a full collection (milliseconds with MuJoCo, numpy and the servo tables
            # loaded) does not stall the serving thread in the middle of a reply.
            gc.collect()
            gc.freeze()
            for role, bus in chains.items():
                print(f"{role}={bus.port}" if role else bus.port, flush=True)
            for role, bus in chains.items():
                print(
                    f"dexbot mockbus: {(role + ' hand, ') if role else ''}{bus.hand.name}, "
                    f"{len(bus.servos)} servos (IDs {sorted(s.servo_id for s in bus.servos)}) at "
                    f"{bus.servos[0].baud_bps} bps, wire timing "
                    f"{'on' if args.wire_timing else 'off'}; Ctrl-C stops",
                    file=sys.stderr,
                    flush=True,
                )
            t0 = last = time.monotonic()
            announced = dict.fromkeys(chains, 0)
            closed: set[str] = set()
            while not stop.wait(0.1):
                now = time.monotonic()
                for role, bus in chains.items():
                    who = f" ({role} hand)" if role else ""
                    error = bus.server.error
                    if error is not None:
                        raise PortError(f"the mock bus{who} stopped: {error!r}") from error
                    fired = bus.faults.fired
                    for t_sim, text in fired[announced[role]:]:
                        print(f"dexbot mockbus: fault armed{who} at t={t_sim:.3f} s: {text}",
                              file=sys.stderr, flush=True)
                    announced[role] = len(fired)
                    if bus.server.closed and role not in closed:
                        closed.add(role)
                        print(f"dexbot mockbus: port{who} closed (injected fault); the servos "
                              "keep their time until Ctrl-C", file=sys.stderr, flush=True)
                if args.status_every > 0 and now - last >= args.status_every:
                    last = now
                    for bus in chains.values():
                        _status(bus)
                if now - t0 >= args.duration:
                    break
            for bus in chains.values():
                _status(bus)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
