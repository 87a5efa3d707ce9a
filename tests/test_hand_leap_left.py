"""The bundled left LEAP Hand (hardware/leap_hand_left): its servo map, its kinematics and
dynamics against MuJoCo's, its fingertips and masses against the public left URDF, and that it
is a left hand (the thumb on the other side of the palm than on the right hand)."""

from __future__ import annotations

import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
import test_kinematics as kinematics_tests

from dexbot.robot import Hand

REPO = Path(__file__).resolve().parents[1]
SHARED_LEFT_URDF = REPO.parent / "shared" / "hands" / "leap_hand" / "leap_hand_left.urdf"


@pytest.fixture(scope="module")
def left() -> Hand:
    return Hand.load("leap_hand_left")


@pytest.fixture(scope="module")
def shared_left(tmp_path_factory) -> Hand:
    """The public left LEAP Hand URDF with the bundled left servo map, as a folder of its own."""
    if not SHARED_LEFT_URDF.is_file():
        pytest.skip(f"the public left LEAP Hand URDF is not at {SHARED_LEFT_URDF}")
    folder = tmp_path_factory.mktemp("shared_leap_left")
    shutil.copytree(SHARED_LEFT_URDF.parent, folder, dirs_exist_ok=True)
    servo_map = (REPO / "hardware" / "leap_hand_left" / "servo_map.yaml").read_text()
    (folder / "servo_map.yaml").write_text(servo_map)
    return Hand.load(folder)


@pytest.fixture(params=["left", "shared_left"])
def hand(request) -> Hand:
    return request.getfixturevalue(request.param)


def test_left_joints_ids_limits_and_servos(left: Hand, leap_hand: Hand):
    assert left.name == "leap_hand_left" and left.root_link == "base"
    assert left.joint_names == [str(i) for i in range(16)] == leap_hand.joint_names
    assert left.servo_ids == list(range(16))
    assert [s.spec.name for s in left.servos] == ["XC330-M288-T"] * 16
    assert [s.direction for s in left.servos] == [1] * 16
    lo, hi = left.limits.lower_rad, left.limits.upper_rad
    # the thumb's 12 and 13 are mirrored in the public left URDF; every other range is the right's
    assert np.allclose(lo[12:14], -leap_hand.limits.upper_rad[12:14])
    assert np.allclose(hi[12:14], -leap_hand.limits.lower_rad[12:14])
    same = np.r_[0:12, 14:16]
    assert np.allclose(lo[same], leap_hand.limits.lower_rad[same])
    assert np.allclose(hi[same], leap_hand.limits.upper_rad[same])
    assert left.description_digest != leap_hand.description_digest


def test_link_poses_match_mujoco(hand: Hand):
    kinematics_tests.test_link_poses_match_mujoco(hand)


def test_point_jacobian_matches_mujoco_and_finite_differences(hand: Hand):
    kinematics_tests.test_point_jacobian_matches_mujoco_and_finite_differences(hand)


def test_mass_matrix_gravity_and_bias_match_mujoco(hand: Hand):
    kinematics_tests.test_mass_matrix_gravity_and_bias_match_mujoco(hand)


def test_fingertips_and_masses_match_the_public_left_urdf(left: Hand, shared_left: Hand):
    kinematics_tests.test_fingertip_frames_match_public_urdf(left, shared_left)
    a = {left.mj_model.body(i).name: left.mj_model.body_mass[i]
         for i in range(left.mj_model.nbody)}
    b = {shared_left.mj_model.body(i).name: shared_left.mj_model.body_mass[i]
         for i in range(shared_left.mj_model.nbody)}
    assert a == pytest.approx(b)


def _handedness(hand: Hand, q: np.ndarray) -> float:
    """Sign of (index − ring) × (thumb − ring) · (middle − base): + for one hand, − for the
    mirror image (MuJoCo's forward kinematics)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[hand.qpos_indices] = q
    mujoco.mj_kinematics(m, d)
    index, middle, ring, thumb = (d.xpos[m.body(t).id] for t in hand.servo_map.fingertips)
    palm = d.xpos[m.body(hand.root_link).id]
    return float(np.dot(np.cross(index - ring, thumb - ring), middle - palm))


def test_the_left_hand_is_the_mirror_image_of_the_right(left: Hand, leap_hand: Hand):
    rng = np.random.default_rng(7)
    mid_r = 0.5 * (leap_hand.limits.lower_rad + leap_hand.limits.upper_rad)
    mid_l = 0.5 * (left.limits.lower_rad + left.limits.upper_rad)
    for _ in range(20):
        dq = rng.uniform(-0.2, 0.2, 16)
        mirror = np.r_[np.ones(12), -1, -1, 1, 1]  # the left's thumb 12/13 turn the other way
        assert _handedness(leap_hand, mid_r + dq) * _handedness(left, mid_l + mirror * dq) < 0
    # the finger links hang from the palm identically: the same finger chain, mirrored palm
    for link in ("fingertip", "fingertip_2", "fingertip_3", "thumb_fingertip"):
        assert left.mj_model.body(link).mass[0] == pytest.approx(
            leap_hand.mj_model.body(link).mass[0])
