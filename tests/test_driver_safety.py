"""The driver's safety pieces on their own: validation report, limiter, codec, torque model,
read-back checks and the communication budget (no bus)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dexbot.bus.base import Command, Feedback, TorqueMode
from dexbot.bus.codec import RawCodec
from dexbot.bus.guard import check_command
from dexbot.driver.safety import (
    CommandLimiter,
    CommBudget,
    FeedbackMonitor,
    LimitAction,
    ReadbackLimits,
    TrajectoryRefusedError,
    align_to_hand,
    read_trajectory,
    validate_trajectory,
)
from dexbot.driver.torque import TorqueModel, fit_stiffness, nominal_stiffness
from dexbot.errors import BusError, ConfigError, SafetyError, ServoFaultError, TrajectoryError
from dexbot.servo import to_signed, to_unsigned
from dexbot.servo.facts import describe_hardware_error
from dexbot.trajectory import Trajectory


def make_traj(hand, F=21, duration=1.0, amplitude=0.2, u=0.02):
    t = np.linspace(0.0, duration, F)
    mid = 0.5 * (hand.limits.lower_rad + hand.limits.upper_rad)
    q = mid + amplitude * np.sin(2 * np.pi * t / duration)[:, None]
    qd = np.gradient(q, t, axis=0)
    return Trajectory.from_plan(hand, t, q, qd, np.full_like(q, u))


# -- validation ---------------------------------------------------------------------------------
def test_a_plan_within_the_limits_passes(leap_hand):
    report = validate_trajectory(make_traj(leap_hand), leap_hand)
    assert report.ok, report.format()


def test_every_violation_is_reported_with_joint_time_value_and_limit(leap_hand):
    traj = make_traj(leap_hand)
    traj.q[5, 3] = np.nan  # NaN on joint '3' at frame 5
    traj.q[10:13, 1] = leap_hand.limits.upper_rad[1] + 0.3  # a run of 3 frames too high
    traj.u[7, 2] = 1.0  # beyond the torque limit (0.18 N·m)
    traj.joint_names[4] = "palm"  # unknown joint (and joint '4' missing)
    traj.servo_ids[6] = 9  # joint '6' is servo 6
    traj.t[15] = traj.t[14]  # time does not increase
    report = validate_trajectory(traj, leap_hand)
    assert not report.ok
    kinds = report.counts()
    for kind in ("nan", "position", "torque", "joint", "servo id", "time", "velocity"):
        assert kind in kinds, report.format()
    pos = [v for v in report.violations if v.kind == "position"]
    assert len(pos) == 1 and pos[0].joint == "1" and pos[0].frames == 3
    assert pos[0].t_s == pytest.approx(traj.t[10])
    assert pos[0].value == pytest.approx(leap_hand.limits.upper_rad[1] + 0.3)
    assert pos[0].limit == pytest.approx(leap_hand.limits.upper_rad[1])
    nan = [v for v in report.violations if v.kind == "nan"]
    assert nan and nan[0].joint == "3" and nan[0].t_s == pytest.approx(traj.t[5])
    torque = next(v for v in report.violations if v.kind == "torque")
    assert torque.joint == "2" and torque.value == 1.0
    assert torque.limit == pytest.approx(leap_hand.limits.torque_Nm[2])
    text = report.format()
    assert "'palm'" in text and "unknown" in text and "['4']" in text
    with pytest.raises(TrajectoryRefusedError) as info:
        report.raise_if_failed()
    assert isinstance(info.value, TrajectoryError) and info.value.report is report
    message = str(info.value)
    assert "\n" not in message
    # The one line lists the first violations (what `dexbot validate` prints), then a count.
    for v in report.violations[:5]:
        assert " ".join(str(v).split()) in message
    assert message.endswith(f"; and {len(report.violations) - 5} more")


def test_the_step_limit_is_the_velocity_limit(leap_hand):
    """The run-time step limit is velocity limit × period (formerly 1.5 × that); a factor
    above 1 is refused."""
    from dexbot.driver.playback import PlaybackConfig

    limiter = CommandLimiter(leap_hand.limits, TorqueMode.CURRENT_POSITION, 0.002)
    np.testing.assert_allclose(
        limiter.max_step_rad, leap_hand.limits.velocity_rad_s * 0.002, rtol=2e-6
    )
    assert PlaybackConfig().step_factor == 1.0
    with pytest.raises(ConfigError, match=r"step_factor=1\.5; expected 0 < factor ≤ 1"):
        PlaybackConfig(step_factor=1.5)


def test_joints_are_matched_by_name_not_by_column(leap_hand):
    traj = make_traj(leap_hand)
    perm = np.random.default_rng(0).permutation(leap_hand.n_joints)
    traj.joint_names = [traj.joint_names[k] for k in perm]
    traj.servo_ids = [traj.servo_ids[k] for k in perm]
    q_orig = traj.q.copy()
    traj.q, traj.qd, traj.u = traj.q[:, perm], traj.qd[:, perm], traj.u[:, perm]
    for key in list(traj.limits):
        traj.limits[key] = traj.limits[key][perm]
    report = validate_trajectory(traj, leap_hand)
    assert report.ok, report.format()
    _, q, _, _ = align_to_hand(traj, leap_hand)
    np.testing.assert_array_equal(q, q_orig)


def test_speed_beyond_the_velocity_limit_is_refused(leap_hand):
    traj = make_traj(leap_hand, F=11, duration=0.1, amplitude=0.5)  # ~31 rad/s peaks
    report = validate_trajectory(traj, leap_hand)
    assert "velocity" in report.counts()
    v = next(x for x in report.violations if x.kind == "velocity")
    assert abs(v.value) > v.limit == pytest.approx(leap_hand.limits.velocity_rad_s[0])


def test_a_nan_file_is_read_and_every_nan_reported(leap_hand, tmp_path):
    traj = make_traj(leap_hand)
    path = traj.save(tmp_path / "ok.npz")
    data = dict(np.load(path))
    data["q"] = data["q"].copy()
    data["q"][2, 0] = np.nan
    data["q"][9, 8] = np.inf
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(TrajectoryError):
        Trajectory.load(tmp_path / "bad.npz")  # stops at the first
    bad = read_trajectory(tmp_path / "bad.npz")
    report = validate_trajectory(bad, leap_hand)
    nans = sorted((v.joint, round(v.t_s, 9)) for v in report.violations if v.kind == "nan")
    assert nans == [("0", round(traj.t[2], 9)), ("8", round(traj.t[9], 9))], report.format()


# -- the limiter --------------------------------------------------------------------------------
def test_limiter_clamps_position_step_current_and_nan(leap_hand):
    lim = leap_hand.limits
    limiter = CommandLimiter(lim, TorqueMode.CURRENT_POSITION, 0.002)
    start = np.zeros(16)
    limiter.reset(start)
    ask = np.zeros(16)
    ask[0] = 10.0  # far beyond the upper limit and the step
    ask[1] = 0.001  # fine
    ask[2] = np.nan
    cur = np.full(16, 0.1)
    cur[3] = 5.0
    cur[4] = -1.0
    res = limiter.apply(Command(ask, cur))
    q, i = res.command.position_rad, res.command.current_A
    assert q[0] == pytest.approx(limiter.max_step_rad[0])
    assert q[1] == 0.001
    assert q[2] == 0.0
    assert i[3] == pytest.approx(lim.current_limit_A[3]) and i[4] == 0.0
    assert set(np.flatnonzero(res.limited)) == {0, 2, 3, 4}
    kinds = {(k, j) for k, j, _, _ in res.reasons}
    assert {("position", 0), ("step", 0), ("nan", 2), ("current", 3), ("current", 4)} <= kinds
    stop = CommandLimiter(lim, TorqueMode.CURRENT_POSITION, 0.002, LimitAction.STOP)
    stop.reset(start)
    with pytest.raises(SafetyError, match="joint '0'"):
        stop.apply(Command(ask, cur))
    np.testing.assert_array_equal(stop.last_position_rad, start)  # nothing was accepted


def test_limiter_refuses_to_run_unanchored(leap_hand):
    limiter = CommandLimiter(leap_hand.limits, TorqueMode.POSITION, 0.002)
    with pytest.raises(SafetyError, match="anchored"):
        limiter.apply(Command(np.zeros(16), np.zeros(16)))


def test_check_command_is_the_last_guard(leap_hand):
    lim = leap_hand.limits
    check_command(
        Command(lim.upper_rad.copy(), lim.current_limit_A.copy()), lim, TorqueMode.CURRENT_POSITION
    )
    q = lim.upper_rad.copy()
    q[7] += 1e-3
    with pytest.raises(SafetyError, match="joint 7"):
        check_command(Command(q, np.zeros(16)), lim, TorqueMode.CURRENT_POSITION)
    with pytest.raises(SafetyError, match="goal current"):
        check_command(Command(np.zeros(16), np.full(16, -0.01)), lim, TorqueMode.CURRENT_POSITION)
    check_command(Command(np.zeros(16), np.full(16, -0.01)), lim, TorqueMode.CURRENT)


# -- the codec ----------------------------------------------------------------------------------
def test_codec_rounds_inwards_at_the_limits(leap_hand):
    codec = RawCodec(leap_hand, TorqueMode.CURRENT_POSITION)
    lim = leap_hand.limits
    top = codec.goal_ticks(lim.upper_rad)
    bottom = codec.goal_ticks(lim.lower_rad)
    assert np.all(codec.position_rad(top) <= lim.upper_rad + 1e-12)
    assert np.all(codec.position_rad(bottom) >= lim.lower_rad - 1e-12)
    assert np.all(codec.position_rad(top) > lim.upper_rad - 1.0 / 651.0)
    np.testing.assert_array_equal(codec.goal_ticks(np.zeros(16)), np.full(16, 2048))
    cap = codec.goal_current_raw(lim.current_limit_A + 0.5)
    np.testing.assert_array_equal(cap, codec.current_limit_raw)
    assert codec.current_limit_raw[0] == 350  # 350 mA at 1 mA per unit (XC330)


def test_signed_registers_use_two_to_the_n():
    # -1 mA is 0xFFFF, not 0xFFFE (the 2^n - 1 bug of LEAP's and ROBEL's drivers).
    assert int(to_unsigned(-1, 2)) == 0xFFFF
    assert int(to_signed(0xFFFF, 2)) == -1
    assert int(to_signed(0x8000, 2)) == -32768
    assert int(to_signed(0xFFFFFFFE, 4)) == -2
    raw = np.array([0, 1, 0x7FFF, 0x8000, 0xFFFF], dtype=np.uint16)
    np.testing.assert_array_equal(raw.view("<i2"), to_signed(raw, 2))


# -- torque realisation ---------------------------------------------------------------------------
def test_mode5_realisation_inverts_to_the_planned_torque(leap_hand):
    model = TorqueModel.for_hand(leap_hand, TorqueMode.CURRENT_POSITION)
    q = 0.5 * (leap_hand.limits.lower_rad + leap_hand.limits.upper_rad)
    u = np.linspace(-0.15, 0.15, 16)
    cmd = model.realise(q, np.zeros(16), u)
    np.testing.assert_allclose(model.realised_torque(cmd, q), u, atol=1e-12)
    assert np.all(cmd.current_A <= leap_hand.limits.current_limit_A)
    assert np.all(cmd.current_A >= np.abs(u) / model.torque_constant_Nm_per_A)
    # The nominal stiffness: P/128 mA per tick through the torque constant.
    k = nominal_stiffness(leap_hand)
    assert k[1] == pytest.approx(600 / 128 * 1e-3 * 4096 / (2 * math.pi) * 0.93 / 1.8)
    assert k[0] == pytest.approx(k[1] * 450 / 600)


def test_the_cap_floor_rises_with_the_planned_speed(leap_hand):
    model = TorqueModel.for_hand(leap_hand, TorqueMode.CURRENT_POSITION)
    q = np.zeros(16)
    lim = leap_hand.limits.current_limit_A
    still = model.realise(q, np.zeros(16), np.zeros(16)).current_A
    np.testing.assert_allclose(still, 0.5 * lim)
    half = model.realise(q, 0.25 * leap_hand.limits.velocity_rad_s, np.zeros(16)).current_A
    np.testing.assert_allclose(half, 0.75 * lim)
    fast = model.realise(q, -leap_hand.limits.velocity_rad_s, np.zeros(16)).current_A
    np.testing.assert_allclose(fast, lim)


def test_position_and_current_modes(leap_hand):
    q = np.full(16, 0.3)
    u = np.full(16, 0.1)
    pos = TorqueModel.for_hand(leap_hand, TorqueMode.POSITION).realise(q, 0 * q, u)
    np.testing.assert_array_equal(pos.position_rad, q)
    cur_model = TorqueModel.for_hand(leap_hand, TorqueMode.CURRENT)
    cur = cur_model.realise(q, 0 * q, u)
    np.testing.assert_allclose(cur.current_A, u / cur_model.torque_constant_Nm_per_A)
    fb = _feedback(q - 0.01)
    corrected = cur_model.realise(q, 0 * q, u, fb)
    assert np.all(corrected.current_A > cur.current_A)


def test_stiffness_fit_recovers_the_slope_and_ignores_saturation():
    d = np.array([0.0, 0.02, 0.04, 0.06, 0.2, -0.02, -0.04])
    i = np.clip(3.0 * d + 0.01, -0.35, 0.35)  # 3 A/rad, 10 mA of gravity; 0.2 rad saturates
    assert fit_stiffness(d, i, 0.5, cap_A=0.35) == pytest.approx(1.5)
    with pytest.raises(ConfigError, match="2 or more offsets"):
        fit_stiffness(np.array([0.2, 0.3]), np.array([0.35, 0.35]), 0.5, cap_A=0.35)


# -- read-back checks ---------------------------------------------------------------------------
def _feedback(q, t=0.0, current=0.0, hw=0, temp=30.0, volt=5.0):
    n = len(q)
    return Feedback(
        position_rad=np.asarray(q, dtype=float),
        velocity_rad_s=np.zeros(n),
        current_A=np.full(n, current),
        hardware_error=np.full(n, hw, dtype=np.int64),
        alert=np.full(n, bool(hw)),
        voltage_V=np.full(n, volt),
        temperature_C=np.full(n, temp),
        time_s=t,
    )


def test_tracking_error_must_last_before_it_trips(leap_hand):
    mon = FeedbackMonitor(leap_hand, ReadbackLimits(tracking_error_rad=0.1, tracking_time_s=0.05))
    ref = np.zeros(16)
    q = np.zeros(16)
    q[9] = 0.2
    mon.check(_feedback(q, t=0.0), ref, 1.0)
    mon.check(_feedback(q, t=0.04), ref, 1.04)
    mon.check(_feedback(ref, t=0.045), ref, 1.045)  # back within: the timer restarts
    mon.check(_feedback(q, t=0.05), ref, 1.05)
    with pytest.raises(ServoFaultError, match=r"joint '9' \(servo ID 9\).*0\.200 rad"):
        mon.check(_feedback(q, t=0.101), ref, 1.101)
    assert mon.max_tracking_error_rad[9] == pytest.approx(0.2)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"hw": 0x20}, "overload"),
        ({"temp": 80.0}, "temperature"),
        ({"volt": 3.0}, "input voltage"),
        ({"volt": 7.5}, "input voltage"),
    ],
)
def test_readback_faults(leap_hand, kwargs, match):
    mon = FeedbackMonitor(leap_hand)
    with pytest.raises(ServoFaultError, match=match):
        mon.check(_feedback(np.zeros(16), **kwargs), np.zeros(16), 0.0)


def test_over_current_trips_after_its_time(leap_hand):
    mon = FeedbackMonitor(leap_hand, ReadbackLimits(over_current_time_s=0.02))
    mon.check(_feedback(np.zeros(16), t=0.0, current=0.5), None, 0.0)
    with pytest.raises(ServoFaultError, match="over-current"):
        mon.check(_feedback(np.zeros(16), t=0.03, current=-0.5), None, 0.03)


def test_hardware_error_bits_are_named():
    assert describe_hardware_error(0x24) == "overheating, overload"
    assert describe_hardware_error(0) == "none"


def test_comm_budget():
    budget = CommBudget(max_consecutive=3, max_total=4)
    for _ in range(2):
        budget.failure(BusError("x"))
    budget.success()
    budget.failure(BusError("y"))
    with pytest.raises(BusError, match=r"budget exhausted.*4 in total"):
        budget.failure(BusError("z"))
