"""The bridge's messages: versioned, strict, one clear line for every bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexbot.bridge.messages import (
    MAX_MESSAGE_BYTES,
    VERSION,
    End,
    MessageError,
    State,
    Target,
    TargetDecoder,
    decode_published,
)

NAMES = [str(j) for j in range(16)]


@pytest.fixture
def decoder():
    return TargetDecoder(NAMES)


def target_json(**changes):
    base = {"v": VERSION, "type": "target", "seq": 3, "t_send_s": 1.5, "q_rad": [0.1] * 16}
    base.update(changes)
    return {k: v for k, v in base.items() if v is not ...}


def raw(obj) -> bytes:
    return json.dumps(obj).encode()


def test_a_target_in_servo_order_round_trips(decoder):
    q = np.linspace(-0.3, 0.3, 16)
    tau = np.full(16, 0.01)
    msg = Target(q, seq=7, t_send_s=12.25, tau_Nm=tau, qd_rad_s=list(np.zeros(16))).encode()
    t = decoder.decode(msg)
    assert (t.seq, t.t_send_s) == (7, 12.25)
    np.testing.assert_array_equal(t.q_rad, q)
    np.testing.assert_array_equal(t.tau_Nm, tau)
    assert t.given.all() and t.tau_given.all() and t.qd_given.all()


def test_a_target_by_joint_name_gives_only_those_joints(decoder):
    t = decoder.decode(Target({"1": 0.6, "13": -0.2}, seq=0, t_send_s=0.0).encode())
    assert np.flatnonzero(t.given).tolist() == [1, 13]
    assert t.q_rad[1] == 0.6 and t.q_rad[13] == -0.2
    assert np.isnan(np.delete(t.q_rad, [1, 13])).all()
    assert t.tau_Nm is None and t.qd_rad_s is None


BAD = {
    "not JSON": (b"{q_rad: 1}", "not JSON"),
    "not UTF-8": (b'{"v": 1, "x": "\xff"}', "not UTF-8"),
    "a list": (b"[1, 2]", "expected a JSON object, found a list of 2"),
    "version 2": (raw(target_json(v=2)), "version 2 ('v'); this bridge speaks version 1"),
    "no version": (raw(target_json(v=...)), "version null"),
    "version as text": (raw(target_json(v="1")), "version string '1'"),
    "version true": (raw(target_json(v=True)), "version boolean true"),
    "another type": (raw(target_json(type="state")), "'type' expected 'target', found string"),
    "an unknown key": (raw(target_json(q=[0.0] * 16)), "unknown key(s) ['q']; expected only"),
    "no positions": (raw(target_json(q_rad=...)), "missing key(s) ['q_rad']"),
    "no seq": (raw(target_json(seq=...)), "missing key(s) ['seq']"),
    "negative seq": (raw(target_json(seq=-1)), "'seq' expected an integer in [0, 2**63), found -1"),
    "fractional seq": (raw(target_json(seq=1.5)), "'seq' expected an integer"),
    "boolean seq": (raw(target_json(seq=True)), "found boolean true"),
    "text send time": (raw(target_json(t_send_s="now")), "'t_send_s' [s]: expected a number"),
    "NaN position": (
        raw(target_json(q_rad=[math.nan] + [0.0] * 15)),
        "'q_rad' of joint '0' [rad]: expected a finite number, found nan",
    ),
    "infinite torque": (
        raw(target_json(tau_Nm={"3": math.inf})),
        "'tau_Nm' of joint '3' [N·m]: expected a finite number, found inf",
    ),
    "overflowing number": (
        b'{"v":1,"type":"target","seq":0,"t_send_s":0,"q_rad":{"2":1e400}}',
        "expected a finite number, found inf",
    ),
    "huge integer": (
        b'{"v":1,"type":"target","seq":0,"t_send_s":0,"q_rad":{"2":' + b"9" * 400 + b"}}",
        "expected a finite number",
    ),
    "an integer too long to read": (
        b'{"v":1,"type":"target","seq":0,"t_send_s":0,"q_rad":{"2":' + b"9" * 5000 + b"}}",
        "unreadable JSON value",
    ),
    "an unknown joint": (
        raw(target_json(q_rad={"thumb": 0.2})),
        "names joint 'thumb', unknown to this hand; its joints are ['0', '1'",
    ),
    "too few values": (
        raw(target_json(q_rad=[0.0] * 15)),
        "'q_rad' has 15 values; expected 16 (one per servo, in servo order",
    ),
    "an empty mapping": (raw(target_json(q_rad={})), "'q_rad' is an empty mapping"),
    "a boolean angle": (raw(target_json(q_rad={"1": True})), "expected a number, found boolean"),
    "a text angle": (raw(target_json(qd_rad_s={"1": "fast"})), "found string 'fast'"),
    "a scalar": (raw(target_json(q_rad=0.5)), "'q_rad' expected a list of 16 numbers [rad]"),
    "a duplicated key": (
        b'{"v":1,"type":"target","seq":0,"seq":1,"t_send_s":0,"q_rad":[]}',
        "key 'seq' appears twice in one object",
    ),
    "nested too deep": (b"[" * 30000 + b"]" * 30000, "nested too deeply"),
    "too long": (b" " * (MAX_MESSAGE_BYTES + 1), f"expected at most {MAX_MESSAGE_BYTES} bytes"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_input_is_refused_with_one_clear_line(decoder, case):
    data, expected = BAD[case]
    with pytest.raises(MessageError) as info:
        decoder.decode(data)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("target")
    assert expected in text


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_are_a_message_error_or_a_valid_target(data):
    try:
        t = TargetDecoder(NAMES).decode(data)
    except MessageError as exc:
        assert "\n" not in str(exc)
    else:  # (only a real target gets here)
        assert np.all(np.isfinite(t.q_rad[t.given]))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=17) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=40,
)


@settings(max_examples=300, deadline=None)
@given(
    st.fixed_dictionaries(
        {"v": st.sampled_from([1, 1, 2, "1"]), "type": st.sampled_from(["target", "x"])},
        optional={
            "seq": json_values,
            "t_send_s": json_values,
            "q_rad": json_values | st.dictionaries(st.sampled_from(NAMES), st.floats()),
            "tau_Nm": json_values,
            "qd_rad_s": json_values,
        },
    )
)
def test_arbitrary_objects_never_pass_a_non_finite_or_misshapen_target(obj):
    decoder = TargetDecoder(NAMES)
    try:
        t = decoder.from_json(obj)
    except MessageError as exc:
        assert "\n" not in str(exc)
        return
    for values, given_ in ((t.q_rad, t.given), (t.tau_Nm, t.tau_given), (t.qd_rad_s, t.qd_given)):
        if values is not None:
            assert values.shape == (16,) and given_.any()
            assert np.all(np.isfinite(values[given_]))


def test_state_and_end_round_trip_with_nan_as_null():
    state = State(
        cycle=12,
        phase="play",
        status="tracking",
        t_s=0.5,
        t_wall_s=1766000000.25,
        joint_names=tuple(NAMES[:2]),
        q_rad=(0.1, math.nan),
        qd_rad_s=(0.0, 0.0),
        i_A=(0.01, -0.02),
        q_cmd_rad=None,
        i_cmd_A=None,
        target_seq=4,
        limited={"1": "position"},
        faults=("over-current on joint '1'",),
        rejected=("target seq 3 after seq 4: out of order, ignored",),
        skipped=2,
    )
    data = state.encode()
    assert b"NaN" not in data and b"null" in data
    back = decode_published(data)
    assert isinstance(back, State)
    assert back.q_rad[0] == 0.1 and math.isnan(back.q_rad[1])
    assert back.q_cmd_rad is None and back.limited == {"1": "position"}
    assert (back.target_seq, back.skipped, back.faults) == (4, 2, state.faults)
    assert back.positions()["0"] == 0.1
    end = End("completed", "completed: the client went away; torque off", 0, True, "x.playlog")
    assert decode_published(end.encode()) == end


def test_a_published_message_of_another_version_is_refused():
    obj = json.loads(End("fault", "x", 2, False).encode())
    obj["v"] = 3
    with pytest.raises(MessageError, match="version 3"):
        decode_published(json.dumps(obj).encode())
