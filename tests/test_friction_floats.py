"""`friction.tangent_frame_floats`: the contact frame on Python floats, against its definition
(n = push/|push|, t1 the unit projection of the reference ⟂ n, t2 = n × t1) and bit for bit
`tangent_frame`."""

from __future__ import annotations

import numpy as np
import pytest

from dexbot.errors import PlanningError
from dexbot.planner.friction import tangent_frame, tangent_frame_floats


def test_float_frame_is_the_contact_frame():
    rng = np.random.default_rng(2)
    for _ in range(200):
        push, ref = rng.normal(size=3), rng.normal(size=3)
        for tangent in (ref, None):
            n, t1, t2 = tangent_frame_floats(push, tangent)
            assert all(type(v) is float for v in (*n, *t1, *t2))
            got = np.array([n, t1, t2])
            np.testing.assert_allclose(got @ got.T, np.eye(3), atol=1e-14)
            np.testing.assert_allclose(got[0], push / np.linalg.norm(push), atol=1e-15)
            np.testing.assert_allclose(got[2], np.cross(got[0], got[1]), atol=1e-15)
            if tangent is not None:
                proj = ref - (ref @ got[0]) * got[0]
                np.testing.assert_allclose(got[1], proj / np.linalg.norm(proj), atol=1e-14)
            assert np.array_equal(got, np.array(tangent_frame(push, tangent)))


def test_float_frame_rejects_what_tangent_frame_rejects():
    with pytest.raises(PlanningError, match="push"):
        tangent_frame_floats(np.zeros(3))
    with pytest.raises(PlanningError, match="parallel"):
        tangent_frame_floats(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 2.0]))
