"""Reply latency and cycle rate of `dexbot mockbus` (16 LEAP Hand servos, 4 Mbps).

Reply latency: the host writes one instruction packet to the pty and waits for the whole reply
(raw `os.write`/`select`/`os.read`, no SDK overhead in the figure), back to back for `--seconds`
per instruction: PING of one servo, READ of Present Position (4 bytes), FAST SYNC READ of
Present Current..Position from all 16 (10 bytes each, one 232-byte reply), and a full cycle
(SYNC WRITE of 16 goals, then that fast sync read). p50 / p99 / max in milliseconds. Through
dynamixel-sdk the same fast sync read also costs the SDK's own Python (~0.3-1 ms here).

Cycle rate: GroupSyncWrite of Goal Position + GroupSyncRead.fastSyncRead through dynamixel-sdk,
without and with wire timing (beside it the wire limit from the byte counts, 10 bits a byte,
Return Delay Time 0, and the simulation's real-time factor). The plain SDK loop (issue 18's
yardstick, in the style of the LEAP Hand API): GroupSyncWrite of all goal positions +
GroupSyncRead (plain SYNC READ, 16 status packets) of position, velocity and current,
free-running against `dexbot mockbus --wire-timing`; with it the mock's reply lateness (how long
after its wire-timed moment a reply was written: the mock's own share of the cycle) from the
status line, and physics steps per cycle.

Breakdown (`--breakdown`, also printed first by default): the mock's CPU per part, in-process
and hot, as thread CPU time (the minimum of repeated runs: robust to other processes on a busy
machine, which stretch wall time but not a thread's CPU time): packet parsing, SYNC WRITE of 16
goals, FAST SYNC READ and SYNC READ of 16 × 10 bytes from fresh and from stale present values
(after a physics step), the present values of 16 servos, one physics step and its parts
(MuJoCo's step, the servo model of 16).

Both run idle and with `--load` CPU-bound processes beside them (default 2: what the test suite
must survive on this 2-core machine). The mock bus runs as `dexbot mockbus` in its own process,
servos in current-based position mode with torque on, so the physics works as in use.
Last lines: mockbus_reply_p50_ms=<fast sync read, idle>, mockbus_cycle_hz=<idle, no wire timing>
and sdk_loop_hz=<the plain SDK loop against --wire-timing, idle>.

    python benchmarks/bench_mockbus.py [--seconds 3] [--load 2] [--no-rate] [--breakdown]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import select
import signal
import subprocess
import sys
import termios
import time
import timeit
import tty
from collections.abc import Callable, Iterator

import mujoco
import numpy as np
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from dexbot.mockbus import protocol as p
from dexbot.mockbus.bus import MockBus
from dexbot.mockbus.pty_server import wire_time_s
from dexbot.mockbus.testing import with_timeout_margin
from dexbot.robot import Hand
from dexbot.servo.control_table import control_table

BAUD = 4_000_000
IDS = list(range(16))
A = {name: reg.address for name, reg in control_table(1240).registers.items()}
FAST_READ = (A["Present Current"], 10)


def _le(value: int, size: int) -> bytes:
    return int(value).to_bytes(size, "little", signed=value < 0)


def wire_limit_hz() -> tuple[float, int]:
    """Cycles per second the line allows, from the packets' byte counts."""
    goal = p.packet(p.BROADCAST_ID, p.INST_SYNC_WRITE, bytes(4 + 16 * 5))
    request = p.packet(p.BROADCAST_ID, p.INST_FAST_SYNC_READ, bytes(4 + 16))
    reply = p.fast_status_packet([(0, sid, bytes(10)) for sid in IDS])
    n = len(goal) + len(request) + len(reply)
    return 1.0 / wire_time_s(n, BAUD), n


@contextlib.contextmanager
def cpu_load(n: int) -> Iterator[None]:
    """`n` CPU-bound processes beside the block (ended after it, by their own PIDs)."""
    procs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)
    ]
    try:
        time.sleep(0.5 if n else 0.0)  # let the scheduler see them
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def mock_bus_process(wire_timing: bool) -> Iterator[tuple[subprocess.Popen[str], str]]:
    cmd = [sys.executable, "-m", "dexbot.cli", "mockbus", "--baud", str(BAUD),
           "--status-every", "1"]
    if wire_timing:
        cmd.append("--wire-timing")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        if not ready or proc.stdout is None:
            raise SystemExit("dexbot mockbus printed no port path within 60 s")
        yield proc, proc.stdout.readline().strip()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.communicate(timeout=30)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _check(ok: bool, what: str) -> None:
    if not ok:
        raise SystemExit(f"benchmark set-up failed: {what}")


def set_up_servos(port: PortHandler, ph: PacketHandler, hand: Hand) -> None:
    """The LEAP Hand as its API sets it up: mode 5, the servo map's gains, torque on (with a
    generous packet timeout: the set-up is not what is measured)."""
    timeout_ms = port.setPacketTimeout, port.setPacketTimeoutMillis
    with_timeout_margin(port)
    for js in hand.servos:
        for name, size, value in (
            ("Operating Mode", 1, 5),
            ("Position P Gain", 2, js.position_p_gain),
            ("Position D Gain", 2, js.position_d_gain),
            ("Goal Current", 2, round(js.current_limit_A * 1000)),
            ("Torque Enable", 1, 1),
        ):
            result, error = ph.writeTxRx(port, js.servo_id, A[name], size, list(_le(value, size)))
            _check(result == COMM_SUCCESS and error == 0, f"write {name} to {js.servo_id}")
    port.setPacketTimeout, port.setPacketTimeoutMillis = timeout_ms


class RawHost:
    """A host on the pty without the SDK: one packet out, the whole reply in, timed."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        attrs = termios.tcgetattr(self.fd)
        attrs[4] = attrs[5] = termios.B4000000
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        os.set_blocking(self.fd, False)

    def close(self) -> None:
        os.close(self.fd)

    def transact(self, packets: list[bytes], reply_bytes: int, timeout_s: float = 1.0) -> float:
        """Write `packets`, read `reply_bytes`; the seconds from the first write to the last
        byte (NaN on a timeout)."""
        with contextlib.suppress(BlockingIOError):
            while os.read(self.fd, 4096):
                pass
        t0 = time.perf_counter()
        for pkt in packets:
            os.write(self.fd, pkt)
        got = 0
        deadline = t0 + timeout_s
        while got < reply_bytes:
            left = deadline - time.perf_counter()
            if left <= 0 or not select.select([self.fd], [], [], left)[0]:
                return math.nan
            with contextlib.suppress(BlockingIOError):
                got += len(os.read(self.fd, 4096))
        return time.perf_counter() - t0


def _transactions(hand: Hand) -> dict[str, tuple[list[bytes], int]]:
    centre = hand.units.rad_to_ticks(np.full(hand.n_joints, 0.3))
    goal = b"".join(bytes([sid]) + _le(int(centre[sid]), 4) for sid in IDS)
    sync_write = p.packet(p.BROADCAST_ID, p.INST_SYNC_WRITE,
                          _le(A["Goal Position"], 2) + _le(4, 2) + goal)
    fast = p.packet(p.BROADCAST_ID, p.INST_FAST_SYNC_READ,
                    _le(FAST_READ[0], 2) + _le(FAST_READ[1], 2) + bytes(IDS))
    fast_reply = len(p.fast_status_packet([(0, sid, bytes(10)) for sid in IDS]))
    return {
        "ping 1 servo": ([p.packet(0, p.INST_PING)], 14),
        "read 4 B": ([p.packet(0, p.INST_READ, _le(A["Present Position"], 2) + _le(4, 2))], 15),
        "fast sync read 16x10 B": ([fast], fast_reply),
        "cycle (sync write + fast read)": ([sync_write, fast], fast_reply),
    }


def _stats(samples: list[float]) -> str:
    a = np.asarray(samples) * 1e3
    lost = int(np.isnan(a).sum())
    a = a[~np.isnan(a)]
    if not a.size:
        return "no replies"
    p50, p99 = np.percentile(a, [50, 99])
    note = f", {lost} timed out" if lost else ""
    return f"p50 {p50:6.3f}  p99 {p99:6.3f}  max {a.max():7.3f} ms  (n={a.size}{note})"


def measure_latency(seconds: float, hand: Hand) -> dict[str, list[float]]:
    """Reply latency [s] of each transaction against a fresh `dexbot mockbus`."""
    out: dict[str, list[float]] = {}
    with mock_bus_process(wire_timing=False) as (_, path):
        port = PortHandler(path)
        _check(port.openPort() and port.setBaudRate(BAUD), f"open {path}")
        set_up_servos(port, PacketHandler(2.0), hand)
        port.closePort()
        host = RawHost(path)
        try:
            for name, (packets, n) in _transactions(hand).items():
                samples: list[float] = []
                t_end = time.perf_counter() + seconds
                while time.perf_counter() < t_end:
                    samples.append(host.transact(packets, n))
                out[name] = samples
        finally:
            host.close()
    return out


def measure_rate(
    wire_timing: bool, seconds: float, hand: Hand, fast: bool = True
) -> tuple[float, float, int, str]:
    """(cycles per second through dynamixel-sdk, the mock's real-time factor, cycles whose
    read failed: the SDK's own ~34 ms timeout, the mock's last reply-lateness p50/p99) over
    `seconds`; `fast`: FAST SYNC READ, else plain SYNC READ (the plain SDK loop)."""
    with mock_bus_process(wire_timing) as (proc, path):
        port = PortHandler(path)
        _check(port.openPort() and port.setBaudRate(BAUD), f"open {path}")
        ph = PacketHandler(2.0)
        set_up_servos(port, ph, hand)
        write = GroupSyncWrite(port, ph, A["Goal Position"], 4)
        read = GroupSyncRead(port, ph, *FAST_READ)
        for sid in IDS:
            read.addParam(sid)
        transfer = read.fastSyncRead if fast else read.txRxPacket
        centre = hand.units.rad_to_ticks(np.full(hand.n_joints, 0.3))
        n, failed, t0 = 0, 0, time.perf_counter()
        while (now := time.perf_counter()) - t0 < seconds:
            write.clearParam()
            offset = round(200 * math.sin(2 * math.pi * 0.5 * (now - t0)))
            for sid in IDS:
                write.addParam(sid, list(int(centre[sid] + offset).to_bytes(4, "little")))
            _check(write.txPacket() == COMM_SUCCESS, "sync write")
            failed += transfer() != COMM_SUCCESS
            n += 1
        rate = n / (time.perf_counter() - t0)
        port.closePort()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    factors = re.findall(r"real-time factor\s+([0-9.]+|nan)", err)
    late = re.findall(r"reply late p50/p99 (\S+ us|-)", err)
    return rate, float(factors[-1]) if factors else float("nan"), failed, (
        late[-1] if late else "-")


def sync_read_wire_limit_hz() -> tuple[float, int]:
    """Cycles per second the line allows for the plain loop (16 status packets)."""
    goal = p.packet(p.BROADCAST_ID, p.INST_SYNC_WRITE, bytes(4 + 16 * 5))
    request = p.packet(p.BROADCAST_ID, p.INST_SYNC_READ, bytes(4 + 16))
    replies = sum(len(p.status_packet(sid, 0, bytes(10))) for sid in IDS)
    n = len(goal) + len(request) + replies
    return 1.0 / wire_time_s(n, BAUD), n


def _cpu_us(f: Callable[[], object], number: int = 300, repeat: int = 7) -> float:
    """Thread CPU time of one call of `f` [µs], the minimum over `repeat` runs."""
    best = min(timeit.repeat(f, number=number, repeat=repeat, timer=time.thread_time))
    return best / number * 1e6


def breakdown(hand: Hand) -> dict[str, float]:
    """The mock's CPU per part [µs] (module docstring), in-process on a lock-step bus."""
    bus = MockBus(hand)
    for servo in bus.servos:
        servo.write(A["Operating Mode"], bytes([5]))
        servo.write(A["Goal Current"], (350).to_bytes(2, "little"))
        servo.write(A["Torque Enable"], bytes([1]))
    packets = _transactions(hand)
    sync_write = packets["cycle (sync write + fast read)"][0][0]
    fast = packets["fast sync read 16x10 B"][0][0]
    plain = p.packet(p.BROADCAST_ID, p.INST_SYNC_READ,
                     _le(FAST_READ[0], 2) + _le(FAST_READ[1], 2) + bytes(IDS))
    parser = p.PacketParser()
    inst = {name: next(parser.feed(raw)) for name, raw in
            (("sync write", sync_write), ("fast", fast), ("plain", plain))}
    chain, sim, bank = bus.chain, bus.sim, bus.bank
    present = bus.servos[0].present

    def stale(packet: p.Instruction) -> Callable[[], object]:
        def run() -> object:
            sim.steps += 1  # present values stale, as after a physics step
            return chain.handle(packet, BAUD)
        return run

    def present_rows() -> object:
        present.version += 1
        return present.rows()

    return {
        "parse SYNC WRITE (94 B)": _cpu_us(lambda: list(parser.feed(sync_write))),
        "parse FAST SYNC READ request (30 B)": _cpu_us(lambda: list(parser.feed(fast))),
        "SYNC WRITE of 16 goals": _cpu_us(lambda: chain.handle(inst["sync write"], BAUD)),
        "FAST SYNC READ 16x10 B, values fresh": _cpu_us(lambda: chain.handle(inst["fast"], BAUD)),
        "FAST SYNC READ 16x10 B, after a step": _cpu_us(stale(inst["fast"])),
        "SYNC READ 16x10 B, values fresh": _cpu_us(lambda: chain.handle(inst["plain"], BAUD)),
        "SYNC READ 16x10 B, after a step": _cpu_us(stale(inst["plain"])),
        "  of which: present values of 16": _cpu_us(present_rows),
        "physics step (1 ms), all of it": _cpu_us(lambda: sim.step(), 200),
        "  of which: MuJoCo mj_step": _cpu_us(lambda: mujoco.mj_step(sim.model, sim.data), 200),
        "  of which: servo model of 16": _cpu_us(
            lambda: bank.step(sim.horn_ticks, sim.horn_velocity, 1e-3), 200),
    }


def capacity(hand: Hand, seconds: float = 2.0) -> float:
    """Simulated seconds per wall second of the physics alone (lock-step, 16 servos on)."""
    bus = MockBus(hand)
    for servo in bus.servos:
        servo.write(A["Operating Mode"], bytes([5]))
        servo.write(A["Goal Current"], (350).to_bytes(2, "little"))
        servo.write(A["Torque Enable"], bytes([1]))
    t0 = time.perf_counter()
    bus.advance(seconds)
    return seconds / (time.perf_counter() - t0)


def _run(label: str, load: int, body: Callable[[], None]) -> None:
    print(f"\n== {label}, {'idle' if not load else f'{load} CPU-bound processes beside'} "
          f"(load average {os.getloadavg()[0]:.1f} before) ==")
    with cpu_load(load):
        body()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="per measurement [s]")
    parser.add_argument("--load", type=int, default=2, help="CPU-bound processes for 'loaded'")
    parser.add_argument("--no-rate", action="store_true", help="reply latency only")
    parser.add_argument("--breakdown", action="store_true", help="the CPU breakdown only")
    args = parser.parse_args()
    hand = Hand.load("leap_hand")
    print(f"machine: {os.cpu_count()} cores, {os.uname().sysname} {os.uname().release}, "
          f"load average {os.getloadavg()[0]:.1f}")
    print("\n== the mock's CPU per part (thread CPU time, in-process, hot) ==")
    for name, us in breakdown(hand).items():
        print(f"  {name:40s} {us:7.1f} us")
    if args.breakdown:
        return
    p50_idle = math.nan
    for load in (0, args.load):
        result: dict[str, list[float]] = {}
        _run("reply latency, raw pty host", load,
             lambda: result.update(measure_latency(args.seconds, hand)))  # noqa: B023
        for name, samples in result.items():
            print(f"  {name:32s} {_stats(samples)}")
        if not load:
            p50_idle = float(np.nanpercentile(result["fast sync read 16x10 B"], 50)) * 1e3
    rate_idle = sdk_loop = math.nan
    if not args.no_rate:
        limit, n_bytes = wire_limit_hz()
        plain_limit, plain_bytes = sync_read_wire_limit_hz()
        print(f"\n16 servos, 4 Mbps, sync write goal + fast sync read 10 B: {n_bytes} bytes a "
              f"cycle; wire limit {limit:.1f} Hz")
        for load in (0, args.load):
            def rates(load: int = load) -> None:
                nonlocal rate_idle
                for wire in (False, True):
                    rate, rtf, failed, late = measure_rate(wire, args.seconds, hand)
                    if not wire and not load:
                        rate_idle = rate
                    label = "with wire timing   " if wire else "without wire timing"
                    print(f"  cycle rate {label}: {rate:8.1f} Hz  ({rate / limit:5.1%} of the "
                          f"wire limit; real-time factor {rtf:.2f}; {failed} reads failed; "
                          f"replies late p50/p99 {late})")

            def plain_loop(load: int = load) -> None:
                nonlocal sdk_loop
                rate, rtf, failed, late = measure_rate(True, args.seconds, hand, fast=False)
                if not load:
                    sdk_loop = rate
                print(f"  plain SDK loop (sync write + SYNC READ), wire timing: {rate:8.1f} Hz  "
                      f"({rate / plain_limit:5.1%} of its wire limit {plain_limit:.1f} Hz, "
                      f"{plain_bytes} bytes a cycle; {1000.0 * rtf / rate:4.2f} physics steps "
                      f"a cycle; {failed} reads failed; replies late p50/p99 {late})")
            _run("cycle rate through dynamixel-sdk", load, rates)
            _run("plain SDK loop against dexbot mockbus --wire-timing", load, plain_loop)
        print(f"\nsimulation capacity (lock-step, 16 servos in mode 5): "
              f"{capacity(hand):5.1f}x real time")
    print(f"mockbus_reply_p50_ms={p50_idle:.3f}")
    print(f"mockbus_cycle_hz={rate_idle:.1f}")
    print(f"sdk_loop_hz={sdk_loop:.1f}")


if __name__ == "__main__":
    main()
