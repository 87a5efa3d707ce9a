"""Live playback rate of `dexbot play` on the mock bus: 16 servos, wire timing at 4 Mbps.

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

    /work/venv/bin/python benchmarks/bench_play.py [--rate HZ] [--seconds S]
"""

from __future__ import annotations

import argparse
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
    args = ap.parse_args()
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
        f"(ideal 1 / (1.3 × 2 ms) = 385 Hz)"
    )
    print(f"play_rate_hz={achieved:.1f}")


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


if __name__ == "__main__":
    main()
