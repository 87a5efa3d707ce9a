"""The trajectory file: round trip, servo goals through the tables, atomic writes, bad files."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from dexbot.errors import TrajectoryError
from dexbot.robot import Hand
from dexbot.trajectory import ContactRecords, Trajectory


def _traj(hand: Hand, F: int = 4) -> Trajectory:
    t = np.arange(F) * 0.01
    q = np.tile(np.linspace(-0.2, 0.2, hand.n_joints), (F, 1))
    u = np.full((F, hand.n_joints), 0.05)
    rows = [
        dict(
            frame=0,
            contact_id=0,
            link="fingertip",
            h=[0, -0.04, 0.015],
            p=[0.01, 0, 0],
            lam=[1, 2, 3, 4],
            force=[0, 0, 1],
            state="static",
        )
    ]
    return Trajectory.from_plan(
        hand,
        t,
        q,
        np.zeros_like(q),
        u,
        contacts=ContactRecords.from_rows(rows),
        header={"task": "x"},
    )


def test_round_trip_and_goals(leap_hand: Hand, tmp_path):
    traj = _traj(leap_hand)
    path = traj.save(tmp_path / "plan.npz")
    back = Trajectory.load(path)
    assert np.array_equal(back.q, traj.q) and back.joint_names == leap_hand.joint_names
    # goal_position = 2048 + q·4096/2π; goal_current = u / kt / 1 mA
    assert back.goal_position[0, 0] == round(2048 - 0.2 * 4096 / (2 * np.pi))
    assert back.goal_current[0, 0] == round(0.05 / (0.93 / 1.8) / 1e-3)
    assert back.contacts.link[0] == "fingertip" and back.header["task"] == "x"
    assert list(tmp_path.iterdir()) == [path]  # no partial file left behind


def test_interrupted_write_leaves_no_file(leap_hand: Hand, tmp_path, monkeypatch):
    traj = _traj(leap_hand)

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(KeyboardInterrupt):
        traj.save(tmp_path / "plan.npz")
    assert list(tmp_path.iterdir()) == []


def test_nan_and_time_order_are_refused(leap_hand: Hand, tmp_path):
    traj = _traj(leap_hand)
    traj.q[2, 5] = np.nan
    with pytest.raises(
        TrajectoryError, match=r"'q' has a non-finite value nan at frame 2.*joint '5'"
    ):
        traj.check_structure()
    traj = _traj(leap_hand)
    traj.t[2] = traj.t[1]
    with pytest.raises(TrajectoryError, match="time must strictly increase"):
        traj.save(tmp_path / "x.npz")


def test_an_object_orientation_that_is_no_rotation_is_refused(leap_hand: Hand, tmp_path):
    """A zero (or far from unit) object quaternion is no rotation: refused as the wrist's is,
    on save and on load (validation's Slerp would otherwise fail with scipy's traceback)."""
    traj = _traj(leap_hand)
    traj.object_quat[1] = 0.0
    with pytest.raises(TrajectoryError, match=r"'object_quat' at frame 1 has norm 0; expected"):
        traj.save(tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []
    good = _traj(leap_hand).save(tmp_path / "good.npz")
    data = dict(np.load(good))
    data["object_quat"] = data["object_quat"] * 2.0
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(TrajectoryError, match=r"'object_quat' at frame 0 has norm 2; expected"):
        Trajectory.load(tmp_path / "bad.npz")


def test_broken_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(TrajectoryError, match=r"bad\.npz is not a plan: expected a \.npz archive"):
        Trajectory.load(bad)
    np.savez(tmp_path / "partial.npz", t=np.zeros(3))
    with pytest.raises(TrajectoryError, match="missing array"):
        Trajectory.load(tmp_path / "partial.npz")
    with pytest.raises(TrajectoryError, match="not found"):
        Trajectory.load(tmp_path / "nope.npz")


# -- crafted and damaged files: a clear error naming the file, the key and what was expected ----
def test_a_corrupt_member_is_one_short_line_naming_it(leap_hand: Hand, tmp_path):
    """Bytes flipped inside a member (the zip directory intact): the error names the array and
    says the file is corrupt, in one line of bounded length (zipfile's own message quotes the
    member's bytes: kilobytes of them)."""
    path = _traj(leap_hand, F=200).save(tmp_path / "plan.npz")
    data = bytearray(path.read_bytes())
    for i in range(len(data) // 3, len(data) // 3 + 200):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    with pytest.raises(TrajectoryError) as err:
        Trajectory.load(path)
    text = str(err.value)
    assert "\n" not in text and len(text) < 300, text
    assert re.search(r"plan\.npz: array '\w+': unreadable, the file is corrupt \(", text), text


def _arrays(hand: Hand, tmp_path) -> dict:
    path = _traj(hand).save(tmp_path / "good.npz")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _header(arrays: dict) -> dict:
    return json.loads(str(arrays["header_json"]))


def _write(tmp_path, arrays: dict, name: str = "bad.npz"):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


BAD_ARRAYS = {
    "object array": ("q", lambda a: np.array([object()] * 4, dtype=object), r"'q': expected"),
    "0-d t": ("t", lambda a: np.array(0.5), r"'t': expected times \[s\] of shape \(F\)"),
    "string t": ("t", lambda a: np.array(["0", "1", "2", "3"]), r"'t': .*found text"),
    "scalar servo_ids": ("servo_ids", lambda a: np.array(3), r"'servo_ids': .*0-d"),
    "string servo_ids": ("servo_ids", lambda a: a["servo_ids"].astype(str), r"found text"),
    "fractional servo_ids": (
        "servo_ids",
        lambda a: a["servo_ids"] + 0.5,
        r"'servo_ids': expected servo IDs as integer or unsigned integer values, found "
        r"floating-point",
    ),
    "complex q": ("q", lambda a: a["q"] + 1j, r"'q': .*found complex values"),
    "bool q": ("q", lambda a: a["q"] > 0, r"'q': .*found boolean values"),
    "ragged q": ("q", lambda a: a["q"][:, :3], r"'q': shape \(4, 3\): n = 3, but other"),
    "ID out of range": ("servo_ids", lambda a: a["servo_ids"] + 300, r"IDs in 0\.\.252"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARRAYS))
def test_a_bad_array_is_refused_by_name(leap_hand: Hand, tmp_path, case):
    key, spoil, match = BAD_ARRAYS[case]
    arrays = _arrays(leap_hand, tmp_path)
    arrays[key] = spoil(arrays)
    path = _write(tmp_path, arrays)
    for check in (True, False):
        with pytest.raises(TrajectoryError, match=match) as info:
            Trajectory.load(path, check=check)
        assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "header, match",
    [
        ([1, 2, 3], r"header_json: expected a JSON object, found a JSON list"),
        ({"format_version": 1, "hand": 7}, r"header 'hand': expected text, found int 7"),
        ({"format_version": 2}, r"'format_version': expected 1, found 2"),
        ({"hand": "leap_hand"}, r"'format_version': expected 1, found None"),
        ({"format_version": True}, r"'format_version': expected 1, found True"),
        ({"format_version": 1, "hand_digest": 5}, r"'hand_digest': expected text"),
    ],
)
def test_a_bad_header_is_refused_by_name(leap_hand: Hand, tmp_path, header, match):
    arrays = _arrays(leap_hand, tmp_path)
    arrays["header_json"] = np.array(json.dumps(header))
    with pytest.raises(TrajectoryError, match=match):
        Trajectory.load(_write(tmp_path, arrays))


def test_a_zip_bomb_is_refused_before_it_is_allocated(leap_hand: Hand, tmp_path):
    """4 GiB of zeros compress to ~4 MB: the stored header's shape is checked, the array is
    never read (the peak memory of the refusal stays small)."""
    import tracemalloc
    import zipfile

    arrays = _arrays(leap_hand, tmp_path)
    path = _write(tmp_path, {k: v for k, v in arrays.items() if k != "q"}, "bomb.npz")
    F, n = 2**25, 16  # 4 GiB of float64
    header = np.lib.format.header_data_from_array_1_0(np.zeros((1, n)))
    header["shape"] = (F, n)
    with (
        zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as zf,
        zf.open("q.npy", "w", force_zip64=True) as fh,
    ):
        np.lib.format.write_array_header_1_0(fh, header)
        block = bytes(2**24)
        for _ in range(4):  # 64 MiB of zeros is enough to show it is never read
            fh.write(block)
    assert path.stat().st_size < 2**20
    tracemalloc.start()
    with pytest.raises(TrajectoryError, match=r"'q': 33554432 along F .*expected at most"):
        Trajectory.load(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50 * 2**20


def test_a_huge_time_span_is_refused(leap_hand: Hand, tmp_path):
    arrays = _arrays(leap_hand, tmp_path)
    arrays["t"] = arrays["t"] * 1e11  # 0.03 s → 3e9 s
    with pytest.raises(TrajectoryError, match=r"'t' spans 3e\+09 s; expected at most 3600 s"):
        Trajectory.load(_write(tmp_path, arrays), check=False)


def test_a_task_file_is_answered_plan_it_first(tmp_path):
    task = tmp_path / "drag.yaml"
    task.write_text("name: drag\nobject:\n  shape: box\n")
    with pytest.raises(TrajectoryError, match=r"drag.yaml is a task \(YAML\), not a plan: plan it"):
        Trajectory.load(task)
    (tmp_path / "task.npz").write_text("object: {shape: box}\n")
    with pytest.raises(TrajectoryError, match=r"task.npz is a task \(YAML\)"):
        Trajectory.load(tmp_path / "task.npz")


def test_a_plan_records_the_digest_of_each_file_of_its_hand(leap_hand: Hand, tmp_path):
    import hashlib

    back = Trajectory.load(_traj(leap_hand).save(tmp_path / "plan.npz"))
    files = back.header["hand_files"]
    assert back.header["hand_digest"] == leap_hand.description_digest
    for role, path in (("urdf", leap_hand.urdf.path), ("servo_map", leap_hand.servo_map.path)):
        assert files[role] == {
            "file": path.name,
            "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        }


def test_validation_says_what_the_plan_header_has_in_place_of_a_task(leap_hand: Hand, tmp_path):
    """A plan whose header['task'] is a plain name (a hand-written or foreign file): one line
    that names what was found and what `dexbot plan` writes, not "names no task"."""
    from dexbot.validation.validate import load_for_validation

    path = _traj(leap_hand).save(tmp_path / "plan.npz")
    with pytest.raises(TrajectoryError) as caught:
        load_for_validation(path)
    text = str(caught.value)
    assert "header['task'] = 'x' (a str)" in text and "mapping of path and YAML" in text
    assert "\n" not in text
