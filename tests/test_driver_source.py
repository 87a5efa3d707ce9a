"""The seam through which targets reach the driver's cycle (`dexbot.driver.source`), and the
deadline-miss budget: a live source goes through the same limiter, checks and safe end as a
plan; timing is on a simulated clock (nothing here depends on the machine's speed)."""

from __future__ import annotations

import numpy as np
import pytest

from dexbot.bus.base import TorqueMode
from dexbot.bus.fake_bus import FakeBus
from dexbot.driver.clock import MissBudget
from dexbot.driver.log import PHASE_INDEX, CycleLog, read_log
from dexbot.driver.playback import EndAction, PlaybackConfig, Player, SimulatedClock
from dexbot.driver.safety import ReadbackLimits
from dexbot.driver.source import Target, TargetSource, TrajectorySource
from dexbot.driver.torque import TorqueModel

MODE = TorqueMode.CURRENT_POSITION
PLAY = PHASE_INDEX["play"]


class ScriptedSource(TargetSource):
    """A live source: per cycle the next entry of `script` (a pose [rad], or None: no new
    target); no stream known in advance, no ramp-in target."""

    def __init__(self, script: list[np.ndarray | None]):
        self.script = script
        self.k = 0
        self.rate_hz = 0.0

    def begin(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.k = 0

    def first(self) -> Target | None:
        return None

    def next(self) -> Target | None:
        entry = self.script[self.k]
        self.k += 1
        if entry is None:
            return None
        z = np.zeros_like(entry)
        return Target(self.k / self.rate_hz, entry, z, z)

    @property
    def finished(self) -> bool:
        return self.k >= len(self.script)

    @property
    def index(self) -> int:
        return self.k


def config(**kw):
    base = dict(rate_hz=500.0, ramp_speed_rad_s=5.0, ramp_min_s=0.02, hold_s=0.02, progress=False)
    base.update(kw)
    return PlaybackConfig(**base)


def player(hand, tmp_path, start, config_=None, clock=None, readback=None):
    bus = FakeBus(hand, MODE, start_rad=start, readback=readback)
    log = CycleLog(tmp_path / "run.playlog", {"hand": hand.name, "joint_names": hand.joint_names})
    model = TorqueModel.for_hand(hand, MODE)
    return Player(bus, hand, model, config_ or config(), log, clock=clock), bus


def mid(hand):
    lim = hand.limits
    return 0.5 * (lim.lower_rad + lim.upper_rad)


def test_a_live_source_is_held_between_targets_and_limited_like_a_plan(leap_hand, tmp_path):
    """Cycles without a new target hold the last one; a target beyond the limits is clamped
    (the limiter's position limit and velocity step), never sent as asked."""
    lim = leap_hand.limits
    start = mid(leap_hand)
    near = start + 0.001
    beyond = lim.upper_rad + 1.0  # far outside: clamped to the limit, reached in steps
    script = [near, None, None, near + 0.001, None, *[beyond] * 300]
    # A generous tracking limit: the fake servos lag the clamped steps (the tracking check has
    # tests of its own); the reference is the target clipped to the limits.
    cfg = config(realtime=False, readback=ReadbackLimits(tracking_error_rad=3.0))
    p, bus = player(leap_hand, tmp_path, start, config_=cfg)
    result = p.run(ScriptedSource(script))
    assert result.ok, result.status_line()
    cycles = read_log(tmp_path / "run.playlog").cycles
    play = cycles[cycles["phase"] == PLAY]
    assert len(play) == len(script) and result.planned_play_cycles == len(script)
    ref = play["q_ref_rad"]
    np.testing.assert_allclose(ref[1], near, rtol=0, atol=1e-6)  # held
    np.testing.assert_allclose(ref[2], near, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ref[4], near + 0.001, rtol=0, atol=1e-6)
    cmd = play["q_cmd_rad"].astype(float)
    step = p.limiter.max_step_rad
    assert np.all(np.abs(np.diff(cmd, axis=0)) <= step * (1 + 1e-6) + 1e-6)
    assert np.all(cmd <= lim.upper_rad + 1e-6)
    np.testing.assert_allclose(cmd[-1], lim.upper_rad, atol=1e-6)  # clamped at the limit
    assert sum(result.limited.values()) > 0
    np.testing.assert_allclose(ref[-1], lim.upper_rad, atol=1e-6)  # the reference, clipped
    assert all(np.all(s.ticks <= bus.codec.tick_max) for s in bus.sent)  # what was encoded


def test_a_live_source_without_targets_holds_the_present_pose(leap_hand, tmp_path):
    start = mid(leap_hand)
    p, _ = player(leap_hand, tmp_path, start, config_=config(realtime=False))
    result = p.run(ScriptedSource([None] * 20))
    assert result.ok, result.status_line()
    play = read_log(tmp_path / "run.playlog").cycles
    play = play[play["phase"] == PLAY]
    np.testing.assert_allclose(
        play["q_cmd_rad"], np.broadcast_to(start, (20, len(start))), atol=1e-6
    )


def test_a_plan_is_a_trajectory_source(leap_hand, tmp_path):
    """`play(t, q, qd, u)` is `run(TrajectorySource(...))`: the same records, cycle by cycle."""
    t = np.linspace(0.0, 0.1, 6)
    q = mid(leap_hand) + 0.05 * t[:, None]
    arrays = (t, q, np.gradient(q, t, axis=0), np.full_like(q, 0.02))
    logs = []
    for k, how in enumerate(("play", "run")):
        sub = tmp_path / str(k)
        sub.mkdir()
        p, _ = player(leap_hand, sub, q[0], config_=config(realtime=False))
        if how == "play":
            p.play(*arrays)
        else:
            p.run(TrajectorySource(*arrays))
        logs.append(read_log(sub / "run.playlog").cycles)
    for key in ("phase", "q_ref_rad", "q_cmd_rad", "i_cmd_A", "t_plan_s"):
        np.testing.assert_array_equal(logs[0][key], logs[1][key])


def test_the_miss_budget_counts_windows():
    budget = MissBudget(0.01, 200)  # 2 misses allowed per window of 200
    over = [budget.add(k in (3, 50, 120)) for k in range(200)]
    assert over.index(True) == 120 and sum(over) == 1  # the third miss, once
    over = [budget.add(k in (0, 1)) for k in range(200)]  # the next window starts afresh
    assert not any(over) and budget.windows_over == 1 and budget.worst == 3


@pytest.mark.parametrize("on_overrun", ["warn", "stop"])
def test_deadline_misses_over_budget_are_said_or_stop_the_run(leap_hand, tmp_path, on_overrun):
    """On a simulated clock: every 20th read of the play phase takes 5 ms at 500 Hz (a miss
    each), 5 % of the cycles, over the 1 % budget. "warn" says so once and plays on; "stop"
    ends the run as a fault through the on_fault action (hold), torque off."""
    clock = SimulatedClock()
    players: list[Player] = []

    def slow(k, fb):
        if players and players[0].phase == "play" and k % 20 == 0:
            clock.advance(0.005)
        return fb

    t = np.linspace(0.0, 1.0, 11)
    q = np.broadcast_to(mid(leap_hand), (11, leap_hand.n_joints)).copy()
    cfg = config(miss_window=100, on_overrun=on_overrun, spin_s=0.0)
    p, _ = player(leap_hand, tmp_path, q[0], config_=cfg, clock=clock, readback=slow)
    players.append(p)
    result = p.play(t, q, np.zeros_like(q), np.full_like(q, 0.02))
    over = [n for n in result.notes if "deadline misses over budget" in n]
    assert len(over) == 1 and "more than 1 of 100 cycles" in over[0]
    if on_overrun == "warn":
        assert result.ok, result.status_line()
    else:
        assert result.reason == "fault" and "--on-overrun stop" in result.message
        assert result.torque_off and "held for" in result.message
        assert p.config.on_fault is EndAction.HOLD
