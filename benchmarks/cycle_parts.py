"""Per-part cost of one driver cycle [µs], measured in-process (the figures of docs/driver.md).

The bus side runs on a pseudo-terminal whose other end is an instant responder in a process of
its own (it answers a FAST SYNC READ with a canned reply, a SYNC READ with 16 status packets),
so that the driver's own cost is separated from the mock bus's: `dexbot mockbus` takes the
place of the responder in `bench_play.py --side-by-side`. Each part is timed over many calls
(median and p99); the plain dynamixel-sdk loop's parts are timed the same way beside it.

    .venv/bin/python benchmarks/cycle_parts.py [--calls N]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dexbot.bus.base import Command, TorqueMode
from dexbot.bus.fake_bus import FakeBus
from dexbot.bus.sdk_bus import SdkBus, SdkBusConfig
from dexbot.driver.log import CycleLog
from dexbot.driver.playback import PlaybackConfig, Player, WallClock
from dexbot.driver.safety import CommandLimiter, FeedbackMonitor
from dexbot.driver.torque import TorqueModel
from dexbot.robot import Hand

RESPONDER = r"""
import os, sys
fd = int(sys.argv[1]); fast = bytes.fromhex(sys.argv[2]); status = bytes.fromhex(sys.argv[3])
buf = b""
while True:
    chunk = os.read(fd, 4096)
    if not chunk:
        break
    buf += chunk
    while True:
        k = buf.find(b"\xff\xff\xfd\x00")
        if k < 0 or len(buf) < k + 7:
            break
        size = buf[k + 5] | buf[k + 6] << 8
        if len(buf) < k + 7 + size:
            break
        inst = buf[k + 7]
        buf = buf[k + 7 + size:]
        if inst == 0x8A:
            os.write(fd, fast)
        elif inst == 0x82:
            os.write(fd, status)
"""


def timed(fn: Callable[[], object], calls: int) -> tuple[float, float]:
    """(median, p99) of one call [µs]."""
    fn()
    out = np.empty(calls)
    clock = time.perf_counter
    for k in range(calls):
        t0 = clock()
        fn()
        out[k] = clock() - t0
    return float(np.median(out) * 1e6), float(np.percentile(out, 99) * 1e6)


def canned_replies(ph, bus: SdkBus) -> tuple[bytes, bytes]:
    """A sound fast sync read reply for `bus`'s layout, and 16 status packets of 10 bytes."""
    n, length = bus.n, bus.read_length
    head = [0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0, 0, 0x55]
    size = 8 + n * (length + 4) - 7
    head[5], head[6] = size & 0xFF, size >> 8
    out, crc = list(head), ph.updateCRC(0, head, 8)
    for sid in bus.ids:
        block = [0, sid] + [0] * length
        block[2 + 7] = 0x08  # a position mid-range
        block[2 + 9] = 50  # 5 V
        block[2 + 10] = 25  # 25 °C
        crc = ph.updateCRC(crc, block, len(block))
        block += [crc & 0xFF, crc >> 8]
        crc = ph.updateCRC(crc, block[-2:], 2)
        out += block
    status = []
    for sid in bus.ids:
        pkt = [0xFF, 0xFF, 0xFD, 0x00, sid, 14, 0, 0x55, 0] + [0] * 10 + [0, 0]
        c = ph.updateCRC(0, pkt, len(pkt) - 2)
        pkt[-2], pkt[-1] = c & 0xFF, c >> 8
        status += pkt
    return bytes(out), bytes(status)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=3000)
    args = ap.parse_args()
    calls = args.calls
    hand = Hand.load("leap_hand")
    lim = hand.limits
    master, slave = os.openpty()
    slave_path = os.ttyname(slave)
    bus = SdkBus(hand, SdkBusConfig(port=slave_path, exclusive=False, read_timeout_s=0.25))
    fast, status = canned_replies(bus.ph, bus)
    responder = subprocess.Popen(
        [sys.executable, "-c", RESPONDER, str(master), fast.hex(), status.hex()],
        pass_fds=(master,),
    )
    rows: list[tuple[str, float, float]] = []
    try:
        bus._open()  # the port only: the responder speaks no set-up
        q = 0.5 * (lim.lower_rad + lim.upper_rad)
        cmd = Command(q, 0.5 * lim.current_limit_A)
        rows.append(
            ("bus.write: guard + codec + packet + os.write", *timed(lambda: bus.write(cmd), calls))
        )
        rows.append(("bus.read: request + reply + parse + decode", *timed(bus.read, calls)))
        reader = getattr(bus, "_reader", None)  # None: a version before the prepared cycle
        if reader is not None:
            r, w = os.pipe()

            def parse_only() -> None:
                os.write(w, fast)
                reader.receive(r, 1.0)

            rows.append(
                ("  of which: reply read + checked (no waiting)", *timed(parse_only, calls))
            )
            rows.append(
                (
                    "  of which: decode to SI (Feedback)",
                    *timed(lambda: bus._decode(reader.fields), calls),
                )
            )

        def cycle() -> None:
            bus.read()
            bus.write(cmd)

        rows.append(
            ("bus cycle (read + write) against the instant responder", *timed(cycle, calls))
        )
        fb = bus.read()
        monitor = FeedbackMonitor(hand)
        rows.append(
            (
                "feedback checks (FeedbackMonitor.check)",
                *timed(lambda: monitor.check(fb, q, 0.0), calls),
            )
        )
        limiter = CommandLimiter(lim, TorqueMode.CURRENT_POSITION, 0.002)
        limiter.reset(q)
        rows.append(
            (
                "limiter (CommandLimiter.apply, nothing to clamp)",
                *timed(lambda: limiter.apply(cmd), calls),
            )
        )
        model = TorqueModel.for_hand(hand, TorqueMode.CURRENT_POSITION)
        z = np.zeros_like(q)
        rows.append(
            (
                "torque realisation of one cycle (done ahead for a plan)",
                *timed(lambda: model.realise(q, z, z), calls),
            )
        )
        with tempfile.TemporaryDirectory() as tmp:
            log = CycleLog(
                Path(tmp) / "x.playlog", {"hand": hand.name, "joint_names": hand.joint_names}
            )
            player = Player(
                FakeBus(hand, TorqueModel.for_hand(hand, TorqueMode.CURRENT_POSITION).mode),
                hand,
                model,
                PlaybackConfig(),
                log,
            )
            player.phase = "play"
            res = limiter.apply(cmd)
            rows.append(
                (
                    "cycle record + log write (Player._record)",
                    *timed(
                        lambda: player._record(0.0, 1.0, 0.002, 0.001, q, q, res, fb, False), calls
                    ),
                )
            )
            log.close()
        wall = WallClock()
        late = []
        for _ in range(min(calls, 1000)):
            t = time.perf_counter() + 0.0005
            wall.sleep_until(t)
            late.append(time.perf_counter() - t)
        rows.append(
            (
                "pacing: lateness of sleep_until (0.5 ms sleeps)",
                float(np.median(late) * 1e6),
                float(np.percentile(late, 99) * 1e6),
            )
        )
        # The plain dynamixel-sdk loop's parts, on the same responder.
        from dynamixel_sdk import GroupSyncRead, GroupSyncWrite

        port = bus.port
        gsw = GroupSyncWrite(port, bus.ph, 116, 4)
        gsr = GroupSyncRead(port, bus.ph, 126, 10)
        for i in bus.ids:
            gsr.addParam(i)

        def sdk_write() -> None:
            gsw.clearParam()
            for i in bus.ids:
                gsw.addParam(i, [0, 8, 0, 0])
            gsw.txPacket()

        def sdk_read() -> None:
            port.is_using = False
            gsr.txRxPacket()
            for i in bus.ids:
                gsr.getData(i, 132, 4), gsr.getData(i, 128, 4), gsr.getData(i, 126, 2)

        rows.append(
            ("plain SDK loop: GroupSyncWrite (16 addParam + txPacket)", *timed(sdk_write, calls))
        )
        rows.append(
            ("plain SDK loop: GroupSyncRead (16 status packets) + getData", *timed(sdk_read, calls))
        )
    finally:
        bus.close()
        responder.terminate()
        responder.wait(5)
        os.close(slave)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    for name, p50, p99 in rows:
        print(f"{name:<62} p50 {p50:8.1f} µs   p99 {p99:8.1f} µs")


if __name__ == "__main__":
    main()
