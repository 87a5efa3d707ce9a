"""The synthesis's per-frame arrays computed in one pass (`frame_numbers.frame_arrays`, the
planned bases' bounds and line wrenches shared) and its residual groups gathered at once
(`HandSynthesizer._residuals`) equal, bit for bit, what the separate functions and a plain
loop over the groups give: on the frames of real plans (a two-contact hold with its line rows,
a planned wrist orientation with its base bounds and range rows) and on random groups."""

from __future__ import annotations

import numpy as np
import pytest
import test_synthesis_nlp as nlp_tests

from dexbot.planner.loop import Planner, PlanOptions
from dexbot.planner.synthesis import SynthesisOptions, frame_numbers
from dexbot.planner.synthesis import synthesizer as synthesizer_module
from dexbot.planner.synthesis.synthesizer import HandSynthesizer
from dexbot.robot import Hand
from dexbot.task import load_task

frame_setup = nlp_tests.frame_setup  # the drag_box_light grasp (a fixture)


def _captured(name: str, frames: int, monkeypatch) -> list:
    """(synthesizer, frame input) of every solve of a short plan of `name` (SX machine)."""
    seen: list = []
    solve = HandSynthesizer.solve

    def record(self, fr):
        seen.append((self, fr))
        return solve(self, fr)

    monkeypatch.setattr(synthesizer_module.HandSynthesizer, "solve", record)
    task = load_task(name)
    options = PlanOptions(max_frames=frames, synthesis=SynthesisOptions(jit=False))
    Planner(task, Hand.load(task.hand.name), options).run()
    return seen


def _loop_residuals(syn: HandSynthesizer, viol: np.ndarray) -> dict[str, float]:
    out = {}
    for name, rows, weight, scale in syn._groups:
        v = viol[rows] if weight is None else viol[rows] * weight
        out[name] = float(v.max(initial=0.0) * scale)
    return out


def _check(seen) -> None:
    rng = np.random.default_rng(1)
    for syn, fr in seen:
        nlp = syn.nlp
        a = frame_numbers.frame_arrays(nlp, syn.slots, fr)
        lbx, ubx = frame_numbers.joint_bounds(nlp, fr)
        lbg, ubg = frame_numbers.row_bounds(nlp, fr)
        for got, ref in ((a.P, frame_numbers.parameters(nlp, syn.slots, fr)), (a.lbx, lbx),
                         (a.ubx, ubx), (a.lbg, lbg), (a.ubg, ubg),
                         (a.x0, frame_numbers.initial_guess(nlp, fr))):
            assert np.array_equal(got, ref)
        assert a.approaching == any(np.any(np.asarray(c.gap) != 0) for c in fr.contacts)
        viol = np.maximum(rng.normal(size=syn.layout.n_g), 0.0)
        assert syn._residuals(viol) == _loop_residuals(syn, viol)
        assert syn._residuals(np.zeros(syn.layout.n_g)) == dict.fromkeys(
            (g[0] for g in syn._groups), 0.0)


@pytest.mark.parametrize("name", ["pinch_disc", "turn_box_wrist"])
def test_frame_arrays_and_residuals_equal_the_separate_computations(name, monkeypatch):
    seen = _captured(name, 5, monkeypatch)
    assert seen
    if name == "turn_box_wrist":  # the planned pose's shared bounds are exercised
        assert seen[0][0].layout.d and seen[0][0].layout.base_rows
    _check(seen)


def test_a_two_contact_holds_line_wrench_is_shared_alike(leap_hand, frame_setup):
    task, contacts, plan, q0, H, eq, slots, _ = frame_setup
    syn = HandSynthesizer([leap_hand], 1, slots[:2], SynthesisOptions(jit=False))
    assert syn.layout.line_rows and syn.nlp.pairs
    inputs, R, o = nlp_tests._inputs(leap_hand, task, contacts[:2], plan, q0, H)
    frames = [nlp_tests._frame(task, q0, H, eq, inputs, R, o, line_wrench=[w])
              for w in (None, np.zeros(6), np.array([0.0, 0.0, 2.0, 0.01, 0.0, 0.0]))]
    _check([(syn, fr) for fr in frames])


def test_an_approaching_contacts_gap_selects_its_bounds_and_warm_start(leap_hand, frame_setup):
    """A contact with an open receding gap σ: the frame is `approaching` and that contact's
    Eq. 6 rows are bounded by ±σ/1 mm (the others' stay at 0), as in the separate functions."""
    task, _, _, q0, H, eq, _, syn = frame_setup
    sigma, inputs, R, o = nlp_tests._receding_inputs(leap_hand, frame_setup)
    fr = nlp_tests._frame(task, q0, H, eq, inputs, R, o)
    a = frame_numbers.frame_arrays(syn.nlp, syn.slots, fr)
    assert a.approaching
    rows = syn.layout.contact_rows
    assert np.array_equal(a.ubg[rows[2]["coincidence"]], sigma[2] / 1e-3)
    assert np.array_equal(a.lbg[rows[2]["coincidence"]], -sigma[2] / 1e-3)
    for i in (0, 1):
        assert not a.lbg[rows[i]["coincidence"]].any() and not a.ubg[rows[i]["coincidence"]].any()
    _check([(syn, fr)])
    inputs[2].gap = np.zeros(3)
    assert not frame_numbers.frame_arrays(
        syn.nlp, syn.slots, nlp_tests._frame(task, q0, H, eq, inputs, R, o)).approaching


class _Groups(HandSynthesizer):
    def __init__(self, groups):  # only what `_residuals` reads
        self._groups = groups


def test_residuals_of_random_groups_equal_the_plain_loop():
    rng = np.random.default_rng(0)
    for _ in range(300):
        groups = []
        for i in range(int(rng.integers(1, 7))):  # empty groups first, between and last too
            rows = rng.choice(40, int(rng.integers(0, 6)), replace=False)
            weight = rng.uniform(0.5, 3.0, len(rows)) if rng.random() < 0.3 else None
            groups.append((f"g{i}", rows, weight, float(rng.choice([1.0, 1e-3]))))
        syn = _Groups(groups)
        viol = np.maximum(rng.normal(size=40), 0.0) * (rng.random() < 0.8)
        assert syn._residuals(viol) == _loop_residuals(syn, viol)


def test_rotation_vectors_without_re_orthogonalising_equal_scipys():
    from scipy.spatial.transform import Rotation

    from dexbot.planner.synthesis.rotation import rotations_of, rotvecs_of

    R = Rotation.random(50, random_state=3).as_matrix()
    products = np.einsum("nij,nkj->nik", R, Rotation.random(50, random_state=4).as_matrix())
    for M in (R, products, R[:1], np.eye(3)[None]):
        ref = Rotation.from_matrix(M)
        assert np.allclose(rotvecs_of(M), ref.as_rotvec(), rtol=0, atol=1e-15)
        assert np.allclose(rotations_of(M).as_quat(), ref.as_quat(), rtol=0, atol=1e-15)
