"""A moving wrist (issue 15, Liu 2009's arm DOFs): the hand base carried along the task's
world-frame keyframes. Eq. 5 on a moving base against MuJoCo's inverse dynamics of a
free-floating hand; the task format; the plan file's `wrist_pos`/`wrist_quat`; the bundled
carry_box_wrist planned (Eq. 5–7 recomputed with MuJoCo in the world frame) and validated with
the base driven along the plan in simulation."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
import yaml
from plan_checks import assert_plan_physical, check_plan
from scipy.spatial.transform import Rotation

from dexbot.errors import PlanningError, TaskError, TrajectoryError
from dexbot.paths import configs_dir
from dexbot.planner.loop import PlanOptions, plan_task
from dexbot.planner.output import to_trajectory
from dexbot.task import load_task, task_from_dict
from dexbot.trajectory import Trajectory
from dexbot.validation.validate import ValidationOptions, load_for_validation, validate

TASK = "carry_box_wrist"


def _free_hand(hand):
    """MuJoCo's hand model on a free joint, without passive forces or contacts."""
    spec = hand.mj_spec()
    next(iter(spec.worldbody.bodies)).add_freejoint(name="base")
    for j in spec.joints:
        if j.name != "base":
            j.damping = np.zeros(3)
            j.frictionloss = 0.0
    m = spec.compile()
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return m


def test_moving_base_dynamics_match_mujoco_inverse_dynamics(leap_hand):
    """The joint rows of M[a_b; q̈] + h(q, [v_b; q̇]) (adam, mixed representation) equal
    MuJoCo's qfrc_inverse of the free-floating hand, at random poses, twists and rates; and the
    base's motion matters: the fixed-base expression misses it by far more than round-off."""
    kin = leap_hand.kinematics
    m = _free_hand(leap_hand)
    d = mujoco.MjData(m)
    qi = [m.jnt_qposadr[m.joint(n).id] for n in leap_hand.joint_names]
    di = [m.jnt_dofadr[m.joint(n).id] for n in leap_hand.joint_names]
    rng = np.random.default_rng(3)
    worst = effect = 0.0
    for trial in range(20):
        q = rng.uniform(leap_hand.limits.lower_rad, leap_hand.limits.upper_rad)
        qd, qdd = rng.normal(size=16), 10 * rng.normal(size=16)
        R = Rotation.random(random_state=trial).as_matrix()
        p, v, w_body = rng.normal(size=3) * 0.2, rng.normal(size=3), 3 * rng.normal(size=3)
        a, al_body = 5 * rng.normal(size=3), 20 * rng.normal(size=3)
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        d.qpos[:3], d.qpos[3:7], d.qpos[qi] = p, [w, x, y, z], q
        d.qvel[:3], d.qvel[3:6], d.qvel[di] = v, w_body, qd
        d.qacc[:3], d.qacc[3:6], d.qacc[di] = a, al_body, qdd
        mujoco.mj_inverse(m, d)
        ref = d.qfrc_inverse[di]
        H = np.eye(4)
        H[:3, :3], H[:3, 3] = R, p
        vb = np.r_[v, R @ w_body]  # world-frame twist of the root's origin
        ab = np.r_[a, R @ al_body]  # ω̇_world = R ω̇_body (ω × ω = 0)
        mine = (np.array(kin.mass_matrix(H, q)) @ qdd + np.array(kin.base_coupling(H, q)) @ ab
                + np.array(kin.moving_base_bias(H, q, vb, qd)).ravel())
        fixed = (np.array(kin.mass_matrix(H, q)) @ qdd + np.array(kin.bias(H, q, qd)).ravel())
        scale = 1.0 + np.abs(ref).max()
        worst = max(worst, float(np.abs(mine - ref).max()) / scale)
        effect = max(effect, float(np.abs(fixed - ref).max()) / scale)
    assert worst < 1e-10
    assert effect > 1e-3


def _raw(name: str = TASK) -> dict:
    return yaml.safe_load((configs_dir() / f"{name}.yaml").read_text())


def test_the_wrist_keyframes_are_loaded_in_the_world_frame():
    task = load_task(TASK)
    assert task.moving_base and task.hand.wrist.mode == "prescribed"
    frames = range(task.n_frames)
    base = task.base_states(frames)
    obj = task.object_states(frames)
    assert np.allclose(base.position_m[0], task.hand.base.position_m)
    assert np.allclose(base.position_m[-1] - base.position_m[0], [0.0, 0.1, 0.05], atol=1e-9)
    assert np.allclose(task.base_matrix(task.n_frames - 1)[:3, 3], base.position_m[-1])
    # the box's world keyframes follow the wrist's: it keeps its place in the hand
    assert np.allclose(obj.position_m - base.position_m, obj.position_m[0] - base.position_m[0],
                       atol=1e-12)
    assert np.abs(base.acceleration_m_s2).max() > 0.3  # [m/s²]: the fingers feel it
    # the trajectory frame "hand_base" is the base at t = 0: fixed tasks keep their meaning
    fixed = load_task("lift_box")
    assert not fixed.moving_base
    s = fixed.base_states([0, 20])
    assert np.allclose(s.position_m, fixed.hand.base.position_m) and not s.velocity_m_s.any()


@pytest.mark.parametrize("change, message", [
    ({"mode": "drive"}, "expected one of ['prescribed', 'planned']"),
    ({"keyframes": []}, "at least one keyframe"),
    ({"speed": 1}, "hand.wrist: unknown key"),
    ({"max_speed_m_s": 1}, "not a key of a prescribed wrist"),
    ({"keyframes": [{"time_s": 0.0, "position_m": [0, 0, 0]}]},
     "a keyframe at time_s = 0 must equal the base's pose"),
    ({"keyframes": [{"time_s": 1.0, "position_m": [0, 0, 1]},
                    {"time_s": 0.5, "position_m": [0, 0, 1]}]}, "strictly increasing"),
])
def test_a_bad_wrist_is_a_task_error_naming_the_key(change, message):
    raw = _raw()
    raw["hand"]["wrist"].update(change)
    with pytest.raises(TaskError, match=r"hand\.wrist") as err:
        task_from_dict(raw, "bad.yaml")
    assert message in str(err.value)


@pytest.mark.parametrize("change, message", [
    ({"position_lower_m": [0.01, 0, 0]}, "expected lower ≤ 0 ≤ upper"),
    ({"max_speed_m_s": 0}, "max_speed_m_s"),
    ({"max_acceleration_m_s2": -1}, "max_acceleration_m_s2"),
    ({"keyframes": [{"time_s": 1.0}]}, "not a key of a planned wrist"),
    ({"position_upper_m": [0, 0]}, "expected a list of 3 numbers"),
])
def test_a_bad_planned_wrist_is_a_task_error_naming_the_key(change, message):
    raw = _raw("lift_box_wrist")
    raw["hand"]["wrist"].update(change)
    with pytest.raises(TaskError, match=r"hand\.wrist") as err:
        task_from_dict(raw, "bad.yaml")
    assert message in str(err.value)
    del raw["hand"]["wrist"]["max_speed_m_s"]
    with pytest.raises(TaskError, match="a planned wrist expects"):
        task_from_dict({**raw, "hand": {**raw["hand"], "wrist": {
            k: v for k, v in _raw("lift_box_wrist")["hand"]["wrist"].items()
            if k != "max_speed_m_s"}}}, "bad.yaml")


@pytest.fixture(scope="module")
def carry_plan(tmp_path_factory, leap_hand):
    task = load_task(TASK)
    options = PlanOptions()
    result = plan_task(task, leap_hand, options)
    path = tmp_path_factory.mktemp("wrist") / f"{TASK}.npz"
    return to_trajectory(leap_hand, task, result, options).save(path), result


def test_the_carry_satisfies_eq5_to_7_on_the_moving_base(carry_plan, leap_hand):
    """Every frame's Eq. 5 with the base's fictitious forces (MuJoCo's inverse dynamics of the
    free-floating hand at the plan's base poses), Eq. 6 and Eq. 7 in the world frame."""
    path, result = carry_plan
    traj = Trajectory.load(path)
    task = load_task(TASK)
    assert traj.moving_base and traj.header["wrist"]["mode"] == "prescribed"
    base = task.base_states(range(traj.n_frames))
    assert np.allclose(traj.wrist_pos, base.position_m, atol=1e-12)
    assert np.allclose(np.abs(traj.wrist_quat @ traj.wrist_quat[0]), 1.0)
    r = check_plan(traj, task, leap_hand)
    assert r.eq5_Nm < 1e-8 and r.eq6_m < 1e-8 and r.eq7_static_m < 1e-8, r
    assert r.checked_eq7 >= 3 * (traj.n_frames - 1)
    assert r.q_limit_rad == 0 and r.u_limit_Nm == 0
    # the fingers hold the box in the carried hand: the plan's joints barely change
    assert np.abs(traj.q - traj.q[0]).max() < 0.2
    assert result.stats["ipopt_fallbacks"] == 0


def test_the_plan_file_keeps_the_wrist_and_old_files_load(carry_plan, tmp_path):
    path, _ = carry_plan
    traj = Trajectory.load(path)
    data = dict(np.load(path))
    old = tmp_path / "old.npz"
    np.savez(old, **{k: v for k, v in data.items() if not k.startswith("wrist_")})
    loaded = Trajectory.load(old)
    assert loaded.wrist_pos is None and not loaded.moving_base
    bad = tmp_path / "bad.npz"
    np.savez(bad, **{**data, "wrist_pos": data["wrist_pos"][:-1]})
    with pytest.raises(TrajectoryError, match="wrist_pos"):
        Trajectory.load(bad)
    broken = copy.deepcopy(traj)
    broken.wrist_quat = broken.wrist_quat * 2
    with pytest.raises(TrajectoryError, match="wrist_quat"):
        broken.check_structure()


def test_a_fixed_base_plan_records_its_constant_base(leap_hand, tmp_path):
    task = load_task("lift_box")
    options = PlanOptions(max_frames=3)
    traj = to_trajectory(leap_hand, task, plan_task(task, leap_hand, options), options)
    assert np.array_equal(traj.wrist_pos, np.tile(task.hand.base.position_m, (3, 1)))
    assert np.allclose(traj.wrist_quat, np.tile(task.hand.base.quat_wxyz, (3, 1)))
    assert not traj.moving_base and traj.header["wrist"]["mode"] == "fixed"


def test_the_carry_validates_with_the_base_driven_and_positions_only_drop(carry_plan):
    """In MuJoCo the hand base (a free joint with an arm's inertia) is driven along the plan's
    wrist poses; with the planned torques the box follows within 5 mm / 5°; as positions only
    the fingers do not hold it against its inertia and it falls out of the moving hand."""
    path, _ = carry_plan
    traj, hand, task = load_for_validation(path)
    r = validate(traj, hand, task, ValidationOptions(bus="inprocess"), str(path))
    assert r.playback.reason == "completed" and r.targets_met, r.lines()
    assert r.base_pos_err_m is not None and r.base_pos_err_m < 2e-4  # the base tracks
    moved = r.object_pos[-1] - r.object_pos[0]
    assert np.allclose(moved, [0.0, 0.1, 0.05], atol=0.005)  # carried with the hand
    u0 = validate(traj, hand, task, ValidationOptions(bus="inprocess", torque=False), str(path))
    assert u0.dropped and not u0.targets_met


def test_a_planned_wrist_lifts_the_box_10_cm_within_its_bounds(leap_hand, tmp_path):
    """lift_box_wrist: the base position is a synthesis variable; the wrist does the 10 cm lift
    the fingers alone cannot (lift_box stops at 3 cm), within its range, speed and acceleration
    bounds; Eq. 5 (backward differences of the planned base, as the synthesis) holds against
    MuJoCo's inverse dynamics; in simulation the base follows the plan and the box its path."""
    task = load_task("lift_box_wrist")
    wrist = task.hand.wrist
    assert wrist.mode == "planned"
    options = PlanOptions()
    result = plan_task(task, leap_hand, options)
    path = to_trajectory(leap_hand, task, result, options).save(tmp_path / "lbw.npz")
    traj = Trajectory.load(path)
    assert traj.header["wrist"]["mode"] == "planned"
    offset = traj.wrist_pos - traj.wrist_pos[0]
    assert offset[-1, 2] > 0.08  # the wrist lifts (of the box's 10 cm)
    assert np.all(offset >= np.asarray(wrist.position_lower_m) - 1e-9)
    assert np.all(offset <= np.asarray(wrist.position_upper_m) + 1e-9)
    dt = float(task.dt_s)
    v = np.diff(traj.wrist_pos, axis=0) / dt
    a = np.diff(traj.wrist_pos, n=2, axis=0) / dt**2
    assert np.abs(v).max() <= wrist.max_speed_m_s + 1e-9
    assert np.abs(a).max() <= wrist.max_acceleration_m_s2 + 1e-6
    assert np.allclose(traj.wrist_quat, traj.wrist_quat[0])  # orientation fixed
    r = check_plan(traj, task, leap_hand)
    assert r.eq5_Nm < 1e-8 and r.eq6_m < 1e-8 and r.eq7_static_m < 1e-8, r
    assert np.abs(traj.q - traj.q[0]).max() < 0.2  # the fingers barely move
    loaded, hand, vtask = load_for_validation(path)
    v = validate(loaded, hand, vtask, ValidationOptions(bus="inprocess"), str(path))
    assert v.targets_met, v.lines()
    assert v.object_pos[-1, 2] - v.object_pos[0, 2] == pytest.approx(0.1, abs=0.005)


def test_without_the_wrist_the_fingers_cannot_lift_10_cm(leap_hand):
    """The same task with a fixed base: the synthesis fails part-way (the fingers' range)."""
    raw = _raw("lift_box_wrist")
    del raw["hand"]["wrist"]
    task = task_from_dict(raw, "fixed_lift_box_wrist.yaml")
    with pytest.raises(PlanningError, match="hand synthesis failed"):
        plan_task(task, leap_hand, PlanOptions())


# -- a hand on Dynamixel wrist joints (hardware/leap_wrist) ------------------------------------
def test_the_wrist_hand_is_the_leap_hand_composed_by_reference(leap_hand):
    """hardware/leap_wrist holds only the wrist; its URDF is composed on load with the LEAP
    Hand's under the flange, and its fingertips are the LEAP Hand's carried by the wrist chain
    (75 mm along z at zero wrist angles, turned by the pitch and roll joints)."""
    from dexbot.paths import hardware_dir
    from dexbot.robot import Hand

    folder = hardware_dir() / "leap_wrist"
    urdfs = [p.read_text() for p in folder.iterdir() if p.suffix == ".urdf"]
    assert len(urdfs) == 1 and urdfs[0].count("<link") == 3  # the wrist's links only
    assert "palm_lower" not in urdfs[0]  # nothing of LEAP's copied
    hand = Hand.load("leap_wrist")
    assert hand.joint_names == [*leap_hand.joint_names, "wrist_pitch", "wrist_roll"]
    assert hand.root_link == "wrist_mount"
    assert np.allclose(hand.limits.torque_Nm[16:], 1.5 * hand.units.torque_constant_Nm_per_A[16:])
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.uniform(hand.limits.lower_rad, hand.limits.upper_rad)
        pitch, roll = q[16:]
        T = (Rotation.from_rotvec([0, pitch, 0]).as_matrix()
             @ Rotation.from_rotvec([0, 0, roll]).as_matrix())
        H_leap = np.eye(4)
        H_leap[:3, :3] = T
        H_leap[:3, 3] = Rotation.from_rotvec([0, pitch, 0]).as_matrix() @ [0, 0, 0.045] + \
            T @ [0, 0, 0.03]
        for link in ("fingertip", "thumb_fingertip"):
            a = np.array(hand.kinematics.point_position(link)(np.eye(4), q, [0, 0, 0]))
            b = np.array(leap_hand.kinematics.point_position(link)(H_leap, q[:16], [0, 0, 0]))
            assert np.allclose(a, b, atol=1e-12)


def test_a_composed_hands_digest_is_its_sources_not_its_checkout(tmp_path):
    """The same composed hand in two folders has one digest (the composed URDF names absolute
    paths; the digest reads the sources), and an edit of the attached URDF changes it."""
    import shutil

    from dexbot.paths import hardware_dir
    from dexbot.robot import Hand

    digests = []
    for name in ("a", "b"):
        for hand in ("leap_wrist", "leap_hand"):
            shutil.copytree(hardware_dir() / hand, tmp_path / name / hand)
        digests.append(Hand.load(tmp_path / name / "leap_wrist").description_digest)
    assert digests[0] == digests[1] == Hand.load("leap_wrist").description_digest
    leap = tmp_path / "b" / "leap_hand" / "leap_hand.urdf"
    leap.write_text(leap.read_text().replace('<robot name="', '<robot name="x', 1))
    assert Hand.load(tmp_path / "b" / "leap_wrist").description_digest != digests[0]


def test_a_bad_attachment_is_an_error_naming_it(tmp_path):
    from dexbot.errors import HandDescriptionError
    from dexbot.paths import hardware_dir
    from dexbot.robot.compose import Attachment, compose_urdf

    wrist = hardware_dir() / "leap_wrist" / "wrist.urdf"
    leap = hardware_dir() / "leap_hand" / "leap_hand.urdf"
    with pytest.raises(HandDescriptionError, match="parent_link 'nowhere'"):
        compose_urdf(wrist, [(leap, Attachment(str(leap), "nowhere"))])
    with pytest.raises(HandDescriptionError, match="already used"):
        compose_urdf(wrist, [(wrist, Attachment(str(wrist), "wrist_flange"))])
    with pytest.raises(HandDescriptionError, match="URDF not found"):
        compose_urdf(wrist, [(tmp_path / "x.urdf", Attachment("x.urdf", "wrist_flange"))])


def test_the_wrist_joints_tilt_the_box_and_it_validates(tmp_path):
    """tilt_box_wrist_joints: the box turns 20° about the wrist's pitch axis; the plan does it
    with the wrist pitch (the cheap joint in Eq. 8's units of τ̄), the fingers keep the grasp,
    and in simulation (the wrist servos simulated like the fingers') it follows the plan."""
    from dexbot.robot import Hand

    task = load_task("tilt_box_wrist_joints")
    hand = Hand.load(task.hand.name)
    options = PlanOptions()
    result = plan_task(task, hand, options)
    path = to_trajectory(hand, task, result, options).save(tmp_path / "tilt.npz")
    traj = Trajectory.load(path)
    pitch = traj.q[:, hand.joint_names.index("wrist_pitch")]
    assert pitch[0] - pitch[-1] > 0.25  # [rad] of the box's 0.35
    assert np.abs(traj.q[:, :16] - traj.q[0, :16]).max() < pitch[0] - pitch[-1]
    # Eq. 6 at the assert_plan_physical tolerance: the grasp's angles are written to 1e-6
    # rad, on the wrist's 0.2 m lever 3e-7 m at frame 0
    r = assert_plan_physical(traj, task, hand)
    assert r.eq5_Nm < 1e-8 and r.eq7_static_m < 1e-8, r
    loaded, vhand, vtask = load_for_validation(path)
    v = validate(loaded, vhand, vtask, ValidationOptions(bus="inprocess"), str(path))
    assert v.targets_met, v.lines()
    assert v.object_pos[-1, 2] - v.object_pos[0, 2] > 0.03  # lifted on the arc


def test_the_torque_cap_rows_carry_the_bases_fictitious_forces(leap_hand):
    """With `planner.joint_torque_limits` on a prescribed wrist, the force planner's linearised
    caps −τ̄ − G ≤ Σ Jᵀf ≤ τ̄ − G hold G = the joints' rows of MuJoCo's inverse dynamics of the
    hand at rest on the accelerating base (free-floating model, mj_inverse)."""
    from dexbot.planner.contacts import detect_contacts
    from dexbot.planner.forces import ForcePlanner
    from dexbot.planner.wrist import WristTrack

    raw = _raw()
    raw["planner"]["joint_torque_limits"] = True
    task = task_from_dict(raw, "carry_caps.yaml")
    wrist = WristTrack(task, task.n_frames)
    fp = ForcePlanner(task, leap_hand)
    fp.base_pose, fp.base_motion = wrist.pose, wrist.motion
    contacts = detect_contacts(leap_hand, task)
    q = task.grasp_vector(leap_hand.joint_names)
    m = _free_hand(leap_hand)
    d = mujoco.MjData(m)
    qi = [m.jnt_qposadr[m.joint(n).id] for n in leap_hand.joint_names]
    di = [m.jnt_dofadr[m.joint(n).id] for n in leap_hand.joint_names]
    tau = leap_hand.limits.torque_Nm
    effect = 0.0
    for k in (0, 10, 20, 30):
        fp._q_now = q
        problem = fp.problem(k, contacts, 1)
        H = wrist.pose(k)
        vb, ab = wrist.motion(k)
        R = H[:3, :3]
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        d.qpos[:3], d.qpos[3:7], d.qpos[qi] = H[:3, 3], [w, x, y, z], q
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        d.qvel[:3], d.qvel[3:6] = vb[:3], R.T @ vb[3:]
        d.qacc[:3], d.qacc[3:6] = ab[:3], R.T @ ab[3:]
        mujoco.mj_inverse(m, d)
        G = d.qfrc_inverse[di]
        assert np.allclose(problem.tq_lo, -tau - G, atol=1e-12)
        assert np.allclose(problem.tq_hi, tau - G, atol=1e-12)
        d.qvel[:6] = 0.0
        d.qacc[:6] = 0.0
        mujoco.mj_inverse(m, d)
        effect = max(effect, float(np.abs(G - d.qfrc_inverse[di]).max()))
    assert effect > 1e-5  # [N·m]: the base's acceleration matters at these frames
