"""The bridge's sockets over real ZeroMQ on the loopback: newest target wins, nothing queues
without bound, the publisher never waits, a client's going is seen.

Each test binds ephemeral ports (tcp://127.0.0.1:*). Waits are generous and end as soon as the
awaited message is there: no assertion depends on how fast the machine is."""

from __future__ import annotations

import time

import pytest

from dexbot.bridge.client import BridgeClient
from dexbot.bridge.messages import MAX_MESSAGE_BYTES, State, TargetDecoder
from dexbot.bridge.transport import StatePublisher, TargetInbox, is_local
from dexbot.errors import ConfigError

WAIT_S = 30.0
NAMES = [str(j) for j in range(16)]


def wait_for(predicate, timeout_s=WAIT_S, pause_s=0.005):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(pause_s)
    raise AssertionError(f"nothing came within {timeout_s} s")


@pytest.fixture
def sockets():
    inbox = TargetInbox("tcp://127.0.0.1:*")
    outbox = StatePublisher("tcp://127.0.0.1:*")
    client = BridgeClient(inbox.endpoint, outbox.endpoint)
    yield inbox, outbox, client
    client.close()
    inbox.close()
    outbox.close()


def test_a_burst_leaves_only_the_newest_target_waiting(sockets):
    inbox, _, client = sockets
    decoder = TargetDecoder(NAMES)
    wait_for(lambda: inbox.connected)
    for k in range(500):
        client.send({"1": 0.001 * k})
    got = []

    def newest_arrived():
        data = inbox.take()
        if data is not None:
            got.append(decoder.decode(data).seq)
        return got and got[-1] == 499

    wait_for(newest_arrived)
    assert len(got) < 500  # superseded ones were dropped, not queued
    assert got == sorted(got)
    assert inbox.take() is None


def test_take_never_waits(sockets):
    inbox, _, _ = sockets
    assert inbox.take() is None
    assert not inbox.client_gone  # connected, or not yet: either way not gone


def test_a_client_that_goes_away_is_seen(sockets):
    inbox, _, client = sockets
    wait_for(lambda: inbox.connected == 1)
    assert not inbox.client_gone
    client.stop_sending()
    wait_for(lambda: inbox.client_gone)


def test_a_message_longer_than_the_limit_never_arrives(sockets):
    inbox, _, client = sockets
    wait_for(lambda: inbox.connected == 1)
    client.send_raw(b" " * (MAX_MESSAGE_BYTES + 10))
    wait_for(lambda: inbox.client_gone)  # libzmq drops the peer that sent it
    assert inbox.take() is None


def test_the_publisher_does_not_wait_for_a_subscriber_that_does_not_read(sockets):
    _, outbox, client = sockets
    state = State(0, "play", "waiting", 0.0, 0.0, tuple(NAMES), None, None, None, None, None)
    wait_for(lambda: (outbox.publish(state.encode()), client.wait_state(0.01))[1])
    for _ in range(20000):  # far beyond the high-water mark, none read
        outbox.publish(state.encode())
    assert outbox.sent >= 20000


def test_states_reach_the_client_in_order(sockets):
    _, outbox, client = sockets
    names = tuple(NAMES)

    def state(k):
        return State(k, "play", "tracking", 0.0, 0.0, names, (0.0,) * 16, None, None, None, None)

    wait_for(lambda: (outbox.publish(state(0).encode()), client.wait_state(0.01))[1])
    for k in range(1, 50):
        outbox.publish(state(k).encode())
    seen = []
    wait_for(lambda: (seen.append(client.wait_state(0.05)), seen[-1] and seen[-1].cycle == 49)[1])
    cycles = [s.cycle for s in seen if s is not None]
    assert cycles == sorted(cycles)


def test_a_busy_endpoint_is_one_clear_line():
    inbox = TargetInbox("tcp://127.0.0.1:*")
    try:
        with pytest.raises(
            ConfigError,
            match=r"--listen 'tcp://127.0.0.1:\d+': cannot bind .*"
            r"another bridge running",
        ):
            TargetInbox(inbox.endpoint)
    finally:
        inbox.close()
    with pytest.raises(ConfigError, match="--publish 'bogus://x': cannot bind"):
        StatePublisher("bogus://x")


def test_only_loopback_and_ipc_endpoints_are_local():
    assert is_local("tcp://127.0.0.1:5555") and is_local("ipc:///tmp/x")
    assert is_local("tcp://localhost:5555") and is_local("tcp://[::1]:5555")
    assert not is_local("tcp://0.0.0.0:5555") and not is_local("tcp://*:5555")
