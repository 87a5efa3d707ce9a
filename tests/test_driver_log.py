"""The cycle log: what is written is read back; a log cut anywhere still reads."""

from __future__ import annotations

import numpy as np
import pytest

from dexbot.driver.log import MAGIC, CycleLog, read_log
from dexbot.errors import ConfigError

NAMES = [str(j) for j in range(16)]


def write(path, n_cycles=5):
    log = CycleLog(path, {"hand": "leap_hand", "joint_names": NAMES})
    log.event("phase", "play")
    for k in range(n_cycles):
        r = log.record
        r["cycle"] = k
        r["phase"] = 2
        r["flags"] = 1
        r["t_plan_s"] = 0.002 * k
        r["q_cmd_rad"] = np.arange(16) * 0.1 + k
        r["i_A"] = -0.25
        r["hw_error"] = 0x20 if k == 3 else 0
        log.write_cycle()
    log.event("end", "done", reason="completed", torque_off=True)
    log.close()


def test_round_trip(tmp_path):
    path = tmp_path / "a.playlog"
    write(path)
    log = read_log(path)
    assert log.header["joint_names"] == NAMES and log.complete
    assert len(log.cycles) == 5 and log.truncated_bytes == 0
    np.testing.assert_allclose(log.cycles["q_cmd_rad"][4], np.arange(16) * 0.1 + 4, rtol=1e-6)
    np.testing.assert_allclose(log.cycles["i_A"], -0.25)
    assert log.cycles["hw_error"][3, 0] == 0x20
    assert [e["kind"] for e in log.events] == ["phase", "end"]


def test_every_cut_of_the_file_still_reads(tmp_path):
    """A crash can stop the file at any byte: at most the record in progress is lost."""
    path = tmp_path / "a.playlog"
    write(path)
    data = path.read_bytes()
    header_end = data.index(b"\n", len(MAGIC)) + 1
    full = read_log(path)
    size = full.cycles.dtype.itemsize + 5
    for cut in range(header_end, len(data), 97):
        (tmp_path / "cut.playlog").write_bytes(data[:cut])
        log = read_log(tmp_path / "cut.playlog")
        body = cut - header_end
        assert len(log.cycles) >= (body - 200) // size - 1  # events are < 200 bytes
        assert log.truncated_bytes < size
        np.testing.assert_array_equal(log.cycles["cycle"], np.arange(len(log.cycles)))


def test_a_foreign_or_broken_file_is_refused_by_name(tmp_path):
    other = tmp_path / "x.playlog"
    other.write_bytes(b"PK\x03\x04 not a log")
    with pytest.raises(ConfigError, match="not a dexbot playback log"):
        read_log(other)
    path = tmp_path / "a.playlog"
    write(path)
    data = bytearray(path.read_bytes())
    data[data.index(b"\n", len(MAGIC)) + 1] = 9  # first frame kind
    path.write_bytes(bytes(data))
    with pytest.raises(ConfigError, match="unknown frame kind 9"):
        read_log(path)


def test_a_log_never_written_leaves_no_file(tmp_path):
    log = CycleLog(tmp_path / "none.playlog", {"hand": "leap_hand", "joint_names": NAMES})
    log.close()
    assert not (tmp_path / "none.playlog").exists()
    log = CycleLog(tmp_path / "gone.playlog", {"hand": "leap_hand", "joint_names": NAMES})
    log.event("phase", "connect")
    assert (tmp_path / "gone.playlog").exists()
    log.discard()
    assert not (tmp_path / "gone.playlog").exists()


def _with_header(path, header: dict | list, body: bytes = b""):
    import json

    path.write_bytes(MAGIC + json.dumps(header).encode() + b"\n" + body)
    return path


@pytest.mark.parametrize(
    "header, match",
    [
        ({"joint_names": NAMES}, r"header 'record_dtype': expected the numpy description"),
        ([1, 2], r"header: expected a JSON object, found list"),
        ({"record_dtype": [["cycle", "<u4"], ["x", "O"]]}, r"plain numbers with fields"),
        ({"record_dtype": [["cycle", "nonsense"]]}, r"not a numpy record description"),
    ],
)
def test_a_log_with_a_bad_header_is_refused_by_name(tmp_path, header, match):
    path = _with_header(tmp_path / "h.playlog", header)
    with pytest.raises(ConfigError, match=match) as info:
        read_log(path)
    assert str(path) in str(info.value)


def test_a_log_with_a_corrupt_frame_is_refused_by_name(tmp_path):
    import struct

    path = tmp_path / "a.playlog"
    write(path)
    data = bytearray(path.read_bytes())
    start = data.index(b"\n", len(MAGIC)) + 1
    bad_event = b"{not json"
    corrupt = bytes(data[:start]) + struct.pack("<BI", 2, len(bad_event)) + bad_event
    path.write_bytes(corrupt + bytes(data[start:]))
    with pytest.raises(ConfigError, match=r"event frame at byte \d+ is not valid JSON"):
        read_log(path)
    size = read_log(_rewrite(tmp_path, data)).cycles.dtype
    wrong = bytes(data[:start]) + struct.pack("<BI", 1, size.itemsize - 3) + bytes(50)
    path.write_bytes(wrong)
    with pytest.raises(ConfigError, match=r"cycle frame at byte \d+ says \d+ bytes, expected"):
        read_log(path)
    huge = bytes(data[:start]) + struct.pack("<BI", 2, 2**31) + bytes(50)
    path.write_bytes(huge)
    with pytest.raises(ConfigError, match=r"event frame .* expected at most"):
        read_log(path)


def _rewrite(tmp_path, data):
    path = tmp_path / "ok.playlog"
    path.write_bytes(bytes(data))
    return path
