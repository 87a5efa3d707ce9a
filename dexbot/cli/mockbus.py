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
"""

from __future__ import annotations

import argparse
import gc
import math
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType

from dexbot.errors import ConfigError, PortError
from dexbot.mockbus.bus import MockBus
from dexbot.mockbus.faults import FAULT_KINDS, parse_fault
from dexbot.robot.hand import DEFAULT_HAND, Hand
from dexbot.sim.scene import DEFAULT_HAND_POS, SceneObject, SceneOptions


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hand", default=DEFAULT_HAND, help="hand name under hardware/ or folder")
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
    hand = Hand.load(args.hand)
    objects: list[SceneObject] = []
    scene_options: SceneOptions = {"hand_pos": DEFAULT_HAND_POS}
    initial_q: list[float] | None = None
    if args.task is not None:
        objects, scene_options, initial_q = task_scene(args.task, hand)
    if not args.speed > 0:
        raise ConfigError(f"--speed: expected > 0, found {args.speed}")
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
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with bus:
            # Everything built so far lives as long as the process: out of the collector's way,
            # so that a full collection (milliseconds with MuJoCo, numpy and the servo tables
            # loaded) does not stall the serving thread in the middle of a reply.
            gc.collect()
            gc.freeze()
            print(bus.port, flush=True)
            print(
                f"dexbot mockbus: {hand.name}, {len(bus.servos)} servos (IDs "
                f"{sorted(s.servo_id for s in bus.servos)}) at {bus.servos[0].baud_bps} bps, "
                f"wire timing {'on' if args.wire_timing else 'off'}; Ctrl-C stops",
                file=sys.stderr,
                flush=True,
            )
            t0 = last = time.monotonic()
            announced, closed = 0, False
            while not stop.wait(0.1):
                now = time.monotonic()
                error = bus.server.error
                if error is not None:
                    raise PortError(f"the mock bus stopped: {error!r}") from error
                fired = bus.faults.fired
                for t_sim, text in fired[announced:]:
                    print(f"dexbot mockbus: fault armed at t={t_sim:.3f} s: {text}",
                          file=sys.stderr, flush=True)
                announced = len(fired)
                if bus.server.closed and not closed:
                    closed = True
                    print("dexbot mockbus: port closed (injected fault); the servos keep "
                          "their time until Ctrl-C", file=sys.stderr, flush=True)
                if args.status_every > 0 and now - last >= args.status_every:
                    last = now
                    _status(bus)
                if now - t0 >= args.duration:
                    break
            _status(bus)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
