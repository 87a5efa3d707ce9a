"""Hand descriptions: effective limits, the embedded LEAP hand, and clear errors on bad input."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from dexbot.cli.hand import format_table
from dexbot.errors import DexbotError, HandDescriptionError, UnknownServoModelError
from dexbot.robot import Hand, HandDescriptionWarning

REPO = Path(__file__).resolve().parents[1]
LEAP = REPO / "hardware" / "leap_hand"


def test_leap_hand_joints_ids_and_limits(leap_hand: Hand):
    assert leap_hand.joint_names == [str(i) for i in range(16)]
    assert leap_hand.servo_ids == list(range(16))
    assert all(s.spec.name == "XC330-M288-T" and s.operating_mode == 5 for s in leap_hand.servos)
    lim = leap_hand.limits
    # Position: URDF ranges (narrower than the servo's ±π).
    assert lim.lower_rad[1] == pytest.approx(-0.314) and lim.upper_rad[1] == pytest.approx(2.23)
    # Torque cap = min(URDF 0.95 N·m, 0.35 A × 0.5167 N·m/A).
    assert lim.torque_Nm == pytest.approx(np.full(16, 0.35 * 0.93 / 1.80))
    assert all(x.torque_source == "servo" for x in leap_hand.joint_limits)
    # Velocity: soft 6 rad/s < URDF 8.48 < servo no-load 81 rpm = 8.48 rad/s.
    assert lim.velocity_rad_s == pytest.approx(np.full(16, 6.0))
    # The qpos order of MuJoCo differs from joint-name order; the mapping is by name.
    m = leap_hand.mj_model
    assert list(leap_hand.qpos_indices[:2]) == [1, 0]  # MCP before abduction in MuJoCo
    for name, adr in zip(leap_hand.joint_names, leap_hand.qpos_indices, strict=True):
        assert m.jnt_qposadr[m.joint(name).id] == adr


def test_effective_limits_take_the_tightest_source(tmp_path):
    folder = _copy_leap(tmp_path)
    text = (folder / "servo_map.yaml").read_text()
    text = text.replace(
        "  default: {velocity_rad_s: 6.0}",
        '  default: {velocity_rad_s: 6.0}\n'
        '  "1": {upper_rad: 1.5, torque_Nm: 0.1, velocity_rad_s: 20.0}',
    )
    (folder / "servo_map.yaml").write_text(text)
    hand = Hand.load(folder)
    j1 = hand.joint_limits[1]
    assert (j1.upper_rad, j1.upper_source) == (1.5, "soft")
    assert (j1.torque_Nm, j1.torque_source) == (0.1, "soft")
    # 20 rad/s soft is looser than the URDF's 8.48 and the servo's 81 rpm (8.482 rad/s).
    assert j1.velocity_source == "urdf" and j1.velocity_rad_s == pytest.approx(8.48)


def test_hand_info_lists_every_joint(leap_hand: Hand):
    table = format_table(leap_hand)
    rows = table.splitlines()[2:]
    assert len(rows) == 16
    assert rows[0].split()[:3] == ["0", "0", "XC330-M288-T"]
    assert "urdf/urdf/soft/servo" in rows[0]


def _copy_leap(tmp_path: Path) -> Path:
    folder = tmp_path / "hand"
    shutil.copytree(LEAP, folder)
    return folder


def _edit(folder: Path, file: str, old: str, new: str) -> None:
    path = folder / file
    text = path.read_text()
    assert old in text, f"test setup: {old!r} not in {file}"
    path.write_text(text.replace(old, new, 1))


def test_missing_urdf(tmp_path):
    folder = _copy_leap(tmp_path)
    (folder / "leap_hand.urdf").unlink()
    with pytest.raises(HandDescriptionError, match="URDF not found: expected a file at"):
        Hand.load(folder)


def test_malformed_urdf(tmp_path):
    folder = _copy_leap(tmp_path)
    (folder / "leap_hand.urdf").write_text("<robot name='x'><link name='a'>")
    with pytest.raises(HandDescriptionError, match="not well-formed XML"):
        Hand.load(folder)


def test_urdf_limit_lower_above_upper(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(folder, "leap_hand.urdf", 'lower="-0.314" upper="2.23"', 'lower="2.5" upper="2.23"')
    with pytest.raises(HandDescriptionError, match=r"lower=2.5 > upper=2.23"):
        Hand.load(folder)


def test_servo_map_names_a_joint_the_urdf_lacks(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(folder, "servo_map.yaml", '"15": {id: 15}', '"15": {id: 15}\n  "16": {id: 16}')
    with pytest.raises(HandDescriptionError, match=r"names joint\(s\) \['16'\] that"):
        Hand.load(folder)


def test_servo_map_misses_a_joint(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(folder, "servo_map.yaml", '  "15": {id: 15}\n', "")
    with pytest.raises(HandDescriptionError, match=r"misses actuated joint\(s\) \['15'\]"):
        Hand.load(folder)


def test_duplicate_servo_ids(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(folder, "servo_map.yaml", '"15": {id: 15}', '"15": {id: 14}')
    with pytest.raises(
        HandDescriptionError, match="duplicate servo ID 14 for joints '14' and '15'"
    ):
        Hand.load(folder)


def test_unknown_servo_model(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(folder, "servo_map.yaml", "model: XC330-M288-T", "model: XC330-M999-T")
    with pytest.raises(UnknownServoModelError, match="Unknown Dynamixel model 'XC330-M999-T'"):
        Hand.load(folder)


def test_limit_in_the_wrong_unit(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(
        folder,
        "servo_map.yaml",
        "  default: {velocity_rad_s: 6.0}",
        '  default: {velocity_rad_s: 6.0}\n  "1": {upper_deg: 90}',
    )
    with pytest.raises(HandDescriptionError, match=r"unknown key\(s\) \['upper_deg'\]"):
        Hand.load(folder)
    folder2 = _copy_leap(tmp_path / "b")
    _edit(
        folder2,
        "servo_map.yaml",
        "  default: {velocity_rad_s: 6.0}",
        '  default: {velocity_rad_s: 6.0}\n  "1": {upper_rad: 90}',
    )
    with pytest.raises(HandDescriptionError, match="is it in degrees"):
        Hand.load(folder2)


def test_soft_limit_lower_above_upper(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(
        folder,
        "servo_map.yaml",
        "  default: {velocity_rad_s: 6.0}",
        '  default: {velocity_rad_s: 6.0}\n  "1": {lower_rad: 1.0, upper_rad: 0.5}',
    )
    with pytest.raises(HandDescriptionError, match=r"lower_rad=1\.0 > upper_rad=0\.5"):
        Hand.load(folder)


def test_current_limit_above_the_servo_maximum(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(folder, "servo_map.yaml", "current_limit_mA: 350", "current_limit_mA: 5000")
    with pytest.raises(HandDescriptionError, match="expected 0 < value <= 2352"):
        Hand.load(folder)


def test_unknown_hand_names_the_available_ones():
    with pytest.raises(HandDescriptionError, match=r"available hands: \[.*'dclaw', 'leap_hand'"):
        Hand.load("no_such_hand")


def test_all_errors_share_the_root():
    assert issubclass(HandDescriptionError, DexbotError)
    assert issubclass(UnknownServoModelError, DexbotError)


def test_the_description_digest_follows_the_files_not_the_folder(tmp_path, leap_hand: Hand):
    """Same URDF and servo map bytes in another folder: same digest; one changed byte in the
    servo map (a current limit) or in the URDF: another digest."""
    copy = _copy_leap(tmp_path)
    assert Hand.load(copy).description_digest == leap_hand.description_digest
    assert leap_hand.description_digest.startswith("sha256:")
    servo_map = copy / "servo_map.yaml"
    text = servo_map.read_text()
    assert "current_limit_mA: 350" in text
    servo_map.write_text(text.replace("current_limit_mA: 350", "current_limit_mA: 351", 1))
    changed = Hand.load(copy).description_digest
    assert changed != leap_hand.description_digest
    urdf = copy / "leap_hand.urdf"
    urdf.write_text(urdf.read_text() + "\n")
    assert Hand.load(copy).description_digest not in (changed, leap_hand.description_digest)


# -- public URDFs as they are (issue 13, item 3) --------------------------------------------------
SHARED_LEAP = REPO.parent / "shared" / "hands" / "leap_hand"
needs_shared = pytest.mark.skipif(not SHARED_LEAP.is_dir(), reason="../shared/hands absent")


def _public_leap(tmp_path: Path) -> Path:
    """The public LEAP URDF and its meshes in a hand folder with the project's servo map."""
    folder = tmp_path / "public_leap"
    shutil.copytree(SHARED_LEAP, folder)
    text = (LEAP / "servo_map.yaml").read_text()
    (folder / "servo_map.yaml").write_text(
        text.replace("urdf: leap_hand.urdf", "urdf: leap_hand_right.urdf"))
    return folder


def _gravity_and_mass_agree(hand: Hand) -> None:
    """The casadi dynamics (adam) agree with MuJoCo's on the repaired model."""
    import mujoco

    q = np.linspace(0.1, 0.5, hand.n_joints)
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[hand.qpos_indices] = q
    mujoco.mj_forward(m, d)
    G = np.array(hand.kinematics.gravity(np.eye(4), q)).ravel()
    assert np.abs(G - d.qfrc_bias[hand.dof_indices]).max() < 1e-8
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    idx = hand.dof_indices
    assert np.abs(np.array(hand.kinematics.mass_matrix(np.eye(4), q))
                  - M[np.ix_(idx, idx)]).max() < 1e-8


@needs_shared
def test_an_inertia_violating_the_triangle_inequality_is_balanced_with_a_warning(tmp_path):
    folder = _public_leap(tmp_path)
    _edit(folder, "leap_hand_right.urdf",
          '<inertia ixx="0.000004798" ixy="0.000000012" ixz="0.000000004" iyy="0.000002862" '
          'iyz="0.000000011" izz="0.000004234"/>',
          '<inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.00001"/>')
    with pytest.warns(HandDescriptionWarning, match=r"link 'pip'.*violate I1 \+ I2 ≥ I3"):
        hand = Hand.load(folder)
    b = hand.mj_model.body("pip").id
    assert np.allclose(hand.mj_model.body_inertia[b], 4e-6)  # the mean of 1, 1, 10 µkg·m²
    _gravity_and_mass_agree(hand)


@needs_shared
@pytest.mark.parametrize("flaw", ["zero mass", "no <inertial>"])
def test_a_moving_link_without_mass_gets_its_geometrys(tmp_path, flaw):
    folder = _public_leap(tmp_path)
    urdf = folder / "leap_hand_right.urdf"
    text = urdf.read_text()
    start = text.index('<link name="fingertip">')
    if flaw == "zero mass":
        i = text.index('<mass value="0.016"/>', start)
        text = text[:i] + '<mass value="0"/>' + text[i + len('<mass value="0.016"/>'):]
    else:
        i = text.index("<inertial>", start)
        j = text.index("</inertial>", i) + len("</inertial>")
        text = text[:i] + text[j:]
    urdf.write_text(text)
    with pytest.warns(HandDescriptionWarning, match=f"link 'fingertip' moves but has {flaw}"):
        hand = Hand.load(folder)
    mass = hand.mj_model.body_mass[hand.mj_model.body("fingertip").id]
    assert 0.005 < mass < 0.05  # its boxes and mesh at 1000 kg/m³
    _gravity_and_mass_agree(hand)


@needs_shared
def test_a_missing_collision_mesh_is_named_in_one_line(tmp_path):
    folder = _public_leap(tmp_path)
    (folder / "meshes" / "collision" / "white_tip.obj").unlink()
    with pytest.raises(HandDescriptionError) as info:
        Hand.load(folder)
    message = str(info.value)
    assert "link 'fingertip'" in message and "white_tip.obj" in message
    assert "not found" in message and "\n" not in message
    folder2 = _public_leap(tmp_path / "b")
    _edit(folder2, "leap_hand_right.urdf", 'filename="meshes/collision/white_tip.obj"',
          'filename="package://leap/meshes/collision/white_tip.obj"')
    with pytest.raises(HandDescriptionError, match="is a URI; expected a path relative"):
        Hand.load(folder2)


@needs_shared
def test_absent_visual_meshes_are_dropped_with_a_note(tmp_path):
    folder = _public_leap(tmp_path)
    (folder / "meshes" / "visual" / "dip.obj").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("error", HandDescriptionWarning)
        hand = Hand.load(folder)
    assert any("'dip'" in n and "visuals are dropped" in n for n in hand.compiled.notes)


def test_a_mujoco_compiler_error_is_one_translated_line(tmp_path):
    folder = _copy_leap(tmp_path)
    _edit(folder, "leap_hand.urdf", '<capsule radius="0.0105"', '<capsule radius="-0.0105"')
    with pytest.raises(HandDescriptionError) as info:
        Hand.load(folder)
    assert "\n" not in str(info.value) and "leap_hand.urdf" in str(info.value)


# -- the root link is read from the URDF (issue 13, item 4) ----------------------------------------
def test_a_root_link_not_named_base(tmp_path):
    from dexbot.robot.tree import link_poses

    folder = _copy_leap(tmp_path)
    urdf = folder / "leap_hand.urdf"
    urdf.write_text(urdf.read_text().replace('<link name="base" />', '<link name="mount" />')
                    .replace('<parent link="base" />', '<parent link="mount" />'))
    hand = Hand.load(folder)
    assert hand.root_link == "mount"
    q = np.full(16, 0.2)
    H = np.eye(4)
    H[:3, 3] = [0.1, 0.2, 0.3]
    poses = link_poses(hand, q, H)
    ref = link_poses(Hand.load("leap_hand"), q, H)
    assert np.allclose(poses["fingertip"][1], ref["fingertip"][1], atol=1e-12)
    assert np.allclose(poses["mount"][1], [0.1, 0.2, 0.3])


# -- servo maps: bad input is one line naming the key (issue 11) ----------------------------------
@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("position_p_gain: 600", 'position_p_gain: "high"',
         r"joints\.\d+\.position_p_gain: expected an integer, found 'high'"),
        ("baud_rate_bps: 4000000", "baud_rate_bps: fast",
         r"baud_rate_bps: expected an integer, found 'fast'"),
        ("soft_limits:\n  default: {velocity_rad_s: 6.0}", "soft_limits: [1, 2]",
         r"soft_limits: expected a mapping joint \(or default\) -> limits, found \[1, 2\]"),
        ("operating_mode: 5", "operating_mode: 16",
         r"operating_mode=16: expected one of \[0, 3, 5\]"),
        ("operating_mode: 5", "operating_mode: 1", r"operating_mode=1: expected one of"),
        ("baud_rate_bps: 4000000", "baud_rate_bps: 4500000", r"runs at most 4000000 bps"),
        ("baud_rate_bps: 4000000", "baud_rate_bps: 1234567", r"expected one of \[9600"),
        ("position_p_gain: 600", "position_p_gain: 70000", r"expected 0 \.\. 16383"),
        ("return_delay_time_us: 0", "return_delay_time_us: 3", r"multiple of 2 µs"),
        ("joints:\n", "contact_surfaces: {fingertip: [{kind: cone}]}\njoints:\n",
         r"contact_surfaces.fingertip\[0\].kind: expected one of \['box', 'capsule', 'sphere'\]"),
        ("joints:\n", "contact_surfaces: {nope: []}\njoints:\n",
         r"contact_surfaces names link\(s\) \['nope'\]"),
        ("current_limit_mA: 350", "current_limit_mA: 350\n  armature_kg_m2: -1",
         r"armature_kg_m2: expected 0 \.\. 100"),
    ],
)
def test_bad_servo_map_values_are_one_line_errors(tmp_path, capsys, old, new, expected):
    folder = _copy_leap(tmp_path)
    _edit(folder, "servo_map.yaml", old, new)
    with pytest.raises(HandDescriptionError, match=expected) as info:
        Hand.load(folder)
    assert "\n" not in str(info.value) and "servo_map.yaml" in str(info.value)
    from dexbot.cli import main

    assert main(["hand", "info", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dexbot: error: ")


def test_a_servo_map_that_is_not_utf8_or_an_alias_bomb(tmp_path):
    folder = _copy_leap(tmp_path)
    (folder / "servo_map.yaml").write_bytes(b"hand: caf\xe9\n")
    with pytest.raises(HandDescriptionError, match="is not UTF-8"):
        Hand.load(folder)
    bomb = "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
    for i, name in enumerate("bcdefghij"):
        prev = "abcdefghij"[i]
        bomb += f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 10) + "]\n"
    (folder / "servo_map.yaml").write_text(bomb)
    with pytest.raises(HandDescriptionError, match="expands to more than"):
        Hand.load(folder)


# -- simulation keys per joint (for the simulated scene) ------------------------------------------
def test_simulation_keys_default_per_servo_model_and_override_per_joint(tmp_path):
    from dexbot.servo import servo_spec

    hand = Hand.load("leap_hand")
    spec = servo_spec("XC330-M288-T")
    assert spec.sim_damping_Nm_s_per_rad == 0.03 and spec.sim_frictionloss_Nm == 0.001
    assert all(s.damping_Nm_s_per_rad == 0.03 and s.armature_kg_m2 == 0.0 for s in hand.servos)
    dclaw = Hand.load("dclaw")
    w210 = servo_spec("XM430-W210-T")
    assert all(s.armature_kg_m2 == w210.sim_armature_kg_m2 > 0 for s in dclaw.servos)
    assert w210.sim_source
    folder = _copy_leap(tmp_path)
    _edit(folder, "servo_map.yaml", '"3":  {id: 3}',
          '"3":  {id: 3, damping_Nm_s_per_rad: 0.05, frictionloss_Nm: 0.002, '
          'armature_kg_m2: 1.0e-5}')
    s3 = Hand.load(folder).servos[3]
    assert (s3.damping_Nm_s_per_rad, s3.frictionloss_Nm, s3.armature_kg_m2) == (0.05, 0.002,
                                                                               1e-5)


def test_the_urdf_may_be_a_path_relative_to_the_servo_map(tmp_path):
    folder = tmp_path / "hands" / "mine"
    folder.mkdir(parents=True)
    text = (LEAP / "servo_map.yaml").read_text()
    rel = Path("..", "..", "leap")
    shutil.copytree(LEAP, tmp_path / "leap")
    (folder / "servo_map.yaml").write_text(text.replace("urdf: leap_hand.urdf",
                                                        f"urdf: {rel / 'leap_hand.urdf'}"))
    hand = Hand.load(folder)
    assert hand.urdf.path.resolve() == (tmp_path / "leap" / "leap_hand.urdf").resolve()


@needs_shared
def test_the_command_line_says_a_repair_in_one_line(tmp_path):
    """`dexbot plan` with a hand whose URDF MuJoCo needs repaired: one `dexbot: warning:` line
    naming the link, not Python's warning format with its source line."""
    import subprocess
    import sys

    folder = _public_leap(tmp_path)
    _edit(folder, "leap_hand_right.urdf",
          '<inertia ixx="0.000004798" ixy="0.000000012" ixz="0.000000004" iyy="0.000002862" '
          'iyz="0.000000011" izz="0.000004234"/>',
          '<inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.00001"/>')
    proc = subprocess.run([sys.executable, "-m", "dexbot.cli", "plan", "lift_box", "--hand",
                           str(folder), "--frames", "2", "--quiet", "--no-jit",
                           "-o", str(tmp_path / "p.npz")],
                          capture_output=True, text=True, timeout=600)
    # (lift_box's grasp is the bundled hand's: this hand refuses it, in one line too)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "'pip'" in ln]
    assert lines and all(ln.startswith("dexbot: warning: ") for ln in lines), proc.stderr
    assert "HandDescriptionWarning" not in proc.stderr and "warnings.warn" not in proc.stderr
