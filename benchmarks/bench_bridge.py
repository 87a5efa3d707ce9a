"""The live bridge against the mock bus: cycle rate, and latency from a target's send time to its
SYNC WRITE, with a client sending at 100 Hz.

Set-up as a user's: `dexbot mockbus --wire-timing` in a process of its own (LEAP Hand, real-time
MuJoCo physics, byte times at 4 Mbps), `dexbot bridge --port PTY` in another (rate probed as
`dexbot play` probes it, unless --rate), and this process as the client: after the bridge
streams, it sends a sine target on every joint at 100 Hz for --seconds (10) and reads every
state published. A target's latency is `t_write_s` (the bridge's time.time() just after the
SYNC WRITE of the first cycle that used it) minus its `t_send_s` (the client's time.time()
when it sent it): one clock, one host. Printed: the bridge's probed rate and achieved cycle
period (from its log), latency p50 / p99 / max, targets used and superseded, and the goal (p99
within one cycle period + 1 ms). Last line: bridge_latency_p99_ms=<p99>.

    .venv/bin/python benchmarks/bench_bridge.py [--seconds 10] [--send-rate 100] [--rate HZ]
"""

from __future__ import annotations

import argparse
import math
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dexbot.bridge.client import BridgeClient
from dexbot.bridge.messages import End, State
from dexbot.driver.log import PHASE_INDEX, period_stats, read_log


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def start_mock() -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "dexbot.cli", "mockbus", "--wire-timing"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    port = proc.stdout.readline().strip() if proc.stdout else ""
    if not port:
        proc.kill()
        raise SystemExit("dexbot mockbus did not start")
    return proc, port


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="how long the client sends [s]")
    ap.add_argument("--send-rate", type=float, default=100.0, help="targets per second")
    ap.add_argument("--rate", type=float, default=None, help="bridge cycle rate (default: probed)")
    args = ap.parse_args()
    listen, publish = free_endpoint(), free_endpoint()
    mock, port = start_mock()
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "bench.playlog"
        cmd = [
            sys.executable, "-m", "dexbot.cli", "bridge", "--port", port, "--listen", listen,
            "--publish", publish, "--log", str(log_path), "--watchdog-ms", "1000",
            "--packet-timeout-ms", "250", "--first-target-s", "300",
        ]  # fmt: skip
        if args.rate is not None:
            cmd += ["--rate", str(args.rate)]
        bridge = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        sent: dict[int, float] = {}
        first_write: dict[int, float] = {}
        states = 0
        try:
            with BridgeClient(listen, publish) as client:
                ready = client.wait_ready(timeout_s=300)
                q0 = np.nan_to_num(np.asarray(ready.q_rad, dtype=float))
                names = ready.joint_names
                period = 1.0 / args.send_rate
                t0 = time.monotonic()
                k = 0
                while time.monotonic() - t0 < args.seconds:
                    s = math.sin(2 * math.pi * 0.5 * k * period)
                    seq = client.send([float(q) + 0.05 + 0.05 * s for q in q0])
                    sent[seq] = time.time()
                    while (msg := client.wait_state(0.0)) is not None:
                        if isinstance(msg, State):
                            states += 1
                            tseq, tw = msg.target_seq, msg.t_write_s
                            if tseq is not None and tw is not None and tseq not in first_write:
                                first_write[tseq] = tw
                    k += 1
                    time.sleep(max(0.0, t0 + k * period - time.monotonic()))
                client.stop_sending()
                end = client.wait_until(lambda m: isinstance(m, End), 120)
            out, err = bridge.communicate(timeout=120)
        finally:
            if bridge.poll() is None:
                bridge.kill()
            mock.terminate()
            mock.wait(timeout=30)
        run = read_log(log_path)
    cycles = run.cycles
    play = cycles[cycles["phase"] == PHASE_INDEX["play"]]
    stats = period_stats(play["period_s"][1:]) if len(play) > 1 else {}
    rate = next((e.get("rate_hz") for e in run.events if e.get("kind") == "stream"), None)
    probe = next((e["message"] for e in run.events if e.get("kind") == "rate"), "rate given")
    latency = np.array([first_write[s] - sent[s] for s in first_write if s in sent]) * 1e3
    used = len(latency)
    print(f"bridge: {len(names)} servos on {port} (dexbot mockbus --wire-timing, 4 Mbps)")
    print(f"rate: {probe}")
    if rate:
        nominal = 1e3 / float(rate)
        print(
            f"cycle: {rate:.0f} Hz, period p50 {stats.get('p50', math.nan) * 1e3:.3f} ms, "
            f"p99 {stats.get('p99', math.nan) * 1e3:.3f} ms, max "
            f"{stats.get('max', math.nan) * 1e3:.3f} ms (nominal {nominal:.3f} ms)"
        )
    print(
        f"client: {len(sent)} targets at {args.send_rate:g}/s over {args.seconds:g} s; "
        f"{used} used by a cycle, {len(sent) - used} superseded; {states} states read"
    )
    if used:
        p50, p99, worst = np.percentile(latency, 50), np.percentile(latency, 99), latency.max()
        print(f"latency send → SYNC WRITE: p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {worst:.3f} ms")
        if rate:
            goal = 1e3 / float(rate) + 1.0
            verdict = "met" if p99 <= goal else "NOT met"
            print(f"goal: p99 ≤ one cycle period + 1 ms = {goal:.3f} ms: {verdict}")
    else:
        p99 = math.nan
    print(f"bridge: {out.strip().splitlines()[-1] if out.strip() else err.strip()[-300:]}")
    if end is not None:
        print(f"end: {end.message}")
    print(f"bridge_latency_p99_ms={p99:.3f}")


if __name__ == "__main__":
    main()
