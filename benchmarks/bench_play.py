"""Live playback rate of `dexbot play` on the mock bus: 16 servos, wire timing at 4 Mbps.

Two modes.

`--side-by-side` (issue 18): one `dexbot mockbus --wire-timing` process started as a user would
(`dexbot mockbus --wire-timing --link PTY`), then, alternating, at least two rounds each: a plain
dynamixel-sdk client loop in the style of the LEAP Hand API (GroupSyncWrite of the 16 goal
positions + GroupSyncRead of position, velocity and current, free-running) and `dexbot play` of a
bundled plan (drag_box_light, planned once with `dexbot plan`) on the same port, as a user would
run it (`--port PTY`; a Bus Watchdog of 1000 ms and a 250 ms packet timeout, as `--sim` uses for
a mock bus on a shared machine). Printed per round and on average: the plain loop's rate, the
streamed rate of dexbot's play phase, each against its wire limit, the play phase's p99 period
against nominal and the communication errors; last line: play_vs_sdk_loop_ratio=<dexbot's
sustained streamed rate / the plain loop's> (goal ≥ 1.5, p99 within 20 % of nominal, no
communication errors).

Without it (the driver's own set-up):
The mock bus runs as `dexbot mockbus --wire-timing` in its own process (LEAP Hand, real-time
MuJoCo physics, byte times at 4 Mbps and each servo's Return Delay Time); the driver plays a
synthetic 4 s trajectory through dynamixel-sdk exactly as `dexbot play --sim` does (probe, ramp
in, stream, ramp out, torque off). Printed: the wire limit of one cycle (sync write + fast sync
read, bytes × 10 bits / baud), the probed and the achieved stream rate, the period jitter
(p50, p99, max, and p99 relative to nominal), the deadline misses and the largest tracking error,
beside the goal (≥ 500 Hz sustained, p99 period within 20 % of nominal) and the LEAP Hand API's
30–90 Hz. Also: the rate the probe finds in wall time on the logic fake bus whose cycle sleeps
2 ms (the probe's own overhead; the test suite checks the probe on a simulated clock). Last line:
play_rate_hz=<achieved rate>.

    .venv/bin/python benchmarks/bench_play.py [--rate HZ] [--seconds S]
    .venv/bin/python benchmarks/bench_play.py --side-by-side [--rounds N] [--loop-seconds S]
    .venv/bin/python benchmarks/bench_play.py --two-hands [--rate HZ] [--seconds S]

`--two-hands` (issue 15): two `dexbot mockbus --wire-timing` processes (one pty per hand, as a
rig has one adapter per hand) and `dexbot play` of a plan of two LEAP Hands (the synthetic
sweep under the roles right and left, format_version 2) with `--port right=... --port
left=...`, as a user runs it: the probed and achieved rate of the one cycle that reads and
writes both hands, its p99 period against nominal, the communication errors and the wire
time (the writes in turn, the replies overlapped). Last line: two_hand_play_rate_hz=<rate>.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dexbot.bus.base import TorqueMode
from dexbot.bus.fake_bus import FakeBus
from dexbot.bus.sdk_bus import SdkBus, SdkBusConfig
from dexbot.driver.log import PHASE_INDEX, CycleLog, period_stats, read_log
from dexbot.driver.playback import PlaybackConfig, Player
from dexbot.driver.session import SIM_PACKET_TIMEOUT_S, SIM_WATCHDOG_MS
from dexbot.driver.torque import TorqueModel
from dexbot.mockbus.process import mock_bus_process
from dexbot.robot import Hand

GOAL_RATE_HZ = 500.0
GOAL_P99 = 0.20


def synthetic_plan(hand: Hand, seconds: float) -> tuple[np.ndarray, ...]:
    """A slow sweep of every joint around 30 % of its range, 50 frames per second."""
    lim = hand.limits
    t = np.linspace(0.0, seconds, int(50 * seconds) + 1)
    centre = np.clip(0.3 * (lim.lower_rad + lim.upper_rad), lim.lower_rad, lim.upper_rad)
    q = centre + 0.25 * np.sin(2 * np.pi * t / 2.0)[:, None] * np.ones(hand.n_joints)
    q = np.clip(q, lim.lower_rad, lim.upper_rad)
    qd = np.gradient(q, t, axis=0)
    return t, q, qd, np.full_like(q, 0.02)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=None, help="stream rate [Hz] (default: probed)")
    ap.add_argument("--seconds", type=float, default=4.0, help="trajectory length [s]")
    ap.add_argument("--spin-ms", type=float, default=0.1, help="busy-wait before deadlines [ms]")
    ap.add_argument("--side-by-side", action="store_true", help="plain SDK loop vs dexbot play")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of each (side by side)")
    ap.add_argument("--loop-seconds", type=float, default=4.0, help="plain loop per round [s]")
    ap.add_argument("--plan", type=Path, help="plan to play (default: drag_box_light, planned)")
    ap.add_argument(
        "--two-hands", action="store_true", help="dexbot play of two hands, each on its own mock"
    )
    args = ap.parse_args()
    if args.side_by_side:
        side_by_side(args)
        return
    if args.two_hands:
        two_hands(args)
        return
    hand = Hand.load("leap_hand")
    arrays = synthetic_plan(hand, args.seconds)
    model = TorqueModel.for_hand(hand, TorqueMode.CURRENT_POSITION)
    config = PlaybackConfig(
        rate_hz=args.rate, progress=False, ramp_speed_rad_s=1.0, spin_s=args.spin_ms * 1e-3
    )
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "bench.playlog"
        t0 = time.perf_counter()
        with mock_bus_process(hand) as (port, note):
            print(note)
            bus = SdkBus(
                hand,
                SdkBusConfig(
                    port=port,
                    read_timeout_s=SIM_PACKET_TIMEOUT_S,
                    packet_timeout_s=SIM_PACKET_TIMEOUT_S,
                    watchdog_ms=SIM_WATCHDOG_MS,
                ),
            )
            log = CycleLog(log_path, {"hand": hand.name, "joint_names": hand.joint_names})
            result = Player(bus, hand, model, config, log).play(*arrays)
        elapsed = time.perf_counter() - t0
        run = read_log(log_path)
    wire = bus.wire_time()
    play = run.cycles[run.cycles["phase"] == PHASE_INDEX["play"]]
    if len(play) > 1:
        achieved = (len(play) - 1) / float(play["t_s"][-1] - play["t_s"][0])
    else:
        achieved = float("nan")
    st = period_stats(play["period_s"][1:])
    nominal = 1.0 / result.rate_hz
    busy = np.percentile(play["busy_s"], [50, 99]) if len(play) else [np.nan, np.nan]
    p99_rel = abs(st["p99"] - nominal) / nominal
    print(f"bus: {bus.info.read_method}, {bus.info.layout} layout, {bus.baud} bps, 16 servos")
    rate_event = next((e for e in run.events if e.get("kind") == "rate"), None)
    if rate_event is not None:
        print(rate_event["message"])
    print(
        f"wire: {wire * 1e3:.3f} ms per cycle (sync write {14 + 16 * (1 + bus.write_length)} B, "
        f"request {14 + 16} B, fast reply {8 + 16 * (bus.read_length + 4)} B) → wire limit "
        f"{1 / wire:.0f} Hz"
    )
    print(
        f"cycle work (write + read + checks + log): p50 {busy[0] * 1e3:.3f} ms, "
        f"p99 {busy[1] * 1e3:.3f} ms"
    )
    print(
        f"stream rate: {result.rate_hz:.0f} Hz {'(probed)' if args.rate is None else '(set)'}, "
        f"achieved {achieved:.1f} Hz over {len(play)} cycles"
    )
    print(
        f"period: p50 {st['p50'] * 1e3:.3f} ms, p99 {st['p99'] * 1e3:.3f} ms "
        f"({p99_rel * 100:.1f} % from nominal {nominal * 1e3:.3f} ms), max {st['max'] * 1e3:.3f} ms"
    )
    print(
        f"deadline misses: {result.deadline_misses} of {result.cycles} cycles; "
        f"communication errors: {result.comm_errors}"
    )
    print(
        f"largest tracking error: {result.max_tracking_error_rad:.4f} rad; outcome: "
        f"{result.status_line()}; wall time {elapsed:.1f} s"
    )
    ok = achieved >= GOAL_RATE_HZ and p99_rel <= GOAL_P99
    print(
        f"goal (≥ {GOAL_RATE_HZ:.0f} Hz, p99 within {GOAL_P99 * 100:.0f} %): "
        f"{'met' if ok else 'NOT met'}; LEAP Hand API: 30–90 Hz"
    )
    print(
        f"probe on a logic bus with 2 ms cycles (wall time): {fake_probe(hand, arrays):.0f} Hz "
        f"(ideal 0.85 / 2 ms = 425 Hz, floored to 10 Hz: 420 Hz)"
    )
    print(f"play_rate_hz={achieved:.1f}")


def two_hands(args: argparse.Namespace) -> None:
    from dexbot.trajectory import MultiPlan, ObjectTrack, Trajectory

    hand = Hand.load("leap_hand")
    t, q, qd, u = synthetic_plan(hand, args.seconds)
    right = Trajectory.from_plan(hand, t, q, qd, u)
    left = Trajectory.from_plan(hand, t, q, qd, u)  # the same sweep on the other hand
    box = ObjectTrack("box", right.object_pos, right.object_quat)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    with tempfile.TemporaryDirectory() as tmp:
        plan = MultiPlan(t=t, hands={"right": right, "left": left}, objects={"box": box})
        plan_path = plan.save(Path(tmp) / "two.npz")
        mocks = [
            subprocess.Popen([*DEXBOT, "mockbus", "--wire-timing"], stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True)
            for _ in range(2)
        ]
        try:
            ports = [m.stdout.readline().strip() if m.stdout else "" for m in mocks]
            log = Path(tmp) / "two.playlog"
            cmd = [*DEXBOT, "play", str(plan_path), "--port", f"right={ports[0]}", "--port",
                   f"left={ports[1]}", "--no-progress", "--log", str(log), "--watchdog-ms",
                   "1000", "--packet-timeout-ms", "250"]
            if args.rate is not None:
                cmd += ["--rate", str(args.rate)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        finally:
            for m in mocks:
                m.terminate()
                m.wait(timeout=30)
        run = read_log(log)
    play = run.cycles[run.cycles["phase"] == PHASE_INDEX["play"]]
    stream = next((e for e in run.events if e.get("kind") == "stream"), {})
    rate_event = next((e for e in run.events if e.get("kind") == "rate"), None)
    nominal = 1.0 / float(stream.get("rate_hz", float("nan")))
    achieved = (len(play) - 1) / float(play["t_s"][-1] - play["t_s"][0])
    st = period_stats(play["period_s"][1:])
    stats = (run.end or {}).get("stats", {})
    one = SdkBus(hand, SdkBusConfig(port="(two hands)")).wire_time()
    write = (14 + 16 * (1 + 6)) * 10 / 4e6
    print(rate_event["message"] if rate_event else "(rate given)")
    print(
        f"wire: {one * 1e3:.3f} ms per hand; both in one cycle {2 * one * 1e3:.3f} ms in turn, "
        f"{(one + write) * 1e3:.3f} ms with the replies overlapped → wire limit "
        f"{1 / (one + write):.0f} Hz"
    )
    print(
        f"stream rate {1 / nominal:.0f} Hz, achieved {achieved:.1f} Hz over {len(play)} cycles; "
        f"period p99 {st['p99'] * 1e3:.3f} ms ({abs(st['p99'] - nominal) / nominal * 100:.1f} % "
        f"from nominal); deadline misses {stats.get('deadline_misses')}, communication errors "
        f"{stats.get('cycles_without_readback')}; exit {proc.returncode}"
    )
    print(f"two_hand_play_rate_hz={achieved:.1f}")


def fake_probe(hand: Hand, arrays: tuple[np.ndarray, ...]) -> float:
    """The rate the probe picks on a FakeBus whose every read sleeps 2 ms [Hz]."""

    def slow(k: int, fb: object) -> object:
        time.sleep(0.002)
        return fb

    t, q, qd, u = (a[:26] for a in arrays)  # half a second is enough after the probe
    bus = FakeBus(hand, TorqueMode.CURRENT_POSITION, start_rad=q[0], readback=slow)  # type: ignore[arg-type]
    config = PlaybackConfig(progress=False, ramp_speed_rad_s=5.0, ramp_min_s=0.02, hold_s=0.02)
    model = TorqueModel.for_hand(hand, TorqueMode.CURRENT_POSITION)
    return Player(bus, hand, model, config).play(t, q, qd, u).rate_hz


# ---------------------------------------------------------------------------------------------
# Side by side: the plain dynamixel-sdk loop and `dexbot play`, on one `dexbot mockbus`
# ---------------------------------------------------------------------------------------------
DEXBOT = [sys.executable, "-m", "dexbot.cli"]
GOAL_RATIO = 1.5


def sdk_loop(port_path: str, ids: list[int], seconds: float) -> dict[str, float]:
    """The simplest client: GroupSyncWrite of every goal position + GroupSyncRead of present
    position, velocity and current (10 bytes at 126), free-running for `seconds` [s] (the LEAP
    Hand API's loop, holding the present pose). Rate [Hz], period p99 [s], comm errors."""
    from dynamixel_sdk import (
        COMM_SUCCESS,
        GroupSyncRead,
        GroupSyncWrite,
        PacketHandler,
        PortHandler,
    )

    port, ph = PortHandler(port_path), PacketHandler(2.0)
    port.openPort()
    port.setBaudRate(4_000_000)
    try:
        goal = {}
        for i in ids:
            ph.write1ByteTxRx(port, i, 98, 0)  # Bus Watchdog off (a run may have left it on)
            goal[i], _, _ = ph.read4ByteTxRx(port, i, 132)
            ph.write1ByteTxRx(port, i, 64, 1)
        write = GroupSyncWrite(port, ph, 116, 4)
        read = GroupSyncRead(port, ph, 126, 10)
        for i in ids:
            read.addParam(i)
        errors = 0
        stamps = []
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            write.clearParam()
            for i in ids:
                g = goal[i]
                write.addParam(i, [g & 0xFF, (g >> 8) & 0xFF, (g >> 16) & 0xFF, (g >> 24) & 0xFF])
            write.txPacket()
            if read.txRxPacket() != COMM_SUCCESS:
                errors += 1
            for i in ids:
                read.getData(i, 132, 4), read.getData(i, 128, 4), read.getData(i, 126, 2)
            stamps.append(time.perf_counter())
        for i in ids:
            ph.write1ByteTxRx(port, i, 64, 0)
    finally:
        port.closePort()
    periods = np.diff(stamps)
    return {
        "rate_hz": (len(stamps) - 1) / (stamps[-1] - stamps[0]),
        "p99_s": float(np.percentile(periods, 99)),
        "errors": float(errors),
        "cycles": float(len(stamps)),
    }


def dexbot_play(plan: Path, port: str, log: Path) -> dict[str, float]:
    """`dexbot play PLAN --port PORT`, as a user runs it; its play phase from the log."""
    cmd = [*DEXBOT, "play", str(plan), "--port", port, "--no-progress", "--log", str(log)]
    cmd += ["--watchdog-ms", "1000", "--packet-timeout-ms", "250"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    run = read_log(log)
    play = run.cycles[run.cycles["phase"] == PHASE_INDEX["play"]]
    rate_event = next((e for e in run.events if e.get("kind") == "rate"), {})
    stream = next((e for e in run.events if e.get("kind") == "stream"), {})
    nominal = 1.0 / float(stream.get("rate_hz", float("nan")))
    st = period_stats(play["period_s"][1:])
    end = run.end or {}
    stats = end.get("stats", {})
    return {
        "rate_hz": (len(play) - 1) / float(play["t_s"][-1] - play["t_s"][0]),
        "nominal_s": nominal,
        "p99_s": st["p99"],
        "errors": float(stats.get("cycles_without_readback", -1)),
        "misses": float(stats.get("deadline_misses", -1)),
        "cycles": float(len(play)),
        "exit": float(proc.returncode),
        "probe": rate_event.get("message", "(rate given)"),
        "busy_p50_s": float(np.percentile(play["busy_s"], 50)),
    }


def side_by_side(args: argparse.Namespace) -> None:
    hand = Hand.load("leap_hand")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    with tempfile.TemporaryDirectory() as tmp:
        plan = args.plan
        if plan is None:
            plan = Path(tmp) / "drag_box_light.npz"
            subprocess.run(
                [*DEXBOT, "plan", "drag_box_light", "-o", str(plan), "--quiet"],
                check=True,
                env=env,
                capture_output=True,
                timeout=900,
            )
        link = Path(tmp) / "tty"
        mock = subprocess.Popen(
            [*DEXBOT, "mockbus", "--hand", "leap_hand", "--wire-timing", "--link", str(link)],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        try:
            assert mock.stdout is not None
            mock.stdout.readline()  # the pty's path, once it is up
            port = str(link)
            loops, plays = [], []
            for r in range(args.rounds):
                loop = sdk_loop(port, list(hand.servo_ids), args.loop_seconds)
                loops.append(loop)
                print(
                    f"round {r + 1}: plain SDK loop {loop['rate_hz']:.0f} Hz over "
                    f"{loop['cycles']:.0f} cycles, p99 period {loop['p99_s'] * 1e3:.2f} ms, "
                    f"{loop['errors']:.0f} comm errors"
                )
                played = dexbot_play(plan, port, Path(tmp) / f"round{r}.playlog")
                plays.append(played)
                p99_rel = (played["p99_s"] - played["nominal_s"]) / played["nominal_s"]
                print(
                    f"round {r + 1}: dexbot play {played['rate_hz']:.0f} Hz streamed (nominal "
                    f"{1 / played['nominal_s']:.0f} Hz) over {played['cycles']:.0f} cycles, p99 "
                    f"period {played['p99_s'] * 1e3:.2f} ms ({p99_rel:+.0%} of nominal), "
                    f"{played['misses']:.0f} deadline misses, {played['errors']:.0f} comm "
                    f"errors, work p50 {played['busy_p50_s'] * 1e3:.2f} ms, exit "
                    f"{played['exit']:.0f}; {played['probe']}"
                )
        finally:
            mock.terminate()
            mock.wait(timeout=10)
    n = hand.n_joints
    ours = SdkBus(hand, SdkBusConfig(port="/dev/null"))
    wire_ours = ours.wire_time()
    wire_loop = (14 + n * 5 + 14 + n + n * (11 + 10)) * 10 / 4_000_000  # write + request + replies
    loop_rate = float(np.mean([x["rate_hz"] for x in loops]))
    play_rate = float(np.mean([x["rate_hz"] for x in plays]))
    worst_p99 = max((x["p99_s"] - x["nominal_s"]) / x["nominal_s"] for x in plays)
    errors = sum(x["errors"] for x in plays)
    print(
        f"plain SDK loop: {loop_rate:.0f} Hz = {loop_rate * wire_loop:.0%} of its wire limit "
        f"{1 / wire_loop:.0f} Hz (sync write 94 B, request 30 B, 16 status packets 336 B)"
    )
    print(
        f"dexbot play: {play_rate:.0f} Hz = {play_rate * wire_ours:.0%} of its wire limit "
        f"{1 / wire_ours:.0f} Hz (sync write {14 + n * (1 + ours.write_length)} B, request "
        f"{14 + n} B, fast reply {8 + n * (ours.read_length + 4)} B); worst p99 period "
        f"{worst_p99:+.0%} of nominal; {errors:.0f} comm errors"
    )
    ratio = play_rate / loop_rate
    ok = ratio >= GOAL_RATIO and worst_p99 <= GOAL_P99 and errors == 0
    print(
        f"goal (ratio ≥ {GOAL_RATIO}, p99 within {GOAL_P99:.0%}, no comm errors): "
        f"{'met' if ok else 'NOT met'}; load average {os.getloadavg()[0]:.2f} at the end"
    )
    print(f"play_vs_sdk_loop_ratio={ratio:.2f}")


if __name__ == "__main__":
    main()
