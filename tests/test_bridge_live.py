"""The bridge end to end: a client process streams targets over ZeroMQ to the driver's cycle on
the mock bus, and the mock's registers say what reached the servos.

The mock bus runs lock-step (each read advances the physics by one period, so the physics and
its Bus Watchdog see exactly the cycles sent, whatever the load); the bridge paces its cycles
on the wall clock, as it does live, and judges the client's silence on it. The client's phases
(tests/bridge_client.py) are told apart by their sequence numbers, never by timing, and every
wait has a generous timeout only as a safety net.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dexbot.bridge.bridge import BridgeRun, InputLostError
from dexbot.bridge.follow import FollowConfig
from dexbot.bridge.inprocess import LatestState, Mailbox
from dexbot.bridge.messages import End, State, Target, decode_published
from dexbot.bridge.transport import StatePublisher, TargetInbox
from dexbot.bus.base import TorqueMode
from dexbot.bus.codec import RawCodec
from dexbot.bus.sdk_bus import SdkBus, SdkBusConfig
from dexbot.bus.stepped_bus import SteppedBus
from dexbot.driver.log import read_log, summarise
from dexbot.driver.playback import PlaybackConfig
from dexbot.driver.safety import LimitAction
from dexbot.driver.torque import TorqueModel

RATE_HZ = 100.0
MODE = TorqueMode.CURRENT_POSITION
TIMEOUT_S = 1.0  # read and register timeouts on the in-process mock (only a lost reply waits)
CLIENT = Path(__file__).with_name("bridge_client.py")
WAIT_S = 600.0


class RecordingPublisher(StatePublisher):
    """The state publisher, keeping every message it sent (the test reads them after)."""

    def __init__(self, endpoint: str):
        super().__init__(endpoint)
        self.messages: list[bytes] = []

    def publish(self, data: bytes) -> None:
        self.messages.append(data)
        super().publish(data)


class Registers:
    """Each servo's Goal Position and Torque Enable, sampled at every read (after the lock-step
    advance): each sample holds the goal the previous cycle wrote."""

    def __init__(self, mock, run_holder):
        self.mock = mock
        self.run_holder = run_holder
        self.ids = [s.servo_id for s in mock.servos]
        self.samples: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []

    def sample(self, _fb=None) -> None:
        run = self.run_holder[0]
        goal = np.array([self.mock.register(i, "Goal Position") for i in self.ids])
        torque = np.array([self.mock.register(i, "Torque Enable") for i in self.ids])
        self.samples.append((run.player.cycles, goal, torque, self.mock.joint_positions()))


def bridge_on_mock(hand, mock, tmp_path, inbox, outbox, follow, **playback):
    holder: list[BridgeRun] = []
    registers = Registers(mock, holder)
    inner = SdkBus(
        hand, SdkBusConfig(port=mock.port, read_timeout_s=TIMEOUT_S, packet_timeout_s=TIMEOUT_S)
    )
    bus = SteppedBus(inner, mock.advance, 1.0 / RATE_HZ, after_read=registers.sample)
    config = dict(rate_hz=RATE_HZ, progress=False, hold_s=0.1, ramp_speed_rad_s=1.0)
    config.update(playback)
    run = BridgeRun(
        bus,
        hand,
        TorqueModel.for_hand(hand, MODE),
        PlaybackConfig(**config),
        follow,
        inbox,
        outbox,
        tmp_path / "bridge.playlog",
        {"hand": hand.name, "joint_names": hand.joint_names, "trajectory": "live targets"},
    )
    holder.append(run)
    return run, registers


@pytest.mark.e2e  # a client process
def test_a_client_process_streams_through_the_safety_layer(leap_hand, mock_bus, tmp_path):
    hand, mock = leap_hand, mock_bus
    inbox = TargetInbox("tcp://127.0.0.1:*")
    outbox = RecordingPublisher("tcp://127.0.0.1:*")
    follow = FollowConfig(input_timeout_s=0.2, end_after_s=60.0, first_target_s=WAIT_S)
    run, registers = bridge_on_mock(hand, mock, tmp_path, inbox, outbox, follow)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    client = subprocess.Popen(
        [sys.executable, str(CLIENT), inbox.endpoint, outbox.endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        result = run.run()  # until the client disconnects
        out, err = client.communicate(timeout=WAIT_S)
    finally:
        if client.poll() is None:
            client.kill()
    assert client.returncode == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    phases = report["phases"]
    registers.sample()  # the last goal written

    # The run ended because the client went away, as the log and the End message say.
    assert result.reason == "completed" and result.torque_off, result.status_line()
    assert "the client went away" in result.message
    messages = [decode_published(m) for m in outbox.messages]
    assert isinstance(messages[-1], End) and messages[-1].exit_status == 0
    states = [m for m in messages if isinstance(m, State)]
    log = read_log(tmp_path / "bridge.playlog")
    assert log.end is not None and log.end["exit_status"] == 0
    assert "end: completed: the client went away" in summarise(log)
    assert [s.cycle for s in states] == list(log.cycles["cycle"])  # one state per cycle
    for s, rec in zip(states, log.cycles, strict=True):  # the command the state says was sent
        if s.q_cmd_rad is None:
            assert np.isnan(rec["q_cmd_rad"]).all()
        else:
            np.testing.assert_allclose(s.q_cmd_rad, rec["q_cmd_rad"], atol=1e-6)

    # Each state's latency fields: the write of a target's cycle comes after its sending.
    timed = [s for s in states if s.target_t_send_s is not None and s.q_cmd_rad is not None]
    assert timed and all(s.t_write_s is not None for s in timed)
    assert all(s.t_write_s >= s.target_t_send_s for s in timed)

    # No out-of-limit goal reached a servo: every Goal Position sampled, in ticks, within the
    # ticks of the hand's limits; the out-of-limit targets were clamped and said so.
    codec = RawCodec(hand, MODE)
    goals = np.array([g for _, g, _, _ in registers.samples])
    goals = np.where(goals >= 2**31, goals - 2**32, goals)  # Goal Position is signed
    assert np.all(goals >= codec.tick_min) and np.all(goals <= codec.tick_max)
    lo, hi = hand.limits.lower_rad, hand.limits.upper_rad
    sent = np.array([s.q_cmd_rad for s in states if s.q_cmd_rad is not None])
    assert np.all(sent >= lo - 1e-12) and np.all(sent <= hi + 1e-12)
    flagged = [s for s in states if s.limited.get("3", "").startswith("position")]
    assert flagged and all(s.limited.get("7", "").startswith("position") for s in flagged)
    stream = set(range(phases["stream"][0], phases["stream"][1] + 1))
    assert {s.target_seq for s in flagged} <= stream
    q_max = np.max([q for _, _, _, q in registers.samples], axis=0)
    q_min = np.min([q for _, _, _, q in registers.samples], axis=0)
    assert q_max[3] <= hi[3] + 0.02 and q_min[7] >= lo[7] - 0.02  # the physics, too

    # The burst: superseded targets were skipped, not queued; its last target was used.
    used = {s.target_seq for s in states}
    burst = set(range(phases["burst"][0], phases["burst"][1] + 1))
    assert len(burst - used) > 0 and sum(s.skipped for s in states) > 0
    assert phases["settle"][1] in used

    # The gap: the bridge held. Every stale cycle after the settle phase's last target kept one
    # goal, in the bridge's command and in the servos' registers, and the hand stayed there.
    last_before_gap = phases["settle"][1]
    stale = [s for s in states if s.status == "stale" and s.target_seq == last_before_gap]
    assert len(stale) >= 5, [s.status for s in states]
    held = np.array([s.q_cmd_rad for s in stale])
    np.testing.assert_array_equal(held, np.repeat(held[:1], len(held), axis=0))
    cycles = {s.cycle for s in stale}
    in_gap = [(g, q) for k, g, _, q in registers.samples if k - 1 in cycles]  # read after write
    assert len(in_gap) >= 4
    gap_goals = np.array([g for g, _ in in_gap])
    np.testing.assert_array_equal(gap_goals, np.repeat(gap_goals[:1], len(gap_goals), axis=0))
    gap_q = np.array([q for _, q in in_gap])
    # The hand stayed at the held goal: still over the gap's second half (its first cycles may
    # see the last move settle, in simulated time) and near the goal at its end (measured:
    # 1e-6 rad and 0.014 rad).
    assert np.ptp(gap_q[len(gap_q) // 2 :], axis=0).max() < 0.005
    assert np.abs(gap_q[-1] - held[0]).max() < 0.05
    resume = set(range(phases["resume"][0], phases["resume"][1] + 1))
    assert used & resume  # and it took targets again after the gap

    # Torque off at the end, read back from the servos.
    _, _, torque, _ = registers.samples[-1]
    assert not torque.any()


def test_stop_mode_refuses_an_out_of_limit_target_and_ends_safely(leap_hand, mock_bus, tmp_path):
    hand, mock = leap_hand, mock_bus
    inbox, outbox = Mailbox(), LatestState()
    follow = FollowConfig(on_limit=LimitAction.STOP, end_after_s=60.0, first_target_s=WAIT_S)
    run, registers = bridge_on_mock(hand, mock, tmp_path, inbox, outbox, follow, realtime=False)
    inbox.put(Target({"1": 0.05}, 0, 0.0).to_json())
    calls = {"n": 0}
    original = run.source.next

    def next_target():
        calls["n"] += 1
        if calls["n"] == 20:
            inbox.put(Target({"1": 0.05, "3": 9.0}, 1, 0.0).to_json())
        return original()

    run.source.next = next_target  # type: ignore[method-assign]
    result = run.run()
    registers.sample()
    assert result.reason == "fault" and result.torque_off
    assert "target seq 1 outside the hand's limits, refused (--on-limit stop)" in result.message
    assert "joint '3' position 9 rad beyond 2.042 rad" in result.message
    assert "held for" in result.message  # --on-fault hold
    end = outbox.latest()
    assert isinstance(end, End) and end.exit_status == 2
    codec = RawCodec(hand, MODE)
    goals = np.array([g for _, g, _, _ in registers.samples])
    assert np.all(goals[:, 3] <= codec.tick_max[3])
    assert not registers.samples[-1][2].any()


def test_no_target_for_the_end_after_time_is_input_lost(leap_hand, mock_bus, tmp_path):
    hand, mock = leap_hand, mock_bus
    inbox, outbox = Mailbox(), LatestState()
    follow = FollowConfig(input_timeout_s=0.05, end_after_s=0.2, first_target_s=WAIT_S)
    run, registers = bridge_on_mock(hand, mock, tmp_path, inbox, outbox, follow)
    inbox.put(Target({"1": 0.05}, 0, 0.0).to_json())
    result = run.run()
    assert result.reason == "fault" and result.torque_off
    assert isinstance(result.error, InputLostError)
    assert "no target for" in result.message and "input lost" in result.message
    registers.sample()
    assert not registers.samples[-1][2].any()
    log = read_log(tmp_path / "bridge.playlog")
    assert log.end is not None and log.end["exit_status"] == 2


def test_the_client_going_away_in_process_ends_with_the_end_action(leap_hand, mock_bus, tmp_path):
    hand, mock = leap_hand, mock_bus
    inbox, outbox = Mailbox(), LatestState()
    follow = FollowConfig(first_target_s=WAIT_S, end_after_s=60.0)
    run, registers = bridge_on_mock(hand, mock, tmp_path, inbox, outbox, follow, realtime=False)
    original = run.source.next
    calls = {"n": 0}
    taken: list[tuple[int, int, np.ndarray]] = []  # (reads so far, cycle, target position)
    order: list[str] = []  # "r" read, "n" next(), "w" write, in the order they happen
    tap_read, tap_write = run.tap.read, run.tap.write
    run.tap.read = lambda: (order.append("r"), tap_read())[1]  # type: ignore[method-assign]
    run.tap.write = lambda cmd: (order.append("w"), tap_write(cmd))[1]  # type: ignore[method-assign]

    def next_target():
        calls["n"] += 1
        if calls["n"] == 1:
            inbox.put(Target({"2": 0.3}, 0, 0.0).to_json())
        if calls["n"] == 150:
            inbox.hang_up()
        order.append("n")
        target = original()
        taken.append((run.tap.reads, run.player.cycles, target.position_rad.copy()))
        return target

    run.source.next = next_target  # type: ignore[method-assign]
    result = run.run()
    registers.sample()
    # The target is taken inside its cycle, after that cycle's read, and is what it sends.
    reads = [r for r, _, _ in taken]
    assert reads == list(range(reads[0], reads[0] + len(reads)))  # one new read before each
    pattern = "".join(order)
    assert pattern.count("n") == len(taken) and "rnw" in pattern
    assert all(
        pattern[i - 1] == "r" and pattern[i + 1] == "w"
        for i, c in enumerate(pattern)
        if c == "n" and i + 1 < len(pattern)
    )  # read, then the take, then its write
    log = read_log(tmp_path / "bridge.playlog").cycles
    by_cycle = {int(c): rec for c, rec in zip(log["cycle"], log, strict=True)}
    for _, cycle, q in taken:
        np.testing.assert_allclose(by_cycle[cycle]["q_ref_rad"], q, atol=1e-6)
    assert result.reason == "completed" and result.exit_status == 0
    assert "ramped to the rest pose" in result.message  # --end rest
    end = outbox.latest()
    assert isinstance(end, End) and end.torque_off and end.exit_status == 0
    assert not registers.samples[-1][2].any()


def test_the_python_api_has_the_same_guarantees(leap_hand, tmp_path):
    """`Bridge` in-process on the logic fake: targets clamped and ramped, the end on stop."""
    from dexbot.bridge import Bridge
    from dexbot.bridge.api import BridgeClosedError
    from dexbot.bridge.session import BridgeRequest

    request = BridgeRequest(
        dry_run=True,
        log=tmp_path / "api.playlog",
        playback=PlaybackConfig(rate_hz=RATE_HZ, progress=False, hold_s=0.05),
        follow=FollowConfig(first_target_s=WAIT_S, end_after_s=60.0),
    )
    with Bridge(request) as bridge:
        ready = bridge.wait_ready(timeout_s=WAIT_S)
        assert ready.joint_names == tuple(leap_hand.joint_names)
        bridge.send({"3": 9.0})  # beyond the upper limit: clamped, named
        limited = None
        for _ in range(200):
            state = bridge.wait_state(timeout_s=WAIT_S)
            if isinstance(state, State) and state.limited:
                limited = state.limited
                break
            bridge.send({"3": 9.0})
        assert limited is not None and limited.get("3", "").startswith("position")
    result = bridge.result
    assert result is not None and result.reason == "completed" and result.torque_off
    assert isinstance(bridge.state(), End)
    with pytest.raises(BridgeClosedError, match="takes no more targets"):
        bridge.send({"3": 0.0})
    log = read_log(tmp_path / "api.playlog")
    assert log.end is not None and np.nanmax(log.cycles["q_cmd_rad"][:, 3]) <= 2.042 + 1e-6


def test_a_servo_fault_holds_then_torque_off_and_is_published(leap_hand, mock_bus, tmp_path):
    hand, mock = leap_hand, mock_bus
    inbox, outbox = Mailbox(), LatestState()
    seen: list[State | End] = []

    class Recording(LatestState):
        def publish(self, data: bytes) -> None:
            seen.append(decode_published(data))
            super().publish(data)

    outbox = Recording()
    follow = FollowConfig(first_target_s=WAIT_S, end_after_s=60.0)
    run, registers = bridge_on_mock(hand, mock, tmp_path, inbox, outbox, follow, realtime=False)
    inbox.put(Target({"1": 0.05}, 0, 0.0).to_json())
    mock.schedule_fault("hardware-error at=0.5 ids=2 bits=overload")
    result = run.run()
    registers.sample()
    assert result.reason == "fault" and result.torque_off, result.status_line()
    assert "hardware error" in result.message and "held for" in result.message
    assert isinstance(seen[-1], End) and seen[-1].exit_status == 2
    faults = [f for m in seen if isinstance(m, State) for f in m.faults]
    assert any("hardware error" in f for f in faults), faults
    assert {m.status for m in seen if isinstance(m, State)} >= {"tracking", "ending"}
    assert not registers.samples[-1][2].any()
