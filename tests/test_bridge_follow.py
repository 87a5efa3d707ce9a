"""Live targets → per-cycle references: limits, ramps, interpolation, stale input.

Time is simulated (the follower takes the caller's clock), so nothing here depends on the
machine's speed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexbot.bridge.follow import FollowConfig, TargetFollower, min_jerk
from dexbot.bridge.messages import JointTarget
from dexbot.driver.safety import LimitAction
from dexbot.errors import ConfigError, SafetyError

PERIOD = 0.005


def target(hand, seq, q=None, names=None, tau=None, qd=None):
    n = hand.n_joints
    values = np.full(n, np.nan)
    given_ = np.zeros(n, dtype=bool)
    for name, v in (names or {}).items():
        j = hand.joint_names.index(name)
        values[j], given_[j] = v, True
    if q is not None:
        values, given_ = np.asarray(q, dtype=float), np.ones(n, dtype=bool)
    extra = {}
    if tau is not None:
        extra.update(tau_Nm=np.asarray(tau, dtype=float), tau_given=np.ones(n, dtype=bool))
    if qd is not None:
        extra.update(qd_rad_s=np.asarray(qd, dtype=float), qd_given=np.ones(n, dtype=bool))
    return JointTarget(seq=seq, t_send_s=0.0, q_rad=values, given=given_, **extra)


def follower(hand, q0=None, **config):
    f = TargetFollower(hand, FollowConfig(**config))
    f.start(np.zeros(hand.n_joints) if q0 is None else q0, PERIOD, now=0.0)
    return f


def run(f, t0, seconds, new=None, every=None):
    """References for `seconds` of cycles from t0; the first cycle takes `new`, and with
    `every` (cycles) it is sent again that often (as a live client does), seq growing."""
    out = []
    k = 0
    while k * PERIOD < seconds - 1e-12:
        again = new is not None and every is not None and k % every == 0
        take = new if k == 0 else (replace(new, seq=new.seq + k // every) if again else None)
        out.append(f.reference(t0 + k * PERIOD, take))
        k += 1
    return out


def test_before_the_first_target_it_holds_the_start_pose(leap_hand):
    q0 = np.linspace(0.0, 0.3, leap_hand.n_joints)
    f = follower(leap_hand, q0)
    refs = run(f, 0.0, 0.5)
    assert {r.status for r in refs} == {"waiting"}
    for r in refs:
        np.testing.assert_array_equal(r.q_rad, q0)
        assert r.seq is None and r.input_age_s is None


def test_a_far_target_is_ramped_to_never_jumped_to(leap_hand):
    f = follower(leap_hand)
    goal = np.zeros(leap_hand.n_joints)
    goal[1] = 1.2  # far: 1.2 rad at 0.5 rad/s peak
    refs = run(f, 0.0, 6.0, target(leap_hand, 0, goal), every=4)
    q = np.array([r.q_rad for r in refs])
    speed = np.abs(np.diff(q[:, 1])) / PERIOD
    assert speed.max() <= 0.5 * 1.001  # the ramp's peak speed
    T = max(0.3, 1.875 * 1.2 / 0.5)
    k_end = int(np.ceil(T / PERIOD))
    assert refs[1].status == "ramping" and refs[k_end + 1].status == "tracking"
    np.testing.assert_allclose(q[k_end + 1 :, 1], 1.2, atol=1e-12)
    np.testing.assert_array_equal(q[:, 0], 0.0)  # the other joints stay


def test_a_near_target_is_reached_at_the_velocity_limit_and_held(leap_hand):
    f = follower(leap_hand)
    goal = np.zeros(leap_hand.n_joints)
    goal[2] = 0.08  # below ramp_above_rad
    refs = run(f, 0.0, 0.15, target(leap_hand, 0, goal))
    q = np.array([r.q_rad[2] for r in refs])
    step = 6.0 * PERIOD  # LEAP velocity limit 6 rad/s
    np.testing.assert_allclose(np.diff(q).max(), step, rtol=1e-9)
    n_steps = int(np.ceil(0.08 / step))
    np.testing.assert_allclose(q[n_steps - 1 :], 0.08, atol=1e-12)
    assert {r.status for r in refs} == {"tracking"}


def test_interpolate_spreads_each_move_over_the_targets_interval(leap_hand):
    f = follower(leap_hand, between="interpolate")
    f.reference(0.0, target(leap_hand, 0, names={"1": 0.0}))
    # targets every 10 cycles (a 20 Hz source at 200 Hz cycles), each 0.02 rad further
    qs = []
    for k in range(1, 60):
        new = target(leap_hand, k // 10, names={"1": 0.02 * (k // 10)}) if k % 10 == 0 else None
        qs.append(f.reference(k * PERIOD, new).q_rad[1])
    steps = np.diff(qs[15:])  # after the second target: a steady 20 Hz interval
    np.testing.assert_allclose(steps[steps > 0], 0.02 / 10, rtol=1e-6)
    assert (steps > 0).sum() >= 30  # moving most cycles, not in steps of 0.02


def test_a_target_outside_the_limits_is_clamped_and_named(leap_hand):
    f = follower(leap_hand)
    hi = leap_hand.limits.upper_rad
    ref = f.reference(0.0, target(leap_hand, 0, names={"3": hi[3] + 1.0, "2": 0.05}))
    assert ref.limited == {"3": "position"}
    refs = run(f, PERIOD, 10.0, target(leap_hand, 1, names={"3": hi[3] + 1.0}), every=10)
    assert {r.status for r in refs[-10:]} == {"tracking"}
    assert refs[-1].q_rad[3] == pytest.approx(hi[3], abs=1e-12)
    assert max(r.q_rad[3] for r in refs) <= hi[3]


def test_torque_and_speed_beyond_their_limits_are_clamped(leap_hand):
    f = follower(leap_hand)
    n = leap_hand.n_joints
    tau = np.zeros(n)
    tau[4] = 5.0  # far above the LEAP Hand's 0.18 N·m
    qd = np.zeros(n)
    qd[5] = -40.0
    ref = f.reference(0.0, target(leap_hand, 0, q=np.zeros(n), tau=tau, qd=qd))
    assert ref.limited == {"4": "torque", "5": "velocity"}
    assert ref.tau_Nm[4] == pytest.approx(leap_hand.limits.torque_Nm[4])
    assert ref.qd_rad_s[5] == pytest.approx(-leap_hand.limits.velocity_rad_s[5])


def test_stop_mode_refuses_a_target_outside_the_limits(leap_hand):
    f = follower(leap_hand, on_limit=LimitAction.STOP)
    f.reference(0.0, target(leap_hand, 0, names={"1": 0.05}))
    before = f.reference(PERIOD).q_rad
    lo = leap_hand.limits.lower_rad[7]
    with pytest.raises(SafetyError, match=r"target seq 1 .*joint '7' position -3 rad beyond"):
        f.reference(2 * PERIOD, target(leap_hand, 1, names={"7": -3.0}))
    assert lo > -3.0
    after = f.reference(3 * PERIOD)
    assert after.seq == 0
    np.testing.assert_allclose(after.q_rad, before, atol=6.0 * PERIOD)


def test_joints_a_target_does_not_name_keep_their_target(leap_hand):
    f = follower(leap_hand)
    f.reference(0.0, target(leap_hand, 0, names={"1": 0.05, "2": 0.06}))
    run(f, PERIOD, 0.1)
    f.reference(0.2, target(leap_hand, 1, names={"2": 0.01}))
    r = run(f, 0.2 + PERIOD, 0.1)[-1]
    assert r.q_rad[1] == pytest.approx(0.05) and r.q_rad[2] == pytest.approx(0.01)


def test_no_target_for_the_input_timeout_holds_then_the_end_comes(leap_hand):
    f = follower(leap_hand, input_timeout_s=0.2, end_after_s=1.0)
    f.reference(0.0, target(leap_hand, 0, names={"1": 0.09}, qd=np.full(16, 0.1)))
    refs = run(f, PERIOD, 1.2)
    status = [r.status for r in refs]
    t = PERIOD + PERIOD * np.arange(len(refs))
    assert set(status[: int(0.19 / PERIOD)]) == {"tracking"}
    stale = [r for r, tt in zip(refs, t, strict=True) if 0.21 < tt < 0.99]
    assert {r.status for r in stale} == {"stale"}
    held = np.array([r.q_rad for r in stale])
    np.testing.assert_array_equal(held, held[:1].repeat(len(held), axis=0))
    assert all(not r.qd_rad_s.any() for r in stale)  # no feed-forward while stale
    assert status[-1] == "lost"


def test_a_target_after_a_gap_resumes_with_a_ramp_if_far(leap_hand):
    f = follower(leap_hand, input_timeout_s=0.2, end_after_s=5.0)
    f.reference(0.0, target(leap_hand, 0, names={"1": 0.05}))
    run(f, PERIOD, 1.0)
    assert f.reference(1.0).status == "stale"
    refs = run(f, 1.0 + PERIOD, 0.5, target(leap_hand, 1, names={"1": 0.9}))
    assert refs[0].status == "ramping"
    assert np.abs(np.diff([r.q_rad[1] for r in refs])).max() <= 0.5 * PERIOD * 1.001


def test_no_first_target_at_all_ends_after_the_wait(leap_hand):
    f = follower(leap_hand, first_target_s=2.0)
    assert f.reference(1.9).status == "waiting"
    assert f.reference(2.1).status == "lost"


def test_out_of_order_targets_are_refused_and_superseded_ones_counted(leap_hand):
    f = follower(leap_hand)
    f.reference(0.0, target(leap_hand, 5, names={"1": 0.01}))
    r = f.reference(PERIOD, target(leap_hand, 4, names={"1": 0.5}))
    assert r.seq == 5 and "seq 4 after seq 5: out of order" in r.rejected[0]
    r = f.reference(2 * PERIOD, target(leap_hand, 9, names={"1": 0.02}))
    assert r.seq == 9 and r.skipped == 3


def test_settings_are_checked():
    with pytest.raises(ConfigError, match=r"end_after_s=0\.1 s is shorter than input_timeout_s"):
        FollowConfig(input_timeout_s=0.2, end_after_s=0.1)
    with pytest.raises(ConfigError, match="between='smooth'"):
        FollowConfig(between="smooth")


def test_min_jerk_starts_and_ends_at_rest():
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and min_jerk(0.5) == 0.5
    eps = 1e-6
    assert min_jerk(eps) / eps < 1e-9 and (1 - min_jerk(1 - eps)) / eps < 1e-9


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 40),  # cycles until the next target
            st.lists(st.floats(-4.0, 4.0), min_size=16, max_size=16),
        ),
        min_size=1,
        max_size=12,
    ),
    st.sampled_from(["hold", "interpolate"]),
)
def test_references_stay_within_the_limits_and_the_step_limit(leap_hand, schedule, between):
    f = follower(leap_hand, between=between, end_after_s=10.0)
    lo, hi = leap_hand.limits.lower_rad, leap_hand.limits.upper_rad
    step = leap_hand.limits.velocity_rad_s * PERIOD
    prev = np.zeros(leap_hand.n_joints)
    k = 0
    for seq, (wait, q) in enumerate(schedule):
        for i in range(wait + 1):
            r = f.reference(k * PERIOD, target(leap_hand, seq, q=q) if i == 0 else None)
            assert np.all(r.q_rad >= lo) and np.all(r.q_rad <= hi)
            assert np.all(np.abs(r.q_rad - prev) <= step * (1 + 1e-9))
            prev = r.q_rad
            k += 1


def test_the_bridge_and_play_take_their_bus_timing_from_one_implementation():
    """Watchdog and reply timeout: the same defaults for `dexbot bridge` as for `dexbot play`,
    on a port and with --sim, and a value given wins."""
    from pathlib import Path

    from dexbot.bridge.session import BridgeRequest
    from dexbot.driver.session import (
        DEFAULT_WATCHDOG_MS,
        SIM_PACKET_TIMEOUT_S,
        SIM_WATCHDOG_MS,
        PlayRequest,
    )

    for kw, watchdog, timeout in (
        ({"port": "/dev/x"}, DEFAULT_WATCHDOG_MS, None),
        ({"sim": True}, SIM_WATCHDOG_MS, SIM_PACKET_TIMEOUT_S),
        ({"sim": True, "watchdog_ms": 40, "packet_timeout_s": 0.5}, 40, 0.5),
    ):
        bridge, play = BridgeRequest(**kw), PlayRequest(Path("p.npz"), **kw)
        assert bridge.watchdog() == play.watchdog() == watchdog
        assert bridge.packet_timeout() == play.packet_timeout() == timeout
