"""A client process for tests/test_bridge_live.py: `python bridge_client.py LISTEN PUBLISH`.

Once the bridge streams it sends, in order: targets at ~100 Hz on joint "1", out of the limits
on joints "3" and "7" for 40 of them (phase "stream"); a burst of
BURST targets as fast as it can, ending on a known pose (phase "burst"); that pose again for a
while (phase "settle"); nothing for GAP_S (phase "gap": longer than the bridge's input
timeout); a few targets more (phase "resume"); then it disconnects and exits. On stdout: one
JSON line with each phase's first and last sequence number and the wall times of the gap.
"""

from __future__ import annotations

import json
import math
import sys
import time

from dexbot.bridge.client import BridgeClient

BURST = 300
GAP_S = 2.0
BURST_POSE = {"1": 0.5, "2": 0.4}
OUT_OF_LIMITS = {"3": 3.5, "7": -2.5}  # LEAP: '3' ≤ 2.042 rad, '7' ≥ -0.366 rad


def main(listen: str, publish: str) -> int:
    phases: dict[str, list[int]] = {}

    def mark(name: str, seq: int) -> None:
        phases.setdefault(name, [seq, seq])[1] = seq

    with BridgeClient(listen, publish) as client:
        client.wait_ready(timeout_s=300)
        for k in range(100):  # ~1 s at 100 Hz, out of the limits for 0.4 s in the middle
            q = {"1": 0.3 + 0.2 * math.sin(2 * math.pi * k / 100)}
            if 30 <= k < 70:
                q.update(OUT_OF_LIMITS)
            mark("stream", client.send(q))
            time.sleep(0.01)
        for k in range(BURST):
            pose = BURST_POSE if k == BURST - 1 else {"1": 0.3 + 0.001 * k, "2": 0.2}
            mark("burst", client.send(pose))
        for _ in range(100):  # ~1 s holding the burst's pose
            mark("settle", client.send(BURST_POSE))
            time.sleep(0.01)
        gap = [time.time()]
        time.sleep(GAP_S)
        gap.append(time.time())
        for _ in range(30):
            mark("resume", client.send(BURST_POSE))
            time.sleep(0.01)
    print(json.dumps({"phases": phases, "gap_wall_s": gap}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
