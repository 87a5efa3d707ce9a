"""What acts on the object besides the hand: environment contacts, external wrenches, a spring.

Time ranges are half-open, [start_s, end_s): a phase or a wrench ending at 0.5 s is no longer
active at a frame at exactly 0.5 s, so consecutive ranges never overlap.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

Vec = NDArray[np.float64]

RESTING = "resting"
SLIDING = "sliding"
ENV_STATES = (RESTING, SLIDING)


@dataclass(frozen=True)
class ContactPhase:
    """A time range [start_s, end_s) [s] during which an environment contact is in `state`
    ("resting" or "sliding")."""

    start_s: float
    end_s: float
    state: str

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


@dataclass(frozen=True)
class EnvironmentContact:
    """Contact points between the object and a fixed environment surface (a table, a wall).

    Attributes:
        name: label used in diagnostics.
        points_m: (k, 3) contact points in the object frame [m]; each one is a separate
            contact force in the planner.
        normal: unit outward normal of the environment surface in the world frame, i.e. the
            direction in which the environment pushes on the object.
        friction: Coulomb friction coefficient between object and environment.
        phases: when the contact exists and in which state; outside every phase the object
            is not touching this surface.
        tangent: optional world-frame reference for the friction pyramid's first tangent
            (default: `friction.default_tangent(normal, up=x)`).
        object_name: the object it touches ("" in a task of one object: that object).
    """

    name: str
    points_m: Vec
    normal: Vec
    friction: float
    phases: tuple[ContactPhase, ...]
    tangent: Vec | None = None
    object_name: str = ""

    def state_at(self, t: float) -> str | None:
        """"resting", "sliding", or None when the contact is not active at time t [s]."""
        for phase in self.phases:
            if phase.active(t):
                return phase.state
        return None


@dataclass(frozen=True)
class ExternalWrench:
    """A force and torque applied to the object over [start_s, end_s) [s].

    Attributes:
        force_N: force in the world frame [N].
        torque_Nm: pure torque in the world frame [N·m] (besides the moment of the force).
        point_m: where the force acts, in the object frame [m] (default the centre of mass).
        object_name: the object it acts on ("" in a task of one object: that object).
    """

    force_N: Vec
    torque_Nm: Vec
    point_m: Vec
    start_s: float = 0.0
    end_s: float = math.inf
    object_name: str = ""

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


@dataclass(frozen=True)
class Spring:
    """A deformable object as a linear spring along `axis` (Liu 2009, §6 "Press").

    The object is split by the plane through its centre orthogonal to `axis` into two halves
    joined by the spring. Its length L(t) is keyframed; compressed below `rest_length_m` it
    pushes the halves apart with k (L0 - L). The rigid-body equations of the whole object are
    unchanged (the spring is internal); the planner adds one equation per frame, the axial
    Newton equation of the positive half (massless-spring, quasi-static deformation):

        a·Σ_{i on + side} f_i = (m/2) a·(c̈ - g) - k (L0 - L) - a·F_ext,+

    with a the world axis. Contact points at the split plane (|p·a| < 1e-9 m) count half.

    Attributes:
        stiffness_N_per_m: k [N/m].
        rest_length_m: L0 [m].
        axis: unit axis in the object frame.
        times_s, lengths_m: keyframes of L(t) [s], [m] (one keyframe = constant length);
            interpolated by a clamped cubic spline and held constant outside.
    """

    stiffness_N_per_m: float
    rest_length_m: float
    axis: Vec
    times_s: Vec
    lengths_m: Vec

    @functools.cached_property
    def _spline(self) -> CubicSpline | None:
        if len(self.times_s) == 1:
            return None
        return CubicSpline(self.times_s, self.lengths_m, bc_type="clamped")

    def length_m(self, t: float) -> float:
        """Spring length L(t) [m]."""
        if self._spline is None:
            return float(self.lengths_m[0])
        return float(self._spline(float(np.clip(t, self.times_s[0], self.times_s[-1]))))

    def compression_force_N(self, t: float) -> float:
        """k (L0 - L(t)) [N]: positive when compressed (the halves are pushed apart)."""
        return self.stiffness_N_per_m * (self.rest_length_m - self.length_m(t))

    def side(self, p_obj: Vec) -> float:
        """1 for a point on the positive half, 0 on the negative half, 0.5 on the split plane."""
        s = float(np.dot(p_obj, self.axis))
        return 0.5 if abs(s) < 1e-9 else (1.0 if s > 0 else 0.0)

    def deformed_point(self, p_obj: Vec, t: float) -> Vec:
        """Where an object-frame point of the rest shape is at time t when each half moves by
        half the deformation along the axis [m] (a geometry helper for the hand synthesis)."""
        delta = self.rest_length_m - self.length_m(t)
        s = self.side(p_obj) * 2 - 1  # +1, 0, -1
        return np.asarray(p_obj, dtype=float) - s * 0.5 * delta * self.axis
