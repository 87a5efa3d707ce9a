"""Property-based tests (hypothesis): no sequence of trajectory values and read-backs makes the
driver send a goal outside the limits, or a step larger than the velocity limit allows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dexbot.bus.base import Command, Feedback, TorqueMode
from dexbot.bus.fake_bus import FakeBus
from dexbot.bus.guard import check_command
from dexbot.driver.playback import PlaybackConfig, Player
from dexbot.driver.safety import CommandLimiter, LimitAction, ReadbackLimits, validate_trajectory
from dexbot.driver.torque import TorqueModel
from dexbot.errors import SafetyError
from dexbot.robot import Hand
from dexbot.trajectory import Trajectory

HAND = Hand.load("leap_hand")
N = HAND.n_joints
LIM = HAND.limits
ANY = st.floats(allow_nan=True, allow_infinity=True, width=64)
WILD = st.one_of(ANY, st.floats(-10.0, 10.0), st.sampled_from([0.0, 1e300, -1e300]))
MODES = st.sampled_from(list(TorqueMode))
RATE_HZ = 100.0  # few cycles per example (realtime=False: no waiting), large steps


def vec(elements=WILD):
    return arrays(np.float64, N, elements=elements)


@settings(max_examples=150, deadline=None)
@given(
    mode=MODES,
    period=st.floats(1e-4, 0.05),
    start=vec(st.floats(-5, 5)),
    commands=st.lists(st.tuples(vec(), vec()), min_size=1, max_size=12),
)
def test_the_limiter_never_lets_a_goal_out(mode, period, start, commands):
    limiter = CommandLimiter(LIM, mode, period, LimitAction.CLAMP)
    limiter.reset(start)
    prev = np.clip(start, LIM.lower_rad, LIM.upper_rad)
    step = limiter.max_step_rad
    for q, i in commands:
        out = limiter.apply(Command(q, i)).command
        assert np.all(np.isfinite(out.position_rad)) and np.all(np.isfinite(out.current_A))
        check_command(out, LIM, mode)  # raises if outside
        assert np.all(np.abs(out.position_rad - prev) <= step * (1 + 1e-12) + 1e-15)
        prev = out.position_rad


def _near(fraction: float):
    """Vectors mostly inside the limits: positions near zero, currents in [−limit, limit]."""
    return st.one_of(vec(), vec(st.floats(-fraction, fraction)))


@settings(max_examples=150, deadline=None)
@given(
    mode=MODES,
    commands=st.lists(st.tuples(_near(0.02), _near(0.3)), min_size=1, max_size=6),
)
def test_stop_mode_raises_instead_of_sending(mode, commands):
    """In stop mode a goal is never changed: a command a clamping limiter (in the same state)
    would send unchanged goes out exactly as asked; any command it would limit raises
    SafetyError instead, and nothing is sent. (With the raise disabled, the limited command
    would come back clamped and the test fails.)"""
    stop = CommandLimiter(LIM, mode, 0.002, LimitAction.STOP)
    clamp = CommandLimiter(LIM, mode, 0.002, LimitAction.CLAMP)
    stop.reset(np.zeros(N))
    clamp.reset(np.zeros(N))
    for q, i in commands:
        cmd = Command(q, i)
        if clamp.apply(cmd).limited.any():
            with pytest.raises(SafetyError, match="--on-limit stop"):
                stop.apply(cmd)
            return
        out = stop.apply(cmd).command
        if mode.writes_position:
            np.testing.assert_array_equal(out.position_rad, q)
        if mode.writes_current:
            np.testing.assert_array_equal(out.current_A, i)
        check_command(out, LIM, mode)


def _plan(data: st.DataObject) -> Trajectory:
    """A plan within the limits: positions and torques anywhere inside, times far enough apart
    for the velocity limit."""
    F = data.draw(st.integers(1, 6))
    x = data.draw(arrays(np.float64, (F, N), elements=st.floats(0.0, 1.0)))
    q = LIM.lower_rad + x * (LIM.upper_rad - LIM.lower_rad)
    s = data.draw(arrays(np.float64, (F, N), elements=st.floats(-1.0, 1.0)))
    u = s * LIM.torque_Nm
    dt = np.max(np.abs(np.diff(q, axis=0)) / LIM.velocity_rad_s, axis=1) if F > 1 else []
    t = np.concatenate([[0.0], np.cumsum(np.maximum(dt, 1e-3) * 1.001)])
    qd = np.zeros_like(q)
    return Trajectory.from_plan(HAND, t, q, qd, u)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), mode=MODES)
def test_no_plan_and_no_readback_makes_the_driver_send_an_out_of_limit_goal(data, mode):
    traj = _plan(data)
    report = validate_trajectory(traj, HAND)
    assert report.ok, report.format()
    readbacks = data.draw(st.lists(st.tuples(vec(), vec(), vec()), min_size=1, max_size=8))
    start = traj.q[0] + data.draw(vec(st.floats(-0.04, 0.04)))  # may start a bit outside

    def readback(k: int, fb: Feedback) -> Feedback:
        if k < 2:  # the present pose before torque on (else the start is refused)
            return fb
        q, qd, i = readbacks[k % len(readbacks)]
        return Feedback(
            q, qd, i, fb.hardware_error, fb.alert, fb.voltage_V, fb.temperature_C, fb.time_s
        )

    bus = FakeBus(HAND, mode, start_rad=start, readback=readback)
    config = PlaybackConfig(
        rate_hz=RATE_HZ,
        ramp_speed_rad_s=6.0,
        ramp_min_s=0.02,
        hold_s=0.03,
        progress=False,
        start_tolerance_rad=0.05,
        readback=ReadbackLimits(tracking_error_rad=1e9),  # let wild read-backs through
        end=data.draw(st.sampled_from(["rest", "hold"])),
        on_fault=data.draw(st.sampled_from(["rest", "hold"])),
        realtime=False,
    )
    model = TorqueModel.for_hand(HAND, mode)
    result = Player(bus, HAND, model, config).play(traj.t, traj.q, traj.qd, traj.u)
    assert result.torque_off
    codec = bus.codec
    max_step_ticks = 1.5 * LIM.velocity_rad_s / RATE_HZ * 651.8986469 + 1.0
    prev = None
    for sent in bus.sent:
        assert np.all(sent.ticks >= codec.tick_min) and np.all(sent.ticks <= codec.tick_max)
        lo = -codec.current_limit_raw if mode is TorqueMode.CURRENT else 0
        assert np.all(sent.current_raw >= lo) and np.all(
            sent.current_raw <= codec.current_limit_raw
        )
        if prev is not None and mode.writes_position:
            assert np.all(np.abs(sent.ticks - prev) <= max_step_ticks)
        prev = sent.ticks


@pytest.mark.parametrize("mode", list(TorqueMode))
def test_the_fake_bus_refuses_an_out_of_limit_command(mode):
    bus = FakeBus(HAND, mode)
    bus.connect()
    q, i = np.zeros(N), np.zeros(N)
    if mode.writes_position:
        q = LIM.upper_rad + 0.01
    else:
        i = LIM.current_limit_A + 0.01
    with pytest.raises(SafetyError, match="out-of-limit"):
        bus.write(Command(q, i))
    assert bus.sent == []
