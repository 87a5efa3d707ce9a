"""`dexbot grasp` (issue 13, item 2): the bundled tasks are what it makes of their specs, a
changed object just works through a spec, contacts touch from outside, links are kept off the
object, and failures say which link, how far and which limit."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from dexbot.cli import main
from dexbot.errors import TaskError
from dexbot.grasp import GraspError, make_grasp, make_task
from dexbot.planner.contacts import detect_contacts
from dexbot.robot import Hand
from dexbot.robot.tree import link_poses
from dexbot.task import task_from_dict

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
TASK_SPECS = [p for p in sorted((CONFIGS / "grasps").glob("*.yaml"))
              if "hands" in yaml.safe_load(p.read_text())]
"""Task specs of several hands (tests/test_grasp_task_specs.py)."""
ALL_SPECS = [p for p in sorted((CONFIGS / "grasps").glob("*.yaml")) if p not in TASK_SPECS]
SPECS = [p for p in ALL_SPECS if (CONFIGS / p.name).is_file()]
"""Specs of single-hand tasks: `dexbot grasp` writes the whole task."""
HAND_SPECS = [p for p in ALL_SPECS if p not in SPECS]
"""Specs of one hand of a task of several (`<task>_<role>.yaml`): the task's hands: entry of
that role holds the grasp and base pose `dexbot grasp` makes of it (docs/scenarios.md)."""


def _task_and_role(spec: Path) -> tuple[str, str]:
    stem, _, role = spec.stem.rpartition("_")
    return stem, role


def _spec(name: str) -> dict:
    return yaml.safe_load((CONFIGS / "grasps" / f"{name}.yaml").read_text())


def test_every_bundled_task_has_a_grasp_spec():
    """A spec per single-hand task, a spec per hand of a task of several hands and a task
    spec naming them."""
    expected = set()
    for path in CONFIGS.glob("*.yaml"):
        raw = yaml.safe_load(path.read_text())
        roles = [h["role"] for h in raw["hands"]] if "hands" in raw else [None]
        expected |= {path.stem if r is None else f"{path.stem}_{r}" for r in roles}
    assert {p.stem for p in ALL_SPECS} == expected
    assert {p.stem for p in TASK_SPECS} == {
        p.stem for p in CONFIGS.glob("*.yaml") if "hands" in yaml.safe_load(p.read_text())}


@pytest.mark.parametrize("spec", HAND_SPECS, ids=[p.stem for p in HAND_SPECS])
def test_each_hand_of_a_bundled_task_is_what_dexbot_grasp_makes_of_its_spec(spec):
    name, role = _task_and_role(spec)
    raw = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    entry = next(h for h in raw["hands"] if h["role"] == role)
    made = make_task(yaml.safe_load(spec.read_text()), base_dir=spec.parent)
    assert made["hand"]["name"] == entry["name"]
    assert np.allclose(made["hand"]["base_position_m"], entry["base_position_m"], atol=1e-7)
    assert np.allclose(made["hand"]["base_orientation"]["quat_wxyz"],
                       entry["base_orientation"]["quat_wxyz"], atol=1e-9)
    got, want = made["grasp"]["joint_angles_rad"], entry["grasp"]["joint_angles_rad"]
    assert set(got) == set(want)
    assert np.allclose([got[j] for j in want], [want[j] for j in want], atol=5e-7)


@pytest.mark.parametrize("spec", SPECS, ids=[p.stem for p in SPECS])
def test_the_bundled_task_is_what_dexbot_grasp_makes_of_its_spec(spec, tmp_path, monkeypatch,
                                                                 capsys):
    monkeypatch.chdir(REPO)  # the file's first line names the spec from the checkout's root
    out = tmp_path / f"{spec.stem}.yaml"
    assert main(["grasp", str(spec.relative_to(REPO)), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"grasp {spec.stem}:" in printed and f"wrote {out}" in printed
    assert out.read_bytes() == (CONFIGS / f"{spec.stem}.yaml").read_bytes()


def test_a_drag_box_5_mm_thicker_just_works_through_its_spec(leap_hand):
    """Issue 13: the drag box 5 mm thicker in its pinched dimension (z). With the old grasp
    angles the fingertips penetrate it by 2.5 mm; its spec makes a grasp that touches it."""
    old = yaml.safe_load((CONFIGS / "drag_box_light.yaml").read_text())
    old["object"]["size_m"][2] += 0.005
    old["environment"][0]["points_m"] = [[0.03, y, z] for z in (-0.0225, 0.0225)
                                         for y in (-0.05, 0.05)]
    with pytest.raises(TaskError, match=r"penetrates the object.*by 2\.50 mm"):
        detect_contacts(leap_hand, task_from_dict(old, "old.yaml"))
    spec = _spec("drag_box_light")
    spec["object"]["size_m"][2] += 0.005
    task = task_from_dict(make_task(spec, CONFIGS / "grasps"), "new.yaml")
    contacts = detect_contacts(leap_hand, task)
    assert sorted(c.link for c in contacts) == ["fingertip", "fingertip_2", "thumb_fingertip"]
    assert all(abs(c.gap_m) < 1e-6 for c in contacts)
    assert {round(abs(c.p[2]), 6) for c in contacts} == {0.0225}  # on the ±z faces
    # the table corners follow the box (environment: object_face: +x)
    assert np.allclose(np.abs(task.environment[0].points_m[:, 2]), 0.0225)


def _sphere_at_fingertip(hand: Hand, radius: float, offset: np.ndarray) -> dict:
    q = np.zeros(16)
    q[[1, 5, 9]], q[[2, 6, 10]], q[[3, 7, 11]], q[12] = 0.9, 0.5, 0.3, 1.3
    R, x = link_poses(hand, q)["fingertip"]
    cap = hand.surfaces_of("fingertip")[0]
    centre = R @ cap.pos + x + offset
    return {
        "name": "sphere", "hand": {"name": "leap_hand", "base_position_m": [0, 0, 0.3]},
        "object": {"shape": "sphere", "radius_m": radius, "mass_kg": 0.05, "friction": 0.8,
                   "position_m": centre.tolist()},
        "grasp": {"nominal_joint_angles_rad": {str(i): float(v) for i, v in enumerate(q)},
                  "contacts": [{"link": "fingertip", "face": "surface"}]},
        "trajectory": {"keyframes": [{"time_s": 0.5}]},
    }


@pytest.mark.parametrize("offset_mm", [(0.0, -12.0, 0.0), (-14.0, 0.0, 0.0), (0.0, 0.0, -15.0)])
def test_a_contact_touches_the_object_from_outside(leap_hand, offset_mm):
    """A sphere overlapping the fingertip: the tangency rows alone accept n_link = +n_object
    (the fingertip touching the sphere from inside); the grasp touches it from outside."""
    spec = _sphere_at_fingertip(leap_hand, 0.012, np.array(offset_mm) * 1e-3)
    result = make_grasp(spec)
    task = task_from_dict(result.task, "sphere.yaml")
    contacts = detect_contacts(leap_hand, task)
    assert [c.link for c in contacts] == ["fingertip"]
    c = contacts[0]
    R_o, c_o = task.object_pose_world(0)
    R_l, x_l = link_poses(leap_hand, result.solution.q, task.base_matrix())["fingertip"]
    n_hand = R_l @ leap_hand.surfaces_of("fingertip")[0].normal(c.h)
    assert float(n_hand @ (R_o @ c.normal)) == pytest.approx(-1.0, abs=1e-6)
    # the fingertip's capsule centre line is outside the sphere by its radius
    h_world = R_l @ c.h + x_l
    assert np.linalg.norm(h_world - c_o) == pytest.approx(0.012, abs=1e-6)


def test_a_fingertip_deep_inside_the_object_is_refused_clearly(leap_hand):
    spec = _sphere_at_fingertip(leap_hand, 0.03, np.zeros(3))
    with pytest.raises(GraspError, match=r"grasp IK failed.*fingertip gets within .* mm"):
        make_grasp(spec)


def test_contacts_out_of_reach_say_which_link_and_how_far():
    spec = _spec("drag_box_light")
    spec["object"]["free_position"] = False
    spec["object"]["position_m"] = [0.3, 0.02, 0.09]
    with pytest.raises(GraspError) as info:
        make_grasp(spec, source="far.yaml")
    message = str(info.value)
    assert "fingertip, fingertip_2, thumb_fingertip cannot reach the object" in message
    assert "fingertip gets within 11" in message and "mm of its object patch" in message
    assert "\n" not in message


def test_a_finger_in_the_way_is_kept_off_the_object(leap_hand):
    """The ring finger curled into the box at the nominal pose: a separation row keeps its
    middle phalanx off, and the planner's detection finds exactly the three fingertips."""
    spec = _spec("drag_box_light")
    spec["grasp"]["nominal_joint_angles_rad"].update({"9": 1.2, "10": 0.8, "11": 0.5})
    result = make_grasp(spec)
    assert result.rounds >= 2 and any("dip_3" in n for n in result.notes)
    task = task_from_dict(result.task, "ring.yaml")
    assert sorted(c.link for c in detect_contacts(leap_hand, task)) == [
        "fingertip", "fingertip_2", "thumb_fingertip"]


def test_auto_contacts_take_the_fingertips_nearest_the_object():
    spec = _spec("dclaw_lift_can")
    result = make_grasp(spec)
    assert sorted(c.link for c in result.contacts) == ["link_f1_3", "link_f2_3", "link_f3_3"]
    for c in result.contacts:
        assert c.face == "rim" and abs(c.gap_m) < 1e-6
        assert c.cone_deg is not None and c.cone_deg <= 70.0 + 1e-6  # inside the fit's cone
        assert abs(c.sim_gap_m) < 2e-4  # MuJoCo's collision of the mesh agrees
    two = copy.deepcopy(spec)
    two["grasp"]["fingertips"] = 2
    assert len(make_grasp(two).contacts) == 2


def test_the_python_api_gives_a_task_mapping_the_loader_takes():
    spec = _spec("hold_external")
    task = make_task(spec, CONFIGS / "grasps")
    assert task["name"] == "hold_external" and "joint_angles_rad" in task["grasp"]
    assert task == yaml.safe_load((CONFIGS / "hold_external.yaml").read_text())
    assert task_from_dict(task, "api").n_frames == 49


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda s: s["grasp"]["contacts"][0].update(face="+w"),
         r"grasp.contacts\[0\].face: a box's faces are \['\+x'"),
        (lambda s: s["grasp"]["contacts"][0].update(link="nail"),
         r"grasp.contacts\[0\].link: 'nail' is not a link of leap_hand.urdf"),
        (lambda s: s["hand"].pop("place"), r"hand: expected base_position_m or place"),
        (lambda s: s["grasp"].update(contacts=3), r"grasp.contacts: expected a list of contacts"),
        (lambda s: s["grasp"]["contacts"][0].update(exact=["w"]),
         r"grasp.contacts\[0\].exact\[0\]: expected x, y or z"),
        (lambda s: s["object"].update(mass_kg=1e300), r"object.mass_kg: expected at most 100"),
        (lambda s: s["grasp"].update(nominal_joint_angles_rad={"99": 0.1}),
         r"joint\(s\) \['99'\] are not joints of leap_hand"),
    ],
)
def test_a_bad_spec_is_one_line_naming_the_key(tmp_path, capsys, edit, expected):
    spec = _spec("drag_box_light")
    edit(spec)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(spec, allow_unicode=True))
    assert main(["grasp", str(path), "-o", str(tmp_path / "out.yaml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0], err
    import re

    assert re.search(expected, err[0]), err[0]
    assert not (tmp_path / "out.yaml").exists()


def test_the_task_writer_reads_back_as_it_was_written():
    """Scalars YAML would misread (1e-05 as a string, yes as true, "0" as an int) come back as
    written; computed numbers come back rounded as printed."""
    from dexbot.grasp.writer import Commented, Computed, plain, task_text

    task = {
        "name": "yes", "description": "two\nlines: with a colon",
        "object": {"name": "0", "mass_kg": 1e-05, "friction": 0.8, "flag": True,
                   "position_m": Commented(Computed([0.1234567891, -2e-13, 3.0], 6), "note"),
                   "orientation": {"quat_wxyz": Computed([1.0, 0.0, 0.0, 0.0], 9)}},
        "grasp": {"joint_angles_rad": {"0": Computed(0.1234567, 6, fixed=True),
                                       "a b": Computed(-1e-7, 6, fixed=True)}},
        "trajectory": {"keyframes": [{"time_s": 0.5, "position_m": [0, 0, 1]}, {"time_s": 1.0}]},
        "environment": [{"name": "t", "points_m": [[0.1, 0, 0]], "phases": [
            {"start_s": 0.0, "end_s": 1.0, "state": "resting"}]}],
    }
    back = yaml.safe_load(task_text(task))
    assert back == plain(task)
    assert back["object"]["mass_kg"] == 1e-05 and back["name"] == "yes"
    assert back["object"]["position_m"] == [0.123457, 0.0, 3.0]
    assert back["grasp"]["joint_angles_rad"] == {"0": 0.123457, "a b": -0.0}
    assert back["description"] == "two\nlines: with a colon"
