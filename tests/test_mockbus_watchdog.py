"""The servos' own time: the Bus Watchdog and the boot after REBOOT are judged on the chain's
clock (simulated time in lock-step, the wall clock × speed in real time), so physics that runs
late and catches up cannot make a host that kept talking look silent, and a closed port does
not stop the chain's time."""

from __future__ import annotations

import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler
from mockbus_tables import A

from dexbot.mockbus.bus import MockBus
from dexbot.mockbus.testing import InProcessPort
from dexbot.servo.facts import WATCHDOG_UNIT_S

SDK = PacketHandler(2.0)


def _write(bus: MockBus, sid: int, name: str, value: int, size: int) -> None:
    """A WRITE through dynamixel-sdk, in the test's thread (the test owns the clock)."""
    data = list(value.to_bytes(size, "little", signed=value < 0))
    result, error = SDK.writeTxRx(InProcessPort(bus), sid, A[name], size, data)
    assert (result, error) == (COMM_SUCCESS, 0), f"write {name}: {result}, status error {error}"


def _ping(bus: MockBus, sid: int) -> int:
    """A PING through dynamixel-sdk: its communication result."""
    return SDK.ping(InProcessPort(bus), sid)[1]


def _armed(bus: MockBus, sid: int, units: int = 5) -> None:
    """Torque on and a Bus Watchdog of units × 20 ms on servo `sid`."""
    _write(bus, sid, "Torque Enable", 1, 1)
    _write(bus, sid, "Bus Watchdog", units, 1)


class FakeClock:
    """A wall clock the test moves: `perf_counter() * speed` as the real-time bus uses it."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _catch_up(bus: MockBus, now: float) -> None:
    """Step the real-time physics until it is level with the wall time `now`."""
    while True:
        steps = bus.sim.steps
        bus.runner.poll(now)
        if bus.sim.steps == steps:  # nothing more is due
            return


def test_physics_catching_up_does_not_expire_a_fed_watchdog(leap_hand):
    """Real time, the host sends every 80 ms (a 100 ms watchdog is fed). One instruction
    arrives while the physics lags 80 ms behind the wall clock; the physics then catches up
    and keeps pace until the next one: 160 ms of simulated time lie between the two, so a
    watchdog judged on simulated time stops the servo (the issue-11 failure); judged on the
    wall clock it stays fed. Deterministic: the wall clock is the test's."""
    clock = FakeClock()
    bus = MockBus(leap_hand, realtime=True, clock=clock)  # not started: the test steps it
    bus.runner.poll(clock.now)
    _armed(bus, 2)
    for _ in range(3):
        clock.now += 0.080  # the physics did not run meanwhile (a stalled step) ...
        assert _ping(bus, 2) == COMM_SUCCESS  # ... arriving while simulated time lags 80 ms
        _catch_up(bus, clock.now)
        for _ in range(8):  # then the physics keeps pace for 80 ms, and the next one comes
            clock.now += 0.010
            _catch_up(bus, clock.now)
        assert bus.register(2, "Bus Watchdog") == 5, f"expired at t={bus.time:.3f} s"
        assert _ping(bus, 2) == COMM_SUCCESS
    for _ in range(12):  # now the host really is silent for longer than 100 ms
        clock.now += 0.010
        _catch_up(bus, clock.now)
    assert bus.register(2, "Bus Watchdog") == -1


def test_a_host_gone_silent_is_caught_while_the_physics_lags(leap_hand):
    """The servos' time runs on the wall clock even when no physics step has run for longer
    than the watchdog: the first step after it stops the servo."""
    clock = FakeClock()
    bus = MockBus(leap_hand, realtime=True, clock=clock)
    bus.runner.poll(clock.now)
    _armed(bus, 4)
    clock.now += 5 * WATCHDOG_UNIT_S * 1.5
    bus.sim.step(1)  # one step of simulated time, 150 ms of the servo's
    assert bus.register(4, "Bus Watchdog") == -1
    assert bus.time < 0.01


def test_lock_step_watchdogs_keep_simulated_time(leap_hand):
    bus = MockBus(leap_hand)
    _armed(bus, 1)
    bus.advance(0.09)
    assert bus.register(1, "Bus Watchdog") == 5
    bus.advance(0.02)
    assert bus.register(1, "Bus Watchdog") == -1


def test_the_real_time_clock_is_the_wall_clock_times_speed(leap_hand):
    bus = MockBus(leap_hand, realtime=True, speed=2.0)
    t = time.perf_counter() * 2.0
    assert bus.clock() == pytest.approx(t, abs=0.5)
    assert MockBus(leap_hand).clock() == 0.0  # lock-step: simulated time


def _wait_for(condition, what: str, timeout_s: float = 60.0) -> None:
    """Poll `condition` (no deadline on the machine's speed: a generous bound for liveness)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:.0f} s")
        time.sleep(0.01)


def test_after_close_port_the_physics_runs_on_and_the_watchdog_fires(
    mock_bus_factory, leap_hand
):
    """A real-time chain whose port closed (an injected fault) keeps its time: the physics
    steps on and a servo whose host can no longer reach it is stopped by its Bus Watchdog."""
    from dexbot.mockbus.testing import sdk_port

    bus = mock_bus_factory(leap_hand, realtime=True)
    with sdk_port(bus) as (port, ph):
        for name, value in (("Torque Enable", 1), ("Bus Watchdog", 5)):
            assert ph.write1ByteTxRx(port, 8, A[name], value) == (COMM_SUCCESS, 0)
        bus.faults.close_port(after_bytes=3)
        with pytest.raises(Exception):  # noqa: B017 (the SDK's serial exception)
            ph.ping(port, 8)
    _wait_for(lambda: bus.server.closed, "the port closes")
    t_closed = bus.time
    _wait_for(lambda: bus.time > t_closed + 0.05, "the physics steps on after the close")
    _wait_for(lambda: bus.register(8, "Bus Watchdog") == -1, "servo 8's watchdog expires")
    assert bus.server.error is None
